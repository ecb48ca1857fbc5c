//! `host-trainer experiment`: the paper's experiments and the studies beyond them, as
//! resumable batches of training runs with comparison figures and result tables.
//!
//! | kind | what it measures |
//! |---|---|
//! | `quadrotor` | jfb, implicit and unrolled on the quadrotor preset, `--seeds` seeds each |
//! | `bicycles5` | the same on 5 bicycles (the exact gradient is cheap there: ∂_u g is diagonal) |
//! | `bicycles20` | the same on 20 bicycles; unrolled stops (and is reported) when one epoch's peak heap exceeds `--max-heap-gib` |
//! | `scaling` | jfb and implicit on N = 5 … 100 bicycles for a fixed budget: seconds per epoch, peak heap and validation loss against N |
//! | `cosine` | jfb training on the quadrotor and 5 bicycles with the cosine between the jfb and implicit gradients measured every `--cosine-every` epochs (the descent check of the paper's theorem) |
//! | `fixed-point` | fixed-point iterations and time per control solve along closed-loop rollouts: u⁰ = 0 vs warm start, the preset α vs the paper's bicycle step sizes, and a safeguarded Newton solve ([`newton`]) |
//!
//! # Layout of `--out DIR`
//!
//! ```text
//! DIR/runs/<run>/          one training run each (what `host-trainer train` writes):
//!                          <mode>-s<seed> for the three reproduction experiments,
//!                          n<N>-<mode>-s<seed> for scaling, <problem>-jfb-s<seed> for cosine
//! DIR/reference.json       the open-loop optima of the reference states (cached)
//! DIR/figures/<kind>.png   the comparison figure
//! DIR/results.json         every number of the tables, per run and aggregated
//! DIR/results.md           the tables (markdown)
//! ```
//!
//! # Resuming
//!
//! Every run is configured exactly as `host-trainer train` would configure it from the
//! same flags (the configuration is resolved by [`crate::cli::parse_from`] from a
//! synthetic `train` command line), with a checkpoint every 10 epochs. Rerunning the same
//! command skips every finished run (its `summary.json` reports the requested epochs
//! with the same configuration), resumes every unfinished one from its checkpoint, and
//! redraws the figures and tables; a run that was stopped by the memory cap stays
//! stopped while its recorded peak exceeds the cap.
//!
//! # The reference
//!
//! The reproduction experiments compare each trained controller with the open-loop
//! optimum ([`open_loop_optimum`], direct shooting on the same discrete problem) on the
//! first `--reference-states` (default 100, to bound the cost) states of seed 0's
//! validation set: the gap is `100 · (J̄_learned − J̄_optimal) / J̄_optimal`, where
//! `J̄_learned` is the mean closed-loop cost of the deployed control law
//! ([`commands::evaluate_costs`]) on the same states.
//!
//! # `--smoke`
//!
//! A budget of seconds (3 epochs, batch and validation sets of 4, width 8, short
//! horizons in steps, a few reference states, unrolled K = 5) that runs every code path
//! of the full experiment: training, resume/skip, the reference, the figures and tables.
//! CI runs every kind with it.

pub mod newton;

use std::path::{Path, PathBuf};
use std::time::Instant;

use clap::{Args, ValueEnum};
use controller_core::fixed_point::{
    fixed_point, scratch_len, FixedPointSettings, Method, Termination,
};
use controller_core::Problem;
use serde::{Deserialize, Serialize};
use serde_json::{json, Value};

use crate::checkpoint::{config_differences, CHECKPOINT_FILE};
use crate::cli::{self, Command, GradMode, ProblemConfig, TrainConfig};
use crate::commands::{self, evaluate_costs, sample_initial_states};
use crate::engine::optimal::{open_loop_optimum, OpenLoopSettings};
use crate::engine::{initial_parameters, Engine, EngineConfig, GradientMode, WarmStart};
use crate::error::CliError;
use crate::metrics::{read_metrics_csv, EpochMetrics, Summary, METRICS_FILE, SUMMARY_FILE};
use crate::network::{BatchNetwork, GradientOutput, NetworkWorkspace};
use crate::training;
use host_support::atomic::{ensure_dir, write_atomic, write_json_atomic};
use host_support::figure::{self as plot, Axes, BandPanel, BandSeries};
use host_support::states::StateSet;

/// Default number of reference states (the first of seed 0's validation set).
pub const DEFAULT_REFERENCE_STATES: usize = 100;
/// Default memory cap of a run, in GiB.
pub const DEFAULT_MAX_HEAP_GIB: f64 = 16.0;
/// Default bicycle counts of the scaling study.
pub const DEFAULT_SCALING_COUNTS: [usize; 5] = [5, 10, 20, 50, 100];
/// Default epoch budget of the scaling study.
pub const DEFAULT_SCALING_EPOCHS: u64 = 20;
/// Default training-set size of the scaling study.
pub const DEFAULT_SCALING_BATCH: usize = 50;
/// Validation-set size of the scaling study.
pub const SCALING_VAL_SIZE: usize = 100;
/// Checkpoint interval of every run (epochs).
pub const CHECKPOINT_EVERY: u64 = 10;
/// Epochs of every run under `--smoke`.
pub const SMOKE_EPOCHS: u64 = 3;
/// The paper's fixed-point step size for 5 bicycles.
pub const PAPER_ALPHA_BICYCLES5: f64 = 5e-4;
/// The paper's fixed-point step size for 20 bicycles.
pub const PAPER_ALPHA_BICYCLES20: f64 = 1e-4;

/// Which experiment.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExperimentKind {
    /// jfb, implicit and unrolled on the quadrotor preset.
    Quadrotor,
    /// jfb, implicit and unrolled on 5 bicycles.
    Bicycles5,
    /// jfb, implicit and unrolled (memory permitting) on 20 bicycles.
    Bicycles20,
    /// jfb and implicit on N = 5 … 100 bicycles for a fixed budget.
    Scaling,
    /// The jfb/implicit gradient cosine over training (quadrotor, 5 bicycles).
    Cosine,
    /// Fixed-point iterations per control solve: warm start, step sizes, Newton.
    FixedPoint,
}

impl ExperimentKind {
    /// The name on the command line and of the figure.
    pub fn name(self) -> &'static str {
        match self {
            Self::Quadrotor => "quadrotor",
            Self::Bicycles5 => "bicycles5",
            Self::Bicycles20 => "bicycles20",
            Self::Scaling => "scaling",
            Self::Cosine => "cosine",
            Self::FixedPoint => "fixed-point",
        }
    }
}

/// `experiment`: flags.
#[derive(Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// Which experiment: quadrotor, bicycles5, bicycles20 (the paper's three), scaling,
    /// cosine or fixed-point.
    #[arg(value_enum, value_name = "KIND")]
    pub kind: ExperimentKind,

    /// Output directory (runs/, figures/, results.json, results.md); rerunning with the
    /// same directory skips finished runs and resumes unfinished ones.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,

    /// Seeds per mode (0, 1, …). [default: 3; scaling and cosine 1]
    #[arg(long, value_name = "N")]
    pub seeds: Option<usize>,

    /// Epochs of every run, overriding the preset (scaling: the budget). [default: the
    /// problem's preset; scaling 20; --smoke 3]
    #[arg(long, value_name = "N")]
    pub epochs: Option<u64>,

    /// Gradient modes to compare. [default: jfb,implicit,unrolled; scaling jfb,implicit]
    #[arg(long, value_enum, value_delimiter = ',', value_name = "MODE,..")]
    pub modes: Option<Vec<GradMode>>,

    /// Iterations K differentiated through by the unrolled mode. [default: 100; --smoke 5]
    #[arg(long, value_name = "K")]
    pub unroll_k: Option<usize>,

    /// Score the validation set every N epochs (and at the last).
    #[arg(long, value_name = "N", default_value_t = 10)]
    pub val_every: u64,

    /// Number of validation states (of seed 0) on which the trained controllers are
    /// compared with the open-loop optimum. [--smoke: 3]
    #[arg(long, value_name = "N", default_value_t = DEFAULT_REFERENCE_STATES)]
    pub reference_states: usize,

    /// Stop a run (and report it) when the peak heap of its first epoch, or the unrolled
    /// tape's size estimated before it, exceeds this many GiB.
    #[arg(long, value_name = "GIB", default_value_t = DEFAULT_MAX_HEAP_GIB)]
    pub max_heap_gib: f64,

    /// Scaling: the numbers of bicycles. [default: 5,10,20,50,100]
    #[arg(long, value_delimiter = ',', value_name = "N,..")]
    pub counts: Option<Vec<usize>>,

    /// Training-set size, overriding the preset. [default: the preset; scaling 50]
    #[arg(long, value_name = "STATES")]
    pub batch: Option<usize>,

    /// Cosine: measure the jfb/implicit cosine every N epochs.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub cosine_every: u64,

    /// Fixed-point: an output directory of this command whose quadrotor/, bicycles5/ and
    /// bicycles20/ sub-directories hold trained runs; the controller of runs/jfb-s0 of
    /// each is studied. Without it (or where it is missing) the initial network is used.
    #[arg(long, value_name = "DIR")]
    pub trained: Option<PathBuf>,

    /// Fixed-point: initial states whose closed-loop rollouts give the solves.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub fp_states: usize,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// A tiny budget (seconds) through the same code paths, for CI.
    #[arg(long)]
    pub smoke: bool,

    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

// ---------------------------------------------------------------------------------------
// Problems and runs
// ---------------------------------------------------------------------------------------

/// A problem of the experiments.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ExperimentProblem {
    /// The quadrotor.
    Quadrotor,
    /// N bicycles.
    Bicycles(usize),
}

impl ExperimentProblem {
    /// Short key used in directory names: `quadrotor`, `bicycles5`, …
    pub fn key(self) -> String {
        match self {
            Self::Quadrotor => "quadrotor".to_owned(),
            Self::Bicycles(n) => format!("bicycles{n}"),
        }
    }

    /// Human description: `quadrotor`, `5 bicycles`.
    pub fn describe(self) -> String {
        match self {
            Self::Quadrotor => "quadrotor".to_owned(),
            Self::Bicycles(n) => format!("{n} bicycles"),
        }
    }

    /// The `train` flags that select the problem (plus the smoke-sized settings).
    fn flags(self, smoke: bool) -> Vec<String> {
        let mut f: Vec<String> = match self {
            Self::Quadrotor => vec!["--problem".into(), "quadrotor".into()],
            Self::Bicycles(n) => vec![
                "--problem".into(),
                "bicycles".into(),
                "--bicycles".into(),
                n.to_string(),
            ],
        };
        if smoke {
            let nt = match self {
                Self::Quadrotor => "20",
                Self::Bicycles(_) => "10",
            };
            for (k, v) in [("--val-size", "4"), ("--width", "8"), ("--nt", nt)] {
                f.push(k.into());
                f.push(v.into());
            }
        }
        f
    }
}

/// One training run of an experiment.
#[derive(Clone, Debug)]
pub struct RunSpec {
    /// Directory name under `runs/`.
    pub label: String,
    /// The problem.
    pub problem: ExperimentProblem,
    /// The gradient mode.
    pub mode: GradMode,
    /// The seed.
    pub seed: u64,
    /// The resolved configuration (as `train` resolves the same flags).
    pub config: TrainConfig,
}

/// The `train` command line of a run, for [`resolve_train_config`] and for reports.
#[allow(clippy::too_many_arguments)]
fn train_argv(
    problem: ExperimentProblem,
    mode: GradMode,
    seed: u64,
    args: &ExperimentArgs,
    epochs: Option<u64>,
    batch: Option<usize>,
    extra: &[(&str, String)],
    dir: &Path,
) -> Vec<String> {
    let mut v: Vec<String> = vec!["host-trainer".into(), "train".into()];
    v.extend(problem.flags(args.smoke));
    v.extend(["--mode".into(), mode.name().into()]);
    if mode == GradMode::Unrolled {
        let k = args.unroll_k.or(args.smoke.then_some(5));
        if let Some(k) = k {
            v.extend(["--unroll-k".into(), k.to_string()]);
        }
    }
    v.extend(["--seed".into(), seed.to_string()]);
    let epochs = epochs.or(args.smoke.then_some(SMOKE_EPOCHS));
    if let Some(e) = epochs {
        v.extend(["--epochs".into(), e.to_string()]);
    }
    let batch = batch.or(args.smoke.then_some(4));
    if let Some(b) = batch {
        v.extend(["--batch".into(), b.to_string()]);
    }
    if !extra.iter().any(|(k, _)| *k == "--val-every") {
        let val_every = if args.smoke { 1 } else { args.val_every };
        v.extend(["--val-every".into(), val_every.to_string()]);
    }
    v.extend(["--checkpoint-every".into(), CHECKPOINT_EVERY.to_string()]);
    v.extend(["--threads".into(), args.threads.to_string()]);
    for (k, val) in extra {
        v.extend([(*k).to_owned(), val.clone()]);
    }
    v.extend(["--out".into(), dir.display().to_string()]);
    v
}

/// Resolves a synthetic `train` command line exactly as `host-trainer train` does.
pub fn resolve_train_config(argv: &[String]) -> Result<TrainConfig, CliError> {
    match cli::parse_from(argv)? {
        Some(cli::Cli {
            command: Command::Train(a),
        }) => a.resolve(),
        _ => Err(CliError::runtime(format!(
            "internal error: `{}` is not a train command line",
            argv.join(" ")
        ))),
    }
}

/// What happened to a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "status", rename_all = "snake_case")]
pub enum RunStatus {
    /// Trained (or resumed) by this invocation.
    Trained,
    /// Already finished: nothing to do.
    Skipped,
    /// Stopped by the memory cap.
    Stopped {
        /// The peak heap (measured in the first epoch, or estimated), bytes.
        peak_bytes: u64,
        /// Whether `peak_bytes` was measured (or estimated before training).
        measured: bool,
        /// The unrolled K, if unrolled.
        unroll_k: Option<usize>,
    },
}

/// A run after it was trained, resumed or found finished.
#[derive(Clone, Debug)]
pub struct RunResult {
    /// The run.
    pub spec: RunSpec,
    /// Its directory.
    pub dir: PathBuf,
    /// What happened.
    pub status: RunStatus,
    /// Its metrics rows (empty when stopped before training).
    pub rows: Vec<EpochMetrics>,
}

impl RunResult {
    /// Whether the run finished its epochs.
    pub fn finished(&self) -> bool {
        !matches!(self.status, RunStatus::Stopped { .. })
    }

    /// The "stopped: …" note of a stopped run.
    pub fn note(&self) -> Option<String> {
        match &self.status {
            RunStatus::Stopped {
                peak_bytes,
                measured,
                unroll_k,
            } => Some(format!(
                "stopped: peak {:.2} GiB{} at K = {}",
                *peak_bytes as f64 / GIB,
                if *measured { "" } else { " (estimated)" },
                unroll_k.map_or("-".to_owned(), |k| k.to_string())
            )),
            _ => None,
        }
    }
}

const GIB: f64 = 1024.0 * 1024.0 * 1024.0;
const MIB: f64 = 1024.0 * 1024.0;
/// Marker file of a run stopped by the memory cap.
const STOPPED_FILE: &str = "stopped.json";

/// The fields of the configuration that may differ between a finished run and the
/// request that finds it: those that may differ on resume (they do not change the
/// numbers computed; the epoch count is compared separately).
const MAY_DIFFER: &[&str] = TrainConfig::RESUME_MAY_DIFFER;

enum RunState {
    Done,
    Resume(Box<crate::checkpoint::Checkpoint<TrainConfig>>),
    Fresh,
}

fn json_value<T: Serialize>(v: &T) -> Result<Value, CliError> {
    serde_json::to_value(v).map_err(|e| CliError::runtime(e.to_string()))
}

/// Reads a run directory's state against the requested configuration.
fn run_state(dir: &Path, config: &TrainConfig) -> Result<RunState, CliError> {
    let summary_path = dir.join(SUMMARY_FILE);
    if summary_path.exists() {
        let text = std::fs::read(&summary_path)
            .map_err(|e| CliError::input(&summary_path, format!("cannot read: {e}")))?;
        let s: Summary<TrainConfig> = serde_json::from_slice(&text).map_err(|e| {
            CliError::input(
                &summary_path,
                format!("is not a training summary ({e}); remove the run directory to retrain it"),
            )
        })?;
        let diffs = config_differences(&json_value(&s.config)?, &json_value(config)?, MAY_DIFFER);
        if !diffs.is_empty() {
            let list: Vec<String> = diffs.iter().map(|d| d.field.clone()).collect();
            return Err(CliError::Usage(format!(
                "{} holds a run with another configuration (differs in {}); remove it or choose another --out",
                dir.display(),
                list.join(", ")
            )));
        }
        if s.epochs_completed == config.training.epochs {
            return Ok(RunState::Done);
        }
        if s.epochs_completed > config.training.epochs {
            return Err(CliError::Usage(format!(
                "{} already holds {} epochs, more than the {} requested; pass --epochs {} or choose another --out",
                dir.display(),
                s.epochs_completed,
                config.training.epochs,
                s.epochs_completed
            )));
        }
    }
    if dir.join(CHECKPOINT_FILE).exists() {
        // A checkpoint at the last epoch without a summary (interrupted during the
        // exports) resumes with zero epochs to go: `train` then only exports.
        let ckpt = crate::checkpoint::Checkpoint::<TrainConfig>::load_for_resume(
            dir,
            config,
            TrainConfig::RESUME_MAY_DIFFER,
        )?;
        if ckpt.epoch > config.training.epochs {
            return Err(CliError::Usage(format!(
                "the checkpoint in {} is at epoch {}, beyond the {} requested; pass --epochs {} or choose another --out",
                dir.display(),
                ckpt.epoch,
                config.training.epochs,
                ckpt.epoch
            )));
        }
        return Ok(RunState::Resume(Box::new(ckpt)));
    }
    Ok(RunState::Fresh)
}

#[derive(Serialize, Deserialize)]
struct StoppedMarker {
    peak_bytes: u64,
    measured: bool,
    unroll_k: Option<usize>,
}

/// An upper bound of the unrolled tape of one epoch: K iterates (m values and a step
/// size) per (sample, step), for the whole batch.
pub fn unrolled_tape_estimate(config: &TrainConfig) -> u64 {
    let k = config.gradient.unroll_k.unwrap_or(0) as u64;
    let m = config.problem.control_dim() as u64;
    config.training.batch as u64 * config.problem.nt() as u64 * k * (m + 1) * 8
}

/// Progress context of a batch of runs.
struct Progress<'a> {
    experiment: &'a str,
    index: usize,
    total: usize,
    quiet: bool,
    clock: Instant,
}

impl Progress<'_> {
    fn line(&self, msg: &str) {
        if !self.quiet {
            eprintln!(
                "[{}] {} run {}/{}: {msg}",
                fmt_elapsed(self.clock.elapsed().as_secs_f64()),
                self.experiment,
                self.index,
                self.total
            );
        }
    }
}

fn fmt_elapsed(s: f64) -> String {
    let s = s as u64;
    format!("{:02}:{:02}:{:02}", s / 3600, (s / 60) % 60, s % 60)
}

/// Trains, resumes or skips one run (see the module documentation), with the memory cap
/// applied to unrolled runs.
fn run_or_resume(
    spec: &RunSpec,
    dir: &Path,
    cap_bytes: u64,
    quiet: bool,
    progress: &Progress<'_>,
) -> Result<RunResult, CliError> {
    let config = &spec.config;
    let stopped_path = dir.join(STOPPED_FILE);
    let done = |status: RunStatus, rows: Vec<EpochMetrics>| RunResult {
        spec: spec.clone(),
        dir: dir.to_path_buf(),
        status,
        rows,
    };
    let stop = |peak: u64, measured: bool| -> Result<RunResult, CliError> {
        ensure_dir(dir)?;
        let marker = StoppedMarker {
            peak_bytes: peak,
            measured,
            unroll_k: config.gradient.unroll_k,
        };
        write_json_atomic(&stopped_path, &marker)?;
        let r = done(
            RunStatus::Stopped {
                peak_bytes: peak,
                measured,
                unroll_k: config.gradient.unroll_k,
            },
            Vec::new(),
        );
        progress.line(&format!(
            "{} — {}",
            spec.label,
            r.note().unwrap_or_default()
        ));
        Ok(r)
    };
    if stopped_path.exists() {
        let marker: StoppedMarker = serde_json::from_slice(
            &std::fs::read(&stopped_path)
                .map_err(|e| CliError::input(&stopped_path, format!("cannot read: {e}")))?,
        )
        .map_err(|e| CliError::input(&stopped_path, format!("is damaged: {e}")))?;
        if marker.peak_bytes > cap_bytes {
            return stop(marker.peak_bytes, marker.measured);
        }
        std::fs::remove_file(&stopped_path).map_err(|e| {
            CliError::runtime(format!("cannot remove {}: {e}", stopped_path.display()))
        })?;
    }
    let clock = Instant::now();
    let state = run_state(dir, config)?;
    let (resume, note) = match state {
        RunState::Done => {
            let rows = read_metrics_csv(&dir.join(METRICS_FILE))?;
            progress.line(&format!("{} — already done, skipped", spec.label));
            return Ok(done(RunStatus::Skipped, rows));
        }
        RunState::Resume(c) => {
            let from = c.epoch;
            (Some(*c), format!("resuming at epoch {from}"))
        }
        RunState::Fresh => {
            if config.gradient.mode == GradMode::Unrolled {
                let estimate = unrolled_tape_estimate(config);
                if estimate > cap_bytes {
                    return stop(estimate, false);
                }
                // Measure the first epoch before committing to the run.
                progress.line(&format!("{} — measuring the first epoch", spec.label));
                commands::create_run_dir(dir)?;
                let mut probe = config.clone();
                probe.training.epochs = 1;
                let out = training::train(&probe, dir, None, true)?;
                let peak = out.metrics.first().map_or(0, |r| r.peak_heap_bytes);
                if peak > cap_bytes {
                    return stop(peak, true);
                }
                if config.training.epochs == 1 {
                    (None, "done after one epoch".to_owned())
                } else {
                    (
                        Some(commands::load_resume_checkpoint(dir, config)?),
                        format!(
                            "first epoch peak {:.1} MiB within the cap, training",
                            peak as f64 / MIB
                        ),
                    )
                }
            } else {
                commands::create_run_dir(dir)?;
                (None, "training".to_owned())
            }
        }
    };
    progress.line(&format!(
        "{} — {note} ({} epochs)",
        spec.label, config.training.epochs
    ));
    let rows = if resume.is_none() && note.starts_with("done after") {
        read_metrics_csv(&dir.join(METRICS_FILE))?
    } else {
        training::train(config, dir, resume, quiet)?.metrics
    };
    if let Some(last) = rows.last() {
        progress.line(&format!(
            "{} — finished in {:.0} s: train loss {:.5}, validation loss {:.5}",
            spec.label,
            clock.elapsed().as_secs_f64(),
            last.train_loss,
            last.val_loss
        ));
    }
    Ok(done(RunStatus::Trained, rows))
}

/// Runs every spec in order (one at a time; each run uses all worker threads).
fn run_all(
    experiment: &str,
    specs: &[RunSpec],
    out: &Path,
    args: &ExperimentArgs,
) -> Result<Vec<RunResult>, CliError> {
    let cap = (args.max_heap_gib * GIB) as u64;
    let clock = Instant::now();
    let mut results = Vec::with_capacity(specs.len());
    for (i, spec) in specs.iter().enumerate() {
        let progress = Progress {
            experiment,
            index: i + 1,
            total: specs.len(),
            quiet: args.quiet,
            clock,
        };
        let dir = out.join("runs").join(&spec.label);
        results.push(run_or_resume(spec, &dir, cap, args.quiet, &progress)?);
    }
    Ok(results)
}

// ---------------------------------------------------------------------------------------
// Aggregation
// ---------------------------------------------------------------------------------------

/// Mean, minimum and maximum of some values (NaN-free input).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// Mean.
    pub mean: f64,
    /// Minimum.
    pub min: f64,
    /// Maximum.
    pub max: f64,
}

impl Spread {
    /// Of the finite values in `v`; `None` when there are none.
    pub fn of(v: impl IntoIterator<Item = f64>) -> Option<Self> {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        Some(Self {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }

    /// Half the range, (max − min)/2.
    pub fn half_range(&self) -> f64 {
        (self.max - self.min) / 2.0
    }

    /// `mean ± half range` with `digits` significant-ish decimals.
    fn show(&self, digits: usize) -> String {
        format!(
            "{:.*} ± {:.*}",
            digits,
            self.mean,
            digits,
            self.half_range()
        )
    }
}

fn show_opt(s: Option<Spread>, digits: usize) -> String {
    s.map_or("–".to_owned(), |s| s.show(digits))
}

/// Mean curve with min–max band over runs, aligned by epoch (row index); points where any
/// run's y is not finite are left out, x is the mean over runs.
pub fn band_over_runs(
    name: &str,
    runs: &[&[EpochMetrics]],
    x: impl Fn(&EpochMetrics) -> f64,
    y: impl Fn(&EpochMetrics) -> f64,
) -> BandSeries {
    let len = runs.iter().map(|r| r.len()).min().unwrap_or(0);
    let mut s = BandSeries {
        name: name.to_owned(),
        x: Vec::new(),
        mean: Vec::new(),
        min: Vec::new(),
        max: Vec::new(),
    };
    if runs.is_empty() {
        return s;
    }
    for i in 0..len {
        let ys: Vec<f64> = runs.iter().map(|r| y(&r[i])).collect();
        if !ys.iter().all(|v| v.is_finite()) {
            continue;
        }
        let xs = runs.iter().map(|r| x(&r[i])).sum::<f64>() / runs.len() as f64;
        if let Some(sp) = Spread::of(ys) {
            s.x.push(xs);
            s.mean.push(sp.mean);
            s.min.push(sp.min);
            s.max.push(sp.max);
        }
    }
    s
}

/// Median of the per-epoch wall-time increments (seconds per epoch without the
/// validation epochs' extra cost dominating).
pub fn seconds_per_epoch(rows: &[EpochMetrics]) -> f64 {
    let mut d: Vec<f64> = rows
        .windows(2)
        .map(|w| w[1].wall_time_s - w[0].wall_time_s)
        .collect();
    if let Some(first) = rows.first() {
        d.push(first.wall_time_s);
    }
    if d.is_empty() {
        return f64::NAN;
    }
    d.sort_by(|a, b| a.total_cmp(b));
    d[d.len() / 2]
}

fn final_val(rows: &[EpochMetrics]) -> f64 {
    rows.iter()
        .rev()
        .find(|r| r.val_loss.is_finite())
        .map_or(f64::NAN, |r| r.val_loss)
}

fn mean_fp_iters(rows: &[EpochMetrics]) -> f64 {
    if rows.is_empty() {
        return f64::NAN;
    }
    rows.iter().map(|r| r.fp_iters_mean).sum::<f64>() / rows.len() as f64
}

/// The machine, for the results: logical CPUs and the CPU model.
pub fn machine_description() -> Value {
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".to_owned());
    json!({ "logical_cpus": cpus, "cpu_model": model })
}

fn mode_name(m: GradMode) -> &'static str {
    m.name()
}

// ---------------------------------------------------------------------------------------
// The reference
// ---------------------------------------------------------------------------------------

/// The open-loop optima of the reference states.
#[derive(Clone, Debug, Serialize, Deserialize, PartialEq)]
pub struct Reference {
    /// Number of states (the first of seed 0's validation set).
    pub states: usize,
    /// Optimal cost per state.
    pub costs: Vec<f64>,
    /// Solves that stopped at the iteration cap.
    pub unconverged: usize,
    /// The optimizer's iteration cap.
    pub max_iter: usize,
}

impl Reference {
    /// Mean optimal cost.
    pub fn mean(&self) -> f64 {
        self.costs.iter().sum::<f64>() / self.costs.len().max(1) as f64
    }
}

/// The reference states: the first `count` of seed 0's validation set of `config`.
fn reference_states(config: &TrainConfig, count: usize) -> Result<StateSet, CliError> {
    let t = &config.training;
    let all = sample_initial_states(&config.problem, t.val_size, t.val_seed)?;
    let k = count.min(all.len()).max(1);
    Ok(StateSet::from_flat(all.dim(), all.as_flat()[..k * all.dim()].to_vec()).unwrap_or(all))
}

/// Solves (or reads from `DIR/reference.json`) the open-loop optima of `states`.
fn reference(
    out: &Path,
    problem: &ProblemConfig,
    states: &StateSet,
    smoke: bool,
) -> Result<Reference, CliError> {
    let path = out.join("reference.json");
    let max_iter = if smoke {
        200
    } else {
        cli::DEFAULT_OPTIMAL_MAX_ITERS
    };
    if let Ok(bytes) = std::fs::read(&path) {
        if let Ok(r) = serde_json::from_slice::<Reference>(&bytes) {
            if r.states == states.len() && r.max_iter == max_iter {
                return Ok(r);
            }
        }
    }
    let model = problem.to_model();
    let settings = OpenLoopSettings {
        tolerance: cli::DEFAULT_OPTIMAL_TOL,
        max_iter,
        ..OpenLoopSettings::default()
    };
    let rows = states.to_rows();
    let solutions: Vec<_> = {
        use rayon::prelude::*;
        rows.par_iter()
            .map(|x0| open_loop_optimum(&model, x0, None, &settings))
            .collect::<Result<_, _>>()
            .map_err(|e| CliError::runtime(format!("the open-loop reference failed: {e}")))?
    };
    let r = Reference {
        states: states.len(),
        costs: solutions.iter().map(|s| s.cost).collect(),
        unconverged: solutions
            .iter()
            .filter(|s| {
                s.termination == crate::engine::optimal::OpenLoopTermination::IterationLimit
            })
            .count(),
        max_iter,
    };
    write_json_atomic(&path, &r)?;
    Ok(r)
}

/// Mean closed-loop cost of a run's trained controller (deployed law) on `states`.
fn learned_cost(dir: &Path, states: &StateSet) -> Result<f64, CliError> {
    let path = dir.join(crate::metrics::WEIGHTS_FILE);
    let (header, params) = crate::export::load_weights_json(&path)
        .map_err(|e| CliError::input(&path, e.to_string()))?;
    let costs = evaluate_costs(&header, &params, states, header.solver, Method::Gradient)?;
    Ok(costs.iter().sum::<f64>() / costs.len().max(1) as f64)
}

// ---------------------------------------------------------------------------------------
// Entry point
// ---------------------------------------------------------------------------------------

/// `experiment`: runs the chosen experiment into `--out`.
pub fn run_experiment(args: ExperimentArgs) -> Result<(), CliError> {
    validate(&args)?;
    commands::configure_threads(args.threads)?;
    ensure_dir(&args.out)?;
    ensure_dir(&args.out.join("figures"))?;
    match args.kind {
        ExperimentKind::Quadrotor => comparison(&args, ExperimentProblem::Quadrotor),
        ExperimentKind::Bicycles5 => comparison(&args, ExperimentProblem::Bicycles(5)),
        ExperimentKind::Bicycles20 => comparison(&args, ExperimentProblem::Bicycles(20)),
        ExperimentKind::Scaling => scaling(&args),
        ExperimentKind::Cosine => cosine(&args),
        ExperimentKind::FixedPoint => fixed_point_study(&args),
    }
}

fn validate(args: &ExperimentArgs) -> Result<(), CliError> {
    let bad = |flag: &str, v: String, req: &str| {
        Err(CliError::Usage(format!(
            "--{flag} {v} is not valid: {req}; omit --{flag} to use the default"
        )))
    };
    if args.seeds == Some(0) {
        return bad("seeds", "0".into(), "at least one seed is needed");
    }
    if args.epochs == Some(0) {
        return bad(
            "epochs",
            "0".into(),
            "the number of epochs must be at least 1",
        );
    }
    if args.val_every == 0 {
        return bad(
            "val-every",
            "0".into(),
            "the validation interval must be at least 1",
        );
    }
    if args.reference_states == 0 {
        return bad(
            "reference-states",
            "0".into(),
            "at least one reference state is needed",
        );
    }
    if !(args.max_heap_gib.is_finite() && args.max_heap_gib > 0.0) {
        return bad(
            "max-heap-gib",
            args.max_heap_gib.to_string(),
            "the memory cap must be a positive number of GiB",
        );
    }
    if args.fp_states == 0 {
        return bad("fp-states", "0".into(), "at least one state is needed");
    }
    if let Some(m) = &args.modes {
        if m.is_empty() {
            return bad("modes", String::new(), "name at least one mode");
        }
    }
    if let Some(c) = &args.counts {
        if let Some(bad_n) = c.iter().find(|&&n| n == 0 || n > cli::BIKE_MAX_COUNT) {
            return bad(
                "counts",
                bad_n.to_string(),
                &format!(
                    "every number of bicycles must be between 1 and {}",
                    cli::BIKE_MAX_COUNT
                ),
            );
        }
        if c.is_empty() {
            return bad(
                "counts",
                String::new(),
                "name at least one number of bicycles",
            );
        }
    }
    if args.unroll_k.is_some()
        && !args
            .modes
            .as_ref()
            .is_none_or(|m| m.contains(&GradMode::Unrolled))
    {
        return Err(CliError::Usage(
            "--unroll-k only applies when --modes includes unrolled; remove it or add unrolled to --modes".to_owned(),
        ));
    }
    if args.cosine_every == 0 {
        return bad(
            "cosine-every",
            "0".into(),
            "the cosine interval must be at least 1",
        );
    }
    Ok(())
}

fn seeds(args: &ExperimentArgs, default: usize) -> Vec<u64> {
    (0..args.seeds.unwrap_or(default) as u64).collect()
}

fn budget_json(args: &ExperimentArgs, example: &TrainConfig) -> Value {
    json!({
        "smoke": args.smoke,
        "epochs": example.training.epochs,
        "batch": example.training.batch,
        "val_size": example.training.val_size,
        "val_every": example.training.val_every,
        "width": example.network.width,
        "nt": example.problem.nt(),
        "threads": args.threads,
    })
}

fn budget_md(b: &Value) -> String {
    format!(
        "Budget: {} epochs, batch {}, validation set {} (scored every {} epochs), width {}, nt {}{}.",
        b["epochs"], b["batch"], b["val_size"], b["val_every"], b["width"], b["nt"],
        if b["smoke"].as_bool() == Some(true) {
            " — **smoke budget** (not a result)"
        } else {
            ""
        }
    )
}

fn write_results(out: &Path, json_doc: &Value, md: &str) -> Result<(), CliError> {
    write_json_atomic(&out.join("results.json"), json_doc)?;
    write_atomic(&out.join("results.md"), md.as_bytes())?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// quadrotor, bicycles5, bicycles20
// ---------------------------------------------------------------------------------------

fn comparison(args: &ExperimentArgs, problem: ExperimentProblem) -> Result<(), CliError> {
    let modes = args.modes.clone().unwrap_or_else(|| match problem {
        // The bicycles' preset mode beside the paper's three.
        ExperimentProblem::Bicycles(_) => vec![
            GradMode::Jfb,
            GradMode::JfbDiag,
            GradMode::Implicit,
            GradMode::Unrolled,
        ],
        ExperimentProblem::Quadrotor => {
            vec![GradMode::Jfb, GradMode::Implicit, GradMode::Unrolled]
        }
    });
    let seeds = seeds(args, 3);
    let mut specs = Vec::new();
    for &mode in &modes {
        for &seed in &seeds {
            let label = format!("{}-s{seed}", mode_name(mode));
            let dir = args.out.join("runs").join(&label);
            let argv = train_argv(
                problem,
                mode,
                seed,
                args,
                args.epochs,
                args.batch,
                &[],
                &dir,
            );
            specs.push(RunSpec {
                label,
                problem,
                mode,
                seed,
                config: resolve_train_config(&argv)?,
            });
        }
    }
    let name = args.kind.name();
    let results = run_all(name, &specs, &args.out, args)?;

    // The reference on seed 0's validation states.
    let n_ref = if args.smoke {
        args.reference_states.min(3)
    } else {
        args.reference_states
    };
    let ref_states = reference_states(&specs[0].config, n_ref)?;
    if !args.quiet {
        eprintln!(
            "{name}: open-loop reference on {} validation states…",
            ref_states.len()
        );
    }
    let reference = reference(&args.out, &specs[0].config.problem, &ref_states, args.smoke)?;
    let opt_mean = reference.mean();

    // Per run and per mode.
    let mut per_run = Vec::new();
    let mut per_mode = Vec::new();
    let mut md = format!(
        "# {} — jfb vs implicit vs unrolled\n\n{}\n\nSeeds: {}. Open-loop optimum (reference): mean cost {:.6} over the first {} validation states of seed 0 ({} of them stopped at the optimizer's {}-iteration cap).\n\n",
        problem.describe(),
        budget_md(&budget_json(args, &specs[0].config)),
        seeds.len(),
        opt_mean,
        reference.states,
        reference.unconverged,
        reference.max_iter,
    );
    md.push_str("| mode | final validation loss (mean ± half range) | gap to open-loop optimum | total wall time (s) | total work units | peak heap (MiB) | fixed-point iterations mean / max | notes |\n");
    md.push_str("|---|---|---|---|---|---|---|---|\n");
    let mut bands: Vec<[BandSeries; 4]> = Vec::new();
    for &mode in &modes {
        let runs: Vec<&RunResult> = results.iter().filter(|r| r.spec.mode == mode).collect();
        let finished: Vec<&RunResult> = runs.iter().copied().filter(|r| r.finished()).collect();
        let mut gaps = Vec::new();
        for r in &runs {
            let (learned, gap) = if r.finished() {
                let c = learned_cost(&r.dir, &ref_states)?;
                (c, 100.0 * (c - opt_mean) / opt_mean)
            } else {
                (f64::NAN, f64::NAN)
            };
            gaps.push(gap);
            let last = r.rows.last();
            per_run.push(json!({
                "run": r.spec.label,
                "mode": mode_name(mode),
                "seed": r.spec.seed,
                "status": r.status,
                "note": r.note(),
                "epochs": last.map(|l| l.epoch),
                "final_val_loss": final_val(&r.rows),
                "final_train_loss": last.map(|l| l.train_loss),
                "learned_reference_cost": learned,
                "gap_percent": gap,
                "total_wall_time_s": last.map(|l| l.wall_time_s),
                "seconds_per_epoch": seconds_per_epoch(&r.rows),
                "total_work_units": last.map(|l| l.work_units),
                "peak_heap_bytes": r.rows.iter().map(|l| l.peak_heap_bytes).max(),
                "fp_iters_mean": mean_fp_iters(&r.rows),
                "fp_iters_max": r.rows.iter().map(|l| l.fp_iters_max).max(),
                "max_iter_hits": r.rows.iter().map(|l| l.max_iter_hits).sum::<u64>(),
            }));
        }
        let val = Spread::of(finished.iter().map(|r| final_val(&r.rows)));
        let gap = Spread::of(gaps.iter().copied());
        let wall = Spread::of(
            finished
                .iter()
                .filter_map(|r| r.rows.last())
                .map(|l| l.wall_time_s),
        );
        let work = Spread::of(
            finished
                .iter()
                .filter_map(|r| r.rows.last())
                .map(|l| l.work_units as f64),
        );
        let peak = finished
            .iter()
            .flat_map(|r| r.rows.iter().map(|l| l.peak_heap_bytes))
            .max();
        let fp_mean = Spread::of(finished.iter().map(|r| mean_fp_iters(&r.rows)));
        let fp_max = finished
            .iter()
            .flat_map(|r| r.rows.iter().map(|l| l.fp_iters_max))
            .max();
        let hits: u64 = finished
            .iter()
            .flat_map(|r| r.rows.iter().map(|l| l.max_iter_hits))
            .sum();
        let mut notes: Vec<String> = runs.iter().filter_map(|r| r.note()).collect();
        notes.dedup();
        if finished.len() < runs.len() && !finished.is_empty() {
            notes.push(format!(
                "{} of {} seeds finished",
                finished.len(),
                runs.len()
            ));
        }
        if hits > 0 {
            notes.push(format!("{hits} solves hit max_iter"));
        }
        if let Some(k) = specs
            .iter()
            .find(|s| s.mode == mode)
            .and_then(|s| s.config.gradient.unroll_k)
        {
            notes.insert(0, format!("K = {k}"));
        }
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {} | {} | {} |\n",
            mode_name(mode),
            show_opt(val, 5),
            gap.map_or("–".to_owned(), |g| format!(
                "{:.2} % ± {:.2}",
                g.mean,
                g.half_range()
            )),
            wall.map_or("–".to_owned(), |w| format!("{:.0}", w.mean)),
            work.map_or("–".to_owned(), |w| format!("{:.3e}", w.mean)),
            peak.map_or("–".to_owned(), |p| format!("{:.1}", p as f64 / MIB)),
            match (fp_mean, fp_max) {
                (Some(a), Some(b)) => format!("{:.1} / {b}", a.mean),
                _ => "–".to_owned(),
            },
            notes.join("; "),
        ));
        per_mode.push(json!({
            "mode": mode_name(mode),
            "seeds": runs.len(),
            "finished": finished.len(),
            "final_val_loss": val,
            "gap_percent": gap,
            "total_wall_time_s": wall,
            "total_work_units": work,
            "peak_heap_bytes": peak,
            "fp_iters_mean": fp_mean,
            "fp_iters_max": fp_max,
            "max_iter_hits": hits,
            "notes": notes,
        }));
        let rows: Vec<&[EpochMetrics]> = finished.iter().map(|r| r.rows.as_slice()).collect();
        let label = mode_name(mode);
        bands.push([
            band_over_runs(label, &rows, |r| r.epoch as f64, |r| r.val_loss),
            band_over_runs(label, &rows, |r| r.wall_time_s, |r| r.val_loss),
            band_over_runs(label, &rows, |r| r.work_units as f64, |r| r.val_loss),
            band_over_runs(
                label,
                &rows,
                |r| r.epoch as f64,
                |r| r.peak_heap_bytes as f64 / MIB,
            ),
        ]);
    }
    let figure = args.out.join("figures").join(format!("{name}.png"));
    let log_y = bands.iter().flat_map(|b| b[0].min.iter()).all(|&v| v > 0.0);
    // Work units differ by K between unrolled and the others: a log axis shows both.
    let titles = [
        (
            "Validation loss vs epoch",
            "epoch",
            "validation loss",
            false,
            log_y,
        ),
        (
            "Validation loss vs wall time",
            "wall time (s)",
            "validation loss",
            false,
            log_y,
        ),
        (
            "Validation loss vs work units",
            "work units (VJPs through T, log scale)",
            "validation loss",
            true,
            log_y,
        ),
        (
            "Peak heap per epoch",
            "epoch",
            "peak heap (MiB)",
            false,
            false,
        ),
    ];
    let panels: Vec<BandPanel> = titles
        .iter()
        .enumerate()
        .map(|(i, (t, x, y, log_x, log_y))| BandPanel {
            axes: Axes {
                title: format!("{} — {t}", problem.describe()),
                x_label: (*x).to_owned(),
                y_label: (*y).to_owned(),
                log_x: *log_x,
                log_y: *log_y,
            },
            series: bands.iter().map(|b| b[i].clone()).collect(),
        })
        .collect();
    plot::band_panels_figure(&panels, (2, 2), &figure)?;
    md.push_str(&format!(
        "\nFigure: `figures/{name}.png` (mean over seeds, band = min–max).\n"
    ));
    let doc = json!({
        "experiment": name,
        "problem": problem.describe(),
        "budget": budget_json(args, &specs[0].config),
        "machine": machine_description(),
        "reference": {
            "states": reference.states,
            "mean_optimal_cost": opt_mean,
            "unconverged": reference.unconverged,
            "max_iter": reference.max_iter,
        },
        "modes": per_mode,
        "runs": per_run,
        "figure": format!("figures/{name}.png"),
    });
    write_results(&args.out, &doc, &md)?;
    if !args.quiet {
        eprintln!(
            "{name}: wrote {0}/figures/{name}.png, {0}/results.json and {0}/results.md",
            args.out.display()
        );
    }
    Ok(())
}

// ---------------------------------------------------------------------------------------
// scaling
// ---------------------------------------------------------------------------------------

fn scaling(args: &ExperimentArgs) -> Result<(), CliError> {
    let counts = args.counts.clone().unwrap_or_else(|| {
        if args.smoke {
            vec![2, 4]
        } else {
            DEFAULT_SCALING_COUNTS.to_vec()
        }
    });
    let modes = args
        .modes
        .clone()
        .unwrap_or_else(|| vec![GradMode::Jfb, GradMode::Implicit]);
    let seeds = seeds(args, 1);
    let epochs = args.epochs.unwrap_or(if args.smoke {
        SMOKE_EPOCHS
    } else {
        DEFAULT_SCALING_EPOCHS
    });
    let batch = args
        .batch
        .unwrap_or(if args.smoke { 4 } else { DEFAULT_SCALING_BATCH });
    let val = if args.smoke { 4 } else { SCALING_VAL_SIZE };
    let mut specs = Vec::new();
    for &n in &counts {
        let problem = ExperimentProblem::Bicycles(n);
        for &mode in &modes {
            for &seed in &seeds {
                let label = format!("n{n}-{}-s{seed}", mode_name(mode));
                let dir = args.out.join("runs").join(&label);
                let extra: Vec<(&str, String)> = if args.smoke {
                    Vec::new()
                } else {
                    vec![
                        ("--val-size", val.to_string()),
                        // Validate only at the end of the budget.
                        ("--val-every", epochs.to_string()),
                    ]
                };
                let argv = train_argv(
                    problem,
                    mode,
                    seed,
                    args,
                    Some(epochs),
                    Some(batch),
                    &extra,
                    &dir,
                );
                specs.push(RunSpec {
                    label,
                    problem,
                    mode,
                    seed,
                    config: resolve_train_config(&argv)?,
                });
            }
        }
    }
    let results = run_all("scaling", &specs, &args.out, args)?;
    let mut md = format!(
        "# Scaling with the number of bicycles\n\n{} epochs per run, batch {batch}, validation set {} (scored after the last epoch), width {}, the bicycle presets otherwise (lr 3e-3, except 5e-3 at N = 20){}.\n\n",
        epochs,
        specs[0].config.training.val_size,
        specs[0].config.network.width,
        if args.smoke { " — **smoke budget**" } else { "" },
    );
    md.push_str("| N | n | m | mode | seconds per epoch | peak heap (MiB) | validation loss after the budget | fixed-point iterations mean / max | notes |\n|---|---|---|---|---|---|---|---|---|\n");
    let mut rows_json = Vec::new();
    let mut series: Vec<[BandSeries; 3]> = Vec::new();
    for &mode in &modes {
        let mut s: [BandSeries; 3] = std::array::from_fn(|_| BandSeries {
            name: mode_name(mode).to_owned(),
            x: vec![],
            mean: vec![],
            min: vec![],
            max: vec![],
        });
        for &n in &counts {
            let runs: Vec<&RunResult> = results
                .iter()
                .filter(|r| {
                    r.spec.mode == mode
                        && r.spec.problem == ExperimentProblem::Bicycles(n)
                        && r.finished()
                })
                .collect();
            let spe = Spread::of(runs.iter().map(|r| seconds_per_epoch(&r.rows)));
            let peak =
                Spread::of(runs.iter().map(|r| {
                    r.rows.iter().map(|l| l.peak_heap_bytes).max().unwrap_or(0) as f64 / MIB
                }));
            let val = Spread::of(runs.iter().map(|r| final_val(&r.rows)));
            let fpm = Spread::of(runs.iter().map(|r| mean_fp_iters(&r.rows)));
            let fpx = runs
                .iter()
                .flat_map(|r| r.rows.iter().map(|l| l.fp_iters_max))
                .max();
            let hits: u64 = runs
                .iter()
                .flat_map(|r| r.rows.iter().map(|l| l.max_iter_hits))
                .sum();
            let notes: Vec<String> = results
                .iter()
                .filter(|r| r.spec.mode == mode && r.spec.problem == ExperimentProblem::Bicycles(n))
                .filter_map(|r| r.note())
                .chain((hits > 0).then(|| format!("{hits} solves hit max_iter")))
                .collect();
            for (k, v) in [spe, peak, val].into_iter().enumerate() {
                if let Some(v) = v {
                    s[k].x.push(n as f64);
                    s[k].mean.push(v.mean);
                    s[k].min.push(v.min);
                    s[k].max.push(v.max);
                }
            }
            md.push_str(&format!(
                "| {n} | {} | {} | {} | {} | {} | {} | {} | {} |\n",
                4 * n,
                2 * n,
                mode_name(mode),
                spe.map_or("–".into(), |v| format!("{:.3}", v.mean)),
                peak.map_or("–".into(), |v| format!("{:.1}", v.mean)),
                show_opt(val, 4),
                match (fpm, fpx) {
                    (Some(a), Some(b)) => format!("{:.1} / {b}", a.mean),
                    _ => "–".into(),
                },
                notes.join("; ")
            ));
            rows_json.push(json!({
                "bicycles": n, "mode": mode_name(mode),
                "seconds_per_epoch": spe, "peak_heap_mib": peak, "val_loss": val,
                "fp_iters_mean": fpm, "fp_iters_max": fpx, "max_iter_hits": hits, "notes": notes,
            }));
        }
        series.push(s);
    }
    let titles = [
        ("Seconds per epoch vs N", "seconds per epoch", true),
        ("Peak heap vs N", "peak heap (MiB)", true),
        (
            "Validation loss after the budget vs N",
            "validation loss",
            true,
        ),
    ];
    let panels: Vec<BandPanel> = titles
        .iter()
        .enumerate()
        .map(|(i, (t, y, log))| BandPanel {
            axes: Axes {
                title: (*t).to_owned(),
                x_label: "number of bicycles N".to_owned(),
                y_label: (*y).to_owned(),
                log_x: false,
                log_y: *log,
            },
            series: series.iter().map(|s| s[i].clone()).collect(),
        })
        .collect();
    plot::band_panels_figure(&panels, (1, 3), &args.out.join("figures/scaling.png"))?;
    md.push_str("\nFigure: `figures/scaling.png`.\n");
    let doc = json!({
        "experiment": "scaling",
        "budget": budget_json(args, &specs[0].config),
        "machine": machine_description(),
        "rows": rows_json,
        "figure": "figures/scaling.png",
    });
    write_results(&args.out, &doc, &md)
}

// ---------------------------------------------------------------------------------------
// cosine
// ---------------------------------------------------------------------------------------

fn cosine(args: &ExperimentArgs) -> Result<(), CliError> {
    let problems = [ExperimentProblem::Quadrotor, ExperimentProblem::Bicycles(5)];
    let seeds = seeds(args, 1);
    let mut specs = Vec::new();
    for &problem in &problems {
        for &seed in &seeds {
            let label = format!("{}-jfb-s{seed}", problem.key());
            let dir = args.out.join("runs").join(&label);
            let extra = vec![("--cosine-every", args.cosine_every.to_string())];
            let argv = train_argv(
                problem,
                GradMode::Jfb,
                seed,
                args,
                args.epochs,
                args.batch,
                &extra,
                &dir,
            );
            specs.push(RunSpec {
                label,
                problem,
                mode: GradMode::Jfb,
                seed,
                config: resolve_train_config(&argv)?,
            });
        }
    }
    let results = run_all("cosine", &specs, &args.out, args)?;
    let mut md = format!(
        "# Descent check: cosine between the jfb and the implicit gradient during jfb training\n\nMeasured every {} epochs on the training batch{}.\n\n| problem | epochs | seeds | mean cosine | min cosine | epochs with cosine > 0 | last cosine (mean) | final validation loss |\n|---|---|---|---|---|---|---|---|\n",
        args.cosine_every,
        if args.smoke { " — **smoke budget**" } else { "" },
    );
    let mut series = Vec::new();
    let mut rows_json = Vec::new();
    for &problem in &problems {
        let runs: Vec<&RunResult> = results
            .iter()
            .filter(|r| r.spec.problem == problem)
            .collect();
        let rows: Vec<&[EpochMetrics]> = runs.iter().map(|r| r.rows.as_slice()).collect();
        let all: Vec<f64> = rows
            .iter()
            .flat_map(|r| r.iter().filter_map(|l| l.cosine_jfb_implicit))
            .collect();
        let positive = all.iter().filter(|&&c| c > 0.0).count();
        let s = Spread::of(all.iter().copied());
        let last = Spread::of(
            rows.iter()
                .filter_map(|r| r.iter().rev().find_map(|l| l.cosine_jfb_implicit)),
        );
        let val = Spread::of(rows.iter().map(|r| final_val(r)));
        md.push_str(&format!(
            "| {} | {} | {} | {} | {} | {positive} of {} | {} | {} |\n",
            problem.describe(),
            specs
                .iter()
                .find(|sp| sp.problem == problem)
                .map_or(0, |sp| sp.config.training.epochs),
            runs.len(),
            s.map_or("–".into(), |v| format!("{:.4}", v.mean)),
            s.map_or("–".into(), |v| format!("{:.4}", v.min)),
            all.len(),
            last.map_or("–".into(), |v| format!("{:.4}", v.mean)),
            show_opt(val, 5),
        ));
        rows_json.push(json!({
            "problem": problem.describe(), "cosine": s, "positive": positive,
            "measured": all.len(), "last": last, "final_val_loss": val,
        }));
        series.push(band_over_runs(
            &problem.describe(),
            &rows,
            |r| r.epoch as f64,
            |r| r.cosine_jfb_implicit.unwrap_or(f64::NAN),
        ));
    }
    let panels = vec![BandPanel {
        axes: Axes {
            title: "cos(jfb gradient, implicit gradient) during jfb training".to_owned(),
            x_label: "epoch".to_owned(),
            y_label: "cosine".to_owned(),
            log_x: false,
            log_y: false,
        },
        series,
    }];
    plot::band_panels_figure(&panels, (1, 1), &args.out.join("figures/cosine.png"))?;
    md.push_str("\nFigure: `figures/cosine.png`.\n");
    let doc = json!({
        "experiment": "cosine",
        "budget": budget_json(args, &specs[0].config),
        "machine": machine_description(),
        "rows": rows_json,
        "figure": "figures/cosine.png",
    });
    write_results(&args.out, &doc, &md)
}

// ---------------------------------------------------------------------------------------
// fixed-point
// ---------------------------------------------------------------------------------------

/// One solver variant of the fixed-point study.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct SolverVariant {
    /// Step size α (of the gradient map, and of the residual).
    pub alpha: f64,
    /// Warm start from the previous step's control (else u⁰ = 0).
    pub warm: bool,
    /// The safeguarded Newton solve ([`newton::newton_fixed_point`]) instead of
    /// controller-core's gradient iteration.
    pub newton: bool,
}

impl SolverVariant {
    /// Human name.
    pub fn name(&self) -> String {
        format!(
            "{} α={}{}",
            if self.newton { "newton" } else { "gradient" },
            self.alpha,
            if self.warm { ", warm" } else { ", u⁰=0" }
        )
    }
}

/// What one variant did over all solves of a problem.
#[derive(Clone, Debug, Serialize)]
pub struct VariantStats {
    /// The variant's name.
    pub variant: String,
    /// α.
    pub alpha: f64,
    /// Warm start.
    pub warm: bool,
    /// Newton.
    pub newton: bool,
    /// Solves.
    pub solves: usize,
    /// Mean iterations per solve.
    pub iters_mean: f64,
    /// Most iterations of a solve.
    pub iters_max: u32,
    /// Solves that hit max_iter.
    pub hits: usize,
    /// Microseconds per solve.
    pub micros_per_solve: f64,
    /// Largest |u − u_ref|∞ against the preset variant, over solves where both converged.
    pub max_deviation: f64,
    /// Number of solves in [`VariantStats::max_deviation`] (both converged).
    pub compared: usize,
    /// Mean iterations per time step (over states), min and max.
    pub per_step: Vec<(f64, f64, f64)>,
}

/// Controls, iterations and time of one variant on (t_k, z_k, p_k) of `count` rollouts of
/// `nt` steps each.
#[allow(clippy::type_complexity)]
fn run_variant<P: Problem<f64>>(
    problem: &P,
    settings: &FixedPointSettings<f64>,
    v: SolverVariant,
    points: &[(f64, Vec<f64>, Vec<f64>)],
    nt: usize,
) -> Result<(Vec<Vec<f64>>, Vec<u32>, Vec<bool>, f64), CliError> {
    let m = problem.control_dim();
    let s = FixedPointSettings {
        step_size: v.alpha,
        ..*settings
    };
    let mut scratch = vec![0.0; scratch_len(m)];
    let mut newton_scratch = vec![0.0; newton::newton_scratch_len(m)];
    let (mut controls, mut iters, mut converged) = (Vec::new(), Vec::new(), Vec::new());
    let mut u = vec![0.0; m];
    // Two identical passes; the faster one's time is reported (less noise from other
    // work on the machine).
    let mut secs = f64::INFINITY;
    for _pass in 0..2 {
        controls.clear();
        iters.clear();
        converged.clear();
        let clock = Instant::now();
        for (i, (t, z, p)) in points.iter().enumerate() {
            if !v.warm || i % nt == 0 {
                u.fill(0.0);
            }
            let err = |e: controller_core::DimensionError| CliError::runtime(e.to_string());
            let (term, it) = if v.newton {
                let r = newton::newton_fixed_point_in(
                    problem,
                    *t,
                    z,
                    p,
                    &mut u,
                    &s,
                    &mut newton_scratch,
                )
                .map_err(err)?;
                (r.solve.termination, r.solve.iterations)
            } else {
                let r = fixed_point(problem, *t, z, p, &mut u, &s, &mut scratch).map_err(err)?;
                (r.termination, r.iterations)
            };
            controls.push(u.clone());
            iters.push(it);
            converged.push(term == Termination::Converged);
        }
        secs = secs.min(clock.elapsed().as_secs_f64());
    }
    Ok((controls, iters, converged, secs))
}

fn fixed_point_study(args: &ExperimentArgs) -> Result<(), CliError> {
    let problems = if args.smoke {
        vec![ExperimentProblem::Quadrotor, ExperimentProblem::Bicycles(5)]
    } else {
        vec![
            ExperimentProblem::Quadrotor,
            ExperimentProblem::Bicycles(5),
            ExperimentProblem::Bicycles(20),
        ]
    };
    let count = if args.smoke {
        args.fp_states.min(2)
    } else {
        args.fp_states
    };
    let mut md = String::from(
        "# Fixed-point work per control solve\n\nSolves at the states and costates (t_k, z_k, p_k = ∇_zφ(t_k, z_k)) of closed-loop rollouts of the controller (deployed law), from validation states. `warm` starts each solve at the previous step's solution of the same variant; `newton` is the safeguarded projected Newton solve (per-coordinate for the bicycles' diagonal ∂_u g, dense for the quadrotor) that stops by the same residual. Deviation: largest |u − u_ref|∞ against the preset variant (gradient, preset α, u⁰ = 0) over solves where both converged.\n\n",
    );
    let mut problems_json = Vec::new();
    let mut panels = Vec::new();
    for &problem in &problems {
        // The controller: a trained one if available, else the initial network.
        let argv = train_argv(
            problem,
            GradMode::Jfb,
            0,
            args,
            None,
            None,
            &[],
            Path::new("unused"),
        );
        let config = resolve_train_config(&argv)?;
        let trained = args
            .trained
            .as_ref()
            .map(|d| {
                d.join(problem.key())
                    .join("runs/jfb-s0")
                    .join(crate::metrics::WEIGHTS_FILE)
            })
            .filter(|p| p.exists());
        let (model, shape, params, settings, source) = match &trained {
            Some(path) => {
                let (h, p) = crate::export::load_weights_json(path)
                    .map_err(|e| CliError::input(path, e.to_string()))?;
                (
                    h.problem,
                    h.network,
                    p,
                    h.solver,
                    path.display().to_string(),
                )
            }
            None => {
                let setup = training::Setup::new(&config)?;
                let p = initial_parameters(setup.shape, 0, config.network.init)
                    .map_err(|e| CliError::runtime(e.to_string()))?;
                (
                    setup.model,
                    setup.shape,
                    p,
                    setup.fixed_point,
                    "initial network (seed 0)".to_owned(),
                )
            }
        };
        let states = sample_initial_states(&config.problem, count, config.training.val_seed)?;
        let mut ecfg = EngineConfig::new(GradientMode::Implicit, settings);
        ecfg.warm_start = WarmStart::PreviousStep;
        let engine = Engine::new(&model, shape, &params, ecfg)
            .map_err(|e| CliError::runtime(e.to_string()))?;
        let n = model.state_dim();
        let nt = model.steps();
        let h = model.horizon() / nt as f64;
        let net =
            BatchNetwork::new(shape, &params).map_err(|e| CliError::runtime(e.to_string()))?;
        let mut ws =
            NetworkWorkspace::new(shape, nt).map_err(|e| CliError::runtime(e.to_string()))?;
        let mut points = Vec::with_capacity(count * nt);
        for x0 in states.iter() {
            let traj = engine
                .trajectory(x0)
                .map_err(|e| CliError::runtime(e.to_string()))?;
            let times: Vec<f64> = (0..nt).map(|k| k as f64 * h).collect();
            let zs = &traj.states[..nt * n];
            let mut grad = vec![0.0; nt * n];
            let mut dt = vec![0.0; nt];
            net.value_gradient(
                &times,
                zs,
                &mut ws,
                GradientOutput {
                    grad_z: &mut grad,
                    time_derivative: &mut dt,
                    value: None,
                },
            )
            .map_err(|e| CliError::runtime(e.to_string()))?;
            for k in 0..nt {
                points.push((
                    times[k],
                    zs[k * n..(k + 1) * n].to_vec(),
                    grad[k * n..(k + 1) * n].to_vec(),
                ));
            }
        }
        let preset_alpha = settings.step_size;
        let mut variants = vec![
            SolverVariant {
                alpha: preset_alpha,
                warm: false,
                newton: false,
            },
            SolverVariant {
                alpha: preset_alpha,
                warm: true,
                newton: false,
            },
        ];
        let paper = match problem {
            ExperimentProblem::Bicycles(5) => Some(PAPER_ALPHA_BICYCLES5),
            ExperimentProblem::Bicycles(20) => Some(PAPER_ALPHA_BICYCLES20),
            _ => None,
        };
        if let Some(a) = paper {
            variants.push(SolverVariant {
                alpha: a,
                warm: false,
                newton: false,
            });
            variants.push(SolverVariant {
                alpha: a,
                warm: true,
                newton: false,
            });
        }
        variants.push(SolverVariant {
            alpha: preset_alpha,
            warm: false,
            newton: true,
        });
        variants.push(SolverVariant {
            alpha: preset_alpha,
            warm: true,
            newton: true,
        });
        if !args.quiet {
            eprintln!(
                "fixed-point: {} — {} solves × {} variants ({source})",
                problem.describe(),
                points.len(),
                variants.len()
            );
        }
        let mut stats = Vec::new();
        let mut reference_controls: Vec<Vec<f64>> = Vec::new();
        let mut reference_converged: Vec<bool> = Vec::new();
        for (vi, &v) in variants.iter().enumerate() {
            let (controls, iters, converged, secs) =
                run_variant(&model, &settings, v, &points, nt)?;
            if vi == 0 {
                reference_controls = controls.clone();
                reference_converged = converged.clone();
            }
            let both = || {
                controls
                    .iter()
                    .zip(&reference_controls)
                    .zip(converged.iter().zip(&reference_converged))
                    .filter(|(_, (a, b))| **a && **b)
            };
            let compared = both().count();
            let max_deviation = both()
                .map(|((u, r), _)| {
                    u.iter()
                        .zip(r)
                        .map(|(a, b)| (a - b).abs())
                        .fold(0.0, f64::max)
                })
                .fold(0.0, f64::max);
            let per_step: Vec<(f64, f64, f64)> = (0..nt)
                .map(|k| {
                    let s = Spread::of((0..count).map(|b| f64::from(iters[b * nt + k]))).unwrap_or(
                        Spread {
                            mean: f64::NAN,
                            min: f64::NAN,
                            max: f64::NAN,
                        },
                    );
                    (s.mean, s.min, s.max)
                })
                .collect();
            stats.push(VariantStats {
                variant: v.name(),
                alpha: v.alpha,
                warm: v.warm,
                newton: v.newton,
                solves: iters.len(),
                iters_mean: iters.iter().map(|&i| f64::from(i)).sum::<f64>()
                    / iters.len().max(1) as f64,
                iters_max: iters.iter().copied().max().unwrap_or(0),
                hits: converged.iter().filter(|c| !**c).count(),
                micros_per_solve: 1e6 * secs / iters.len().max(1) as f64,
                max_deviation,
                compared,
                per_step,
            });
        }
        md.push_str(&format!(
            "## {}\n\nController: {source}. {} rollouts × {nt} steps = {} solves per variant; tol {:e}, max_iter {}.\n\n| variant | mean iterations | max iterations | not converged (max_iter) | µs per solve | max deviation from the preset solve |\n|---|---|---|---|---|---|\n",
            problem.describe(),
            count,
            points.len(),
            settings.tol,
            settings.max_iter
        ));
        for s in &stats {
            md.push_str(&format!(
                "| {} | {:.1} | {} | {} ({:.1} %) | {:.2} | {} |\n",
                s.variant,
                s.iters_mean,
                s.iters_max,
                s.hits,
                100.0 * s.hits as f64 / s.solves.max(1) as f64,
                s.micros_per_solve,
                if s.compared == 0 {
                    "– (no solve converged)".to_owned()
                } else {
                    format!("{:.1e}", s.max_deviation)
                }
            ));
        }
        md.push('\n');
        panels.push(BandPanel {
            axes: Axes {
                title: format!("{} — iterations per solve", problem.describe()),
                x_label: "time step k".to_owned(),
                y_label: "fixed-point iterations".to_owned(),
                log_x: false,
                log_y: true,
            },
            series: stats
                .iter()
                .map(|s| BandSeries {
                    name: s.variant.clone(),
                    x: (0..nt).map(|k| k as f64).collect(),
                    mean: s.per_step.iter().map(|p| p.0.max(1.0)).collect(),
                    min: s.per_step.iter().map(|p| p.1.max(1.0)).collect(),
                    max: s.per_step.iter().map(|p| p.2.max(1.0)).collect(),
                })
                .collect(),
        });
        problems_json.push(json!({
            "problem": problem.describe(),
            "controller": source,
            "rollouts": count,
            "steps": nt,
            "tol": settings.tol,
            "max_iter": settings.max_iter,
            "variants": stats,
        }));
    }
    let grid = (1, panels.len());
    plot::band_panels_figure(&panels, grid, &args.out.join("figures/fixed-point.png"))?;
    md.push_str("Figure: `figures/fixed-point.png` (mean over rollouts per time step, band = min–max; iteration counts below 1 are drawn at 1).\n");
    let doc = json!({
        "experiment": "fixed-point",
        "smoke": args.smoke,
        "machine": machine_description(),
        "problems": problems_json,
        "figure": "figures/fixed-point.png",
    });
    write_results(&args.out, &doc, &md)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u64, val: f64, wall: f64) -> EpochMetrics {
        EpochMetrics {
            epoch,
            train_loss: val,
            val_loss: val,
            lr: 1e-3,
            wall_time_s: wall,
            work_units: 10 * epoch,
            network_passes: 0,
            peak_heap_bytes: 1 << 20,
            fp_iters_mean: 3.0,
            fp_iters_max: 5,
            max_iter_hits: 0,
            cosine_jfb_implicit: None,
        }
    }

    #[test]
    fn bands_align_by_epoch_and_skip_missing_values() {
        let a = vec![row(1, 2.0, 1.0), row(2, f64::NAN, 2.0), row(3, 1.0, 3.0)];
        let b = vec![row(1, 4.0, 3.0), row(2, 3.0, 4.0), row(3, 3.0, 5.0)];
        let s = band_over_runs("x", &[&a, &b], |r| r.wall_time_s, |r| r.val_loss);
        assert_eq!(s.x, vec![2.0, 4.0]);
        assert_eq!(s.mean, vec![3.0, 2.0]);
        assert_eq!(s.min, vec![2.0, 1.0]);
        assert_eq!(s.max, vec![4.0, 3.0]);
    }

    #[test]
    fn seconds_per_epoch_is_the_median_increment() {
        let r = vec![row(1, 1.0, 1.0), row(2, 1.0, 2.0), row(3, 1.0, 7.0)];
        assert_eq!(seconds_per_epoch(&r), 1.0);
    }

    /// The flags of `experiment KIND --out x --quiet` with every default.
    fn default_args(kind: ExperimentKind) -> ExperimentArgs {
        ExperimentArgs {
            kind,
            out: PathBuf::from("x"),
            seeds: None,
            epochs: None,
            modes: None,
            unroll_k: None,
            val_every: 10,
            reference_states: 100,
            max_heap_gib: 16.0,
            counts: None,
            batch: None,
            cosine_every: 1,
            trained: None,
            fp_states: 20,
            threads: 0,
            smoke: false,
            quiet: true,
        }
    }

    #[test]
    fn synthetic_argv_resolves_like_train() {
        let args = default_args(ExperimentKind::Bicycles20);
        let argv = train_argv(
            ExperimentProblem::Bicycles(20),
            GradMode::Unrolled,
            2,
            &args,
            None,
            None,
            &[],
            Path::new("x/runs/unrolled-s2"),
        );
        let c = resolve_train_config(&argv).unwrap();
        assert_eq!(
            (c.training.epochs, c.training.batch, c.training.lr),
            (cli::BICYCLES20_EPOCHS, 200, 5e-3)
        );
        assert_eq!(c.training.seed, 2);
        assert_eq!(c.gradient.unroll_k, Some(cli::DEFAULT_UNROLL_K));
        assert_eq!(c.training.checkpoint_every, 10);
        assert_eq!(c.training.val_every, 10);
        // 200 × 60 × 100 × 41 × 8 bytes.
        assert_eq!(unrolled_tape_estimate(&c), 200 * 60 * 100 * 41 * 8);
    }

    #[test]
    fn bad_flags_are_usage_errors() {
        let mut args = ExperimentArgs {
            seeds: Some(0),
            smoke: true,
            ..default_args(ExperimentKind::Scaling)
        };
        assert_eq!(validate(&args).unwrap_err().exit_code(), 2);
        args.seeds = None;
        args.counts = Some(vec![0]);
        assert!(validate(&args)
            .unwrap_err()
            .to_string()
            .contains("--counts 0"));
        args.counts = None;
        args.max_heap_gib = -1.0;
        assert!(validate(&args)
            .unwrap_err()
            .to_string()
            .contains("--max-heap-gib"));
        args.max_heap_gib = 1.0;
        args.modes = Some(vec![GradMode::Jfb]);
        args.unroll_k = Some(3);
        assert!(validate(&args)
            .unwrap_err()
            .to_string()
            .contains("--unroll-k"));
    }
}

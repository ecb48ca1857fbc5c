//! The runs of a study: the problems, the synthetic `train` command line of a run, and
//! training, resuming or skipping it in `DIR/runs/<run>/` (the parent module's
//! "Resuming"), with the memory cap of unrolled runs.

use std::path::{Path, PathBuf};
use std::time::Instant;

use serde::ser::SerializeMap;
use serde::{Deserialize, Serialize, Serializer};
use serde_json::Value;

use super::ExperimentArgs;
use crate::checkpoint::{config_differences, CHECKPOINT_FILE};
use crate::commands;
use crate::config::{GradMode, ProblemConfig, TrainConfig};
use crate::error::Error;
use crate::metrics::{read_metrics_csv, EpochMetrics, Summary, METRICS_FILE, SUMMARY_FILE};
use crate::training;
use host_support::atomic::{ensure_dir, write_json_atomic};

/// Checkpoint interval of every run (epochs).
pub const CHECKPOINT_EVERY: u64 = 10;
/// Epochs of every run under `--smoke`.
pub const SMOKE_EPOCHS: u64 = 3;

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

    /// The problem's constants: controller-core's defaults, with a short horizon grid
    /// under `--smoke` (nt 20 for the quadrotor, 10 for the bicycles).
    pub(super) fn config(self, smoke: bool) -> ProblemConfig {
        let mut p = match self {
            Self::Quadrotor => ProblemConfig::default_quadrotor(),
            Self::Bicycles(n) => ProblemConfig::default_bicycles(n),
        };
        if smoke {
            match &mut p {
                ProblemConfig::Quadrotor(q) => q.nt = 20,
                ProblemConfig::Bicycles(b) => b.nt = 10,
                // Experiments run the built-in problems only.
                ProblemConfig::Record(_) => {}
            }
        }
        p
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

/// The configuration of a run, built with the library ([`TrainConfig::preset`]): the
/// problem's preset with the study's mode, seed, epochs and batch, the experiment's
/// validation interval, checkpoint interval and threads, and under `--smoke` a tiny
/// network (width 8), 4 validation states, 3 epochs and a batch of 4. Studies change
/// further fields and call [`TrainConfig::validate`] again.
pub fn run_config(
    problem: ExperimentProblem,
    mode: GradMode,
    seed: u64,
    args: &ExperimentArgs,
    epochs: Option<u64>,
    batch: Option<usize>,
) -> Result<TrainConfig, Error> {
    let smoke = args.smoke;
    let mut c = TrainConfig::preset(problem.config(smoke))
        .with_mode(mode)
        .with_seed(seed);
    if smoke {
        c.network.width = 8;
        c.training.val_size = 4;
    }
    if mode == GradMode::Unrolled {
        if let Some(k) = args.unroll_k.or(smoke.then_some(5)) {
            c.gradient.unroll_k = Some(k);
        }
    }
    if let Some(e) = epochs.or(smoke.then_some(SMOKE_EPOCHS)) {
        c = c.with_epochs(e);
    }
    if let Some(b) = batch.or(smoke.then_some(4)) {
        c.training.batch = b;
    }
    c.training.val_every = if smoke { 1 } else { args.val_every };
    c.training.checkpoint_every = CHECKPOINT_EVERY;
    c.training.threads = args.threads;
    Ok(c.validate()?)
}

/// What happened to a run. Read back tagged by `status`; written with its keys in
/// alphabetical order, the tag among them (see [`RunStatus::serialize`] and the
/// [`report`](super::report) module's "Key order").
#[derive(Clone, Debug, PartialEq, Deserialize)]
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

impl Serialize for RunStatus {
    /// `{"status": "trained"}`, `{"status": "skipped"}`, or the stopped run's fields with
    /// the tag sorted among them (`measured`, `peak_bytes`, `status`, `unroll_k`): the key
    /// order of `results.json` since it was written by `json!` (see the `report` module). A
    /// derived, internally tagged `Serialize` would put `status` first.
    fn serialize<S: Serializer>(&self, serializer: S) -> Result<S::Ok, S::Error> {
        match self {
            Self::Trained | Self::Skipped => {
                let mut map = serializer.serialize_map(Some(1))?;
                let tag = if *self == Self::Trained {
                    "trained"
                } else {
                    "skipped"
                };
                map.serialize_entry("status", tag)?;
                map.end()
            }
            Self::Stopped {
                peak_bytes,
                measured,
                unroll_k,
            } => {
                let mut map = serializer.serialize_map(Some(4))?;
                map.serialize_entry("measured", measured)?;
                map.serialize_entry("peak_bytes", peak_bytes)?;
                map.serialize_entry("status", "stopped")?;
                map.serialize_entry("unroll_k", unroll_k)?;
                map.end()
            }
        }
    }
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

pub(super) const GIB: f64 = 1024.0 * 1024.0 * 1024.0;
pub(super) const MIB: f64 = 1024.0 * 1024.0;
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

fn json_value<T: Serialize>(v: &T) -> Result<Value, Error> {
    Ok(serde_json::to_value(v)?)
}

/// Reads a run directory's state against the requested configuration.
fn run_state(dir: &Path, config: &TrainConfig) -> Result<RunState, Error> {
    let summary_path = dir.join(SUMMARY_FILE);
    if summary_path.exists() {
        let text = std::fs::read(&summary_path)
            .map_err(|e| Error::input(&summary_path, format!("cannot read: {e}")))?;
        let s: Summary<TrainConfig> = serde_json::from_slice(&text).map_err(|e| {
            Error::input(
                &summary_path,
                format!("is not a training summary ({e}); remove the run directory to retrain it"),
            )
        })?;
        let diffs = config_differences(&json_value(&s.config)?, &json_value(config)?, MAY_DIFFER);
        if !diffs.is_empty() {
            let list: Vec<String> = diffs.iter().map(|d| d.field.clone()).collect();
            return Err(Error::Usage(format!(
                "{} holds a run with another configuration (differs in {}); remove it or choose another --out",
                dir.display(),
                list.join(", ")
            )));
        }
        if s.epochs_completed == config.training.epochs {
            return Ok(RunState::Done);
        }
        if s.epochs_completed > config.training.epochs {
            return Err(Error::Usage(format!(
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
            return Err(Error::Usage(format!(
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
) -> Result<RunResult, Error> {
    let config = &spec.config;
    let stopped_path = dir.join(STOPPED_FILE);
    let done = |status: RunStatus, rows: Vec<EpochMetrics>| RunResult {
        spec: spec.clone(),
        dir: dir.to_path_buf(),
        status,
        rows,
    };
    let stop = |peak: u64, measured: bool| -> Result<RunResult, Error> {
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
                .map_err(|e| Error::input(&stopped_path, format!("cannot read: {e}")))?,
        )
        .map_err(|e| Error::input(&stopped_path, format!("is damaged: {e}")))?;
        if marker.peak_bytes > cap_bytes {
            return stop(marker.peak_bytes, marker.measured);
        }
        std::fs::remove_file(&stopped_path).map_err(|e| {
            Error::runtime(format!("cannot remove {}: {e}", stopped_path.display()))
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
pub(super) fn run_all(
    experiment: &str,
    specs: &[RunSpec],
    out: &Path,
    args: &ExperimentArgs,
) -> Result<Vec<RunResult>, Error> {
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

pub(super) fn mode_name(m: GradMode) -> &'static str {
    m.name()
}

/// The seeds of a study: `0 .. --seeds` (or `0 .. default`).
pub(super) fn seeds(args: &ExperimentArgs, default: usize) -> Vec<u64> {
    (0..args.seeds.unwrap_or(default) as u64).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::tests::default_args;
    use crate::experiment::ExperimentKind;

    /// The library's configuration of a run is what `train` resolves from the same
    /// flags (the experiments configured runs through argv before).
    #[test]
    fn run_config_equals_trains_resolution_of_the_same_flags() {
        let parse = |argv: &str| match crate::cli::parse_from(argv.split_whitespace()) {
            Ok(Some(crate::cli::Cli {
                command: crate::cli::Command::Train(a),
            })) => a.resolve().unwrap(),
            other => panic!("{argv}: {other:?}"),
        };
        let args = default_args(ExperimentKind::Bicycles20);
        let c = run_config(
            ExperimentProblem::Bicycles(20),
            GradMode::Unrolled,
            2,
            &args,
            None,
            None,
        )
        .unwrap();
        assert_eq!(
            c,
            parse("host-trainer train --problem bicycles --bicycles 20 --mode unrolled --seed 2 --val-every 10 --checkpoint-every 10 --threads 0 --out x")
        );
        assert_eq!(
            (c.training.epochs, c.training.batch, c.training.lr),
            (crate::config::BICYCLES20_EPOCHS, 200, 5e-3)
        );
        assert_eq!(c.gradient.unroll_k, Some(crate::config::DEFAULT_UNROLL_K));
        // 200 × 60 × 100 × 41 × 8 bytes.
        assert_eq!(unrolled_tape_estimate(&c), 200 * 60 * 100 * 41 * 8);

        let mut smoke = default_args(ExperimentKind::Quadrotor);
        smoke.smoke = true;
        let c = run_config(
            ExperimentProblem::Quadrotor,
            GradMode::JfbK,
            1,
            &smoke,
            None,
            None,
        )
        .unwrap();
        assert_eq!(
            c,
            parse("host-trainer train --problem quadrotor --val-size 4 --width 8 --nt 20 --mode jfb-k --seed 1 --epochs 3 --batch 4 --val-every 1 --checkpoint-every 10 --threads 0 --out x")
        );
    }

    #[test]
    fn a_stopped_status_is_written_with_sorted_keys_and_read_back() {
        let stopped = RunStatus::Stopped {
            peak_bytes: 3 << 30,
            measured: false,
            unroll_k: Some(100),
        };
        let text = serde_json::to_string(&stopped).unwrap();
        assert_eq!(
            text,
            r#"{"measured":false,"peak_bytes":3221225472,"status":"stopped","unroll_k":100}"#
        );
        assert_eq!(serde_json::from_str::<RunStatus>(&text).unwrap(), stopped);
        assert_eq!(
            serde_json::to_string(&RunStatus::Skipped).unwrap(),
            r#"{"status":"skipped"}"#
        );
    }
}

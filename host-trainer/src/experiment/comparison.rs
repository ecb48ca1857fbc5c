//! `quadrotor`, `bicycles5`, `bicycles20`: the gradient modes trained side by side on
//! one problem, `--seeds` seeds each, and every trained controller compared with the
//! open-loop optimum on the reference states (see the [parent module](super)).

use std::path::Path;

use controller_core::fixed_point::Method;
use serde::{Deserialize, Serialize};

use super::report::{
    band_over_runs, final_val, machine_description, mean_fp_iters, seconds_per_epoch, show_opt,
    write_results, Budget, Machine, Spread,
};
use super::runs::run_config;
use super::runs::{
    mode_name, run_all, seeds, ExperimentProblem, RunResult, RunSpec, RunStatus, MIB,
};
use super::ExperimentArgs;
use crate::commands::evaluate_costs;
use crate::config::{self, GradMode, ProblemConfig, TrainConfig};
use crate::engine::optimal::{open_loop_optimum, OpenLoopSettings};
use crate::error::Error;
use crate::metrics::EpochMetrics;
use host_support::atomic::write_json_atomic;
use host_support::figure::{self as plot, Axes, BandPanel, BandSeries};
use host_support::states::StateSet;

// ---------------------------------------------------------------------------------------
// results.json
// ---------------------------------------------------------------------------------------

// Every record's fields are in alphabetical order, the key order of the files since they
// were written by `json!` (see the `report` module's "Key order").

/// `results.json` of a comparison.
#[derive(Clone, Debug, Serialize)]
pub struct ComparisonResults {
    /// The budget of the runs (seed 0's first mode's configuration).
    pub budget: Budget,
    /// The experiment kind: `quadrotor`, `bicycles5` or `bicycles20`.
    pub experiment: &'static str,
    /// The figure, relative to `--out`.
    pub figure: String,
    /// The machine.
    pub machine: Machine,
    /// Per gradient mode, aggregated over seeds.
    pub modes: Vec<ModeSummary>,
    /// The problem: `quadrotor`, `5 bicycles`, …
    pub problem: String,
    /// The open-loop reference.
    pub reference: ReferenceSummary,
    /// Per run.
    pub runs: Vec<RunRecord>,
}

/// The open-loop reference in `results.json` (its costs are in `reference.json`).
#[derive(Clone, Debug, Serialize)]
pub struct ReferenceSummary {
    /// The optimizer's iteration cap.
    pub max_iter: usize,
    /// Mean optimal cost J̄_optimal over the reference states.
    pub mean_optimal_cost: f64,
    /// Number of reference states.
    pub states: usize,
    /// Solves that stopped at the iteration cap.
    pub unconverged: usize,
}

/// One gradient mode over its seeds; the spreads are over the finished runs (the gap
/// over all runs, a stopped run's gap being left out as not finite).
#[derive(Clone, Debug, Serialize)]
pub struct ModeSummary {
    /// Final validation loss.
    pub final_val_loss: Option<Spread>,
    /// Runs that finished their epochs.
    pub finished: usize,
    /// Most fixed-point iterations of a solve, over every epoch of every finished run.
    pub fp_iters_max: Option<u64>,
    /// Mean fixed-point iterations per solve (each run's mean over its epochs).
    pub fp_iters_mean: Option<Spread>,
    /// Gap to the open-loop optimum, `100 · (J̄_learned − J̄_optimal) / J̄_optimal`.
    pub gap_percent: Option<Spread>,
    /// Solves that hit max_iter, summed over every epoch of every finished run.
    pub max_iter_hits: u64,
    /// The gradient mode.
    pub mode: &'static str,
    /// The notes of the table row (K, stopped runs, max_iter hits).
    pub notes: Vec<String>,
    /// Largest peak heap of an epoch, bytes.
    pub peak_heap_bytes: Option<u64>,
    /// Runs (seeds) of the mode.
    pub seeds: usize,
    /// Total wall time of a run, seconds.
    pub total_wall_time_s: Option<Spread>,
    /// Total work units (VJPs through T) of a run.
    pub total_work_units: Option<Spread>,
}

/// One run; the metrics are `null` (or NaN, written as `null`) for a run stopped before
/// training.
#[derive(Clone, Debug, Serialize)]
pub struct RunRecord {
    /// Epochs completed.
    pub epochs: Option<u64>,
    /// Training loss of the last epoch.
    pub final_train_loss: Option<f64>,
    /// The last finite validation loss.
    pub final_val_loss: f64,
    /// Most fixed-point iterations of a solve over the epochs.
    pub fp_iters_max: Option<u64>,
    /// Mean over the epochs of the mean fixed-point iterations per solve.
    pub fp_iters_mean: f64,
    /// Gap to the open-loop optimum, percent.
    pub gap_percent: f64,
    /// J̄_learned: mean closed-loop cost of the deployed law on the reference states.
    pub learned_reference_cost: f64,
    /// Solves that hit max_iter, summed over the epochs.
    pub max_iter_hits: u64,
    /// The gradient mode.
    pub mode: &'static str,
    /// The "stopped: …" note of a stopped run.
    pub note: Option<String>,
    /// Largest peak heap of an epoch, bytes.
    pub peak_heap_bytes: Option<u64>,
    /// The run's directory name under `runs/`.
    pub run: String,
    /// Median seconds per epoch.
    pub seconds_per_epoch: f64,
    /// The seed.
    pub seed: u64,
    /// What happened to the run.
    pub status: RunStatus,
    /// Wall time at the last epoch, seconds.
    pub total_wall_time_s: Option<f64>,
    /// Work units at the last epoch.
    pub total_work_units: Option<u64>,
}

// ---------------------------------------------------------------------------------------
// Configuration
// ---------------------------------------------------------------------------------------

/// The configuration of one run: `train`'s own resolution of the problem's flags with
/// the mode, the seed and the experiment's overrides (the parent module's "Resuming").
fn train_config(
    args: &ExperimentArgs,
    problem: ExperimentProblem,
    mode: GradMode,
    seed: u64,
) -> Result<TrainConfig, Error> {
    run_config(problem, mode, seed, args, args.epochs, args.batch)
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
fn reference_states(config: &TrainConfig, count: usize) -> Result<StateSet, Error> {
    let t = &config.training;
    let all = config.problem.sample(t.val_size, t.val_seed)?;
    let k = count.min(all.len()).max(1);
    Ok(StateSet::from_flat(all.dim(), all.as_flat()[..k * all.dim()].to_vec()).unwrap_or(all))
}

/// Solves (or reads from `DIR/reference.json`) the open-loop optima of `states`.
fn reference(
    out: &Path,
    problem: &ProblemConfig,
    states: &StateSet,
    smoke: bool,
) -> Result<Reference, Error> {
    let path = out.join("reference.json");
    let max_iter = if smoke {
        200
    } else {
        config::DEFAULT_OPTIMAL_MAX_ITERS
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
        tolerance: config::DEFAULT_OPTIMAL_TOL,
        max_iter,
        ..OpenLoopSettings::default()
    };
    let rows = states.to_rows();
    let solutions: Vec<_> = {
        use rayon::prelude::*;
        rows.par_iter()
            .map(|x0| open_loop_optimum(&model, x0, None, &settings))
            .collect::<Result<_, _>>()
            .map_err(|e| Error::runtime(format!("the open-loop reference failed: {e}")))?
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
fn learned_cost(dir: &Path, states: &StateSet) -> Result<f64, Error> {
    let path = dir.join(crate::metrics::WEIGHTS_FILE);
    let (header, params) =
        crate::export::load_weights_json(&path).map_err(|e| Error::input(&path, e.to_string()))?;
    let costs = evaluate_costs(&header, &params, states, header.solver, Method::Gradient)?;
    Ok(costs.iter().sum::<f64>() / costs.len().max(1) as f64)
}

// ---------------------------------------------------------------------------------------
// The study
// ---------------------------------------------------------------------------------------

/// Runs the comparison on `problem` into `--out`.
pub fn run(args: &ExperimentArgs, problem: ExperimentProblem) -> Result<(), Error> {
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
            let config = train_config(args, problem, mode, seed)?;
            specs.push(RunSpec {
                label,
                problem,
                mode,
                seed,
                config,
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
        Budget::of(args, &specs[0].config).markdown(),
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
            per_run.push(RunRecord {
                epochs: last.map(|l| l.epoch),
                final_train_loss: last.map(|l| l.train_loss),
                final_val_loss: final_val(&r.rows),
                fp_iters_max: r.rows.iter().map(|l| l.fp_iters_max).max(),
                fp_iters_mean: mean_fp_iters(&r.rows),
                gap_percent: gap,
                learned_reference_cost: learned,
                max_iter_hits: r.rows.iter().map(|l| l.max_iter_hits).sum(),
                mode: mode_name(mode),
                note: r.note(),
                peak_heap_bytes: r.rows.iter().map(|l| l.peak_heap_bytes).max(),
                run: r.spec.label.clone(),
                seconds_per_epoch: seconds_per_epoch(&r.rows),
                seed: r.spec.seed,
                status: r.status.clone(),
                total_wall_time_s: last.map(|l| l.wall_time_s),
                total_work_units: last.map(|l| l.work_units),
            });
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
        per_mode.push(ModeSummary {
            final_val_loss: val,
            finished: finished.len(),
            fp_iters_max: fp_max,
            fp_iters_mean: fp_mean,
            gap_percent: gap,
            max_iter_hits: hits,
            mode: mode_name(mode),
            notes,
            peak_heap_bytes: peak,
            seeds: runs.len(),
            total_wall_time_s: wall,
            total_work_units: work,
        });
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
    let doc = ComparisonResults {
        budget: Budget::of(args, &specs[0].config),
        experiment: name,
        figure: format!("figures/{name}.png"),
        machine: machine_description(),
        modes: per_mode,
        problem: problem.describe(),
        reference: ReferenceSummary {
            max_iter: reference.max_iter,
            mean_optimal_cost: opt_mean,
            states: reference.states,
            unconverged: reference.unconverged,
        },
        runs: per_run,
    };
    write_results(&args.out, &doc, &md)?;
    if !args.quiet {
        eprintln!(
            "{name}: wrote {0}/figures/{name}.png, {0}/results.json and {0}/results.md",
            args.out.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::report::tests::{assert_sorted_keys, sample_budget};

    #[test]
    fn results_serialise_with_sorted_keys() {
        let spread = Spread::of([1.0, 3.0]);
        let results = ComparisonResults {
            budget: sample_budget(),
            experiment: "bicycles5",
            figure: "figures/bicycles5.png".to_owned(),
            machine: machine_description(),
            modes: vec![ModeSummary {
                final_val_loss: spread,
                finished: 1,
                fp_iters_max: Some(5),
                fp_iters_mean: spread,
                gap_percent: None,
                max_iter_hits: 0,
                mode: "jfb",
                notes: vec!["K = 5".to_owned()],
                peak_heap_bytes: Some(1 << 20),
                seeds: 2,
                total_wall_time_s: spread,
                total_work_units: spread,
            }],
            problem: "5 bicycles".to_owned(),
            reference: ReferenceSummary {
                max_iter: 200,
                mean_optimal_cost: 1.5,
                states: 3,
                unconverged: 0,
            },
            runs: vec![RunRecord {
                epochs: Some(3),
                final_train_loss: Some(2.0),
                final_val_loss: f64::NAN,
                fp_iters_max: Some(5),
                fp_iters_mean: 3.5,
                gap_percent: 12.0,
                learned_reference_cost: 1.7,
                max_iter_hits: 0,
                mode: "unrolled",
                note: None,
                peak_heap_bytes: None,
                run: "unrolled-s0".to_owned(),
                seconds_per_epoch: 0.1,
                seed: 0,
                status: RunStatus::Stopped {
                    peak_bytes: 1 << 34,
                    measured: true,
                    unroll_k: Some(5),
                },
                total_wall_time_s: None,
                total_work_units: Some(10),
            }],
        };
        assert_sorted_keys(&results);
    }
}

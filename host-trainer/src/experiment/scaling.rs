//! `scaling`: jfb and implicit on N = 5 … 100 bicycles for a fixed budget of epochs:
//! seconds per epoch, peak heap and the validation loss after the budget, against N.

use serde::Serialize;

use super::report::{
    final_val, machine_description, mean_fp_iters, seconds_per_epoch, show_opt, write_results,
    Budget, Machine, Spread,
};
use super::runs::run_config;
use super::runs::{
    mode_name, run_all, seeds, ExperimentProblem, RunResult, RunSpec, MIB, SMOKE_EPOCHS,
};
use super::ExperimentArgs;
use crate::config::{GradMode, TrainConfig};
use crate::error::Error;
use host_support::figure::{self as plot, Axes, BandPanel, BandSeries};

/// Default bicycle counts of the scaling study.
pub const DEFAULT_SCALING_COUNTS: [usize; 5] = [5, 10, 20, 50, 100];
/// Default epoch budget of the scaling study.
pub const DEFAULT_SCALING_EPOCHS: u64 = 20;
/// Default training-set size of the scaling study.
pub const DEFAULT_SCALING_BATCH: usize = 50;
/// Validation-set size of the scaling study.
pub const SCALING_VAL_SIZE: usize = 100;

// Every record's fields are in alphabetical order, the key order of the files since they
// were written by `json!` (see the `report` module's "Key order").

/// `results.json` of `scaling`.
#[derive(Clone, Debug, Serialize)]
pub struct ScalingResults {
    /// The budget of the runs (the first run's configuration).
    pub budget: Budget,
    /// `scaling`.
    pub experiment: &'static str,
    /// The figure, relative to `--out`.
    pub figure: &'static str,
    /// The machine.
    pub machine: Machine,
    /// One row per (mode, N), in the order of the table.
    pub rows: Vec<ScalingRow>,
}

/// One (mode, N) of `scaling`, over the finished runs (seeds).
#[derive(Clone, Debug, Serialize)]
pub struct ScalingRow {
    /// N, the number of bicycles (state dimension 4N, control dimension 2N).
    pub bicycles: usize,
    /// Most fixed-point iterations of a solve.
    pub fp_iters_max: Option<u64>,
    /// Mean fixed-point iterations per solve.
    pub fp_iters_mean: Option<Spread>,
    /// Solves that hit max_iter.
    pub max_iter_hits: u64,
    /// The gradient mode.
    pub mode: &'static str,
    /// The notes of the table row (stopped runs, max_iter hits).
    pub notes: Vec<String>,
    /// Peak heap of a run, MiB.
    pub peak_heap_mib: Option<Spread>,
    /// Median seconds per epoch of a run.
    pub seconds_per_epoch: Option<Spread>,
    /// The validation loss after the budget.
    pub val_loss: Option<Spread>,
}

/// The configuration of one run: `train`'s own resolution of N bicycles' flags with the
/// mode, the seed, the study's budget and, outside `--smoke`, its validation set scored
/// once, after the budget.
#[allow(clippy::too_many_arguments)]
fn train_config(
    args: &ExperimentArgs,
    problem: ExperimentProblem,
    mode: GradMode,
    seed: u64,
    epochs: u64,
    batch: usize,
) -> Result<TrainConfig, Error> {
    let val = if args.smoke { 4 } else { SCALING_VAL_SIZE };
    let mut c = run_config(problem, mode, seed, args, Some(epochs), Some(batch))?;
    // The study follows one network over the whole state at every N (what the method
    // costs as n grows), so N = 100, whose preset shares one network over its circles,
    // runs the recipe of the presets without blocks.
    if c.network.shared {
        let whole = crate::config::preset(crate::config::ProblemKind::Bicycles, 5);
        c.network.shared = false;
        c.training.lr = whole.lr;
        c.training.resample = whole.resample;
    }
    if !args.smoke {
        // Validate only at the end of the budget.
        c = c.with_validation(val, epochs);
    }
    Ok(c.validate()?)
}

/// Runs the scaling study into `--out`.
pub fn run(args: &ExperimentArgs) -> Result<(), Error> {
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
    let mut specs = Vec::new();
    for &n in &counts {
        let problem = ExperimentProblem::Bicycles(n);
        for &mode in &modes {
            for &seed in &seeds {
                let label = format!("n{n}-{}-s{seed}", mode_name(mode));
                let config = train_config(args, problem, mode, seed, epochs, batch)?;
                specs.push(RunSpec {
                    label,
                    problem,
                    mode,
                    seed,
                    config,
                });
            }
        }
    }
    let results = run_all("scaling", &specs, &args.out, args)?;
    let mut md = format!(
        "# Scaling with the number of bicycles\n\n{} epochs per run, batch {batch}, validation set {} (scored after the last epoch), width {}, the bicycle presets otherwise (lr 3e-3, except 5e-3 at N = 20), one network over the whole state at every N{}.\n\n",
        epochs,
        specs[0].config.training.val_size,
        specs[0].config.network.width,
        if args.smoke { " — **smoke budget**" } else { "" },
    );
    md.push_str("| N | n | m | mode | seconds per epoch | peak heap (MiB) | validation loss after the budget | fixed-point iterations mean / max | notes |\n|---|---|---|---|---|---|---|---|---|\n");
    let mut rows = Vec::new();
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
            rows.push(ScalingRow {
                bicycles: n,
                fp_iters_max: fpx,
                fp_iters_mean: fpm,
                max_iter_hits: hits,
                mode: mode_name(mode),
                notes,
                peak_heap_mib: peak,
                seconds_per_epoch: spe,
                val_loss: val,
            });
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
    let doc = ScalingResults {
        budget: Budget::of(args, &specs[0].config),
        experiment: "scaling",
        figure: "figures/scaling.png",
        machine: machine_description(),
        rows,
    };
    write_results(&args.out, &doc, &md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::report::tests::{assert_sorted_keys, sample_budget};

    #[test]
    fn every_count_runs_one_network_over_the_whole_state() {
        let args = crate::experiment::tests::default_args(crate::cli::ExperimentKind::Scaling);
        let at = |n| {
            train_config(
                &args,
                ExperimentProblem::Bicycles(n),
                GradMode::Jfb,
                0,
                20,
                50,
            )
            .unwrap()
        };
        // 100 bicycles' preset shares one network over the circles; the study does not.
        let c = at(100);
        assert!(!c.network.shared);
        assert_eq!((c.training.lr, c.training.resample), (3e-3, false));
        assert_eq!(
            c,
            TrainConfig {
                problem: c.problem.clone(),
                ..at(50)
            }
            .with_seed(0)
        );
        assert_eq!(at(20).training.lr, 5e-3);
    }

    #[test]
    fn results_serialise_with_sorted_keys() {
        let spread = Spread::of([1.0, 3.0]);
        assert_sorted_keys(&ScalingResults {
            budget: sample_budget(),
            experiment: "scaling",
            figure: "figures/scaling.png",
            machine: machine_description(),
            rows: vec![ScalingRow {
                bicycles: 5,
                fp_iters_max: Some(3),
                fp_iters_mean: spread,
                max_iter_hits: 0,
                mode: "jfb",
                notes: Vec::new(),
                peak_heap_mib: spread,
                seconds_per_epoch: None,
                val_loss: spread,
            }],
        });
    }
}

//! `cosine`: jfb training on the quadrotor and 5 bicycles with the cosine between the
//! jfb and the implicit gradient measured every `--cosine-every` epochs on the training
//! batch: the descent check of the paper's theorem (the implicit gradient is the loss's
//! exact gradient, so a positive cosine makes the jfb direction a descent direction).

use serde::Serialize;

use super::report::{
    band_over_runs, final_val, machine_description, show_opt, write_results, Budget, Machine,
    Spread,
};
use super::runs::run_config;
use super::runs::{run_all, seeds, ExperimentProblem, RunResult, RunSpec};
use super::ExperimentArgs;
use crate::config::{GradMode, TrainConfig};
use crate::error::Error;
use crate::metrics::EpochMetrics;
use host_support::figure::{self as plot, Axes, BandPanel};

// Every record's fields are in alphabetical order, the key order of the files since they
// were written by `json!` (see the `report` module's "Key order").

/// `results.json` of `cosine`.
#[derive(Clone, Debug, Serialize)]
pub struct CosineResults {
    /// The budget of the runs (the first run's configuration).
    pub budget: Budget,
    /// `cosine`.
    pub experiment: &'static str,
    /// The figure, relative to `--out`.
    pub figure: &'static str,
    /// The machine.
    pub machine: Machine,
    /// One row per problem.
    pub rows: Vec<CosineRow>,
}

/// The cosines of one problem, over its runs (seeds) and measured epochs.
#[derive(Clone, Debug, Serialize)]
pub struct CosineRow {
    /// cos(jfb gradient, implicit gradient) over every measurement.
    pub cosine: Option<Spread>,
    /// The final validation loss of a run.
    pub final_val_loss: Option<Spread>,
    /// The last measured cosine of a run.
    pub last: Option<Spread>,
    /// Number of measurements.
    pub measured: usize,
    /// Measurements with a positive cosine (jfb a descent direction).
    pub positive: usize,
    /// The problem: `quadrotor`, `5 bicycles`.
    pub problem: String,
}

/// The configuration of one run: `train`'s own resolution of the problem's flags with
/// jfb, the seed, the experiment's overrides and the cosine measured every
/// `--cosine-every` epochs.
fn train_config(
    args: &ExperimentArgs,
    problem: ExperimentProblem,
    seed: u64,
) -> Result<TrainConfig, Error> {
    let mut c = run_config(problem, GradMode::Jfb, seed, args, args.epochs, args.batch)?;
    c.gradient.cosine_every = args.cosine_every;
    Ok(c.validate()?)
}

/// Runs the cosine study into `--out`.
pub fn run(args: &ExperimentArgs) -> Result<(), Error> {
    let problems = [ExperimentProblem::Quadrotor, ExperimentProblem::Bicycles(5)];
    let seeds = seeds(args, 1);
    let mut specs = Vec::new();
    for &problem in &problems {
        for &seed in &seeds {
            let label = format!("{}-jfb-s{seed}", problem.key());
            let config = train_config(args, problem, seed)?;
            specs.push(RunSpec {
                label,
                problem,
                mode: GradMode::Jfb,
                seed,
                config,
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
    let mut cosine_rows = Vec::new();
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
        cosine_rows.push(CosineRow {
            cosine: s,
            final_val_loss: val,
            last,
            measured: all.len(),
            positive,
            problem: problem.describe(),
        });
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
    let doc = CosineResults {
        budget: Budget::of(args, &specs[0].config),
        experiment: "cosine",
        figure: "figures/cosine.png",
        machine: machine_description(),
        rows: cosine_rows,
    };
    write_results(&args.out, &doc, &md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::experiment::report::tests::{assert_sorted_keys, sample_budget};

    #[test]
    fn results_serialise_with_sorted_keys() {
        let spread = Spread::of([0.5, 0.9]);
        assert_sorted_keys(&CosineResults {
            budget: sample_budget(),
            experiment: "cosine",
            figure: "figures/cosine.png",
            machine: machine_description(),
            rows: vec![CosineRow {
                cosine: spread,
                final_val_loss: None,
                last: spread,
                measured: 3,
                positive: 3,
                problem: "quadrotor".to_owned(),
            }],
        });
    }
}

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
//! # Modules
//!
//! | module | what it holds |
//! |---|---|
//! | `mod.rs` (this one) | the flags ([`ExperimentArgs`]), their validation, the dispatch to a study |
//! | [`runs`] | the problems, a run's synthetic `train` command line, training, resuming or skipping a run in `DIR/runs/` |
//! | [`report`] | spreads over seeds ([`report::Spread`]), figure bands ([`report::band_over_runs`]), the budget and machine records, writing `results.json`/`results.md` |
//! | [`comparison`] | `quadrotor`, `bicycles5`, `bicycles20`: the gradient modes against each other and against the open-loop reference |
//! | [`scaling`] | `scaling`: cost and quality against the number of bicycles |
//! | [`cosine`] | `cosine`: the jfb/implicit gradient cosine during jfb training |
//! | [`fixed_point`] | `fixed-point`: the work per control solve of each solver variant |
//! | [`newton`] | the safeguarded Newton control solve the `fixed-point` study compares |
//!
//! Each study's `results.json` is one `#[derive(Serialize)]` struct of its module
//! ([`comparison::ComparisonResults`], [`scaling::ScalingResults`],
//! [`cosine::CosineResults`], [`fixed_point::FixedPointResults`]).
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
//! Every run is configured through the library: each study's `train_config` starts from
//! [`runs::run_config`], the problem's [`TrainConfig::preset`](crate::config::TrainConfig::preset)
//! with the study's mode, seed, budget and the experiment's flags (a test checks that it
//! equals what `host-trainer train` resolves from the same flags). Every run checkpoints
//! every 10 epochs. Rerunning the same
//! command skips every finished run (its `summary.json` reports the requested epochs
//! with the same configuration), resumes every unfinished one from its checkpoint, and
//! redraws the figures and tables; a run that was stopped by the memory cap stays
//! stopped while its recorded peak exceeds the cap.
//!
//! # The reference
//!
//! The reproduction experiments compare each trained controller with the open-loop
//! optimum ([`open_loop_optimum`](crate::engine::optimal::open_loop_optimum), direct
//! shooting on the same discrete problem) on the first `--reference-states` (default
//! 100, to bound the cost) states of seed 0's validation set: the gap is `100 · (J̄_learned − J̄_optimal) / J̄_optimal`, where
//! `J̄_learned` is the mean closed-loop cost of the deployed control law
//! ([`evaluate_costs`](crate::commands::evaluate_costs)) on the same states.
//!
//! # `--smoke`
//!
//! A budget of seconds (3 epochs, batch and validation sets of 4, width 8, short
//! horizons in steps, a few reference states, unrolled K = 5) that runs every code path
//! of the full experiment: training, resume/skip, the reference, the figures and tables.
//! CI runs every kind with it.

pub mod comparison;
pub mod cosine;
pub mod fixed_point;
pub mod newton;
pub mod report;
pub mod runs;
pub mod scaling;

use crate::commands;
use crate::config::{self, GradMode};
use crate::error::Error;
use runs::ExperimentProblem;

pub use crate::cli::{
    ExperimentArgs, ExperimentKind, DEFAULT_MAX_HEAP_GIB, DEFAULT_REFERENCE_STATES,
};

/// `experiment`: runs the chosen experiment into `--out`.
pub fn run_experiment(args: ExperimentArgs) -> Result<(), Error> {
    validate(&args)?;
    fixed_point::check_trained(args.trained.as_deref())?;
    commands::configure_threads(args.threads)?;
    host_support::guard::check_output_dir("out", &args.out, &["results.json", "results.md"])?;
    host_support::atomic::ensure_dir(&args.out)?;
    host_support::atomic::ensure_dir(&args.out.join("figures"))?;
    match args.kind {
        ExperimentKind::Quadrotor => comparison::run(&args, ExperimentProblem::Quadrotor),
        ExperimentKind::Bicycles5 => comparison::run(&args, ExperimentProblem::Bicycles(5)),
        ExperimentKind::Bicycles20 => comparison::run(&args, ExperimentProblem::Bicycles(20)),
        ExperimentKind::Scaling => scaling::run(&args),
        ExperimentKind::Cosine => cosine::run(&args),
        ExperimentKind::FixedPoint => fixed_point::run(&args),
    }
}

fn validate(args: &ExperimentArgs) -> Result<(), Error> {
    let bad = |flag: &str, v: String, req: &str| {
        Err(Error::Usage(format!(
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
        if let Some(bad_n) = c.iter().find(|&&n| n == 0 || n > config::BIKE_MAX_COUNT) {
            return bad(
                "counts",
                bad_n.to_string(),
                &format!(
                    "every number of bicycles must be between 1 and {}",
                    config::BIKE_MAX_COUNT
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
        return Err(Error::Usage(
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
    // The upper limits of the counts (issue 25: --seeds 2⁶⁴−1 panicked with "capacity
    // overflow", 2³² aborted on a 103 GB allocation).
    use crate::cli::count_limit;
    use controller_core::limits;
    if let Some(s) = args.seeds {
        count_limit("seeds", &limits::SEEDS, s)?;
    }
    if let Some(e) = args.epochs {
        count_limit("epochs", &limits::EPOCHS, e)?;
    }
    if let Some(k) = args.unroll_k {
        count_limit("unroll-k", &crate::config::UNROLL_K_LIMIT, k)?;
    }
    if let Some(b) = args.batch {
        count_limit("batch", &limits::STATE_COUNT, b)?;
    }
    count_limit("val-every", &limits::EPOCH_INTERVAL, args.val_every)?;
    count_limit("cosine-every", &limits::EPOCH_INTERVAL, args.cosine_every)?;
    count_limit(
        "reference-states",
        &limits::STATE_COUNT,
        args.reference_states,
    )?;
    count_limit("fp-states", &limits::STATE_COUNT, args.fp_states)?;
    count_limit("threads", &limits::THREADS, args.threads)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The flags of `experiment KIND --out x --quiet` with every default.
    pub(super) fn default_args(kind: ExperimentKind) -> ExperimentArgs {
        ExperimentArgs {
            kind,
            out: std::path::PathBuf::from("x"),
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
    fn bad_flags_are_usage_errors() {
        let mut args = ExperimentArgs {
            seeds: Some(0),
            smoke: true,
            ..default_args(ExperimentKind::Scaling)
        };
        assert!(matches!(validate(&args).unwrap_err(), Error::Usage(_)));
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

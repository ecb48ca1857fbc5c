//! The bodies of the subcommands, and the run-directory helpers the training engine uses.
//!
//! `sample` is complete. `train`, `grad`, `eval`, `optimal` and `bench` validate their
//! flags and inputs (so that bad input already gets its clear message and exit code 2)
//! and then return [`CliError::Runtime`] "not wired yet": the training engine
//! (`src/engine/`, `src/network/`) replaces the marked tail of each body.
//!
//! What the engine plugs in, per command:
//!
//! - [`run_train`]: after the checks, with `config` (a [`TrainConfig`]) and `resume`
//!   (`Option<Checkpoint<TrainConfig>>`):
//!   1. [`create_run_dir`]; the training set = [`sample_initial_states`]`(&config.problem,
//!      batch, seed)`, the validation set = the same with `val_size` and `val_seed`;
//!   2. per epoch: [`reset_peak`](crate::alloc_counter::reset_peak), the epoch, an
//!      [`EpochMetrics`](crate::metrics::EpochMetrics) row with
//!      [`peak_bytes`](crate::alloc_counter::peak_bytes),
//!      [`Schedule::step_adam`](crate::optim::Schedule::step_adam),
//!      [`write_metrics_csv`](crate::metrics::write_metrics_csv),
//!      [`EpochProgress::epoch_done`](crate::progress::EpochProgress::epoch_done), and every
//!      `checkpoint_every` epochs (and after the last) [`Checkpoint::save`];
//!   3. at the end: `weights.json`, `controller.blob`,
//!      [`loss_figure`](crate::plot::loss_figure) to `figures/loss.png`, and
//!      [`Summary::write`](crate::metrics::Summary::write).
//! - [`run_grad`]: load the weights, check `states.dim()` against them, compute and write
//!   the gradient with [`write_json_atomic`](crate::atomic::write_json_atomic).
//! - [`run_eval`], [`run_optimal`]: per-state costs in input order, written atomically.
//! - [`run_bench`]: the kernel benchmarks.

use std::f64::consts::{PI, TAU};
use std::path::Path;

use crate::atomic::ensure_dir;
use crate::checkpoint::{Checkpoint, CHECKPOINT_FILE};
use crate::cli::{
    BenchArgs, EvalArgs, GradArgs, OptimalArgs, ProblemConfig, SampleArgs, TrainArgs, TrainConfig,
};
use crate::error::CliError;
use crate::metrics::{FIGURES_DIR, METRICS_FILE};
use crate::states::{read_states, read_states_any_dim, sample_states, write_states, StateSet};

/// The error of a command whose engine is not plugged in yet.
fn not_wired(command: &str) -> CliError {
    CliError::Runtime(format!(
        "`{command}` is not wired yet: the training engine is still being written (the flags and inputs were checked and are valid)"
    ))
}

/// The mean and standard deviation of each state coordinate under the problem's initial
/// distribution ρ (PROBLEMS.md):
///
/// - quadrotor: mean 0; std `init_std` (0.1) for position and Euler angles z[0..6], 0 for
///   the velocities z[6..12];
/// - bicycles: for bicycle i of N, θᵢ = 2πi/N, start sᵢ = R(cos θᵢ, sin θᵢ), goal
///   gᵢ = R(cos(θᵢ + π + π/(4N)), sin(θᵢ + π + π/(4N))); mean (sᵢ, atan2(gᵢ − sᵢ),
///   ‖gᵢ − sᵢ‖/T), std `init_std` (0.05) for each of the four.
///
/// (To be replaced by the model's own method in controller-core once it has one.)
pub fn initial_distribution(problem: &ProblemConfig) -> (Vec<f64>, Vec<f64>) {
    match problem {
        ProblemConfig::Quadrotor(q) => {
            let mean = vec![0.0; 12];
            let std = (0..12)
                .map(|i| if i < 6 { q.init_std } else { 0.0 })
                .collect();
            (mean, std)
        }
        ProblemConfig::Bicycles(b) => {
            let n = b.count as f64;
            let mut mean = Vec::with_capacity(4 * b.count);
            for i in 0..b.count {
                let theta = TAU * i as f64 / n;
                let (sx, sy) = (b.radius * theta.cos(), b.radius * theta.sin());
                let phi = theta + PI + PI / (4.0 * n);
                let (gx, gy) = (b.radius * phi.cos(), b.radius * phi.sin());
                let (dx, dy) = (gx - sx, gy - sy);
                mean.extend_from_slice(&[sx, sy, dy.atan2(dx), dx.hypot(dy) / b.horizon]);
            }
            let std = vec![b.init_std; 4 * b.count];
            (mean, std)
        }
    }
}

/// Draws `count` initial states of `problem` from `seed` (see [`initial_distribution`]).
pub fn sample_initial_states(
    problem: &ProblemConfig,
    count: usize,
    seed: u64,
) -> Result<StateSet, CliError> {
    let (mean, std) = initial_distribution(problem);
    // The distribution comes from validated flags, so a failure here is a bug, but it is
    // reported as an error rather than a panic.
    sample_states(&mean, &std, count, seed).map_err(|e| CliError::Runtime(e.to_string()))
}

/// Uses `threads` worker threads for rayon's global pool (0 keeps rayon's default, one per
/// core). Call it once, before any parallel work.
pub fn configure_threads(threads: usize) -> Result<(), CliError> {
    if threads == 0 {
        return Ok(());
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| CliError::Runtime(format!("cannot start {threads} worker threads: {e}")))
}

/// Checks the output directory of `train` before any work: without `--resume` it must not
/// already hold a run (so that a finished run is never overwritten by accident); with
/// `--resume` it must hold a checkpoint (checked by [`load_resume_checkpoint`]).
pub fn check_run_dir(out: &Path, resume: bool) -> Result<(), CliError> {
    if out.exists() && !out.is_dir() {
        return Err(CliError::Usage(format!(
            "--out {} is a file, not a directory; choose a directory for the run's outputs",
            out.display()
        )));
    }
    if !resume {
        let existing: Vec<&str> = [CHECKPOINT_FILE, METRICS_FILE]
            .into_iter()
            .filter(|f| out.join(f).exists())
            .collect();
        if !existing.is_empty() {
            return Err(CliError::Usage(format!(
                "--out {} already holds a training run ({}); add --resume to continue it, or choose another --out directory",
                out.display(),
                existing.join(", ")
            )));
        }
    }
    Ok(())
}

/// Creates the run directory and its `figures/` sub-directory.
pub fn create_run_dir(out: &Path) -> Result<(), CliError> {
    ensure_dir(out)?;
    ensure_dir(&out.join(FIGURES_DIR))?;
    Ok(())
}

/// Loads the checkpoint of a run to resume and checks it against `config`: same
/// configuration (except [`TrainConfig::RESUME_MAY_DIFFER`]), and fewer epochs done than
/// requested.
pub fn load_resume_checkpoint(
    out: &Path,
    config: &TrainConfig,
) -> Result<Checkpoint<TrainConfig>, CliError> {
    let ckpt =
        Checkpoint::<TrainConfig>::load_for_resume(out, config, TrainConfig::RESUME_MAY_DIFFER)?;
    if ckpt.epoch >= config.training.epochs {
        return Err(CliError::Usage(format!(
            "the checkpoint in {} has already completed {} of the {} requested epochs; pass a larger --epochs to train further",
            out.display(),
            ckpt.epoch,
            config.training.epochs
        )));
    }
    Ok(ckpt)
}

/// `train`: checks the flags, the output directory and (with `--resume`) the checkpoint.
pub fn run_train(args: TrainArgs) -> Result<(), CliError> {
    let config = args.resolve()?;
    check_run_dir(&args.out, args.resume)?;
    let _resume = if args.resume {
        Some(load_resume_checkpoint(&args.out, &config)?)
    } else {
        None
    };
    configure_threads(config.training.threads)?;
    // ---- Engine: replace from here (see the module documentation). ----
    Err(not_wired("train"))
}

/// Checks that a weights file exists and is readable (its content is the engine's).
fn check_readable(path: &Path, what: &str) -> Result<(), CliError> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(_) => Err(CliError::input(
            path,
            format!("is not a file; pass the {what}"),
        )),
        Err(e) => Err(CliError::input(
            path,
            format!("cannot read the {what}: {e}"),
        )),
    }
}

/// `grad`: checks the flags, the weights file and the states file.
pub fn run_grad(args: GradArgs) -> Result<(), CliError> {
    let _solver = args.solver.overrides()?;
    let _gradient = args.gradient.resolve(0)?;
    check_readable(
        &args.weights,
        "weights file (DIR/weights.json of a training run)",
    )?;
    let _states = read_states_any_dim(&args.states)?;
    configure_threads(args.threads)?;
    // ---- Engine: load the weights, check `_states.dim()` against them, compute. ----
    Err(not_wired("grad"))
}

/// `eval`: checks the flags, the weights file and the states file.
pub fn run_eval(args: EvalArgs) -> Result<(), CliError> {
    let _solver = args.solver.overrides()?;
    check_readable(
        &args.weights,
        "weights file (DIR/weights.json of a training run)",
    )?;
    let _states = read_states_any_dim(&args.states)?;
    configure_threads(args.threads)?;
    // ---- Engine: load the weights, check `_states.dim()` against them, evaluate. ----
    Err(not_wired("eval"))
}

/// `optimal`: checks the flags and reads the states with the problem's dimension.
pub fn run_optimal(args: OptimalArgs) -> Result<(), CliError> {
    let problem = args.problem.resolve()?;
    if !(args.tol.is_finite() && args.tol > 0.0) {
        return Err(CliError::Usage(format!(
            "--tol {} is not valid: the optimizer tolerance must be a finite number greater than 0; omit --tol to use the default",
            args.tol
        )));
    }
    if args.max_iters == 0 {
        return Err(CliError::Usage(
            "--max-iters 0 is not valid: the optimizer needs at least 1 iteration; omit --max-iters to use the default"
                .to_owned(),
        ));
    }
    let _states = read_states(&args.states, problem.state_dim())?;
    configure_threads(args.threads)?;
    // ---- Engine: solve from each state, write per-state costs in input order. ----
    Err(not_wired("optimal"))
}

/// `bench`.
pub fn run_bench(args: BenchArgs) -> Result<(), CliError> {
    let _quick = args.quick;
    // ---- Engine: the kernel benchmarks. ----
    Err(not_wired("bench"))
}

/// `sample`: draws `--count` initial states of the problem from `--seed` and writes them
/// as a states file.
pub fn run_sample(args: SampleArgs) -> Result<(), CliError> {
    let problem = args.problem.resolve()?;
    if args.count == 0 {
        return Err(CliError::Usage(
            "--count 0 is not valid: draw at least 1 state".to_owned(),
        ));
    }
    let states = sample_initial_states(&problem, args.count, args.seed)?;
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    write_states(&args.out, &states)?;
    eprintln!(
        "wrote {} initial states of the {} (n = {}, seed {}) to {}",
        states.len(),
        problem.describe(),
        problem.state_dim(),
        args.seed,
        args.out.display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quadrotor_distribution_matches_problems_md() {
        let (mean, std) = initial_distribution(&ProblemConfig::default_quadrotor());
        assert_eq!(mean, vec![0.0; 12]);
        assert_eq!(std[..6], [0.1; 6]);
        assert_eq!(std[6..], [0.0; 6]);
    }

    #[test]
    fn bicycle_distribution_is_the_circle_swap() {
        let n = 5;
        let problem = ProblemConfig::default_bicycles(n);
        let (mean, std) = initial_distribution(&problem);
        assert_eq!(mean.len(), 4 * n);
        assert!(std.iter().all(|&s| s == 0.05));
        let (r, t) = (2.0, 4.0);
        for i in 0..n {
            let (sx, sy, psi, v) = (
                mean[4 * i],
                mean[4 * i + 1],
                mean[4 * i + 2],
                mean[4 * i + 3],
            );
            // Start on the circle at angle 2πi/N.
            assert!((sx.hypot(sy) - r).abs() < 1e-12);
            let theta = TAU * i as f64 / n as f64;
            assert!((sx - r * theta.cos()).abs() < 1e-12 && (sy - r * theta.sin()).abs() < 1e-12);
            // Travelling at speed v along ψ for T reaches the goal on the circle...
            let (gx, gy) = (sx + v * t * psi.cos(), sy + v * t * psi.sin());
            assert!((gx.hypot(gy) - r).abs() < 1e-12);
            // ...turned by π + π/(4N) from the start.
            let turn = (gy.atan2(gx) - theta).rem_euclid(TAU);
            assert!(
                (turn - (PI + PI / (4.0 * n as f64))).abs() < 1e-12,
                "turn {turn}"
            );
            // The reference passes within R sin(π/(8N)) of the centre at T/2.
            let (mx, my) = ((sx + gx) / 2.0, (sy + gy) / 2.0);
            assert!((mx.hypot(my) - r * (PI / (8.0 * n as f64)).sin()).abs() < 1e-12);
        }
    }

    #[test]
    fn sampled_states_are_reproducible() {
        let p = ProblemConfig::default_bicycles(3);
        let a = sample_initial_states(&p, 10, 5).unwrap();
        let b = sample_initial_states(&p, 10, 5).unwrap();
        assert_eq!(a, b);
        assert_eq!(a.dim(), 12);
    }

    #[test]
    fn run_dir_checks() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("run");
        check_run_dir(&out, false).unwrap();
        create_run_dir(&out).unwrap();
        assert!(out.join("figures").is_dir());
        check_run_dir(&out, false).unwrap();
        std::fs::write(out.join("metrics.csv"), "x").unwrap();
        let msg = check_run_dir(&out, false).unwrap_err().to_string();
        assert!(
            msg.contains("already holds a training run") && msg.contains("--resume"),
            "{msg}"
        );
        check_run_dir(&out, true).unwrap();
        let file = dir.path().join("f");
        std::fs::write(&file, "x").unwrap();
        assert!(check_run_dir(&file, false).is_err());
    }
}

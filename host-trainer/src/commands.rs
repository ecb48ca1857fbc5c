//! The bodies of the subcommands, and the run-directory helpers.
//!
//! - [`run_train`]: checks the flags, the run directory and (with `--resume`) the
//!   checkpoint, then [`crate::training::train`].
//! - [`run_grad`]: loss and gradient for given weights and states, laid out as
//!   `weights.json`.
//! - [`run_eval`]: closed-loop cost per state with the deployed control law.
//! - [`run_optimal`]: the open-loop optimum per state (the reference of how far the
//!   learned feedback is from optimal).
//! - [`run_bench`]: seconds per epoch against the GEMM bound.
//! - [`run_sample`]: initial states drawn from the problem's distribution.
//!
//! Bad flags and files give a [`Error`] of the usage or input class (exit code 2)
//! before any work starts.

use std::path::Path;

use crate::checkpoint::{Checkpoint, CHECKPOINT_FILE};
use crate::cli::{
    BenchArgs, EvalArgs, ExportArgs, GradArgs, OptimalArgs, SampleArgs, SolverArgs, TrainArgs,
};
use crate::config::TrainConfig;
use controller_core::fixed_point::Method;
use controller_core::Problem;
use host_support::atomic::ensure_dir;
use host_support::problems::HostProblem;

use crate::engine::optimal::{OpenLoopSettings, OpenLoopTermination};
use crate::engine::{Engine, EngineConfig, GradientMode, WarmStart};
use crate::error::Error;
use crate::metrics::{FIGURES_DIR, METRICS_FILE, SUMMARY_FILE, WEIGHTS_FILE};
use host_support::states::{read_states, read_states_any_dim, write_states, StateSet};

/// The most worker threads `--threads` accepts: each has its own stack and scratch,
/// and beyond the core count they only contend (100,000 threads made `train` hang).
/// The limit is [`controller_core::limits::THREADS`].
pub const MAX_THREADS: usize = controller_core::limits::THREADS.max as usize;

/// Uses `threads` worker threads for rayon's global pool (0 keeps rayon's default, one per
/// core). Call it once, before any parallel work.
pub fn configure_threads(threads: usize) -> Result<(), Error> {
    check_threads(threads)?;
    if threads == 0 {
        return Ok(());
    }
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build_global()
        .map_err(|e| Error::Runtime(format!("cannot start {threads} worker threads: {e}")))
}

/// Checks `--threads` against [`MAX_THREADS`] (done by [`configure_threads`]; `train`
/// calls it before it takes the run's lock).
pub fn check_threads(threads: usize) -> Result<(), Error> {
    if threads > MAX_THREADS {
        return Err(Error::Usage(format!(
            "--threads {threads} is not valid: at most {MAX_THREADS} worker threads (this machine has {} cores; 0 uses one per core)",
            std::thread::available_parallelism().map_or(1, |n| n.get())
        )));
    }
    Ok(())
}

/// Checks the output directory of `train` before any work: without `--resume` it must not
/// already hold a run (so that a finished run is never overwritten by accident); with
/// `--resume` it must hold a checkpoint (checked by [`load_resume_checkpoint`]).
pub fn check_run_dir(out: &Path, resume: bool) -> Result<(), Error> {
    if out.exists() && !out.is_dir() {
        return Err(Error::Usage(format!(
            "--out {} is a file, not a directory; choose a directory for the run's outputs",
            out.display()
        )));
    }
    // Every file the run writes, before the first epoch (a directory named
    // controller.blob or figures/loss.png failed the run after its last epoch).
    let figure = format!("{FIGURES_DIR}/{}", crate::metrics::LOSS_FIGURE_FILE);
    host_support::guard::check_output_dir(
        "out",
        out,
        &[
            METRICS_FILE,
            SUMMARY_FILE,
            WEIGHTS_FILE,
            crate::metrics::BLOB_FILE,
            crate::metrics::CHECKPOINT_FILE,
            crate::training::STARTS_FILE,
            &figure,
        ],
    )?;
    if !resume {
        let existing: Vec<&str> = [CHECKPOINT_FILE, SUMMARY_FILE, WEIGHTS_FILE]
            .into_iter()
            .filter(|f| out.join(f).exists())
            .collect();
        if !existing.is_empty() {
            let hint = if out.join(CHECKPOINT_FILE).exists() {
                "add --resume to continue it, or choose another --out directory"
            } else {
                "it finished without checkpoints, so it cannot be resumed; choose another --out directory"
            };
            return Err(Error::Usage(format!(
                "--out {} already holds a training run ({}); {hint}",
                out.display(),
                existing.join(", ")
            )));
        }
    }
    Ok(())
}

/// `true` when `out` holds the remains of a run that was stopped before its first
/// checkpoint (a metrics.csv, no checkpoint, no final outputs): `train` without
/// `--resume` then starts it again in place (the caller holds the run's lock, so no
/// other run is writing there).
pub fn is_unfinished_without_checkpoint(out: &Path) -> bool {
    out.join(METRICS_FILE).exists()
        && ![CHECKPOINT_FILE, SUMMARY_FILE, WEIGHTS_FILE]
            .iter()
            .any(|f| out.join(f).exists())
}

/// The memory a training run needs at least, from its configuration (f64 values): the
/// trajectories of the batch and the validation set (nt + 1 states and nt controls
/// each), the network's per-step activations kept for the backward pass, and in
/// unrolled mode the K iterates of every solve.
pub fn training_memory_estimate(config: &TrainConfig) -> Option<u64> {
    let n = config.problem.state_dim();
    let m = config.problem.control_dim();
    let nt = config.problem.nt();
    let t = &config.training;
    let samples = t.batch.checked_add(t.val_size)?;
    let per_step = n
        .checked_add(m)?
        .checked_add(
            config
                .network
                .width
                .checked_mul(config.network.depth)?
                .checked_mul(2)?,
        )?
        .checked_add(config.gradient.unroll_k.unwrap_or(0).checked_mul(m)?)?;
    let params = config
        .network
        .width
        .checked_mul(config.network.width)?
        .checked_mul(config.network.depth)?;
    host_support::guard::f64_bytes(&[samples, nt.checked_add(1)?, per_step])?
        .checked_add(host_support::guard::f64_bytes(&[params, 4])?)
}

/// Creates the run directory and its `figures/` sub-directory.
pub fn create_run_dir(out: &Path) -> Result<(), Error> {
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
) -> Result<Checkpoint<TrainConfig>, Error> {
    let ckpt =
        Checkpoint::<TrainConfig>::load_for_resume(out, config, TrainConfig::RESUME_MAY_DIFFER)?;
    // Issue 25 item 14 (b): a finished run without its blob (its weights did not fit
    // the element type) may be resumed to write the blob, typically with another
    // --element; no epoch is trained.
    let export_only = ckpt.epoch == config.training.epochs
        && !out.join(crate::metrics::BLOB_FILE).exists()
        && out.join(WEIGHTS_FILE).is_file();
    // A multi-start whose candidates are whole runs (--start-epochs = --epochs) holds a
    // finished candidate between two candidates: the run goes on with the next one.
    let between_candidates = ckpt.epoch == config.training.epochs
        && crate::starts::StartsProgress::from_extra(&ckpt.extra).is_ok_and(|p| p.chosen.is_none());
    if ckpt.epoch >= config.training.epochs && !export_only && !between_candidates {
        return Err(Error::Usage(format!(
            "the checkpoint in {} has already completed {} of the {} requested epochs; pass a larger --epochs to train further",
            out.display(),
            ckpt.epoch,
            config.training.epochs
        )));
    }
    Ok(ckpt)
}

/// `train`: checks the flags, the output directory and (with `--resume`) the
/// checkpoint, then trains and exports (see [`crate::training`]).
pub fn run_train(args: TrainArgs) -> Result<(), Error> {
    train_into(&args.resolve()?, &args.out, args.resume, args.quiet)
}

/// Trains `config` into the run directory `out` (or, with `resume`, continues the run
/// there from its checkpoint): the memory check, the directory lock and checks, the
/// threads, [`crate::training::train`], and a one-line report unless `quiet`. This is
/// `train` for library callers, who build the configuration with [`crate::config`].
pub fn train_into(
    config: &TrainConfig,
    out: &Path,
    resume: bool,
    quiet: bool,
) -> Result<(), Error> {
    let config = config.clone().validate()?;
    host_support::guard::check_memory(
        "this training run",
        training_memory_estimate(&config),
        "lower --batch, --val-size, --nt, --width, --depth or --unroll-k",
    )?;
    if out.exists() && !out.is_dir() {
        check_run_dir(out, resume)?;
    }
    // The run's checks first, so that a refused run touches nothing, not even the lock
    // file (issue 25 item 6); then the lock, held until this function returns (a second
    // `train` into the same --out is refused), and the checks again under it, since
    // another run may have changed the directory in between.
    check_threads(config.training.threads)?;
    check_run_dir(out, resume)?;
    if resume {
        load_resume_checkpoint(out, &config)?;
    }
    let _lock = host_support::guard::lock_run_dir(out)?;
    check_run_dir(out, resume)?;
    if !resume && is_unfinished_without_checkpoint(out) && !quiet {
        eprintln!(
            "note: {} holds a run stopped before its first checkpoint; starting it again in place",
            out.display()
        );
    }
    let resume = if resume {
        Some(load_resume_checkpoint(out, &config)?)
    } else {
        None
    };
    configure_threads(config.training.threads)?;
    if resume.is_none() {
        create_run_dir(out)?;
    }
    let outcome = crate::training::train(&config, out, resume, quiet)?;
    if !quiet {
        if let Some(last) = outcome.metrics.last() {
            eprintln!(
                "trained the {} for {} epochs in {:.1} s: train loss {:.6}, validation loss {:.6}",
                config.problem.describe(),
                last.epoch,
                last.wall_time_s,
                last.train_loss,
                last.val_loss
            );
        }
        eprintln!(
            "wrote {}/metrics.csv, summary.json, weights.json, controller.blob and figures/loss.png",
            out.display()
        );
    }
    Ok(())
}

/// Loads `weights.json` and the states (checked against the weights' n).
fn load_weights_and_states(
    weights: &Path,
    states: &Path,
) -> Result<(controller_core::blob::BlobHeader, Vec<f64>, StateSet), Error> {
    // The states first: a malformed states file is reported as such even when the
    // weights are bad too.
    let set = read_states_any_dim(states)?;
    let (header, params) = crate::export::load_weights_json(weights)
        .map_err(|e| Error::input(weights, e.to_string()))?;
    let n = header.state_dim as usize;
    if set.dim() != n {
        return Err(Error::input(
            states,
            format!(
                "has states of dimension {}, but the weights are for a {} with n = {n}",
                set.dim(),
                header.problem.name
            ),
        ));
    }
    Ok((header, params, set))
}

/// The built-in problem of loaded weights (`path` names the file in the error).
fn header_problem(
    header: &controller_core::blob::BlobHeader,
    path: &Path,
) -> Result<HostProblem<f64>, Error> {
    crate::export::header_problem(header).map_err(|e| Error::input(path, e.to_string()))
}

/// The solver settings of a header with the command line's overrides.
fn solver_settings(
    header: &controller_core::blob::BlobHeader,
    args: &crate::cli::SolverArgs,
) -> Result<
    (
        controller_core::fixed_point::FixedPointSettings<f64>,
        Method,
    ),
    Error,
> {
    let o = args.overrides()?;
    let mut s = header.solver;
    if let Some(a) = o.alpha {
        s.step_size = a;
    }
    if let Some(t) = o.tol {
        s.tol = t;
    }
    if let Some(k) = o.max_iter {
        s.max_iter = u32::try_from(k).map_err(|_| Error::usage("--max-iter is too large"))?;
    }
    Ok((s, o.method.unwrap_or_default()))
}

/// Checks that a weights file exists and is readable (its content is the engine's).
fn check_readable(path: &Path, what: &str) -> Result<(), Error> {
    match std::fs::metadata(path) {
        Ok(m) if m.is_file() => Ok(()),
        Ok(_) => Err(Error::input(
            path,
            format!("is not a file; pass the {what}"),
        )),
        Err(e) => Err(Error::input(path, format!("cannot read the {what}: {e}"))),
    }
}

/// `grad`: the loss and its gradient for given weights and initial states, in the
/// tensor layout of `weights.json`.
pub fn run_grad(args: GradArgs) -> Result<(), Error> {
    let gradient = args.gradient.resolve(0)?;
    host_support::guard::refuse_output_over_input(
        &args.out,
        &[("weights", &args.weights), ("states", &args.states)],
    )?;
    host_support::guard::check_output_file("out", &args.out)?;
    check_readable(
        &args.weights,
        "weights file (DIR/weights.json of a training run)",
    )?;
    configure_threads(args.threads)?;
    let (header, params, states) = load_weights_and_states(&args.weights, &args.states)?;
    let (settings, method) = solver_settings(&header, &args.solver)?;
    let mode = crate::training::engine_mode(gradient.mode, gradient.unroll_k);
    let model = header_problem(&header, &args.weights)?;
    let engine = Engine::new(
        &model,
        header.network,
        &params,
        EngineConfig {
            method,
            damping: gradient.damping,
            precision: gradient.precision,
            ..EngineConfig::new(mode, settings)
        },
    )?;
    let lg = engine.loss_and_gradient(states.as_flat())?;
    // Issue 25 item 11: with every weight of A at 1e30 the value gradient overflows the
    // Hamiltonian, every control solve is non-finite and keeps its fallback control
    // (which `eval` scores, finitely), while the training control u* + α∇_u𝓗(u*) of the
    // jfb modes is not finite. That is the weights' fault, not the states'.
    let weights_fault = lg.costs.iter().any(|c| !c.is_finite())
        && lg.counters.non_finite_solves > 0
        && evaluate_costs(&header, &params, &states, settings, method)?
            .iter()
            .zip(&lg.costs)
            .all(|(deployed, trained)| trained.is_finite() || deployed.is_finite());
    if weights_fault {
        let bad = lg.costs.iter().filter(|c| !c.is_finite()).count();
        let (state, size) = largest_state(&states);
        let weight = crate::export::largest_param(&header, &params).map_or_else(
            String::new,
            |(index, value, tensor)| {
                format!(" (the largest weight is {value:e}, parameter {index} in tensor {tensor})")
            },
        );
        return Err(Error::input(
            &args.weights,
            format!(
                "{} of {} control solves (fixed-point iterations on ∇_u𝓗) were not finite: the value gradient ∇Φ these weights give overflows the Hamiltonian{weight}, so the {} training control and the closed-loop cost of {bad} of {} states are not finite (the states are not the cause: the deployed control law that `eval` scores keeps their costs finite, because a failed solve keeps its fallback control; the largest state, data row {} of the states file, has |z| up to {size:e}); grad.json is not written. Pass the weights.json of a training run that did not diverge",
                lg.counters.non_finite_solves,
                lg.counters.fixed_point_solves,
                mode.name(),
                states.len(),
                state + 1
            ),
        ));
    }
    if let Some(msg) = non_finite_costs(&states, &lg.costs) {
        return Err(Error::input(
            &args.states,
            format!("{msg}, so the loss and its gradient are not finite; grad.json is not written. Pass states of the problem's scale (`host-trainer sample` draws them)"),
        ));
    }
    if let Some(index) = lg.gradient.iter().position(|g| !g.is_finite()) {
        let (state, size) = largest_state(&states);
        return Err(Error::input(
            &args.states,
            format!(
                "the loss is finite ({:e}) but its gradient overflows f64 (first in parameter {index}); the largest initial state, data row {} of the states file, has |z| up to {size:e}, beyond what the model can differentiate. Pass states of the problem's scale (`host-trainer sample` draws them)",
                lg.loss,
                state + 1
            ),
        ));
    }
    let tensors = crate::export::weights_to_json(&header, &lg.gradient)
        .map_err(|e| Error::runtime(format!("cannot lay out the gradient: {e}")))?;
    let tensors: serde_json::Value = serde_json::from_str(&tensors)?;
    let doc = serde_json::json!({
        "format": "jfb-gradient",
        "version": 1,
        "mode": mode.name(),
        "states": states.len(),
        "loss": lg.loss,
        "costs": lg.costs,
        "work_units": lg.counters.work_units,
        "tensors": tensors.get("tensors").cloned().unwrap_or(serde_json::Value::Null),
    });
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    host_support::atomic::write_json_atomic(&args.out, &doc)?;
    eprintln!(
        "loss {:.10} over {} states ({} gradient); wrote {}",
        lg.loss,
        states.len(),
        mode.name(),
        args.out.display()
    );
    Ok(())
}

/// `eval`: the closed-loop cost J of each initial state under the training
/// discretization, with the deployed control law (u_k = u*_k, each solve warm-started
/// from the previous step's control, as the controller does).
pub fn run_eval(args: EvalArgs) -> Result<(), Error> {
    host_support::guard::refuse_output_over_input(
        &args.out,
        &[("weights", &args.weights), ("states", &args.states)],
    )?;
    host_support::guard::check_output_file("out", &args.out)?;
    check_readable(
        &args.weights,
        "weights file (DIR/weights.json of a training run)",
    )?;
    configure_threads(args.threads)?;
    let (header, params, states) = load_weights_and_states(&args.weights, &args.states)?;
    let (settings, method) = solver_settings(&header, &args.solver)?;
    let evaluation = evaluate(&header, &params, &states, settings, method)?;
    let costs = evaluation.costs;
    let mut csv = String::from("index,cost\n");
    for (i, c) in costs.iter().enumerate() {
        csv.push_str(&format!("{i},{c:?}\n"));
    }
    // A refused evaluation writes nothing: the previous --out stays as it was.
    if let Some(msg) = non_finite_costs(&states, &costs) {
        let finite: Vec<f64> = costs.iter().copied().filter(|c| c.is_finite()).collect();
        let rest = if finite.is_empty() {
            "no state has a finite cost".to_owned()
        } else {
            format!(
                "the mean over the {} others is {:.6}",
                finite.len(),
                finite.iter().sum::<f64>() / finite.len() as f64
            )
        };
        return Err(Error::input(
            &args.states,
            format!(
                "{msg} ({rest}; {} was not written). The states are outside the range this controller keeps finite: pass states of the problem's scale (`host-trainer sample` draws them)",
                args.out.display()
            ),
        ));
    }
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    host_support::atomic::write_atomic(&args.out, csv.as_bytes())?;
    let mean = costs.iter().sum::<f64>() / costs.len().max(1) as f64;
    eprintln!(
        "mean closed-loop cost {mean:.6} over {} states{}; wrote {}",
        costs.len(),
        unconverged_solves(&evaluation.counters, settings.max_iter),
        args.out.display()
    );
    Ok(())
}

/// What the summary line of `eval` says of the control solves that did not converge
/// (issue 25, minor: `eval --alpha 1e-6` doubled the cost and said nothing): empty when
/// every solve converged.
fn unconverged_solves(c: &crate::engine::Counters, max_iter: u32) -> String {
    let mut parts = Vec::new();
    if c.iteration_limit_hits > 0 {
        parts.push(format!(
            "{} of {} control solves stopped at --max-iter {max_iter} before the tolerance, so those controls are not the fixed point (raise --max-iter or --alpha)",
            c.iteration_limit_hits, c.fixed_point_solves
        ));
    }
    if c.non_finite_solves > 0 {
        parts.push(format!(
            "{} of {} control solves met a non-finite value",
            c.non_finite_solves, c.fixed_point_solves
        ));
    }
    if parts.is_empty() {
        String::new()
    } else {
        format!(" (warning: {})", parts.join("; "))
    }
}

/// `None` when every cost is finite; else a message naming the states whose closed-loop
/// cost overflowed (1-based data rows of the states file, at most five of them) and the
/// size of the first one.
pub fn non_finite_costs(states: &StateSet, costs: &[f64]) -> Option<String> {
    let bad: Vec<usize> = costs
        .iter()
        .enumerate()
        .filter(|(_, c)| !c.is_finite())
        .map(|(i, _)| i)
        .collect();
    let first = *bad.first()?;
    let size = states
        .get(first)
        .map_or(f64::NAN, |z| z.iter().fold(0.0f64, |m, x| m.max(x.abs())));
    let mut shown: Vec<String> = bad.iter().take(5).map(|i| (i + 1).to_string()).collect();
    if bad.len() > 5 {
        shown.push(format!("… ({} more)", bad.len() - 5));
    }
    Some(format!(
        "{} of {} states have a closed-loop cost that is not finite (data row{} {} of the states file): the trajectory overflows f64, and row {} starts with |z| up to {size:e}",
        bad.len(),
        costs.len(),
        if bad.len() == 1 { "" } else { "s" },
        shown.join(", "),
        first + 1
    ))
}

/// The (0-based) state with the largest |z_i| and that magnitude.
fn largest_state(states: &StateSet) -> (usize, f64) {
    states
        .iter()
        .map(|z| z.iter().fold(0.0f64, |m, x| m.max(x.abs())))
        .enumerate()
        .fold(
            (0, 0.0),
            |best, (i, m)| if m > best.1 { (i, m) } else { best },
        )
}

/// Closed-loop costs with the deployed control law (see [`run_eval`]), the control solves
/// run by `method`.
pub fn evaluate_costs(
    header: &controller_core::blob::BlobHeader,
    params: &[f64],
    states: &StateSet,
    settings: controller_core::fixed_point::FixedPointSettings<f64>,
    method: Method,
) -> Result<Vec<f64>, Error> {
    Ok(evaluate(header, params, states, settings, method)?.costs)
}

/// [`evaluate_costs`] with the engine's counters (iterations, solves that stopped at
/// max_iter).
pub fn evaluate(
    header: &controller_core::blob::BlobHeader,
    params: &[f64],
    states: &StateSet,
    settings: controller_core::fixed_point::FixedPointSettings<f64>,
    method: Method,
) -> Result<crate::engine::Evaluation, Error> {
    let mut config = EngineConfig::new(GradientMode::Implicit, settings);
    config.warm_start = WarmStart::PreviousStep;
    config.method = method;
    let model = crate::export::header_problem(header)
        .map_err(|e| Error::Usage(format!("the weights' problem: {e}")))?;
    let engine = Engine::new(&model, header.network, params, config)?;
    Ok(engine.loss_only(states.as_flat())?)
}

/// `optimal`: checks the flags and reads the states with the problem's dimension, then
/// solves each state from several starts and keeps the best (see
/// [`crate::engine::optimal::best_of_starts`]).
pub fn run_optimal(args: OptimalArgs) -> Result<(), Error> {
    use crate::engine::optimal::{best_of_starts_searched, Start, StartSearch};
    let problem = args.problem.resolve()?;
    refuse_optimal_overwrite(&args)?;
    // Found with --resume: a directory as --out failed only at the end, after every
    // solve, with exit code 1 and a stray partial file.
    host_support::guard::check_output_file("out", &args.out)?;
    // Issue 25 item 10: --tol 1e308 stopped at 0 iterations and reported Converged with
    // a projected gradient of 271; --perturb-scale 1e308 dropped the non-finite starts
    // and reported a spread of 0.
    if !(args.tol.is_finite() && args.tol > 0.0 && args.tol <= MAX_OPTIMAL_TOL) {
        return Err(Error::Usage(format!(
            "--tol {:e} is not valid: the optimizer tolerance (on the projected gradient's norm) must be greater than 0 and at most {MAX_OPTIMAL_TOL} (a larger one stops before the first iteration); omit --tol to use the default",
            args.tol
        )));
    }
    if args.max_iters == 0 {
        return Err(Error::Usage(
            "--max-iters 0 is not valid: the optimizer needs at least 1 iteration; omit --max-iters to use the default"
                .to_owned(),
        ));
    }
    crate::cli::count_limit(
        "max-iters",
        &controller_core::limits::OPTIMIZER_ITERATIONS,
        args.max_iters,
    )?;
    crate::cli::count_limit(
        "perturbed",
        &controller_core::limits::PERTURBED_STARTS,
        args.perturbed,
    )?;
    if !(args.perturb_scale.is_finite()
        && args.perturb_scale > 0.0
        && args.perturb_scale <= MAX_PERTURB_SCALE)
    {
        return Err(Error::Usage(format!(
            "--perturb-scale {:e} is not valid: the spread must be greater than 0 and at most {MAX_PERTURB_SCALE} half-widths of the bounds (a larger one starts from controls that overflow); omit it to use 0.3",
            args.perturb_scale
        )));
    }
    crate::cli::count_limit("hops", &controller_core::limits::HOPS, args.hops)?;
    if args.keep == 0 {
        return Err(Error::Usage(
            "--keep 0 is not valid: the screen keeps at least 1 start; omit --keep to use 4"
                .to_owned(),
        ));
    }
    if !(args.hop_scale.is_finite() && args.hop_scale > 0.0 && args.hop_scale <= MAX_PERTURB_SCALE)
    {
        return Err(Error::Usage(format!(
            "--hop-scale {:e} is not valid: the spread must be greater than 0 and at most {MAX_PERTURB_SCALE} half-widths of the bounds; omit it to use 0.1",
            args.hop_scale
        )));
    }
    let states = read_states(&args.states, problem.state_dim())?;
    configure_threads(args.threads)?;
    let model = problem.to_model();
    // The learned controller's closed-loop controls, one trajectory per state.
    let loaded = match &args.weights {
        None => None,
        Some(path) => {
            check_readable(path, "weights file (DIR/weights.json of a training run)")?;
            let (header, params) = crate::export::load_weights_json(path)
                .map_err(|e| Error::input(path, e.to_string()))?;
            let theirs = header_problem(&header, path)?;
            let same = theirs.state_dim() == model.state_dim()
                && theirs.control_dim() == model.control_dim()
                && theirs.steps() == model.steps();
            if !same {
                return Err(Error::input(
                    path,
                    format!(
                        "holds weights for a {} with n = {}, m = {} and {} steps, but --problem gives n = {}, m = {} and {} steps; pass the problem flags of that run",
                        theirs.name(),
                        theirs.state_dim(),
                        theirs.control_dim(),
                        theirs.steps(),
                        model.state_dim(),
                        model.control_dim(),
                        model.steps()
                    ),
                ));
            }
            let (settings, method) = solver_settings(&header, &SolverArgs::default())?;
            let mut config = EngineConfig::new(GradientMode::Implicit, settings);
            config.warm_start = WarmStart::PreviousStep;
            config.method = method;
            Some((header.network, params, config))
        }
    };
    let controller = match &loaded {
        None => None,
        Some((network, params, config)) => Some(Engine::new(&model, *network, params, *config)?),
    };
    let settings = OpenLoopSettings {
        tolerance: args.tol,
        max_iter: args.max_iters,
        ..OpenLoopSettings::default()
    };
    let rows = states.to_rows();
    // Issue 26: a run of hours lost everything when interrupted. Every finished state's
    // row goes to OUT.partial at once; --resume reads them back (crate::partial).
    let partial_file = crate::partial::partial_path(&args.out);
    let key = optimal_run_key(&args)?;
    let resumed = read_optimal_partial(&args, &partial_file, &key, rows.len())?;
    let kept = resumed.rows.len();
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    let pending: Vec<usize> = (0..rows.len())
        .filter(|i| !resumed.rows.contains_key(i))
        .collect();
    let progress = indicatif::ProgressBar::with_draw_target(
        Some(rows.len() as u64),
        indicatif::ProgressDrawTarget::stderr(),
    );
    if let Ok(style) = indicatif::ProgressStyle::with_template(
        "[{elapsed_precise}] {bar:30.cyan/blue} state {pos}/{len} ETA {eta_precise}",
    ) {
        progress.set_style(style.progress_chars("=> "));
    }
    progress.set_position(kept as u64);
    let finished = std::sync::Mutex::new(crate::partial::PartialFile::new(
        partial_file.clone(),
        &key,
        OPTIMAL_HEADER,
        resumed,
    ));
    {
        use rayon::prelude::*;
        pending
            .par_iter()
            .map(|&i| -> Result<(), Error> {
                let x0 = &rows[i];
                let mut starts = vec![Start::Zero];
                if let Some(engine) = &controller {
                    let tr = engine.trajectory(x0)?;
                    starts.push(Start::Controls(tr.controls));
                }
                starts.extend((0..args.perturbed).map(|k| Start::Perturbed {
                    scale: args.perturb_scale,
                    seed: host_support::states::epoch_seed(args.seed ^ i as u64, k as u64 + 1),
                }));
                let mut names: Vec<&'static str> = starts.iter().map(Start::name).collect();
                names.extend(std::iter::repeat_n("hop", args.hops));
                let search = StartSearch {
                    screen_iters: args.screen_iters,
                    keep: args.keep,
                    hops: args.hops,
                    hop_scale: args.hop_scale,
                    // Every state its own hops, apart from its perturbed starts'.
                    seed: host_support::states::epoch_seed(args.seed ^ i as u64, u64::MAX),
                };
                let solution = best_of_starts_searched(&model, x0, &starts, &settings, &search)?;
                let row = optimal_row(i, &solution, &names);
                // A poisoned lock only means another state's thread panicked; its rows
                // are still whole.
                finished
                    .lock()
                    .unwrap_or_else(|e| e.into_inner())
                    .record(i, row)?;
                progress.inc(1);
                Ok(())
            })
            .collect::<Result<(), Error>>()?;
    }
    progress.finish_and_clear();
    let finished = finished
        .into_inner()
        .unwrap_or_else(|e| e.into_inner())
        .into_partial();
    let mut csv = format!("{OPTIMAL_HEADER}\n");
    let mut summary = Vec::with_capacity(rows.len());
    for row in finished.rows.values() {
        csv.push_str(row);
        csv.push('\n');
        summary.push(OptimalRowSummary::parse(row));
    }
    // A state whose best cost is not finite is the states' fault, as in eval and grad
    // (issue 25 item 10: z0 = 1e308 exited 0 with a mean cost of inf). Then --out is not
    // written (its previous content stays) and the partial file keeps the solved rows.
    let best: Vec<f64> = summary.iter().map(|r| r.cost).collect();
    if let Some(msg) = non_finite_costs(&states, &best) {
        return Err(Error::input(
            &args.states,
            format!(
                "{}; {} was not written (the rows are in {}: remove it before solving other states). Pass states of the problem's scale (`host-trainer sample` draws them)",
                msg.replace("closed-loop cost", "open-loop optimal cost"),
                args.out.display(),
                partial_file.display()
            ),
        ));
    }
    host_support::atomic::write_atomic(&args.out, csv.as_bytes())?;
    match std::fs::remove_file(&partial_file) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
        Err(e) => eprintln!(
            "warning: could not remove {} ({e}); {} is complete",
            partial_file.display(),
            args.out.display()
        ),
    }
    let count = summary.len().max(1) as f64;
    let mean = best.iter().sum::<f64>() / count;
    let limit = format!("{:?}", OpenLoopTermination::IterationLimit);
    let unconverged = summary.iter().filter(|r| r.termination == limit).count();
    let worst_pg = summary
        .iter()
        .map(|r| r.projected_gradient_norm)
        .fold(0.0, f64::max);
    let worst_spread = summary.iter().map(|r| r.spread).fold(0.0, f64::max);
    let resumed_note = if kept > 0 {
        format!(
            "; {kept} of them from {} of the interrupted run",
            partial_file.display()
        )
    } else {
        String::new()
    };
    eprintln!(
        "mean open-loop optimal cost {mean:.6} over {} states{resumed_note}, best of {} starts each ({unconverged} stopped at --max-iters before the tolerance {:e}; largest projected-gradient norm {worst_pg:.1e}; largest spread between starts {worst_spread:.2e}); wrote {}",
        summary.len(),
        summary.first().map_or(0, |r| r.starts),
        args.tol,
        args.out.display()
    );
    Ok(())
}

/// The columns of `optimal`'s CSV.
const OPTIMAL_HEADER: &str = "index,cost,projected_gradient_norm,iterations,termination,best_start,starts,start_spread,start_costs";

/// One state's row of `optimal`'s CSV (without its newline).
fn optimal_row(
    i: usize,
    s: &crate::engine::optimal::MultiStartSolution,
    names: &[&'static str],
) -> String {
    let b = &s.best;
    // Every start's final cost, in the order of the starts (zero, controller,
    // perturbed 1, 2, …), `;`-separated: how far the starts disagree, start by start.
    let each: Vec<String> = s.costs.iter().map(|c| format!("{c:?}")).collect();
    format!(
        "{i},{:?},{:?},{},{:?},{},{},{:?},{}",
        b.cost,
        b.projected_gradient_norm,
        b.iterations,
        b.termination,
        names.get(s.best_start).copied().unwrap_or("?"),
        s.costs.len(),
        s.spread(),
        each.join(";")
    )
}

/// What the closing summary of `optimal` reads from a row (written by [`optimal_row`],
/// now or by the interrupted run: the partial file's rows were checked on reading).
struct OptimalRowSummary {
    cost: f64,
    projected_gradient_norm: f64,
    termination: String,
    starts: usize,
    spread: f64,
}

impl OptimalRowSummary {
    fn parse(row: &str) -> Self {
        let fields: Vec<&str> = row.split(',').collect();
        let number = |k: usize| {
            fields
                .get(k)
                .and_then(|f| f.parse::<f64>().ok())
                .unwrap_or(f64::NAN)
        };
        Self {
            cost: number(1),
            projected_gradient_norm: number(2),
            termination: fields.get(4).map_or(String::new(), |f| (*f).to_owned()),
            starts: fields.get(6).and_then(|f| f.parse().ok()).unwrap_or(0),
            spread: number(7),
        }
    }
}

/// The key of an `optimal` run (crate::partial::run_key): every flag that changes a row
/// (not --threads, --out or --resume) and the bytes of the states, weights and constants
/// files.
fn optimal_run_key(args: &OptimalArgs) -> Result<String, Error> {
    let description = format!(
        "{:?} tol {:?} max_iters {} perturbed {} perturb_scale {:?} seed {} screen_iters {} keep {} hops {} hop_scale {:?} weights {}",
        args.problem,
        args.tol,
        args.max_iters,
        args.perturbed,
        args.perturb_scale,
        args.seed,
        args.screen_iters,
        args.keep,
        args.hops,
        args.hop_scale,
        args.weights.is_some(),
    );
    let read = |path: &Path| std::fs::read(path).map_err(|e| Error::input(path, e.to_string()));
    let mut inputs = vec![read(&args.states)?];
    if let Some(w) = &args.weights {
        inputs.push(read(w)?);
    }
    if let Some(c) = &args.problem.constants {
        inputs.push(read(c)?);
    }
    let views: Vec<&[u8]> = inputs.iter().map(Vec::as_slice).collect();
    Ok(crate::partial::run_key(&description, &views))
}

/// The rows an interrupted run left in `partial_file`: with --resume, read and checked
/// against this run's key; without it, the file must not exist (it is refused, not
/// overwritten).
fn read_optimal_partial(
    args: &OptimalArgs,
    partial_file: &Path,
    key: &str,
    states: usize,
) -> Result<crate::partial::Partial, Error> {
    let exists = partial_file.exists();
    if !args.resume {
        if exists {
            return Err(Error::Usage(format!(
                "{} holds the states an interrupted `optimal` run finished; pass --resume (with the same flags and files) to keep them and solve the rest, or remove the file to start again",
                partial_file.display()
            )));
        }
        return Ok(crate::partial::Partial::default());
    }
    if !exists {
        eprintln!(
            "--resume: {} does not exist, so every state is solved",
            partial_file.display()
        );
        return Ok(crate::partial::Partial::default());
    }
    let text = std::fs::read_to_string(partial_file)
        .map_err(|e| Error::input(partial_file, e.to_string()))?;
    let partial = crate::partial::Partial::parse(&text, key, OPTIMAL_HEADER, states).map_err(|e| {
        Error::input(
            partial_file,
            format!("{e}; pass the flags and files of the run it belongs to, or remove it to start again"),
        )
    })?;
    // The key says whose rows they are, not that they are intact: a row that `optimal`
    // cannot have written (a NaN or a cost below its own starts', an unknown
    // termination) is refused before any solve, not found after all of them.
    for (index, row) in &partial.rows {
        check_optimal_row(row, args.max_iters, args.hops + args.screen_iters).map_err(|why| {
            Error::input(
                partial_file,
                format!("the row of state {index} is not one `optimal` writes ({why}); remove the file to start again"),
            )
        })?;
    }
    Ok(partial)
}

/// Checks a row of `optimal`'s CSV (as [`optimal_row`] writes it) for consistency: a
/// finite cost no higher than any start's, and equal to the lowest of them when
/// `searched` is 0 (no hops or screen, which alone can end below every recorded start);
/// a finite projected-gradient norm; a known termination; at most `max_iters`
/// iterations; one cost per start.
fn check_optimal_row(row: &str, max_iters: usize, searched: usize) -> Result<(), String> {
    let fields: Vec<&str> = row.split(',').collect();
    let number = |k: usize| fields.get(k).and_then(|f| f.parse::<f64>().ok());
    let cost = number(1)
        .filter(|c| c.is_finite())
        .ok_or("its cost is not a finite number")?;
    number(2)
        .filter(|g| g.is_finite() && *g >= 0.0)
        .ok_or("its projected-gradient norm is not a finite number ≥ 0")?;
    fields
        .get(3)
        .and_then(|f| f.parse::<usize>().ok())
        .filter(|&i| i <= max_iters)
        .ok_or_else(|| {
            format!("its iteration count is not a whole number ≤ --max-iters {max_iters}")
        })?;
    let known = [
        OpenLoopTermination::Converged,
        OpenLoopTermination::IterationLimit,
        OpenLoopTermination::Stalled,
    ]
    .map(|t| format!("{t:?}"));
    if !fields.get(4).is_some_and(|t| known.iter().any(|k| k == t)) {
        return Err("its termination is not one of Converged, IterationLimit, Stalled".to_owned());
    }
    let start_costs: Vec<f64> = fields
        .get(8)
        .map(|c| c.split(';').map(str::parse).collect::<Result<_, _>>())
        .unwrap_or(Ok(Vec::new()))
        .map_err(|_| "a start cost is not a number")?;
    if fields.get(6).and_then(|f| f.parse::<usize>().ok()) != Some(start_costs.len()) {
        return Err("its number of starts is not the number of its start costs".to_owned());
    }
    // (A start that diverged may have a NaN cost; the best is below every other one.)
    if start_costs.iter().any(|&c| c < cost) {
        return Err("its cost is above one of its starts' costs".to_owned());
    }
    if searched == 0 && !start_costs.contains(&cost) {
        return Err(
            "its cost is none of its starts' costs, and only hops or a screen find others"
                .to_owned(),
        );
    }
    Ok(())
}

/// `bench`: seconds per epoch of the quadrotor preset against the bound set by this
/// machine's GEMM throughput (docs/method.md, "Performance model"); prints the figures and
/// writes them as JSON to `--out` when given.
pub fn run_bench(args: BenchArgs) -> Result<(), Error> {
    use crate::cli::BenchPreset;
    use crate::config::ProblemConfig;
    use crate::engine::bench::{bench_engine, BenchSettings};
    // Issue 25 (minor): --out was checked only after the measurement.
    if let Some(out) = &args.out {
        let parent = out.parent().filter(|p| !p.as_os_str().is_empty());
        if out.is_dir() {
            return Err(Error::Usage(format!(
                "--out {} is a directory; give the path of the JSON file to write",
                out.display()
            )));
        }
        if let Some(dir) = parent.filter(|d| !d.is_dir()) {
            return Err(Error::Usage(format!(
                "--out {}: the directory {} does not exist; create it, or choose another path",
                out.display(),
                dir.display()
            )));
        }
        host_support::guard::check_output_file("out", out)?;
    }
    let mut lines = Vec::new();
    let mut json = Vec::new();
    for &preset in &args.presets {
        let (name, problem) = match preset {
            BenchPreset::Quadrotor => ("quadrotor", ProblemConfig::default_quadrotor()),
            BenchPreset::Bicycles5 => ("5 bicycles", ProblemConfig::default_bicycles(5)),
            BenchPreset::Bicycles20 => ("20 bicycles", ProblemConfig::default_bicycles(20)),
        };
        let mut config = crate::config::TrainConfig::preset(problem);
        if let Some(p) = args.precision {
            config.gradient.precision = p;
        }
        let setup = crate::training::Setup::new(&config)?;
        let settings = BenchSettings {
            batch: if args.quick { 5 } else { config.training.batch },
            epochs: if args.quick { 1 } else { 3 },
            init: config.network.init,
            ..BenchSettings::quadrotor_preset()
        };
        let report = bench_engine(
            &setup.model,
            setup.shape,
            &settings,
            setup.engine_config(setup.mode),
        )?;
        let precision = config.gradient.precision;
        println!(
            "== {name} (B = {}, {:?}, {} products)\n{report}\n",
            settings.batch,
            setup.mode,
            precision.name()
        );
        let line = report.preset_line(name);
        json.push(serde_json::json!({
            "preset": name,
            "precision": precision.name(),
            "batch": settings.batch,
            "steps": report.steps,
            "epoch_seconds": report.epoch_seconds,
            "mean_epoch_seconds": report.mean_epoch_seconds,
            "model_gflop": report.model_flops * 1e-9,
            "machine_gemm": report.machine,
            "cores": report.cores,
            "machine_bound_seconds": report.machine_bound_seconds,
            "machine_ratio": report.machine_ratio(),
            "arithmetic_gemm": report.arithmetic,
            "arithmetic_bound_seconds": report.arithmetic_bound_seconds,
            "arithmetic_ratio": report.arithmetic_ratio(),
            "trainer_shape_bound_seconds": report.bound_seconds,
            "threads": report.threads,
        }));
        lines.push(line);
    }
    for line in &lines {
        println!("{line}");
    }
    if let Some(out) = &args.out {
        host_support::atomic::write_json_atomic(out, &json)?;
    }
    Ok(())
}

/// The largest `optimal --tol`: the norm of the projected gradient of the trajectory
/// cost, which is of the order of the costs; the default is 1e-8.
pub const MAX_OPTIMAL_TOL: f64 = 1.0;
/// The largest `optimal --perturb-scale`, in half-widths of the control bounds.
pub const MAX_PERTURB_SCALE: f64 = 100.0;

/// `optimal --out` must be neither its --states nor its --weights.
fn refuse_optimal_overwrite(args: &OptimalArgs) -> Result<(), Error> {
    let mut inputs: Vec<(&str, &Path)> = vec![("states", &args.states)];
    if let Some(w) = &args.weights {
        inputs.push(("weights", w));
    }
    host_support::guard::refuse_output_over_input(&args.out, &inputs)?;
    Ok(host_support::guard::refuse_output_over_input(
        &crate::partial::partial_path(&args.out),
        &inputs,
    )?)
}

/// `sample`: draws `--count` initial states of the problem from `--seed` and writes them
/// as a states file.
pub fn run_sample(args: SampleArgs) -> Result<(), Error> {
    let problem = args.problem.resolve()?;
    if args.count == 0 {
        return Err(Error::Usage(
            "--count 0 is not valid: draw at least 1 state".to_owned(),
        ));
    }
    crate::cli::count_limit("count", &controller_core::limits::STATE_COUNT, args.count)?;
    host_support::guard::check_output_file("out", &args.out)?;
    host_support::guard::check_memory(
        &format!("--count {}", args.count),
        host_support::guard::f64_bytes(&[args.count, problem.state_dim()]),
        "draw fewer states (or several files with different --seed)",
    )?;
    let states = problem.sample(args.count, args.seed)?;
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

/// `export`: reads trained weights (weights.json, or a blob widened to f64) and writes
/// them as a blob with `--element` weights, atomically. A weight that the element type
/// cannot hold (f16 beyond ±65504) is an input error that names it.
pub fn run_export(args: ExportArgs) -> Result<(), Error> {
    // Issue 25 item 5: `export --weights q/weights.json --out q/weights.json` replaced
    // the run's only f64 weights with a blob.
    let inputs: Vec<(&str, &Path)> = [("weights", &args.weights), ("blob", &args.blob)]
        .into_iter()
        .filter_map(|(flag, p)| p.as_deref().map(|p| (flag, p)))
        .collect();
    host_support::guard::refuse_output_over_input(&args.out, &inputs)?;
    host_support::guard::check_output_file("out", &args.out)?;
    let (input, (header, params)) = match (&args.weights, &args.blob) {
        (Some(path), None) => (
            path,
            crate::export::load_weights_json(path)
                .map_err(|e| Error::input(path, e.to_string()))?,
        ),
        (None, Some(path)) => {
            let bytes = host_support::guard::read_limited(
                path,
                host_support::guard::MAX_BLOB_FILE_BYTES,
                "blob the format allows",
            )
            .map_err(|e| Error::input(path, format!("cannot read the blob: {e}")))?;
            (
                path,
                crate::export::read_blob(&bytes)
                    .map_err(|e| Error::input(path, format!("not a valid controller blob: {e}")))?,
            )
        }
        _ => {
            return Err(Error::usage(
                "give exactly one of --weights FILE (a run's weights.json) and --blob FILE",
            ))
        }
    };
    let element = controller_core::blob::ElementType::from(args.element);
    let header = header.with_element(element);
    let bytes = crate::export::write_blob(&header, &params).map_err(|e| {
        Error::input(
            input,
            format!(
                "cannot be stored with --element {}: {e}; choose another --element (f32 holds any weight that fits in f32)",
                args.element
            ),
        )
    })?;
    // What the blob holds, read back: the largest change of a weight.
    let blob = controller_core::blob::Blob::decode(&bytes)
        .map_err(|e| Error::runtime(format!("the blob just written does not decode: {e}")))?;
    let max_change = blob
        .weight_iter()
        .zip(&params)
        .map(|(w, &p)| (f64::from(w) - p).abs())
        .fold(0.0_f64, f64::max);
    let payload = blob.payload_bytes().len();
    if let Some(parent) = args.out.parent().filter(|p| !p.as_os_str().is_empty()) {
        ensure_dir(parent)?;
    }
    host_support::atomic::write_atomic(&args.out, &bytes)?;
    if !args.quiet {
        println!(
            "wrote {}: {} weights as {} ({} payload bytes, {} bytes in all); largest change of a weight {:.3e}",
            args.out.display(),
            header.payload.len,
            args.element,
            payload,
            bytes.len(),
            max_change
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ProblemConfig;
    use std::f64::consts::{PI, TAU};

    /// The rows of an interrupted `optimal` that `--resume` keeps: the ones it writes,
    /// and none that it cannot have written (the audit's NaN, −5 and "Bogus" rows were
    /// kept, and the NaN one failed the run after all its solves).
    #[test]
    fn resume_keeps_only_rows_that_optimal_writes() {
        let good = "3,1.25,1e-9,40,Converged,perturbed,3,0.5,1.75;1.25;1.5";
        assert_eq!(check_optimal_row(good, 100, 0), Ok(()));
        let hopped = "3,1.0,1e-9,40,Converged,perturbed,3,0.5,1.75;1.25;1.5";
        assert_eq!(
            check_optimal_row(hopped, 100, 2),
            Ok(()),
            "a hop went lower"
        );
        assert!(check_optimal_row(hopped, 100, 0)
            .unwrap_err()
            .contains("none of its starts"));
        let nan_start = "3,1.25,1e-9,40,Converged,zero,3,0.5,NaN;1.25;1.5";
        assert_eq!(
            check_optimal_row(nan_start, 100, 0),
            Ok(()),
            "a diverged start"
        );
        for (row, why) in [
            (
                "3,NaN,1e-9,40,Converged,zero,3,0.5,NaN;NaN;NaN",
                "cost is not a finite",
            ),
            (
                "3,-5,1e-9,40,Converged,zero,3,0.5,1.75;1.25;1.5",
                "none of its starts",
            ),
            (
                "3,1.5,1e-9,40,Converged,zero,3,0.5,1.75;1.25;1.5",
                "above one of its starts",
            ),
            (
                "3,1.25,1e-9,40,Bogus,zero,3,0.5,1.75;1.25;1.5",
                "termination",
            ),
            (
                "3,1.25,1e-9,101,Converged,zero,3,0.5,1.75;1.25;1.5",
                "--max-iters 100",
            ),
            (
                "3,1.25,inf,40,Converged,zero,3,0.5,1.75;1.25;1.5",
                "projected-gradient",
            ),
            (
                "3,1.25,1e-9,40,Converged,zero,2,0.5,1.75;1.25;1.5",
                "number of starts",
            ),
            (
                "3,1.25,1e-9,40,Converged,zero,3,0.5,1.75;x;1.5",
                "not a number",
            ),
        ] {
            let e = check_optimal_row(row, 100, 0).unwrap_err();
            assert!(e.contains(why), "{row}: {e}");
        }
    }

    #[test]
    fn quadrotor_distribution_matches_problems_md() {
        let (mean, std) = ProblemConfig::default_quadrotor().initial_distribution();
        assert_eq!(mean, vec![0.0; 12]);
        assert_eq!(std[..6], [0.1; 6]);
        assert_eq!(std[6..], [0.0; 6]);
    }

    #[test]
    fn bicycle_distribution_is_the_circle_swap() {
        let n = 5;
        let problem = ProblemConfig::default_bicycles(n);
        let (mean, std) = problem.initial_distribution();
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
        let a = p.sample(10, 5).unwrap();
        let b = p.sample(10, 5).unwrap();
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
        // metrics.csv alone (killed before the first checkpoint) restarts in place.
        std::fs::write(out.join("metrics.csv"), "x").unwrap();
        check_run_dir(&out, false).unwrap();
        assert!(is_unfinished_without_checkpoint(&out));
        std::fs::write(out.join("checkpoint.json"), "x").unwrap();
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

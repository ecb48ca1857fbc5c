//! Training, evaluation and export of the swarm through host-trainer's library (feature
//! `train`, std): what the `swarm-train` binary and the tests call.
//!
//! One epoch is one Adam step on the whole fixed training set, as in host-trainer's
//! `train` (docs/problems.md, "Training presets"): the loss and gradient of the
//! configured mode at the current parameters, every `val_every` epochs and at the last
//! the validation loss at the same parameters (reporting only), then the Adam step and
//! one schedule step on the training loss. Everything is reproducible from the seed:
//! the initial parameters, the training states (seed), the validation states
//! (`validation_seed(seed)`), and the engine's sums (fixed chunk size, independent of
//! the thread count).
//!
//! The comparison with the optimum follows `host-trainer eval` and `optimal`: the
//! deployed law (u_k = u*, the solve warm-started at the previous step's u*) on
//! held-out states, against the best of several open-loop solves of the same discrete
//! problem per state (from u = 0, from the controller's closed-loop controls, and from
//! perturbed starts).

use std::time::Instant;
use std::vec::Vec;

use controller_core::blob::{BlobHeader, ElementType, GradientMode as BlobMode, Provenance};
use controller_core::fixed_point::{FixedPointSettings, Method};
use controller_core::{NetworkShape, Problem};
use host_support::states::{epoch_seed, sample_states, validation_seed};
use host_trainer::engine::optimal::{best_of_starts, OpenLoopSettings, Start};
use host_trainer::engine::{
    initial_parameters, Engine, EngineConfig, GradientMode, InitConfig, WarmStart,
};
use host_trainer::network::Precision;
use host_trainer::optim::{Adam, CosineAnnealing, Schedule};

use crate::Swarm;

/// Any failure, with its message.
pub type Error = std::boxed::Box<dyn std::error::Error + Send + Sync>;

/// The fixed-point settings of the swarm for N quadrotors: α = N/2, tol 1e-3, 500
/// iterations, 20 halvings.
///
/// The curvature of 𝓗 in u is (2β/N) e^{β‖u‖²/N} (1 + (2β/N)‖u‖² along u), about 1/N
/// near hover (‖u_i‖² ≈ M²g² = 0.25 per quadrotor): the quadrotor's α = 0.1 would
/// contract by only 1 − 0.1/N per iteration (500 iterations do not converge at
/// N = 100). α = N/2 makes α × curvature about 0.55–0.8 at the controls training visits,
/// so the iteration contracts in a few tens of steps for every N, and JFB's step α
/// weights every control alike, near the inverse curvature that the exact gradient
/// uses.
pub fn solver(count: usize) -> FixedPointSettings<f64> {
    FixedPointSettings {
        step_size: 0.5 * count as f64,
        tol: 1e-3,
        max_iter: 500,
        max_halvings: 20,
    }
}

/// The released script's value network, `Phi(3, 96, n)`: depth 3, width 96, rank
/// min(10, n + 1).
pub fn shape(count: usize, width: usize, depth: usize) -> NetworkShape {
    let d = 12 * count + 1;
    NetworkShape {
        input_dim: d,
        width,
        depth,
        rank: d.min(10),
    }
}

/// `count` initial states of the problem's distribution from `seed` (flat, n per
/// state; host-trainer's sampler, so the same seed gives the same states as its tools).
pub fn sample(problem: &Swarm<f64>, count: usize, seed: u64) -> Result<Vec<f64>, Error> {
    let n = problem.state_dim();
    let (mut mean, mut std) = (std::vec![0.0; n], std::vec![0.0; n]);
    problem.initial_mean(&mut mean)?;
    problem.initial_std(&mut std)?;
    Ok(sample_states(&mean, &std, count, seed)?.into_flat())
}

/// The held-out states' seed for a run's seed: neither the training seed nor the
/// validation seed.
pub fn held_out_seed(seed: u64) -> u64 {
    epoch_seed(seed ^ 0x4E1D_0075_7A7E_0000, u64::MAX)
}

/// The learning-rate schedule.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum ScheduleKind {
    /// Constant.
    Constant,
    /// Cosine from the learning rate to `min_lr` over the run.
    Cosine {
        /// The final learning rate.
        min_lr: f64,
    },
}

/// Everything that determines a training run.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Settings {
    /// Epochs (Adam steps).
    pub epochs: u64,
    /// Training-set size.
    pub batch: usize,
    /// A fresh training set every epoch (seed `epoch_seed(seed, epoch)`, as
    /// host-trainer's `--resample`) instead of one fixed set.
    pub resample: bool,
    /// The run's seed.
    pub seed: u64,
    /// Adam's (initial) learning rate.
    pub lr: f64,
    /// The schedule.
    pub schedule: ScheduleKind,
    /// The value network.
    pub shape: NetworkShape,
    /// w and A at θ₀.
    pub init: InitConfig,
    /// The control solve.
    pub solver: FixedPointSettings<f64>,
    /// The gradient mode.
    pub mode: GradientMode,
    /// Where each training solve starts.
    pub warm_start: WarmStart,
    /// The arithmetic of the network's products.
    pub precision: Precision,
    /// Validation states (0: none).
    pub val_size: usize,
    /// Validation interval (epochs; the last epoch is always validated).
    pub val_every: u64,
}

impl Settings {
    /// The preset for N quadrotors: the released script's network (3 × 96) and batch
    /// (50), JFB, Adam 1e-2 with a cosine to 1e-4, f32 products, the [`solver`],
    /// host-trainer's quadrotor initialisation (the paper's), 200 validation states
    /// every 50 epochs.
    pub fn preset(count: usize, epochs: u64) -> Self {
        Self {
            epochs,
            batch: 50,
            resample: false,
            seed: 0,
            lr: 1e-2,
            schedule: ScheduleKind::Cosine { min_lr: 1e-4 },
            shape: shape(count, 96, 3),
            init: InitConfig::PAPER,
            solver: solver(count),
            mode: GradientMode::Jfb,
            warm_start: WarmStart::PreviousStep,
            precision: Precision::F32,
            val_size: 200,
            val_every: 50,
        }
    }

    fn engine_config(&self) -> EngineConfig {
        EngineConfig {
            precision: self.precision,
            warm_start: self.warm_start,
            ..EngineConfig::new(self.mode, self.solver)
        }
    }
}

/// One epoch's numbers.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EpochRow {
    /// 1-based.
    pub epoch: u64,
    /// The training loss at the epoch's parameters (before its Adam step).
    pub loss: f64,
    /// The validation loss at the same parameters (NaN where not validated).
    pub val_loss: f64,
    /// The learning rate of the epoch's Adam step.
    pub lr: f64,
    /// Wall time of the epoch (gradient, validation, step), seconds.
    pub seconds: f64,
    /// Mean fixed-point iterations per solve of the training gradient.
    pub mean_fp_iters: f64,
    /// The most iterations of one solve.
    pub max_fp_iters: u32,
    /// Solves that hit max_iter.
    pub iteration_limit_hits: u64,
    /// Safeguard halvings of α.
    pub halvings: u64,
}

/// A finished run.
#[derive(Clone, Debug, PartialEq)]
pub struct Trained {
    /// The final parameters (after the last Adam step).
    pub params: Vec<f64>,
    /// One row per epoch.
    pub rows: Vec<EpochRow>,
}

/// Trains a controller for `problem`; `on_epoch` sees every row as it is made.
pub fn train(
    problem: &Swarm<f64>,
    settings: &Settings,
    mut on_epoch: impl FnMut(&EpochRow),
) -> Result<Trained, Error> {
    let train_states = sample(problem, settings.batch, settings.seed)?;
    let val_states = if settings.val_size > 0 {
        sample(problem, settings.val_size, validation_seed(settings.seed))?
    } else {
        Vec::new()
    };
    let mut params = initial_parameters(settings.shape, settings.seed, settings.init)?;
    let mut adam = Adam::new(params.len(), settings.lr);
    let mut schedule = match settings.schedule {
        ScheduleKind::Constant => Schedule::Constant,
        ScheduleKind::Cosine { min_lr } => Schedule::Cosine(CosineAnnealing::new(
            settings.lr,
            min_lr,
            settings.epochs,
            None,
        )),
    };
    let config = settings.engine_config();
    let mut rows = Vec::with_capacity(settings.epochs as usize);
    for epoch in 1..=settings.epochs {
        let clock = Instant::now();
        let engine = Engine::new(problem, settings.shape, &params, config)?;
        let fresh;
        let states = if settings.resample {
            fresh = sample(problem, settings.batch, epoch_seed(settings.seed, epoch))?;
            &fresh
        } else {
            &train_states
        };
        let g = engine.loss_and_gradient(states)?;
        let validate = !val_states.is_empty()
            && (epoch % settings.val_every.max(1) == 0 || epoch == settings.epochs);
        let val_loss = if validate {
            engine.loss_only(&val_states)?.loss
        } else {
            f64::NAN
        };
        if !g.loss.is_finite() {
            return Err(std::format!("epoch {epoch}: the training loss is {}", g.loss).into());
        }
        let lr = adam.lr;
        adam.step(&mut params, &g.gradient);
        schedule.step_adam(g.loss, &mut adam);
        let c = g.counters;
        let row = EpochRow {
            epoch,
            loss: g.loss,
            val_loss,
            lr,
            seconds: clock.elapsed().as_secs_f64(),
            mean_fp_iters: c.mean_fixed_point_iterations(),
            max_fp_iters: c.max_fixed_point_iterations,
            iteration_limit_hits: c.iteration_limit_hits,
            halvings: c.step_halvings,
        };
        on_epoch(&row);
        rows.push(row);
    }
    Ok(Trained { params, rows })
}

/// The deployed law's closed-loop cost per state (u_k = u*, the solve warm-started at
/// the previous step's u*; `host-trainer eval`'s evaluation), and its controls per
/// state (nt × m), the open-loop solve's warm start.
pub fn closed_loop(
    problem: &Swarm<f64>,
    shape: NetworkShape,
    params: &[f64],
    solver: FixedPointSettings<f64>,
    states: &[f64],
) -> Result<(Vec<f64>, Vec<Vec<f64>>), Error> {
    let mut config = EngineConfig::new(GradientMode::Implicit, solver);
    config.warm_start = WarmStart::PreviousStep;
    config.method = Method::Gradient;
    let engine = Engine::new(problem, shape, params, config)?;
    let costs = engine.loss_only(states)?.costs;
    let controls = states
        .chunks_exact(problem.state_dim())
        .map(|x0| engine.trajectory(x0).map(|t| t.controls))
        .collect::<Result<_, _>>()?;
    Ok((costs, controls))
}

/// The best open-loop cost per state of the same discrete problem, from u = 0, from
/// `warm` (the controller's controls, when given) and from `perturbed` perturbed starts
/// (0.3 per coordinate), with host-trainer's projected L-BFGS (`optimal`). Returns the
/// costs and how many best solves did not reach the tolerance.
pub fn open_loop(
    problem: &Swarm<f64>,
    states: &[f64],
    warm: Option<&[Vec<f64>]>,
    perturbed: usize,
    seed: u64,
    settings: &OpenLoopSettings,
) -> Result<(Vec<f64>, usize), Error> {
    use rayon::prelude::*;
    let n = problem.state_dim();
    let results: Vec<_> = states
        .par_chunks_exact(n)
        .enumerate()
        .map(|(i, x0)| {
            let mut starts = std::vec![Start::Zero];
            if let Some(w) = warm.and_then(|w| w.get(i)) {
                starts.push(Start::Controls(w.clone()));
            }
            starts.extend((0..perturbed).map(|k| Start::Perturbed {
                scale: 0.3,
                seed: epoch_seed(seed ^ i as u64, k as u64 + 1),
            }));
            best_of_starts(problem, x0, &starts, settings)
        })
        .collect::<Result<_, _>>()?;
    let unconverged = results
        .iter()
        .filter(|s| {
            s.best.termination != host_trainer::engine::optimal::OpenLoopTermination::Converged
        })
        .count();
    Ok((results.iter().map(|s| s.best.cost).collect(), unconverged))
}

/// The blob header of trained parameters (the problem's record inside).
pub fn header(
    problem: &Swarm<f64>,
    settings: &Settings,
    final_loss: f64,
) -> Result<BlobHeader, Error> {
    let provenance = Provenance {
        seed: settings.seed,
        epochs: u32::try_from(settings.epochs).unwrap_or(u32::MAX),
        mode: match settings.mode {
            GradientMode::Jfb => BlobMode::Jfb,
            GradientMode::JfbDiagonal => BlobMode::JfbDiagonal,
            GradientMode::Implicit => BlobMode::Implicit,
            GradientMode::Unrolled { iterations } => BlobMode::Unrolled { k: iterations },
            GradientMode::JfbSteps { steps } => BlobMode::JfbSteps { k: steps },
        },
        final_loss,
    };
    Ok(BlobHeader::new(
        *problem,
        settings.shape,
        settings.solver,
        provenance,
    )?)
}

/// The blob of `params` with its weights in `element` (f32 or f16; host-trainer's
/// export, which refuses weights that do not fit).
pub fn blob(header: &BlobHeader, params: &[f64], element: ElementType) -> Result<Vec<u8>, Error> {
    let header = header.clone().with_element(element);
    Ok(host_trainer::export::write_blob(&header, params)?)
}

/// What the swarm's program (`src/bin/quadrotor-swarm.rs`) trains with no other flag:
/// the settings of the best N = 6 run of this crate's README (19.7 min at 2 threads,
/// 1.16× the optimum): a 4 × 128 network (the released script's 3 × 96 ends at 1.26×),
/// fresh 50 states every epoch, JFB through the gradient iteration at α = 3 (N/2 for
/// N = 6: see [`solver`]), Adam from 3·10⁻³ on a cosine to 10⁻⁵ over 6500 epochs (4500
/// end at 1.19×; 6500 are what 20 minutes hold), w = 0 and a tenth of A's draw at the
/// start. For another N give `--alpha` (N/2).
pub fn program_preset() -> host_trainer::config::Preset {
    use host_trainer::config::{registered_default, Method, Preset, SchedulerConfig, SolverConfig};
    let epochs = 6500;
    Preset {
        epochs,
        lr: 3e-3,
        scheduler: SchedulerConfig::Cosine {
            min_lr: 1e-5,
            period: epochs,
            restart_mult: None,
        },
        batch: 50,
        solver: SolverConfig {
            alpha: 3.0,
            tol: 1e-3,
            max_iter: 500,
            method: Method::Gradient,
        },
        mode: host_trainer::config::GradMode::Jfb,
        init: InitConfig::SMALL_GRADIENT,
        width: 128,
        depth: 4,
        resample: true,
        val_every: 100,
        ..registered_default()
    }
}

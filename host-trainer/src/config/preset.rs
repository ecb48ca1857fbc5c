//! The training presets: what `train` does with no other flag, per problem
//! (docs/problems.md, "Training presets"; the evidence is docs/RESULTS.md, section 8).

use crate::network::Precision;
use controller_core::fixed_point::Method;
use controller_core::models::BICYCLES_PER_CIRCLE;
use controller_core::{Bicycles, Problem};

use super::{
    GradMode, InitConfig, ProblemConfig, ProblemKind, SchedulerConfig, SolverConfig, DEFAULT_DEPTH,
    DEFAULT_WIDTH,
};

/// Validation interval of the quadrotor preset: one validation of 500 states costs about
/// 3.3 training epochs (2.0 s against 0.6 s per epoch, measured), so every 50 epochs it
/// is 6 % of the run (every 10 it was 25 %).
pub const QUADROTOR_VAL_EVERY: u64 = 50;

/// Validation interval of the bicycle presets: a validation of 500 states costs about
/// 1.2 of the 20 bicycles' f32 training epochs and 0.9 of the 5 bicycles' (200 states),
/// so every 10 epochs took 10.3 % and 8 % of the runs (docs/perf/trainer.md); every 20
/// keeps them near 5 % and 4 %.
pub const BICYCLES_VAL_EVERY: u64 = 20;

/// Validation interval of the shared-network bicycle presets (N > 20 on circles of 20):
/// an epoch trains 200 circles of states, like the 20-bicycle preset's, while a
/// validation state holds N/20 circles: one validation of 500 states costs about 3 of
/// the 100 bicycles' epochs (2.1 s against 0.65 s, measured beside other work), so
/// every 250 epochs it is about 1 % of the run.
pub const SHARED_VAL_EVERY: u64 = 250;

/// The training preset of a problem: what `train` does with no other flag
/// (docs/problems.md, "Training presets"; the evidence is in docs/RESULTS.md, section 8).
#[derive(Clone, Debug, PartialEq)]
pub struct Preset {
    /// Epochs.
    pub epochs: u64,
    /// Learning rate (the initial one, for a schedule).
    pub lr: f64,
    /// Schedule.
    pub scheduler: SchedulerConfig,
    /// Batch (training-set size).
    pub batch: usize,
    /// Fixed-point solver.
    pub solver: SolverConfig,
    /// Gradient mode.
    pub mode: GradMode,
    /// Initialisation of w and A (not in the paper's table; see [`InitConfig`]).
    pub init: InitConfig,
    /// Hidden width of the network ([`DEFAULT_WIDTH`] for the built-in problems).
    pub width: usize,
    /// Depth nTh of the network ([`DEFAULT_DEPTH`] for the built-in problems).
    pub depth: usize,
    /// Fresh training states every epoch (the paper keeps one fixed set).
    pub resample: bool,
    /// Validation interval in epochs: the validation of 500 states stays under 10 % of
    /// the run (measured: one validation costs about 3.3 quadrotor training epochs and
    /// 0.5 bicycle epochs).
    pub val_every: u64,
    /// The arithmetic of the network passes: f32 products (issue 13: 1.45–1.67× faster
    /// per epoch than f64 products) and, since 2026-12-25, f32 activations (issue 26,
    /// goal 6: `f32-act`), for every built-in preset, with gradients within 2.4e-5 of
    /// f64's and trained controllers that score as the f32 and f64 ones do on held-out
    /// states (docs/perf/trainer.md); `--precision f64` is the path the
    /// finite-difference checks verify. [`registered_default`] keeps `f32`.
    pub precision: Precision,
    /// One value network shared over the problem's blocks where it has them
    /// (`--value-network`; docs/method.md, "A value network shared over blocks"): the
    /// bicycles beyond 20 on circles of 20 (N = 100: 1.024 × the optimum on held-out
    /// states, docs/RESULTS.md 4.1).
    pub shared: bool,
}

/// The final learning rate of the cosine schedules (the bicycle presets' too).
pub const COSINE_MIN_LR: f64 = 1e-5;

/// The preset for `kind` (and, for the bicycles, their number: 20 bicycles have their own
/// preset; N > 20 on circles of 20 each, N = 40, 60, …, 100, …, 1000, the 20-bicycle one
/// per circle with one value network shared over the circles; every other N the
/// 5-bicycle one). It assumes the default circles (`--circles` other than ⌈N/20⌉ may
/// leave no blocks to share over: the network is then over the whole state).
///
/// The quadrotor's is the paper's. The bicycles' departs from the paper's in five ways,
/// each measured in docs/RESULTS.md, section 8:
/// - `jfb-diag` instead of `jfb`: the paper's JFB weights steering and acceleration
///   alike, while their curvatures differ by up to 2.2×, so its direction is biased and
///   it settles 20–50 % above the optimum; through the Newton-scaled map it is the exact
///   gradient at JFB's cost;
/// - a cosine schedule instead of ReduceLROnPlateau, which cut JFB's step size by 16–64×
///   within the first few hundred epochs;
/// - the training states: for 5 bicycles one fixed set of 200 instead of 300 (better on
///   every seed than 300 fresh states, at two thirds of the epoch), for 20 bicycles a
///   fresh set every epoch instead of one fixed set;
/// - more epochs (the paper's 150 leave 5 bicycles far from converged);
/// - the Newton solve of the control (the same fixed points in 2 iterations instead of
///   about 70), and w = 0 with a tenth of A's draw at initialisation.
pub fn preset(kind: ProblemKind, bicycles: usize) -> Preset {
    match kind {
        ProblemKind::Quadrotor => Preset {
            epochs: 600,
            lr: 1e-3,
            scheduler: SchedulerConfig::Constant,
            batch: 50,
            solver: SolverConfig {
                alpha: 0.1,
                tol: 1e-3,
                max_iter: 500,
                method: Method::Gradient,
            },
            mode: GradMode::Jfb,
            init: InitConfig::PAPER,
            width: DEFAULT_WIDTH,
            depth: DEFAULT_DEPTH,
            resample: false,
            val_every: QUADROTOR_VAL_EVERY,
            precision: Precision::F32Act,
            shared: false,
        },
        ProblemKind::Bicycles => {
            let solver = SolverConfig {
                alpha: 0.1,
                tol: 1e-4,
                max_iter: 1000,
                method: Method::Newton,
            };
            // 5 bicycles: one fixed set of 200 states (RESULTS 8.6, rows fixed800 and
            // fixed200: a fixed set scores better than fresh states on every seed, on
            // the held-out and on the validation states, and 200 states as well as 300
            // at two thirds of the epoch). 20 bicycles: fresh states every epoch
            // (RESULTS 8.3).
            // Circles of 20 (N = 40, 60, …, 100, …, 1000): the 20-bicycle preset, per
            // circle, with one network shared over the circles and 200 circles of
            // training states per epoch.
            let circles = Problem::<f64>::value_blocks(&Bicycles::<f64>::new(bicycles));
            let per_circle = bicycles.checked_div(circles).unwrap_or(0);
            let shared = circles > 1 && per_circle == BICYCLES_PER_CIRCLE;
            let (epochs, lr, batch, val_every, resample) = if bicycles == 20 {
                (BICYCLES20_EPOCHS, 5e-3, 200, BICYCLES_VAL_EVERY, true)
            } else if shared {
                (
                    BICYCLES20_EPOCHS,
                    5e-3,
                    (200 / circles).max(1),
                    SHARED_VAL_EVERY,
                    true,
                )
            } else {
                (BICYCLES_EPOCHS, 3e-3, 200, BICYCLES_VAL_EVERY, false)
            };
            Preset {
                epochs,
                lr,
                scheduler: SchedulerConfig::Cosine {
                    min_lr: COSINE_MIN_LR,
                    period: epochs,
                    restart_mult: None,
                },
                batch,
                solver,
                mode: GradMode::JfbDiag,
                init: InitConfig::SMALL_GRADIENT,
                width: DEFAULT_WIDTH,
                depth: DEFAULT_DEPTH,
                resample,
                val_every,
                precision: Precision::F32Act,
                shared,
            }
        }
    }
}

/// Epochs of the 5-bicycle preset (and of every N but 20).
pub const BICYCLES_EPOCHS: u64 = 800;

/// Epochs of the 20-bicycle preset.
pub const BICYCLES20_EPOCHS: u64 = 2000;

/// The preset of a run's problem: [`preset()`] for a built-in one, the one registered
/// with [`register_preset`] for a registered problem, or else [`registered_default`].
pub fn preset_of(problem: &ProblemConfig) -> Preset {
    match problem {
        ProblemConfig::Quadrotor(_) => preset(ProblemKind::Quadrotor, 0),
        ProblemConfig::Bicycles(b) => preset(ProblemKind::Bicycles, b.count),
        ProblemConfig::Record(r) => {
            let id = r.record().id;
            let list = match PRESETS.read() {
                Ok(list) => list,
                Err(poisoned) => poisoned.into_inner(),
            };
            list.iter()
                .find(|(i, _)| *i == id)
                .map(|(_, p)| p.clone())
                .unwrap_or_else(registered_default)
        }
    }
}

static PRESETS: std::sync::RwLock<Vec<(u32, Preset)>> = std::sync::RwLock::new(Vec::new());

/// Sets the preset of the registered problem with record id `id` (what `train` does for
/// it with no other flag); the last call wins.
pub fn register_preset(id: u32, preset: Preset) {
    let mut list = match PRESETS.write() {
        Ok(list) => list,
        Err(poisoned) => poisoned.into_inner(),
    };
    list.retain(|(i, _)| *i != id);
    list.push((id, preset));
}

/// The preset of a registered problem that registers none: the quadrotor's (the
/// paper's: JFB through the plain gradient iteration, Adam at 10⁻³ on 50 fixed states,
/// 600 epochs), which assumes nothing of the problem's Hessian, with f32 products and
/// f64 activations (`--precision f32`): f32 activations are measured on the built-in
/// problems only (docs/perf/trainer.md), so a problem of a user's keeps the arithmetic
/// its runs were made with until it chooses.
pub fn registered_default() -> Preset {
    Preset {
        precision: Precision::F32,
        ..preset(ProblemKind::Quadrotor, 0)
    }
}

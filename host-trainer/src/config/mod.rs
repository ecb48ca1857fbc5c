//! The configuration of a training run as library types: everything that determines a
//! run, with every default resolved.
//!
//! A run is a [`TrainConfig`]: the problem ([`ProblemConfig`], controller-core's model in
//! run-file form), the network, the fixed-point solver, the gradient and the optimisation.
//! [`TrainConfig::preset`] gives what `train` does with no other flag; the `with_*`
//! methods change one setting; [`TrainConfig::validate`] checks every field against the
//! limits the engine and the blob accept. The command line ([`crate::cli`]) only turns
//! flags into such overrides, and the experiments, `quickstart` and the tests configure
//! runs through these types, never through argv. The resolved value goes into
//! `summary.json` and the checkpoint, so a run is fully described by its outputs.
//!
//! | module | what it holds |
//! |---|---|
//! | [`problem`] | [`ProblemKind`], [`ProblemConfig`] and its conversion to the model |
//! | [`preset`](mod@preset) | [`Preset`] and [`preset()`]: the training presets |
//! | [`builder`] | [`TrainConfig::preset`], the `with_*` overrides and [`TrainConfig::validate`] |

pub mod builder;
pub mod preset;
pub mod problem;

use clap::ValueEnum;
use serde::{Deserialize, Serialize};

pub use crate::network::init::InitConfig;
use crate::optim::{Adam, CosineAnnealing, ReduceLrOnPlateau, Schedule};
pub use builder::ConfigError;
pub use controller_core::fixed_point::Method;
pub use host_support::args::BlobElement;
pub use preset::{
    preset, preset_of, register_preset, registered_default, Preset, BICYCLES20_EPOCHS,
    BICYCLES_EPOCHS, BICYCLES_VAL_EVERY, COSINE_MIN_LR, QUADROTOR_VAL_EVERY, SHARED_VAL_EVERY,
};
pub use problem::{
    BicyclesConfig, ProblemConfig, ProblemKind, QuadrotorConfig, RecordConfig, BIKE_DEFAULT_COUNT,
    BIKE_MAX_COUNT,
};

// Defaults that are not part of a preset. Public so that other tools and tests use the
// same numbers.
/// Default network width (the paper's 128 units).
pub const DEFAULT_WIDTH: usize = 128;
/// Default network depth nTh (the paper's 4 layers).
pub const DEFAULT_DEPTH: usize = 4;
/// Upper bound of the default rank r = min(10, n + 1).
pub const DEFAULT_RANK_CAP: usize = 10;
/// Default validation-set size.
pub const DEFAULT_VAL_SIZE: usize = 500;
/// Default seed.
pub const DEFAULT_SEED: u64 = 0;
/// Default checkpoint interval (epochs).
pub const DEFAULT_CHECKPOINT_EVERY: u64 = 10;

/// The bounds of K (`--unroll-k`, `gradient.unroll_k`): max_iter's, under K's own name
/// (issue 25, minor: `--unroll-k 0` was reported as "the iteration cap max_iter must
/// be …").
pub const UNROLL_K_LIMIT: controller_core::limits::Limit = controller_core::limits::Limit {
    what: "the number K of differentiated fixed-point iterations",
    reason: "as many as one solve may take; the tape, hence the memory, grows linearly with K",
    ..controller_core::limits::MAX_ITER
};
/// Default number of fixed-point iterations differentiated through in `--mode unrolled`.
/// Not fixed by the paper: memory grows linearly with it.
pub const DEFAULT_UNROLL_K: usize = 100;

/// Attached steps of `--mode jfb-k` when `--unroll-k` is not given.
pub const DEFAULT_JFB_STEPS: usize = 5;

/// Validation interval in epochs of the experiments (`experiment --val-every`;
/// validation is reporting only). The training presets use
/// [`preset::QUADROTOR_VAL_EVERY`] and [`preset::BICYCLES_VAL_EVERY`].
pub const DEFAULT_VAL_EVERY: u64 = 10;
/// Plateau scheduler defaults of the bicycle presets: factor, patience, floor.
pub const PLATEAU_DEFAULTS: (f64, u64, f64) = (0.5, 10, 1e-8);

/// Default growth of the cycle length of the warm-restart schedule.
pub const DEFAULT_RESTART_MULT: u64 = 2;
/// Default tolerance of the `optimal` trajectory solver.
pub const DEFAULT_OPTIMAL_TOL: f64 = 1e-8;
/// Default iteration cap of the `optimal` trajectory solver.
pub const DEFAULT_OPTIMAL_MAX_ITERS: usize = 20_000;

/// How the gradient of the loss with respect to the network parameters is computed.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "snake_case")]
pub enum GradMode {
    /// Jacobian-free backpropagation: differentiate one application of T at the fixed point.
    #[default]
    Jfb,
    /// JFB through the Newton-scaled map Π(u + D⁻¹∇_u𝓗), D = |diag ∂²_uu𝓗| at the fixed
    /// point held fixed: jfb's cost, and the exact gradient where ∂²_uu𝓗 is diagonal
    /// (the bicycles).
    JfbDiag,
    /// Exact implicit-function gradient (solves a linear system per sample and step).
    Implicit,
    /// Backpropagate through K fixed-point iterations (memory grows with K).
    Unrolled,
    /// JFB with K attached steps: differentiate K applications of T from the fixed point
    /// (--unroll-k, default 5), a truncated Neumann series of the exact gradient.
    JfbK,
}

impl GradMode {
    /// The name on the command line and in reports.
    pub fn name(self) -> &'static str {
        match self {
            GradMode::Jfb => "jfb",
            GradMode::JfbDiag => "jfb-diag",
            GradMode::Implicit => "implicit",
            GradMode::Unrolled => "unrolled",
            GradMode::JfbK => "jfb-k",
        }
    }
}

/// Value-network architecture and initialisation.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct NetworkConfig {
    /// Width W.
    pub width: usize,
    /// Depth nTh.
    pub depth: usize,
    /// Rank r of A.
    pub rank: usize,
    /// w and A's scale at θ₀ (absent from run files written before this setting, which
    /// all used [`InitConfig::PAPER`]).
    #[serde(default)]
    pub init: InitConfig,
    /// The factor c on the time input: the network is trained on (z, c·t), and c is
    /// folded into the written weights (crate::network::time_scale). 1 leaves the time
    /// as it is; absent from run files written before this setting, which all used 1.
    #[serde(
        default = "unit_time_scale",
        skip_serializing_if = "is_unit_time_scale"
    )]
    pub time_scale: f64,
    /// One network ψ shared over the problem's K blocks, φ(t, z) = Σ_k ψ(t, z_k − o_k)
    /// (`controller_core::value_net::shared`), instead of one over the whole state;
    /// absent (false) from run files written before this setting.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub shared: bool,
}

impl NetworkConfig {
    /// The network's input dimension d for `problem`: n + 1, or n/K + 1 when shared
    /// over its K = `Problem::value_blocks` blocks (`None`: shared, but the problem has
    /// no blocks).
    pub fn input_dim<P: controller_core::Problem<f64> + ?Sized>(
        &self,
        problem: &P,
    ) -> Option<usize> {
        let n = problem.state_dim();
        if !self.shared {
            return Some(n + 1);
        }
        let k = problem.value_blocks();
        (k > 1 && n.is_multiple_of(k)).then(|| n / k + 1)
    }
}

/// Why a shared network is refused for a problem without blocks.
pub const SHARED_NEEDS_BLOCKS: &str = "a value network shared over blocks needs a problem whose     state is K > 1 equal blocks (Problem::value_blocks; the bicycles on K circles of equal size,     e.g. --bicycles 100); use --value-network whole";

/// The default factor on the time input.
pub const DEFAULT_TIME_SCALE: f64 = 1.0;

fn unit_time_scale() -> f64 {
    DEFAULT_TIME_SCALE
}

fn is_unit_time_scale(c: &f64) -> bool {
    *c == DEFAULT_TIME_SCALE
}

/// Fixed-point solver settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SolverConfig {
    /// Step size α.
    pub alpha: f64,
    /// Residual tolerance.
    pub tol: f64,
    /// Iteration cap.
    pub max_iter: usize,
    /// The iteration of the solve (absent from run files written before this setting,
    /// which all used [`Method::Gradient`]).
    #[serde(default)]
    pub method: Method,
}

/// Gradient settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct GradientConfig {
    /// Gradient mode.
    pub mode: GradMode,
    /// Iterations differentiated through (`Some` exactly for `unrolled` and `jfb-k`).
    pub unroll_k: Option<usize>,
    /// Epoch interval of the JFB/implicit cosine, 0 = never.
    pub cosine_every: u64,
    /// λ of the damped implicit gradient (absent from older run files: 0, exact).
    #[serde(default)]
    pub damping: f64,
    /// μ_hjb, the weight of the HJB-residual penalty (`engine::penalty`; absent from run
    /// files written before it, which had none).
    #[serde(default)]
    pub hjb_penalty: f64,
    /// μ_T, the weight of the terminal-value penalty (absent from older run files).
    #[serde(default)]
    pub terminal_penalty: f64,
    /// The arithmetic of the network passes' products (absent from older run files: f64).
    #[serde(default)]
    pub precision: crate::network::Precision,
}

impl GradientConfig {
    /// The engine's penalty weights.
    pub fn penalties(&self) -> crate::engine::Penalties {
        crate::engine::Penalties {
            hjb: self.hjb_penalty,
            terminal: self.terminal_penalty,
        }
    }
}

/// Learning-rate schedule settings.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum SchedulerConfig {
    /// Constant learning rate.
    Constant,
    /// ReduceLROnPlateau on the training loss.
    Plateau {
        /// Reduction factor.
        factor: f64,
        /// Patience in epochs.
        patience: u64,
        /// Floor of the learning rate.
        min_lr: f64,
    },
    /// Cosine annealing from the run's rate to `min_lr` (see [`CosineAnnealing`]).
    Cosine {
        /// The rate at the end of a cycle.
        min_lr: f64,
        /// Length of the (first) cycle in epochs.
        period: u64,
        /// Growth of the cycle at each warm restart; `None` = one cycle, no restart.
        restart_mult: Option<u64>,
    },
}

impl SchedulerConfig {
    /// The paper's plateau schedule (factor 0.5, patience 10, min 1e-8).
    pub fn plateau_default() -> Self {
        let (factor, patience, min_lr) = PLATEAU_DEFAULTS;
        SchedulerConfig::Plateau {
            factor,
            patience,
            min_lr,
        }
    }

    /// A fresh schedule state for this configuration, for a run whose rate starts at `lr`.
    pub fn build(&self, lr: f64) -> Schedule {
        match *self {
            SchedulerConfig::Constant => Schedule::Constant,
            SchedulerConfig::Cosine {
                min_lr,
                period,
                restart_mult,
            } => Schedule::Cosine(CosineAnnealing::new(lr, min_lr, period, restart_mult)),
            SchedulerConfig::Plateau {
                factor,
                patience,
                min_lr,
            } => Schedule::Plateau(ReduceLrOnPlateau::new(factor, patience, min_lr)),
        }
    }
}

/// Optimization and bookkeeping settings of a training run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainingConfig {
    /// Number of epochs.
    pub epochs: u64,
    /// Training-set size (one batch per epoch).
    pub batch: usize,
    /// Initial learning rate.
    pub lr: f64,
    /// Training seed (training set, initialisation).
    pub seed: u64,
    /// Validation-set size.
    pub val_size: usize,
    /// Validation seed.
    pub val_seed: u64,
    /// Schedule.
    pub scheduler: SchedulerConfig,
    /// Checkpoint interval in epochs, 0 = never.
    pub checkpoint_every: u64,
    /// Validation interval in epochs (≥ 1; the last epoch is always validated).
    #[serde(default = "one")]
    pub val_every: u64,
    /// Samples per parallel chunk (the results depend on it, not on the thread count).
    #[serde(default = "default_chunk_size")]
    pub chunk_size: usize,
    /// A fresh training set every epoch (seeded by `seed` and the epoch) instead of one
    /// fixed set; absent in older run files, which used the fixed set.
    #[serde(default)]
    pub resample: bool,
    /// Worker threads, 0 = rayon's default.
    pub threads: usize,
    /// Element type of the exported controller.blob (absent in older run files, which
    /// wrote f32).
    #[serde(default)]
    pub element: BlobElement,
    /// A supervised start (∇_zφ fitted to open-loop costates before the first epoch;
    /// [`crate::supervised`]); absent when off, so that run files without one read and
    /// write as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub supervised: Option<crate::supervised::SupervisedConfig>,
    /// Several short starts, the best continued ([`crate::starts`]); absent when off,
    /// so that run files without one read and write as before.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub starts: Option<StartsConfig>,
}

/// The multi-start of a run (`train --starts K --start-epochs E`, [`crate::starts`]):
/// `count` candidates of `epochs` epochs each.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct StartsConfig {
    /// K, the candidates (≥ 2; one candidate is a plain run and is written as no
    /// multi-start at all).
    pub count: usize,
    /// E, the epochs each candidate trains before the selection (at most the run's; all
    /// of them: K whole runs, the best kept).
    pub epochs: u64,
}

fn one() -> u64 {
    1
}

fn default_chunk_size() -> usize {
    crate::engine::DEFAULT_CHUNK_SIZE
}

/// Everything that determines a training run, with every default resolved.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    /// The problem instance.
    pub problem: ProblemConfig,
    /// The network architecture.
    pub network: NetworkConfig,
    /// The fixed-point solver.
    pub solver: SolverConfig,
    /// The gradient mode.
    pub gradient: GradientConfig,
    /// Optimization and bookkeeping.
    pub training: TrainingConfig,
}

impl TrainConfig {
    /// Configuration fields that may differ between a checkpoint and the run resuming it:
    /// they do not change the numbers computed (the epoch count only says when to stop; the
    /// element type only how controller.blob stores the result).
    pub const RESUME_MAY_DIFFER: &'static [&'static str] = &[
        "training.epochs",
        "training.checkpoint_every",
        "training.val_every",
        "training.threads",
        "training.element",
    ];

    /// A fresh Adam optimizer with this run's learning rate.
    pub fn adam(&self, n_params: usize) -> Adam {
        Adam::new(n_params, self.training.lr)
    }

    /// A fresh schedule for this run.
    pub fn schedule(&self) -> Schedule {
        self.training.scheduler.build(self.training.lr)
    }
}

//! `train`'s flags (network, solver, gradient, optimisation, run) and their resolution
//! into a [`TrainConfig`]: the flags given, over [`TrainConfig::preset`].

use std::path::PathBuf;

use controller_core::limits;
use host_support::states::validation_seed;

use crate::config::builder::LEARNING_RATE;
use crate::config::DEFAULT_TIME_SCALE;
use clap::Args;

use super::validate::*;
use super::*;

/// The most candidates `--starts` takes (each trains `--start-epochs` epochs).
const MAX_STARTS: usize = 64;

/// Value-network architecture.
#[derive(Args, Debug, Clone, Default)]
#[command(next_help_heading = "Network")]
pub struct NetworkArgs {
    /// Width of the residual network (units per layer). [default: 128]
    #[arg(long, value_name = "UNITS")]
    pub width: Option<usize>,

    /// Depth nTh of the residual network (number of layers, ≥ 2). [default: 4]
    #[arg(long, value_name = "LAYERS")]
    pub depth: Option<usize>,

    /// Rank r of the quadratic term ½ sᵀ(AᵀA)s, 1 ≤ r ≤ n + 1. [default: min(10, n + 1)]
    #[arg(long, value_name = "R")]
    pub rank: Option<usize>,

    /// Initial value of every entry of w, the output weights of N(s) in φ. [default: 1 for
    /// the quadrotor (docs/problems.md); 0 for the bicycles, so that their initial controls lie
    /// inside the bounds instead of on them]
    #[arg(long, value_name = "VALUE", allow_negative_numbers = true)]
    pub init_w: Option<f64>,

    /// Factor on the Xavier-uniform draw of A at initialisation (> 0: A = 0 would never
    /// move). [default: 1 for the quadrotor (docs/problems.md); 0.1 for the bicycles]
    #[arg(long, value_name = "FACTOR")]
    pub init_a_scale: Option<f64>,

    /// How the time enters the network: it sees (z, c·t) instead of (z, t), so the
    /// t-columns of K₀ and A and the t-entry of c start at c times their usual scale and
    /// move at c times Adam's step. c is folded into the written weights (weights.json,
    /// controller.blob take t as before). 1e-3 ≤ c ≤ 1e3. [default: 1]
    #[arg(long, value_name = "C")]
    pub time_scale: Option<f64>,

    /// What the value network sees: `whole`, one network over the whole state (input
    /// n + 1), or `shared`, one network ψ shared over the problem's K equal blocks,
    /// φ(t, z) = Σ_k ψ(t, z_k − o_k) (input n/K + 1; the bicycles on K > 1 circles of
    /// equal size, e.g. --bicycles 100 or 1000, each circle in its centre's frame;
    /// docs/method.md). [default: shared for the bicycles beyond 20 on circles of 20
    /// (N = 40, 60, …, 100, …, 1000), whole otherwise]
    #[arg(long, value_enum, value_name = "KIND")]
    pub value_network: Option<ValueNetworkKind>,
}

/// `--value-network`: one network over the whole state, or one shared over blocks.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum ValueNetworkKind {
    /// One network over the whole state (input dimension n + 1).
    Whole,
    /// One network shared over the problem's K blocks (input dimension n/K + 1).
    Shared,
}

/// Fixed-point solver of the control (u* = T(u*)).
#[derive(Args, Debug, Clone, Default)]
#[command(next_help_heading = "Fixed-point solver")]
pub struct SolverArgs {
    /// Step size α of T(u) = Π_U(u + α ∇_u H); halved per sample by the safeguard where a
    /// step does not reduce the residual. [default: 0.1]
    #[arg(long, value_name = "STEP", allow_negative_numbers = true)]
    pub alpha: Option<f64>,

    /// Convergence tolerance on the residual ‖T(u) − u‖/α. [default: quadrotor 1e-3,
    /// bicycles 1e-4]
    #[arg(long, value_name = "TOL", allow_negative_numbers = true)]
    pub tol: Option<f64>,

    /// Iteration cap per (sample, time step); solves that reach it are counted in the
    /// metrics (max_iter_hits). [default: quadrotor 500, bicycles 1000]
    #[arg(long, value_name = "ITERS")]
    pub max_iter: Option<usize>,

    /// Iteration that reaches the fixed point: gradient (u ← T(u), docs/problems.md) or newton
    /// (per-coordinate Newton steps where ∇²_uu H is diagonal, as for the bicycles: the
    /// same stopping residual in a few iterations instead of about 100; or the problem's
    /// own Newton candidate where it supplies one, `Problem::newton_candidate`; elsewhere
    /// the gradient iteration). The unrolled gradient always differentiates the gradient
    /// iteration. [default: gradient; train on the bicycles: newton]
    #[arg(long, value_enum, value_name = "METHOD")]
    pub solver: Option<SolverMethod>,
}

/// Gradient mode.
#[derive(Args, Debug, Clone, Default)]
#[command(next_help_heading = "Gradient")]
pub struct GradientArgs {
    /// Gradient mode: jfb (Jacobian-free backpropagation, the paper's method), jfb-diag (JFB
    /// through the Newton-scaled map), implicit (exact implicit-function gradient),
    /// unrolled (backpropagation through the iterations) or jfb-k (JFB with K attached
    /// steps). [default: quadrotor jfb; bicycles jfb-diag, which the paper does not have:
    /// the paper's jfb settles 20-50 % above the optimum there (docs/RESULTS.md, § 8)]
    #[arg(long, value_enum, value_name = "MODE")]
    pub mode: Option<GradMode>,

    /// Number K of fixed-point iterations differentiated through: from u = 0 for --mode
    /// unrolled, from the fixed point for --mode jfb-k (memory grows linearly with K).
    /// [default: unrolled 100, jfb-k 5]
    #[arg(long, value_name = "K")]
    pub unroll_k: Option<usize>,

    /// Damping λ of --mode implicit: solve (∂_u𝓗_uu − λI) w = −ū instead of the exact
    /// system. 0 is the exact gradient; large λ approaches jfb with α = 1/λ.
    /// docs/RESULTS.md, section 8.2. [default: 0]
    #[arg(long, value_name = "LAMBDA", allow_negative_numbers = true)]
    pub damping: Option<f64>,

    /// Arithmetic of the network passes' large products (K_l X, K_lᵀ E, E Xᵀ): f32,
    /// widened into f64, with the activations, the rollout, the solve, the adjoint and
    /// every sum across steps and samples still in f64; f32-act, the same with the
    /// activations σ and tanh in f32 too; or f64 throughout, the path the
    /// finite-difference checks verify. f32 makes an epoch 1.45–1.67× faster than f64;
    /// the gradients are within 2.4e-5 of f64's and the trained controllers score as the
    /// f64 ones do (docs/perf/trainer.md). Validation uses the same arithmetic. The
    /// paper trains in f32 throughout. [default: train: f32-act for the built-in
    /// problems, f32 for a registered one; grad: f64]
    #[arg(long, value_enum, value_name = "P")]
    pub precision: Option<crate::network::Precision>,
}

/// `train`: flags of a training run.
#[derive(Args, Debug, Clone)]
pub struct TrainArgs {
    /// Problem and constants.
    #[command(flatten)]
    pub problem: ProblemArgs,

    /// Network architecture.
    #[command(flatten)]
    pub network: NetworkArgs,

    /// Fixed-point solver.
    #[command(flatten)]
    pub solver: SolverArgs,

    /// Gradient mode.
    #[command(flatten)]
    pub gradient: GradientArgs,

    /// Number of epochs (one pass over the training set = one Adam step with the default
    /// training-set size). [default: quadrotor 600; bicycles 800, 20 bicycles 2000, where
    /// the paper has 150 and 1500]
    #[arg(long, value_name = "N", help_heading = "Training")]
    pub epochs: Option<u64>,

    /// Number of initial states in the training set, all used in each epoch (one fixed
    /// set, or a fresh one every epoch with --resample).
    /// [default: quadrotor 50, bicycles 200 (the paper: 300), 20 bicycles 200]
    #[arg(long, value_name = "STATES", help_heading = "Training")]
    pub batch: Option<usize>,

    /// Adam learning rate. [default: quadrotor 1e-3; bicycles 3e-3 (the paper: 1e-2), 20
    /// bicycles 5e-3]
    #[arg(
        long,
        value_name = "RATE",
        allow_negative_numbers = true,
        help_heading = "Training"
    )]
    pub lr: Option<f64>,

    /// Seed of the training set and the network initialisation; the whole run is
    /// reproducible from it. [default: 0]
    #[arg(long, value_name = "SEED", help_heading = "Training")]
    pub seed: Option<u64>,

    /// Number of validation states (scored each epoch, never trained on). [default: 500]
    #[arg(long, value_name = "STATES", help_heading = "Training")]
    pub val_size: Option<usize>,

    /// Seed of the validation set. [default: --seed XOR 0x5EED00007A11DA7E]
    #[arg(long, value_name = "SEED", help_heading = "Training")]
    pub val_seed: Option<u64>,

    /// Learning-rate schedule. [default: quadrotor constant; bicycles cosine to 1e-5, where
    /// the paper has plateau: its cuts stalled JFB's step size (docs/RESULTS.md, § 8)]
    #[arg(long, value_enum, value_name = "KIND", help_heading = "Training")]
    pub scheduler: Option<SchedulerKind>,

    /// Plateau schedule: multiply the learning rate by this factor (0 < f < 1) when the
    /// training loss has not improved by 1e-4 (relative) for more than --plateau-patience
    /// epochs. [default: 0.5]
    #[arg(
        long,
        value_name = "FACTOR",
        allow_negative_numbers = true,
        help_heading = "Training"
    )]
    pub plateau_factor: Option<f64>,

    /// Plateau schedule: epochs without improvement tolerated before reducing. [default: 10]
    #[arg(long, value_name = "EPOCHS", help_heading = "Training")]
    pub plateau_patience: Option<u64>,

    /// Plateau and cosine schedules: the learning rate never goes below this (the cosine
    /// schedules end each cycle at it). [default: plateau 1e-8, cosine 1e-5]
    #[arg(
        long,
        value_name = "RATE",
        allow_negative_numbers = true,
        help_heading = "Training"
    )]
    pub min_lr: Option<f64>,

    /// Warm restarts: length of the first cycle in epochs. [default: three cycles fill the
    /// run, epochs / (1 + m + m²)]
    #[arg(long, value_name = "EPOCHS", help_heading = "Training")]
    pub restart_period: Option<u64>,

    /// Warm restarts: each cycle is this many times as long as the one before. [default: 2]
    #[arg(long, value_name = "M", help_heading = "Training")]
    pub restart_mult: Option<u64>,

    /// Weight μ of the HJB-residual penalty μ Σ_k h (∂_tφ + ∇_zφᵀf + L)² along each
    /// rollout (NeuralOC), differentiated with the rollout held fixed; one more gradient
    /// and second-order pass per step, about twice the epoch. 0 = off (the paper's loss).
    /// docs/RESULTS.md, section 8.6, measures it.
    #[arg(
        long,
        value_name = "MU",
        default_value_t = 0.0,
        allow_negative_numbers = true,
        help_heading = "Training"
    )]
    pub hjb_penalty: f64,

    /// Weight μ of the terminal-value penalty μ (φ(T, z_T) − G(z_T))² (NeuralOC),
    /// differentiated with the rollout held fixed. 0 = off (the paper's loss).
    #[arg(
        long,
        value_name = "MU",
        default_value_t = 0.0,
        allow_negative_numbers = true,
        help_heading = "Training"
    )]
    pub terminal_penalty: f64,

    /// A supervised start: before the first epoch, solve the open-loop problem from S
    /// states of the initial distribution (from u = 0) and fit ∇_zφ to their costates
    /// along the optimal paths, then train from there. For problems where training from
    /// scratch settles on a worse plan (docs/method.md, "The supervised start"). 0 = off.
    #[arg(
        long,
        value_name = "S",
        default_value_t = 0,
        help_heading = "Supervised start"
    )]
    pub supervised_start: usize,

    /// Adam steps of the supervised fit. [default: 2000]
    #[arg(long, value_name = "STEPS", help_heading = "Supervised start")]
    pub supervised_steps: Option<u64>,

    /// Samples (t_k, z_k, λ_{k+1}) per step of the supervised fit. [default: 500]
    #[arg(long, value_name = "N", help_heading = "Supervised start")]
    pub supervised_batch: Option<usize>,

    /// Learning rate of the supervised fit (a cosine to a hundredth of it). [default: 1e-3]
    #[arg(
        long,
        value_name = "LR",
        allow_negative_numbers = true,
        help_heading = "Supervised start"
    )]
    pub supervised_lr: Option<f64>,

    /// Tolerance of the supervised start's open-loop solves (projected-gradient norm).
    /// [default: 1e-6]
    #[arg(
        long,
        value_name = "TOL",
        allow_negative_numbers = true,
        help_heading = "Supervised start"
    )]
    pub supervised_tol: Option<f64>,

    /// Weight μ of the guidance term: during the first --supervised-epochs epochs, μ_e ∇_θE
    /// (E the costate error on a fresh minibatch of the same samples) is added to the
    /// training gradient, μ_e falling linearly from μ to 0. 0 = off: the fit only.
    /// [default: 0]
    #[arg(
        long,
        value_name = "MU",
        allow_negative_numbers = true,
        help_heading = "Supervised start"
    )]
    pub supervised_weight: Option<f64>,

    /// Epochs of the guidance term. [default: half of --epochs]
    #[arg(long, value_name = "EPOCHS", help_heading = "Supervised start")]
    pub supervised_epochs: Option<u64>,

    /// Several starts, the best continued: train K candidates (the run's seed and K − 1
    /// derived ones) for --start-epochs epochs each, score them on the run's validation
    /// set, and continue the lowest to --epochs. The weights are those of `train --seed`
    /// with the chosen candidate's seed (starts.json names it); the time counts all K.
    /// 1 = off.
    #[arg(long, value_name = "K", help_heading = "Training")]
    pub starts: Option<usize>,

    /// Epochs of each candidate of --starts before the selection; --epochs makes the
    /// candidates whole runs and keeps the best. [default: a quarter of --epochs]
    #[arg(long, value_name = "E", help_heading = "Training")]
    pub start_epochs: Option<u64>,

    /// Draw a fresh training set from the initial distribution every epoch (seeded by
    /// --seed and the epoch, so the run stays reproducible) instead of the paper's one
    /// fixed set of --batch states. [default: 20 bicycles on; 5 bicycles and quadrotor off]
    #[arg(long, value_name = "BOOL", help_heading = "Training", num_args = 0..=1, default_missing_value = "true")]
    pub resample: Option<bool>,

    /// Write DIR/checkpoint.json every N epochs (and after the last); 0 disables
    /// checkpoints (and so --resume).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_CHECKPOINT_EVERY, help_heading = "Run")]
    pub checkpoint_every: u64,

    /// Score the validation set every N epochs (and at the last); the other epochs' rows
    /// of metrics.csv have val_loss NaN. Validation is reporting only and runs the
    /// rollout alone (no gradient); the defaults keep it under 10 % of a run: one
    /// validation of 500 states costs about 4 quadrotor epochs, 0.9 five-bicycle and 1.2
    /// twenty-bicycle epochs (measured 6–7 % of the quadrotor run; every 10 epochs 8 %
    /// and 10.3 % of the bicycle runs, hence 20). [default: quadrotor 50, bicycles 20]
    #[arg(long, value_name = "N", help_heading = "Run")]
    pub val_every: Option<u64>,

    /// Samples per parallel chunk of the batch. Results do not depend on the number of
    /// threads, but they do depend on this (the order of the floating-point sums), so it
    /// is recorded with the run.
    #[arg(long, value_name = "N", default_value_t = crate::engine::DEFAULT_CHUNK_SIZE, help_heading = "Run")]
    pub chunk_size: usize,

    /// Every N epochs also compute the implicit gradient and report its cosine with the
    /// JFB gradient (the paper's descent-direction check); 0 = never.
    #[arg(long, value_name = "N", default_value_t = 0, help_heading = "Run")]
    pub cosine_every: u64,

    /// Worker threads; 0 = one per CPU core (rayon's default).
    #[arg(long, value_name = "N", default_value_t = 0, help_heading = "Run")]
    pub threads: usize,

    /// Draw no progress bar (for scripts and CI; it is also hidden when stderr is not a
    /// terminal).
    #[arg(long, help_heading = "Run")]
    pub quiet: bool,

    /// Continue the run in --out from its checkpoint. Give the same flags as the original
    /// run (only --epochs, --checkpoint-every, --threads and --quiet may change, and
    /// --epochs not with a cosine schedule, whose period is the run's length); the result
    /// is the same as that of an uninterrupted run.
    #[arg(long, help_heading = "Run")]
    pub resume: bool,

    /// Element type of the run's controller.blob: f32 (4 bytes per weight), f16 (IEEE
    /// binary16, 2 bytes) or int8 (int8 matrices with an f32 scale per row, about 1
    /// byte); see docs/blob-format.md. weights.json always holds the f64 weights, and
    /// `host-trainer export` writes the other element types from it later. May change on
    /// --resume.
    #[arg(long, value_enum, value_name = "ELEMENT", default_value_t = BlobElement::F32, help_heading = "Run")]
    pub element: BlobElement,

    /// Output directory (created if needed): metrics.csv, summary.json, weights.json,
    /// controller.blob, checkpoint.json, figures/loss.png.
    #[arg(long, value_name = "DIR", help_heading = "Run")]
    pub out: PathBuf,
}

/// Solver flags that were given, validated (for tools that start from stored settings).
#[derive(Clone, Debug, Default, PartialEq)]
pub struct SolverOverrides {
    /// Step size α, if given.
    pub alpha: Option<f64>,
    /// Tolerance, if given.
    pub tol: Option<f64>,
    /// Iteration cap, if given.
    pub max_iter: Option<usize>,
    /// Method, if given.
    pub method: Option<Method>,
}

impl SolverOverrides {
    /// `base` with the given values replaced.
    pub fn apply(&self, base: &SolverConfig) -> SolverConfig {
        SolverConfig {
            alpha: self.alpha.unwrap_or(base.alpha),
            tol: self.tol.unwrap_or(base.tol),
            max_iter: self.max_iter.unwrap_or(base.max_iter),
            method: self.method.unwrap_or(base.method),
        }
    }
}

impl SolverArgs {
    /// Validates the given flags without filling in defaults.
    pub fn overrides(&self) -> Result<SolverOverrides, Error> {
        Ok(SolverOverrides {
            alpha: self
                .alpha
                .map(|v| {
                    positive("alpha", "the fixed-point step size α", v)
                        .and_then(|v| within("alpha", &limits::STEP_SIZE, v))
                })
                .transpose()?,
            tol: self.tol.map(tol_flag).transpose()?,
            max_iter: self
                .max_iter
                .map(|v| count_within("max-iter", &limits::MAX_ITER, v))
                .transpose()?,
            method: self.solver.map(Method::from),
        })
    }

    /// The solver settings: the flags given, `preset` for the rest.
    pub fn resolve(&self, preset: &SolverConfig) -> Result<SolverConfig, Error> {
        Ok(self.overrides()?.apply(preset))
    }
}

impl GradientArgs {
    /// The gradient settings (with `cosine_every`, which only `train` has), the paper's
    /// jfb where no --mode is given.
    pub fn resolve(&self, cosine_every: u64) -> Result<GradientConfig, Error> {
        self.resolve_with_default(cosine_every, GradMode::default())
    }

    /// As [`GradientArgs::resolve`], with `default` where no --mode is given (a preset's
    /// mode).
    pub fn resolve_with_default(
        &self,
        cosine_every: u64,
        default: GradMode,
    ) -> Result<GradientConfig, Error> {
        let mode = self.mode.unwrap_or(default);
        let unroll_k = match (mode, self.unroll_k) {
            (GradMode::Unrolled, k) => Some(count_within(
                "unroll-k",
                &crate::config::UNROLL_K_LIMIT,
                k.unwrap_or(DEFAULT_UNROLL_K),
            )?),
            (GradMode::JfbK, k) => Some(count_within(
                "unroll-k",
                &crate::config::UNROLL_K_LIMIT,
                k.unwrap_or(DEFAULT_JFB_STEPS),
            )?),
            (_, Some(_)) => {
                return Err(Error::Usage(
                    "--unroll-k only applies to --mode unrolled and --mode jfb-k; remove it or add one of those modes"
                        .to_owned(),
                ))
            }
            (_, None) => None,
        };
        let damping =
            match (mode, self.damping) {
                (_, None) => 0.0,
                (GradMode::Implicit, Some(l)) if l.is_finite() && l >= 0.0 => l,
                (GradMode::Implicit, Some(l)) => {
                    return Err(invalid(
                        "damping",
                        l,
                        "the damping must be finite and non-negative",
                        "use 0 for the exact implicit gradient",
                    ))
                }
                (_, Some(_)) => return Err(Error::Usage(
                    "--damping only applies to --mode implicit; remove it or add --mode implicit"
                        .to_owned(),
                )),
            };
        Ok(GradientConfig {
            mode,
            unroll_k,
            cosine_every,
            damping,
            hjb_penalty: 0.0,
            terminal_penalty: 0.0,
            precision: self.precision.unwrap_or_default(),
        })
    }
}

impl NetworkArgs {
    /// The architecture for a state of dimension `n` made of `blocks` equal blocks
    /// (`Problem::value_blocks`); `preset` for the flags not given.
    pub fn resolve(
        &self,
        n: usize,
        blocks: usize,
        preset: &Preset,
    ) -> Result<NetworkConfig, Error> {
        let init = preset.init;
        let has_blocks = blocks > 1 && n.is_multiple_of(blocks);
        // The preset shares where the problem has blocks; the flag insists.
        let shared = match self.value_network {
            Some(kind) => kind == ValueNetworkKind::Shared,
            None => preset.shared && has_blocks,
        };
        if shared && !has_blocks {
            return Err(Error::Usage(format!(
                "--value-network shared: {}",
                crate::config::SHARED_NEEDS_BLOCKS
            )));
        }
        // The network's state: the whole one, or one block of n/K.
        let n = if shared { n / blocks } else { n };
        let width = count_within("width", &limits::WIDTH, self.width.unwrap_or(preset.width))?;
        let depth = at_least(
            "depth",
            "the network depth nTh (the residual layers are scaled by 1/(nTh − 1))",
            self.depth.unwrap_or(preset.depth),
            2,
        )?;
        count_within("depth", &limits::DEPTH, depth)?;
        let max_rank = n + 1;
        let rank = self.rank.unwrap_or(DEFAULT_RANK_CAP.min(max_rank));
        if !(1..=max_rank).contains(&rank) {
            return Err(invalid(
                "rank",
                rank,
                &if shared {
                    format!("the rank r of A must be between 1 and the shared network's input dimension n/K + 1 = {max_rank} for this problem")
                } else {
                    format!(
                        "the rank r of A must be between 1 and n + 1 = {max_rank} for this problem"
                    )
                },
                &omit_hint("rank"),
            ));
        }
        let w = self.init_w.unwrap_or(init.w);
        if !w.is_finite() {
            return Err(invalid(
                "init-w",
                w,
                "the initial w must be a finite number",
                &omit_hint("init-w"),
            ));
        }
        let a_scale = positive(
            "init-a-scale",
            "the factor on A's initial draw",
            self.init_a_scale.unwrap_or(init.a_scale),
        )?;
        let time_scale = self.time_scale.unwrap_or(DEFAULT_TIME_SCALE);
        if !(time_scale.is_finite() && (1e-3..=1e3).contains(&time_scale)) {
            return Err(invalid(
                "time-scale",
                time_scale,
                "the factor on the time input must be between 1e-3 and 1e3",
                &omit_hint("time-scale"),
            ));
        }
        Ok(NetworkConfig {
            width,
            depth,
            rank,
            init: InitConfig { w, a_scale },
            time_scale,
            shared,
        })
    }
}

/// `--tol`: one message for every value it refuses (issue 25, minor: "greater than 0"
/// and "between 0 and 1 (tol = 0 is allowed …)" contradicted each other). A blob may
/// carry tol = 0 (every solve then runs max_iter iterations); the command line asks for
/// a tolerance that a solve can reach.
fn tol_flag(v: f64) -> Result<f64, Error> {
    if v.is_finite() && v > 0.0 && limits::TOL.contains(v) {
        Ok(v)
    } else {
        Err(invalid(
            "tol",
            v,
            &format!(
                "the fixed-point tolerance must be a finite number greater than 0 and at most {} (the residual is the size of the projected ∇_u𝓗: a tolerance above 1 accepts a control whose Hamiltonian gradient is as large as the controls themselves)",
                limits::TOL.max
            ),
            &omit_hint("tol"),
        ))
    }
}

impl TrainArgs {
    /// The complete run configuration: flags, then presets, then docs/problems.md constants.
    pub fn resolve(&self) -> Result<TrainConfig, Error> {
        let problem = self.problem.resolve()?;
        let preset = preset_of(&problem);
        let blocks = controller_core::Problem::<f64>::value_blocks(&problem.to_model());
        let network = self.network.resolve(problem.state_dim(), blocks, &preset)?;
        let solver = self.solver.resolve(&preset.solver)?;
        let mut gradient = self
            .gradient
            .resolve_with_default(self.cosine_every, preset.mode)?;
        gradient.precision = self.gradient.precision.unwrap_or(preset.precision);
        gradient.hjb_penalty = penalty_weight("hjb-penalty", self.hjb_penalty)?;
        gradient.terminal_penalty = penalty_weight("terminal-penalty", self.terminal_penalty)?;

        let epochs = at_least(
            "epochs",
            "the number of epochs",
            self.epochs.unwrap_or(preset.epochs),
            1,
        )
        .and_then(|v| count_limit("epochs", &limits::EPOCHS, v))?;
        let batch = at_least(
            "batch",
            "the training-set size",
            self.batch.unwrap_or(preset.batch),
            1,
        )
        .and_then(|v| count_limit("batch", &limits::STATE_COUNT, v))?;
        let lr = positive("lr", "the learning rate", self.lr.unwrap_or(preset.lr))
            .and_then(|lr| within("lr", &LEARNING_RATE, lr))?;
        let seed = self.seed.unwrap_or(DEFAULT_SEED);
        let val_size = at_least(
            "val-size",
            "the validation-set size",
            self.val_size.unwrap_or(DEFAULT_VAL_SIZE),
            1,
        )
        .and_then(|v| count_limit("val-size", &limits::STATE_COUNT, v))?;
        count_limit(
            "checkpoint-every",
            &limits::EPOCH_INTERVAL,
            self.checkpoint_every,
        )?;
        count_limit("cosine-every", &limits::EPOCH_INTERVAL, self.cosine_every)?;
        let val_seed = self.val_seed.unwrap_or_else(|| validation_seed(seed));
        let scheduler = self.resolve_scheduler(&preset, epochs, lr)?;
        let config = TrainConfig {
            problem,
            network,
            solver,
            gradient,
            training: TrainingConfig {
                epochs,
                batch,
                lr,
                seed,
                val_size,
                val_seed,
                scheduler,
                checkpoint_every: self.checkpoint_every,
                val_every: at_least(
                    "val-every",
                    "the validation interval",
                    self.val_every.unwrap_or(preset.val_every),
                    1,
                )
                .and_then(|v| count_limit("val-every", &limits::EPOCH_INTERVAL, v))?,
                chunk_size: at_least("chunk-size", "the chunk size", self.chunk_size, 1)
                    .and_then(|v| count_limit("chunk-size", &limits::STATE_COUNT, v))?,
                resample: self.resample.unwrap_or(preset.resample),
                threads: self.threads,
                element: self.element,
                supervised: self.supervised(epochs)?,
                starts: self.starts(epochs)?,
            },
        };
        // The flags were checked one by one above, with messages that name them; this is
        // the library's own check of the whole, which every other way of building a
        // configuration goes through too.
        config
            .validate()
            .map_err(|e| Error::Usage(format!("{e}; check the flag of {}", e.field)))
    }

    /// The multi-start's settings, each flag checked (`None` for one start).
    fn starts(&self, epochs: u64) -> Result<Option<crate::starts::StartsConfig>, Error> {
        let count = self.starts.unwrap_or(1);
        if count == 0 {
            return Err(invalid(
                "starts",
                0,
                "a run has at least one start",
                "give --starts 1 (one start, the default) or more",
            ));
        }
        if count > MAX_STARTS {
            return Err(invalid(
                "starts",
                count,
                &format!("at most {MAX_STARTS} candidates (each trains --start-epochs epochs)"),
                "give fewer --starts",
            ));
        }
        if count == 1 {
            if self.start_epochs.is_some() {
                return Err(Error::Usage(
                    "--start-epochs only applies with --starts K (K > 1 candidates); add that or remove --start-epochs"
                        .to_owned(),
                ));
            }
            return Ok(None);
        }
        if self.supervised_start > 0 {
            return Err(Error::Usage(
                "--starts does not combine with --supervised-start: give one of them".to_owned(),
            ));
        }
        // A quarter of the run, and at least one epoch (a run of fewer than 4 epochs).
        let start_epochs = self.start_epochs.unwrap_or((epochs / 4).max(1));
        if !(1..=epochs).contains(&start_epochs) {
            return Err(invalid(
                "start-epochs",
                start_epochs,
                &format!(
                    "each candidate trains at least 1 epoch and at most --epochs ({epochs}) (E = --epochs: K whole runs, the best kept)"
                ),
                "give --start-epochs E with 1 <= E <= --epochs",
            ));
        }
        Ok(Some(crate::starts::StartsConfig {
            count,
            epochs: start_epochs,
        }))
    }

    /// The supervised start's settings, each flag checked (`None` without
    /// --supervised-start).
    fn supervised(
        &self,
        epochs: u64,
    ) -> Result<Option<crate::supervised::SupervisedConfig>, Error> {
        let given = [
            ("supervised-steps", self.supervised_steps.is_some()),
            ("supervised-batch", self.supervised_batch.is_some()),
            ("supervised-lr", self.supervised_lr.is_some()),
            ("supervised-tol", self.supervised_tol.is_some()),
            ("supervised-weight", self.supervised_weight.is_some()),
            ("supervised-epochs", self.supervised_epochs.is_some()),
        ];
        if self.supervised_start == 0 {
            if let Some((name, _)) = given.iter().find(|(_, g)| *g) {
                return Err(Error::Usage(format!(
                    "--{name} only applies with --supervised-start S (S > 0 open-loop problems); add that or remove --{name}"
                )));
            }
            return Ok(None);
        }
        let states = count_limit(
            "supervised-start",
            &limits::STATE_COUNT,
            self.supervised_start,
        )?;
        // 0 steps: no fit, the guidance term only (then it must be on).
        let steps = match self.supervised_steps.unwrap_or(2000) {
            0 => 0,
            v => count_limit("supervised-steps", &limits::EPOCHS, v)?,
        };
        let batch = at_least(
            "supervised-batch",
            "the fit's batch",
            self.supervised_batch.unwrap_or(500),
            1,
        )
        .and_then(|v| count_limit("supervised-batch", &limits::STATE_COUNT, v))?;
        let lr = positive(
            "supervised-lr",
            "the fit's learning rate",
            self.supervised_lr.unwrap_or(1e-3),
        )
        .and_then(|lr| within("supervised-lr", &LEARNING_RATE, lr))?;
        let tol = self.supervised_tol.unwrap_or(1e-6);
        if !(tol.is_finite() && tol > 0.0 && tol <= 1.0) {
            return Err(invalid(
                "supervised-tol",
                tol,
                "the open-loop tolerance must be greater than 0 and at most 1",
                &omit_hint("supervised-tol"),
            ));
        }
        let weight = self.supervised_weight.unwrap_or(0.0);
        if !(weight.is_finite() && weight >= 0.0) {
            return Err(invalid(
                "supervised-weight",
                weight,
                "the guidance weight must be finite and non-negative",
                &omit_hint("supervised-weight"),
            ));
        }
        let guide_epochs = count_limit(
            "supervised-epochs",
            &limits::EPOCHS,
            self.supervised_epochs.unwrap_or(epochs / 2),
        )?;
        if steps == 0 && (weight == 0.0 || guide_epochs == 0) {
            return Err(invalid(
                "supervised-steps",
                0,
                "without a fit (0 steps) the supervised start does nothing unless the guidance term is on",
                "give --supervised-weight MU (> 0), or more steps",
            ));
        }
        Ok(Some(crate::supervised::SupervisedConfig {
            states,
            steps,
            batch,
            lr,
            tol,
            max_iters: crate::config::DEFAULT_OPTIMAL_MAX_ITERS,
            weight,
            guide_epochs,
        }))
    }

    fn resolve_scheduler(
        &self,
        preset: &Preset,
        epochs: u64,
        lr: f64,
    ) -> Result<SchedulerConfig, Error> {
        let kind = self.scheduler.unwrap_or(match preset.scheduler {
            SchedulerConfig::Constant => SchedulerKind::Constant,
            SchedulerConfig::Plateau { .. } => SchedulerKind::Plateau,
            SchedulerConfig::Cosine {
                restart_mult: None, ..
            } => SchedulerKind::Cosine,
            SchedulerConfig::Cosine { .. } => SchedulerKind::WarmRestarts,
        });
        // Which schedules take each flag.
        use SchedulerKind::{Cosine, Plateau, WarmRestarts};
        let flags: [(&str, bool, &[SchedulerKind]); 5] = [
            ("plateau-factor", self.plateau_factor.is_some(), &[Plateau]),
            (
                "plateau-patience",
                self.plateau_patience.is_some(),
                &[Plateau],
            ),
            (
                "min-lr",
                self.min_lr.is_some(),
                &[Plateau, Cosine, WarmRestarts],
            ),
            (
                "restart-period",
                self.restart_period.is_some(),
                &[WarmRestarts],
            ),
            ("restart-mult", self.restart_mult.is_some(), &[WarmRestarts]),
        ];
        let kind_name = |k: &SchedulerKind| {
            k.to_possible_value()
                .map_or_else(String::new, |v| v.get_name().to_owned())
        };
        let foreign: Vec<_> = flags
            .iter()
            .filter(|(_, given, kinds)| *given && !kinds.contains(&kind))
            .collect();
        if !foreign.is_empty() {
            let one = foreign.len() == 1;
            let names: Vec<String> = foreign.iter().map(|f| format!("--{}", f.0)).collect();
            let mut takers: Vec<String> = Vec::new();
            for k in foreign.iter().flat_map(|f| f.2.iter()) {
                let n = format!("--scheduler {}", kind_name(k));
                if !takers.contains(&n) {
                    takers.push(n);
                }
            }
            return Err(Error::Usage(format!(
                "{} {} not apply with --scheduler {}{}; {} only with {}: add that or remove {}",
                names.join(", "),
                if one { "does" } else { "do" },
                kind_name(&kind),
                if self.scheduler.is_none() {
                    " (the preset of this problem)"
                } else {
                    ""
                },
                if one { "it applies" } else { "they apply" },
                takers.join(" or "),
                if one { "it" } else { "them" },
            )));
        }
        // The floor's default: the paper's for plateau, the cosine schedules' own else.
        let default_min_lr = match kind {
            SchedulerKind::Plateau => PLATEAU_DEFAULTS.2,
            _ => COSINE_MIN_LR,
        };
        // The floor is at most the learning rate (issue 25 item 13: `--scheduler cosine
        // --min-lr 10` raised the rate to 7.5, and `--min-lr 1e308` failed in the network).
        let min_lr = || {
            non_negative(
                "min-lr",
                "the learning-rate floor",
                self.min_lr.unwrap_or(default_min_lr),
            )
            .and_then(|v| {
                // (A default floor is kept as it was, whatever --lr.)
                if self.min_lr.is_none() || v <= lr {
                    Ok(v)
                } else {
                    Err(invalid(
                        "min-lr",
                        v,
                        &format!(
                            "the learning-rate floor must not exceed the learning rate {lr} (--lr)"
                        ),
                        "lower --min-lr or raise --lr",
                    ))
                }
            })
        };
        match kind {
            SchedulerKind::Constant => Ok(SchedulerConfig::Constant),
            SchedulerKind::Plateau => {
                let (f0, p0, _) = PLATEAU_DEFAULTS;
                let factor = self.plateau_factor.unwrap_or(f0);
                if !(factor.is_finite() && factor > 0.0 && factor < 1.0) {
                    return Err(invalid(
                        "plateau-factor",
                        factor,
                        "the reduction factor must lie strictly between 0 and 1",
                        "the paper uses 0.5",
                    ));
                }
                Ok(SchedulerConfig::Plateau {
                    factor,
                    patience: count_limit(
                        "plateau-patience",
                        &limits::EPOCH_INTERVAL,
                        self.plateau_patience.unwrap_or(p0),
                    )?,
                    min_lr: min_lr()?,
                })
            }
            SchedulerKind::Cosine => Ok(SchedulerConfig::Cosine {
                min_lr: min_lr()?,
                period: epochs,
                restart_mult: None,
            }),
            SchedulerKind::WarmRestarts => {
                let mult = at_least(
                    "restart-mult",
                    "the growth of the cycle length",
                    self.restart_mult.unwrap_or(DEFAULT_RESTART_MULT),
                    1,
                )
                .and_then(|v| count_limit("restart-mult", &limits::RESTART_MULT, v))?;
                // By default three cycles fill the run: T + mT + m²T = epochs.
                let default_period = (epochs / (1 + mult + mult * mult)).max(1);
                let period = at_least(
                    "restart-period",
                    "the length of the first cycle",
                    self.restart_period.unwrap_or(default_period),
                    1,
                )
                .and_then(|v| count_limit("restart-period", &limits::EPOCH_INTERVAL, v))?;
                Ok(SchedulerConfig::Cosine {
                    min_lr: min_lr()?,
                    period,
                    restart_mult: Some(mult),
                })
            }
        }
    }
}

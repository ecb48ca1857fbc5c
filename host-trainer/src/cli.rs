//! The command line: argument structs (clap derive) that turn flags into overrides of the
//! library's configuration ([`crate::config`]).
//!
//! Flags that are omitted take the training presets ([`crate::config::preset()`]) and
//! controller-core's problem constants. [`TrainArgs::resolve`] applies the flags to
//! [`TrainConfig::preset`] and validates them with messages that name the flag; the
//! result is a [`TrainConfig`] that records every resolved value.
//!
//! Every check that can fail on user input produces a [`CliError::Usage`] that names the
//! flag, the value, the requirement and what to do; `main` turns it into exit code 2.
//!
//! Subcommands: `train`, `grad`, `eval`, `optimal`, `bench`, `sample` and `experiment`; their bodies are
//! in [`crate::commands`].

use std::f64::consts::FRAC_PI_2;
use std::ffi::OsString;
use std::path::PathBuf;

use clap::error::ErrorKind;
use clap::{Args, Parser, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};

use controller_core::limits;

use crate::config::builder::LEARNING_RATE;
pub use crate::config::*;
use crate::error::CliError;
pub use host_support::args::SolverMethod;
use host_support::states::validation_seed;

/// Learning-rate schedule.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedulerKind {
    /// Keep the learning rate fixed.
    Constant,
    /// Multiply the learning rate by --plateau-factor when the training loss stops improving.
    Plateau,
    /// Cosine annealing from --lr to --min-lr over the run.
    Cosine,
    /// Cosine annealing restarted at --lr after cycles of --restart-period, then
    /// --restart-mult times as long, … (SGDR).
    WarmRestarts,
}

// ---------------------------------------------------------------------------------------
// Argument structs
// ---------------------------------------------------------------------------------------

/// Top-level command line.
#[derive(Parser, Debug)]
#[command(
    name = "host-trainer",
    version,
    about = "Train optimal feedback controllers (neural value function, control = fixed point of a projected gradient-ascent map on the Hamiltonian) and export them for Cortex-M.",
    long_about = "Train optimal feedback controllers with Jacobian-free backpropagation.\n\n\
        The controller is u(t, z) = fixed point of T(u) = Π_U(u + α ∇_u H(t, z, ∇_z φ(t, z), u)), \
        where φ is a neural value function trained end to end on the trajectory cost of the \
        problem (docs/problems.md). Omitted flags take the presets (the paper's, except where docs/RESULTS.md section 8 found better: see --mode, --scheduler, --epochs).\n\n\
        Exit codes: 0 success, 1 runtime failure, 2 bad flags or bad input files.",
    after_help = "Examples:\n  host-trainer train --problem quadrotor --out runs/quad\n  host-trainer train --problem bicycles --bicycles 20 --out runs/b20\n  host-trainer sample --problem bicycles --count 100 --seed 1 --out states.csv"
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
// Parsed once per process: the size difference between the variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train a controller; writes metrics.csv, summary.json, weights.json, controller.blob
    /// and figures/loss.png to --out.
    Train(TrainArgs),
    /// Compute the loss gradient of trained weights on a set of states (for checking the
    /// gradient modes against each other).
    Grad(GradArgs),
    /// Evaluate trained weights: closed-loop trajectory cost of each state of a states file.
    Eval(EvalArgs),
    /// Solve the open-loop optimal control problem from each state of a states file (the
    /// reference the learned controller is compared with).
    Optimal(OptimalArgs),
    /// Measure the speed of the training kernels on this machine.
    Bench(BenchArgs),
    /// Draw initial states from the problem's initial distribution into a states file.
    Sample(SampleArgs),
    /// Run an experiment (several seeds and gradient modes, figures and result tables);
    /// rerun the same command to resume it.
    Experiment(crate::experiment::ExperimentArgs),
    /// The whole pipeline on the quadrotor preset: train with JFB, export, simulate the
    /// blob nominally and with a 10% heavier plant, and summarize.
    Quickstart(crate::quickstart::QuickstartArgs),
}

/// The problem and its constants (docs/problems.md). Constants of the other problem are
/// rejected rather than ignored.
#[derive(Args, Debug, Clone)]
#[command(next_help_heading = "Problem")]
pub struct ProblemArgs {
    /// Optimal control problem (docs/problems.md).
    #[arg(long, value_enum)]
    pub problem: ProblemKind,

    /// Number of bicycles N (1 to 1000; bicycles only). State dimension n = 4N. [default: 5]
    #[arg(long, value_name = "N")]
    pub bicycles: Option<usize>,

    /// Time horizon T, in seconds. [default: quadrotor 5, bicycles 4]
    #[arg(long, value_name = "SECONDS", allow_negative_numbers = true)]
    pub horizon: Option<f64>,

    /// Number of time steps nt of the forward-Euler rollout (step h = T/nt).
    /// [default: quadrotor 250, bicycles 60]
    #[arg(long, value_name = "STEPS")]
    pub nt: Option<usize>,

    /// Terminal-cost weight α_G in G = α_G ‖·‖². [default: quadrotor 1, bicycles 10]
    #[arg(long, value_name = "WEIGHT", allow_negative_numbers = true)]
    pub terminal_weight: Option<f64>,

    /// Standard deviation of the initial-state distribution: quadrotor position and Euler
    /// angles (velocities start at 0) [default: 0.1]; bicycles position, heading and speed
    /// around the circle-swap start [default: 0.05].
    #[arg(long, value_name = "STD", allow_negative_numbers = true)]
    pub init_std: Option<f64>,

    /// Quadrotor mass M (thrust/M is the linear acceleration). [default: 0.5]
    #[arg(
        long,
        value_name = "MASS",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub mass: Option<f64>,

    /// Quadrotor gravitational acceleration g. [default: 1.0]
    #[arg(
        long,
        value_name = "ACCEL",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub gravity: Option<f64>,

    /// Quadrotor running-cost exponent β in L = exp(β‖u‖²); must be > 0. [default: 1.0]
    #[arg(
        long,
        value_name = "BETA",
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub beta: Option<f64>,

    /// Quadrotor target state, 12 comma-separated values (x,y,z,ψ,θ,φ,vx,vy,vz,vψ,vθ,vφ).
    /// [default: 2,2,2,0,0,0,0,0,0,0,0,0]
    #[arg(
        long,
        value_name = "Z0,..,Z11",
        value_delimiter = ',',
        allow_negative_numbers = true,
        help_heading = "Quadrotor constants"
    )]
    pub target: Option<Vec<f64>>,

    /// Bicycle wheelbase K (dψ/dt = (v/K) tan δ). [default: 0.5]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub wheelbase: Option<f64>,

    /// Steering bound δ_max in radians, |δ| ≤ δ_max < π/2. [default: 0.5]
    #[arg(
        long,
        value_name = "RAD",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub delta_max: Option<f64>,

    /// Acceleration bound a_max, |a| ≤ a_max. [default: 2.0]
    #[arg(
        long,
        value_name = "ACCEL",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub accel_max: Option<f64>,

    /// Radius R of the circle on which the bicycles start and end. [default: 2.0]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub radius: Option<f64>,

    /// Weight q of the reference-tracking term of the running cost. [default: 1.0]
    #[arg(
        long,
        value_name = "WEIGHT",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub tracking_weight: Option<f64>,

    /// Weight α_W of the pairwise collision-avoidance term. [default: 1.0]
    #[arg(
        long,
        value_name = "WEIGHT",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub interaction_weight: Option<f64>,

    /// Length scale r of the collision-avoidance term exp(−d²/(2r²)). [default: 0.25]
    #[arg(
        long,
        value_name = "LENGTH",
        allow_negative_numbers = true,
        help_heading = "Bicycle constants"
    )]
    pub interaction_radius: Option<f64>,
}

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
    /// same stopping residual in a few iterations instead of about 100; elsewhere the
    /// gradient iteration). The unrolled gradient always differentiates the gradient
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
    /// [default: quadrotor 50, bicycles 300, 20 bicycles 200]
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

    /// Draw a fresh training set from the initial distribution every epoch (seeded by
    /// --seed and the epoch, so the run stays reproducible) instead of the paper's one
    /// fixed set of --batch states. [default: bicycles on, quadrotor off]
    #[arg(long, value_name = "BOOL", help_heading = "Training", num_args = 0..=1, default_missing_value = "true")]
    pub resample: Option<bool>,

    /// Write DIR/checkpoint.json every N epochs (and after the last); 0 disables
    /// checkpoints (and so --resume).
    #[arg(long, value_name = "N", default_value_t = DEFAULT_CHECKPOINT_EVERY, help_heading = "Run")]
    pub checkpoint_every: u64,

    /// Score the validation set every N epochs (and at the last); the other epochs' rows
    /// of metrics.csv have val_loss NaN. Validation of 500 states costs more than the
    /// training step itself, hence 10.
    #[arg(long, value_name = "N", default_value_t = DEFAULT_VAL_EVERY, help_heading = "Run")]
    pub val_every: u64,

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

    /// Output directory (created if needed): metrics.csv, summary.json, weights.json,
    /// controller.blob, checkpoint.json, figures/loss.png.
    #[arg(long, value_name = "DIR", help_heading = "Run")]
    pub out: PathBuf,
}

/// `grad`: flags of a gradient computation.
#[derive(Args, Debug, Clone)]
pub struct GradArgs {
    /// Trained weights (DIR/weights.json of a training run); they also fix the problem.
    #[arg(long, value_name = "FILE")]
    pub weights: PathBuf,

    /// Initial states (CSV with header z0,…,z{n-1}).
    #[arg(long, value_name = "FILE")]
    pub states: PathBuf,

    /// Gradient mode.
    #[command(flatten)]
    pub gradient: GradientArgs,

    /// Solver settings (override those stored with the weights).
    #[command(flatten)]
    pub solver: SolverArgs,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// Output JSON file: loss and gradient.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// `eval`: flags of a closed-loop evaluation.
#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// Trained weights (DIR/weights.json of a training run); they also fix the problem.
    #[arg(long, value_name = "FILE")]
    pub weights: PathBuf,

    /// Initial states (CSV with header z0,…,z{n-1}).
    #[arg(long, value_name = "FILE")]
    pub states: PathBuf,

    /// Solver settings (override those stored with the weights).
    #[command(flatten)]
    pub solver: SolverArgs,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// Output CSV file: one row of costs per state, in input order.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// `optimal`: flags of the open-loop reference solve.
#[derive(Args, Debug, Clone)]
pub struct OptimalArgs {
    /// Problem and constants.
    #[command(flatten)]
    pub problem: ProblemArgs,

    /// Initial states (CSV with header z0,…,z{n-1}).
    #[arg(long, value_name = "FILE")]
    pub states: PathBuf,

    /// Stopping tolerance of the trajectory optimizer (gradient norm).
    #[arg(long, value_name = "TOL", default_value_t = DEFAULT_OPTIMAL_TOL, allow_negative_numbers = true)]
    pub tol: f64,

    /// Iteration cap of the trajectory optimizer, per start (20 bicycles need about
    /// 2,500–4,500 iterations to reach the tolerance).
    #[arg(long, value_name = "ITERS", default_value_t = DEFAULT_OPTIMAL_MAX_ITERS)]
    pub max_iters: usize,

    /// Also start from the closed-loop controls of these trained weights (DIR/weights.json
    /// of a run for the same problem), so that the reference is never worse than the
    /// controller it judges.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,

    /// Number of randomly perturbed starts besides u = 0 (and --weights): u = 0 plus
    /// --perturb-scale × N(0, 1) × the half-width of each control's bounds.
    #[arg(long, value_name = "N", default_value_t = 2)]
    pub perturbed: usize,

    /// Spread of the perturbed starts, in half-widths of the bounds (1 where unbounded).
    #[arg(
        long,
        value_name = "SCALE",
        default_value_t = 0.3,
        allow_negative_numbers = true
    )]
    pub perturb_scale: f64,

    /// Seed of the perturbed starts (with the state's row, so every state has its own).
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    pub seed: u64,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// Output CSV file: optimal cost per state, in input order.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// `bench`: flags of the benchmark.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// A short run (seconds instead of minutes), for smoke tests.
    #[arg(long)]
    pub quick: bool,
}

/// `sample`: flags of the initial-state sampler.
#[derive(Args, Debug, Clone)]
pub struct SampleArgs {
    /// Problem and constants (the initial distribution depends on them).
    #[command(flatten)]
    pub problem: ProblemArgs,

    /// Number of states to draw.
    #[arg(long, value_name = "N")]
    pub count: usize,

    /// Seed; the same seed gives the same states.
    #[arg(long, value_name = "SEED")]
    pub seed: u64,

    /// Output CSV file (header z0,…,z{n-1}, one state per row).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

// ---------------------------------------------------------------------------------------
// ---------------------------------------------------------------------------------------
// Validation helpers
// ---------------------------------------------------------------------------------------

/// A penalty weight: finite and non-negative.
fn penalty_weight(flag: &str, value: f64) -> Result<f64, CliError> {
    if value.is_finite() && value >= 0.0 {
        Ok(value)
    } else {
        Err(invalid(
            flag,
            value,
            "a penalty weight must be finite and non-negative",
            "use 0 to turn the penalty off",
        ))
    }
}

/// "--flag VALUE is not valid: REQUIREMENT; HINT".
fn invalid(flag: &str, value: impl std::fmt::Display, requirement: &str, hint: &str) -> CliError {
    let value = shown_value(&value.to_string());
    CliError::Usage(format!(
        "--{flag} {value} is not valid: {requirement}; {hint}"
    ))
}

/// A flag's value as a message shows it: a long number in scientific notation (`--lr
/// 1e308` printed 309 digits), other long text quoted to at most
/// [`host_support::guard::QUOTE_MAX`] characters.
fn shown_value(text: &str) -> String {
    const LONG: usize = 24;
    match text.parse::<f64>() {
        Ok(v) if text.len() > LONG => format!("{v:e}"),
        _ if text.chars().count() > LONG || text.chars().any(char::is_control) => {
            host_support::guard::quote(text)
        }
        _ => text.to_owned(),
    }
}

fn omit_hint(flag: &str) -> String {
    format!("omit --{flag} to use the default")
}

/// A finite number > 0.
fn positive(flag: &str, what: &str, v: f64) -> Result<f64, CliError> {
    if v.is_finite() && v > 0.0 {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number greater than 0"),
            &omit_hint(flag),
        ))
    }
}

/// A finite number ≥ 0.
fn non_negative(flag: &str, what: &str, v: f64) -> Result<f64, CliError> {
    if v.is_finite() && v >= 0.0 {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number ≥ 0"),
            &omit_hint(flag),
        ))
    }
}

/// Any finite number.
fn finite(flag: &str, what: &str, v: f64) -> Result<f64, CliError> {
    if v.is_finite() {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be a finite number"),
            &omit_hint(flag),
        ))
    }
}

/// An integer ≥ `min`.
fn at_least<T: PartialOrd + std::fmt::Display + Copy>(
    flag: &str,
    what: &str,
    v: T,
    min: T,
) -> Result<T, CliError> {
    if v >= min {
        Ok(v)
    } else {
        Err(invalid(
            flag,
            v,
            &format!("{what} must be at least {min}"),
            &omit_hint(flag),
        ))
    }
}

/// A value inside one of controller-core's [`limits`](controller_core::limits) (the same
/// ranges the blob decoder applies), with the limit's reason in the message.
fn within(flag: &str, limit: &controller_core::limits::Limit, v: f64) -> Result<f64, CliError> {
    limit.check(v).map_err(|_| {
        invalid(
            flag,
            v,
            &format!(
                "{} must be between {} and {} ({})",
                limit.what, limit.min, limit.max, limit.reason
            ),
            &omit_hint(flag),
        )
    })
}

/// [`within`] for a count.
fn count_within(
    flag: &str,
    limit: &controller_core::limits::Limit,
    v: usize,
) -> Result<usize, CliError> {
    limit.check_count(v).map_err(|_| {
        invalid(
            flag,
            v,
            &format!(
                "{} must be between {} and {} ({})",
                limit.what, limit.min, limit.max, limit.reason
            ),
            &omit_hint(flag),
        )
    })
}

/// Rejects flags that belong to another problem, naming them.
fn reject_foreign(problem: &str, given: &[(&str, bool)]) -> Result<(), CliError> {
    let foreign: Vec<String> = given
        .iter()
        .filter(|(_, present)| *present)
        .map(|(flag, _)| format!("--{flag}"))
        .collect();
    if foreign.is_empty() {
        Ok(())
    } else {
        Err(CliError::Usage(format!(
            "{} {} not apply to --problem {problem}; remove {} or choose the problem {} belong{} to",
            foreign.join(", "),
            if foreign.len() == 1 { "does" } else { "do" },
            if foreign.len() == 1 { "it" } else { "them" },
            if foreign.len() == 1 { "it" } else { "they" },
            if foreign.len() == 1 { "s" } else { "" },
        )))
    }
}

impl ProblemArgs {
    /// Number of bicycles (validated), or `None` for the quadrotor.
    fn bicycle_count(&self) -> Result<Option<usize>, CliError> {
        match self.problem {
            ProblemKind::Quadrotor => Ok(None),
            ProblemKind::Bicycles => {
                let n = self.bicycles.unwrap_or(BIKE_DEFAULT_COUNT);
                if (1..=BIKE_MAX_COUNT).contains(&n) {
                    Ok(Some(n))
                } else {
                    Err(invalid(
                        "bicycles",
                        n,
                        &format!("the number of bicycles must be between 1 and {BIKE_MAX_COUNT}"),
                        "the paper uses 5 and 20",
                    ))
                }
            }
        }
    }

    /// The problem instance: the flags given, docs/problems.md's constants for the rest.
    pub fn resolve(&self) -> Result<ProblemConfig, CliError> {
        let horizon = self
            .horizon
            .map(|v| within("horizon", &limits::HORIZON, v))
            .transpose()?;
        let nt = self
            .nt
            .map(|v| count_within("nt", &limits::STEPS, v))
            .transpose()?;
        let terminal_weight = self
            .terminal_weight
            .map(|v| non_negative("terminal-weight", "the terminal weight", v))
            .transpose()?;
        let init_std = self
            .init_std
            .map(|v| non_negative("init-std", "the initial standard deviation", v))
            .transpose()?;
        match self.problem {
            ProblemKind::Quadrotor => {
                reject_foreign(
                    "quadrotor",
                    &[
                        ("bicycles", self.bicycles.is_some()),
                        ("wheelbase", self.wheelbase.is_some()),
                        ("delta-max", self.delta_max.is_some()),
                        ("accel-max", self.accel_max.is_some()),
                        ("radius", self.radius.is_some()),
                        ("tracking-weight", self.tracking_weight.is_some()),
                        ("interaction-weight", self.interaction_weight.is_some()),
                        ("interaction-radius", self.interaction_radius.is_some()),
                    ],
                )?;
                let ProblemConfig::Quadrotor(mut q) = ProblemConfig::default_quadrotor() else {
                    unreachable!("default_quadrotor returns a quadrotor")
                };
                if let Some(v) = self.mass {
                    q.mass = within("mass", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.gravity {
                    q.gravity = finite("gravity", "the gravity g", v)?;
                    within("gravity", &limits::CONSTANT, v.abs())?;
                }
                if let Some(v) = self.beta {
                    q.beta = positive(
                        "beta",
                        "the cost exponent β (needed for a unique maximiser)",
                        v,
                    )?;
                    within("beta", &limits::BETA, v)?;
                }
                if let Some(t) = &self.target {
                    if t.len() != controller_core::models::QUADROTOR_STATE_DIM {
                        return Err(CliError::Usage(format!(
                            "--target has {} values but the quadrotor state has 12; give 12 comma-separated numbers, e.g. --target 2,2,2,0,0,0,0,0,0,0,0,0",
                            t.len()
                        )));
                    }
                    if let Some(i) = t.iter().position(|v| !v.is_finite()) {
                        return Err(CliError::Usage(format!(
                            "--target value {} (z{i}) is not a finite number; give 12 finite comma-separated numbers",
                            t[i]
                        )));
                    }
                    q.target = t.clone();
                }
                if let Some(v) = terminal_weight {
                    q.terminal_weight = v;
                }
                if let Some(v) = init_std {
                    q.init_std = v;
                }
                if let Some(v) = horizon {
                    q.horizon = v;
                }
                if let Some(v) = nt {
                    q.nt = v;
                }
                checked_problem(ProblemConfig::Quadrotor(q))
            }
            ProblemKind::Bicycles => {
                reject_foreign(
                    "bicycles",
                    &[
                        ("mass", self.mass.is_some()),
                        ("gravity", self.gravity.is_some()),
                        ("beta", self.beta.is_some()),
                        ("target", self.target.is_some()),
                    ],
                )?;
                let count = self.bicycle_count()?.unwrap_or(BIKE_DEFAULT_COUNT);
                let ProblemConfig::Bicycles(mut b) = ProblemConfig::default_bicycles(count) else {
                    unreachable!("default_bicycles returns bicycles")
                };
                if let Some(v) = self.wheelbase {
                    b.wheelbase = within("wheelbase", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.delta_max {
                    if !(v.is_finite() && v > 0.0 && v < FRAC_PI_2 && limits::STEER_MAX.contains(v))
                    {
                        return Err(invalid(
                            "delta-max",
                            v,
                            "the steering bound must lie in (0, 1.5] rad (tan δ has a pole at π/2 ≈ 1.5708)",
                            &omit_hint("delta-max"),
                        ));
                    }
                    b.delta_max = v;
                }
                if let Some(v) = self.accel_max {
                    b.accel_max = within("accel-max", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.radius {
                    b.radius = within("radius", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = self.tracking_weight {
                    b.tracking_weight =
                        non_negative("tracking-weight", "the tracking weight q", v)?;
                }
                if let Some(v) = self.interaction_weight {
                    b.interaction_weight =
                        non_negative("interaction-weight", "the interaction weight α_W", v)?;
                }
                if let Some(v) = self.interaction_radius {
                    b.interaction_radius =
                        within("interaction-radius", &limits::POSITIVE_CONSTANT, v)?;
                }
                if let Some(v) = terminal_weight {
                    b.terminal_weight = v;
                }
                if let Some(v) = init_std {
                    b.init_std = v;
                }
                if let Some(v) = horizon {
                    b.horizon = v;
                }
                if let Some(v) = nt {
                    b.nt = v;
                }
                checked_problem(ProblemConfig::Bicycles(b))
            }
        }
    }
}

/// The resolved problem against controller-core's limits (the ones the blob decoder
/// applies, so that a run's blob always loads): catches what no single flag check does.
fn checked_problem(problem: ProblemConfig) -> Result<ProblemConfig, CliError> {
    controller_core::blob::validate_model(&problem.to_model())
        .and_then(|()| {
            controller_core::blob::validate_model(&problem.to_model().cast::<f32>())
        })
        .map_err(|e| {
            CliError::Usage(format!(
                "the problem's constants are outside the limits a controller blob accepts: {e}; change the flag that sets it"
            ))
        })?;
    Ok(problem)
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
    pub fn overrides(&self) -> Result<SolverOverrides, CliError> {
        Ok(SolverOverrides {
            alpha: self
                .alpha
                .map(|v| {
                    positive("alpha", "the fixed-point step size α", v)
                        .and_then(|v| within("alpha", &limits::STEP_SIZE, v))
                })
                .transpose()?,
            tol: self
                .tol
                .map(|v| {
                    positive("tol", "the fixed-point tolerance", v)
                        .and_then(|v| within("tol", &limits::TOL, v))
                })
                .transpose()?,
            max_iter: self
                .max_iter
                .map(|v| count_within("max-iter", &limits::MAX_ITER, v))
                .transpose()?,
            method: self.solver.map(Method::from),
        })
    }

    /// The solver settings: the flags given, `preset` for the rest.
    pub fn resolve(&self, preset: &SolverConfig) -> Result<SolverConfig, CliError> {
        Ok(self.overrides()?.apply(preset))
    }
}

impl GradientArgs {
    /// The gradient settings (with `cosine_every`, which only `train` has), the paper's
    /// jfb where no --mode is given.
    pub fn resolve(&self, cosine_every: u64) -> Result<GradientConfig, CliError> {
        self.resolve_with_default(cosine_every, GradMode::default())
    }

    /// As [`GradientArgs::resolve`], with `default` where no --mode is given (a preset's
    /// mode).
    pub fn resolve_with_default(
        &self,
        cosine_every: u64,
        default: GradMode,
    ) -> Result<GradientConfig, CliError> {
        let mode = self.mode.unwrap_or(default);
        let unroll_k = match (mode, self.unroll_k) {
            (GradMode::Unrolled, k) => Some(count_within(
                "unroll-k",
                &limits::MAX_ITER,
                k.unwrap_or(DEFAULT_UNROLL_K),
            )?),
            (GradMode::JfbK, k) => Some(count_within(
                "unroll-k",
                &limits::MAX_ITER,
                k.unwrap_or(DEFAULT_JFB_STEPS),
            )?),
            (_, Some(_)) => {
                return Err(CliError::Usage(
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
                (_, Some(_)) => return Err(CliError::Usage(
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
        })
    }
}

impl NetworkArgs {
    /// The architecture for a state of dimension `n`; `init` for the flags not given.
    pub fn resolve(&self, n: usize, init: InitConfig) -> Result<NetworkConfig, CliError> {
        let width = count_within("width", &limits::WIDTH, self.width.unwrap_or(DEFAULT_WIDTH))?;
        let depth = at_least(
            "depth",
            "the network depth nTh (the residual layers are scaled by 1/(nTh − 1))",
            self.depth.unwrap_or(DEFAULT_DEPTH),
            2,
        )?;
        count_within("depth", &limits::DEPTH, depth)?;
        let max_rank = n + 1;
        let rank = self.rank.unwrap_or(DEFAULT_RANK_CAP.min(max_rank));
        if !(1..=max_rank).contains(&rank) {
            return Err(invalid(
                "rank",
                rank,
                &format!(
                    "the rank r of A must be between 1 and n + 1 = {max_rank} for this problem"
                ),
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
        Ok(NetworkConfig {
            width,
            depth,
            rank,
            init: InitConfig { w, a_scale },
        })
    }
}

impl TrainArgs {
    /// The complete run configuration: flags, then presets, then docs/problems.md constants.
    pub fn resolve(&self) -> Result<TrainConfig, CliError> {
        let problem = self.problem.resolve()?;
        let bicycles = match &problem {
            ProblemConfig::Bicycles(b) => b.count,
            ProblemConfig::Quadrotor(_) => 0,
        };
        let preset = preset(problem.kind(), bicycles);
        let network = self.network.resolve(problem.state_dim(), preset.init)?;
        let solver = self.solver.resolve(&preset.solver)?;
        let mut gradient = self
            .gradient
            .resolve_with_default(self.cosine_every, preset.mode)?;
        gradient.hjb_penalty = penalty_weight("hjb-penalty", self.hjb_penalty)?;
        gradient.terminal_penalty = penalty_weight("terminal-penalty", self.terminal_penalty)?;

        let epochs = at_least(
            "epochs",
            "the number of epochs",
            self.epochs.unwrap_or(preset.epochs),
            1,
        )?;
        let batch = at_least(
            "batch",
            "the training-set size",
            self.batch.unwrap_or(preset.batch),
            1,
        )?;
        let lr = positive("lr", "the learning rate", self.lr.unwrap_or(preset.lr))
            .and_then(|lr| within("lr", &LEARNING_RATE, lr))?;
        let seed = self.seed.unwrap_or(DEFAULT_SEED);
        let val_size = at_least(
            "val-size",
            "the validation-set size",
            self.val_size.unwrap_or(DEFAULT_VAL_SIZE),
            1,
        )?;
        let val_seed = self.val_seed.unwrap_or_else(|| validation_seed(seed));
        let scheduler = self.resolve_scheduler(&preset, epochs)?;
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
                    self.val_every as usize,
                    1,
                )? as u64,
                chunk_size: at_least("chunk-size", "the chunk size", self.chunk_size, 1)?,
                resample: self.resample.unwrap_or(preset.resample),
                threads: self.threads,
            },
        };
        // The flags were checked one by one above, with messages that name them; this is
        // the library's own check of the whole, which every other way of building a
        // configuration goes through too.
        config
            .validate()
            .map_err(|e| CliError::Usage(format!("{e}; check the flag of {}", e.field)))
    }

    fn resolve_scheduler(&self, preset: &Preset, epochs: u64) -> Result<SchedulerConfig, CliError> {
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
            return Err(CliError::Usage(format!(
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
        let min_lr = || {
            non_negative(
                "min-lr",
                "the learning-rate floor",
                self.min_lr.unwrap_or(default_min_lr),
            )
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
                    patience: self.plateau_patience.unwrap_or(p0),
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
                )?;
                // By default three cycles fill the run: T + mT + m²T = epochs.
                let default_period = (epochs / (1 + mult + mult * mult)).max(1);
                let period = at_least(
                    "restart-period",
                    "the length of the first cycle",
                    self.restart_period.unwrap_or(default_period),
                    1,
                )?;
                Ok(SchedulerConfig::Cosine {
                    min_lr: min_lr()?,
                    period,
                    restart_mult: Some(mult),
                })
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// Entry point
// ---------------------------------------------------------------------------------------

/// Parses `args`; `Ok(None)` when help or the version was printed.
pub fn parse_from<I, T>(args: I) -> Result<Option<Cli>, CliError>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    match Cli::try_parse_from(args) {
        Ok(cli) => Ok(Some(cli)),
        Err(e) => match e.kind() {
            ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
                // A closed stdout (e.g. `| head`) is not worth an error.
                let _ = e.print();
                Ok(None)
            }
            ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
                let _ = e.print();
                Err(CliError::Usage(
                    "no subcommand given; choose one of train, grad, eval, optimal, bench, sample, experiment, quickstart (see --help)"
                        .to_owned(),
                ))
            }
            _ => {
                let text = e.render().to_string();
                let text = text.trim_end();
                let text = text.strip_prefix("error: ").unwrap_or(text);
                Err(CliError::Usage(text.to_owned()))
            }
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::Schedule;
    use clap::CommandFactory;

    fn train(args: &str) -> Result<TrainConfig, CliError> {
        let argv = format!("host-trainer train {args} --out /tmp/x");
        let cli = Cli::try_parse_from(argv.split_whitespace())
            .map_err(|e| CliError::usage(e.to_string()))?;
        match cli.command {
            Command::Train(a) => a.resolve(),
            _ => unreachable!(),
        }
    }

    #[test]
    fn train_without_flags_is_the_librarys_preset() {
        for (flags, problem) in [
            ("--problem quadrotor", ProblemConfig::default_quadrotor()),
            ("--problem bicycles", ProblemConfig::default_bicycles(5)),
            (
                "--problem bicycles --bicycles 20",
                ProblemConfig::default_bicycles(20),
            ),
        ] {
            assert_eq!(
                train(flags).unwrap(),
                TrainConfig::preset(problem),
                "{flags}"
            );
        }
        assert_eq!(
            train("--problem bicycles --mode jfb-k --epochs 40 --seed 3").unwrap(),
            TrainConfig::preset(ProblemConfig::default_bicycles(5))
                .with_mode(GradMode::JfbK)
                .with_epochs(40)
                .with_seed(3)
        );
    }

    fn usage_msg(args: &str) -> String {
        match train(args) {
            Err(CliError::Usage(m)) => m,
            other => panic!("expected a usage error for `{args}`, got {other:?}"),
        }
    }

    #[test]
    fn clap_definition_is_consistent() {
        Cli::command().debug_assert();
    }

    #[test]
    fn quadrotor_preset() {
        let c = train("--problem quadrotor").unwrap();
        assert_eq!(c.training.epochs, 600);
        assert_eq!(c.training.lr, 1e-3);
        assert_eq!(c.training.batch, 50);
        assert_eq!(c.training.scheduler, SchedulerConfig::Constant);
        assert_eq!(c.problem.nt(), 250);
        assert_eq!(c.problem.horizon(), 5.0);
        assert_eq!(
            c.solver,
            SolverConfig {
                alpha: 0.1,
                tol: 1e-3,
                max_iter: 500,
                method: Method::Gradient,
            }
        );
        assert_eq!(
            c.network,
            NetworkConfig {
                width: 128,
                depth: 4,
                rank: 10,
                init: InitConfig::PAPER,
            }
        );
        assert_eq!(c.gradient.mode, GradMode::Jfb);
        assert_eq!(c.gradient.unroll_k, None);
        assert_eq!(c.training.val_size, 500);
        assert_eq!(c.training.val_seed, validation_seed(0));
        assert_eq!(c.training.checkpoint_every, 10);
        assert_eq!(c.problem, ProblemConfig::default_quadrotor());
    }

    #[test]
    fn bicycle_presets() {
        let c = train("--problem bicycles").unwrap();
        assert_eq!(c.problem.state_dim(), 20);
        assert_eq!(c.problem.control_dim(), 10);
        // The project's recipe (docs/RESULTS.md, section 8), not the paper's.
        assert_eq!(
            (c.training.epochs, c.training.lr, c.training.batch),
            (BICYCLES_EPOCHS, 3e-3, 300)
        );
        assert_eq!(
            c.training.scheduler,
            SchedulerConfig::Cosine {
                min_lr: 1e-5,
                period: BICYCLES_EPOCHS,
                restart_mult: None
            }
        );
        assert!(c.training.resample);
        assert_eq!(c.gradient.mode, GradMode::JfbDiag);
        assert_eq!((c.problem.horizon(), c.problem.nt()), (4.0, 60));
        assert_eq!(
            c.solver,
            SolverConfig {
                alpha: 0.1,
                tol: 1e-4,
                max_iter: 1000,
                method: Method::Newton,
            }
        );
        // The paper's recipe is a few flags away.
        let paper = train(
            "--problem bicycles --epochs 150 --scheduler plateau --resample false --mode jfb --solver gradient",
        )
        .unwrap();
        assert_eq!(paper.training.scheduler, SchedulerConfig::plateau_default());
        assert!(!paper.training.resample);

        let c = train("--problem bicycles --bicycles 20").unwrap();
        assert_eq!(
            (c.training.epochs, c.training.lr, c.training.batch),
            (BICYCLES20_EPOCHS, 5e-3, 200)
        );
        assert_eq!(c.problem.state_dim(), 80);
        assert_eq!(c.network.rank, 10);

        let c = train("--problem bicycles --bicycles 7").unwrap();
        assert_eq!(
            (c.training.epochs, c.training.lr, c.training.batch),
            (BICYCLES_EPOCHS, 3e-3, 300)
        );

        // Bounded controls start from a small value gradient; the flags override it.
        assert_eq!(c.network.init, InitConfig::SMALL_GRADIENT);
        let c = train("--problem bicycles --init-w 1 --init-a-scale 1").unwrap();
        assert_eq!(c.network.init, InitConfig::PAPER);

        // Small problems cap the default rank at n + 1.
        let c = train("--problem bicycles --bicycles 1").unwrap();
        assert_eq!(c.network.rank, 5);
    }

    #[test]
    fn flags_override_presets() {
        let c = train(
            "--problem quadrotor --epochs 3 --lr 0.01 --batch 8 --seed 9 --val-seed 4 --width 16 --depth 3 --rank 2 \
             --alpha 0.05 --tol 1e-6 --max-iter 50 --nt 20 --horizon 1.5 --mode unrolled --unroll-k 7 \
             --scheduler plateau --plateau-patience 3 --mass 1.5 --gravity -9.81 --target 1,0,0,0,0,0,0,0,0,0,0,-1",
        )
        .unwrap();
        assert_eq!(c.training.epochs, 3);
        assert_eq!(c.training.seed, 9);
        assert_eq!(c.training.val_seed, 4);
        assert_eq!(
            c.network,
            NetworkConfig {
                width: 16,
                depth: 3,
                rank: 2,
                init: InitConfig::PAPER,
            }
        );
        assert_eq!(c.gradient.unroll_k, Some(7));
        assert_eq!(
            c.training.scheduler,
            SchedulerConfig::Plateau {
                factor: 0.5,
                patience: 3,
                min_lr: 1e-8
            }
        );
        match &c.problem {
            ProblemConfig::Quadrotor(q) => {
                assert_eq!(q.mass, 1.5);
                assert_eq!(q.gravity, -9.81);
                assert_eq!(q.target[11], -1.0);
                assert_eq!((q.horizon, q.nt), (1.5, 20));
            }
            _ => panic!(),
        }
        assert_eq!(c.problem.step(), 1.5 / 20.0);
    }

    #[test]
    fn unrolled_mode_gets_a_default_k() {
        let c = train("--problem quadrotor --mode unrolled").unwrap();
        assert_eq!(c.gradient.unroll_k, Some(DEFAULT_UNROLL_K));
    }

    #[test]
    fn invalid_numbers_are_named() {
        let m = usage_msg("--problem quadrotor --epochs 0");
        assert!(m.contains("--epochs 0") && m.contains("at least 1"), "{m}");
        let m = usage_msg("--problem quadrotor --alpha -1");
        assert!(
            m.contains("--alpha -1") && m.contains("greater than 0"),
            "{m}"
        );
        let m = usage_msg("--problem quadrotor --tol nan");
        assert!(m.contains("--tol NaN"), "{m}");
        let m = usage_msg("--problem quadrotor --lr inf");
        assert!(m.contains("--lr inf"), "{m}");
        let m = usage_msg("--problem quadrotor --depth 1");
        assert!(m.contains("--depth 1"), "{m}");
        let m = usage_msg("--problem bicycles --init-a-scale 0");
        assert!(
            m.contains("--init-a-scale 0") && m.contains("greater than 0"),
            "{m}"
        );
        let m = usage_msg("--problem bicycles --init-w nan");
        assert!(m.contains("--init-w NaN") && m.contains("finite"), "{m}");
        let m = usage_msg("--problem quadrotor --rank 14");
        assert!(m.contains("n + 1 = 13"), "{m}");
        let m = usage_msg("--problem bicycles --bicycles 1001");
        assert!(m.contains("between 1 and 1000"), "{m}");
        let m = usage_msg("--problem bicycles --bicycles 0");
        assert!(m.contains("--bicycles 0"), "{m}");
        let m = usage_msg("--problem bicycles --delta-max 1.6");
        assert!(m.contains("π/2"), "{m}");
        let m = usage_msg("--problem bicycles --scheduler plateau --plateau-factor 1");
        assert!(m.contains("strictly between 0 and 1"), "{m}");
        let m = usage_msg("--problem quadrotor --target 1,2,3");
        assert!(m.contains("3 values") && m.contains("12"), "{m}");
        let m = usage_msg("--problem bicycles --init-std -0.1");
        assert!(m.contains("--init-std -0.1"), "{m}");
    }

    #[test]
    fn flags_of_the_other_problem_are_rejected() {
        let m = usage_msg("--problem quadrotor --bicycles 5 --radius 3");
        assert!(
            m.contains("--bicycles, --radius do not apply to --problem quadrotor"),
            "{m}"
        );
        let m = usage_msg("--problem bicycles --mass 1");
        assert!(
            m.contains("--mass does not apply to --problem bicycles"),
            "{m}"
        );
    }

    #[test]
    fn inconsistent_schedule_and_mode_flags_are_rejected() {
        let m = usage_msg("--problem quadrotor --plateau-patience 3");
        assert!(
            m.contains("--scheduler plateau") && m.contains("preset"),
            "{m}"
        );
        let m = usage_msg("--problem bicycles --scheduler constant --min-lr 1e-6");
        assert!(m.contains("--min-lr"), "{m}");
        let m = usage_msg("--problem quadrotor --unroll-k 5");
        assert!(m.contains("--mode unrolled"), "{m}");
    }

    #[test]
    fn penalties_and_damping_are_validated_and_recorded() {
        let c = train("--problem bicycles --hjb-penalty 0.5 --terminal-penalty 2").unwrap();
        assert_eq!(
            (c.gradient.hjb_penalty, c.gradient.terminal_penalty),
            (0.5, 2.0)
        );
        assert_eq!(c.gradient.damping, 0.0);
        let c = train("--problem bicycles --mode implicit --damping 0.25").unwrap();
        assert_eq!(c.gradient.damping, 0.25);
        assert!(usage_msg("--problem bicycles --hjb-penalty -1").contains("--hjb-penalty"));
        assert!(
            usage_msg("--problem bicycles --terminal-penalty nan").contains("--terminal-penalty")
        );
        assert!(usage_msg("--problem bicycles --damping 1").contains("--mode implicit"));
        assert!(usage_msg("--problem bicycles --mode implicit --damping -1").contains("--damping"));
        // Run files from before these settings read as none.
        let json = serde_json::to_string(&train("--problem quadrotor").unwrap()).unwrap();
        let old = json
            .replace(",\"damping\":0.0", "")
            .replace(",\"hjb_penalty\":0.0", "")
            .replace(",\"terminal_penalty\":0.0", "");
        assert!(
            !old.contains("penalty") && !old.contains("damping"),
            "{old}"
        );
        let back: TrainConfig = serde_json::from_str(&old).unwrap();
        assert_eq!(
            back.gradient.penalties(),
            crate::engine::Penalties::default()
        );
    }

    #[test]
    fn config_round_trips_through_json() {
        let c = train("--problem bicycles --bicycles 3 --mode unrolled").unwrap();
        let json = serde_json::to_string(&c).unwrap();
        assert!(json.contains("\"kind\":\"bicycles\""), "{json}");
        assert!(json.contains("\"mode\":\"unrolled\""), "{json}");
        let back: TrainConfig = serde_json::from_str(&json).unwrap();
        assert_eq!(back, c);
    }

    #[test]
    fn schedules_are_built_from_the_config() {
        let c = train(
            "--problem bicycles --scheduler plateau --plateau-factor 0.25 --plateau-patience 2",
        )
        .unwrap();
        match c.schedule() {
            Schedule::Plateau(p) => {
                assert_eq!((p.factor, p.patience, p.min_lr), (0.25, 2, 1e-8));
                assert_eq!(p.threshold, 1e-4);
                assert_eq!(p.cooldown, 0);
            }
            other => panic!("expected plateau, got {other:?}"),
        }
        assert_eq!(c.adam(3).lr, 3e-3);

        // Cosine: one cycle over the run, from --lr to --min-lr.
        let c = train("--problem quadrotor --scheduler cosine --epochs 40 --lr 0.5 --min-lr 0.1")
            .unwrap();
        match c.schedule() {
            Schedule::Cosine(s) => {
                assert_eq!((s.base_lr, s.min_lr, s.period), (0.5, 0.1, 40));
                assert_eq!(s.restart_mult, None);
            }
            other => panic!("expected cosine, got {other:?}"),
        }
        // Warm restarts: by default three cycles T + 2T + 4T fill the run.
        let c = train("--problem quadrotor --scheduler warm-restarts --epochs 700").unwrap();
        match c.schedule() {
            Schedule::Cosine(s) => assert_eq!((s.period, s.restart_mult), (100, Some(2))),
            other => panic!("expected warm restarts, got {other:?}"),
        }
        let c = train(
            "--problem quadrotor --scheduler warm-restarts --restart-period 7 --restart-mult 3",
        )
        .unwrap();
        match c.schedule() {
            Schedule::Cosine(s) => assert_eq!((s.period, s.restart_mult), (7, Some(3))),
            other => panic!("expected warm restarts, got {other:?}"),
        }
        // A flag of another schedule is named in the error.
        let msg = usage_msg("--problem quadrotor --scheduler cosine --restart-period 5");
        assert!(
            msg.contains("--restart-period") && msg.contains("cosine"),
            "{msg}"
        );
        let msg = usage_msg("--problem quadrotor --plateau-patience 5");
        assert!(
            msg.contains("--plateau-patience") && msg.contains("constant"),
            "{msg}"
        );
        assert!(
            usage_msg("--problem quadrotor --scheduler warm-restarts --restart-mult 0")
                .contains("--restart-mult")
        );
    }

    #[test]
    fn resample_is_a_recorded_choice() {
        assert!(!train("--problem quadrotor").unwrap().training.resample);
        assert!(
            train("--problem quadrotor --resample")
                .unwrap()
                .training
                .resample
        );
        assert!(
            !train("--problem bicycles --resample false")
                .unwrap()
                .training
                .resample
        );
        // Run files written before the flag existed used the fixed set.
        let c = train("--problem quadrotor --resample").unwrap();
        let mut v = serde_json::to_value(&c).unwrap();
        v["training"].as_object_mut().unwrap().remove("resample");
        let old: TrainConfig = serde_json::from_value(v).unwrap();
        assert!(!old.training.resample);
    }

    #[test]
    fn solver_overrides_keep_unset_values() {
        let args = SolverArgs {
            alpha: None,
            tol: Some(1e-9),
            max_iter: None,
            solver: Some(SolverMethod::Newton),
        };
        let base = SolverConfig {
            alpha: 0.1,
            tol: 1e-3,
            max_iter: 500,
            method: Method::Gradient,
        };
        assert_eq!(
            args.resolve(&base).unwrap(),
            SolverConfig {
                alpha: 0.1,
                tol: 1e-9,
                max_iter: 500,
                method: Method::Newton,
            }
        );
        let bad = SolverArgs {
            alpha: Some(0.0),
            tol: None,
            max_iter: None,
            solver: None,
        };
        assert!(bad.overrides().is_err());
    }

    #[test]
    fn help_and_version_succeed_and_parse_errors_are_usage_errors() {
        assert!(matches!(
            parse_from(["host-trainer", "--version"]),
            Ok(None)
        ));
        match parse_from(["host-trainer", "train", "--problem", "plane", "--out", "x"]) {
            Err(CliError::Usage(m)) => {
                assert!(m.contains("invalid value 'plane'"), "{m}");
                assert!(!m.starts_with("error:"), "{m}");
            }
            other => panic!("{other:?}"),
        }
        match parse_from(["host-trainer", "train", "--problem", "quadrotor"]) {
            Err(CliError::Usage(m)) => assert!(m.contains("--out"), "{m}"),
            other => panic!("{other:?}"),
        }
    }
}

//! The flags of the tools besides `train`: `grad`, `eval`, `optimal`, `bench`, `sample`,
//! `export`.

use std::path::PathBuf;

use clap::Args;

use super::*;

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

    /// Screen the starts: each runs this many iterations, and only the --keep lowest are
    /// solved on to the tolerance (the others report their screened cost). 0 = off:
    /// every start to the tolerance.
    #[arg(long, value_name = "ITERS", default_value_t = 0)]
    pub screen_iters: usize,

    /// Starts kept after the --screen-iters screen.
    #[arg(long, value_name = "K", default_value_t = 4)]
    pub keep: usize,

    /// Rounds of basin hopping after the starts: the best solution so far plus
    /// --hop-scale × N(0, 1) × each control's half-width is solved again and kept where
    /// it ends lower (the problems with many local optima, such as the 20 bicycles'
    /// passing orders, have better ones near the best).
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub hops: usize,

    /// Spread of a hop's perturbation, in half-widths of the bounds (1 where unbounded).
    #[arg(
        long,
        value_name = "SCALE",
        default_value_t = 0.1,
        allow_negative_numbers = true
    )]
    pub hop_scale: f64,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// Continue an interrupted run: keep the states that OUT.partial (each state's row
    /// as it finishes) holds and solve only the others; the result is the file an
    /// uninterrupted run writes. Without it an existing OUT.partial is refused, not
    /// overwritten.
    #[arg(long)]
    pub resume: bool,

    /// Output CSV file: optimal cost per state, in input order.
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,
}

/// `bench`: flags of the benchmark.
#[derive(Args, Debug, Clone)]
pub struct BenchArgs {
    /// A short run (seconds instead of minutes), for smoke tests: B = 5, one timed epoch.
    #[arg(long)]
    pub quick: bool,

    /// Which training presets to time, with their own batch, nt, solve and gradient
    /// mode (comma-separated).
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "quadrotor,bicycles5,bicycles20"
    )]
    pub presets: Vec<BenchPreset>,

    /// Arithmetic of the network passes' products, as `train --precision` (each line
    /// states the bound in that arithmetic's GEMM rate, then the f64 machine bound).
    /// [default: each preset's]
    #[arg(long, value_enum, value_name = "P")]
    pub precision: Option<crate::network::Precision>,

    /// Also write the figures as JSON to this file.
    #[arg(long, value_name = "FILE")]
    pub out: Option<PathBuf>,

    /// Instead of the figures against the bound: time each preset's epoch with its
    /// hand-written derivatives and with every derivative (and the solve's ∇_u𝓗) from
    /// forward-mode automatic differentiation (controller_core::autodiff::Autodiff), and
    /// print the ratio (one `autodiff PRESET: …` line per preset).
    #[arg(long)]
    pub autodiff: bool,
}

/// A training preset for `bench`.
#[derive(clap::ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum BenchPreset {
    /// `train --problem quadrotor`.
    Quadrotor,
    /// `train --problem bicycles`.
    Bicycles5,
    /// `train --problem bicycles --bicycles 20`.
    Bicycles20,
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

/// `export`: flags of a blob export.
#[derive(Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("input").required(true).args(["weights", "blob"])))]
pub struct ExportArgs {
    /// Trained weights to export (DIR/weights.json of a training run: the f64 weights and
    /// the header).
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,

    /// Or: an existing controller blob to convert to --element. A run's f32
    /// controller.blob gives exactly the blob its weights.json gives (both are rounded to
    /// f32 first); converting a compact blob back does not restore the lost precision.
    #[arg(long, value_name = "FILE")]
    pub blob: Option<PathBuf>,

    /// Element type of the blob's weights: f32 (4 bytes per weight), f16 (IEEE binary16,
    /// rounded to nearest, 2 bytes; fails for a weight beyond ±65504) or int8 (matrices as
    /// int8 with one f32 scale per row, vectors f32; about 1 byte). Layouts:
    /// docs/blob-format.md.
    #[arg(long, value_enum, value_name = "ELEMENT", default_value_t = BlobElement::F32)]
    pub element: BlobElement,

    /// Output blob file (written atomically).
    #[arg(long, value_name = "FILE")]
    pub out: PathBuf,

    /// Print nothing on success.
    #[arg(long)]
    pub quiet: bool,
}

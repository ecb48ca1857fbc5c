//! `certify`'s flags (the computation is [`crate::certify`]).

use std::path::PathBuf;

use clap::Args;

use crate::config::DEFAULT_OPTIMAL_MAX_ITERS;

/// `certify --tol`: the optimizer's tolerance on the projected-gradient norm.
pub const DEFAULT_CERTIFY_TOL: f64 = 1e-6;
use host_support::args::SolverMethod;

/// `certify`: flags of an optimality-gap certificate.
#[derive(Args, Debug, Clone)]
#[command(group(clap::ArgGroup::new("controller").required(true).args(["weights", "blob"])))]
pub struct CertifyArgs {
    /// Trained weights to certify (DIR/weights.json of a training run): the f64 control
    /// law of `eval`.
    #[arg(long, value_name = "FILE")]
    pub weights: Option<PathBuf>,

    /// Or: a controller blob (f32, f16 or int8 weights), certified in its deployed f32
    /// arithmetic through the simulator's nominal closed loop (`firmware-sim simulate`).
    #[arg(long, value_name = "FILE")]
    pub blob: Option<PathBuf>,

    /// Number N of fresh initial states drawn from the problem's initial distribution.
    #[arg(long, value_name = "N", default_value_t = 1375)]
    pub count: usize,

    /// R: a state passes when its closed-loop cost is at most R × its optimum (R ≥ 1).
    #[arg(long, value_name = "R")]
    pub ratio: f64,

    /// Confidence 1 − β of the statement (strictly between 0 and 1).
    #[arg(long, value_name = "1-β", default_value_t = 0.999999)]
    pub confidence: f64,

    /// Fail (exit code 1, "passed": false) when the certified ε exceeds this fraction.
    #[arg(long, value_name = "ε", allow_negative_numbers = true)]
    pub max_epsilon: Option<f64>,

    /// Seed of the certificate's states (drawn on their own ChaCha8 stream, never a
    /// training or validation draw: docs/certify.md).
    #[arg(long, value_name = "SEED", default_value_t = 0)]
    pub seed: u64,

    /// Random starts of the optimum besides the closed-loop controls and u = 0:
    /// Π_U(--perturb-scale × N(0, 1) × the half-width of each control's bounds). The
    /// default two starts agree to 1e-13 on the quadrotor and 5 bicycles; problems with
    /// several local optima (20 bicycles) need more.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub perturbed: usize,

    /// Spread of the perturbed starts, in half-widths of the bounds (1 where unbounded).
    #[arg(
        long,
        value_name = "SCALE",
        default_value_t = 0.3,
        allow_negative_numbers = true
    )]
    pub perturb_scale: f64,

    /// Tolerance on the optimum's projected-gradient norm; a state whose best start
    /// ends above it counts as a failure. Looser than `optimal`'s 1e-8, which costs a
    /// third more iterations and moved no optimum by more than 5e-13 relative where
    /// measured (docs/certify.md).
    #[arg(long, value_name = "TOL", default_value_t = DEFAULT_CERTIFY_TOL, allow_negative_numbers = true)]
    pub tol: f64,

    /// Iteration cap of the trajectory optimizer, per start.
    #[arg(long, value_name = "ITERS", default_value_t = DEFAULT_OPTIMAL_MAX_ITERS)]
    pub max_iters: usize,

    /// With --blob: the controller's fixed-point iteration, as `firmware-sim simulate
    /// --solver`.
    #[arg(long, value_enum, value_name = "METHOD", default_value_t = SolverMethod::Gradient)]
    pub solver: SolverMethod,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// Output directory: certificate.json, per_state.csv, states.csv,
    /// figures/ratio.png.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,

    /// Continue a certificate stopped part way, from --out's per_state.csv (the same
    /// controller, seed and optimizer settings; --count may grow, --ratio, --confidence
    /// and --max-epsilon may change: the per-state results do not depend on them).
    #[arg(long)]
    pub resume: bool,

    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

//! `experiment`'s flags (the studies themselves are [`crate::experiment`]).

use std::path::PathBuf;

use clap::{Args, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::config::GradMode;

/// Default number of reference states (the first of seed 0's validation set).
pub const DEFAULT_REFERENCE_STATES: usize = 100;
/// Default memory cap of a run, in GiB.
pub const DEFAULT_MAX_HEAP_GIB: f64 = 16.0;

/// Which experiment.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ExperimentKind {
    /// jfb, implicit and unrolled on the quadrotor preset.
    Quadrotor,
    /// jfb, implicit and unrolled on 5 bicycles.
    Bicycles5,
    /// jfb, implicit and unrolled (memory permitting) on 20 bicycles.
    Bicycles20,
    /// jfb and implicit on N = 5 … 100 bicycles for a fixed budget.
    Scaling,
    /// The jfb/implicit gradient cosine over training (quadrotor, 5 bicycles).
    Cosine,
    /// Fixed-point iterations per control solve: warm start, step sizes, Newton.
    FixedPoint,
}

impl ExperimentKind {
    /// The name on the command line and of the figure.
    pub fn name(self) -> &'static str {
        match self {
            Self::Quadrotor => "quadrotor",
            Self::Bicycles5 => "bicycles5",
            Self::Bicycles20 => "bicycles20",
            Self::Scaling => "scaling",
            Self::Cosine => "cosine",
            Self::FixedPoint => "fixed-point",
        }
    }
}

/// `experiment`: flags.
#[derive(Args, Debug, Clone)]
pub struct ExperimentArgs {
    /// Which experiment: quadrotor, bicycles5, bicycles20 (the paper's three), scaling,
    /// cosine or fixed-point.
    #[arg(value_enum, value_name = "KIND")]
    pub kind: ExperimentKind,

    /// Output directory (runs/, figures/, results.json, results.md); rerunning with the
    /// same directory skips finished runs and resumes unfinished ones.
    #[arg(long, value_name = "DIR")]
    pub out: PathBuf,

    /// Seeds per mode (0, 1, …). [default: 3; scaling and cosine 1]
    #[arg(long, value_name = "N")]
    pub seeds: Option<usize>,

    /// Epochs of every run, overriding the preset (scaling: the budget). [default: the
    /// problem's preset; scaling 20; --smoke 3]
    #[arg(long, value_name = "N")]
    pub epochs: Option<u64>,

    /// Gradient modes to compare. [default: jfb,implicit,unrolled; scaling jfb,implicit]
    #[arg(long, value_enum, value_delimiter = ',', value_name = "MODE,..")]
    pub modes: Option<Vec<GradMode>>,

    /// Iterations K differentiated through by the unrolled mode. [default: 100; --smoke 5]
    #[arg(long, value_name = "K")]
    pub unroll_k: Option<usize>,

    /// Score the validation set every N epochs (and at the last).
    #[arg(long, value_name = "N", default_value_t = crate::config::DEFAULT_VAL_EVERY)]
    pub val_every: u64,

    /// Number of validation states (of seed 0) on which the trained controllers are
    /// compared with the open-loop optimum. [--smoke: 3]
    #[arg(long, value_name = "N", default_value_t = DEFAULT_REFERENCE_STATES)]
    pub reference_states: usize,

    /// Stop a run (and report it) when the peak heap of its first epoch, or the unrolled
    /// tape's size estimated before it, exceeds this many GiB.
    #[arg(long, value_name = "GIB", default_value_t = DEFAULT_MAX_HEAP_GIB)]
    pub max_heap_gib: f64,

    /// Scaling: the numbers of bicycles. [default: 5,10,20,50,100]
    #[arg(long, value_delimiter = ',', value_name = "N,..")]
    pub counts: Option<Vec<usize>>,

    /// Training-set size, overriding the preset. [default: the preset; scaling 50]
    #[arg(long, value_name = "STATES")]
    pub batch: Option<usize>,

    /// Cosine: measure the jfb/implicit cosine every N epochs.
    #[arg(long, value_name = "N", default_value_t = 1)]
    pub cosine_every: u64,

    /// Fixed-point: an output directory of this command whose quadrotor/, bicycles5/ and
    /// bicycles20/ sub-directories hold trained runs; the controller of runs/jfb-s0 of
    /// each is studied. Without it (or where it is missing) the initial network is used.
    #[arg(long, value_name = "DIR")]
    pub trained: Option<PathBuf>,

    /// Fixed-point: initial states whose closed-loop rollouts give the solves.
    #[arg(long, value_name = "N", default_value_t = 20)]
    pub fp_states: usize,

    /// Worker threads; 0 = one per CPU core.
    #[arg(long, value_name = "N", default_value_t = 0)]
    pub threads: usize,

    /// A tiny budget (seconds) through the same code paths, for CI.
    #[arg(long)]
    pub smoke: bool,

    /// No progress output.
    #[arg(long)]
    pub quiet: bool,
}

// ---------------------------------------------------------------------------------------
// Entry point
// ---------------------------------------------------------------------------------------

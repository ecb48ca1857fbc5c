//! `quickstart`'s flags (the pipeline itself is [`crate::quickstart`]).

use std::path::PathBuf;

use clap::Args;

/// `quickstart` arguments.
#[derive(Debug, Args, Clone)]
pub struct QuickstartArgs {
    /// Output directory (train/, states.csv, sil-nominal/, sil-mismatch/, certificate/).
    #[arg(long, default_value = "runs/quickstart")]
    pub out: PathBuf,
    /// Training epochs (the paper's preset: 600).
    #[arg(long, default_value_t = 600)]
    pub epochs: u64,
    /// Initial states simulated.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Training seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fresh states of the closing certificate (`certify --blob … --ratio 1.05
    /// --confidence 0.999`, into --out's certificate/); 0 leaves it out.
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub certify_count: usize,
    /// Continue a quickstart stopped during its training, from --out's
    /// train/checkpoint.json (the same --seed; --epochs may grow); a finished training
    /// is not repeated, only the export's simulations run again.
    #[arg(long)]
    pub resume: bool,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

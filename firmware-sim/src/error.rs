//! The simulator's error type: every way a `firmware-sim` command can fail, typed.
//!
//! The library reports *what* went wrong; the binary (`src/main.rs`) alone decides the
//! exit code from the variant (2 for the caller's mistakes: flags, blobs, state files; 1
//! for failures of the work itself).

use std::path::PathBuf;

use controller_core::{BlobError, DimensionError};
use host_support::atomic::WriteError;
use host_support::figure::PlotError;
use host_support::guard::GuardError;
use host_support::states::{InvalidDistribution, StatesError};

use crate::pil::PilError;
use crate::scenario::ScenarioError;
use crate::sim::SimError;

/// Why a `firmware-sim` command failed.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The command line is wrong: the message names the flag and what to do.
    #[error("{0}")]
    Usage(String),
    /// The blob file cannot be read.
    #[error("{}: cannot read the blob: {source} (pass the controller.blob of a training run)", path.display())]
    BlobRead {
        /// The blob file.
        path: PathBuf,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// The blob is not a usable controller blob.
    #[error("{}: {}{source}", path.display(), context)]
    Blob {
        /// The blob file.
        path: PathBuf,
        /// What was being done, as a message prefix ("not a usable controller blob: ").
        context: &'static str,
        /// The decoder's reason.
        source: BlobError,
    },
    /// The controller cannot be built from a blob that decoded (a runtime failure).
    #[error(transparent)]
    Controller(#[from] BlobError),
    /// The scenario's parameters do not fit the problem.
    #[error(transparent)]
    Scenario(#[from] ScenarioError),
    /// A states file is missing or malformed.
    #[error(transparent)]
    States(#[from] StatesError),
    /// A guard refused the work (memory, output over input).
    #[error(transparent)]
    Guard(#[from] GuardError),
    /// The problem's initial distribution cannot be sampled.
    #[error(transparent)]
    Distribution(#[from] InvalidDistribution),
    /// A buffer did not match the problem's dimensions (a bug, reported not panicked).
    #[error("internal dimension mismatch: {0}")]
    Dimension(#[from] DimensionError),
    /// The closed-loop simulation failed.
    #[error(transparent)]
    Simulation(#[from] SimError),
    /// Building or running the firmware under QEMU failed.
    #[error(transparent)]
    Pil(#[from] PilError),
    /// The target and its host twin disagree beyond the tolerance.
    #[error("{0}")]
    Disagreement(String),
    /// An output could not be written.
    #[error(transparent)]
    Write(#[from] WriteError),
    /// A figure could not be drawn.
    #[error(transparent)]
    Figure(#[from] PlotError),
    /// The header could not be formatted as JSON.
    #[error("cannot format the header as JSON: {0}")]
    Json(#[from] serde_json::Error),
    /// The quickstart's training step (the `host-trainer` binary) could not run or failed.
    #[error("{0}")]
    Trainer(String),
}

impl Error {
    /// A [`Error::Usage`] from anything printable.
    pub fn usage(msg: impl Into<String>) -> Self {
        Error::Usage(msg.into())
    }
}

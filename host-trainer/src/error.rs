//! The trainer's error type: every way a `host-trainer` command can fail.
//!
//! Three variants carry messages that the command line itself composes, because they name
//! flags and files:
//!
//! | variant | meaning |
//! |---|---|
//! | [`Error::Usage`] | a flag is missing, malformed, out of range or contradicts another |
//! | [`Error::Input`] | an input file is missing, unreadable or malformed |
//! | [`Error::Runtime`] | the work itself failed (an output could not be written, training diverged, …) |
//!
//! The others wrap the typed errors of the library's modules and of the crates below
//! ([`EngineError`], [`BatchNetworkError`], [`DimensionError`], JSON), converted with
//! `#[from]`; the `From` conversions of the module errors that carry a path or a class
//! ([`StatesError`], [`CheckpointError`], [`WriteError`], [`PlotError`], [`GuardError`])
//! decide their variant. The binary (`src/main.rs`) alone turns a variant into an exit
//! code: 2 for the caller's mistakes, 1 for failures of the work.
//!
//! Messages are full sentences that say what is wrong and what to do about it; the binary
//! prints them after `error: ` and never shows a panic trace for bad input.

use std::path::PathBuf;

use controller_core::DimensionError;

use crate::checkpoint::CheckpointError;
use crate::config::ConfigError;
use crate::engine::EngineError;
use crate::metrics::MetricsFileError;
use crate::network::BatchNetworkError;
use host_support::atomic::WriteError;
use host_support::figure::PlotError;
use host_support::guard::GuardError;
use host_support::states::InvalidDistribution;
use host_support::states::StatesError;

/// An error that ends a command, classified by whose fault it is.
#[derive(Debug, thiserror::Error)]
pub enum Error {
    /// The command line is wrong: a flag is missing, malformed, out of range, or does not
    /// apply to the chosen problem. The message names the flag and the accepted values.
    #[error("{0}")]
    Usage(String),
    /// An input file is missing, unreadable or malformed. `msg` says where in the file
    /// (row, column, field) and what to do.
    #[error("{}: {msg}", path.display())]
    Input {
        /// The offending file.
        path: PathBuf,
        /// What is wrong with it, and what to do.
        msg: String,
    },
    /// The work itself failed (writing an output, a numerical failure, a feature that is
    /// not available yet).
    #[error("{0}")]
    Runtime(String),
    /// The engine failed (a rollout, a solve, a gradient).
    #[error(transparent)]
    Engine(#[from] EngineError),
    /// A batched network pass failed.
    #[error(transparent)]
    Network(#[from] BatchNetworkError),
    /// A buffer did not match a problem's dimensions (a bug, reported not panicked).
    #[error("internal dimension mismatch: {0}")]
    Dimension(#[from] DimensionError),
    /// A value could not be turned into JSON or back.
    #[error("JSON: {0}")]
    Json(#[from] serde_json::Error),
}

impl Error {
    /// The process exit code of this error: 2 when the caller can fix it (flags, input
    /// files), 1 when the work itself failed.
    pub fn exit_code(&self) -> u8 {
        match self {
            Error::Usage(_) | Error::Input { .. } => 2,
            _ => 1,
        }
    }

    /// Shorthand for a [`Error::Usage`] from anything printable.
    pub fn usage(msg: impl Into<String>) -> Self {
        Error::Usage(msg.into())
    }

    /// Shorthand for a [`Error::Input`].
    pub fn input(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        Error::Input {
            path: path.into(),
            msg: msg.into(),
        }
    }

    /// Shorthand for a [`Error::Runtime`] from anything printable.
    pub fn runtime(msg: impl Into<String>) -> Self {
        Error::Runtime(msg.into())
    }
}

impl From<StatesError> for Error {
    /// A states file that cannot be read is the caller's input problem (exit code 2).
    fn from(e: StatesError) -> Self {
        Error::Input {
            path: e.path.clone(),
            msg: e.kind.to_string(),
        }
    }
}

impl From<MetricsFileError> for Error {
    /// A metrics file that cannot be read back is an input problem (exit code 2).
    fn from(e: MetricsFileError) -> Self {
        Error::Input {
            path: e.path,
            msg: e.msg,
        }
    }
}

impl From<WriteError> for Error {
    /// Failing to write an output is a runtime failure (disk full, permissions, …).
    fn from(e: WriteError) -> Self {
        Error::Runtime(e.to_string())
    }
}

impl From<GuardError> for Error {
    /// A run directory that is in use, an output over an input and work that cannot fit
    /// are usage errors; a lock file that cannot be opened is an input error (all exit
    /// code 2); a run directory that cannot be created is a runtime failure.
    fn from(e: GuardError) -> Self {
        match e {
            GuardError::Lock { path, what, source } => Error::Input {
                path,
                msg: format!("{what}: {source}"),
            },
            GuardError::Write(w) => Error::Runtime(w.to_string()),
            other => Error::Usage(other.to_string()),
        }
    }
}

impl From<firmware_sim::Error> for Error {
    /// The simulator's errors keep their class: the caller's mistakes (flags, blob and
    /// state files, work that cannot fit) are usage or input errors, the rest runtime
    /// failures.
    fn from(e: firmware_sim::Error) -> Self {
        use firmware_sim::Error as E;
        match e {
            E::States(s) => s.into(),
            E::Guard(g) => g.into(),
            E::BlobRead { ref path, .. } | E::Blob { ref path, .. } => {
                let path = path.clone();
                let full = e.to_string();
                let prefix = format!("{}: ", path.display());
                let msg = full.strip_prefix(&prefix).unwrap_or(&full).to_owned();
                Error::Input { path, msg }
            }
            E::Usage(m) => Error::Usage(m),
            E::Scenario(s) => Error::Usage(s.to_string()),
            other => Error::Runtime(other.to_string()),
        }
    }
}

impl From<ConfigError> for Error {
    /// A configuration built through the library that does not validate is the
    /// caller's mistake (exit code 2); the message names the field.
    fn from(e: ConfigError) -> Self {
        Error::Usage(e.to_string())
    }
}

impl From<InvalidDistribution> for Error {
    /// The distribution comes from validated constants, so this is a failure of the
    /// work, not of the caller's input.
    fn from(e: InvalidDistribution) -> Self {
        Error::Runtime(e.to_string())
    }
}

impl From<PlotError> for Error {
    /// Failing to draw or write a figure is a runtime failure.
    fn from(e: PlotError) -> Self {
        Error::Runtime(e.to_string())
    }
}

impl From<CheckpointError> for Error {
    /// A checkpoint that does not match the flags is a usage error; one that is missing,
    /// unreadable or damaged is an input error (both exit code 2); failing to write one is
    /// a runtime failure.
    fn from(e: CheckpointError) -> Self {
        let path = match &e {
            CheckpointError::Write(w) => return Error::Runtime(w.to_string()),
            CheckpointError::ConfigMismatch { .. } => return Error::Usage(e.to_string()),
            CheckpointError::Missing { path }
            | CheckpointError::Read { path, .. }
            | CheckpointError::Corrupt { path, .. }
            | CheckpointError::Version { path, .. } => path.clone(),
        };
        // The checkpoint messages start with the path; `Input` prints it itself.
        let full = e.to_string();
        let prefix = format!("{}: ", path.display());
        let msg = full.strip_prefix(&prefix).unwrap_or(&full).to_owned();
        Error::Input { path, msg }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn input_error_names_the_file() {
        let e = Error::input("states.csv", "row 3 is short");
        assert_eq!(e.to_string(), "states.csv: row 3 is short");
    }
}

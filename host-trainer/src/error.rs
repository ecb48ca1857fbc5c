//! The command-line error type and its mapping to process exit codes.
//!
//! Every failure that reaches the user is a [`CliError`]. The variant decides the exit code,
//! so that scripts can tell "you called me wrongly" (2) from "something broke while
//! working" (1):
//!
//! | variant | meaning | exit code |
//! |---|---|---|
//! | [`CliError::Usage`] | a flag is missing, malformed, out of range or contradicts another | 2 |
//! | [`CliError::Input`] | an input file is missing, unreadable or malformed | 2 |
//! | [`CliError::Runtime`] | the work itself failed (an output could not be written, training diverged, …) | 1 |
//!
//! Messages are full sentences that say what is wrong and what to do about it; the binary
//! prints them after `error: ` and never shows a panic trace for bad input.
//!
//! The library modules have their own error types ([`StatesError`],
//! [`CheckpointError`], [`WriteError`], [`PlotError`], [`GuardError`]) that carry structured detail; the
//! `From` conversions below decide which of the three classes each one belongs to.

use std::path::PathBuf;

use crate::checkpoint::CheckpointError;
use crate::config::ConfigError;
use crate::metrics::MetricsFileError;
use host_support::atomic::WriteError;
use host_support::figure::PlotError;
use host_support::guard::GuardError;
use host_support::states::InvalidDistribution;
use host_support::states::StatesError;

/// Exit code for a successful run.
pub const EXIT_OK: i32 = 0;
/// Exit code for a runtime failure ([`CliError::Runtime`]).
pub const EXIT_RUNTIME: i32 = 1;
/// Exit code for bad flags or bad input files ([`CliError::Usage`], [`CliError::Input`]).
pub const EXIT_USAGE: i32 = 2;

/// An error that ends a command, classified by whose fault it is.
#[derive(Debug, thiserror::Error)]
pub enum CliError {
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
}

impl CliError {
    /// The process exit code for this error: 2 for usage and input errors, 1 for runtime
    /// failures.
    pub fn exit_code(&self) -> i32 {
        match self {
            CliError::Usage(_) | CliError::Input { .. } => EXIT_USAGE,
            CliError::Runtime(_) => EXIT_RUNTIME,
        }
    }

    /// Shorthand for a [`CliError::Usage`] from anything printable.
    pub fn usage(msg: impl Into<String>) -> Self {
        CliError::Usage(msg.into())
    }

    /// Shorthand for a [`CliError::Input`].
    pub fn input(path: impl Into<PathBuf>, msg: impl Into<String>) -> Self {
        CliError::Input {
            path: path.into(),
            msg: msg.into(),
        }
    }

    /// Shorthand for a [`CliError::Runtime`] from anything printable.
    pub fn runtime(msg: impl Into<String>) -> Self {
        CliError::Runtime(msg.into())
    }
}

impl From<StatesError> for CliError {
    /// A states file that cannot be read is the caller's input problem (exit code 2).
    fn from(e: StatesError) -> Self {
        CliError::Input {
            path: e.path.clone(),
            msg: e.kind.to_string(),
        }
    }
}

impl From<MetricsFileError> for CliError {
    /// A metrics file that cannot be read back is an input problem (exit code 2).
    fn from(e: MetricsFileError) -> Self {
        CliError::Input {
            path: e.path,
            msg: e.msg,
        }
    }
}

impl From<WriteError> for CliError {
    /// Failing to write an output is a runtime failure (disk full, permissions, …).
    fn from(e: WriteError) -> Self {
        CliError::Runtime(e.to_string())
    }
}

impl From<GuardError> for CliError {
    /// A run directory that is in use, an output over an input and work that cannot fit
    /// are usage errors; a lock file that cannot be opened is an input error (all exit
    /// code 2); a run directory that cannot be created is a runtime failure.
    fn from(e: GuardError) -> Self {
        match e {
            GuardError::Lock { path, what, source } => CliError::Input {
                path,
                msg: format!("{what}: {source}"),
            },
            GuardError::Write(w) => CliError::Runtime(w.to_string()),
            other => CliError::Usage(other.to_string()),
        }
    }
}

impl From<firmware_sim::Error> for CliError {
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
                CliError::Input { path, msg }
            }
            E::Usage(m) => CliError::Usage(m),
            E::Scenario(s) => CliError::Usage(s.to_string()),
            other => CliError::Runtime(other.to_string()),
        }
    }
}

impl From<ConfigError> for CliError {
    /// A configuration built through the library that does not validate is the
    /// caller's mistake (exit code 2); the message names the field.
    fn from(e: ConfigError) -> Self {
        CliError::Usage(e.to_string())
    }
}

impl From<InvalidDistribution> for CliError {
    /// The distribution comes from validated constants, so this is a failure of the
    /// work, not of the caller's input.
    fn from(e: InvalidDistribution) -> Self {
        CliError::Runtime(e.to_string())
    }
}

impl From<PlotError> for CliError {
    /// Failing to draw or write a figure is a runtime failure.
    fn from(e: PlotError) -> Self {
        CliError::Runtime(e.to_string())
    }
}

impl From<CheckpointError> for CliError {
    /// A checkpoint that does not match the flags is a usage error; one that is missing,
    /// unreadable or damaged is an input error (both exit code 2); failing to write one is
    /// a runtime failure.
    fn from(e: CheckpointError) -> Self {
        let path = match &e {
            CheckpointError::Write(w) => return CliError::Runtime(w.to_string()),
            CheckpointError::ConfigMismatch { .. } => return CliError::Usage(e.to_string()),
            CheckpointError::Missing { path }
            | CheckpointError::Read { path, .. }
            | CheckpointError::Corrupt { path, .. }
            | CheckpointError::Version { path, .. } => path.clone(),
        };
        // The checkpoint messages start with the path; `Input` prints it itself.
        let full = e.to_string();
        let prefix = format!("{}: ", path.display());
        let msg = full.strip_prefix(&prefix).unwrap_or(&full).to_owned();
        CliError::Input { path, msg }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn exit_codes_follow_the_table() {
        assert_eq!(CliError::usage("x").exit_code(), 2);
        assert_eq!(CliError::input("f.csv", "x").exit_code(), 2);
        assert_eq!(CliError::runtime("x").exit_code(), 1);
    }

    #[test]
    fn input_error_names_the_file() {
        let e = CliError::input("states.csv", "row 3 is short");
        assert_eq!(e.to_string(), "states.csv: row 3 is short");
    }
}

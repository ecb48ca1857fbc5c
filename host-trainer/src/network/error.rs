//! Why a batched network pass could not run, and the length check every pass makes.

use controller_core::NetworkError;
use thiserror::Error;

use super::gemm::GemmError;

/// Why a batched network pass could not run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum BatchNetworkError {
    /// The shape is invalid or the parameter vector does not match it.
    // NetworkError's own message starts with "value network:".
    #[error("{0}")]
    Network(NetworkError),
    /// A batch argument has the wrong length.
    #[error("batch argument `{what}` has length {found}, expected {expected}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// The length required by the shape and the number of columns.
        expected: usize,
        /// The length passed.
        found: usize,
    },
    /// More columns than the workspace was built for.
    #[error("batch of {columns} columns exceeds the workspace capacity of {capacity}")]
    Capacity {
        /// Columns requested.
        columns: usize,
        /// Columns the workspace holds.
        capacity: usize,
    },
    /// The workspace was built for another shape.
    #[error("the workspace was built for another network shape")]
    WorkspaceShape,
    /// An internal matrix view did not fit (a bug: the sizes are derived from the shape).
    #[error("internal matrix product: {0}")]
    Gemm(#[from] GemmError),
}

impl From<NetworkError> for BatchNetworkError {
    fn from(e: NetworkError) -> Self {
        Self::Network(e)
    }
}

pub(super) fn check_len(
    what: &'static str,
    x: &[f64],
    expected: usize,
) -> Result<(), BatchNetworkError> {
    if x.len() == expected {
        Ok(())
    } else {
        Err(BatchNetworkError::Dimension {
            what,
            expected,
            found: x.len(),
        })
    }
}

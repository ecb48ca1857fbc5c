//! [`NetworkError`]: why a value network could not be built or evaluated.

use core::fmt;

/// Why a network could not be built or evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetworkError {
    /// The parameter slice does not have the length the shape requires.
    ParameterCount {
        /// Length required by the shape ([`NetworkShape::param_count`](crate::NetworkShape::param_count)).
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The state `z` does not have length n = d − 1.
    StateDimension {
        /// n = d − 1.
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The output slice for ∇_zφ does not have length n = d − 1.
    GradientDimension {
        /// n = d − 1.
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The shape is unusable: width, depth or rank 0, input dimension below 2, or a
    /// parameter count that overflows `usize`.
    InvalidShape,
    /// An input (t or a component of z) or a parameter is NaN or ±∞.
    NonFinite,
    /// The inputs and parameters were finite but the result overflowed to ±∞ or NaN.
    NonFiniteResult,
}

impl fmt::Display for NetworkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::ParameterCount { expected, found } => write!(
                f,
                "value network: expected {expected} parameters, found {found}"
            ),
            Self::StateDimension { expected, found } => write!(
                f,
                "value network: expected a state of dimension {expected}, found {found}"
            ),
            Self::GradientDimension { expected, found } => write!(
                f,
                "value network: expected a gradient buffer of length {expected}, found {found}"
            ),
            Self::InvalidShape => write!(
                f,
                "value network: invalid shape (width, depth and rank must be at least 1, \
                 the input dimension at least 2, and the parameter count must fit in usize)"
            ),
            Self::NonFinite => write!(f, "value network: non-finite input or parameter"),
            Self::NonFiniteResult => write!(f, "value network: the result is not finite"),
        }
    }
}

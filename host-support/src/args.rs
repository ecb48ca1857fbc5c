//! Command-line value types that both binaries accept, so that `--solver newton` means
//! the same to `host-trainer` and to `firmware-sim`.

use clap::ValueEnum;
use controller_core::fixed_point::Method;

/// `--solver`: the iteration of the control solve.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverMethod {
    /// The safeguarded gradient iteration u ← T(u).
    Gradient,
    /// Safeguarded per-coordinate Newton steps (diagonal Hessian), else gradient.
    Newton,
}

impl From<SolverMethod> for Method {
    fn from(m: SolverMethod) -> Self {
        match m {
            SolverMethod::Gradient => Method::Gradient,
            SolverMethod::Newton => Method::Newton,
        }
    }
}

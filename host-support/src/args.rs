//! Command-line value types that both binaries accept, so that `--solver newton` means
//! the same to `host-trainer` and to `firmware-sim`.

use clap::ValueEnum;
use controller_core::blob::ElementType;
use controller_core::fixed_point::Method;
use serde::{Deserialize, Serialize};

/// `--solver`: the iteration of the control solve.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq)]
pub enum SolverMethod {
    /// The safeguarded gradient iteration u ← T(u).
    Gradient,
    /// Safeguarded Newton steps (diagonal Hessian, or the problem's own), else gradient.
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

/// `--element`: the element type of a controller blob's weights (docs/blob-format.md).
///
/// Written as `f32`, `f16` or `int8`, on the command line and in run files.
#[derive(ValueEnum, Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum BlobElement {
    /// IEEE binary32, 4 bytes per weight (exact to the trained f64 weights rounded to f32).
    #[default]
    #[value(name = "f32")]
    #[serde(rename = "f32")]
    F32,
    /// IEEE binary16, 2 bytes per weight (rounded to nearest; |w| ≤ 65504).
    #[value(name = "f16")]
    #[serde(rename = "f16")]
    F16,
    /// int8 matrices with one f32 scale per row (max |row| / 127), f32 vectors: about 1
    /// byte per weight.
    #[value(name = "int8")]
    #[serde(rename = "int8")]
    Int8,
}

impl BlobElement {
    /// The name on the command line (`f32`, `f16`, `int8`).
    pub fn name(self) -> &'static str {
        ElementType::from(self).name()
    }
}

impl From<BlobElement> for ElementType {
    fn from(e: BlobElement) -> Self {
        match e {
            BlobElement::F32 => ElementType::F32Le,
            BlobElement::F16 => ElementType::F16Le,
            BlobElement::Int8 => ElementType::I8RowScaled,
        }
    }
}

impl From<ElementType> for BlobElement {
    fn from(e: ElementType) -> Self {
        match e {
            ElementType::F32Le => BlobElement::F32,
            ElementType::F16Le => BlobElement::F16,
            ElementType::I8RowScaled => BlobElement::Int8,
        }
    }
}

impl std::fmt::Display for BlobElement {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

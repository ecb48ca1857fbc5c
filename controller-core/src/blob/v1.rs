//! Format version 1, read and upgraded to version 2.
//!
//! Version 1 stored the problem as a variant of [`ProblemModel`] (postcard's variant
//! index, then the model's fields in order) and the bounds as a pattern of one block of
//! the problem (4 entries for the quadrotor, 2 for the bicycles). Everything else is
//! laid out as in version 2. [`HeaderV1::upgrade`] checks a version-1 header by the rules
//! it was written under and returns the version-2 [`BlobHeader`] of the same blob: the
//! record of its model (the variant index is the record id), the bounds as version 2
//! writes them.

use serde::{Deserialize, Serialize};

use super::error::{invalid, BlobError};
use super::format::MAX_BOUND_PATTERN_V1;
use super::header::{bound_pattern, Activation, BlobHeader, ControlBound, Payload, Provenance};
use crate::fixed_point::FixedPointSettings;
use crate::models::{ProblemModel, BICYCLE_CONTROL_DIM, QUADROTOR_CONTROL_DIM};
use crate::problem::Problem;
use crate::value_net::NetworkShape;

/// The bounds of a version-1 header: one block of the problem's controls.
pub type BoundPatternV1 = heapless::Vec<ControlBound, MAX_BOUND_PATTERN_V1>;

/// A version-1 header, field by field (the layout of docs/blob-format.md, "Format
/// version 1").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct HeaderV1 {
    /// The problem with every constant.
    pub problem: ProblemModel<f64>,
    /// n.
    pub state_dim: u32,
    /// m.
    pub control_dim: u32,
    /// The value network's dimensions.
    pub network: NetworkShape,
    /// The activation.
    pub activation: Activation,
    /// The solver settings.
    pub solver: FixedPointSettings<f64>,
    /// One block of the control bounds.
    pub bounds: BoundPatternV1,
    /// Training provenance.
    pub provenance: Provenance,
    /// Element type and count of the payload.
    pub payload: Payload,
}

/// The bounds pattern version 1 wrote: one block of the problem's controls.
fn bound_pattern_v1(problem: &ProblemModel<f64>) -> BoundPatternV1 {
    let block = match problem {
        ProblemModel::Quadrotor(_) => QUADROTOR_CONTROL_DIM,
        ProblemModel::Bicycles(_) => BICYCLE_CONTROL_DIM,
    };
    let mut pattern = BoundPatternV1::new();
    for j in 0..block.min(MAX_BOUND_PATTERN_V1) {
        if let Some((lo, hi)) = problem.control_bounds(j) {
            // Capacity is MAX_BOUND_PATTERN_V1 and j < it: never full.
            let _ = pattern.push(ControlBound::from_pair(lo, hi));
        }
    }
    pattern
}

impl HeaderV1 {
    /// The version-2 header of the same blob, validated ([`BlobHeader::validate`] and
    /// [`BlobHeader::check_problem`]); refuses version-1 bounds that differ from the
    /// problem's.
    pub fn upgrade(self) -> Result<BlobHeader, BlobError> {
        if self.bounds != bound_pattern_v1(&self.problem) {
            return Err(invalid("bounds differ from the problem's constants"));
        }
        let header = BlobHeader {
            problem: self.problem.to_record()?,
            state_dim: self.state_dim,
            control_dim: self.control_dim,
            network: self.network,
            activation: self.activation,
            solver: self.solver,
            bounds: bound_pattern(&self.problem)?,
            provenance: self.provenance,
            payload: self.payload,
        };
        header.validate()?;
        header.check_problem(&self.problem)?;
        Ok(header)
    }
}

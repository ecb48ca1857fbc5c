//! The benchmark problems of docs/problems.md, and [`ProblemModel`], the one type that
//! holds either (for tools that load a blob of either built-in problem).

mod bicycles;
mod quadrotor;

pub use bicycles::{
    Bicycles, Lane, PairSum, ALL_PAIRS_MAX_COUNT, BICYCLES_PER_CIRCLE, BICYCLE_CONTROL_DIM,
    BICYCLE_STATE_DIM, CELL_LIST_CAPACITY, CUTOFF_EXPONENT,
};
pub use quadrotor::{Quadrotor, QUADROTOR_CONTROL_DIM, QUADROTOR_STATE_DIM};

use serde::{Deserialize, Serialize};

use crate::problem::{DimensionError, Problem, TrainingProblem};
use crate::record::{FromRecord, ProblemRecord, RecordError, RecordedProblem};
use crate::scalar::Real;

/// Which benchmark problem, with all its constants.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub enum ProblemModel<S> {
    /// The quadrotor (n = 12, m = 4).
    Quadrotor(Quadrotor<S>),
    /// N bicycles (n = 4N, m = 2N).
    Bicycles(Bicycles<S>),
}

impl<S: Real> ProblemModel<S> {
    /// The same problem in another scalar type.
    pub fn cast<T: Real>(&self) -> ProblemModel<T> {
        match self {
            Self::Quadrotor(q) => ProblemModel::Quadrotor(q.cast()),
            Self::Bicycles(b) => ProblemModel::Bicycles(b.cast()),
        }
    }

    /// A short name: `"quadrotor"` or `"bicycles"` (the record's name).
    pub fn name(&self) -> &'static str {
        match self {
            Self::Quadrotor(_) => <Quadrotor<S> as RecordedProblem<S>>::NAME,
            Self::Bicycles(_) => <Bicycles<S> as RecordedProblem<S>>::NAME,
        }
    }

    /// The record id: 0 or 1.
    pub fn id(&self) -> u32 {
        match self {
            Self::Quadrotor(_) => <Quadrotor<S> as RecordedProblem<S>>::ID,
            Self::Bicycles(_) => <Bicycles<S> as RecordedProblem<S>>::ID,
        }
    }

    /// The problem's [`ProblemRecord`] ([`RecordedProblem::to_record`] of the model).
    pub fn to_record(&self) -> Result<ProblemRecord, RecordError> {
        match self {
            Self::Quadrotor(q) => q.to_record(),
            Self::Bicycles(b) => b.to_record(),
        }
    }

    /// The built-in problem a record describes, in `S`; [`RecordError::UnknownProblem`]
    /// (with the record's id and name) for a problem that is not built in.
    pub fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
        if record.id == <Quadrotor<S> as RecordedProblem<S>>::ID {
            <Quadrotor<S> as FromRecord<S>>::from_record(record).map(Self::Quadrotor)
        } else if record.id == <Bicycles<S> as RecordedProblem<S>>::ID {
            <Bicycles<S> as FromRecord<S>>::from_record(record).map(Self::Bicycles)
        } else {
            Err(RecordError::UnknownProblem {
                id: record.id,
                name: record.name,
            })
        }
    }
}

/// The built-in problems, for messages: `"quadrotor (id 0), bicycles (id 1)"`.
pub const BUILT_IN_PROBLEMS: &str = "quadrotor (id 0), bicycles (id 1)";

// Implemented per scalar type rather than for every `S: Real`: another crate could
// implement `RecordedProblem<ItsScalar>` for `ProblemModel<ItsScalar>`, which would
// overlap the blanket implementation of `FromRecord` for every `RecordedProblem`.
macro_rules! problem_model_from_record {
    ($($s:ty),*) => {$(
        /// Either built-in problem ([`ProblemModel::from_record`]).
        impl FromRecord<$s> for ProblemModel<$s> {
            fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
                ProblemModel::from_record(record)
            }
        }
    )*};
}
problem_model_from_record!(f32, f64);

/// Forwards a [`Problem`] method to the model inside a [`ProblemModel`].
macro_rules! dispatch {
    ($self:ident, $model:ident => $e:expr) => {
        match $self {
            ProblemModel::Quadrotor($model) => $e,
            ProblemModel::Bicycles($model) => $e,
        }
    };
}

impl<S: Real> Problem<S> for ProblemModel<S> {
    fn state_dim(&self) -> usize {
        dispatch!(self, m => m.state_dim())
    }
    fn control_dim(&self) -> usize {
        dispatch!(self, m => m.control_dim())
    }
    fn horizon(&self) -> S {
        dispatch!(self, m => m.horizon())
    }
    fn steps(&self) -> usize {
        dispatch!(self, m => Problem::<S>::steps(m))
    }
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.dynamics(t, z, u, out))
    }
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        dispatch!(self, m => m.running_cost(t, z, u))
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        dispatch!(self, m => m.terminal_cost(z))
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        dispatch!(self, m => m.control_bounds(j))
    }
    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.project(u))
    }
    fn hamiltonian_grad_u(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.hamiltonian_grad_u(t, z, p, u, out))
    }
    fn hamiltonian_cache_len(&self) -> usize {
        dispatch!(self, m => Problem::<S>::hamiltonian_cache_len(m))
    }
    fn prepare_hamiltonian(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        cache: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.prepare_hamiltonian(t, z, p, cache))
    }
    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.hamiltonian_grad_u_cached(cache, u, out))
    }
    fn hessian_is_diagonal(&self) -> bool {
        dispatch!(self, m => Problem::<S>::hessian_is_diagonal(m))
    }
    fn has_newton_candidate(&self) -> bool {
        dispatch!(self, m => Problem::<S>::has_newton_candidate(m))
    }
    fn value_blocks(&self) -> usize {
        dispatch!(self, m => Problem::<S>::value_blocks(m))
    }
    fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.block_offset(k, out))
    }
    fn newton_candidate(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        v: &mut [S],
    ) -> Result<bool, DimensionError> {
        dispatch!(self, m => m.newton_candidate(t, z, p, u, g, v))
    }
    fn hamiltonian_hess_uu_diag(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.hamiltonian_hess_uu_diag(t, z, p, u, out))
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.initial_mean(out))
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.initial_std(out))
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        dispatch!(self, m => m.target_error(z))
    }
}

impl<S: Real> TrainingProblem<S> for ProblemModel<S> {
    fn dynamics_vjp_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.dynamics_vjp_z(t, z, u, lambda, out))
    }
    fn dynamics_vjp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.dynamics_vjp_u(t, z, u, lambda, out))
    }
    fn dynamics_jvp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.dynamics_jvp_u(t, z, u, w, out))
    }
    fn running_cost_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.running_cost_grad_z(t, z, u, out))
    }
    fn running_cost_with_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<S, DimensionError> {
        dispatch!(self, m => m.running_cost_with_grad_z(t, z, u, out))
    }
    fn running_cost_grad_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.running_cost_grad_u(t, z, u, out))
    }
    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        dispatch!(self, m => m.terminal_cost_grad(z, out))
    }
    fn hamiltonian_grad_u_vjp_z(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.hamiltonian_grad_u_vjp_z(t, z, p, u, w, out))
    }
    fn hamiltonian_hess_uu(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        dispatch!(self, m => m.hamiltonian_hess_uu(t, z, p, u, out))
    }
}

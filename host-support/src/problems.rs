//! The problems the host tools serve: the two built-in models, and problem types that a
//! user's crate registers ([`register`]) before it runs the tools' entry point.
//!
//! A blob or a run file names its problem by a [`ProblemRecord`] (an id, a name, the
//! named constants). [`HostProblem`] is the one type every host tool loads a record
//! into: a built-in record becomes [`HostProblem::BuiltIn`] (controller-core's
//! [`ProblemModel`], dispatched without indirection, so the built-in problems compute
//! exactly what they did before this module existed), a registered one
//! [`HostProblem::Registered`] (the user's type behind an `Arc<dyn TrainingProblem>`),
//! and any other record is refused with [`RecordError::UnknownProblem`], naming the
//! record's problem and listing the ones this build knows ([`known_problems`]).
//!
//! A user's problem type is registered through [`ProblemType`]: the same problem in
//! f64 (the trainer, the plant of the simulator) and in f32 (the controller), plus
//! what the simulator needs to know of the plant ([`ProblemType::disturbance_channels`]).
//!
//! ```
//! use host_support::problems::{self, HostProblem};
//! use controller_core::{models::Quadrotor, record::RecordedProblem, Problem};
//!
//! let record = Quadrotor::<f64>::default().to_record().unwrap();
//! let problem = HostProblem::<f64>::from_record(&record).unwrap();
//! assert_eq!(problem.state_dim(), 12);
//! assert_eq!(problem.name(), "quadrotor");
//! assert!(problems::known_problems().starts_with("quadrotor (id 0), bicycles (id 1)"));
//! ```

use std::fmt;
use std::sync::{Arc, RwLock};

use controller_core::blob::{BlobError, ToRecord};
use controller_core::models::{ProblemModel, BUILT_IN_PROBLEMS};
use controller_core::problem::{DimensionError, Problem, TrainingProblem};
use controller_core::record::{
    ConstantSpec, FromRecord, Name, ProblemRecord, RecordError, RecordedProblem, USER_ID_START,
};
use controller_core::Real;

/// What a state coordinate's constant disturbance is, in the simulator's `disturbance`
/// scenario: `--accel` acts on [`Linear`](Self::Linear) channels, `--torque` on
/// [`Angular`](Self::Angular) ones.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum DisturbanceKind {
    /// A linear acceleration (a velocity's derivative).
    Linear,
    /// An angular acceleration or heading-rate disturbance.
    Angular,
}

/// A state coordinate on which the simulator's `disturbance` scenario acts.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DisturbanceChannel {
    /// The state coordinate (0-based, `< n`).
    pub state: usize,
    /// Which of the scenario's two magnitudes it takes.
    pub kind: DisturbanceKind,
}

/// A problem type of a user's crate, as the host tools need it: the same problem in
/// both scalars, identified by its record ([`RecordedProblem`] of [`F64`](Self::F64)).
///
/// Implement it on a marker type and pass that to [`register`] (or to the tools' entry
/// point, which registers it):
///
/// ```text
/// pub struct PendulumType;
/// impl host_support::problems::ProblemType for PendulumType {
///     type F64 = PendulumProblem<f64>;
///     type F32 = PendulumProblem<f32>;
/// }
/// ```
pub trait ProblemType: 'static {
    /// The problem in f64: training, the optimum, the simulator's plant.
    type F64: RecordedProblem<f64> + TrainingProblem<f64> + Send + Sync + 'static;
    /// The problem in f32: the controller a blob loads into. (The controller needs only
    /// [`Problem`]; the bound is [`TrainingProblem`] because [`HostProblem`] is one type
    /// over both scalars. [`controller_core::autodiff::Autodiff`] gives both.)
    type F32: RecordedProblem<f32> + TrainingProblem<f32> + Send + Sync + 'static;

    /// The state coordinates on which the simulator's `disturbance` scenario acts, for
    /// this instance of the problem. The default, none, makes that scenario refuse the
    /// problem with a message that says so.
    fn disturbance_channels(problem: &Self::F64) -> Vec<DisturbanceChannel> {
        let _ = problem;
        Vec::new()
    }
}

/// A registered problem in scalar `S`, its type erased (with its training derivatives:
/// a [`HostProblem`] serves the trainer as well as the controller and the plant).
pub type SharedProblem<S> = Arc<dyn TrainingProblem<S> + Send + Sync>;

/// What builds a registered problem from its record, in scalar `S`.
type Builder<S> = fn(&ProblemRecord) -> Result<SharedProblem<S>, RecordError>;

/// One registered problem type, with its type erased: what [`HostProblem`] builds from.
#[derive(Clone, Copy)]
pub struct ProblemEntry {
    /// The record id ([`RecordedProblem::ID`]).
    pub id: u32,
    /// The record name ([`RecordedProblem::NAME`]).
    pub name: &'static str,
    /// The constants, with their meanings, defaults and domains.
    pub constants: &'static [ConstantSpec],
    build_f64: Builder<f64>,
    build_f32: Builder<f32>,
    channels: fn(&ProblemRecord) -> Vec<DisturbanceChannel>,
}

impl fmt::Debug for ProblemEntry {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ProblemEntry")
            .field("id", &self.id)
            .field("name", &self.name)
            .field("constants", &self.constants.len())
            .finish_non_exhaustive()
    }
}

impl ProblemEntry {
    /// The entry of a problem type.
    pub fn of<T: ProblemType>() -> Self {
        fn f64_of<T: ProblemType>(r: &ProblemRecord) -> Result<SharedProblem<f64>, RecordError> {
            Ok(Arc::new(<T::F64 as FromRecord<f64>>::from_record(r)?))
        }
        fn f32_of<T: ProblemType>(r: &ProblemRecord) -> Result<SharedProblem<f32>, RecordError> {
            Ok(Arc::new(<T::F32 as FromRecord<f32>>::from_record(r)?))
        }
        fn channels_of<T: ProblemType>(r: &ProblemRecord) -> Vec<DisturbanceChannel> {
            <T::F64 as FromRecord<f64>>::from_record(r)
                .map(|p| T::disturbance_channels(&p))
                .unwrap_or_default()
        }
        Self {
            id: <T::F64 as RecordedProblem<f64>>::ID,
            name: <T::F64 as RecordedProblem<f64>>::NAME,
            constants: <T::F64 as RecordedProblem<f64>>::CONSTANTS,
            build_f64: f64_of::<T>,
            build_f32: f32_of::<T>,
            channels: channels_of::<T>,
        }
    }

    /// The record of the problem with every constant at its default, but those whose
    /// default is the value their absence stands for ([`ConstantSpec::absent`]): a record
    /// leaves them out, as [`RecordedProblem::to_record`] does, so that a run with the
    /// defaults writes the bytes it wrote before such a constant was added.
    pub fn default_record(&self) -> Result<ProblemRecord, RecordError> {
        let mut record = ProblemRecord {
            id: self.id,
            name: Name::new(self.name).map_err(|_| RecordError::InvalidSpec)?,
            constants: Default::default(),
        };
        for spec in self.constants {
            let name = Name::new(spec.name).map_err(|_| RecordError::InvalidSpec)?;
            record
                .constants
                .push(name, spec.default)
                .map_err(|_| RecordError::InvalidSpec)?;
        }
        record.omit_absent(self.constants);
        Ok(record)
    }
}

/// Why a problem type cannot be registered.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum RegisterError {
    /// Its id is one of this workspace's (below [`USER_ID_START`]).
    #[error("problem {name} has id {id}, but ids below {USER_ID_START} are this workspace's; choose an id ≥ {USER_ID_START}")]
    ReservedId {
        /// The id.
        id: u32,
        /// The problem's name.
        name: &'static str,
    },
    /// Another registered problem has the same id or name.
    #[error("problem {name} (id {id}) clashes with the registered problem {other} (id {other_id}); ids and names must be unique")]
    Clash {
        /// The id.
        id: u32,
        /// The name.
        name: &'static str,
        /// The registered problem's name.
        other: &'static str,
        /// The registered problem's id.
        other_id: u32,
    },
    /// Its name is not a valid record name.
    #[error("problem name {0:?} is not a valid record name (1 to 32 ASCII letters, digits, '_', '-' or '.')")]
    InvalidName(&'static str),
}

static REGISTRY: RwLock<Vec<ProblemEntry>> = RwLock::new(Vec::new());

fn entries() -> Vec<ProblemEntry> {
    // A poisoned lock still holds a valid list (entries are only ever pushed whole).
    match REGISTRY.read() {
        Ok(list) => list.clone(),
        Err(poisoned) => poisoned.into_inner().clone(),
    }
}

/// Registers a problem type for this process: from now on every host tool loads its
/// records. Registering the same type twice is a no-op.
///
/// # Errors
/// An id below [`USER_ID_START`], an id or a name that another registered problem
/// has, or an invalid name.
pub fn register<T: ProblemType>() -> Result<(), RegisterError> {
    let entry = ProblemEntry::of::<T>();
    if entry.id < USER_ID_START {
        return Err(RegisterError::ReservedId {
            id: entry.id,
            name: entry.name,
        });
    }
    if Name::new(entry.name).is_err() {
        return Err(RegisterError::InvalidName(entry.name));
    }
    let mut list = match REGISTRY.write() {
        Ok(list) => list,
        Err(poisoned) => poisoned.into_inner(),
    };
    if let Some(other) = list
        .iter()
        .find(|e| e.id == entry.id || e.name == entry.name)
    {
        if other.id == entry.id && other.name == entry.name {
            return Ok(());
        }
        return Err(RegisterError::Clash {
            id: entry.id,
            name: entry.name,
            other: other.name,
            other_id: other.id,
        });
    }
    list.push(entry);
    Ok(())
}

/// The registered problem types, in registration order.
pub fn registered() -> Vec<ProblemEntry> {
    entries()
}

/// The registered problem called `name`.
pub fn find(name: &str) -> Option<ProblemEntry> {
    entries().into_iter().find(|e| e.name == name)
}

/// The registered problem with record id `id`.
pub fn find_id(id: u32) -> Option<ProblemEntry> {
    entries().into_iter().find(|e| e.id == id)
}

/// Every problem this process knows, for messages:
/// `"quadrotor (id 0), bicycles (id 1), pendulum (id 1024)"`.
pub fn known_problems() -> String {
    let mut s = BUILT_IN_PROBLEMS.to_owned();
    for e in entries() {
        s.push_str(&format!(", {} (id {})", e.name, e.id));
    }
    s
}

/// A registered problem in scalar `S`: its record and the user's type behind a shared
/// pointer.
#[derive(Clone)]
pub struct Registered<S: Real> {
    // Shared: a record holds up to 48 named constants (2.4 KB).
    record: Arc<ProblemRecord>,
    entry: ProblemEntry,
    model: SharedProblem<S>,
}

impl<S: Real> Registered<S> {
    /// The record it was built from.
    pub fn record(&self) -> &ProblemRecord {
        &self.record
    }
    /// Its registry entry.
    pub fn entry(&self) -> &ProblemEntry {
        &self.entry
    }
}

impl<S: Real> fmt::Debug for Registered<S> {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("Registered")
            .field("record", &self.record)
            .finish_non_exhaustive()
    }
}

impl<S: Real> PartialEq for Registered<S> {
    fn eq(&self, other: &Self) -> bool {
        self.record == other.record
    }
}

/// The scalars a [`HostProblem`] is built in (the registry keeps a builder for each).
pub trait HostScalar: Real {
    /// The registered problem of `record` in this scalar.
    fn build(entry: &ProblemEntry, record: &ProblemRecord)
        -> Result<Registered<Self>, RecordError>;
}

impl HostScalar for f64 {
    fn build(entry: &ProblemEntry, record: &ProblemRecord) -> Result<Registered<f64>, RecordError> {
        Ok(Registered {
            record: Arc::new(record.clone()),
            entry: *entry,
            model: (entry.build_f64)(record)?,
        })
    }
}

impl HostScalar for f32 {
    fn build(entry: &ProblemEntry, record: &ProblemRecord) -> Result<Registered<f32>, RecordError> {
        Ok(Registered {
            record: Arc::new(record.clone()),
            entry: *entry,
            model: (entry.build_f32)(record)?,
        })
    }
}

/// A problem of a host tool: a built-in model or a registered one.
#[derive(Clone, Debug, PartialEq)]
pub enum HostProblem<S: Real> {
    /// The quadrotor or the bicycles.
    BuiltIn(ProblemModel<S>),
    /// A problem type that the running program registered.
    Registered(Registered<S>),
}

impl<S: Real> From<ProblemModel<S>> for HostProblem<S> {
    fn from(model: ProblemModel<S>) -> Self {
        Self::BuiltIn(model)
    }
}

impl<S: HostScalar> HostProblem<S> {
    /// The problem a record describes: a built-in one, or a registered one; any other is
    /// [`RecordError::UnknownProblem`] (see [`known_problems`] for the message).
    pub fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
        match ProblemModel::<S>::from_record(record) {
            Err(RecordError::UnknownProblem { id, name }) => match find_id(id) {
                Some(entry) => S::build(&entry, record).map(Self::Registered),
                None => Err(RecordError::UnknownProblem { id, name }),
            },
            built_in => built_in.map(Self::BuiltIn),
        }
    }

    /// The same problem in another scalar (through its record for a registered one).
    pub fn cast<T: HostScalar>(&self) -> Result<HostProblem<T>, RecordError> {
        match self {
            Self::BuiltIn(m) => Ok(HostProblem::BuiltIn(m.cast())),
            Self::Registered(r) => T::build(&r.entry, &r.record).map(HostProblem::Registered),
        }
    }
}

impl<S: Real> HostProblem<S> {
    /// The built-in model, if it is one.
    pub fn built_in(&self) -> Option<&ProblemModel<S>> {
        match self {
            Self::BuiltIn(m) => Some(m),
            Self::Registered(_) => None,
        }
    }

    /// The problem's record name.
    pub fn name(&self) -> &str {
        match self {
            Self::BuiltIn(m) => m.name(),
            Self::Registered(r) => r.entry.name,
        }
    }

    /// The problem's record id.
    pub fn id(&self) -> u32 {
        match self {
            Self::BuiltIn(m) => m.id(),
            Self::Registered(r) => r.entry.id,
        }
    }

    /// The problem's constants table (name, meaning, default, domain).
    pub fn constant_specs(&self) -> &'static [ConstantSpec] {
        match self {
            Self::BuiltIn(ProblemModel::Quadrotor(_)) => {
                <controller_core::Quadrotor<f64> as RecordedProblem<f64>>::CONSTANTS
            }
            Self::BuiltIn(ProblemModel::Bicycles(_)) => {
                <controller_core::Bicycles<f64> as RecordedProblem<f64>>::CONSTANTS
            }
            Self::Registered(r) => r.entry.constants,
        }
    }

    /// The problem's record.
    pub fn record(&self) -> Result<ProblemRecord, RecordError> {
        match self {
            Self::BuiltIn(m) => m.to_record(),
            Self::Registered(r) => Ok(ProblemRecord::clone(&r.record)),
        }
    }

    /// The state coordinates of the simulator's `disturbance` scenario: the quadrotor's
    /// vx, vy (linear) and its three angular rates; each bicycle's speed (linear) and
    /// heading (angular); a registered problem's
    /// [`ProblemType::disturbance_channels`].
    pub fn disturbance_channels(&self) -> Vec<DisturbanceChannel> {
        let ch = |state, kind| DisturbanceChannel { state, kind };
        match self {
            Self::BuiltIn(ProblemModel::Quadrotor(_)) => vec![
                ch(6, DisturbanceKind::Linear),
                ch(7, DisturbanceKind::Linear),
                ch(9, DisturbanceKind::Angular),
                ch(10, DisturbanceKind::Angular),
                ch(11, DisturbanceKind::Angular),
            ],
            Self::BuiltIn(ProblemModel::Bicycles(b)) => (0..b.count)
                .flat_map(|i| {
                    [
                        ch(4 * i + 2, DisturbanceKind::Angular),
                        ch(4 * i + 3, DisturbanceKind::Linear),
                    ]
                })
                .collect(),
            Self::Registered(r) => (r.entry.channels)(&r.record),
        }
    }
}

macro_rules! host_problem_from_record {
    ($($s:ty),*) => {$(
        /// A built-in or registered problem ([`HostProblem::from_record`]).
        impl FromRecord<$s> for HostProblem<$s> {
            fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
                HostProblem::from_record(record)
            }
        }
    )*};
}
host_problem_from_record!(f32, f64);

impl ToRecord for HostProblem<f64> {
    fn record(&self) -> Result<ProblemRecord, BlobError> {
        Ok(HostProblem::record(self)?)
    }
}

/// Forwards a [`Problem`] or [`TrainingProblem`] method to the model inside a
/// [`HostProblem`].
macro_rules! dispatch {
    ($self:ident, $model:ident => $e:expr) => {
        match $self {
            HostProblem::BuiltIn($model) => $e,
            HostProblem::Registered(r) => {
                let $model = &*r.model;
                $e
            }
        }
    };
}

impl<S: Real> Problem<S> for HostProblem<S> {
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
        dispatch!(self, m => m.steps())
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
        dispatch!(self, m => m.hamiltonian_cache_len())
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
        dispatch!(self, m => m.hessian_is_diagonal())
    }
    fn has_newton_candidate(&self) -> bool {
        dispatch!(self, m => m.has_newton_candidate())
    }
    fn value_blocks(&self) -> usize {
        dispatch!(self, m => m.value_blocks())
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

impl<S: Real> TrainingProblem<S> for HostProblem<S> {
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

#[cfg(test)]
mod tests {
    use super::*;
    use controller_core::autodiff::{scratch_len, Autodiff, GenericModel, PrimalProblem};
    use controller_core::limits;
    use controller_core::models::{Bicycles, Quadrotor};
    use controller_core::record::{ConstantValues, RecordFault};

    /// ż = a·u on [0, 1], |u| ≤ 1, L = ½(u² + z²), G = z²: the smallest problem a user
    /// could register (id 4000, one constant).
    #[derive(Clone, Copy, Debug, PartialEq)]
    struct Integrator<S> {
        gain: S,
    }

    impl<S: Real> PrimalProblem<S> for Integrator<S> {
        fn state_dim(&self) -> usize {
            1
        }
        fn control_dim(&self) -> usize {
            1
        }
        fn horizon(&self) -> S {
            S::ONE
        }
        fn steps(&self) -> usize {
            10
        }
        fn dynamics(&self, _: S, _: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
            out[0] = self.gain * u[0];
            Ok(())
        }
        fn running_cost(&self, _: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
            Ok(S::HALF * (u[0] * u[0] + z[0] * z[0]))
        }
        fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
            Ok(z[0] * z[0])
        }
        fn control_bounds(&self, j: usize) -> Option<(S, S)> {
            (j == 0).then_some((-S::ONE, S::ONE))
        }
        fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
            out[0] = S::ONE;
            Ok(())
        }
        fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
            out[0] = S::ZERO;
            Ok(())
        }
        fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
            Ok(z[0].abs())
        }
    }

    impl<S: Real> GenericModel for Integrator<S> {
        type Scalar = S;
        type Over<T: Real> = Integrator<T>;
        fn cast_to<T: Real>(&self) -> Integrator<T> {
            Integrator {
                gain: T::from_f64(self.gain.to_f64()),
            }
        }
    }

    impl<S: Real> RecordedProblem<S> for Integrator<S> {
        const ID: u32 = 4000;
        const NAME: &'static str = "integrator";
        const CONSTANTS: &'static [ConstantSpec] = &[ConstantSpec::real(
            "gain",
            "actuator gain a",
            2.0,
            limits::POSITIVE_CONSTANT,
        )];
        fn constant(&self, name: &str) -> Option<f64> {
            (name == "gain").then(|| self.gain.to_f64())
        }
        fn from_constants(c: &ConstantValues<'_>) -> Result<Self, RecordError> {
            Ok(Self {
                gain: c.real("gain")?,
            })
        }
    }

    type IntegratorProblem<S> = Autodiff<Integrator<S>, { scratch_len(1, 1) }, 1>;

    struct IntegratorType;
    impl ProblemType for IntegratorType {
        type F64 = IntegratorProblem<f64>;
        type F32 = IntegratorProblem<f32>;
        fn disturbance_channels(_: &Self::F64) -> Vec<DisturbanceChannel> {
            vec![DisturbanceChannel {
                state: 0,
                kind: DisturbanceKind::Linear,
            }]
        }
    }

    /// Same id as the integrator, another name.
    struct Impostor;
    impl ProblemType for Impostor {
        type F64 = Quadrotor<f64>;
        type F32 = Quadrotor<f32>;
    }

    #[test]
    fn a_registered_problem_loads_from_its_record_in_both_scalars() {
        register::<IntegratorType>().unwrap();
        // Twice is a no-op.
        register::<IntegratorType>().unwrap();
        let entry = find("integrator").unwrap();
        assert_eq!(find_id(4000).unwrap().name, "integrator");
        let mut record = entry.default_record().unwrap();
        assert_eq!(record.get("gain"), Some(2.0));
        record.constants.set("gain", 3.0);
        let p = HostProblem::<f64>::from_record(&record).unwrap();
        assert_eq!((p.name(), p.id()), ("integrator", 4000));
        let mut f = [0.0];
        p.dynamics(0.0, &[0.5], &[0.25], &mut f).unwrap();
        assert_eq!(f, [0.75], "the record's gain, not the default");
        assert_eq!(p.record().unwrap(), record);
        let q: HostProblem<f32> = p.cast().unwrap();
        let mut g = [0.0f32];
        q.dynamics(0.0, &[0.5], &[0.25], &mut g).unwrap();
        assert_eq!(g, [0.75]);
        assert_eq!(p.disturbance_channels().len(), 1);
        assert!(known_problems().contains("integrator (id 4000)"));
        // Its constants are checked like a built-in problem's.
        record.constants.set("gain", -1.0);
        assert!(matches!(
            HostProblem::<f64>::from_record(&record),
            Err(RecordError::Constant(c)) if c.fault == RecordFault::Domain(&limits::POSITIVE_CONSTANT)
        ));
    }

    #[test]
    fn reserved_ids_and_clashes_are_refused() {
        assert!(matches!(
            register::<Impostor>(),
            Err(RegisterError::ReservedId { id: 0, .. })
        ));
        register::<IntegratorType>().unwrap();
        assert!(
            find("quadrotor").is_none(),
            "built-ins are not registry entries"
        );
    }

    #[test]
    fn an_unknown_record_names_its_problem() {
        let mut record = Quadrotor::<f64>::default().to_record().unwrap();
        record.id = 777_777;
        record.name = Name::new("unicycle").unwrap();
        assert_eq!(
            HostProblem::<f64>::from_record(&record),
            Err(RecordError::UnknownProblem {
                id: 777_777,
                name: Name::new("unicycle").unwrap()
            })
        );
    }

    #[test]
    fn built_in_problems_are_the_controller_core_models() {
        let q = Quadrotor::<f64>::default();
        let p = HostProblem::<f64>::from_record(&q.to_record().unwrap()).unwrap();
        assert_eq!(p, HostProblem::BuiltIn(ProblemModel::Quadrotor(q)));
        let channels: Vec<usize> = p.disturbance_channels().iter().map(|c| c.state).collect();
        assert_eq!(channels, [6, 7, 9, 10, 11]);
        let b = HostProblem::<f64>::BuiltIn(ProblemModel::Bicycles(Bicycles::new(2)));
        let linear: Vec<usize> = b
            .disturbance_channels()
            .iter()
            .filter(|c| c.kind == DisturbanceKind::Linear)
            .map(|c| c.state)
            .collect();
        assert_eq!(linear, [3, 7], "each bicycle's speed");
    }
}

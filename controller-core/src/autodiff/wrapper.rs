//! [`Autodiff`]: a whole [`Problem`] and [`TrainingProblem`] from a [`GenericModel`]'s
//! primal methods.

use super::derivatives::{self, AutodiffScratch};
use super::dual::{Dual, HyperDual};
use super::dual_n::DualN;
use super::lanes::{self, HyperDualN, LaneScratch};
use super::primal::{GenericModel, PrimalProblem};
use crate::problem::{DimensionError, Problem, TrainingProblem};
use crate::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use crate::scalar::Real;

/// A model with every derivative of [`Problem`] and [`TrainingProblem`] from
/// forward-mode AD: the trainer, the controller and the simulator take it as they take
/// a hand-differentiated model.
///
/// It holds the model over `S` (for the primal methods) and its casts over the dual
/// types (built once, in [`Autodiff::new`]). Each derivative method calls the function
/// of the same name in [`crate::autodiff::lanes`] (vector mode: `K` seeds per model
/// pass over [`DualN`]`<S, K>` or [`HyperDualN`]`<S, K>`), except
/// [`TrainingProblem::dynamics_jvp_u`] (one direction: one pass over [`Dual<S>`]) and,
/// for a model that does not claim a diagonal Hessian,
/// [`Problem::hamiltonian_hess_uu_diag`]
/// (m passes over [`HyperDual<S>`]). A model that claims one
/// ([`PrimalProblem::hessian_is_diagonal`], which the trainer already relies on) gets
/// its diagonal as the row sums `H 1`
/// ([`lanes::hamiltonian_hess_uu_row_sums`](super::lanes::hamiltonian_hess_uu_row_sums)):
/// ⌈m / K⌉ passes instead of m.
///
/// Scratch: a buffer on the stack of `L` entries over the pass's dual type (for f64,
/// (K + 2)·8 bytes an entry over `DualN<f64, K>`, 2(K + 1)·8 + 8 over
/// `HyperDualN<f64, K>`, 16 over `Dual<f64>`, 32 over `HyperDual<f64>`): `L` must be at
/// least [`scratch_len`](super::scratch_len)`(n, m)`, else the method returns a
/// [`DimensionError`] (`what` = `"scratch"` or `"second-order scratch"`, `expected` the
/// length needed, `found` = `L`). No allocation, so it works on the target as on the
/// host. `K` ([`DEFAULT_LANES`] unless given) trades passes for width: a pass costs
/// about the model's values once plus `K` tangents for every operation that depends
/// on a seeded input; `K = m` makes ∇_u𝓗 one pass (the module docs, "Cost").
///
/// There is no ∇_u𝓗 cache ([`Problem::hamiltonian_cache_len`] is 0): the fixed-point
/// loop calls [`Problem::hamiltonian_grad_u`], ⌈m / K⌉ passes, per iteration.
/// [`Problem::hessian_is_diagonal`] is the model's own claim;
/// [`TrainingProblem::hamiltonian_hess_uu`] computes every entry regardless.
///
/// ```
/// use controller_core::autodiff::{scratch_len, Autodiff};
/// use controller_core::{Quadrotor, TrainingProblem};
///
/// let q = Quadrotor::<f64>::default();
/// let ad = Autodiff::<_, { scratch_len(12, 4) }>::new(q);
/// let (z, u, lambda) = ([0.1; 12], [0.2; 4], [0.3; 12]);
/// let (mut by_ad, mut by_hand) = ([0.0; 12], [0.0; 12]);
/// ad.dynamics_vjp_z(0.0, &z, &u, &lambda, &mut by_ad).unwrap();
/// q.dynamics_vjp_z(0.0, &z, &u, &lambda, &mut by_hand).unwrap();
/// for (a, b) in by_ad.iter().zip(&by_hand) {
///     assert!((a - b).abs() <= 1e-14);
/// }
/// ```
pub struct Autodiff<G: GenericModel, const L: usize, const K: usize = DEFAULT_LANES> {
    model: G,
    first: G::Over<Dual<G::Scalar>>,
    second: G::Over<HyperDual<G::Scalar>>,
    lanes: G::Over<DualN<G::Scalar, K>>,
    second_lanes: G::Over<HyperDualN<G::Scalar, K>>,
}

/// The lanes `K` of [`Autodiff`] when none is given: 8 seeds per model pass.
pub const DEFAULT_LANES: usize = 8;

impl<G: GenericModel, const L: usize, const K: usize> Autodiff<G, L, K> {
    /// Wraps `model`, casting it to the dual types.
    pub fn new(model: G) -> Self {
        Self {
            first: model.cast_to(),
            second: model.cast_to(),
            lanes: model.cast_to(),
            second_lanes: model.cast_to(),
            model,
        }
    }

    /// The model over `S`.
    pub fn model(&self) -> &G {
        &self.model
    }

    /// The model over `Dual<S>`.
    pub fn first_order(&self) -> &G::Over<Dual<G::Scalar>> {
        &self.first
    }

    /// The model over `HyperDual<S>`.
    pub fn second_order(&self) -> &G::Over<HyperDual<G::Scalar>> {
        &self.second
    }
}

impl<G, const L: usize, const K: usize> Clone for Autodiff<G, L, K>
where
    G: GenericModel + Clone,
    G::Over<Dual<G::Scalar>>: Clone,
    G::Over<HyperDual<G::Scalar>>: Clone,
    G::Over<DualN<G::Scalar, K>>: Clone,
    G::Over<HyperDualN<G::Scalar, K>>: Clone,
{
    fn clone(&self) -> Self {
        Self {
            model: self.model.clone(),
            first: self.first.clone(),
            second: self.second.clone(),
            lanes: self.lanes.clone(),
            second_lanes: self.second_lanes.clone(),
        }
    }
}

impl<G, const L: usize, const K: usize> core::fmt::Debug for Autodiff<G, L, K>
where
    G: GenericModel + core::fmt::Debug,
{
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Autodiff")
            .field("model", &self.model)
            .field("scratch", &L)
            .field("lanes", &K)
            .finish_non_exhaustive()
    }
}

/// Runs `$call` with a first-order scratch of `L` entries on the stack.
macro_rules! with_first {
    (|$s:ident| $call:expr) => {{
        let mut buf = [<Dual<S> as Real>::ZERO; L];
        let $s = &mut AutodiffScratch::first_order(&mut buf);
        $call
    }};
}

/// Runs `$call` with a second-order scratch of `L` entries on the stack.
macro_rules! with_second {
    (|$s:ident| $call:expr) => {{
        let mut buf = [<HyperDual<S> as Real>::ZERO; L];
        let $s = &mut AutodiffScratch::second_order(&mut buf);
        $call
    }};
}

/// Runs `$call` with a first-order lane scratch of `L` entries on the stack.
macro_rules! with_lanes {
    (|$s:ident| $call:expr) => {{
        let mut buf = [<DualN<S, K> as Real>::ZERO; L];
        let $s = &mut LaneScratch::first_order(&mut buf);
        $call
    }};
}

/// Runs `$call` with a second-order lane scratch of `L` entries on the stack.
macro_rules! with_second_lanes {
    (|$s:ident| $call:expr) => {{
        let mut buf = [<HyperDualN<S, K> as Real>::ZERO; L];
        let $s = &mut LaneScratch::second_order(&mut buf);
        $call
    }};
}

impl<S, G, const L: usize, const K: usize> Problem<S> for Autodiff<G, L, K>
where
    S: Real,
    G: GenericModel<Scalar = S> + PrimalProblem<S>,
{
    fn state_dim(&self) -> usize {
        PrimalProblem::state_dim(&self.model)
    }
    fn control_dim(&self) -> usize {
        PrimalProblem::control_dim(&self.model)
    }
    fn horizon(&self) -> S {
        PrimalProblem::horizon(&self.model)
    }
    fn steps(&self) -> usize {
        PrimalProblem::steps(&self.model)
    }
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        PrimalProblem::dynamics(&self.model, t, z, u, out)
    }
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        PrimalProblem::running_cost(&self.model, t, z, u)
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        PrimalProblem::terminal_cost(&self.model, z)
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        PrimalProblem::control_bounds(&self.model, j)
    }
    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        PrimalProblem::project(&self.model, u)
    }
    fn hamiltonian_grad_u(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::hamiltonian_grad_u(&self.lanes, t, z, p, u, out, s))
    }
    fn hessian_is_diagonal(&self) -> bool {
        PrimalProblem::hessian_is_diagonal(&self.model)
    }
    fn hamiltonian_hess_uu_diag(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        if PrimalProblem::hessian_is_diagonal(&self.model) {
            with_second_lanes!(|s| lanes::hamiltonian_hess_uu_row_sums(
                &self.second_lanes,
                t,
                z,
                p,
                u,
                out,
                s
            ))
        } else {
            with_second!(|s| derivatives::hamiltonian_hess_uu_diag(
                &self.second,
                t,
                z,
                p,
                u,
                out,
                s
            ))
        }
    }
    fn value_blocks(&self) -> usize {
        PrimalProblem::value_blocks(&self.model)
    }
    fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
        PrimalProblem::block_offset(&self.model, k, out)
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        PrimalProblem::initial_mean(&self.model, out)
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        PrimalProblem::initial_std(&self.model, out)
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        PrimalProblem::target_error(&self.model, z)
    }
}

impl<S, G, const L: usize, const K: usize> TrainingProblem<S> for Autodiff<G, L, K>
where
    S: Real,
    G: GenericModel<Scalar = S> + PrimalProblem<S>,
{
    fn dynamics_vjp_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::dynamics_vjp_z(&self.lanes, t, z, u, lambda, out, s))
    }
    fn dynamics_vjp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::dynamics_vjp_u(&self.lanes, t, z, u, lambda, out, s))
    }
    fn dynamics_jvp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_first!(|s| derivatives::dynamics_jvp_u(&self.first, t, z, u, w, out, s))
    }
    fn running_cost_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::running_cost_grad_z(&self.lanes, t, z, u, out, s))
    }
    fn running_cost_with_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<S, DimensionError> {
        with_lanes!(|s| lanes::running_cost_with_grad_z(&self.lanes, t, z, u, out, s))
    }
    fn running_cost_grad_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::running_cost_grad_u(&self.lanes, t, z, u, out, s))
    }
    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        with_lanes!(|s| lanes::terminal_cost_grad(&self.lanes, z, out, s))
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
        with_second_lanes!(|s| lanes::hamiltonian_grad_u_vjp_z(
            &self.second_lanes,
            t,
            z,
            p,
            u,
            w,
            out,
            s
        ))
    }
    fn hamiltonian_hess_uu(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        with_second_lanes!(|s| lanes::hamiltonian_hess_uu(&self.second_lanes, t, z, p, u, out, s))
    }
}

/// The record of the wrapped model: an [`Autodiff`] problem is written into a blob and
/// read back from one as its model is (same id, name and constants), so a model that
/// brings only its primal methods and its [`RecordedProblem`] gets a controller, a
/// blob and the trainer's derivatives.
impl<S, G, const L: usize, const K: usize> RecordedProblem<S> for Autodiff<G, L, K>
where
    S: Real,
    G: GenericModel<Scalar = S> + RecordedProblem<S>,
{
    const ID: u32 = G::ID;
    const NAME: &'static str = G::NAME;
    const CONSTANTS: &'static [ConstantSpec] = G::CONSTANTS;

    fn constant(&self, name: &str) -> Option<f64> {
        self.model.constant(name)
    }

    fn from_constants(constants: &ConstantValues<'_>) -> Result<Self, RecordError> {
        G::from_constants(constants).map(Self::new)
    }
}

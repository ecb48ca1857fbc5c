//! [`TrainingProblem`]: the derivatives that training needs, beyond what the deployed
//! controller and the plant need ([`Problem`]).
//!
//! # Why two traits
//!
//! A controller on a microcontroller solves `u = argmax_{u ∈ U} 𝓗(t, z, ∇_zφ, u)` by a
//! projected fixed-point iteration, and a plant steps `ż = f(t, z, u)`. Between them
//! they need the dimensions, the bounds and the projection, ∇_u𝓗 (with its optional
//! cache) and the diagonal of ∇²_uu𝓗 (the Newton step), f, L and G, the initial-state
//! distribution and the target error: that is [`Problem`], and nothing in the
//! controller ([`crate::Controller`], [`crate::controller::RuntimeController`],
//! [`crate::fixed_point()`], the blob's readers) asks for more. A firmware image, or a
//! plant written by hand, implements [`Problem`] alone.
//!
//! The trainer's discrete adjoint (docs/method.md, "The method, discretized")
//! differentiates the whole rollout: it needs the vector-Jacobian products of f, the
//! gradients of L and G, and the second-order terms of 𝓗 (the z-derivative of ∇_u𝓗,
//! and the whole Hessian ∇²_uu𝓗 for the implicit gradient and the dense Newton
//! direction). Those are this trait's methods; the trainer's engine, the open-loop
//! solver and the derivative checker (`controller_core::check`, feature `check`)
//! require it.
//!
//! # Where the derivatives come from
//!
//! [`crate::autodiff::Autodiff`] implements both traits from a primal model
//! ([`crate::autodiff::PrimalProblem`]: f, L, G and the bounds, written once, generic
//! over the scalar) by forward-mode automatic differentiation. Hand-written
//! derivatives are overrides where speed matters: the built-in models
//! ([`crate::Quadrotor`], [`crate::Bicycles`]) implement this trait by hand, and their
//! derivatives equal the automatic ones to 1e-12 (`tests/autodiff.rs`). The
//! hand-written ones are checked against central finite differences of the primal
//! methods by one generic test (`tests/derivatives.rs`, through
//! `controller_core::check`), which a user's crate can run on its own problem.
//!
//! Notation as in [`Problem`]: `n = state_dim()`, `m = control_dim()`; arguments named
//! `z`, `lambda` and `p` have length `n`, `u` and `w` length `m`; output slices are
//! overwritten, not accumulated into; a slice of the wrong length gives
//! [`DimensionError`], never a panic.

use super::{DimensionError, Problem};
use crate::scalar::Real;

/// The derivatives of an optimal control problem that training needs (the module docs:
/// why they are apart from [`Problem`]).
pub trait TrainingProblem<S: Real>: Problem<S> {
    /// `(∂_z f)ᵀ λ` into `out` (length n).
    fn dynamics_vjp_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `(∂_u f)ᵀ λ` into `out` (length m).
    fn dynamics_vjp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `(∂_u f) w` into `out` (length n).
    fn dynamics_jvp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `∇_z L` into `out` (length n).
    fn running_cost_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `L(t, z, u)`, with `∇_z L` written into `out` (length n): one evaluation for
    /// the adjoint pass, which needs both. The result is bit for bit that of
    /// [`Problem::running_cost`] and [`TrainingProblem::running_cost_grad_z`]; a model
    /// whose two share work (the bicycles' interaction kernel) overrides this default.
    fn running_cost_with_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<S, DimensionError> {
        self.running_cost_grad_z(t, z, u, out)?;
        self.running_cost(t, z, u)
    }
    /// `∇_u L` into `out` (length m).
    fn running_cost_grad_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `∇G` into `out` (length n).
    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError>;
    /// `(∂_z g)ᵀ w` into `out` (length n), g = ∇_u𝓗 at (t, z, p, u).
    #[allow(clippy::too_many_arguments)]
    fn hamiltonian_grad_u_vjp_z(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
    /// `∂_u g = ∇²_uu𝓗` into `out` (m × m, row-major). Its diagonal alone is
    /// [`Problem::hamiltonian_hess_uu_diag`] (the controller's Newton step); where
    /// [`Problem::hessian_is_diagonal`] holds, that diagonal is the whole Hessian.
    fn hamiltonian_hess_uu(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;
}

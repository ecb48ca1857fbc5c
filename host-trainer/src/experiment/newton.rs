//! An accelerated control solve for the fixed-point study: a safeguarded projected
//! Newton iteration on `max_{u∈U} 𝓗(t, z, p, u)` that stops by the **same** residual as
//! controller-core's solver, so that it converges to the same fixed points of
//! `T(u) = Π_U(u + α∇_u𝓗)`.
//!
//! With `g = ∇_u𝓗(t, z, p, u)` and `H = ∂_u g = ∇²_uu𝓗`:
//!
//! * **diagonal H** (the bicycles: each bicycle's steering and acceleration enter
//!   `𝓗` separately), per coordinate: `v_j = u_j − g_j / H_jj` where `H_jj < 0`, and the
//!   gradient step `v_j = u_j + α g_j` where `H_jj ≥ 0` or is not finite; then
//!   `v = Π_U(v)` (a box, so the projection is per coordinate too);
//! * **dense H, U = ℝᵐ** (the quadrotor, whose `exp(β‖u‖²)` couples the controls):
//!   the full Newton step `v = u − H⁻¹g`, used only when it is an ascent direction
//!   (`⟨g, v − u⟩ > 0`); otherwise the gradient step;
//! * any other problem (dense H with bounds): gradient steps only.
//!
//! The loop is controller-core's [`newton_fixed_point`](controller_core::fixed_point::newton::newton_fixed_point)
//! (the diagonal step is its [`DiagonalNewton`]; the trainer and the controllers offer
//! it as `Method::Newton`). This module adds the dense step, which needs an m × m solve,
//! for the study. A Newton candidate is accepted when it lowers the residual
//! `r(u) = ‖T(u) − u‖₂/α`; otherwise the iteration falls back to the safeguarded gradient
//! step. Every candidate evaluated counts as one iteration, so the counts compare
//! directly with the gradient iteration's.
//!
//! Since both solvers stop on `r_α(u) < tol` and `r_α(u) = 0` exactly at the fixed points
//! of `T_α` (the KKT points of the maximisation, for every α > 0), the accelerated solver
//! changes how fast the fixed point is reached, not which one: `tests/experiment.rs`
//! checks it against `controller_core::fixed_point::fixed_point` on the quadrotor's
//! Lambert-W oracle and the bicycles' bisection cases.

use controller_core::fixed_point::newton::{
    newton_fixed_point as core_newton, DiagonalNewton, NewtonDirection, NewtonReport,
};
use controller_core::fixed_point::{scratch_len, FixedPointSettings};
use controller_core::{DimensionError, Problem, TrainingProblem};

/// Which Newton step a problem admits (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NewtonKind {
    /// Per-coordinate step with the Hessian's diagonal.
    Diagonal,
    /// Full step with the dense Hessian (unbounded controls only).
    Dense,
    /// No Newton step: safeguarded gradient steps only.
    GradientOnly,
}

/// The Newton step `problem` admits.
pub fn newton_kind<P: Problem<f64> + ?Sized>(problem: &P) -> NewtonKind {
    let m = problem.control_dim();
    if problem.hessian_is_diagonal() {
        NewtonKind::Diagonal
    } else if (0..m).all(|j| {
        problem
            .control_bounds(j)
            .is_none_or(|(lo, hi)| lo == f64::NEG_INFINITY && hi == f64::INFINITY)
    }) {
        NewtonKind::Dense
    } else {
        NewtonKind::GradientOnly
    }
}

/// Solves `a x = b` in place with the engine's dense solve (a: k × k row-major,
/// destroyed; b becomes x); `false` when `a` is singular to working precision or the
/// solution is not finite.
fn solve_dense(a: &mut [f64], k: usize, b: &mut [f64]) -> bool {
    crate::engine::linalg::solve_in_place(a, k, b).is_ok() && b.iter().all(|x| x.is_finite())
}

/// The full Newton step `v = u − H⁻¹g` with the dense Hessian, proposed only when it is
/// an ascent direction (`⟨g, v − u⟩ > 0`).
struct DenseNewton<'s> {
    /// m × m Hessian, destroyed by the solve.
    hess: &'s mut [f64],
    /// The step d = −H⁻¹g.
    step: &'s mut [f64],
}

impl<P: TrainingProblem<f64> + ?Sized> NewtonDirection<f64, P> for DenseNewton<'_> {
    fn candidate(
        &mut self,
        problem: &P,
        t: f64,
        z: &[f64],
        p: &[f64],
        u: &[f64],
        g: &[f64],
        _step_size: f64,
        v: &mut [f64],
    ) -> Result<bool, DimensionError> {
        problem.hamiltonian_hess_uu(t, z, p, u, self.hess)?;
        for (dj, gj) in self.step.iter_mut().zip(g) {
            *dj = -gj;
        }
        if !solve_dense(self.hess, u.len(), self.step) {
            return Ok(false);
        }
        let ascent: f64 = g.iter().zip(self.step.iter()).map(|(a, b)| a * b).sum();
        for ((vj, uj), dj) in v.iter_mut().zip(u).zip(self.step.iter()) {
            *vj = uj + dj;
        }
        Ok(ascent > 0.0)
    }
}

/// No Newton candidate: the loop takes the safeguarded gradient step every time.
struct GradientOnly;

impl<P: Problem<f64> + ?Sized> NewtonDirection<f64, P> for GradientOnly {
    fn candidate(
        &mut self,
        _: &P,
        _: f64,
        _: &[f64],
        _: &[f64],
        _: &[f64],
        _: &[f64],
        _: f64,
        _: &mut [f64],
    ) -> Result<bool, DimensionError> {
        Ok(false)
    }
}

/// The safeguarded projected Newton solve (see the module documentation).
///
/// `u` holds the warm start on entry (zeros for u⁰ = 0) and the control on exit;
/// `settings` are the same as controller-core's (α of the residual and of the gradient
/// fallback, tol, max_iter, max_halvings). Non-finite inputs give
/// `Termination::NonFinite` with the fallback control, as controller-core does.
pub fn newton_fixed_point<P: TrainingProblem<f64> + ?Sized>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &mut [f64],
    settings: &FixedPointSettings<f64>,
) -> Result<NewtonReport<f64>, DimensionError> {
    let mut scratch = vec![0.0; newton_scratch_len(problem.control_dim())];
    newton_fixed_point_in(problem, t, z, p, u, settings, &mut scratch)
}

/// Scratch entries that [`newton_fixed_point_in`] needs for `m` controls: the loop's
/// `scratch_len(m)` and the dense step's m × m Hessian and m-vector.
pub const fn newton_scratch_len(m: usize) -> usize {
    scratch_len(m) + m + m * m
}

/// [`newton_fixed_point`] with caller-owned scratch ([`newton_scratch_len`]`(m)`
/// entries), so that repeated solves do not allocate.
pub fn newton_fixed_point_in<P: TrainingProblem<f64> + ?Sized>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &mut [f64],
    settings: &FixedPointSettings<f64>,
    scratch: &mut [f64],
) -> Result<NewtonReport<f64>, DimensionError> {
    let m = problem.control_dim();
    if scratch.len() < newton_scratch_len(m) {
        return Err(DimensionError {
            what: "scratch",
            expected: newton_scratch_len(m),
            found: scratch.len(),
        });
    }
    let (solver, rest) = scratch.split_at_mut(scratch_len(m));
    let (step, hess) = rest.split_at_mut(m);
    match newton_kind(problem) {
        NewtonKind::Diagonal => {
            core_newton(problem, t, z, p, u, settings, &mut DiagonalNewton, solver)
        }
        NewtonKind::Dense => {
            let mut dense = DenseNewton {
                hess: &mut hess[..m * m],
                step,
            };
            core_newton(problem, t, z, p, u, settings, &mut dense, solver)
        }
        NewtonKind::GradientOnly => {
            core_newton(problem, t, z, p, u, settings, &mut GradientOnly, solver)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dense_solve_matches_a_known_system() {
        let mut a = vec![2.0, 1.0, 1.0, 3.0];
        let mut b = vec![3.0, 5.0];
        assert!(solve_dense(&mut a, 2, &mut b));
        assert!((b[0] - 0.8).abs() < 1e-15 && (b[1] - 1.4).abs() < 1e-15);
        let mut s = vec![1.0, 2.0, 2.0, 4.0];
        assert!(!solve_dense(&mut s, 2, &mut [1.0, 1.0]));
    }

    #[test]
    fn kinds_follow_the_hessian_structure() {
        let q = controller_core::Quadrotor::<f64>::default();
        assert_eq!(newton_kind(&q), NewtonKind::Dense);
        let b = controller_core::models::Bicycles::<f64>::new(3);
        assert_eq!(newton_kind(&b), NewtonKind::Diagonal);
    }
}

//! The map T and the derivatives of one application of it.
//!
//! With g = ∇_u𝓗(t, z, p, u) and per-coordinate steps s (s ≡ α for the gradient map),
//!
//! ```text
//! T(u) = Π_U(x),   x = u + s ∘ g(u),   D = diag(1[lo_j < x_j < hi_j])
//! ```
//!
//! the projection's derivative is D (a coordinate on or beyond its bound does not move).
//! For a cotangent ū of T(u), w = s ∘ D ū is pushed through g by [`add_map_vjp`]:
//! λ += (∂_z g)ᵀ w and p̄ −= (∂_u f) w, the latter since ∂_p g = −∂_u f for
//! 𝓗 = −L − pᵀf. [`hessian_t_times`] is (∂_u g)ᵀ v, the part that stays in u.

use controller_core::TrainingProblem;

use super::super::EngineError;

/// `mask_j = lo_j < x_j < hi_j` (NaN counts as outside); returns how many coordinates
/// are outside.
pub(super) fn free_mask<P: TrainingProblem<f64>>(problem: &P, x: &[f64], mask: &mut [bool]) -> u64 {
    let mut active = 0;
    for (j, (mj, &xj)) in mask.iter_mut().zip(x).enumerate() {
        let (lo, hi) = problem
            .control_bounds(j)
            .unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        *mj = lo < xj && xj < hi;
        active += u64::from(!*mj);
    }
    active
}

/// `x ← u + α g`, the unprojected step.
pub(super) fn unprojected(u: &[f64], g: &[f64], alpha: f64, x: &mut [f64]) {
    for ((xj, &uj), &gj) in x.iter_mut().zip(u).zip(g) {
        *xj = uj + alpha * gj;
    }
}

/// `x ← u + s ∘ g`, the unprojected step with per-coordinate steps.
pub(super) fn scaled_step(u: &[f64], g: &[f64], s: &[f64], x: &mut [f64]) {
    for (((xj, &uj), &gj), &sj) in x.iter_mut().zip(u).zip(g).zip(s) {
        *xj = uj + sj * gj;
    }
}

/// Curvatures below this are treated as this in the preconditioned jfb step 1/|∂_u g_jj|
/// (a zero curvature would make the step infinite; it does not occur at a strict maximum).
const MIN_CURVATURE: f64 = 1e-8;

/// `s_j = 1/max(|∂_u g_jj|, MIN_CURVATURE)` at u: the Newton-scaled steps of the
/// preconditioned jfb map (the diagonal of the full Hessian where it is not diagonal).
#[allow(clippy::too_many_arguments)]
pub(super) fn newton_scales<P: TrainingProblem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    hess: &mut [f64],
    s: &mut [f64],
) -> Result<(), EngineError> {
    let m = s.len();
    if problem.hessian_is_diagonal() {
        problem.hamiltonian_hess_uu_diag(t, z, p, u, s)?;
    } else {
        problem.hamiltonian_hess_uu(t, z, p, u, hess)?;
        for (j, sj) in s.iter_mut().enumerate() {
            *sj = hess[j * m + j];
        }
    }
    for sj in s.iter_mut() {
        *sj = 1.0 / sj.abs().max(MIN_CURVATURE);
    }
    Ok(())
}

/// `λ += s (∂_z g(u))ᵀ w` and `p̄ −= s (∂_u f(u)) w` at (t, z, p, u): the contribution of
/// one application of T whose g was evaluated at `u`.
#[allow(clippy::too_many_arguments)]
pub(super) fn add_map_vjp<P: TrainingProblem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    w: &[f64],
    s: f64,
    tn: &mut [f64],
    lam: &mut [f64],
    pbar: &mut [f64],
) -> Result<(), EngineError> {
    problem.hamiltonian_grad_u_vjp_z(t, z, p, u, w, tn)?;
    for (l, &x) in lam.iter_mut().zip(tn.iter()) {
        *l += s * x;
    }
    problem.dynamics_jvp_u(t, z, u, w, tn)?;
    for (q, &x) in pbar.iter_mut().zip(tn.iter()) {
        *q -= s * x;
    }
    Ok(())
}

/// `out ← (∂_u g(u))ᵀ v` (diagonal fast path when the problem has one).
#[allow(clippy::too_many_arguments)]
pub(super) fn hessian_t_times<P: TrainingProblem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    v: &[f64],
    hess: &mut [f64],
    out: &mut [f64],
) -> Result<(), EngineError> {
    let m = v.len();
    if problem.hessian_is_diagonal() {
        problem.hamiltonian_hess_uu_diag(t, z, p, u, out)?;
        for (o, &vj) in out.iter_mut().zip(v) {
            *o *= vj;
        }
    } else {
        problem.hamiltonian_hess_uu(t, z, p, u, hess)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..m).map(|l| hess[l * m + i] * v[l]).sum();
        }
    }
    Ok(())
}

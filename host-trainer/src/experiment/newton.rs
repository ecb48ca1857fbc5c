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
//! A Newton candidate is accepted when it lowers the residual `r(u) = ‖T(u) − u‖₂/α`;
//! otherwise the iteration falls back to controller-core's safeguarded gradient step
//! (candidate `T(u)`, halving α while the residual does not decrease, at most
//! `max_halvings` times, after which the finite step is taken). The loop stops at
//! `r < tol` or after `max_iter` iterations; every candidate evaluated counts as one
//! iteration, so the counts compare directly with controller-core's.
//!
//! Since both solvers stop on `r_α(u) < tol` and `r_α(u) = 0` exactly at the fixed points
//! of `T_α` (the KKT points of the maximisation, for every α > 0), the accelerated solver
//! changes how fast the fixed point is reached, not which one: `tests/experiment.rs`
//! checks it against `controller_core::fixed_point::fixed_point` on the quadrotor's
//! Lambert-W oracle and the bicycles' bisection cases.

use controller_core::fixed_point::{apply_map, FixedPointSettings, Termination};
use controller_core::{DimensionError, Problem};

/// What [`newton_fixed_point`] did.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonReport {
    /// Why it stopped.
    pub termination: Termination,
    /// Iterations (candidates evaluated: Newton, gradient and rejected ones).
    pub iterations: u32,
    /// Newton candidates that were accepted.
    pub newton_steps: u32,
    /// Iterations that fell back to the gradient step.
    pub gradient_steps: u32,
    /// The final residual r(u) with the final α.
    pub residual: f64,
    /// The final step size α of the gradient fallback (the initial one, halved
    /// `halvings` times).
    pub step_size: f64,
    /// How often the gradient fallback halved α.
    pub halvings: u32,
}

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

fn all_finite(x: &[f64]) -> bool {
    x.iter().all(|v| v.is_finite())
}

/// The safeguarded projected Newton solve (see the module documentation).
///
/// `u` holds the warm start on entry (zeros for u⁰ = 0) and the control on exit;
/// `settings` are the same as controller-core's (α of the residual and of the gradient
/// fallback, tol, max_iter, max_halvings). Non-finite inputs give
/// [`Termination::NonFinite`] with the projected warm start (or Π_U(0)), as
/// controller-core does.
pub fn newton_fixed_point<P: Problem<f64> + ?Sized>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &mut [f64],
    settings: &FixedPointSettings<f64>,
) -> Result<NewtonReport, DimensionError> {
    let mut scratch = vec![0.0; newton_scratch_len(problem.control_dim())];
    newton_fixed_point_in(problem, t, z, p, u, settings, &mut scratch)
}

/// Scratch entries that [`newton_fixed_point_in`] needs for `m` controls.
pub const fn newton_scratch_len(m: usize) -> usize {
    6 * m + m * m
}

/// [`newton_fixed_point`] with caller-owned scratch ([`newton_scratch_len`]`(m)`
/// entries), so that repeated solves do not allocate.
pub fn newton_fixed_point_in<P: Problem<f64> + ?Sized>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &mut [f64],
    settings: &FixedPointSettings<f64>,
    scratch: &mut [f64],
) -> Result<NewtonReport, DimensionError> {
    let m = problem.control_dim();
    controller_core::problem::check_len("u", u, m)?;
    if scratch.len() < newton_scratch_len(m) {
        return Err(DimensionError {
            what: "scratch",
            expected: newton_scratch_len(m),
            found: scratch.len(),
        });
    }
    let kind = newton_kind(problem);
    let mut alpha = settings.step_size;
    let mut report = NewtonReport {
        termination: Termination::NonFinite,
        iterations: 0,
        newton_steps: 0,
        gradient_steps: 0,
        residual: f64::INFINITY,
        step_size: alpha,
        halvings: 0,
    };
    if !all_finite(u) {
        u.fill(0.0);
    }
    problem.project(u)?;
    if !settings.is_valid() || !all_finite(z) || !all_finite(p) || !t.is_finite() {
        return Ok(report);
    }
    let (g, rest) = scratch.split_at_mut(m);
    let (image, rest) = rest.split_at_mut(m);
    let (v, rest) = rest.split_at_mut(m);
    let (g_v, rest) = rest.split_at_mut(m);
    let (image_v, rest) = rest.split_at_mut(m);
    let (d, rest) = rest.split_at_mut(m);
    let hess = &mut rest[..if kind == NewtonKind::Dense { m * m } else { m }];
    problem.hamiltonian_grad_u(t, z, p, u, g)?;
    let mut r = apply_map(problem, u, g, alpha, image)?;
    if !(r.is_finite() && all_finite(g)) {
        return Ok(report);
    }
    let mut newton_allowed = kind != NewtonKind::GradientOnly;
    let termination = loop {
        if r < settings.tol {
            break Termination::Converged;
        }
        if report.iterations >= settings.max_iter {
            break Termination::IterationLimit;
        }
        // 1. The Newton candidate.
        let mut took_newton = false;
        if newton_allowed {
            let mut have = false;
            match kind {
                NewtonKind::Diagonal => {
                    problem.hamiltonian_hess_uu_diag(t, z, p, u, hess)?;
                    for j in 0..m {
                        let h = hess[j];
                        v[j] = if h.is_finite() && h < 0.0 {
                            u[j] - g[j] / h
                        } else {
                            u[j] + alpha * g[j]
                        };
                    }
                    have = true;
                }
                NewtonKind::Dense => {
                    problem.hamiltonian_hess_uu(t, z, p, u, hess)?;
                    for (dj, gj) in d.iter_mut().zip(g.iter()) {
                        *dj = -gj;
                    }
                    if solve_dense(hess, m, d) {
                        let ascent: f64 = g.iter().zip(d.iter()).map(|(a, b)| a * b).sum();
                        // d = −H⁻¹g; an ascent direction needs ⟨g, d⟩ > 0.
                        if ascent > 0.0 {
                            for j in 0..m {
                                v[j] = u[j] + d[j];
                            }
                            have = true;
                        }
                    }
                }
                NewtonKind::GradientOnly => {}
            }
            if have {
                problem.project(v)?;
                report.iterations += 1;
                if all_finite(v) {
                    problem.hamiltonian_grad_u(t, z, p, v, g_v)?;
                    let r_v = apply_map(problem, v, g_v, alpha, image_v)?;
                    if r_v.is_finite() && all_finite(g_v) && r_v < r {
                        u.copy_from_slice(v);
                        g.copy_from_slice(g_v);
                        image.copy_from_slice(image_v);
                        r = r_v;
                        report.newton_steps += 1;
                        took_newton = true;
                    }
                }
            }
        }
        if took_newton {
            continue;
        }
        if report.iterations >= settings.max_iter {
            break Termination::IterationLimit;
        }
        // 2. The safeguarded gradient step of controller-core (candidate T(u) = image).
        report.iterations += 1;
        report.gradient_steps += 1;
        problem.hamiltonian_grad_u(t, z, p, image, g_v)?;
        let r_v = apply_map(problem, image, g_v, alpha, image_v)?;
        let finite = r_v.is_finite() && all_finite(g_v);
        let can_halve = report.halvings < settings.max_halvings;
        if finite && (r_v < r || !can_halve) {
            u.copy_from_slice(image);
            g.copy_from_slice(g_v);
            image.copy_from_slice(image_v);
            r = r_v;
            // Newton may work again from the new point.
            newton_allowed = kind != NewtonKind::GradientOnly;
        } else if can_halve {
            alpha *= 0.5;
            report.halvings += 1;
            r = apply_map(problem, u, g, alpha, image)?;
            // Do not retry the rejected Newton candidate from the same point.
            newton_allowed = false;
        } else {
            break Termination::NonFinite;
        }
    };
    report.termination = termination;
    report.residual = r;
    report.step_size = alpha;
    Ok(report)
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

//! A faster path to the same fixed points: safeguarded projected Newton steps on
//! `max_{u∈U} 𝓗(t, z, p, u)`.
//!
//! The loop stops on the residual of the gradient map, `r(u) = ‖T(u) − u‖₂ / α`, as
//! [`fixed_point`](super::fixed_point) does. `r_α(u) = 0` exactly at the fixed points of
//! `T_α` (the KKT points of the maximisation, for every α > 0), so this changes how fast a
//! fixed point is reached, not what one is. Where 𝓗 has several KKT points (the bicycles'
//! steering for large costates), the two iterations may still end at different ones from
//! the same start.
//!
//! One iteration, from `u` with `g = ∇_u𝓗(u)`:
//!
//! 1. a [`NewtonDirection`] proposes a candidate `v`, which is projected onto U and
//!    accepted when `r(v) < r(u)`;
//! 2. otherwise the safeguarded gradient step of [`fixed_point`](super::fixed_point) is
//!    taken: the candidate `T(u)`, with α halved while the residual does not decrease (at
//!    most `max_halvings` times, after which the finite step is taken). After a halving
//!    no Newton candidate is retried from the same point.
//!
//! Every candidate evaluated counts as an iteration, so the counts compare directly with
//! the gradient iteration's. The core provides [`DiagonalNewton`], the per-coordinate step
//! for problems whose `∇²_uu𝓗` is diagonal ([`Problem::hessian_is_diagonal`]), and
//! [`ProblemNewton`], the problem's own candidate ([`Problem::newton_candidate`]: a dense
//! Newton step, for instance); other directions implement the trait.

use super::{apply_map, fallback_control, FixedPointReport, FixedPointSettings, Termination};
use crate::problem::{check_len, DimensionError, Problem};
use crate::scalar::{all_finite, Real};

/// Proposes the Newton candidate of one iteration.
pub trait NewtonDirection<S: Real, P: Problem<S> + ?Sized> {
    /// Writes a candidate `v` (it is projected afterwards) from `u` and `g = ∇_u𝓗(t, z,
    /// p, u)`; `α` is the current step size of the gradient fallback. Returns `false`
    /// when there is no candidate at this point.
    #[allow(clippy::too_many_arguments)]
    fn candidate(
        &mut self,
        problem: &P,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        step_size: S,
        v: &mut [S],
    ) -> Result<bool, DimensionError>;
}

/// The per-coordinate Newton step for a diagonal `H = ∇²_uu𝓗`:
/// `v_j = u_j − g_j / H_jj` where `H_jj < 0` (𝓗 concave along coordinate j), and the
/// gradient step `v_j = u_j + α g_j` where `H_jj ≥ 0` or is not finite.
///
/// It is exact only when [`Problem::hessian_is_diagonal`] is `true`; [`solve`](super::solve)
/// uses it only then.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DiagonalNewton;

impl<S: Real, P: Problem<S> + ?Sized> NewtonDirection<S, P> for DiagonalNewton {
    fn candidate(
        &mut self,
        problem: &P,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        step_size: S,
        v: &mut [S],
    ) -> Result<bool, DimensionError> {
        // The diagonal goes into v first; each entry is then replaced by the step.
        problem.hamiltonian_hess_uu_diag(t, z, p, u, v)?;
        for ((vj, &uj), &gj) in v.iter_mut().zip(u).zip(g) {
            let h = *vj;
            *vj = if h.is_finite() && h < S::ZERO {
                uj - gj / h
            } else {
                uj + step_size * gj
            };
        }
        Ok(true)
    }
}

/// The problem's own candidate, [`Problem::newton_candidate`] (for a dense Hessian
/// that the problem inverts itself); [`solve`](super::solve) uses it where
/// [`Problem::has_newton_candidate`] is `true` and the Hessian is not diagonal.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct ProblemNewton;

impl<S: Real, P: Problem<S> + ?Sized> NewtonDirection<S, P> for ProblemNewton {
    fn candidate(
        &mut self,
        problem: &P,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        _step_size: S,
        v: &mut [S],
    ) -> Result<bool, DimensionError> {
        problem.newton_candidate(t, z, p, u, g, v)
    }
}

/// What [`newton_fixed_point`] did: the report every solve returns, and how its
/// iterations split.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct NewtonReport<S> {
    /// Termination, iterations (all candidates), residual, final α and halvings.
    pub solve: FixedPointReport<S>,
    /// Newton candidates that were accepted.
    pub newton_steps: u32,
    /// Iterations that took the gradient fallback (accepted or rejected).
    pub gradient_steps: u32,
}

/// The safeguarded Newton solve (see the module documentation).
///
/// `u` holds the warm start on entry (zeros for u⁰ = 0) and the control on exit;
/// `settings` are those of [`fixed_point`](super::fixed_point) (α of the residual and of
/// the fallback, tol, max_iter, max_halvings); `scratch` needs
/// [`scratch_len`](super::scratch_len)`(m)` entries. Non-finite inputs give
/// [`Termination::NonFinite`] with the fallback control, as the gradient iteration does.
///
/// ```
/// use controller_core::fixed_point::{newton::*, *};
/// use controller_core::{models::Bicycles, Problem};
/// let b = Bicycles::<f64>::new(2);
/// let z = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0];
/// let p = [0.0, 0.0, 0.05, -0.3, 0.0, 0.0, -0.1, 0.4];
/// let settings = FixedPointSettings::bicycles();
/// let mut scratch = [0.0; scratch_len(4)];
/// let (mut u_newton, mut u_gradient) = ([0.0; 4], [0.0; 4]);
/// let newton = newton_fixed_point(&b, 0.0, &z, &p, &mut u_newton, &settings, &mut DiagonalNewton, &mut scratch)?;
/// let gradient = fixed_point(&b, 0.0, &z, &p, &mut u_gradient, &settings, &mut scratch)?;
/// assert_eq!(newton.solve.termination, Termination::Converged);
/// assert!(newton.solve.iterations * 10 < gradient.iterations);
/// for (a, b) in u_newton.iter().zip(&u_gradient) {
///     assert!((a - b).abs() < 1e-3);
/// }
/// # Ok::<(), controller_core::DimensionError>(())
/// ```
#[allow(clippy::too_many_arguments)]
pub fn newton_fixed_point<S: Real, P: Problem<S> + ?Sized, D: NewtonDirection<S, P> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &mut [S],
    settings: &FixedPointSettings<S>,
    direction: &mut D,
    scratch: &mut [S],
) -> Result<NewtonReport<S>, DimensionError> {
    let n = problem.state_dim();
    let m = problem.control_dim();
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    let need = super::scratch_len(m);
    let scratch = match scratch.get_mut(..need) {
        Some(s) => s,
        None => {
            return Err(DimensionError {
                what: "scratch",
                expected: need,
                found: scratch.len(),
            })
        }
    };
    let (g, rest) = scratch.split_at_mut(m);
    let (image, rest) = rest.split_at_mut(m);
    let (v, rest) = rest.split_at_mut(m);
    let (g_v, image_v) = rest.split_at_mut(m);
    let image_v = image_v.get_mut(..m).unwrap_or(&mut []);

    let mut alpha = settings.step_size;
    let mut report = NewtonReport {
        solve: FixedPointReport {
            termination: Termination::NonFinite,
            iterations: 0,
            residual: S::from_f64(f64::INFINITY),
            step_size: alpha,
            halvings: 0,
        },
        newton_steps: 0,
        gradient_steps: 0,
    };
    if !settings.is_valid() || !all_finite(z) || !all_finite(p) || !t.is_finite() {
        fallback_control(problem, u)?;
        return Ok(report);
    }
    if !all_finite(u) {
        u.fill(S::ZERO);
    }
    problem.project(u)?;
    problem.hamiltonian_grad_u(t, z, p, u, g)?;
    let mut r = apply_map(problem, u, g, alpha, image)?;
    if !(r.is_finite() && all_finite(g)) {
        fallback_control(problem, u)?;
        return Ok(report);
    }

    let mut iterations = 0u32;
    let mut halvings = 0u32;
    let mut newton_allowed = true;
    let termination = loop {
        match super::converged(problem, u, g, alpha, r, settings.tol) {
            Ok(true) => break Termination::Converged,
            Ok(false) => {}
            // T(u) = u in floating point while the projected gradient is above tol: see
            // `fixed_point`.
            Err(honest) if image == u => {
                r = honest;
                break Termination::IterationLimit;
            }
            Err(_) => {}
        }
        if iterations >= settings.max_iter {
            break Termination::IterationLimit;
        }
        // 1. The Newton candidate.
        if newton_allowed && direction.candidate(problem, t, z, p, u, g, alpha, v)? {
            problem.project(v)?;
            iterations += 1;
            if all_finite(v) {
                problem.hamiltonian_grad_u(t, z, p, v, g_v)?;
                let r_v = apply_map(problem, v, g_v, alpha, image_v)?;
                if r_v.is_finite() && all_finite(g_v) && r_v < r {
                    u.copy_from_slice(v);
                    g.copy_from_slice(g_v);
                    image.copy_from_slice(image_v);
                    r = r_v;
                    report.newton_steps += 1;
                    continue;
                }
            }
            if iterations >= settings.max_iter {
                break Termination::IterationLimit;
            }
        }
        // 2. The safeguarded gradient step (candidate T(u) = image).
        iterations += 1;
        report.gradient_steps += 1;
        problem.hamiltonian_grad_u(t, z, p, image, g_v)?;
        let r_v = apply_map(problem, image, g_v, alpha, image_v)?;
        let finite = r_v.is_finite() && all_finite(g_v);
        let can_halve = halvings < settings.max_halvings;
        if finite && (r_v < r || !can_halve) {
            u.copy_from_slice(image);
            g.copy_from_slice(g_v);
            image.copy_from_slice(image_v);
            r = r_v;
            newton_allowed = true;
        } else if can_halve {
            alpha *= S::HALF;
            halvings += 1;
            r = apply_map(problem, u, g, alpha, image)?;
            newton_allowed = false;
        } else {
            break Termination::NonFinite;
        }
    };
    report.solve = FixedPointReport {
        termination,
        iterations,
        residual: r,
        step_size: alpha,
        halvings,
    };
    Ok(report)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::indexing_slicing)]
    use super::super::{fixed_point, scratch_len, solve, Method};
    use super::*;
    use crate::models::Bicycles;
    use crate::Quadrotor;

    /// [`newton_fixed_point`] with [`DiagonalNewton`] at t = 0.
    fn diagonal<P: Problem<f64>>(
        problem: &P,
        z: &[f64],
        p: &[f64],
        u: &mut [f64],
        settings: &FixedPointSettings<f64>,
        scratch: &mut [f64],
    ) -> Result<NewtonReport<f64>, DimensionError> {
        newton_fixed_point(
            problem,
            0.0,
            z,
            p,
            u,
            settings,
            &mut DiagonalNewton,
            scratch,
        )
    }

    /// A costate of the bicycles whose steering maximisation has a unique interior root
    /// (|c| ≤ 0.2 for every bicycle): both iterations must end at the same control.
    fn interior_case(count: usize, k: usize) -> ([f64; 16], [f64; 16]) {
        let mut z = [0.0; 16];
        let mut p = [0.0; 16];
        for i in 0..count {
            let s = (k * 7 + i * 3) as f64;
            z[4 * i] = (s * 0.37).sin();
            z[4 * i + 2] = (s * 0.11).cos();
            z[4 * i + 3] = 0.5 + 0.5 * (s * 0.23).sin().abs();
            // c = p_ψ v / K with K = 0.5 and v ≤ 1: |p_ψ| ≤ 0.1 keeps |c| ≤ 0.2.
            p[4 * i + 2] = 0.1 * (s * 0.71).sin();
            p[4 * i + 3] = 2.5 * (s * 0.53).cos();
        }
        (z, p)
    }

    #[test]
    fn reaches_the_gradient_fixed_point_in_few_iterations() {
        let b = Bicycles::<f64>::new(4);
        let settings = FixedPointSettings {
            tol: 1e-10,
            ..FixedPointSettings::bicycles()
        };
        let mut scratch = [0.0; scratch_len(8)];
        for k in 0..50 {
            let (z, p) = interior_case(4, k);
            let (mut un, mut ug) = ([0.0; 8], [0.0; 8]);
            let rn = newton_fixed_point(
                &b,
                0.5,
                &z,
                &p,
                &mut un,
                &settings,
                &mut DiagonalNewton,
                &mut scratch,
            )
            .unwrap();
            let rg = fixed_point(&b, 0.5, &z, &p, &mut ug, &settings, &mut scratch).unwrap();
            assert_eq!(rn.solve.termination, Termination::Converged, "case {k}");
            assert_eq!(rg.termination, Termination::Converged, "case {k}");
            assert!(rn.solve.iterations <= 8, "case {k}: {rn:?}");
            assert!(rn.solve.iterations * 10 < rg.iterations, "case {k}");
            assert_eq!(
                rn.newton_steps + rn.gradient_steps,
                rn.solve.iterations,
                "case {k}"
            );
            for j in 0..8 {
                assert!(
                    (un[j] - ug[j]).abs() < 1e-8,
                    "case {k}, u{j}: {un:?} vs {ug:?}"
                );
            }
            // The answer is a fixed point of T: the residual is the stopping rule's.
            let mut g = [0.0; 8];
            let mut image = [0.0; 8];
            b.hamiltonian_grad_u(0.5, &z, &p, &un, &mut g).unwrap();
            let r = apply_map(&b, &un, &g, settings.step_size, &mut image).unwrap();
            assert!(r < settings.tol, "case {k}: r = {r}");
        }
    }

    #[test]
    fn large_costates_end_at_a_kkt_point_on_or_inside_the_bounds() {
        // |c| up to 3: the steering problem is not concave, the bounds are active.
        let b = Bicycles::<f64>::new(1);
        let settings = FixedPointSettings::bicycles();
        let mut scratch = [0.0; scratch_len(2)];
        for k in 0..200 {
            let c = -3.0 + 6.0 * k as f64 / 199.0;
            let z = [0.0, 0.0, 0.0, 1.0];
            let p = [0.0, 0.0, c * 0.5, 3.0 * (k as f64 * 0.1).sin()];
            let mut u = [0.0; 2];
            let rep = diagonal(&b, &z, &p, &mut u, &settings, &mut scratch).unwrap();
            assert_eq!(rep.solve.termination, Termination::Converged, "c = {c}");
            assert!(u[0].abs() <= 0.5 && u[1].abs() <= 2.0);
            // a* = clamp(−p_v, ±2) is unique (docs/problems.md's oracle).
            assert!((u[1] - (-p[3]).clamp(-2.0, 2.0)).abs() < 1e-4, "c = {c}");
            // KKT for δ: zero derivative inside, or a derivative pointing out at a bound.
            let d = -u[0] - c / u[0].cos().powi(2);
            if u[0].abs() < 0.5 - 1e-9 {
                assert!(d.abs() < 1e-3, "c = {c}: δ = {}, ∂𝓗/∂δ = {d}", u[0]);
            } else {
                assert!(
                    d * u[0].signum() >= -1e-3,
                    "c = {c}: δ = {}, ∂𝓗/∂δ = {d}",
                    u[0]
                );
            }
        }
    }

    #[test]
    fn solve_dispatches_by_method_and_hessian_structure() {
        let b = Bicycles::<f64>::new(4);
        let settings = FixedPointSettings::bicycles();
        let mut scratch = [0.0; scratch_len(8)];
        let (z, p) = interior_case(4, 3);
        let mut u = [0.0; 8];
        let newton = solve(
            Method::Newton,
            &b,
            0.0,
            &z,
            &p,
            &mut u,
            &settings,
            &mut scratch,
        )
        .unwrap();
        let mut u = [0.0; 8];
        let gradient = solve(
            Method::Gradient,
            &b,
            0.0,
            &z,
            &p,
            &mut u,
            &settings,
            &mut scratch,
        )
        .unwrap();
        assert!(newton.iterations * 10 < gradient.iterations);

        // The quadrotor's Hessian is dense: Newton falls back to the gradient iteration,
        // bit for bit.
        let q = Quadrotor::<f64>::default();
        let z = [0.1; 12];
        let mut p = [0.0; 12];
        p[8] = -2.0;
        p[9] = 0.3;
        let mut scratch = [0.0; scratch_len(4)];
        let (mut ua, mut ub) = ([0.0; 4], [0.0; 4]);
        let s = FixedPointSettings::quadrotor();
        let a = solve(Method::Newton, &q, 0.0, &z, &p, &mut ua, &s, &mut scratch).unwrap();
        let b = fixed_point(&q, 0.0, &z, &p, &mut ub, &s, &mut scratch).unwrap();
        assert_eq!((a, ua), (b, ub));
    }

    /// The quadrotor with a dense Newton candidate of its own (`good`), or one that is
    /// not finite (`!good`): everything else forwarded.
    struct DenseNewton {
        q: Quadrotor<f64>,
        good: bool,
    }

    impl Problem<f64> for DenseNewton {
        fn state_dim(&self) -> usize {
            12
        }
        fn control_dim(&self) -> usize {
            4
        }
        fn horizon(&self) -> f64 {
            self.q.horizon
        }
        fn steps(&self) -> usize {
            self.q.steps
        }
        fn dynamics(
            &self,
            t: f64,
            z: &[f64],
            u: &[f64],
            o: &mut [f64],
        ) -> Result<(), DimensionError> {
            self.q.dynamics(t, z, u, o)
        }
        fn running_cost(&self, t: f64, z: &[f64], u: &[f64]) -> Result<f64, DimensionError> {
            self.q.running_cost(t, z, u)
        }
        fn terminal_cost(&self, z: &[f64]) -> Result<f64, DimensionError> {
            self.q.terminal_cost(z)
        }
        fn control_bounds(&self, j: usize) -> Option<(f64, f64)> {
            Problem::<f64>::control_bounds(&self.q, j)
        }
        #[allow(clippy::too_many_arguments)]
        fn hamiltonian_grad_u(
            &self,
            t: f64,
            z: &[f64],
            p: &[f64],
            u: &[f64],
            o: &mut [f64],
        ) -> Result<(), DimensionError> {
            self.q.hamiltonian_grad_u(t, z, p, u, o)
        }
        fn hamiltonian_hess_uu_diag(
            &self,
            t: f64,
            z: &[f64],
            p: &[f64],
            u: &[f64],
            o: &mut [f64],
        ) -> Result<(), DimensionError> {
            self.q.hamiltonian_hess_uu_diag(t, z, p, u, o)
        }
        fn initial_mean(&self, o: &mut [f64]) -> Result<(), DimensionError> {
            self.q.initial_mean(o)
        }
        fn initial_std(&self, o: &mut [f64]) -> Result<(), DimensionError> {
            self.q.initial_std(o)
        }
        fn target_error(&self, z: &[f64]) -> Result<f64, DimensionError> {
            self.q.target_error(z)
        }
        fn has_newton_candidate(&self) -> bool {
            true
        }
        fn newton_candidate(
            &self,
            _t: f64,
            _z: &[f64],
            _p: &[f64],
            u: &[f64],
            g: &[f64],
            v: &mut [f64],
        ) -> Result<bool, DimensionError> {
            // ∇²_uu𝓗 = −k(I + c uuᵀ), k = 2βe^{β‖u‖²}, c = 2β: by Sherman–Morrison
            // v = u − H⁻¹g = u + (g − c u (uᵀg)/(1 + c‖u‖²))/k.
            let c = 2.0 * self.q.beta;
            let sq: f64 = u.iter().map(|x| x * x).sum();
            let k = c * (self.q.beta * sq).exp();
            let ug: f64 = u.iter().zip(g).map(|(a, b)| a * b).sum();
            for ((vj, &uj), &gj) in v.iter_mut().zip(u).zip(g) {
                *vj = if self.good {
                    uj + (gj - c * uj * ug / (1.0 + c * sq)) / k
                } else {
                    f64::NAN
                };
            }
            Ok(true)
        }
    }

    #[test]
    fn a_problems_own_candidate_is_used_for_a_dense_hessian() {
        let z = [0.1; 12];
        let mut p = [0.0; 12];
        p[8] = -2.0;
        p[9] = 0.3;
        p[10] = -0.4;
        let mut scratch = [0.0; scratch_len(4)];
        // A small α, so that the gradient iteration needs many steps.
        let s = FixedPointSettings {
            step_size: 0.02,
            tol: 1e-10,
            ..FixedPointSettings::quadrotor()
        };
        let q = Quadrotor::<f64>::default();
        let mut u_ref = [0.0; 4];
        let reference = fixed_point(&q, 0.0, &z, &p, &mut u_ref, &s, &mut scratch).unwrap();
        assert_eq!(reference.termination, Termination::Converged);
        for good in [true, false] {
            let dense = DenseNewton { q, good };
            let mut u = [0.0; 4];
            let r = solve(
                Method::Newton,
                &dense,
                0.0,
                &z,
                &p,
                &mut u,
                &s,
                &mut scratch,
            )
            .unwrap();
            assert_eq!(r.termination, Termination::Converged, "good {good}");
            for (a, b) in u.iter().zip(&u_ref) {
                assert!((a - b).abs() < 1e-9, "good {good}: {a} against {b}");
            }
            if good {
                // Newton's quadratic convergence against the gradient iteration's linear one.
                assert!(
                    r.iterations * 3 < reference.iterations,
                    "{r:?} {reference:?}"
                );
            }
            // Gradient ignores the candidate: the plain iteration, bit for bit.
            let mut ug = [0.0; 4];
            let g = solve(
                Method::Gradient,
                &dense,
                0.0,
                &z,
                &p,
                &mut ug,
                &s,
                &mut scratch,
            )
            .unwrap();
            assert_eq!((g, ug), (reference, u_ref));
        }
        // The default: no candidate.
        assert!(!Problem::<f64>::has_newton_candidate(&q));
        let mut v = [7.0; 4];
        assert!(!q
            .newton_candidate(0.0, &z, &p, &[0.0; 4], &[0.0; 4], &mut v)
            .unwrap());
    }

    #[test]
    fn f32_agrees_with_f64() {
        let b64 = Bicycles::<f64>::new(4);
        let b32 = Bicycles::<f32>::new(4);
        let s64 = FixedPointSettings::bicycles();
        let s32 = s64.cast::<f32>();
        for k in 0..20 {
            let (z, p) = interior_case(4, k);
            let (z32, p32) = (z.map(|x| x as f32), p.map(|x| x as f32));
            let (mut u64_, mut u32_) = ([0.0f64; 8], [0.0f32; 8]);
            let mut sc64 = [0.0f64; scratch_len(8)];
            let mut sc32 = [0.0f32; scratch_len(8)];
            solve(
                Method::Newton,
                &b64,
                0.0,
                &z,
                &p,
                &mut u64_,
                &s64,
                &mut sc64,
            )
            .unwrap();
            let r = solve(
                Method::Newton,
                &b32,
                0.0,
                &z32,
                &p32,
                &mut u32_,
                &s32,
                &mut sc32,
            )
            .unwrap();
            assert_eq!(r.termination, Termination::Converged);
            for j in 0..8 {
                assert!((u64_[j] - u32_[j] as f64).abs() < 1e-4, "case {k}, u{j}");
            }
        }
    }

    #[test]
    fn bad_inputs_are_values_not_panics() {
        let b = Bicycles::<f64>::new(2);
        let settings = FixedPointSettings::bicycles();
        let mut scratch = [0.0; scratch_len(4)];
        let z = [0.0, 0.0, 0.0, 1.0, 1.0, 1.0, 0.0, 1.0];
        let mut p = [0.0; 8];
        p[2] = f64::NAN;
        let mut u = [9.0, 9.0, 9.0, 9.0];
        let r = diagonal(&b, &z, &p, &mut u, &settings, &mut scratch).unwrap();
        assert_eq!(r.solve.termination, Termination::NonFinite);
        assert_eq!(u, [0.5, 2.0, 0.5, 2.0]);
        let mut short = [0.0; 3];
        let e = diagonal(&b, &z, &[0.0; 8], &mut u, &settings, &mut short);
        assert!(e.is_err());
        assert!(diagonal(&b, &z[..7], &[0.0; 8], &mut u, &settings, &mut scratch).is_err());
    }
}

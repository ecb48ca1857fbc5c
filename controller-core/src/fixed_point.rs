//! The control solve: the fixed point of the projected gradient-ascent map
//!
//! ```text
//! T(u) = Π_U(u + α ∇_u𝓗(t, z, p, u)),     r(u) = ‖T(u) − u‖₂ / α
//! ```
//!
//! whose fixed points are the KKT points of `max_{u∈U} 𝓗(t, z, p, u)`. The adjoint
//! `p = ∇_zφ(t, z)` does not depend on `u`, so it is computed once by the caller and
//! each iteration costs one evaluation of the closed-form `∇_u𝓗` (no network).
//!
//! The solver is split as in OpEn: the caller owns the memory (the `scratch` slice,
//! [`scratch_len`]`(m)` entries), [`apply_map`] is the engine (one application of `T`),
//! and
//! [`fixed_point`] / [`fixed_point_observed`] are the loop with its stopping rule and
//! the step safeguard of docs/problems.md:
//!
//! * a sample has converged when `r < tol`; the loop stops then or after `max_iter`
//!   iterations, and the iteration count and final residual are always reported;
//! * where a step would not decrease the residual (`r_{j+1} ≥ r_j`) or turns
//!   non-finite, `α` is halved (at most `max_halvings` times) and the step is retried;
//!   a rejected step counts as an iteration. After the last halving a finite step is
//!   taken even if it does not decrease `r`, so the loop always progresses. The halved
//!   `α` is kept for the rest of the solve and reported, because the JFB step and the
//!   implicit gradient at the solution must use the same `α`;
//! * non-finite inputs never panic: the result is a [`Termination::NonFinite`] status
//!   with a safe fallback control (the projected warm start if it is finite, else
//!   `Π_U(0)`).
//!
//! [`newton`] reaches the same fixed points in far fewer iterations where `∇²_uu𝓗` is
//! diagonal (the bicycles: 1–4 iterations instead of about 100), or where the problem
//! supplies its own Newton candidate ([`Problem::newton_candidate`]). [`solve`] picks
//! the iteration by [`Method`].

pub mod newton;

use crate::limits::{check_settings, LimitError};
use crate::problem::{check_len, DimensionError, Problem};
use crate::scalar::{all_finite, Real};

/// Parameters of the fixed-point solve.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct FixedPointSettings<S> {
    /// Initial step size α of the gradient-ascent map.
    pub step_size: S,
    /// Convergence tolerance on the residual r(u).
    pub tol: S,
    /// Iteration cap (accepted and rejected steps both count): bounds worst-case time.
    pub max_iter: u32,
    /// How often α may be halved by the safeguard in one solve (docs/problems.md: 20).
    pub max_halvings: u32,
}

impl<S: Real> FixedPointSettings<S> {
    /// The quadrotor's settings: α = 0.1, tol = 1e-3, max_iter = 500.
    pub fn quadrotor() -> Self {
        Self {
            step_size: S::from_f64(0.1),
            tol: S::from_f64(1e-3),
            max_iter: 500,
            max_halvings: 20,
        }
    }

    /// The bicycles' settings: α = 0.1, tol = 1e-4, max_iter = 1000.
    pub fn bicycles() -> Self {
        Self {
            step_size: S::from_f64(0.1),
            tol: S::from_f64(1e-4),
            max_iter: 1000,
            max_halvings: 20,
        }
    }

    /// The same settings in another scalar type.
    pub fn cast<T: Real>(&self) -> FixedPointSettings<T> {
        FixedPointSettings {
            step_size: T::from_f64(self.step_size.to_f64()),
            tol: T::from_f64(self.tol.to_f64()),
            max_iter: self.max_iter,
            max_halvings: self.max_halvings,
        }
    }

    /// `Ok` when α, tol, max_iter and max_halvings are within [`crate::limits`]
    /// ([`STEP_SIZE`](crate::limits::STEP_SIZE), [`TOL`](crate::limits::TOL),
    /// [`MAX_ITER`](crate::limits::MAX_ITER),
    /// [`MAX_HALVINGS`](crate::limits::MAX_HALVINGS)); the error names the first that is
    /// not.
    pub fn check(&self) -> Result<(), LimitError> {
        check_settings(self.step_size, self.tol, self.max_iter, self.max_halvings)
    }

    /// `true` when [`check`](Self::check) accepts the settings.
    pub fn is_valid(&self) -> bool {
        self.check().is_ok()
    }
}

/// Why the solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Termination {
    /// `r < tol`.
    Converged,
    /// `max_iter` iterations without convergence, or a step that no longer moves `u`
    /// in floating point while the projected ∇_u𝓗 is above tol (the control is the last
    /// iterate; see [`projected_gradient_norm`]).
    IterationLimit,
    /// An input or the map was non-finite; the control is the fallback.
    NonFinite,
}

/// What the solve did, returned with every control.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct FixedPointReport<S> {
    /// Why it stopped.
    pub termination: Termination,
    /// Iterations taken (accepted and rejected steps).
    pub iterations: u32,
    /// The final residual r(u) (∞ when non-finite).
    pub residual: S,
    /// The final step size α (the initial one halved `halvings` times).
    pub step_size: S,
    /// How often the safeguard halved α.
    pub halvings: u32,
}

/// Which iteration [`solve`] runs to the fixed point of T.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum Method {
    /// The safeguarded gradient iteration u ← T(u) of docs/problems.md ([`fixed_point`]).
    #[default]
    Gradient,
    /// Projected Newton steps with the gradient iteration as safeguard
    /// ([`newton::newton_fixed_point`]): per coordinate ([`newton::DiagonalNewton`])
    /// where [`Problem::hessian_is_diagonal`], else the problem's own candidate
    /// ([`newton::ProblemNewton`]) where [`Problem::has_newton_candidate`]; elsewhere
    /// exactly [`Method::Gradient`]. It stops by the same residual, so it ends at a
    /// fixed point of the same T.
    Newton,
}

/// Solves for the fixed point of T with the deployed stopping rule and the chosen
/// `method` (see [`Method`]); the arguments are those of [`fixed_point`], whose report
/// it returns.
#[allow(clippy::too_many_arguments)]
pub fn solve<S: Real, P: Problem<S> + ?Sized>(
    method: Method,
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &mut [S],
    settings: &FixedPointSettings<S>,
    scratch: &mut [S],
) -> Result<FixedPointReport<S>, DimensionError> {
    match method {
        Method::Newton if problem.hessian_is_diagonal() => newton::newton_fixed_point(
            problem,
            t,
            z,
            p,
            u,
            settings,
            &mut newton::DiagonalNewton,
            scratch,
        )
        .map(|r| r.solve),
        Method::Newton if problem.has_newton_candidate() => newton::newton_fixed_point(
            problem,
            t,
            z,
            p,
            u,
            settings,
            &mut newton::ProblemNewton,
            scratch,
        )
        .map(|r| r.solve),
        Method::Gradient | Method::Newton => fixed_point(problem, t, z, p, u, settings, scratch),
    }
}

/// When the loop stops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum StopRule {
    /// At `r < tol` or after `max_iter` iterations (the deployed rule).
    Tolerance,
    /// After exactly this many iterations, ignoring `tol` (the unrolled gradient's
    /// definition; the safeguard still runs).
    Exactly(u32),
}

/// One iteration as seen by an observer of [`fixed_point_observed`].
#[derive(Clone, Copy, Debug)]
pub struct Iterate<'a, S> {
    /// Iteration index j (0-based).
    pub index: u32,
    /// The iterate u^j before the step.
    pub control: &'a [S],
    /// The step size α_j of this step.
    pub step_size: S,
    /// `true` when the step was taken (u^{j+1} = T_{α_j}(u^j)); `false` when the
    /// safeguard rejected it (u^{j+1} = u^j and α is halved).
    pub accepted: bool,
}

/// Scratch entries that [`fixed_point`] needs for a problem with `m` controls: four
/// control vectors and the Hamiltonian cache of [`Problem::prepare_hamiltonian`] (at
/// most m entries by that method's contract).
pub const fn scratch_len(m: usize) -> usize {
    5 * m
}

/// One application of the map: `image = Π_U(u + α g)` where `g = ∇_u𝓗(t, z, p, u)` has
/// already been evaluated; returns the residual `‖image − u‖₂ / α`.
pub fn apply_map<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    u: &[S],
    g: &[S],
    step_size: S,
    image: &mut [S],
) -> Result<S, DimensionError> {
    let m = problem.control_dim();
    check_len("u", u, m)?;
    check_len("g", g, m)?;
    check_len("image", image, m)?;
    for ((y, &uj), &gj) in image.iter_mut().zip(u).zip(g) {
        *y = uj + step_size * gj;
    }
    problem.project(image)?;
    let d = image
        .iter()
        .zip(u)
        .fold(S::ZERO, |acc, (&y, &uj)| acc + (y - uj).sq());
    Ok(d.sqrt() / step_size)
}

/// The residual `‖Π_U(u + α g) − u‖₂ / α` evaluated without forming `u + α g`: for the
/// box U each coordinate is exactly `clamp(g_j, (lo_j − u_j)/α, (hi_j − u_j)/α)` (the
/// projected gradient seen with step α), and the norm is scaled by its largest entry.
///
/// [`apply_map`]'s residual subtracts `u` from `u + α g`; where `|α g_j|` is below the
/// rounding of `u_j` (α = 1e-30, or a large warm start) that difference is 0, and in f32
/// the squares of tiny differences underflow to 0, so a control that has not moved
/// would look converged. This form has neither cancellation nor underflow: a large
/// projected ∇_u𝓗 gives a large value at every α. The solvers accept `r < tol` only
/// when this agrees ([`Termination::Converged`] is honest).
pub fn projected_gradient_norm<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    u: &[S],
    g: &[S],
    step_size: S,
) -> S {
    let component = |j: usize, uj: S, gj: S| match problem.control_bounds(j) {
        Some((lo, hi)) => gj.clamp_to((lo - uj) / step_size, (hi - uj) / step_size),
        None => gj,
    };
    let mut scale = S::ZERO;
    for (j, (&uj, &gj)) in u.iter().zip(g).enumerate() {
        let c = component(j, uj, gj).abs();
        if !c.is_finite() {
            return S::from_f64(f64::INFINITY);
        }
        scale = scale.max(c);
    }
    if scale == S::ZERO {
        return S::ZERO;
    }
    let sum = u
        .iter()
        .zip(g)
        .enumerate()
        .fold(S::ZERO, |acc, (j, (&uj, &gj))| {
            acc + (component(j, uj, gj) / scale).sq()
        });
    scale * sum.sqrt()
}

/// `r < tol`, confirmed by [`projected_gradient_norm`]; `Err(honest residual)` when the
/// cheap residual is below tol only through rounding.
pub(crate) fn converged<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    u: &[S],
    g: &[S],
    step_size: S,
    r: S,
    tol: S,
) -> Result<bool, S> {
    if r >= tol || !r.is_finite() {
        return Ok(false);
    }
    let honest = projected_gradient_norm(problem, u, g, step_size);
    if honest < tol {
        Ok(true)
    } else {
        Err(honest)
    }
}

/// Replaces `u` by the safe fallback control used whenever an input or the map is
/// non-finite: the projection of `u` onto U if that is finite, else Π_U(0) (and 0 if
/// even that is not finite). One definition for the solver and both controllers.
pub fn fallback_control<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    u: &mut [S],
) -> Result<(), DimensionError> {
    if !all_finite(u) {
        u.fill(S::ZERO);
    }
    problem.project(u)?;
    if !all_finite(u) {
        u.fill(S::ZERO);
    }
    Ok(())
}

/// Solves for the fixed point of T with the deployed stopping rule.
///
/// `u` holds the warm start on entry (zeros for u⁰ = 0) and the control on exit.
/// `scratch` needs [`scratch_len`]`(m)` entries.
///
/// ```
/// use controller_core::{fixed_point::*, Quadrotor, Problem};
/// let q = Quadrotor::<f64>::default();
/// let z = [0.0; 12];
/// let mut p = [0.0; 12];
/// p[8] = -1.0; // a costate asking for upward thrust
/// let mut u = [0.0; 4];
/// let mut scratch = [0.0; scratch_len(4)];
/// let report = fixed_point(&q, 0.0, &z, &p, &mut u, &FixedPointSettings::quadrotor(), &mut scratch)?;
/// assert_eq!(report.termination, Termination::Converged);
/// assert!(u[0] > 0.0);
/// # Ok::<(), controller_core::DimensionError>(())
/// ```
pub fn fixed_point<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &mut [S],
    settings: &FixedPointSettings<S>,
    scratch: &mut [S],
) -> Result<FixedPointReport<S>, DimensionError> {
    fixed_point_observed(
        problem,
        t,
        z,
        p,
        u,
        settings,
        StopRule::Tolerance,
        scratch,
        &mut |_| {},
    )
}

/// The fixed-point loop with a chosen stopping rule, calling `observe` after every
/// iteration with the iterate before the step, the step size and whether the step was
/// accepted. The trainer's unrolled gradient replays the loop from these records.
#[allow(clippy::too_many_arguments)]
pub fn fixed_point_observed<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &mut [S],
    settings: &FixedPointSettings<S>,
    stop: StopRule,
    scratch: &mut [S],
    observe: &mut dyn FnMut(Iterate<'_, S>),
) -> Result<FixedPointReport<S>, DimensionError> {
    let n = problem.state_dim();
    let m = problem.control_dim();
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    let need = scratch_len(m);
    if scratch.len() < need {
        return Err(DimensionError {
            what: "scratch",
            expected: need,
            found: scratch.len(),
        });
    }
    let cache_len = problem.hamiltonian_cache_len();
    if cache_len > m {
        return Err(DimensionError {
            what: "Hamiltonian cache (at most m)",
            expected: m,
            found: cache_len,
        });
    }
    let (g_u, rest) = scratch.split_at_mut(m);
    let (t_u, rest) = rest.split_at_mut(m);
    let (g_v, rest) = rest.split_at_mut(m);
    let (t_v, rest) = rest.split_at_mut(m);
    let cache = rest.get_mut(..cache_len).unwrap_or(&mut []);

    let mut alpha = settings.step_size;
    let non_finite = |u: &mut [S], alpha: S| -> Result<FixedPointReport<S>, DimensionError> {
        fallback_control(problem, u)?;
        Ok(FixedPointReport {
            termination: Termination::NonFinite,
            iterations: 0,
            residual: S::from_f64(f64::INFINITY),
            step_size: alpha,
            halvings: 0,
        })
    };
    if !settings.is_valid() || !all_finite(z) || !all_finite(p) || !t.is_finite() {
        return non_finite(u, alpha);
    }
    if !all_finite(u) {
        u.fill(S::ZERO);
    }
    // Start from a feasible point so that every iterate is in U.
    problem.project(u)?;
    // Everything of ∇_u𝓗 that does not depend on u, once per solve.
    problem.prepare_hamiltonian(t, z, p, cache)?;
    let cache = &*cache;
    let grad = |u: &[S], g: &mut [S]| -> Result<(), DimensionError> {
        if cache.is_empty() {
            problem.hamiltonian_grad_u(t, z, p, u, g)
        } else {
            problem.hamiltonian_grad_u_cached(cache, u, g)
        }
    };
    grad(u, g_u)?;
    let mut r = apply_map(problem, u, g_u, alpha, t_u)?;
    if !r.is_finite() {
        return non_finite(u, alpha);
    }

    let (max_iter, use_tol) = match stop {
        StopRule::Tolerance => (settings.max_iter, true),
        StopRule::Exactly(k) => (k, false),
    };
    let mut iterations = 0u32;
    let mut halvings = 0u32;
    let termination = loop {
        if use_tol {
            match converged(problem, u, g_u, alpha, r, settings.tol) {
                Ok(true) => break Termination::Converged,
                Ok(false) => {}
                // T(u) = u in floating point while the projected gradient is above tol:
                // no step at this or a smaller α can move u, so stop, honestly
                // unconverged. (If T(u) ≠ u the cheap residual was only rounded below
                // tol; iterate on.)
                Err(honest) if t_u == u => {
                    r = honest;
                    break Termination::IterationLimit;
                }
                Err(_) => {}
            }
        }
        if iterations >= max_iter {
            if use_tol {
                break Termination::IterationLimit;
            }
            match converged(problem, u, g_u, alpha, r, settings.tol) {
                Ok(true) => break Termination::Converged,
                Ok(false) => break Termination::IterationLimit,
                Err(honest) => {
                    r = honest;
                    break Termination::IterationLimit;
                }
            }
        }
        // Candidate v = T(u), already in t_u; its residual needs g(v).
        grad(t_u, g_v)?;
        let r_v = apply_map(problem, t_u, g_v, alpha, t_v)?;
        let finite = r_v.is_finite() && all_finite(g_v);
        let can_halve = halvings < settings.max_halvings;
        let accept = finite && (r_v < r || !can_halve);
        observe(Iterate {
            index: iterations,
            control: u,
            step_size: alpha,
            accepted: accept,
        });
        iterations += 1;
        if accept {
            u.copy_from_slice(t_u);
            g_u.copy_from_slice(g_v);
            t_u.copy_from_slice(t_v);
            r = r_v;
        } else if can_halve {
            alpha *= S::HALF;
            halvings += 1;
            r = apply_map(problem, u, g_u, alpha, t_u)?;
        } else {
            // Non-finite even at the smallest step: keep the last finite iterate.
            break Termination::NonFinite;
        }
    };
    Ok(FixedPointReport {
        termination,
        iterations,
        residual: r,
        step_size: alpha,
        halvings,
    })
}

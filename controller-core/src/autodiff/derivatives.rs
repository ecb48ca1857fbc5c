//! The derivatives of [`crate::Problem`], by forward-mode AD over the primal methods.
//!
//! Each function has the meaning, argument order and output convention of the
//! [`crate::Problem`] method of the same name, plus two arguments: `problem`, the model
//! over [`Dual<S>`] (first-order functions) or [`HyperDual<S>`] (second-order ones), and
//! `scratch`, the caller's buffers. See [the module docs](crate::autodiff) for the
//! seeds, costs and conventions.

use super::dual::{Dual, HyperDual};
use super::primal::{control_part, PrimalProblem};
use crate::problem::{check_len, DimensionError};
use crate::scalar::Real;

/// Entries each buffer of an [`AutodiffScratch`] needs for a problem with state
/// dimension `n` and control dimension `m`: `2n + m` (the lifted `z`, the lifted `u`
/// and the model's output `f`, each over the dual type). Saturates instead of
/// overflowing.
///
/// ```
/// use controller_core::autodiff::{scratch_len, AutodiffScratch, Dual, HyperDual};
///
/// // The quadrotor (n = 12, m = 4), on fixed-size storage:
/// const LEN: usize = scratch_len(12, 4);
/// let mut first = [Dual::<f32>::default(); LEN];
/// let mut second = [HyperDual::<f32>::default(); LEN];
/// let scratch = AutodiffScratch::new(&mut first, &mut second);
/// # let _ = scratch;
/// ```
pub const fn scratch_len(n: usize, m: usize) -> usize {
    n.saturating_mul(2).saturating_add(m)
}

/// The caller's working memory for the derivative functions: one buffer over
/// [`Dual<S>`] for the first-order functions and one over [`HyperDual<S>`] for the
/// second-order ones ([`hamiltonian_hess_uu`], [`hamiltonian_hess_uu_diag`],
/// [`hamiltonian_grad_u_vjp_z`]), each of at least [`scratch_len`]`(n, m)` entries
/// (longer buffers are fine; only the prefix is used). A buffer a caller never needs
/// may be empty: the functions that would use it then return a [`DimensionError`]
/// (`what` = `"scratch"` or `"second-order scratch"`).
///
/// Borrowed, so that the firmware can pass arrays (sized with the `const fn`
/// [`scratch_len`]) and the host a `Vec`. The contents need no initialisation and are
/// meaningless between calls.
#[derive(Debug)]
pub struct AutodiffScratch<'a, S> {
    first: &'a mut [Dual<S>],
    second: &'a mut [HyperDual<S>],
}

impl<'a, S: Real> AutodiffScratch<'a, S> {
    /// Both buffers.
    pub fn new(first: &'a mut [Dual<S>], second: &'a mut [HyperDual<S>]) -> Self {
        Self { first, second }
    }

    /// The first-order buffer only (the second-order functions then fail with a
    /// [`DimensionError`]).
    pub fn first_order(first: &'a mut [Dual<S>]) -> Self {
        Self {
            first,
            second: &mut [],
        }
    }

    /// The second-order buffer only (the first-order functions then fail with a
    /// [`DimensionError`]).
    pub fn second_order(second: &'a mut [HyperDual<S>]) -> Self {
        Self {
            first: &mut [],
            second,
        }
    }
}

/// The lifted z (n), the lifted u (m) and the output f (n), from the front of `buf`.
type Split<'b, T> = (&'b mut [T], &'b mut [T], &'b mut [T]);

fn split<'b, T>(
    buf: &'b mut [T],
    what: &'static str,
    n: usize,
    m: usize,
) -> Result<Split<'b, T>, DimensionError> {
    let err = DimensionError {
        what,
        expected: scratch_len(n, m),
        found: buf.len(),
    };
    let (z, rest) = buf.split_at_mut_checked(n).ok_or(err)?;
    let (u, rest) = rest.split_at_mut_checked(m).ok_or(err)?;
    let (f, _) = rest.split_at_mut_checked(n).ok_or(err)?;
    Ok((z, u, f))
}

/// Every entry a constant (tangent 0).
fn lift<S: Real>(dst: &mut [Dual<S>], src: &[S]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = Dual::constant(s);
    }
}

/// Every entry a constant (all three infinitesimal parts 0).
fn lift2<S: Real>(dst: &mut [HyperDual<S>], src: &[S]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = Dual::constant(Dual::constant(s));
    }
}

/// Sets the tangent of `x[i]`.
#[inline]
fn seed<S: Real>(x: &mut [Dual<S>], i: usize, tangent: S) {
    if let Some(xi) = x.get_mut(i) {
        xi.tangent = tangent;
    }
}

/// Sets the ε₁ (inner) part of `x[i]`.
#[inline]
fn seed_inner<S: Real>(x: &mut [HyperDual<S>], i: usize, tangent: S) {
    if let Some(xi) = x.get_mut(i) {
        xi.value.tangent = tangent;
    }
}

/// Sets the ε₂ (outer) part of `x[i]`.
#[inline]
fn seed_outer<S: Real>(x: &mut [HyperDual<S>], i: usize, tangent: S) {
    if let Some(xi) = x.get_mut(i) {
        xi.tangent.value = tangent;
    }
}

/// `⟨c, ḟ⟩`: the tangents of `f` against the constants `c`.
#[inline]
fn dot_tangent<S: Real>(c: &[S], f: &[Dual<S>]) -> S {
    c.iter()
        .zip(f)
        .fold(S::ZERO, |acc, (&ci, fi)| acc + ci * fi.tangent)
}

/// `⟨c, f_{ε₁ε₂}⟩`: the mixed second-order parts of `f` against the constants `c`.
#[inline]
fn dot_mixed<S: Real>(c: &[S], f: &[HyperDual<S>]) -> S {
    c.iter()
        .zip(f)
        .fold(S::ZERO, |acc, (&ci, fi)| acc + ci * fi.tangent.tangent)
}

/// `(∂_z f)ᵀ λ` into `out` (length n), as [`crate::TrainingProblem::dynamics_vjp_z`].
///
/// Seed z_i (tangent e_i): f's tangent is the column ∂f/∂z_i, and
/// `out_i = ⟨λ, ∂f/∂z_i⟩`. Cost: n evaluations of f over `Dual<S>`. First-order
/// scratch.
pub fn dynamics_vjp_z<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    lambda: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("lambda", lambda, n)?;
    check_len("out", out, n)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    for (i, o) in out.iter_mut().enumerate() {
        seed(zd, i, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        seed(zd, i, S::ZERO);
        *o = dot_tangent(lambda, fd);
    }
    Ok(())
}

/// `(∂_u f)ᵀ λ` into `out` (length m), as [`crate::TrainingProblem::dynamics_vjp_u`].
///
/// Seed u_j: `out_j = ⟨λ, ∂f/∂u_j⟩`. Cost: m evaluations of f over `Dual<S>`.
/// First-order scratch.
pub fn dynamics_vjp_u<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    lambda: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("lambda", lambda, n)?;
    check_len("out", out, m)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    for (j, o) in out.iter_mut().enumerate() {
        seed(ud, j, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        seed(ud, j, S::ZERO);
        *o = dot_tangent(lambda, fd);
    }
    Ok(())
}

/// `(∂_u f) w` into `out` (length n), as [`crate::TrainingProblem::dynamics_jvp_u`].
///
/// Seed u along w (tangent w): f's tangent is the directional derivative `(∂_u f) w`.
/// Cost: one evaluation of f over `Dual<S>`. First-order scratch.
pub fn dynamics_jvp_u<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    w: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("w", w, m)?;
    check_len("out", out, n)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    for ((d, &uj), &wj) in ud.iter_mut().zip(u).zip(w) {
        *d = Dual::new(uj, wj);
    }
    problem.dynamics(Dual::constant(t), zd, ud, fd)?;
    for (o, fi) in out.iter_mut().zip(fd.iter()) {
        *o = fi.tangent;
    }
    Ok(())
}

/// `∇_z L` into `out` (length n), as [`crate::TrainingProblem::running_cost_grad_z`].
///
/// Seed z_i: `out_i` is L's tangent. Cost: n evaluations of L over `Dual<S>`.
/// First-order scratch.
pub fn running_cost_grad_z<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    running_cost_with_grad_z(problem, t, z, u, out, scratch).map(|_| ())
}

/// `L(t, z, u)`, with `∇_z L` written into `out` (length n), as
/// [`crate::TrainingProblem::running_cost_with_grad_z`].
///
/// The passes of [`running_cost_grad_z`]; every pass computes L's value too (a dual
/// number's value never depends on its tangent, and each operation computes it as `S`
/// does), so the value is that of the first pass: the bits of
/// [`crate::Problem::running_cost`] over `S` of the same generic code. Cost: n
/// evaluations of L over `Dual<S>` (one when n = 0). First-order scratch.
pub fn running_cost_with_grad_z<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<S, DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("out", out, n)?;
    let (zd, ud, _) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    let mut value = None;
    for (i, o) in out.iter_mut().enumerate() {
        seed(zd, i, S::ONE);
        let l = problem.running_cost(t, zd, ud)?;
        seed(zd, i, S::ZERO);
        *o = l.tangent;
        value.get_or_insert(l.value);
    }
    match value {
        Some(v) => Ok(v),
        None => Ok(problem.running_cost(t, zd, ud)?.value),
    }
}

/// `∇_u L` into `out` (length m), as [`crate::TrainingProblem::running_cost_grad_u`].
///
/// Seed u_j: `out_j` is L's tangent. Cost: m evaluations of L over `Dual<S>`.
/// First-order scratch.
pub fn running_cost_grad_u<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zd, ud, _) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    for (j, o) in out.iter_mut().enumerate() {
        seed(ud, j, S::ONE);
        let l = control_part(problem, t, zd, ud)?;
        seed(ud, j, S::ZERO);
        *o = l.tangent;
    }
    Ok(())
}

/// `∇G` into `out` (length n), as [`crate::TrainingProblem::terminal_cost_grad`].
///
/// Seed z_i: `out_i` is G's tangent. Cost: n evaluations of G over `Dual<S>`.
/// First-order scratch (it uses the first n entries, but checks for
/// [`scratch_len`]`(n, m)` as every function does).
pub fn terminal_cost_grad<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    z: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("out", out, n)?;
    let (zd, _, _) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    for (i, o) in out.iter_mut().enumerate() {
        seed(zd, i, S::ONE);
        let g = problem.terminal_cost(zd)?;
        seed(zd, i, S::ZERO);
        *o = g.tangent;
    }
    Ok(())
}

/// `g = ∇_u𝓗 = −(∂_u f)ᵀ p − ∇_u L` into `out` (length m), as
/// [`crate::Problem::hamiltonian_grad_u`].
///
/// Seed u_j: one pass gives both ∂f/∂u_j (f's tangent) and ∂L/∂u_j (L's), so
/// `g_j = −⟨p, ∂f/∂u_j⟩ − ∂L/∂u_j`. Cost: m evaluations of f and of L over `Dual<S>`.
/// First-order scratch.
///
/// With `p = λ` this is −((∂_u f)ᵀλ + ∇_u L), the adjoint's control cotangent ū/h, in
/// the same m passes.
pub fn hamiltonian_grad_u<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    for (j, o) in out.iter_mut().enumerate() {
        seed(ud, j, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        let l = control_part(problem, t, zd, ud)?;
        seed(ud, j, S::ZERO);
        *o = -dot_tangent(p, fd) - l.tangent;
    }
    Ok(())
}

/// `(∂_z f)ᵀ λ` into `vjp` and `∇_z L` into `grad` (both length n), returning
/// `L(t, z, u)`: [`dynamics_vjp_z`] and [`running_cost_with_grad_z`] in one set of
/// passes, the state terms of the adjoint step λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} +
/// ∇_z L] (docs/method.md).
///
/// Seed z_i: one pass gives ∂f/∂z_i and ∂L/∂z_i. Cost: n evaluations of f and of L
/// over `Dual<S>` (the two functions separately: n of f plus n of L, and the same
/// number of seedings, liftings and calls). The outputs are those of the two
/// functions, bit for bit. First-order scratch.
#[allow(clippy::too_many_arguments)]
pub fn dynamics_vjp_z_and_running_cost_grad_z<S: Real, P: PrimalProblem<Dual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    lambda: &[S],
    vjp: &mut [S],
    grad: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<S, DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("lambda", lambda, n)?;
    check_len("vjp", vjp, n)?;
    check_len("grad", grad, n)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    lift(zd, z);
    lift(ud, u);
    let t = Dual::constant(t);
    let mut value = None;
    for (i, (v, g)) in vjp.iter_mut().zip(grad.iter_mut()).enumerate() {
        seed(zd, i, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        let l = problem.running_cost(t, zd, ud)?;
        seed(zd, i, S::ZERO);
        *v = dot_tangent(lambda, fd);
        *g = l.tangent;
        value.get_or_insert(l.value);
    }
    match value {
        Some(v) => Ok(v),
        None => Ok(problem.running_cost(t, zd, ud)?.value),
    }
}

/// `∂_u g = ∇²_uu𝓗` into `out` (m × m, row-major), as
/// [`crate::TrainingProblem::hamiltonian_hess_uu`].
///
/// Hyper-dual seeds ε₁ on u_j and ε₂ on u_k (j ≤ k): the ε₁ε₂ part of
/// 𝓗 = −⟨p, f⟩ − L is `∂²𝓗/∂u_j∂u_k`, i.e. `−⟨p, f_{ε₁ε₂}⟩ − L_{ε₁ε₂}`. The Hessian
/// is symmetric, so each pair is evaluated once and written to (j, k) and (k, j) (the
/// output is exactly symmetric). Cost: m(m + 1)/2 evaluations of f and of L over
/// `HyperDual<S>`, whatever [`PrimalProblem::hessian_is_diagonal`] says (the function
/// does not trust a claim it can compute; use [`hamiltonian_hess_uu_diag`] for a
/// diagonal Hessian). Second-order scratch.
pub fn hamiltonian_hess_uu<S: Real, P: PrimalProblem<HyperDual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m.saturating_mul(m))?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    lift2(zh, z);
    lift2(uh, u);
    let t = Dual::constant(Dual::constant(t));
    for j in 0..m {
        for k in j..m {
            seed_inner(uh, j, S::ONE);
            seed_outer(uh, k, S::ONE);
            problem.dynamics(t, zh, uh, fh)?;
            let l = control_part(problem, t, zh, uh)?;
            seed_inner(uh, j, S::ZERO);
            seed_outer(uh, k, S::ZERO);
            let h = -dot_mixed(p, fh) - l.tangent.tangent;
            for idx in [j * m + k, k * m + j] {
                if let Some(o) = out.get_mut(idx) {
                    *o = h;
                }
            }
        }
    }
    Ok(())
}

/// The diagonal of `∇²_uu𝓗` into `out` (length m), as
/// [`crate::Problem::hamiltonian_hess_uu_diag`].
///
/// Hyper-dual seeds ε₁ = ε₂ on u_j: the ε₁ε₂ part of 𝓗 is `∂²𝓗/∂u_j²`. Cost: m
/// evaluations of f and of L over `HyperDual<S>`. Second-order scratch.
pub fn hamiltonian_hess_uu_diag<S: Real, P: PrimalProblem<HyperDual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    lift2(zh, z);
    lift2(uh, u);
    let t = Dual::constant(Dual::constant(t));
    for (j, o) in out.iter_mut().enumerate() {
        seed_inner(uh, j, S::ONE);
        seed_outer(uh, j, S::ONE);
        problem.dynamics(t, zh, uh, fh)?;
        let l = control_part(problem, t, zh, uh)?;
        seed_inner(uh, j, S::ZERO);
        seed_outer(uh, j, S::ZERO);
        *o = -dot_mixed(p, fh) - l.tangent.tangent;
    }
    Ok(())
}

/// `(∂_z g)ᵀ w` into `out` (length n), g = ∇_u𝓗 at (t, z, p, u) with p held fixed, as
/// [`crate::TrainingProblem::hamiltonian_grad_u_vjp_z`].
///
/// `((∂_z g)ᵀ w)_i = Σ_j w_j ∂²𝓗/∂u_j∂z_i`: a mixed second derivative of 𝓗, one
/// direction along w in u, the other along e_i in z. Hyper-dual seeds ε₁ along w in u
/// (set once) and ε₂ on z_i: `out_i = −⟨p, f_{ε₁ε₂}⟩ − L_{ε₁ε₂}`. Cost: n evaluations
/// of f and of L over `HyperDual<S>`. Second-order scratch.
#[allow(clippy::too_many_arguments)]
pub fn hamiltonian_grad_u_vjp_z<S: Real, P: PrimalProblem<HyperDual<S>> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    w: &[S],
    out: &mut [S],
    scratch: &mut AutodiffScratch<'_, S>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("w", w, m)?;
    check_len("out", out, n)?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    lift2(zh, z);
    for ((d, &uj), &wj) in uh.iter_mut().zip(u).zip(w) {
        *d = HyperDual::hyper(uj, wj, S::ZERO, S::ZERO);
    }
    let t = Dual::constant(Dual::constant(t));
    for (i, o) in out.iter_mut().enumerate() {
        seed_outer(zh, i, S::ONE);
        problem.dynamics(t, zh, uh, fh)?;
        let l = control_part(problem, t, zh, uh)?;
        seed_outer(zh, i, S::ZERO);
        *o = -dot_mixed(p, fh) - l.tangent.tangent;
    }
    Ok(())
}

//! The derivatives of [`crate::Problem`] in vector mode: up to `K` seeds per model pass
//! over [`DualN`].
//!
//! Each function has the meaning, argument order, output convention and errors of the
//! function of the same name in [`crate::autodiff`], and the same results (each lane of
//! a [`DualN`] is the [`Dual`] of its seed, and the outputs are read in
//! the same order, so they agree bit for bit wherever they are finite, but for the sign
//! of a zero; [`DualN`] says where constants differ), except
//! [`hamiltonian_hess_uu_row_sums`], which has no scalar counterpart. What changes is the cost: a function that seeds `c` inputs (n for
//! ∂_z, m for ∂_u) makes ⌈c / K⌉ passes instead of `c`, and every value (with its
//! `sin`, `exp`, …) is computed once per pass for all of its lanes. `problem` is the
//! model over [`DualN`]`<S, K>` (first-order functions) or [`DualN`]`<Dual<S>, K>`
//! (second-order ones), and `scratch` a [`LaneScratch`].

use super::dual::Dual;
use super::dual_n::DualN;
use super::primal::{control_part, PrimalProblem};
use super::scratch_len;
use crate::problem::{check_len, DimensionError};
use crate::scalar::Real;

/// The second-order lane type: an inner infinitesimal ε (in every [`Dual`]) and `K`
/// outer lanes. Lane k's ε part is the mixed second derivative along ε and lane k, the
/// ε₁ε₂ part of a [`HyperDual`](super::HyperDual).
pub type HyperDualN<S, const K: usize> = DualN<Dual<S>, K>;

/// The ε part of a lane of a [`HyperDualN`].
#[inline]
fn eps<S: Real>(x: Dual<S>) -> S {
    x.tangent
}

/// The caller's working memory for the functions of this module: one buffer over
/// [`DualN`]`<S, K>` for the first-order functions and one over [`HyperDualN`]`<S, K>`
/// for the second-order ones, each of at least [`scratch_len`]`(n, m)` entries, with
/// the conventions of [`AutodiffScratch`](super::AutodiffScratch) (an empty buffer
/// makes the functions that need it fail with `what` = `"scratch"` or
/// `"second-order scratch"`).
#[derive(Debug)]
pub struct LaneScratch<'a, S, const K: usize> {
    first: &'a mut [DualN<S, K>],
    second: &'a mut [HyperDualN<S, K>],
}

impl<'a, S: Real, const K: usize> LaneScratch<'a, S, K> {
    /// Both buffers.
    pub fn new(first: &'a mut [DualN<S, K>], second: &'a mut [HyperDualN<S, K>]) -> Self {
        Self { first, second }
    }

    /// The first-order buffer only.
    pub fn first_order(first: &'a mut [DualN<S, K>]) -> Self {
        Self {
            first,
            second: &mut [],
        }
    }

    /// The second-order buffer only.
    pub fn second_order(second: &'a mut [HyperDualN<S, K>]) -> Self {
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

/// `K = 0` carries no tangent: an error, not an endless loop.
fn check_lanes<const K: usize>() -> Result<(), DimensionError> {
    if K == 0 {
        Err(DimensionError {
            what: "lanes (K)",
            expected: 1,
            found: 0,
        })
    } else {
        Ok(())
    }
}

/// The starts of the passes over `c` seeds, `K` at a time.
fn passes<const K: usize>(c: usize) -> impl Iterator<Item = usize> {
    (0..c).step_by(K.max(1))
}

/// Every entry a constant.
fn lift<T: Real, const K: usize>(dst: &mut [DualN<T, K>], src: &[T]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = DualN::constant(s);
    }
}

/// Every entry a constant, over [`Dual`].
fn lift2<S: Real, const K: usize>(dst: &mut [HyperDualN<S, K>], src: &[S]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = DualN::constant(Dual::constant(s));
    }
}

/// Sets lane k of `x[start + k]` to `tangent`, for k < K (every input of a pass is a
/// constant but its seeds: seeding 0 makes it a constant again).
#[inline]
fn seed<T: Real, const K: usize>(x: &mut [DualN<T, K>], start: usize, tangent: T) {
    for (k, xi) in x.iter_mut().skip(start).take(K).enumerate() {
        if tangent == T::ZERO {
            *xi = DualN::constant(xi.value);
        } else {
            xi.set_lane(k, tangent);
        }
    }
}

/// Lane `k` of `x`.
#[inline]
fn lane<T: Real, const K: usize>(x: &DualN<T, K>, k: usize) -> T {
    x.tangent.get(k).copied().unwrap_or(T::ZERO)
}

/// `⟨c, ḟ⟩` of lane `k` (the fold of [`Dual`]'s `dot_tangent`).
#[inline]
fn dot_lane<S: Real, const K: usize>(c: &[S], f: &[DualN<S, K>], k: usize) -> S {
    c.iter()
        .zip(f)
        .fold(S::ZERO, |acc, (&ci, fi)| acc + ci * lane(fi, k))
}

/// `⟨c, f_{εε_k}⟩` of lane `k` (the fold of the hyper-dual `dot_mixed`).
#[inline]
fn dot_mixed_lane<S: Real, const K: usize>(c: &[S], f: &[HyperDualN<S, K>], k: usize) -> S {
    c.iter()
        .zip(f)
        .fold(S::ZERO, |acc, (&ci, fi)| acc + ci * eps(lane(fi, k)))
}

/// The output slots of the pass starting at `start`, with their lanes.
#[inline]
fn slots<T, const K: usize>(out: &mut [T], start: usize) -> impl Iterator<Item = (usize, &mut T)> {
    out.iter_mut().skip(start).take(K).enumerate()
}

/// `(∂_z f)ᵀ λ` into `out`, as [`super::dynamics_vjp_z`]: ⌈n / K⌉ evaluations of f.
pub fn dynamics_vjp_z<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    lambda: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("lambda", lambda, n)?;
    check_len("out", out, n)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    lift(ud, u);
    let t = DualN::constant(t);
    for start in passes::<K>(n) {
        seed(zd, start, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        seed(zd, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = dot_lane(lambda, fd, k);
        }
    }
    Ok(())
}

/// `(∂_u f)ᵀ λ` into `out`, as [`super::dynamics_vjp_u`]: ⌈m / K⌉ evaluations of f.
pub fn dynamics_vjp_u<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    lambda: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("lambda", lambda, n)?;
    check_len("out", out, m)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    lift(ud, u);
    let t = DualN::constant(t);
    for start in passes::<K>(m) {
        seed(ud, start, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        seed(ud, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = dot_lane(lambda, fd, k);
        }
    }
    Ok(())
}

/// `L(t, z, u)` with `∇_z L` into `out`, as [`super::running_cost_with_grad_z`]:
/// ⌈n / K⌉ evaluations of L (one when n = 0).
pub fn running_cost_with_grad_z<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<S, DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("out", out, n)?;
    let (zd, ud, _) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    lift(ud, u);
    let t = DualN::constant(t);
    let mut value = None;
    for start in passes::<K>(n) {
        seed(zd, start, S::ONE);
        let l = problem.running_cost(t, zd, ud)?;
        seed(zd, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = lane(&l, k);
        }
        value.get_or_insert(l.value);
    }
    match value {
        Some(v) => Ok(v),
        None => Ok(problem.running_cost(t, zd, ud)?.value),
    }
}

/// `∇_z L` into `out`, as [`super::running_cost_grad_z`]: ⌈n / K⌉ evaluations of L.
pub fn running_cost_grad_z<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    running_cost_with_grad_z(problem, t, z, u, out, scratch).map(|_| ())
}

/// `∇_u L` into `out`, as [`super::running_cost_grad_u`]: ⌈m / K⌉ evaluations of L.
pub fn running_cost_grad_u<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zd, ud, _) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    lift(ud, u);
    let t = DualN::constant(t);
    for start in passes::<K>(m) {
        seed(ud, start, S::ONE);
        let l = control_part(problem, t, zd, ud)?;
        seed(ud, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = lane(&l, k);
        }
    }
    Ok(())
}

/// `∇G` into `out`, as [`super::terminal_cost_grad`]: ⌈n / K⌉ evaluations of G.
pub fn terminal_cost_grad<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    z: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("out", out, n)?;
    let (zd, _, _) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    for start in passes::<K>(n) {
        seed(zd, start, S::ONE);
        let g = problem.terminal_cost(zd)?;
        seed(zd, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = lane(&g, k);
        }
    }
    Ok(())
}

/// `g = ∇_u𝓗` into `out`, as [`super::hamiltonian_grad_u`]: ⌈m / K⌉ evaluations of
/// f and of L.
pub fn hamiltonian_grad_u<S: Real, P: PrimalProblem<DualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zd, ud, fd) = split(scratch.first, "scratch", n, m)?;
    check_lanes::<K>()?;
    lift(zd, z);
    lift(ud, u);
    let t = DualN::constant(t);
    for start in passes::<K>(m) {
        seed(ud, start, S::ONE);
        problem.dynamics(t, zd, ud, fd)?;
        let l = control_part(problem, t, zd, ud)?;
        seed(ud, start, S::ZERO);
        for (k, o) in slots::<_, K>(out, start) {
            *o = -dot_lane(p, fd, k) - lane(&l, k);
        }
    }
    Ok(())
}

/// `(∂_z g)ᵀ w` into `out`, as [`super::hamiltonian_grad_u_vjp_z`]: the inner ε along
/// w in u (set once), the lanes on z; ⌈n / K⌉ evaluations of f and of L over
/// [`HyperDualN`].
#[allow(clippy::too_many_arguments)]
pub fn hamiltonian_grad_u_vjp_z<
    S: Real,
    P: PrimalProblem<HyperDualN<S, K>> + ?Sized,
    const K: usize,
>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    w: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("w", w, m)?;
    check_len("out", out, n)?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    check_lanes::<K>()?;
    lift2(zh, z);
    for ((d, &uj), &wj) in uh.iter_mut().zip(u).zip(w) {
        *d = DualN::constant(Dual::new(uj, wj));
    }
    let t = DualN::constant(Dual::constant(t));
    for start in passes::<K>(n) {
        seed(zh, start, Dual::constant(S::ONE));
        problem.dynamics(t, zh, uh, fh)?;
        let l = control_part(problem, t, zh, uh)?;
        seed(zh, start, Dual::constant(S::ZERO));
        for (k, o) in slots::<_, K>(out, start) {
            *o = -dot_mixed_lane(p, fh, k) - eps(lane(&l, k));
        }
    }
    Ok(())
}

/// `∇²_uu𝓗` into `out` (m × m, row-major), as [`super::hamiltonian_hess_uu`]: for each
/// row j, the inner ε on u_j and the lanes on u_k, k ≥ j (each entry computed once and
/// written to (j, k) and (k, j)); Σ_j ⌈(m − j) / K⌉ evaluations of f and of L over
/// [`HyperDualN`] (m when m ≤ K).
pub fn hamiltonian_hess_uu<S: Real, P: PrimalProblem<HyperDualN<S, K>> + ?Sized, const K: usize>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m.saturating_mul(m))?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    check_lanes::<K>()?;
    lift2(zh, z);
    lift2(uh, u);
    let t = DualN::constant(Dual::constant(t));
    for j in 0..m {
        if let Some(x) = uh.get_mut(j) {
            x.value.tangent = S::ONE;
        }
        for start in (j..m).step_by(K.max(1)) {
            seed(uh, start, Dual::constant(S::ONE));
            problem.dynamics(t, zh, uh, fh)?;
            let l = control_part(problem, t, zh, uh)?;
            seed(uh, start, Dual::constant(S::ZERO));
            for (k, _) in (start..m).take(K).enumerate() {
                let h = -dot_mixed_lane(p, fh, k) - eps(lane(&l, k));
                let col = start + k;
                for idx in [j * m + col, col * m + j] {
                    if let Some(o) = out.get_mut(idx) {
                        *o = h;
                    }
                }
            }
        }
        if let Some(x) = uh.get_mut(j) {
            x.value.tangent = S::ZERO;
        }
    }
    Ok(())
}

/// The row sums `H 1` of `H = ∇²_uu𝓗` into `out` (length m): the inner ε along the
/// ones vector in u, the lanes on u_k, so that lane k reads Σ_j ∂²𝓗/∂u_j∂u_k;
/// ⌈m / K⌉ evaluations of f and of L over [`HyperDualN`].
///
/// **Where H is diagonal this is its diagonal**,
/// [`hamiltonian_hess_uu_diag`](super::hamiltonian_hess_uu_diag), at the cost of one
/// pass (m ≤ K) instead of m: what [`Autodiff`](super::Autodiff) computes for a model
/// whose [`PrimalProblem::hessian_is_diagonal`] is `true` (the claim the trainer
/// already relies on). In a model whose controls are separate in the code (no
/// operation mixes two controls, as in the bicycles) every off-diagonal term is an
/// exact zero and the result is the diagonal bit for bit; where the code mixes
/// controls that only cancel mathematically, the sums carry their rounding.
pub fn hamiltonian_hess_uu_row_sums<
    S: Real,
    P: PrimalProblem<HyperDualN<S, K>> + ?Sized,
    const K: usize,
>(
    problem: &P,
    t: S,
    z: &[S],
    p: &[S],
    u: &[S],
    out: &mut [S],
    scratch: &mut LaneScratch<'_, S, K>,
) -> Result<(), DimensionError> {
    let (n, m) = (problem.state_dim(), problem.control_dim());
    check_len("z", z, n)?;
    check_len("p", p, n)?;
    check_len("u", u, m)?;
    check_len("out", out, m)?;
    let (zh, uh, fh) = split(scratch.second, "second-order scratch", n, m)?;
    check_lanes::<K>()?;
    lift2(zh, z);
    for (d, &uj) in uh.iter_mut().zip(u) {
        *d = DualN::constant(Dual::variable(uj));
    }
    let t = DualN::constant(Dual::constant(t));
    for start in passes::<K>(m) {
        seed(uh, start, Dual::constant(S::ONE));
        problem.dynamics(t, zh, uh, fh)?;
        let l = control_part(problem, t, zh, uh)?;
        seed(uh, start, Dual::constant(S::ZERO));
        for (k, o) in slots::<_, K>(out, start) {
            *o = -dot_mixed_lane(p, fh, k) - eps(lane(&l, k));
        }
    }
    Ok(())
}

//! The per-mode contributions of one (sample, step) to the adjoint.
//!
//! Given ū, the cotangent of u_k, each mode computes the cotangent w that one
//! application of the map receives; `add_map_vjp` pushes it through g (λ_k += (∂_z g)ᵀ w,
//! p̄ −= (∂_u f) w): once at u*_k for jfb, jfb-diag and implicit (the adjoint does it),
//! once per recorded iteration for unrolled and jfb-k (done here). F is the set of free
//! coordinates (D_jj = 1, see `map.rs`).
//!
//! ```text
//! jfb, jfb-diag   w = s ∘ D ū                 at u*_k, D from u*_k + s ∘ g(u*_k)
//!                 (s ≡ α_k: the paper's jfb; s_j = 1/|∂_u g_jj|: jfb-diag)
//! implicit        (∂_u g − λI)_FFᵀ w_F = −ū_F,   w = 0 off F    (λ = --damping, 0 = exact)
//! unrolled, jfb-k for j = K−1 … 0 over the accepted recorded steps, ū^K = ū:
//!                 v_j = D_j ū^{j+1},   ū^j = v_j + α_j (∂_u g(u^j))ᵀ v_j,
//!                 λ_k += α_j (∂_z g(u^j))ᵀ v_j,   p̄ −= α_j (∂_u f(u^j)) v_j
//!                 (a rejected step is the identity; once v_j = 0 every earlier one is)
//! ```
//!
//! jfb is the exact gradient of the jfb loss (the fixed points frozen,
//! `frozen.rs`); implicit is the implicit-function-theorem gradient of the loss with
//! u_k = u*_k; unrolled the exact gradient of K iterations from 0, jfb-k of K iterations
//! from u*_k.

use controller_core::TrainingProblem;

use super::super::linalg::solve_in_place;
use super::super::{Counters, EngineError};
use super::map::{add_map_vjp, free_mask, hessian_t_times, scaled_step, unprojected};
use super::tape::{Tape, Work};

/// The point (t_k, z_k, p_k) of one sample at which the map is differentiated.
#[derive(Clone, Copy)]
pub(super) struct At<'a> {
    pub(super) t: f64,
    pub(super) z: &'a [f64],
    pub(super) p: &'a [f64],
}

/// jfb and jfb-diag: `wk.w ← s ∘ D ū` at u* (ū in `wk.ubar`).
pub(super) fn jfb<P: TrainingProblem<f64>>(
    problem: &P,
    at: At<'_>,
    ustar: &[f64],
    s: &[f64],
    wk: &mut Work,
) -> Result<(), EngineError> {
    let At { t, z, p } = at;
    // w = s ∘ D ū, D from u* + s ∘ g(u*) (s ≡ α for the paper's jfb).
    problem.hamiltonian_grad_u(t, z, p, ustar, &mut wk.g)?;
    scaled_step(ustar, &wk.g, s, &mut wk.x);
    free_mask(problem, &wk.x, &mut wk.mask);
    for (((w, &ub), &free), &sj) in wk.w.iter_mut().zip(&wk.ubar).zip(&wk.mask).zip(s) {
        *w = if free { sj * ub } else { 0.0 };
    }
    Ok(())
}

/// implicit: `wk.w ← w` with (∂_u g − λI)_FFᵀ w_F = −ū_F and w = 0 on the active
/// coordinates, at u* (ū in `wk.ubar`). A singular system leaves w = 0 (on the
/// coordinates concerned, for a diagonal Hessian) and is counted.
#[allow(clippy::too_many_arguments)]
pub(super) fn implicit<P: TrainingProblem<f64>>(
    problem: &P,
    at: At<'_>,
    ustar: &[f64],
    alpha: f64,
    damping: f64,
    wk: &mut Work,
    counters: &mut Counters,
) -> Result<(), EngineError> {
    let At { t, z, p } = at;
    let m = ustar.len();
    let diagonal = problem.hessian_is_diagonal();
    // (∂_u g)_FFᵀ w_F = −ū_F, w = 0 on the active coordinates.
    problem.hamiltonian_grad_u(t, z, p, ustar, &mut wk.g)?;
    unprojected(ustar, &wk.g, alpha, &mut wk.x);
    free_mask(problem, &wk.x, &mut wk.mask);
    wk.w.fill(0.0);
    if diagonal {
        problem.hamiltonian_hess_uu_diag(t, z, p, ustar, &mut wk.hv)?;
        for (((w, &ub), &free), &d) in wk.w.iter_mut().zip(&wk.ubar).zip(&wk.mask).zip(&wk.hv) {
            if free {
                let x = -ub / (d - damping);
                if x.is_finite() {
                    *w = x;
                } else {
                    counters.singular_systems += 1;
                }
            }
        }
    } else {
        problem.hamiltonian_hess_uu(t, z, p, ustar, &mut wk.hess)?;
        let mut nf = 0;
        for (j, &free) in wk.mask.iter().enumerate() {
            if free {
                wk.free[nf] = j;
                nf += 1;
            }
        }
        let free = &wk.free[..nf];
        for (a, &fa) in free.iter().enumerate() {
            for (c, &fc) in free.iter().enumerate() {
                // Row a of (∂_u g)ᵀ restricted to F.
                wk.lu[a * nf + c] = wk.hess[fc * m + fa];
            }
            wk.lu[a * nf + a] -= damping;
            wk.tm[a] = -wk.ubar[fa];
        }
        match solve_in_place(&mut wk.lu[..nf * nf], nf, &mut wk.tm[..nf]) {
            Ok(()) => {
                for (a, &fa) in free.iter().enumerate() {
                    wk.w[fa] = wk.tm[a];
                }
            }
            Err(_) => counters.singular_systems += 1,
        }
    }
    Ok(())
}

/// unrolled and jfb-k: back through sample b's recorded iterations at step k, each
/// accepted one pushed through the map (λ in `wk.lam_new`, and `pbar`). Returns the work
/// units (the number of recorded iterations).
pub(super) fn unrolled<P: TrainingProblem<f64>>(
    problem: &P,
    at: At<'_>,
    tape: &Tape,
    k: usize,
    b: usize,
    wk: &mut Work,
    pbar: &mut [f64],
) -> Result<u64, EngineError> {
    let At { t, z, p } = at;
    let (m, i) = (tape.m, tape.idx(k, b));
    // Back through the recorded iterations; wk.tm carries ū^{j+1}.
    wk.tm.copy_from_slice(&wk.ubar);
    let ir = tape.iters(k, b);
    let count = tape.it_count[i] as usize;
    for j in (0..count).rev() {
        if !tape.it_accepted[ir.start + j] {
            continue; // u^{j+1} = u^j: the identity.
        }
        let uj = &tape.it_u[(ir.start + j) * m..(ir.start + j + 1) * m];
        let aj = tape.it_alpha[ir.start + j];
        problem.hamiltonian_grad_u(t, z, p, uj, &mut wk.g)?;
        unprojected(uj, &wk.g, aj, &mut wk.x);
        free_mask(problem, &wk.x, &mut wk.mask);
        let mut any = false;
        for ((w, &ub), &free) in wk.w.iter_mut().zip(&wk.tm).zip(&wk.mask) {
            *w = if free { ub } else { 0.0 };
            any |= *w != 0.0;
        }
        if !any {
            // ū^j = 0, and so is every earlier cotangent.
            break;
        }
        add_map_vjp(
            problem,
            t,
            z,
            p,
            uj,
            &wk.w,
            aj,
            &mut wk.tn,
            &mut wk.lam_new,
            pbar,
        )?;
        hessian_t_times(problem, t, z, p, uj, &wk.w, &mut wk.hess, &mut wk.hv)?;
        for ((ub, &v), &hv) in wk.tm.iter_mut().zip(&wk.w).zip(&wk.hv) {
            *ub = v + aj * hv;
        }
    }
    Ok(count as u64)
}

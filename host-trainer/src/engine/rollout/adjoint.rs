//! The discrete adjoint of one chunk: the reverse sweep over a recorded [`Tape`].
//!
//! With λ_nt = ∇G(z_nt) and, for k = nt−1 … 0, at (t_k, z_k, u_k):
//!
//! ```text
//! ū   = h[(∂_u f)ᵀλ_{k+1} + ∇_u L]          the cotangent of u_k
//! λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} + ∇_z L]
//! ```
//!
//! The gradient mode decides how ū reaches z_k and p_k through the solve (`modes.rs`):
//! each adds its (∂_z g)ᵀ w terms to λ_k and its −(∂_u f) w terms to p̄, the cotangent of
//! p_k = ∇_zφ_θ(t_k, z_k). One batched second-order pass then takes p̄ to θ and z:
//!
//! ```text
//! θ̄  += ∇_θ Σ_b ⟨p̄_b, ∇_zφ_θ(t_k, z_k,b)⟩,   λ_k += ∇²_zzφ · p̄
//! ```

use controller_core::TrainingProblem;

use super::super::{Counters, Engine, EngineError, GradientMode};
use super::map::add_map_vjp;
use super::modes::{self, At};
use super::tape::{Dims, Scratch, Tape};
use crate::network::NetworkWorkspace;

/// The reverse sweep of one chunk over a recorded tape; adds ∇_θ Σ_b J_b to `grad` and
/// returns the running costs L_k,b it evaluated on the way (nt × bc, step-major), from
/// which [`super::forward::total_costs`] forms J.
pub(super) fn reverse<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    dims: Dims,
    tape: &Tape,
    ws: &mut NetworkWorkspace,
    sc: &mut Scratch,
    grad: &mut [f64],
    counters: &mut Counters,
) -> Result<Vec<f64>, EngineError> {
    let problem = eng.problem;
    let mode = eng.config.mode;
    let Dims { nt, h, bc, n, .. } = dims;
    let damping = eng.config.damping;
    let mut running = vec![0.0; nt * bc];

    // λ_nt = ∇G(z_nt).
    let zr = tape.z_range(nt);
    for (zb, lb) in tape.z[zr]
        .chunks_exact(n)
        .zip(sc.lambda.chunks_exact_mut(n))
    {
        problem.terminal_cost_grad(zb, lb)?;
    }

    for k in (0..nt).rev() {
        let t = k as f64 * h;
        sc.times.fill(t);
        let (zr, pr) = (tape.z_range(k), tape.p_range(k));
        for b in 0..bc {
            let z = &tape.z[zr.start + b * n..zr.start + (b + 1) * n];
            let p = &tape.p[pr.start + b * n..pr.start + (b + 1) * n];
            let (cr, i) = (tape.ctl(k, b), tape.idx(k, b));
            let u = &tape.u[cr.clone()];
            let ustar = &tape.ustar[cr.clone()];
            let lam = &mut sc.lambda[b * n..(b + 1) * n];
            let pbar = &mut sc.pbar[b * n..(b + 1) * n];
            let wk = &mut sc.work;

            // ū = h[(∂_u f)ᵀλ_{k+1} + ∇_u L],  λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} + ∇_z L].
            problem.dynamics_vjp_u(t, z, u, lam, &mut wk.ubar)?;
            problem.running_cost_grad_u(t, z, u, &mut wk.tm)?;
            for (ub, &lu) in wk.ubar.iter_mut().zip(&wk.tm) {
                *ub = h * (*ub + lu);
            }
            problem.dynamics_vjp_z(t, z, u, lam, &mut wk.tn)?;
            // L_k,b for the loss ([`super::forward::total_costs`]), with ∇_z L.
            let l = problem.running_cost_with_grad_z(t, z, u, &mut wk.f)?;
            if let Some(slot) = running.get_mut(k * bc + b) {
                *slot = l;
            }
            for (((ln, &l), &a), &c) in wk.lam_new.iter_mut().zip(lam.iter()).zip(&wk.tn).zip(&wk.f)
            {
                *ln = l + h * (a + c);
            }
            pbar.fill(0.0);

            let at = At { t, z, p };
            if let GradientMode::Unrolled { .. } | GradientMode::JfbSteps { .. } = mode {
                counters.work_units += modes::unrolled(problem, at, tape, k, b, wk, pbar)?;
            } else {
                // jfb, jfb-diag, implicit: the cotangent w of one application of T at u*.
                if mode == GradientMode::Implicit {
                    let alpha = tape.alpha[i];
                    modes::implicit(problem, at, ustar, alpha, damping, wk, counters)?;
                } else {
                    modes::jfb(problem, at, ustar, &tape.scale[cr], wk)?;
                }
                add_map_vjp(
                    problem,
                    t,
                    z,
                    p,
                    ustar,
                    &wk.w,
                    1.0,
                    &mut wk.tn,
                    &mut wk.lam_new,
                    pbar,
                )?;
                counters.work_units += 1;
            }
            lam.copy_from_slice(&wk.lam_new);
        }
        // θ̄ += ∇_θ Σ_b ⟨p̄_b, ∇_zφ(t_k, z_k,b)⟩,  λ_k += ∇²_zzφ p̄.
        eng.network
            .second_order(&sc.times, &tape.z[zr], &sc.pbar, ws, grad, &mut sc.hvp)?;
        counters.second_order_passes += bc as u64;
        for (l, &x) in sc.lambda.iter_mut().zip(&sc.hvp) {
            *l += x;
        }
    }
    Ok(running)
}

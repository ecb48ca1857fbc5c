//! The forward rollout of one chunk, with its fixed-point solves.
//!
//! For every step k (t_k = k·h, h = T/nt) and sample, batched over the chunk where the
//! network is involved:
//!
//! ```text
//! p_k     = ∇_zφ_θ(t_k, z_k)                                (one batched pass)
//! u*_k    = fixed point of T(u) = Π_U(u + α g(t_k, z_k, p_k, u))
//!           from u⁰ = 0 or u*_{k−1} (controller-core's safeguarded solve; α_k its
//!           final step size)
//! u_k     = Π_U(u*_k + s_k ∘ g(u*_k))       jfb, jfb-diag, frozen (s_k ≡ α_k for jfb)
//!         | u*_k                            implicit
//!         | u^K, K recorded iterations from u⁰ = 0      unrolled
//!         | u^K, K recorded iterations from u*_k        jfb-k
//! z_{k+1} = z_k + h f(t_k, z_k, u_k),   L_k = L(t_k, z_k, u_k)
//! J = Σ_k h L_k + G(z_nt)                                   ([`total_costs`])
//! ```
//!
//! What the reverse sweep needs is written to the [`Tape`]; without recording only z_nt
//! is kept (and the running costs).

use controller_core::fixed_point::{
    fixed_point_observed, solve, FixedPointReport, FixedPointSettings, Iterate, StopRule,
    Termination,
};
use controller_core::TrainingProblem;

use super::super::{Counters, Engine, EngineError, WarmStart};
use super::frozen::Rule;
use super::map::{free_mask, newton_scales, scaled_step, unprojected};
use super::tape::{dims, split_pair, Dims, Scratch, Tape};
use crate::network::{GradientOutput, NetworkWorkspace};

/// Records a finished solve in the counters.
fn count_solve(c: &mut Counters, report: &FixedPointReport<f64>) {
    let iterations = report.iterations;
    c.fixed_point_solves += 1;
    c.fixed_point_iterations += u64::from(iterations);
    c.max_fixed_point_iterations = c.max_fixed_point_iterations.max(iterations);
    c.step_halvings += u64::from(report.halvings);
    match report.termination {
        Termination::Converged => {}
        Termination::IterationLimit => c.iteration_limit_hits += 1,
        Termination::NonFinite => c.non_finite_solves += 1,
    }
}

/// Where a rollout's running costs L_k,b = L(t_k, z_k,b, u_k,b) are evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum RunningCosts {
    /// In the forward pass, which returns them.
    Forward,
    /// In the adjoint pass, together with ∇_z L (`TrainingProblem::running_cost_with_grad_z`,
    /// which shares the bicycles' pair kernels between the two), which returns them;
    /// the forward pass returns none.
    Adjoint,
}

/// J_b = Σ_k h L_k,b + G(z_nt,b) from the running costs L (nt × bc, step-major) of
/// either pass and the tape's z_nt, summed over k in order whichever pass evaluated L.
pub(super) fn total_costs<P: TrainingProblem<f64>>(
    problem: &P,
    dims: Dims,
    tape: &Tape,
    running: &[f64],
) -> Result<Vec<f64>, EngineError> {
    let Dims { nt, h, bc, n, .. } = dims;
    let mut costs = vec![0.0; bc];
    for step in running.chunks_exact(bc).take(nt) {
        for (cost, &l) in costs.iter_mut().zip(step) {
            *cost += h * l;
        }
    }
    let zr = tape.z_range(nt);
    for (cost, z) in costs.iter_mut().zip(tape.z[zr].chunks_exact(n)) {
        *cost += problem.terminal_cost(z)?;
    }
    Ok(costs)
}

/// The forward rollout of one chunk: the running costs L (nt × bc, step-major; empty
/// with [`RunningCosts::Adjoint`]); the tape is filled (or, without recording, holds
/// z_nt in its last z slot).
#[allow(clippy::too_many_arguments)]
pub(super) fn forward<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    rule: Rule<'_>,
    running: RunningCosts,
    tape: &mut Tape,
    ws: &mut NetworkWorkspace,
    sc: &mut Scratch,
    counters: &mut Counters,
) -> Result<Vec<f64>, EngineError> {
    let problem = eng.problem;
    let settings = eng.config.fixed_point;
    let warm = eng.config.warm_start;
    let method = eng.config.method;
    let Dims { nt, h, bc, n, m } = dims(eng, x0);
    let mut running_costs = match running {
        RunningCosts::Forward => vec![0.0; nt * bc],
        RunningCosts::Adjoint => Vec::new(),
    };
    let z0 = tape.z_range(0);
    tape.z[z0].copy_from_slice(x0);
    for k in 0..nt {
        let t = k as f64 * h;
        sc.times.fill(t);
        let (zr, zr1, pr) = (tape.z_range(k), tape.z_range(k + 1), tape.p_range(k));
        // p_k = ∇_zφ(t_k, z_k): once per (sample, step), batched over the chunk.
        eng.network.value_gradient(
            &sc.times,
            &tape.z[zr.clone()],
            ws,
            GradientOutput {
                grad_z: &mut tape.p[pr.clone()],
                time_derivative: &mut sc.td,
                value: None,
            },
        )?;
        counters.gradient_passes += bc as u64;

        for b in 0..bc {
            let (cr, i) = (tape.ctl(k, b), tape.idx(k, b));
            let z = &tape.z[zr.start + b * n..zr.start + (b + 1) * n];
            let p = &tape.p[pr.start + b * n..pr.start + (b + 1) * n];
            match rule {
                Rule::Jfb | Rule::JfbDiagonal | Rule::Implicit | Rule::JfbSteps(_) => {
                    // u⁰: zeros, or the previous step's u* (already in place when the
                    // tape does not record).
                    if warm == WarmStart::PreviousStep && k > 0 {
                        if tape.record {
                            let prev = tape.ctl(k - 1, b);
                            tape.ustar.copy_within(prev, cr.start);
                        }
                    } else {
                        tape.ustar[cr.clone()].fill(0.0);
                    }
                    let report = solve(
                        method,
                        problem,
                        t,
                        z,
                        p,
                        &mut tape.ustar[cr.clone()],
                        &settings,
                        &mut sc.work.fp,
                    )?;
                    tape.alpha[i] = report.step_size;
                    tape.iterations[i] = report.iterations;
                    count_solve(counters, &report);
                    match rule {
                        Rule::JfbDiagonal => newton_scales(
                            problem,
                            t,
                            z,
                            p,
                            &tape.ustar[cr.clone()],
                            &mut sc.work.hess,
                            &mut tape.scale[cr.clone()],
                        )?,
                        _ => tape.scale[cr.clone()].fill(report.step_size),
                    }
                }
                Rule::Frozen(view) | Rule::FrozenSteps(view, _) => {
                    let j = b * view.steps + k;
                    let frozen = j * view.m..(j + 1) * view.m;
                    tape.ustar[cr.clone()].copy_from_slice(&view.controls[frozen.clone()]);
                    tape.scale[cr.clone()].copy_from_slice(&view.scales[frozen.clone()]);
                    // The recorded α of the paper's jfb (its steps are all α).
                    tape.alpha[i] = view.scales[frozen.start];
                    tape.iterations[i] = 0;
                }
                Rule::Unrolled(_) => {}
            }
            let recorded = rule.unroll();
            if recorded > 0 {
                // Exactly K recorded iterations: from 0 (unrolled) or from u* (jfb-k).
                let kk = recorded;
                let from_zero = matches!(rule, Rule::Unrolled(_));
                let ir = tape.iters(k, b);
                let u = &mut tape.u[cr.clone()];
                if from_zero {
                    u.fill(0.0);
                } else {
                    u.copy_from_slice(&tape.ustar[cr.clone()]);
                }
                // jfb-k applies the plain map K times at the solve's α: no safeguard,
                // whose rejections at a converged point would only be rounding noise.
                let steps_settings = if from_zero {
                    settings
                } else {
                    FixedPointSettings {
                        step_size: tape.alpha[i],
                        max_halvings: 0,
                        ..settings
                    }
                };
                {
                    let settings = &steps_settings;
                    let it_u = &mut tape.it_u[ir.start * m..ir.end * m];
                    let it_alpha = &mut tape.it_alpha[ir.clone()];
                    let it_accepted = &mut tape.it_accepted[ir];
                    let mut count = 0usize;
                    let report = fixed_point_observed(
                        problem,
                        t,
                        z,
                        p,
                        u,
                        settings,
                        StopRule::Exactly(kk as u32),
                        &mut sc.work.fp,
                        &mut |it: Iterate<'_, f64>| {
                            let j = it.index as usize;
                            if j < kk {
                                it_u[j * m..(j + 1) * m].copy_from_slice(it.control);
                                it_alpha[j] = it.step_size;
                                it_accepted[j] = it.accepted;
                                count = count.max(j + 1);
                            }
                        },
                    )?;
                    tape.it_count[i] = count as u32;
                    if from_zero {
                        tape.alpha[i] = report.step_size;
                        tape.iterations[i] = report.iterations;
                        count_solve(counters, &report);
                        // The "fixed point" slot keeps u^K for the diagnostics below.
                        let (src, dst) = (&tape.u[cr.clone()], &mut tape.ustar[cr.clone()]);
                        dst.copy_from_slice(src);
                    } else {
                        counters.step_halvings += u64::from(report.halvings);
                    }
                }
            }

            // The control of the rollout, and the active-bound diagnostic at the point
            // that defines the gradient (u* + s ∘ g(u*) for the jfb maps; u* + α g(u*),
            // u^K + α g(u^K) for implicit and unrolled).
            let alpha = tape.alpha[i];
            let ustar = &tape.ustar[cr.clone()];
            problem.hamiltonian_grad_u(t, z, p, ustar, &mut sc.work.g)?;
            let jfb_map = matches!(rule, Rule::Jfb | Rule::JfbDiagonal | Rule::Frozen(_));
            if jfb_map {
                scaled_step(ustar, &sc.work.g, &tape.scale[cr.clone()], &mut sc.work.x);
            } else {
                unprojected(ustar, &sc.work.g, alpha, &mut sc.work.x);
            }
            counters.active_coordinates += free_mask(problem, &sc.work.x, &mut sc.work.mask);
            match rule {
                Rule::Jfb | Rule::JfbDiagonal | Rule::Frozen(_) => {
                    // Π(u* + s ∘ g): with s ≡ α this is exactly `apply_map`.
                    let u = &mut tape.u[cr.clone()];
                    u.copy_from_slice(&sc.work.x);
                    problem.project(u)?;
                }
                Rule::Implicit => {
                    let (src, dst) = (&tape.ustar[cr.clone()], &mut tape.u[cr.clone()]);
                    dst.copy_from_slice(src);
                }
                Rule::Unrolled(_) | Rule::JfbSteps(_) | Rule::FrozenSteps(..) => {}
            }

            // z_{k+1} = z_k + h f(t_k, z_k, u_k),  J += h L(t_k, z_k, u_k).
            let u = &tape.u[cr];
            let (zk_all, zk1_all) = split_pair(&mut tape.z, zr.clone(), zr1.clone());
            let z = &zk_all[b * n..(b + 1) * n];
            problem.dynamics(t, z, u, &mut sc.work.f)?;
            // Empty with `RunningCosts::Adjoint`: the adjoint pass evaluates L.
            if let Some(l) = running_costs.get_mut(k * bc + b) {
                *l = problem.running_cost(t, z, u)?;
            }
            for ((zn, &zj), &fj) in zk1_all[b * n..(b + 1) * n]
                .iter_mut()
                .zip(z)
                .zip(&sc.work.f)
            {
                *zn = zj + h * fj;
            }
        }
    }
    Ok(running_costs)
}

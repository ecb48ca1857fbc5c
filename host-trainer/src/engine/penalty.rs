//! Value-function penalties in the NeuralOC tradition: the HJB residual along the
//! rollouts and the terminal-value mismatch.
//!
//! With 𝓗(t, z, p, u) = −pᵀf(t, z, u) − L(t, z, u) maximised over u (docs/method.md), the
//! value function of the problem satisfies ∂_tφ − 𝓗(t, z, ∇_zφ, u*) = 0 and φ(T, z) = G(z).
//! For a rollout with states z_k and controls u_k (k < nt), per sample:
//!
//! ```text
//! R_k   = ∂_tφ_θ(t_k, z_k) + ∇_zφ_θ(t_k, z_k)ᵀ f(t_k, z_k, u_k) + L(t_k, z_k, u_k)
//! P_hjb = μ_hjb Σ_k h R_k²
//! P_T   = μ_T (φ_θ(T, z_nt) − G(z_nt))²
//! ```
//!
//! **What is differentiated.** The penalties shape φ toward a solution of the HJB equation
//! *on the trajectories of the current rollout*: the states and controls are held fixed
//! (a semi-gradient, like the residual penalties of NeuralOC evaluated on sampled
//! points). So ∇_θP_hjb = Σ_k 2μ h R_k ∇_θ⟨(f_k, 1), ∇_sφ(t_k, z_k)⟩, one second-order
//! pass with a time cotangent per step, and ∇_θP_T = 2μ_T (φ − G) ∇_θφ(T, z_nt), one
//! value pass. Both are the exact gradients of the penalties evaluated on a
//! [`RolloutRecord`], which `tests/gradients.rs` checks against central differences.
//!
//! Cost per (sample, step) with μ_hjb > 0: one more gradient pass and one more
//! second-order pass (measured: about 2× the 5-bicycle epoch); with μ_T > 0, one
//! gradient and one value pass per sample.

use controller_core::TrainingProblem;

use super::{Engine, EngineError};
use crate::network::{GradientOutput, NetworkWorkspace};

/// Weights of the value-function penalties; 0 (the default) disables a penalty and its
/// cost.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Penalties {
    /// μ_hjb, the weight of Σ_k h R_k² (the HJB residual along the rollout).
    pub hjb: f64,
    /// μ_T, the weight of (φ(T, z_nt) − G(z_nt))².
    pub terminal: f64,
}

impl Penalties {
    /// `true` when some penalty is on.
    pub fn active(&self) -> bool {
        self.hjb != 0.0 || self.terminal != 0.0
    }

    /// `true` when both weights are finite and non-negative.
    pub fn is_valid(&self) -> bool {
        [self.hjb, self.terminal]
            .iter()
            .all(|w| w.is_finite() && *w >= 0.0)
    }
}

/// The states and controls of a rollout, held fixed to define the penalties (see the
/// module documentation). Step-major: z_k of sample b at `(k·B + b)·n`, u_k at
/// `(k·B + b)·m`.
#[derive(Clone, Debug, PartialEq)]
pub struct RolloutRecord {
    pub(super) batch: usize,
    pub(super) states: Vec<f64>,
    pub(super) controls: Vec<f64>,
}

impl RolloutRecord {
    /// Number of samples B.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// Joins per-chunk records (in batch order) into one.
    pub(super) fn concat(parts: Vec<RolloutRecord>, nt: usize, n: usize, m: usize) -> Self {
        let batch: usize = parts.iter().map(|p| p.batch).sum();
        let mut states = vec![0.0; (nt + 1) * batch * n];
        let mut controls = vec![0.0; nt * batch * m];
        let mut first = 0;
        for p in &parts {
            let bc = p.batch;
            for k in 0..=nt {
                let src = &p.states[k * bc * n..(k + 1) * bc * n];
                let dst = (k * batch + first) * n;
                states[dst..dst + bc * n].copy_from_slice(src);
            }
            for k in 0..nt {
                let src = &p.controls[k * bc * m..(k + 1) * bc * m];
                let dst = (k * batch + first) * m;
                controls[dst..dst + bc * m].copy_from_slice(src);
            }
            first += bc;
        }
        Self {
            batch,
            states,
            controls,
        }
    }
}

/// Adds ∇_θ Σ_b (P_hjb + P_T) of the `bc` samples whose states (nt + 1 blocks of bc × n)
/// and controls (nt blocks of bc × m) are given to `grad`, and returns Σ_b (P_hjb + P_T).
pub(super) fn add_penalties<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    bc: usize,
    states: &[f64],
    controls: &[f64],
    ws: &mut NetworkWorkspace,
    grad: &mut [f64],
) -> Result<f64, EngineError> {
    let weights = eng.config.penalties;
    let problem = eng.problem;
    let (n, m) = (problem.state_dim(), problem.control_dim());
    let nt = problem.steps();
    let h = problem.horizon() / nt as f64;
    if states.len() != (nt + 1) * bc * n || controls.len() != nt * bc * m {
        return Err(EngineError::FrozenMismatch);
    }
    let mut times = vec![0.0; bc];
    let mut p = vec![0.0; bc * n];
    let mut td = vec![0.0; bc];
    let mut value = vec![0.0; bc];
    let mut f = vec![0.0; n];
    let mut vz = vec![0.0; bc * n];
    let mut vt = vec![0.0; bc];
    let mut hvp = vec![0.0; bc * n];
    let mut total = 0.0;

    if weights.hjb != 0.0 {
        for k in 0..nt {
            let t = k as f64 * h;
            times.fill(t);
            let z = &states[k * bc * n..(k + 1) * bc * n];
            let u = &controls[k * bc * m..(k + 1) * bc * m];
            eng.network.value_gradient(
                &times,
                z,
                ws,
                GradientOutput {
                    grad_z: &mut p,
                    time_derivative: &mut td,
                    value: None,
                },
            )?;
            for b in 0..bc {
                let (zb, ub) = (&z[b * n..(b + 1) * n], &u[b * m..(b + 1) * m]);
                problem.dynamics(t, zb, ub, &mut f)?;
                let pf: f64 = p[b * n..(b + 1) * n]
                    .iter()
                    .zip(&f)
                    .map(|(a, c)| a * c)
                    .sum();
                let r = td[b] + pf + problem.running_cost(t, zb, ub)?;
                total += weights.hjb * h * r * r;
                let coef = 2.0 * weights.hjb * h * r;
                for (v, &fj) in vz[b * n..(b + 1) * n].iter_mut().zip(&f) {
                    *v = coef * fj;
                }
                vt[b] = coef;
            }
            eng.network
                .second_order_with_time(&times, z, &vz, Some(&vt), ws, grad, &mut hvp)?;
        }
    }

    if weights.terminal != 0.0 {
        times.fill(problem.horizon());
        let z = &states[nt * bc * n..(nt + 1) * bc * n];
        eng.network.value_gradient(
            &times,
            z,
            ws,
            GradientOutput {
                grad_z: &mut p,
                time_derivative: &mut td,
                value: Some(&mut value),
            },
        )?;
        for b in 0..bc {
            let r = value[b] - problem.terminal_cost(&z[b * n..(b + 1) * n])?;
            total += weights.terminal * r * r;
            vt[b] = 2.0 * weights.terminal * r;
        }
        eng.network
            .value_parameter_gradient(&times, z, &vt, ws, grad)?;
    }
    Ok(total)
}

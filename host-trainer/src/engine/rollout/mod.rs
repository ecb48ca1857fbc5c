//! One chunk of samples, rolled out and back: the forward rollout with its fixed-point
//! solves, the discrete adjoint, and each gradient mode's contribution.
//!
//! The mathematics is in the module documentation of [`super`]; each file here carries
//! the part it implements:
//!
//! | file | what | mathematics |
//! |---|---|---|
//! | `forward.rs` | the rollout | p_k = ∇_zφ, u*_k = T(u*_k), u_k by mode, z_{k+1} = z_k + h f, J |
//! | `adjoint.rs` | the reverse sweep | λ_nt = ∇G, ū, λ_k, θ̄ += ∇_θ⟨p̄, ∇_zφ⟩, λ_k += ∇²_zzφ p̄ |
//! | `modes.rs` | jfb / jfb-diag / implicit / unrolled / jfb-k | the cotangent w of one application of T |
//! | `map.rs` | the map T = Π_U(u + s ∘ g) | D, (∂_z g)ᵀ w, −(∂_u f) w, (∂_u g)ᵀ v, s = 1/\|∂_u g_jj\| |
//! | `frozen.rs` | u*_k, s_k held fixed; the per-mode rule for u_k | the jfb loss |
//! | `tape.rs` | what the reverse sweep reads, and the scratch | |
//!
//! A chunk is a few consecutive samples. Its tape holds what the reverse sweep needs
//! per (sample, step); its scratch and the network workspace hold everything else, so
//! the loops over steps, samples and fixed-point iterations allocate nothing.

mod adjoint;
mod forward;
mod frozen;
mod map;
mod modes;
mod tape;

use controller_core::TrainingProblem;

use super::{Counters, Engine, EngineError, GradientMode, Trajectory};
use crate::network::NetworkWorkspace;
use adjoint::reverse;
use forward::{forward, total_costs, RunningCosts};
pub use frozen::FrozenFixedPoints;
pub(super) use frozen::FrozenView;
use frozen::Rule;
use tape::{dims, Dims, Scratch, Tape};

/// A chunk's share of a gradient evaluation.
pub(super) struct ChunkGradient {
    pub costs: Vec<f64>,
    /// Σ_b of the penalties (0 without).
    pub penalty: f64,
    pub gradient: Vec<f64>,
    pub counters: Counters,
}

/// A chunk's share of a loss evaluation.
pub(super) struct ChunkLoss {
    pub costs: Vec<f64>,
    pub final_states: Vec<f64>,
    pub counters: Counters,
}

/// One chunk rolled forward: its buffers as the forward pass left them, and the
/// running costs L (nt × bc) if the forward pass evaluated them.
struct Rollout {
    d: Dims,
    tape: Tape,
    ws: NetworkWorkspace,
    sc: Scratch,
    counters: Counters,
    running: Vec<f64>,
}

/// Fresh buffers for `x0` (a tape for the reverse sweep if `record`) and the forward
/// rollout under `rule`.
fn roll_out<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    rule: Rule<'_>,
    record: bool,
    running: RunningCosts,
) -> Result<Rollout, EngineError> {
    let d = dims(eng, x0);
    let mut tape = Tape::new(record, d.nt, d.bc, d.n, d.m, rule.unroll());
    let mut ws = eng.network.workspace(d.bc)?;
    let mut sc = Scratch::new(d.bc, d.n, d.m);
    let mut counters = Counters::default();
    let running = forward(
        eng,
        x0,
        rule,
        running,
        &mut tape,
        &mut ws,
        &mut sc,
        &mut counters,
    )?;
    let shape = eng.network.shape();
    let per_state = eng.network.columns_per_state() as u64;
    host_support::work::charge(
        host_support::work::network(&shape, counters.gradient_passes.saturating_mul(per_state))
            .saturating_add(host_support::work::solves(
                d.n,
                d.m,
                counters.fixed_point_solves,
                counters.fixed_point_iterations,
                counters.step_halvings,
            )),
    );
    Ok(Rollout {
        d,
        tape,
        ws,
        sc,
        counters,
        running,
    })
}

pub(super) fn chunk_gradient<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<ChunkGradient, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    // The running costs are evaluated by the adjoint pass, with their z-gradients.
    let mut r = roll_out(eng, x0, rule, true, RunningCosts::Adjoint)?;
    let mut gradient = vec![0.0; eng.network.layout().param_count()];
    let running = reverse(
        eng,
        r.d,
        &r.tape,
        &mut r.ws,
        &mut r.sc,
        &mut gradient,
        &mut r.counters,
    )?;
    // The reverse sweep's work: its second-order columns and one VJP through T each
    // (roll_out charged the forward pass).
    host_support::work::charge(
        host_support::work::network(
            &eng.network.shape(),
            r.counters
                .second_order_passes
                .saturating_mul(eng.network.columns_per_state() as u64),
        )
        .saturating_add(host_support::work::evaluations(
            r.d.m,
            r.counters.work_units,
        )),
    );
    let costs = total_costs(eng.problem, r.d, &r.tape, &running)?;
    let penalty = if eng.config.penalties.active() {
        let (z, u) = (&r.tape.z, &r.tape.u);
        crate::engine::penalty::add_penalties(eng, r.d.bc, z, u, &mut r.ws, &mut gradient)?
    } else {
        0.0
    };
    Ok(ChunkGradient {
        costs,
        penalty,
        gradient,
        counters: r.counters,
    })
}

pub(super) fn chunk_loss<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    frozen: Option<FrozenView<'_>>,
) -> Result<ChunkLoss, EngineError> {
    let rule = Rule::new(eng.config.mode, frozen);
    let r = roll_out(eng, x0, rule, false, RunningCosts::Forward)?;
    Ok(ChunkLoss {
        costs: total_costs(eng.problem, r.d, &r.tape, &r.running)?,
        final_states: r.tape.z[r.tape.z_range(r.d.nt)].to_vec(),
        counters: r.counters,
    })
}

/// The states and controls of one chunk's rollout with the configured mode.
pub(super) fn chunk_rollout<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<crate::engine::RolloutRecord, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    let r = roll_out(eng, x0, rule, true, RunningCosts::Forward)?;
    Ok(crate::engine::RolloutRecord {
        batch: r.d.bc,
        states: r.tape.z,
        controls: r.tape.u,
    })
}

pub(super) fn chunk_record<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<FrozenFixedPoints, EngineError> {
    // The rollout of the configured jfb variant (its states, hence its u*_k).
    let rule = match eng.config.mode {
        GradientMode::JfbDiagonal => Rule::JfbDiagonal,
        GradientMode::JfbSteps { steps } => Rule::JfbSteps(steps as usize),
        _ => Rule::Jfb,
    };
    let Rollout { d, tape, .. } = roll_out(eng, x0, rule, true, RunningCosts::Forward)?;
    let Dims { nt, bc, m, .. } = d;
    let mut controls = Vec::with_capacity(bc * nt * m);
    let mut scales = Vec::with_capacity(bc * nt * m);
    for b in 0..bc {
        for k in 0..nt {
            controls.extend_from_slice(&tape.ustar[tape.ctl(k, b)]);
            scales.extend_from_slice(&tape.scale[tape.ctl(k, b)]);
        }
    }
    Ok(FrozenFixedPoints {
        batch: bc,
        steps: nt,
        control_dim: m,
        controls,
        scales,
    })
}

pub(super) fn single_trajectory<P: TrainingProblem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<Trajectory, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    let r = roll_out(eng, x0, rule, true, RunningCosts::Forward)?;
    let costs = total_costs(eng.problem, r.d, &r.tape, &r.running)?;
    let Dims { nt, n, m, .. } = r.d;
    // One sample: the step-major tape is the trajectory.
    Ok(Trajectory {
        states: r.tape.z[..(nt + 1) * n].to_vec(),
        controls: r.tape.u[..nt * m].to_vec(),
        cost: costs.first().copied().unwrap_or(f64::NAN),
        iterations: r.tape.iterations[..nt].to_vec(),
    })
}

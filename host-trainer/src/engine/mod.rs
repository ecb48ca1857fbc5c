//! The training engine: rollout, discrete adjoint, the three gradient modes, the loss.
//!
//! Everything here follows docs/method.md, "The method, discretized", over any
//! `P: controller_core::Problem<f64>` (the models and all their derivatives come from
//! controller-core; the fixed points from `controller_core::fixed_point`).
//!
//! # Forward (per sample x, z₀ = x, t_k = k·h, h = T/nt)
//!
//! ```text
//! p_k     = ∇_zφ_θ(t_k, z_k)                      one batched network pass per step
//! u*_k    = fixed point of T(u) = Π_U(u + α g(z_k, p_k, u)),   g = ∇_u𝓗
//!           (controller-core's solver, safeguard included; α_k its final step size)
//! u_k     = Π_U(u*_k + α_k g(z_k, p_k, u*_k))   (jfb, u*_k held constant)
//!         | Π_U(u*_k + s_k ∘ g(z_k, p_k, u*_k))  (jfb-diag, s_k,j = 1/|∂_u g_jj(u*_k)|)
//!         | u*_k                                  (implicit)
//!         | u^K, K iterations from u⁰ = 0         (unrolled)
//! z_{k+1} = z_k + h f(t_k, z_k, u_k),   J += h L(t_k, z_k, u_k),   J += G(z_nt)
//! loss    = (1/B) Σ_b J_b
//! ```
//!
//! # Reverse (discrete adjoint), λ_nt = ∇G(z_nt), k = nt−1 … 0
//!
//! ```text
//! ū   = h[(∂_u f)ᵀλ_{k+1} + ∇_u L]                       at (t_k, z_k, u_k)
//! λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} + ∇_z L]
//! w   = α D ū                                  (jfb; D = 1 where u* + αg is strictly
//!                                               inside the bounds)
//!     | s ∘ D ū                                (jfb-diag; D from u* + s ∘ g)
//!     | (∂_u g)_FFᵀ w_F = −ū_F,  w = 0 off F   (implicit; F = the free coordinates)
//!     | (∂_u g − λI)_FFᵀ w_F = −ū_F             (implicit with --damping λ)
//! λ_k += (∂_z g)ᵀ w,   p̄ = −(∂_u f) w                    at u*_k
//! (unrolled: for j = K−1 … 0 and accepted steps, v_j = D_j ū^{j+1},
//!  ū^j = v_j + α_j (∂_u g(u^j))ᵀ v_j, λ_k += α_j (∂_z g(u^j))ᵀ v_j,
//!  p̄ += −α_j (∂_u f(u^j)) v_j; a rejected step is the identity)
//! θ̄  += ∇_θ⟨p̄, ∇_zφ_θ(t_k, z_k)⟩,   λ_k += ∇²_zzφ · p̄    one batched second-order pass
//! ```
//!
//! Each mode is the exact derivative of a well-defined discrete loss (docs/method.md,
//! "Verification that cannot be fooled"); `tests/gradients.rs` checks each against
//! central finite differences of its own loss.
//!
//! # Memory
//!
//! Per (sample, step) the tape keeps z_k, p_k, u*_k, u_k and α_k; jfb and implicit keep
//! nothing per fixed-point iteration, unrolled keeps its K iterates and step sizes.
//!
//! # Parallelism and determinism
//!
//! The batch is cut into chunks of [`EngineConfig::chunk_size`] consecutive samples;
//! the boundaries depend only on that size, never on the number of threads. Each chunk
//! rolls out and back on its own (rayon, one task per chunk, one thread per GEMM), and
//! the per-chunk parameter gradients and costs are summed in chunk order. The result is
//! therefore bit-identical for any number of threads.

pub mod bench;
pub(crate) mod linalg;
pub mod optimal;
pub mod penalty;
mod rollout;

use controller_core::fixed_point::{FixedPointSettings, Method};
use controller_core::{DimensionError, NetworkShape, TrainingProblem};
use rayon::prelude::*;
use thiserror::Error;

use crate::network::{BatchNetwork, BatchNetworkError, Precision};

pub use crate::network::init::{initial_parameters, InitConfig};
pub use penalty::{Penalties, RolloutRecord};
pub use rollout::FrozenFixedPoints;

/// How the control of the rollout, and hence the gradient, is defined.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum GradientMode {
    /// The paper's Jacobian-free backpropagation: u_k = Π(u* + α g(u*)) with u* held
    /// constant; w = α D ū.
    Jfb,
    /// Jacobian-free backpropagation through the Newton-scaled map
    /// T_D(u) = Π(u + D⁻¹ g(u)), D = diag |∂_u g(u*)| held fixed: u_k = T_D(u*);
    /// w = D⁻¹ ū on the free coordinates. Where ∂_u g is diagonal (the bicycles) this is
    /// the implicit gradient exactly, at jfb's cost.
    JfbDiagonal,
    /// The exact gradient of the implicit map u_k = u*: w solves (∂_u g)ᵀ w = −ū on the
    /// free coordinates.
    Implicit,
    /// Differentiation through exactly `iterations` safeguarded iterations from u⁰ = 0
    /// (no early stop); u_k = u^K.
    Unrolled {
        /// K.
        iterations: u32,
    },
    /// JFB with K attached steps: u_k = T^K(u*), u* held constant, differentiated
    /// through the K applications (at an exact fixed point, the truncated Neumann series
    /// Σ_{j<K} (∂_u T)^j of (I − ∂_u T)⁻¹, the "phantom gradient").
    JfbSteps {
        /// K.
        steps: u32,
    },
}

impl GradientMode {
    /// The name used on the command line and in reports: `jfb`, `jfb-diag`, `implicit`,
    /// `unrolled`.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Jfb => "jfb",
            Self::JfbDiagonal => "jfb-diag",
            Self::Implicit => "implicit",
            Self::Unrolled { .. } => "unrolled",
            Self::JfbSteps { .. } => "jfb-k",
        }
    }
}

/// Where each fixed-point solve starts (jfb and implicit; unrolled always starts at 0).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum WarmStart {
    /// u⁰ = 0 (docs/problems.md's default).
    Zero,
    /// u⁰ = the same sample's u* of the previous step (0 at k = 0).
    PreviousStep,
}

/// Number of samples per chunk when not configured: small enough that the quadrotor
/// preset's batch of 50 spreads over two threads, large enough for efficient GEMMs.
pub const DEFAULT_CHUNK_SIZE: usize = 25;

/// Settings of a loss or gradient evaluation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EngineConfig {
    /// The gradient mode (which also defines the control of the rollout).
    pub mode: GradientMode,
    /// The fixed-point solver's α, tol, max_iter and safeguard.
    pub fixed_point: FixedPointSettings<f64>,
    /// Warm start of the fixed-point solves.
    pub warm_start: WarmStart,
    /// The iteration of the fixed-point solves of jfb and implicit (unrolled always
    /// replays the gradient iteration, which is what it differentiates).
    pub method: Method,
    /// Samples per parallel chunk (≥ 1). Results do not depend on the thread count, but
    /// they do depend on this value (the order of the floating-point sums).
    pub chunk_size: usize,
    /// Value-function penalties added to the loss's gradient ([`penalty`]); none by
    /// default.
    pub penalties: Penalties,
    /// λ ≥ 0 of the damped implicit gradient, `implicit` mode only: w solves
    /// (∂_u g − λI)_FFᵀ w_F = −ū_F. λ = 0 (the default) is the exact gradient; as λ → ∞,
    /// λ w tends to the jfb direction D ū (jfb with α = 1/λ). A damped solve is the
    /// derivative of no loss; it interpolates between the two.
    pub damping: f64,
    /// The arithmetic of the network passes' products (`network::precision`): f64, the
    /// verified default, or f32 with f64 everywhere else.
    pub precision: Precision,
}

impl EngineConfig {
    /// `mode` with the given solver settings, the gradient iteration, u⁰ = 0 and
    /// [`DEFAULT_CHUNK_SIZE`].
    pub fn new(mode: GradientMode, fixed_point: FixedPointSettings<f64>) -> Self {
        Self {
            mode,
            fixed_point,
            warm_start: WarmStart::Zero,
            method: Method::Gradient,
            chunk_size: DEFAULT_CHUNK_SIZE,
            penalties: Penalties::default(),
            damping: 0.0,
            precision: Precision::F64,
        }
    }
}

/// Why an evaluation could not run. Numerical trouble inside a rollout is not an error:
/// it shows in the counters and as a non-finite loss, which the caller checks.
#[derive(Debug, Error)]
pub enum EngineError {
    /// The network shape or parameters are unusable.
    #[error(transparent)]
    Network(#[from] BatchNetworkError),
    /// A problem method rejected a slice length (a bug or a mismatched problem).
    #[error("problem model: {0}")]
    Dimension(DimensionError),
    /// The network's input dimension is not the problem's n + 1.
    #[error("the network takes states of dimension {network}, the problem has n = {problem}")]
    StateDimension {
        /// n of the network (d − 1).
        network: usize,
        /// n of the problem.
        problem: usize,
    },
    /// The flat states slice is empty or not a multiple of n.
    #[error("{len} state values do not form a non-empty batch of {n}-dimensional states")]
    Batch {
        /// Length of the slice.
        len: usize,
        /// n.
        n: usize,
    },
    /// A setting is out of range.
    #[error("invalid setting: {0}")]
    Settings(&'static str),
    /// Frozen fixed points recorded for another batch, horizon or problem.
    #[error("the frozen fixed points were recorded for another batch or problem")]
    FrozenMismatch,
}

impl From<DimensionError> for EngineError {
    fn from(e: DimensionError) -> Self {
        Self::Dimension(e)
    }
}

/// What one evaluation did, summed over the batch.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct Counters {
    /// Work units (docs/method.md): one VJP through one application of T. jfb and implicit:
    /// 1 per (sample, step); unrolled: K per (sample, step). 0 without a gradient.
    pub work_units: u64,
    /// Network columns evaluated by the gradient pass (one per (sample, step)).
    pub gradient_passes: u64,
    /// Network columns evaluated by the second-order pass (one per (sample, step) of the
    /// reverse sweep).
    pub second_order_passes: u64,
    /// Fixed-point solves (samples × steps).
    pub fixed_point_solves: u64,
    /// Fixed-point iterations summed over all solves (accepted and rejected steps).
    pub fixed_point_iterations: u64,
    /// The most iterations of any one solve.
    pub max_fixed_point_iterations: u32,
    /// Solves that stopped at `max_iter` without converging (jfb, implicit).
    pub iteration_limit_hits: u64,
    /// Solves whose input or map was non-finite (the control is the fallback).
    pub non_finite_solves: u64,
    /// Safeguard halvings of α, summed over all solves.
    pub step_halvings: u64,
    /// Control coordinates (samples × steps × m) whose unprojected step lies on or beyond a
    /// bound at the point that defines the gradient (D = 0 there).
    pub active_coordinates: u64,
    /// Implicit-mode systems (∂_u g)_FF that were singular; their w is set to 0.
    pub singular_systems: u64,
}

impl Counters {
    /// Network passes of both kinds (columns).
    pub fn network_passes(&self) -> u64 {
        self.gradient_passes + self.second_order_passes
    }

    /// Mean fixed-point iterations per solve (0 when nothing was solved).
    pub fn mean_fixed_point_iterations(&self) -> f64 {
        if self.fixed_point_solves == 0 {
            0.0
        } else {
            self.fixed_point_iterations as f64 / self.fixed_point_solves as f64
        }
    }

    /// Adds another chunk's counts (sums, and the maximum of the maxima).
    pub fn merge(&mut self, o: &Counters) {
        self.work_units += o.work_units;
        self.gradient_passes += o.gradient_passes;
        self.second_order_passes += o.second_order_passes;
        self.fixed_point_solves += o.fixed_point_solves;
        self.fixed_point_iterations += o.fixed_point_iterations;
        self.max_fixed_point_iterations = self
            .max_fixed_point_iterations
            .max(o.max_fixed_point_iterations);
        self.iteration_limit_hits += o.iteration_limit_hits;
        self.non_finite_solves += o.non_finite_solves;
        self.step_halvings += o.step_halvings;
        self.active_coordinates += o.active_coordinates;
        self.singular_systems += o.singular_systems;
    }
}

/// The training loss, its gradient and what it cost.
#[derive(Clone, Debug, PartialEq)]
pub struct LossGradient {
    /// (1/B) Σ_b J_b.
    pub loss: f64,
    /// (1/B) Σ_b (P_hjb + P_T), the value-function penalties on this batch's rollouts
    /// (0 when none is configured).
    pub penalty: f64,
    /// ∇_θ (loss + penalty), in the parameter order of [`NetworkShape`] (the penalties
    /// with the rollout held fixed, [`penalty`]).
    pub gradient: Vec<f64>,
    /// J_b per sample, in batch order.
    pub costs: Vec<f64>,
    /// Work, passes and fixed-point statistics.
    pub counters: Counters,
}

/// The loss without a gradient.
#[derive(Clone, Debug, PartialEq)]
pub struct Evaluation {
    /// (1/B) Σ_b J_b.
    pub loss: f64,
    /// J_b per sample, in batch order (for `eval --out costs.csv`).
    pub costs: Vec<f64>,
    /// z_nt per sample, n × B (sample b at `b·n .. (b+1)·n`).
    pub final_states: Vec<f64>,
    /// Passes and fixed-point statistics.
    pub counters: Counters,
}

/// One sample's closed-loop rollout.
#[derive(Clone, Debug, PartialEq)]
pub struct Trajectory {
    /// z_0 … z_nt, (nt + 1) × n (step k at `k·n .. (k+1)·n`).
    pub states: Vec<f64>,
    /// u_0 … u_{nt−1}, nt × m.
    pub controls: Vec<f64>,
    /// J.
    pub cost: f64,
    /// Fixed-point iterations of each step (K for unrolled).
    pub iterations: Vec<u32>,
}

/// Cosine of the angle between two vectors, ⟨a, b⟩ / (‖a‖ ‖b‖); `None` when the lengths
/// differ or either vector is zero or non-finite. Used to report how well the jfb
/// gradient aligns with the implicit one (the paper's descent property).
pub fn cosine(a: &[f64], b: &[f64]) -> Option<f64> {
    if a.len() != b.len() {
        return None;
    }
    let (mut ab, mut aa, mut bb) = (0.0, 0.0, 0.0);
    for (&x, &y) in a.iter().zip(b) {
        ab += x * y;
        aa += x * x;
        bb += y * y;
    }
    let c = ab / (aa.sqrt() * bb.sqrt());
    (aa > 0.0 && bb > 0.0 && c.is_finite()).then_some(c)
}

/// A problem, a network and the settings: the object that evaluates losses and
/// gradients for batches of initial states.
#[derive(Debug)]
pub struct Engine<'a, P> {
    problem: &'a P,
    network: BatchNetwork<'a>,
    config: EngineConfig,
}

impl<'a, P: TrainingProblem<f64> + Sync> Engine<'a, P> {
    /// Checks that the shape, parameters, problem and settings fit together.
    pub fn new(
        problem: &'a P,
        shape: NetworkShape,
        params: &'a [f64],
        config: EngineConfig,
    ) -> Result<Self, EngineError> {
        let network = BatchNetwork::with_precision(shape, params, config.precision)?;
        // d = n + 1, or n/K + 1 for a network shared over the problem's K blocks.
        let network = network
            .for_problem(problem)
            .map_err(|_| EngineError::StateDimension {
                network: shape.state_dim(),
                problem: problem.state_dim(),
            })?;
        if !config.fixed_point.is_valid() {
            return Err(EngineError::Settings(
                "the fixed-point step size must be positive and the tolerance non-negative",
            ));
        }
        if !(config.damping.is_finite() && config.damping >= 0.0) {
            return Err(EngineError::Settings(
                "the damping must be finite and non-negative",
            ));
        }
        if !config.penalties.is_valid() {
            return Err(EngineError::Settings(
                "the penalty weights must be finite and non-negative",
            ));
        }
        if config.chunk_size == 0 {
            return Err(EngineError::Settings("chunk_size must be at least 1"));
        }
        if problem.steps() == 0 {
            return Err(EngineError::Settings("the problem has no time steps"));
        }
        let h = problem.horizon() / problem.steps() as f64;
        if !(h.is_finite() && h > 0.0) {
            return Err(EngineError::Settings(
                "the horizon must be positive and finite",
            ));
        }
        if let GradientMode::Unrolled { iterations: 0 } | GradientMode::JfbSteps { steps: 0 } =
            config.mode
        {
            return Err(EngineError::Settings(
                "unrolled and jfb-k modes need at least one iteration",
            ));
        }
        Ok(Self {
            problem,
            network,
            config,
        })
    }

    /// The settings.
    pub fn config(&self) -> &EngineConfig {
        &self.config
    }

    /// The problem.
    pub fn problem(&self) -> &P {
        self.problem
    }

    /// The batched network.
    pub fn network(&self) -> &BatchNetwork<'a> {
        &self.network
    }

    /// Splits a flat batch (one state per n consecutive values, as
    /// `StateSet::as_flat`) into the chunks of the configuration.
    fn chunks<'s>(&self, states: &'s [f64]) -> Result<Vec<&'s [f64]>, EngineError> {
        let n = self.problem.state_dim();
        if n == 0 || states.is_empty() || !states.len().is_multiple_of(n) {
            return Err(EngineError::Batch {
                len: states.len(),
                n,
            });
        }
        Ok(states
            .chunks(self.config.chunk_size.saturating_mul(n))
            .collect())
    }

    /// The loss of the configured mode and its gradient for a batch of initial states
    /// (flat, n values per state).
    pub fn loss_and_gradient(&self, states: &[f64]) -> Result<LossGradient, EngineError> {
        let chunks = self.chunks(states)?;
        let results: Vec<_> = chunks
            .par_iter()
            .map(|x0| rollout::chunk_gradient(self, x0))
            .collect::<Result<_, _>>()?;
        let batch = states.len() / self.problem.state_dim();
        let mut gradient = vec![0.0; self.network.layout().param_count()];
        let mut costs = Vec::with_capacity(batch);
        let mut counters = Counters::default();
        let mut penalty = 0.0;
        for r in &results {
            for (g, &x) in gradient.iter_mut().zip(&r.gradient) {
                *g += x;
            }
            costs.extend_from_slice(&r.costs);
            counters.merge(&r.counters);
            penalty += r.penalty;
        }
        let scale = 1.0 / batch as f64;
        for g in &mut gradient {
            *g *= scale;
        }
        Ok(LossGradient {
            loss: costs.iter().sum::<f64>() * scale,
            penalty: penalty * scale,
            gradient,
            costs,
            counters,
        })
    }

    /// The states and controls of the configured mode's rollout, to hold fixed in
    /// [`Engine::penalty`].
    pub fn record_rollout(&self, states: &[f64]) -> Result<RolloutRecord, EngineError> {
        let chunks = self.chunks(states)?;
        let parts: Vec<_> = chunks
            .par_iter()
            .map(|x0| rollout::chunk_rollout(self, x0))
            .collect::<Result<_, _>>()?;
        let p = self.problem;
        Ok(RolloutRecord::concat(
            parts,
            p.steps(),
            p.state_dim(),
            p.control_dim(),
        ))
    }

    /// The configured penalties (1/B) Σ_b (P_hjb + P_T) on a recorded rollout, and their
    /// gradient with the rollout held fixed: the function whose exact gradient
    /// [`Engine::loss_and_gradient`] adds ([`penalty`]).
    pub fn penalty(&self, record: &RolloutRecord) -> Result<(f64, Vec<f64>), EngineError> {
        let batch = record.batch;
        if batch == 0 {
            return Err(EngineError::FrozenMismatch);
        }
        let mut ws = self.network.workspace(batch)?;
        let mut gradient = vec![0.0; self.network.layout().param_count()];
        let total = penalty::add_penalties(
            self,
            batch,
            &record.states,
            &record.controls,
            &mut ws,
            &mut gradient,
        )?;
        let scale = 1.0 / batch as f64;
        for g in &mut gradient {
            *g *= scale;
        }
        Ok((total * scale, gradient))
    }

    /// The loss of the configured mode without a gradient (validation, `eval`).
    pub fn loss_only(&self, states: &[f64]) -> Result<Evaluation, EngineError> {
        self.evaluate(states, None)
    }

    /// Runs the jfb rollout and records every u*_k and α_k, so that
    /// [`Engine::loss_with_frozen_fixed_points`] can evaluate the jfb loss with them held
    /// fixed (the function whose exact gradient jfb computes).
    pub fn record_fixed_points(&self, states: &[f64]) -> Result<FrozenFixedPoints, EngineError> {
        let chunks = self.chunks(states)?;
        let parts: Vec<_> = chunks
            .par_iter()
            .map(|x0| rollout::chunk_record(self, x0))
            .collect::<Result<_, _>>()?;
        Ok(FrozenFixedPoints::concat(parts))
    }

    /// The jfb loss with u_k = Π(u*_k + α_k g(z_k, p_k, u*_k)) for **given** u*_k, α_k
    /// (whatever the configured mode).
    pub fn loss_with_frozen_fixed_points(
        &self,
        states: &[f64],
        frozen: &FrozenFixedPoints,
    ) -> Result<Evaluation, EngineError> {
        self.evaluate(states, Some(frozen))
    }

    fn evaluate(
        &self,
        states: &[f64],
        frozen: Option<&FrozenFixedPoints>,
    ) -> Result<Evaluation, EngineError> {
        let chunks = self.chunks(states)?;
        let n = self.problem.state_dim();
        let batch = states.len() / n;
        if let Some(f) = frozen {
            if !f.fits(batch, self.problem.steps(), self.problem.control_dim()) {
                return Err(EngineError::FrozenMismatch);
            }
        }
        let cs = self.config.chunk_size;
        let results: Vec<_> = chunks
            .par_iter()
            .enumerate()
            .map(|(i, x0)| {
                let frozen = frozen.map(|f| f.view(i * cs, x0.len() / n));
                rollout::chunk_loss(self, x0, frozen)
            })
            .collect::<Result<_, _>>()?;
        let mut costs = Vec::with_capacity(batch);
        let mut final_states = Vec::with_capacity(states.len());
        let mut counters = Counters::default();
        for r in &results {
            costs.extend_from_slice(&r.costs);
            final_states.extend_from_slice(&r.final_states);
            counters.merge(&r.counters);
        }
        Ok(Evaluation {
            loss: costs.iter().sum::<f64>() / batch as f64,
            costs,
            final_states,
            counters,
        })
    }

    /// The closed-loop rollout of one initial state with the configured mode's control.
    pub fn trajectory(&self, x0: &[f64]) -> Result<Trajectory, EngineError> {
        let n = self.problem.state_dim();
        if x0.len() != n {
            return Err(EngineError::Batch { len: x0.len(), n });
        }
        rollout::single_trajectory(self, x0)
    }
}

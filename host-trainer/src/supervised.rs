//! The supervised start: ∇_zφ fitted to open-loop costates before the closed-loop
//! gradient takes over.
//!
//! Training by the closed-loop cost alone is a local descent in θ, and where the
//! problem's terminal cost is stiff it settles on the plan it first finds (the
//! six-quadrotor swarm: a small tilt, where the optimum tilts to 1 rad and overshoots;
//! examples/quadrotor-swarm/README.md). The open-loop optimum from a state is the
//! optimal feedback law's trajectory from it, and its discrete costates are what
//! p = ∇_zφ should be along it: at the discrete maximum condition u_k maximises
//! 𝓗(t_k, z_k, λ_{k+1}, u) (docs/method.md, "The open-loop reference"), the same
//! maximisation the controller runs with p = ∇_zφ(t_k, z_k). So, in the tradition of
//! fitting value gradients to open-loop solutions (Nakamura-Zimmerer, Gong and Kang's
//! QRnet and adaptive sampling; Kang and Wilcox's causality-free method):
//!
//! 1. draw S initial states from the training distribution (seed: the run's, epoch 0,
//!    which no training epoch uses), and solve each open-loop problem from u = 0
//!    ([`open_loop_optimum`]);
//! 2. collect the S·nt samples (t_k, z_k, λ_{k+1}), k < nt;
//! 3. minimise the mean squared costate error
//!
//!    ```text
//!    E(θ) = (1/|I|) Σ_{s∈I} ‖∇_zφ_θ(t_s, z_s) − λ_s‖²
//!    ```
//!
//!    by Adam over minibatches I drawn afresh each step (seeded by the run's seed and
//!    the step), the rate annealed by a cosine from `lr` to `lr`/100. Its gradient is
//!    one second-order pass with cotangents (2/|I|)(∇_zφ − λ_s): ∇_θE =
//!    ∇_θ Σ_s ⟨v_s, ∇_zφ_θ(s)⟩ with v_s held fixed (`BatchNetwork::second_order`).
//!
//! The closed-loop training then starts from the fitted θ with a fresh Adam state. The
//! fit is deterministic (chunks of fixed size summed in order, like the engine), so a
//! run with a supervised start stays reproducible from its seed.

use controller_core::{NetworkShape, TrainingProblem};
use rand::{Rng, SeedableRng};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::engine::optimal::{open_loop_optimum, OpenLoopSettings, OpenLoopTermination};
use crate::engine::EngineError;
use crate::network::{BatchNetwork, GradientOutput, Precision, TimeScale};
use crate::optim::{Adam, CosineAnnealing};

/// Settings of the supervised start (`train --supervised-start S`).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct SupervisedConfig {
    /// S, the open-loop problems solved (initial states drawn from the training
    /// distribution).
    pub states: usize,
    /// Adam steps of the fit.
    pub steps: u64,
    /// Samples (t_k, z_k, λ_{k+1}) per step.
    pub batch: usize,
    /// The fit's initial learning rate (a cosine to a hundredth of it over `steps`).
    pub lr: f64,
    /// Tolerance of the open-loop solves (projected-gradient norm).
    pub tol: f64,
    /// Iteration cap of each open-loop solve.
    pub max_iters: usize,
    /// μ of the guidance term: during the first `guide_epochs` epochs the training
    /// gradient gets μ_e ∇_θE on a fresh minibatch, μ_e = μ (1 − (e − 1)/guide_epochs)
    /// (0, the default: the fit only).
    #[serde(default)]
    pub weight: f64,
    /// Epochs of the guidance term.
    #[serde(default)]
    pub guide_epochs: u64,
}

impl SupervisedConfig {
    /// μ_e of epoch `epoch` (1-based): linear from μ at epoch 1 to 0 after
    /// `guide_epochs`.
    pub fn guide_weight(&self, epoch: u64) -> f64 {
        if self.weight == 0.0 || epoch == 0 || epoch > self.guide_epochs {
            return 0.0;
        }
        self.weight * (1.0 - (epoch - 1) as f64 / self.guide_epochs as f64)
    }
}

/// `batch` sample indices out of `total`, drawn with replacement from `seed` and
/// `step` (the fit's steps and the guidance's epochs use different salts).
pub fn minibatch(total: usize, batch: usize, seed: u64, step: u64) -> Vec<usize> {
    let mut rng =
        rand_chacha::ChaCha8Rng::seed_from_u64(host_support::states::epoch_seed(seed, step));
    (0..batch)
        .map(|_| rng.random_range(0..total.max(1)))
        .collect()
}

/// The salt of the fit's minibatches.
const FIT_SALT: u64 = 0x5EED_F17C_0000_0000;
/// The salt of the guidance's minibatches.
const GUIDE_SALT: u64 = 0x5EED_6D1E_0000_0000;

/// The guidance term of epoch `epoch` (1-based) of a run seeded `seed`: adds μ_e ∇_θE on
/// the epoch's minibatch to `gradient` (the network's parameters' order; nothing when
/// μ_e = 0).
pub fn add_guidance(
    network: &BatchNetwork<'_>,
    samples: &CostateSamples,
    config: &SupervisedConfig,
    seed: u64,
    epoch: u64,
    gradient: &mut [f64],
) -> Result<(), EngineError> {
    let mu = config.guide_weight(epoch);
    if mu == 0.0 {
        return Ok(());
    }
    let indices = minibatch(samples.len(), config.batch, seed ^ GUIDE_SALT, epoch);
    let (_, g) = costate_loss_and_gradient(network, samples, &indices)?;
    for (a, &b) in gradient.iter_mut().zip(&g) {
        *a += mu * b;
    }
    Ok(())
}

/// The samples of the fit: sample s is (t_k, z_k, u_k, λ_{k+1}) of one open-loop
/// solution, at `times[s]`, `s·n .. (s+1)·n` of `states` and `costates` and
/// `s·m .. (s+1)·m` of `controls` (the optimal u_k, not fitted: kept so that the pairing
/// can be checked).
#[derive(Clone, Debug, PartialEq)]
pub struct CostateSamples {
    n: usize,
    m: usize,
    times: Vec<f64>,
    states: Vec<f64>,
    controls: Vec<f64>,
    costates: Vec<f64>,
}

impl CostateSamples {
    /// Number of samples.
    pub fn len(&self) -> usize {
        self.times.len()
    }

    /// `true` when there is no sample.
    pub fn is_empty(&self) -> bool {
        self.times.is_empty()
    }

    /// Sample s.
    pub fn get(&self, s: usize) -> Option<CostateSample<'_>> {
        let (n, m) = (self.n, self.m);
        Some(CostateSample {
            time: *self.times.get(s)?,
            state: self.states.get(s * n..(s + 1) * n)?,
            control: self.controls.get(s * m..(s + 1) * m)?,
            costate: self.costates.get(s * n..(s + 1) * n)?,
        })
    }
}

/// One sample of [`CostateSamples`]: step k of an open-loop solution.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct CostateSample<'a> {
    /// t_k.
    pub time: f64,
    /// z_k.
    pub state: &'a [f64],
    /// The optimal u_k.
    pub control: &'a [f64],
    /// λ_{k+1}, the target of ∇_zφ(t_k, z_k).
    pub costate: &'a [f64],
}

/// What the open-loop solves of [`costate_samples`] did.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoopReport {
    /// Mean optimal cost over the states.
    pub mean_cost: f64,
    /// Solves that stopped at the iteration cap.
    pub unconverged: usize,
    /// Largest projected-gradient norm at the solutions.
    pub worst_gradient: f64,
}

/// Solves the open-loop problem from each of `initial` (flat, n values per state) from
/// u = 0, in parallel, and returns the samples (t_k, z_k, λ_{k+1}) of every solution, in
/// state order and step order within a state.
pub fn costate_samples<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    initial: &[f64],
    config: &SupervisedConfig,
) -> Result<(CostateSamples, OpenLoopReport), EngineError> {
    let (n, m, nt) = (problem.state_dim(), problem.control_dim(), problem.steps());
    let h = problem.horizon() / nt as f64;
    let settings = OpenLoopSettings {
        tolerance: config.tol,
        max_iter: config.max_iters,
        ..OpenLoopSettings::default()
    };
    let solutions: Vec<_> = initial
        .par_chunks(n.max(1))
        .map(|x0| open_loop_optimum(problem, x0, None, &settings))
        .collect::<Result<_, _>>()?;
    let count = solutions.len() * nt;
    let mut samples = CostateSamples {
        n,
        m,
        times: Vec::with_capacity(count),
        states: Vec::with_capacity(count * n),
        controls: Vec::with_capacity(count * m),
        costates: Vec::with_capacity(count * n),
    };
    for sol in &solutions {
        for k in 0..nt {
            samples.times.push(k as f64 * h);
            samples
                .states
                .extend_from_slice(&sol.states[k * n..(k + 1) * n]);
            samples
                .controls
                .extend_from_slice(&sol.controls[k * m..(k + 1) * m]);
            samples
                .costates
                .extend_from_slice(&sol.costates[(k + 1) * n..(k + 2) * n]);
        }
    }
    let report = OpenLoopReport {
        mean_cost: solutions.iter().map(|s| s.cost).sum::<f64>() / solutions.len().max(1) as f64,
        unconverged: solutions
            .iter()
            .filter(|s| s.termination == OpenLoopTermination::IterationLimit)
            .count(),
        worst_gradient: solutions
            .iter()
            .map(|s| s.projected_gradient_norm)
            .fold(0.0, f64::max),
    };
    Ok((samples, report))
}

/// Samples per parallel chunk of [`costate_loss_and_gradient`] (fixed, so the sums, and
/// hence the fit, do not depend on the thread count).
const FIT_CHUNK: usize = 250;

/// E and ∇E (with respect to the network's parameters) over the samples `indices`.
pub fn costate_loss_and_gradient(
    network: &BatchNetwork<'_>,
    samples: &CostateSamples,
    indices: &[usize],
) -> Result<(f64, Vec<f64>), EngineError> {
    let n = samples.n;
    let count = indices.len().max(1) as f64;
    let parts: Vec<(f64, Vec<f64>)> = indices
        .par_chunks(FIT_CHUNK)
        .map(|chunk| -> Result<(f64, Vec<f64>), EngineError> {
            let b = chunk.len();
            let mut ws = network.workspace(b)?;
            let mut times = Vec::with_capacity(b);
            let mut z = Vec::with_capacity(b * n);
            let mut target = Vec::with_capacity(b * n);
            for &s in chunk {
                let sample = samples.get(s).ok_or(EngineError::Settings(
                    "a supervised sample index is out of range",
                ))?;
                times.push(sample.time);
                z.extend_from_slice(sample.state);
                target.extend_from_slice(sample.costate);
            }
            let mut p = vec![0.0; b * n];
            let mut td = vec![0.0; b];
            network.value_gradient(
                &times,
                &z,
                &mut ws,
                GradientOutput {
                    grad_z: &mut p,
                    time_derivative: &mut td,
                    value: None,
                },
            )?;
            let mut loss = 0.0;
            for (pj, &lj) in p.iter_mut().zip(&target) {
                let r = *pj - lj;
                loss += r * r;
                // p becomes the cotangent v = (2/|I|)(p − λ).
                *pj = 2.0 * r / count;
            }
            let mut grad = vec![0.0; network.layout().param_count()];
            let mut hvp = vec![0.0; b * n];
            network.second_order(&times, &z, &p, &mut ws, &mut grad, &mut hvp)?;
            Ok((loss, grad))
        })
        .collect::<Result<_, _>>()?;
    let mut gradient = vec![0.0; network.layout().param_count()];
    let mut loss = 0.0;
    for (l, g) in &parts {
        loss += l;
        for (a, &x) in gradient.iter_mut().zip(g) {
            *a += x;
        }
    }
    Ok((loss / count, gradient))
}

/// The fit's record: E on the minibatch at the first and the last step, and E over all
/// samples at the end.
#[derive(Clone, Debug, PartialEq)]
pub struct FitReport {
    /// E on the first step's minibatch, before any update.
    pub first_loss: f64,
    /// E over every sample at the fitted θ.
    pub final_loss: f64,
    /// Mean ‖λ_s‖² over the samples (E of the zero gradient, for scale).
    pub target_scale: f64,
}

/// Fits θ (in place; the parameters that Adam updates, the network runs at R_c θ) to the
/// samples, as the module documentation says.
#[allow(clippy::too_many_arguments)]
pub fn fit<P: controller_core::Problem<f64> + ?Sized>(
    problem: &P,
    shape: NetworkShape,
    precision: Precision,
    time_scale: &TimeScale,
    theta: &mut [f64],
    samples: &CostateSamples,
    config: &SupervisedConfig,
    seed: u64,
) -> Result<FitReport, EngineError> {
    if samples.is_empty() || config.batch == 0 || config.steps == 0 {
        return Err(EngineError::Settings(
            "the supervised start needs samples, a batch and steps",
        ));
    }
    let total = samples.len();
    let batch = config.batch.min(total);
    let mut adam = Adam::new(theta.len(), config.lr);
    let mut schedule = CosineAnnealing::new(config.lr, config.lr / 100.0, config.steps, None);
    let mut first_loss = f64::NAN;
    for step in 0..config.steps {
        let indices = minibatch(total, batch, seed ^ FIT_SALT, step);
        let params = time_scale.to_network(theta);
        let network =
            BatchNetwork::with_precision(shape, &params, precision)?.for_problem(problem)?;
        let (loss, mut grad) = costate_loss_and_gradient(&network, samples, &indices)?;
        if step == 0 {
            first_loss = loss;
        }
        if !loss.is_finite() || !grad.iter().all(|g| g.is_finite()) {
            return Err(EngineError::Settings(
                "the supervised fit diverged (a non-finite loss); lower --supervised-lr",
            ));
        }
        time_scale.pull_back(&mut grad);
        adam.step(theta, &grad);
        adam.lr = schedule.step();
    }
    let params = time_scale.to_network(theta);
    let network = BatchNetwork::with_precision(shape, &params, precision)?.for_problem(problem)?;
    let all: Vec<usize> = (0..total).collect();
    let (final_loss, _) = costate_loss_and_gradient(&network, samples, &all)?;
    let target_scale = samples.costates.iter().map(|l| l * l).sum::<f64>() / total as f64;
    Ok(FitReport {
        first_loss,
        final_loss,
        target_scale,
    })
}

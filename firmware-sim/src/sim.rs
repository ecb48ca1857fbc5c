//! The closed loop: a controller (any [`Policy`]) against the plant model, per initial
//! state, with the scenario's changes applied.
//!
//! Per control step k (t_k = k h, h = T/nt):
//!
//! ```text
//! y_k = z_k (+ noise)            what the controller measures
//! u_k = sat(policy(t_k, y_k))    the applied control, clipped to the actuator limits
//! J  += h L(t_k, z_k, u_k)       nominal running cost on the true state
//! z_{k+1} = step(z_k, u_k)       Euler (training rule) or RK4 sub-steps, plant model
//! J  += G(z_nt)
//! ```

use std::time::Instant;

use controller_core::fixed_point::Termination;
use controller_core::models::ProblemModel;
use controller_core::Problem;
use host_support::problems::HostProblem;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};
use serde::Serialize;

use crate::scenario::{Scenario, ScenarioError};

/// What one controller call reports besides the control.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StepInfo {
    /// Fixed-point iterations.
    pub iterations: u32,
    /// Why the solve stopped.
    pub termination: Termination,
    /// Final fixed-point residual.
    pub residual: f64,
}

/// A feedback controller as the simulator sees it.
pub trait Policy {
    /// State dimension the policy expects.
    fn state_dim(&self) -> usize;
    /// Control dimension it produces.
    fn control_dim(&self) -> usize;
    /// Forgets the warm start (called before each trajectory).
    fn reset(&mut self);
    /// The control for the measured state `z` at time `t`, into `u`.
    fn control(&mut self, t: f64, z: &[f64], u: &mut [f64]) -> StepInfo;
    /// The work of the one network gradient a control step evaluates, in the units of
    /// controller-core's `limits` (charged to the process's counted work,
    /// `host_support::work`); 0 for a policy without a network.
    fn network_units(&self) -> u64 {
        0
    }
}

/// One simulated trajectory.
#[derive(Clone, Debug, Default)]
pub struct Trajectory {
    /// Times t_0 … t_nt.
    pub times: Vec<f64>,
    /// True states z_0 … z_nt.
    pub states: Vec<Vec<f64>>,
    /// Applied controls u_0 … u_{nt−1}.
    pub controls: Vec<Vec<f64>>,
    /// Controller reports, one per step.
    pub info: Vec<StepInfo>,
    /// Controller latency per step, nanoseconds (host wall clock).
    pub latency_ns: Vec<u64>,
}

/// Per-initial-state figures (one row of `per_state.csv`).
#[derive(Clone, Debug, Serialize, PartialEq)]
pub struct StateResult {
    /// Row of the initial state in the input.
    pub index: usize,
    /// Closed-loop cost J (nominal costs on the true trajectory).
    pub cost: f64,
    /// Final distance to the target (problem's `target_error`).
    pub target_error: f64,
    /// Bicycles: the smallest distance between two bicycles over the trajectory.
    pub min_pairwise_distance: Option<f64>,
    /// Mean fixed-point iterations per step.
    pub iterations_mean: f64,
    /// Largest fixed-point iteration count of a step.
    pub iterations_max: u32,
    /// Steps whose solve stopped at max_iter.
    pub max_iter_steps: u32,
    /// Steps whose solve reported a non-finite input or map.
    pub non_finite_steps: u32,
    /// Share of steps with a control coordinate on an actuator limit.
    pub active_bound_share: f64,
    /// `true` when the whole trajectory stayed finite *and* every control step was
    /// finite (a non-finite step returns the fallback control, whose trajectory may
    /// stay finite: issue 25 item 7).
    pub finite: bool,
}

/// A failure of the simulation set-up.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// The policy and the problem disagree on a dimension.
    #[error("the controller expects {what} dimension {policy}, the problem has {problem}")]
    Dimension {
        /// Which dimension.
        what: &'static str,
        /// The controller's.
        policy: usize,
        /// The problem's.
        problem: usize,
    },
    /// A model call failed (wrong slice length: an internal error).
    #[error("model evaluation failed: {0}")]
    Model(#[from] controller_core::DimensionError),
}

/// The closed loop for one scenario: everything that does not change between initial
/// states.
pub struct ClosedLoop {
    /// The trained problem: costs and the controller's view.
    pub model: HostProblem<f64>,
    /// The plant (differs under `mismatch`).
    pub plant: HostProblem<f64>,
    /// The scenario.
    pub scenario: Scenario,
    limits: Vec<(f64, f64)>,
    disturbance: Option<Vec<f64>>,
    substeps: u32,
    rk4: bool,
}

impl ClosedLoop {
    /// Sets up the loop for `model` (a built-in [`ProblemModel`] or any
    /// [`HostProblem`]) under `scenario`.
    ///
    /// # Errors
    /// A scenario that does not apply to the problem ([`Scenario::validate`]).
    pub fn new(
        model: impl Into<HostProblem<f64>>,
        scenario: Scenario,
    ) -> Result<Self, ScenarioError> {
        let model = model.into();
        scenario.validate(&model)?;
        let (substeps, rk4) = scenario.integration();
        let plant = scenario
            .plant_model(&model)
            .map_err(|message| ScenarioError::Parameter {
                scenario: "mismatch",
                message,
            })?;
        Ok(Self {
            plant,
            limits: scenario.actuator_limits(&model),
            disturbance: scenario.disturbance(&model),
            model,
            scenario,
            substeps,
            rk4,
        })
    }

    fn derivative(&self, t: f64, z: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), SimError> {
        self.plant.dynamics(t, z, u, out)?;
        if let Some(d) = &self.disturbance {
            out.iter_mut().zip(d).for_each(|(o, di)| *o += di);
        }
        Ok(())
    }

    /// Advances the plant over one control step of length `h` with `u` held.
    fn advance(&self, t: f64, h: f64, z: &mut [f64], u: &[f64]) -> Result<(), SimError> {
        let n = z.len();
        let mut k1 = vec![0.0; n];
        if !self.rk4 {
            self.derivative(t, z, u, &mut k1)?;
            z.iter_mut().zip(&k1).for_each(|(zi, fi)| *zi += h * fi);
            return Ok(());
        }
        let (mut k2, mut k3, mut k4, mut tmp) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; n], vec![0.0; n]);
        let hs = h / self.substeps as f64;
        for s in 0..self.substeps {
            let ts = t + s as f64 * hs;
            self.derivative(ts, z, u, &mut k1)?;
            axpy_into(&mut tmp, z, 0.5 * hs, &k1);
            self.derivative(ts + 0.5 * hs, &tmp, u, &mut k2)?;
            axpy_into(&mut tmp, z, 0.5 * hs, &k2);
            self.derivative(ts + 0.5 * hs, &tmp, u, &mut k3)?;
            axpy_into(&mut tmp, z, hs, &k3);
            self.derivative(ts + hs, &tmp, u, &mut k4)?;
            for i in 0..n {
                z[i] += hs / 6.0 * (k1[i] + 2.0 * k2[i] + 2.0 * k3[i] + k4[i]);
            }
        }
        Ok(())
    }

    /// Simulates one initial state (row `index` of the input) and returns the
    /// trajectory and its figures. `max_iter` is the controller's iteration cap (to count
    /// the steps that hit it).
    pub fn run(
        &self,
        policy: &mut dyn Policy,
        index: usize,
        z0: &[f64],
    ) -> Result<(Trajectory, StateResult), SimError> {
        let n = self.model.state_dim();
        let m = self.model.control_dim();
        if policy.state_dim() != n {
            return Err(SimError::Dimension {
                what: "state",
                policy: policy.state_dim(),
                problem: n,
            });
        }
        if policy.control_dim() != m {
            return Err(SimError::Dimension {
                what: "control",
                policy: policy.control_dim(),
                problem: m,
            });
        }
        if z0.len() != n {
            return Err(SimError::Dimension {
                what: "initial state",
                policy: n,
                problem: z0.len(),
            });
        }
        let nt = self.model.steps();
        let h = self.model.horizon() / nt as f64;
        let mut noise = match self.scenario {
            Scenario::Noise { sigma, seed } => Some((
                ChaCha8Rng::seed_from_u64(
                    seed ^ (index as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15),
                ),
                Normal::new(0.0, sigma)
                    .unwrap_or_else(|_| Normal::new(0.0, 0.0).expect("σ = 0 is valid")),
            )),
            _ => None,
        };
        policy.reset();
        let mut traj = Trajectory::default();
        let mut z = z0.to_vec();
        let mut y = vec![0.0; n];
        let mut u = vec![0.0; m];
        let mut cost = 0.0;
        let mut min_dist = f64::INFINITY;
        let mut active_steps = 0usize;
        let bicycles = match self.model.built_in() {
            Some(ProblemModel::Bicycles(b)) => Some(b),
            _ => None,
        };
        for k in 0..nt {
            let t = k as f64 * h;
            if let Some(b) = bicycles {
                min_dist = min_dist.min(b.min_pairwise_distance(&z)?);
            }
            y.copy_from_slice(&z);
            if let Some((rng, dist)) = noise.as_mut() {
                y.iter_mut().for_each(|yi| *yi += dist.sample(rng));
            }
            let start = Instant::now();
            let info = policy.control(t, &y, &mut u);
            traj.latency_ns.push(start.elapsed().as_nanos() as u64);
            let mut active = false;
            for (uj, &(lo, hi)) in u.iter_mut().zip(&self.limits) {
                *uj = uj.clamp(lo, hi);
                let scale = 1e-6 * hi.abs().max(lo.abs()).max(1.0);
                active |=
                    (lo.is_finite() && *uj <= lo + scale) || (hi.is_finite() && *uj >= hi - scale);
            }
            active_steps += active as usize;
            cost += h * self.model.running_cost(t, &z, &u)?;
            traj.times.push(t);
            traj.states.push(z.clone());
            traj.controls.push(u.clone());
            traj.info.push(info);
            self.advance(t, h, &mut z, &u)?;
        }
        if let Some(b) = bicycles {
            min_dist = min_dist.min(b.min_pairwise_distance(&z)?);
        }
        cost += self.model.terminal_cost(&z)?;
        traj.times.push(nt as f64 * h);
        traj.states.push(z.clone());

        let iters: Vec<u32> = traj.info.iter().map(|i| i.iterations).collect();
        host_support::work::charge(
            policy
                .network_units()
                .saturating_mul(nt as u64)
                .saturating_add(host_support::work::solves(
                    n,
                    m,
                    nt as u64,
                    iters.iter().map(|&i| u64::from(i)).sum(),
                    0,
                ))
                .saturating_add(host_support::work::sweep(n, m, nt as u64)),
        );
        let result = StateResult {
            index,
            cost,
            target_error: self.model.target_error(&z)?,
            min_pairwise_distance: bicycles.map(|_| min_dist),
            iterations_mean: iters.iter().map(|&i| i as f64).sum::<f64>() / nt.max(1) as f64,
            iterations_max: iters.iter().copied().max().unwrap_or(0),
            max_iter_steps: traj
                .info
                .iter()
                .filter(|i| i.termination == Termination::IterationLimit)
                .count() as u32,
            non_finite_steps: traj
                .info
                .iter()
                .filter(|i| i.termination == Termination::NonFinite)
                .count() as u32,
            active_bound_share: active_steps as f64 / nt.max(1) as f64,
            finite: cost.is_finite()
                && traj.states.iter().all(|s| s.iter().all(|x| x.is_finite()))
                && traj
                    .info
                    .iter()
                    .all(|i| i.termination != Termination::NonFinite),
        };
        Ok((traj, result))
    }
}

fn axpy_into(out: &mut [f64], z: &[f64], a: f64, k: &[f64]) {
    for ((o, zi), ki) in out.iter_mut().zip(z).zip(k) {
        *o = zi + a * ki;
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller_core::{Bicycles, Quadrotor};

    /// A hover-ish open-loop policy: constant control.
    struct Constant(Vec<f64>, usize);
    impl Policy for Constant {
        fn state_dim(&self) -> usize {
            self.1
        }
        fn control_dim(&self) -> usize {
            self.0.len()
        }
        fn reset(&mut self) {}
        fn control(&mut self, _t: f64, _z: &[f64], u: &mut [f64]) -> StepInfo {
            u.copy_from_slice(&self.0);
            StepInfo {
                iterations: 1,
                termination: Termination::Converged,
                residual: 0.0,
            }
        }
    }

    #[test]
    fn nominal_cost_is_the_training_discretization() {
        let q = Quadrotor::<f64>::default();
        let model = ProblemModel::Quadrotor(q);
        let u = vec![0.5, 0.01, -0.02, 0.0];
        let lp = ClosedLoop::new(model, Scenario::Nominal).unwrap();
        let z0 = vec![0.05; 12];
        let (traj, res) = lp.run(&mut Constant(u.clone(), 12), 0, &z0).unwrap();
        // Independent forward Euler with the same rule.
        let h = 5.0 / 250.0;
        let mut z = z0.clone();
        let mut j = 0.0;
        let mut f = vec![0.0; 12];
        for k in 0..250 {
            j += h * q.running_cost(k as f64 * h, &z, &u).unwrap();
            q.dynamics(0.0, &z, &u, &mut f).unwrap();
            for i in 0..12 {
                z[i] += h * f[i];
            }
        }
        j += q.terminal_cost(&z).unwrap();
        assert!((res.cost - j).abs() <= 1e-12 * j.abs());
        assert_eq!(traj.states.len(), 251);
        assert_eq!(traj.states.last().unwrap(), &z);
    }

    #[test]
    fn rk4_converges_to_the_exact_flow_and_differs_from_euler() {
        let model = ProblemModel::Bicycles(Bicycles::<f64>::new(2));
        let mut mean = vec![0.0; 8];
        model.initial_mean(&mut mean).unwrap();
        let u = vec![0.2, 0.5, -0.1, 0.3];
        let run = |s| {
            ClosedLoop::new(model, s)
                .unwrap()
                .run(&mut Constant(u.clone(), 8), 0, &mean)
                .unwrap()
                .0
        };
        let e = run(Scenario::Nominal);
        let r8 = run(Scenario::Rk4 { substeps: 8 });
        let r16 = run(Scenario::Rk4 { substeps: 16 });
        let last = |t: &Trajectory| t.states.last().unwrap().clone();
        let d = |a: &[f64], b: &[f64]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0.0, f64::max)
        };
        assert!(
            d(&last(&r8), &last(&r16)) < 1e-8,
            "RK4 sub-steps must agree"
        );
        assert!(
            d(&last(&e), &last(&r16)) > 1e-4,
            "Euler is visibly different"
        );
    }

    #[test]
    fn scenarios_change_what_they_say() {
        let model = ProblemModel::Quadrotor(Quadrotor::<f64>::default());
        let z0 = vec![0.0; 12];
        let u = vec![1.0, 0.0, 0.0, 0.0];
        let run = |s| {
            ClosedLoop::new(model, s)
                .unwrap()
                .run(&mut Constant(u.clone(), 12), 0, &z0)
                .unwrap()
        };
        let (nom, _) = run(Scenario::Nominal);
        let (heavy, _) = run(Scenario::Mismatch {
            parameter: crate::scenario::MismatchParameter::mass(),
            fraction: 0.2,
        });
        assert!(heavy.states.last().unwrap()[2] < nom.states.last().unwrap()[2]);
        let (wind, _) = run(Scenario::Disturbance {
            accel: 0.1,
            torque: 0.0,
        });
        assert!(wind.states.last().unwrap()[0] > 0.5);
        let (sat, res) = run(Scenario::Saturation {
            fraction: 1.0,
            limit: 0.4,
        });
        assert!(sat.controls.iter().all(|c| c[0] == 0.4));
        assert_eq!(res.active_bound_share, 1.0);
        // Noise changes only what the controller sees: under an open-loop policy the
        // plant is untouched (the closed-loop effect is `noise_reaches_the_controller`).
        let (noisy, _) = run(Scenario::Noise {
            sigma: 0.1,
            seed: 1,
        });
        assert_eq!(noisy.states, nom.states);
        assert!(Scenario::Rk4 { substeps: 0 }
            .validate(&model.into())
            .is_err());
        assert!(Scenario::Mismatch {
            parameter: crate::scenario::MismatchParameter::wheelbase(),
            fraction: 0.1
        }
        .validate(&model.into())
        .is_err());
    }

    /// A closed-loop policy: u_j = offset_j − gain · y_j on the first m measured
    /// coordinates (clipped to offset_j ± 1), recording every measurement it is given.
    struct Feedback {
        n: usize,
        offset: Vec<f64>,
        gain: f64,
        seen: Vec<Vec<f64>>,
    }

    impl Policy for Feedback {
        fn state_dim(&self) -> usize {
            self.n
        }
        fn control_dim(&self) -> usize {
            self.offset.len()
        }
        fn reset(&mut self) {
            self.seen.clear();
        }
        fn control(&mut self, _t: f64, z: &[f64], u: &mut [f64]) -> StepInfo {
            self.seen.push(z.to_vec());
            // Clipped to offset ± 1, so that the loop stays finite over the horizon.
            for ((uj, zj), oj) in u.iter_mut().zip(z).zip(&self.offset) {
                *uj = (oj - self.gain * zj).clamp(oj - 1.0, oj + 1.0);
            }
            StepInfo {
                iterations: 1,
                termination: Termination::Converged,
                residual: 0.0,
            }
        }
    }

    fn feedback(n: usize, offset: &[f64]) -> Feedback {
        Feedback {
            n,
            offset: offset.to_vec(),
            gain: 0.5,
            seen: Vec::new(),
        }
    }

    /// Under `noise` the controller measures z + N(0, σ²) per coordinate (mean 0,
    /// standard deviation σ over the whole trajectory), the true trajectory and cost
    /// change through the feedback, the seed fixes the sequence, and nominal measures the
    /// true state exactly.
    #[test]
    fn noise_reaches_the_controller() {
        let model = ProblemModel::Quadrotor(Quadrotor::<f64>::default());
        let z0 = vec![0.1; 12];
        let offset = [9.81, 0.0, 0.0, 0.0];
        let run = |s| {
            let mut p = feedback(12, &offset);
            let (traj, res) = ClosedLoop::new(model, s)
                .unwrap()
                .run(&mut p, 0, &z0)
                .unwrap();
            (traj, res, p.seen)
        };
        let (nom, nom_res, nom_seen) = run(Scenario::Nominal);
        assert_eq!(nom_seen.len(), 250);
        assert_eq!(
            &nom_seen[..],
            &nom.states[..250],
            "nominal measures z exactly"
        );

        let sigma = 0.05;
        let (noisy, noisy_res, seen) = run(Scenario::Noise { sigma, seed: 3 });
        let errors: Vec<f64> = seen
            .iter()
            .zip(&noisy.states)
            .flat_map(|(y, z)| y.iter().zip(z).map(|(a, b)| a - b))
            .collect();
        let count = errors.len() as f64;
        let mean = errors.iter().sum::<f64>() / count;
        let std = (errors.iter().map(|e| (e - mean).powi(2)).sum::<f64>() / count).sqrt();
        // 3000 draws: the sample mean is within 4σ/√3000 and the sample deviation within
        // 10 % of σ with overwhelming probability (and the seed is fixed).
        assert!(mean.abs() < 4.0 * sigma / count.sqrt(), "noise mean {mean}");
        assert!(
            (std / sigma - 1.0).abs() < 0.1,
            "noise std {std} for σ = {sigma}"
        );
        assert_eq!(
            noisy.states[0], z0,
            "the true initial state is not perturbed"
        );
        let gap = noisy
            .states
            .iter()
            .zip(&nom.states)
            .flat_map(|(a, b)| a.iter().zip(b).map(|(x, y)| (x - y).abs()))
            .fold(0.0, f64::max);
        assert!(
            gap > 1e-3,
            "the noisy closed loop follows the nominal one ({gap})"
        );
        assert!(nom_res.cost.is_finite() && noisy_res.cost.is_finite());
        assert_ne!(noisy_res.cost, nom_res.cost);

        let (again, _, _) = run(Scenario::Noise { sigma, seed: 3 });
        assert_eq!(again.states, noisy.states, "the seed fixes the noise");
        let (other, _, _) = run(Scenario::Noise { sigma, seed: 4 });
        assert_ne!(other.states, noisy.states, "another seed, other noise");
        let (silent, _, _) = run(Scenario::Noise {
            sigma: 0.0,
            seed: 3,
        });
        assert_eq!(silent.states, nom.states, "σ = 0 is nominal");
    }

    /// Gravity mismatch changes g and only g: with no thrust the drop scales by exactly
    /// 1 + fraction, and a mass mismatch (which scales the thrust) leaves it unchanged.
    #[test]
    fn gravity_mismatch_scales_the_free_fall() {
        use crate::scenario::MismatchParameter;
        let model = ProblemModel::Quadrotor(Quadrotor::<f64>::default());
        let z0 = vec![0.0; 12];
        let run = |s| {
            ClosedLoop::new(model, s)
                .unwrap()
                .run(&mut Constant(vec![0.0; 4], 12), 0, &z0)
                .unwrap()
                .0
                .states
                .last()
                .unwrap()[2]
        };
        let nominal = run(Scenario::Nominal);
        assert!(nominal < -1.0, "free fall: {nominal}");
        let gravity = run(Scenario::Mismatch {
            parameter: MismatchParameter::gravity(),
            fraction: 0.2,
        });
        assert!(
            (gravity / nominal - 1.2).abs() < 1e-12,
            "{gravity} vs {nominal}"
        );
        let mass = run(Scenario::Mismatch {
            parameter: MismatchParameter::mass(),
            fraction: 0.2,
        });
        assert_eq!(mass, nominal);
    }

    /// Wheelbase mismatch: at constant speed and steering the heading turns by
    /// T v tan δ / K, so a wheelbase 25 % longer turns it 1.25 times less.
    #[test]
    fn wheelbase_mismatch_scales_the_turn() {
        let model = ProblemModel::Bicycles(Bicycles::<f64>::new(2));
        let z0 = vec![0.0, 0.0, 0.3, 1.0, 1.0, 1.0, -0.2, 0.5];
        let u = vec![0.2, 0.0, -0.1, 0.0];
        let turn = |s| {
            let traj = ClosedLoop::new(model, s)
                .unwrap()
                .run(&mut Constant(u.clone(), 8), 0, &z0)
                .unwrap()
                .0;
            let last = traj.states.last().unwrap();
            [last[2] - z0[2], last[6] - z0[6]]
        };
        let nominal = turn(Scenario::Nominal);
        let long = turn(Scenario::Mismatch {
            parameter: crate::scenario::MismatchParameter::wheelbase(),
            fraction: 0.25,
        });
        for (a, b) in nominal.iter().zip(&long) {
            assert!(a.abs() > 0.1, "the bicycles turn: {a}");
            assert!((a / b - 1.25).abs() < 1e-12, "{a} vs {b}");
        }
    }

    /// Disturbance on the bicycles: with no control the speed grows by accel · T and the
    /// heading by torque · T on every bicycle; on the quadrotor `torque` drives every
    /// angular rate.
    #[test]
    fn disturbance_pushes_speeds_headings_and_rates() {
        let model = ProblemModel::Bicycles(Bicycles::<f64>::new(2));
        let z0 = vec![0.0, 0.0, 0.3, 1.0, 1.0, 1.0, -0.2, 0.5];
        let (accel, torque) = (0.05, -0.02);
        let traj = ClosedLoop::new(model, Scenario::Disturbance { accel, torque })
            .unwrap()
            .run(&mut Constant(vec![0.0; 4], 8), 0, &z0)
            .unwrap()
            .0;
        let horizon = model.horizon();
        let last = traj.states.last().unwrap();
        for b in 0..2 {
            let dpsi = last[4 * b + 2] - z0[4 * b + 2];
            let dv = last[4 * b + 3] - z0[4 * b + 3];
            assert!((dv - accel * horizon).abs() < 1e-12, "speed {dv}");
            assert!((dpsi - torque * horizon).abs() < 1e-12, "heading {dpsi}");
        }
        let quad = ProblemModel::Quadrotor(Quadrotor::<f64>::default());
        let traj = ClosedLoop::new(quad, Scenario::Disturbance { accel: 0.0, torque })
            .unwrap()
            .run(&mut Constant(vec![9.81, 0.0, 0.0, 0.0], 12), 0, &[0.0; 12])
            .unwrap()
            .0;
        let last = traj.states.last().unwrap();
        for rate in &last[9..12] {
            assert!(
                (rate - torque * quad.horizon()).abs() < 1e-12,
                "rate {rate}"
            );
        }
    }
}

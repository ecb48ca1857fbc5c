//! The problem of a run: which one, and its constants in the form run files record.
//!
//! The constants have one definition, controller-core's models and their `Default`
//! (docs/problems.md); [`ProblemConfig`] is the serde form that `summary.json` and the
//! checkpoints keep (field names `nt`, `delta_max`, `init_std`, as run files have always
//! had them), converted both ways with [`ProblemConfig::from_model`] and
//! [`ProblemConfig::to_model`].

use clap::ValueEnum;
use controller_core::models::{
    Bicycles, ProblemModel, Quadrotor, BICYCLE_CONTROL_DIM, BICYCLE_STATE_DIM,
    QUADROTOR_CONTROL_DIM, QUADROTOR_STATE_DIM,
};
use controller_core::Problem;
use host_support::states::{sample_states, InvalidDistribution, StateSet};
use serde::{Deserialize, Serialize};

/// The number of bicycles when none is given.
pub const BIKE_DEFAULT_COUNT: usize = 5;
/// The most bicycles a run accepts.
pub const BIKE_MAX_COUNT: usize = 1000;

/// Which benchmark problem.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ProblemKind {
    /// Quadrotor with exponential running cost (n = 12, m = 4).
    Quadrotor,
    /// N bicycles swapping places on a circle (n = 4N, m = 2N).
    Bicycles,
}

/// Quadrotor constants (docs/problems.md, "Quadrotor").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct QuadrotorConfig {
    /// Mass M.
    pub mass: f64,
    /// Gravity g.
    pub gravity: f64,
    /// Running-cost exponent β.
    pub beta: f64,
    /// Terminal weight α_G.
    pub terminal_weight: f64,
    /// Target state (12 values).
    pub target: Vec<f64>,
    /// Initial std of z[0..6].
    pub init_std: f64,
    /// Horizon T (s).
    pub horizon: f64,
    /// Time steps nt.
    pub nt: usize,
}

/// Multi-bicycle constants (docs/problems.md, "Multi-bicycle").
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BicyclesConfig {
    /// Number of bicycles N.
    pub count: usize,
    /// Wheelbase K.
    pub wheelbase: f64,
    /// Steering bound δ_max (rad).
    pub delta_max: f64,
    /// Acceleration bound a_max.
    pub accel_max: f64,
    /// Circle radius R.
    pub radius: f64,
    /// Tracking weight q.
    pub tracking_weight: f64,
    /// Interaction weight α_W.
    pub interaction_weight: f64,
    /// Interaction radius r.
    pub interaction_radius: f64,
    /// Terminal weight α_G.
    pub terminal_weight: f64,
    /// Initial std of position, heading and speed.
    pub init_std: f64,
    /// Horizon T (s).
    pub horizon: f64,
    /// Time steps nt.
    pub nt: usize,
}

/// A fully specified problem instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ProblemConfig {
    /// The quadrotor.
    Quadrotor(QuadrotorConfig),
    /// N bicycles.
    Bicycles(BicyclesConfig),
}

impl ProblemConfig {
    /// The quadrotor with controller-core's default constants (docs/problems.md).
    pub fn default_quadrotor() -> Self {
        Self::from_model(&ProblemModel::Quadrotor(Quadrotor::default()))
    }

    /// `count` bicycles with controller-core's default constants (docs/problems.md).
    pub fn default_bicycles(count: usize) -> Self {
        Self::from_model(&ProblemModel::Bicycles(Bicycles::new(count)))
    }

    /// The run-file form of a controller-core model (the inverse of
    /// [`ProblemConfig::to_model`]).
    pub fn from_model(model: &ProblemModel<f64>) -> Self {
        match model {
            ProblemModel::Quadrotor(q) => ProblemConfig::Quadrotor(QuadrotorConfig {
                mass: q.mass,
                gravity: q.gravity,
                beta: q.beta,
                terminal_weight: q.terminal_weight,
                target: q.target.to_vec(),
                init_std: q.initial_std,
                horizon: q.horizon,
                nt: q.steps,
            }),
            ProblemModel::Bicycles(b) => ProblemConfig::Bicycles(BicyclesConfig {
                count: b.count,
                wheelbase: b.wheelbase,
                delta_max: b.steer_max,
                accel_max: b.accel_max,
                radius: b.radius,
                tracking_weight: b.tracking_weight,
                interaction_weight: b.interaction_weight,
                interaction_radius: b.interaction_radius,
                terminal_weight: b.terminal_weight,
                init_std: b.initial_std,
                horizon: b.horizon,
                nt: b.steps,
            }),
        }
    }

    /// The controller-core model with these constants: the one definition of the
    /// problem that the engine, the blob and the simulator use.
    pub fn to_model(&self) -> ProblemModel<f64> {
        match self {
            ProblemConfig::Quadrotor(q) => {
                let mut target = [0.0; QUADROTOR_STATE_DIM];
                for (t, &v) in target.iter_mut().zip(&q.target) {
                    *t = v;
                }
                ProblemModel::Quadrotor(Quadrotor {
                    mass: q.mass,
                    gravity: q.gravity,
                    beta: q.beta,
                    terminal_weight: q.terminal_weight,
                    target,
                    initial_std: q.init_std,
                    horizon: q.horizon,
                    steps: q.nt,
                })
            }
            ProblemConfig::Bicycles(b) => ProblemModel::Bicycles(Bicycles {
                count: b.count,
                wheelbase: b.wheelbase,
                steer_max: b.delta_max,
                accel_max: b.accel_max,
                radius: b.radius,
                tracking_weight: b.tracking_weight,
                interaction_weight: b.interaction_weight,
                interaction_radius: b.interaction_radius,
                terminal_weight: b.terminal_weight,
                initial_std: b.init_std,
                horizon: b.horizon,
                steps: b.nt,
            }),
        }
    }

    /// Mean and per-coordinate standard deviation of the problem's initial distribution ρ
    /// (independent normals), from the controller-core model (docs/problems.md): quadrotor,
    /// mean 0 and std `init_std` for position and angles, 0 for the velocities; bicycles,
    /// the start, reference heading and speed of each bicycle with std `init_std`.
    pub fn initial_distribution(&self) -> (Vec<f64>, Vec<f64>) {
        let model = self.to_model();
        let n = model.state_dim();
        let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
        // The slices have the model's own length, so these cannot fail.
        let _ = model.initial_mean(&mut mean);
        let _ = model.initial_std(&mut std);
        (mean, std)
    }

    /// Draws `count` initial states from `seed` (see [`ProblemConfig::initial_distribution`]
    /// and [`sample_states`]).
    ///
    /// # Errors
    /// A distribution that cannot be sampled (non-finite constants), or a set too large
    /// for the machine's memory.
    pub fn sample(&self, count: usize, seed: u64) -> Result<StateSet, InvalidDistribution> {
        let (mean, std) = self.initial_distribution();
        sample_states(&mean, &std, count, seed)
    }

    /// Which problem.
    pub fn kind(&self) -> ProblemKind {
        match self {
            ProblemConfig::Quadrotor(_) => ProblemKind::Quadrotor,
            ProblemConfig::Bicycles(_) => ProblemKind::Bicycles,
        }
    }

    /// State dimension n.
    pub fn state_dim(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(_) => QUADROTOR_STATE_DIM,
            ProblemConfig::Bicycles(b) => BICYCLE_STATE_DIM * b.count,
        }
    }

    /// Control dimension m.
    pub fn control_dim(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(_) => QUADROTOR_CONTROL_DIM,
            ProblemConfig::Bicycles(b) => BICYCLE_CONTROL_DIM * b.count,
        }
    }

    /// Horizon T in seconds.
    pub fn horizon(&self) -> f64 {
        match self {
            ProblemConfig::Quadrotor(q) => q.horizon,
            ProblemConfig::Bicycles(b) => b.horizon,
        }
    }

    /// Number of time steps nt.
    pub fn nt(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(q) => q.nt,
            ProblemConfig::Bicycles(b) => b.nt,
        }
    }

    /// Time step h = T / nt.
    pub fn step(&self) -> f64 {
        self.horizon() / self.nt() as f64
    }

    /// Short human description, e.g. `quadrotor` or `5 bicycles`.
    pub fn describe(&self) -> String {
        match self {
            ProblemConfig::Quadrotor(_) => "quadrotor".to_owned(),
            ProblemConfig::Bicycles(b) if b.count == 1 => "1 bicycle".to_owned(),
            ProblemConfig::Bicycles(b) => format!("{} bicycles", b.count),
        }
    }
}

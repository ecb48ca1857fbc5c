//! The problem of a run: which one, and its constants in the form run files record.
//!
//! The constants have one definition, controller-core's models and their `Default`
//! (docs/problems.md); [`ProblemConfig`] is the serde form that `summary.json` and the
//! checkpoints keep (field names `nt`, `delta_max`, `init_std`, as run files have always
//! had them), converted both ways with [`ProblemConfig::from_model`] and
//! [`ProblemConfig::to_model`]. A problem type that a user's crate registered
//! ([`host_support::problems::register`]) is [`ProblemConfig::Record`]: its record, as
//! blobs keep it.

use clap::ValueEnum;
use controller_core::models::{
    Bicycles, ProblemModel, Quadrotor, BICYCLE_CONTROL_DIM, BICYCLE_STATE_DIM,
    QUADROTOR_CONTROL_DIM, QUADROTOR_STATE_DIM,
};
use controller_core::record::{ProblemRecord, RecordError};
use controller_core::Problem;
use host_support::problems::{HostProblem, Registered};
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
    /// Number of circles K (absent in run files of the single circle, which predate it).
    #[serde(default = "one_circle", skip_serializing_if = "is_one_circle")]
    pub circles: usize,
}

fn one_circle() -> usize {
    1
}

fn is_one_circle(k: &usize) -> bool {
    *k == 1
}

/// A registered problem (a user's crate's, [`host_support::problems`]) with its
/// constants: run files keep its record (`{"kind": "record", "id": …, "name": …,
/// "constants": {…}}`), and reading one back builds the problem through the registry,
/// so a record that this program does not know, or with a bad constant, is refused
/// when the file is read.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(try_from = "ProblemRecord", into = "ProblemRecord")]
pub struct RecordConfig(Registered<f64>);

impl RecordConfig {
    /// The registered problem of `record`: [`RecordError::UnknownProblem`] for a record
    /// no registered type reads (built-in records included: they have their own
    /// [`ProblemConfig`] variants).
    pub fn new(record: &ProblemRecord) -> Result<Self, RecordError> {
        match HostProblem::<f64>::from_record(record)? {
            HostProblem::Registered(r) => Ok(Self(r)),
            HostProblem::BuiltIn(_) => Err(RecordError::UnknownProblem {
                id: record.id,
                name: record.name,
            }),
        }
    }

    /// The record.
    pub fn record(&self) -> &ProblemRecord {
        self.0.record()
    }

    /// The problem.
    pub fn problem(&self) -> &Registered<f64> {
        &self.0
    }
}

impl TryFrom<ProblemRecord> for RecordConfig {
    type Error = String;
    fn try_from(record: ProblemRecord) -> Result<Self, String> {
        Self::new(&record).map_err(|e| match e {
            RecordError::UnknownProblem { .. } => format!(
                "{e}: this program knows {}",
                host_support::problems::known_problems()
            ),
            e => e.to_string(),
        })
    }
}

impl From<RecordConfig> for ProblemRecord {
    fn from(c: RecordConfig) -> Self {
        c.record().clone()
    }
}

/// A fully specified problem instance.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum ProblemConfig {
    /// The quadrotor.
    Quadrotor(QuadrotorConfig),
    /// N bicycles.
    Bicycles(BicyclesConfig),
    /// A registered problem, by its record.
    Record(RecordConfig),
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
                circles: b.circles,
            }),
        }
    }

    /// The problem with these constants: the one definition of the problem that the
    /// engine, the blob and the simulator use (controller-core's model for the built-in
    /// problems).
    pub fn to_model(&self) -> HostProblem<f64> {
        match self {
            ProblemConfig::Quadrotor(q) => HostProblem::BuiltIn(quadrotor_model(q)),
            ProblemConfig::Bicycles(b) => HostProblem::BuiltIn(bicycles_model(b)),
            ProblemConfig::Record(r) => HostProblem::Registered(r.problem().clone()),
        }
    }

    /// The registered problem of `record`, or the built-in one.
    pub fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
        match ProblemModel::<f64>::from_record(record) {
            Err(RecordError::UnknownProblem { .. }) => RecordConfig::new(record).map(Self::Record),
            built_in => built_in.map(|m| Self::from_model(&m)),
        }
    }

    /// The run-file form of a host problem.
    pub fn from_host(problem: &HostProblem<f64>) -> Self {
        match problem {
            HostProblem::BuiltIn(m) => Self::from_model(m),
            HostProblem::Registered(r) => Self::Record(RecordConfig(r.clone())),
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

    /// Which built-in problem; `None` for a registered one.
    pub fn kind(&self) -> Option<ProblemKind> {
        match self {
            ProblemConfig::Quadrotor(_) => Some(ProblemKind::Quadrotor),
            ProblemConfig::Bicycles(_) => Some(ProblemKind::Bicycles),
            ProblemConfig::Record(_) => None,
        }
    }

    /// The problem's record name (`quadrotor`, `bicycles`, or a registered problem's).
    pub fn name(&self) -> &str {
        match self {
            ProblemConfig::Quadrotor(_) => "quadrotor",
            ProblemConfig::Bicycles(_) => "bicycles",
            ProblemConfig::Record(r) => r.problem().entry().name,
        }
    }

    /// State dimension n.
    pub fn state_dim(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(_) => QUADROTOR_STATE_DIM,
            ProblemConfig::Bicycles(b) => BICYCLE_STATE_DIM * b.count,
            ProblemConfig::Record(_) => self.to_model().state_dim(),
        }
    }

    /// Control dimension m.
    pub fn control_dim(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(_) => QUADROTOR_CONTROL_DIM,
            ProblemConfig::Bicycles(b) => BICYCLE_CONTROL_DIM * b.count,
            ProblemConfig::Record(_) => self.to_model().control_dim(),
        }
    }

    /// Horizon T in seconds.
    pub fn horizon(&self) -> f64 {
        match self {
            ProblemConfig::Quadrotor(q) => q.horizon,
            ProblemConfig::Bicycles(b) => b.horizon,
            ProblemConfig::Record(_) => self.to_model().horizon(),
        }
    }

    /// Number of time steps nt.
    pub fn nt(&self) -> usize {
        match self {
            ProblemConfig::Quadrotor(q) => q.nt,
            ProblemConfig::Bicycles(b) => b.nt,
            ProblemConfig::Record(_) => self.to_model().steps(),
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
            ProblemConfig::Record(r) => r.problem().entry().name.to_owned(),
        }
    }
}

/// The controller-core model of quadrotor constants.
fn quadrotor_model(q: &QuadrotorConfig) -> ProblemModel<f64> {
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

/// The controller-core model of bicycle constants.
fn bicycles_model(b: &BicyclesConfig) -> ProblemModel<f64> {
    ProblemModel::Bicycles(Bicycles {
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
        circles: b.circles,
    })
}

//! Closed-loop test conditions: how the simulated world differs from the one the
//! controller was trained for.
//!
//! | scenario | what changes | parameter |
//! |---|---|---|
//! | `nominal` | nothing: forward Euler with the training step, the exact training discretization | — |
//! | `rk4` | the plant is integrated with RK4 and `substeps` sub-steps per control step (control held) | `substeps` |
//! | `noise` | the controller sees `z + N(0, σ²)` per coordinate | `sigma`, `seed` |
//! | `disturbance` | a constant unmodelled acceleration on the channels the problem declares ([`HostProblem::disturbance_channels`]): quadrotor, `accel` on vx and vy (wind) and `torque` on every angular rate; bicycles, `accel` on every speed and `torque` on every heading rate | `accel`, `torque` |
//! | `mismatch` | a real constant of the problem record is off by a fraction (quadrotor `mass` or `gravity`, bicycles `wheelbase`, any of a registered problem's) | `parameter`, `fraction` |
//! | `saturation` | the actuators clip harder than trained: bounded coordinates to `fraction` × their bound; unbounded ones (the quadrotor) to `|u_j| ≤ limit` | `fraction`, `limit` |
//!
//! Every scenario except `rk4` steps the plant with the training rule; costs are always
//! the nominal problem's running and terminal costs along the true (not the measured)
//! trajectory, with the left rule at the control instants.

use controller_core::record::{ConstantKind, Name};
use controller_core::Problem;
use host_support::problems::{DisturbanceKind, HostProblem};
use serde::{Deserialize, Serialize};

/// Which plant constant a `mismatch` scenario changes: a real constant of the problem's
/// record, by name.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(transparent)]
pub struct MismatchParameter(pub Name);

impl MismatchParameter {
    /// The constant called `name`; `None` if `name` is not a valid record name.
    pub fn named(name: &str) -> Option<Self> {
        Name::new(name).ok().map(Self)
    }

    /// The quadrotor's mass M.
    pub fn mass() -> Self {
        Self::named("mass").unwrap_or_else(|| unreachable!("a valid name"))
    }

    /// The quadrotor's gravity g.
    pub fn gravity() -> Self {
        Self::named("gravity").unwrap_or_else(|| unreachable!("a valid name"))
    }

    /// The bicycles' wheelbase K.
    pub fn wheelbase() -> Self {
        Self::named("wheelbase").unwrap_or_else(|| unreachable!("a valid name"))
    }

    /// The default constant of `model`'s mismatch: the quadrotor's mass, the bicycles'
    /// wheelbase; none for a registered problem (its user names one).
    pub fn default_for(model: &HostProblem<f64>) -> Option<Self> {
        use controller_core::models::ProblemModel;
        match model.built_in()? {
            ProblemModel::Quadrotor(_) => Some(Self::mass()),
            ProblemModel::Bicycles(_) => Some(Self::wheelbase()),
        }
    }
}

impl std::str::FromStr for MismatchParameter {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, String> {
        Name::new(s)
            .map(Self)
            .map_err(|e| format!("not a constant name ({e})"))
    }
}

impl std::fmt::Display for MismatchParameter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        self.0.fmt(f)
    }
}

/// A closed-loop test condition (see the module docs).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Scenario {
    /// The training discretization exactly.
    Nominal,
    /// RK4 plant integration with sub-steps.
    Rk4 {
        /// Sub-steps per control step (≥ 1).
        substeps: u32,
    },
    /// Gaussian measurement noise.
    Noise {
        /// Standard deviation per state coordinate.
        sigma: f64,
        /// Seed of the noise sequence.
        seed: u64,
    },
    /// Constant unmodelled accelerations.
    Disturbance {
        /// Linear acceleration.
        accel: f64,
        /// Angular acceleration (quadrotor) or heading-rate disturbance (bicycles).
        torque: f64,
    },
    /// A plant constant off by a fraction.
    Mismatch {
        /// Which constant.
        parameter: MismatchParameter,
        /// Relative change: the plant uses `(1 + fraction) ×` the trained value.
        fraction: f64,
    },
    /// Tighter actuator limits than trained.
    Saturation {
        /// Bounded coordinates are clipped to `fraction ×` their bound.
        fraction: f64,
        /// Unbounded coordinates are clipped to `|u_j| ≤ limit`.
        limit: f64,
    },
}

/// A scenario that cannot be applied.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ScenarioError {
    /// A parameter is out of range.
    #[error("scenario `{scenario}`: {message}")]
    Parameter {
        /// Scenario name.
        scenario: &'static str,
        /// What is wrong and what to do.
        message: String,
    },
}

impl Scenario {
    /// The scenario's name as used on the command line and in reports.
    pub fn name(&self) -> &'static str {
        match self {
            Self::Nominal => "nominal",
            Self::Rk4 { .. } => "rk4",
            Self::Noise { .. } => "noise",
            Self::Disturbance { .. } => "disturbance",
            Self::Mismatch { .. } => "mismatch",
            Self::Saturation { .. } => "saturation",
        }
    }

    /// Checks the parameters against the problem they will be applied to.
    pub fn validate(&self, model: &HostProblem<f64>) -> Result<(), ScenarioError> {
        let bad = |scenario, message: String| Err(ScenarioError::Parameter { scenario, message });
        match *self {
            Self::Nominal => Ok(()),
            Self::Rk4 { substeps }
                if !controller_core::limits::SUBSTEPS.contains(f64::from(substeps)) =>
            {
                bad(
                    "rk4",
                    format!(
                        "--substeps {substeps}: use 1 to {}",
                        controller_core::limits::SUBSTEPS.max
                    ),
                )
            }
            Self::Noise { sigma, .. } if !(sigma.is_finite() && sigma >= 0.0) => {
                bad("noise", format!("sigma = {sigma}: use a finite value ≥ 0"))
            }
            Self::Disturbance { accel, torque } if !(accel.is_finite() && torque.is_finite()) => {
                bad("disturbance", "accel and torque must be finite".into())
            }
            Self::Disturbance { .. } if model.disturbance_channels().is_empty() => bad(
                "disturbance",
                format!(
                    "the {} problem declares no disturbance channels (ProblemType::disturbance_channels); use another scenario",
                    model.name()
                ),
            ),
            Self::Mismatch {
                parameter,
                fraction,
            } => {
                if !(fraction.is_finite() && fraction > -1.0) {
                    return bad(
                        "mismatch",
                        format!("fraction = {fraction}: use a value > −1"),
                    );
                }
                let spec = model
                    .constant_specs()
                    .iter()
                    .find(|c| parameter.0 == *c.name);
                match spec {
                    Some(c) if c.kind == ConstantKind::Real => self
                        .plant_model(model)
                        .map(drop)
                        .or_else(|e| bad("mismatch", e)),
                    _ => {
                        let reals: Vec<&str> = model
                            .constant_specs()
                            .iter()
                            .filter(|c| c.kind == ConstantKind::Real)
                            .map(|c| c.name)
                            .collect();
                        bad(
                            "mismatch",
                            format!(
                                "parameter {parameter} is not a real constant of the {} problem; use one of {}",
                                model.name(),
                                reals.join(", ")
                            ),
                        )
                    }
                }
            }
            Self::Saturation { fraction, limit } => {
                if !(fraction.is_finite() && fraction > 0.0 && fraction <= 1.0) {
                    bad(
                        "saturation",
                        format!("fraction = {fraction}: use 0 < fraction ≤ 1"),
                    )
                } else if limit.is_nan() || limit <= 0.0 {
                    bad("saturation", format!("limit = {limit}: use a value > 0"))
                } else {
                    Ok(())
                }
            }
            _ => Ok(()),
        }
    }

    /// The plant's model: the trained one, with a constant of its record scaled by
    /// `1 + fraction` under `mismatch` (the record read back, so that the changed
    /// constant passes its domain check); the message says why it cannot be built.
    pub fn plant_model(&self, model: &HostProblem<f64>) -> Result<HostProblem<f64>, String> {
        let Self::Mismatch {
            parameter,
            fraction,
        } = *self
        else {
            return Ok(model.clone());
        };
        let mut record = model.record().map_err(|e| e.to_string())?;
        let name = parameter.0.as_str();
        let value = record
            .get(name)
            .ok_or_else(|| format!("the problem has no constant {name}"))?;
        record.constants.set(name, value * (1.0 + fraction));
        HostProblem::from_record(&record)
            .map_err(|e| format!("fraction = {fraction}: the plant is not a valid problem: {e}"))
    }

    /// The constant acceleration added to the plant's state derivative (length n), or
    /// `None`: `accel` on the problem's linear channels, `torque` on its angular ones.
    pub fn disturbance(&self, model: &HostProblem<f64>) -> Option<Vec<f64>> {
        let Self::Disturbance { accel, torque } = *self else {
            return None;
        };
        let mut d = vec![0.0; model.state_dim()];
        for c in model.disturbance_channels() {
            if let Some(di) = d.get_mut(c.state) {
                *di = match c.kind {
                    DisturbanceKind::Linear => accel,
                    DisturbanceKind::Angular => torque,
                };
            }
        }
        Some(d)
    }

    /// The actuator limits (lo, hi) per control coordinate under this scenario.
    pub fn actuator_limits(&self, model: &HostProblem<f64>) -> Vec<(f64, f64)> {
        let m = model.control_dim();
        (0..m)
            .map(|j| {
                let (lo, hi) = model
                    .control_bounds(j)
                    .unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
                match *self {
                    Self::Saturation { fraction, limit } => {
                        if lo.is_finite() && hi.is_finite() {
                            (lo * fraction, hi * fraction)
                        } else {
                            (lo.max(-limit), hi.min(limit))
                        }
                    }
                    _ => (lo, hi),
                }
            })
            .collect()
    }

    /// Sub-steps per control step, and whether they use RK4.
    pub fn integration(&self) -> (u32, bool) {
        match *self {
            Self::Rk4 { substeps } => (substeps, true),
            _ => (1, false),
        }
    }
}

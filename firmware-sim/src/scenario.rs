//! Closed-loop test conditions: how the simulated world differs from the one the
//! controller was trained for.
//!
//! | scenario | what changes | parameter |
//! |---|---|---|
//! | `nominal` | nothing: forward Euler with the training step, the exact training discretization | — |
//! | `rk4` | the plant is integrated with RK4 and `substeps` sub-steps per control step (control held) | `substeps` |
//! | `noise` | the controller sees `z + N(0, σ²)` per coordinate | `sigma`, `seed` |
//! | `disturbance` | a constant unmodelled acceleration: quadrotor, `accel` on vx and vy (wind) and `torque` on every angular rate; bicycles, `accel` on every speed and `torque` on every heading rate | `accel`, `torque` |
//! | `mismatch` | a plant constant is off by a fraction: quadrotor `mass` or `gravity`, bicycles `wheelbase` | `parameter`, `fraction` |
//! | `saturation` | the actuators clip harder than trained: bounded coordinates to `fraction` × their bound; unbounded ones (the quadrotor) to `|u_j| ≤ limit` | `fraction`, `limit` |
//!
//! Every scenario except `rk4` steps the plant with the training rule; costs are always
//! the nominal problem's running and terminal costs along the true (not the measured)
//! trajectory, with the left rule at the control instants.

use controller_core::models::ProblemModel;
use serde::{Deserialize, Serialize};

/// Which plant constant a `mismatch` scenario changes.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum MismatchParameter {
    /// Quadrotor mass M.
    Mass,
    /// Quadrotor gravity g.
    Gravity,
    /// Bicycle wheelbase K.
    Wheelbase,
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
    pub fn validate(&self, model: &ProblemModel<f64>) -> Result<(), ScenarioError> {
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
                match (parameter, model) {
                    (
                        MismatchParameter::Mass | MismatchParameter::Gravity,
                        ProblemModel::Quadrotor(_),
                    )
                    | (MismatchParameter::Wheelbase, ProblemModel::Bicycles(_)) => Ok(()),
                    (p, m) => bad(
                        "mismatch",
                        format!(
                            "parameter {p:?} does not exist for the {} problem",
                            m.name()
                        ),
                    ),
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

    /// The plant's model: the trained one, with a constant changed under `mismatch`.
    pub fn plant_model(&self, model: &ProblemModel<f64>) -> ProblemModel<f64> {
        let mut plant = *model;
        if let Self::Mismatch {
            parameter,
            fraction,
        } = *self
        {
            let k = 1.0 + fraction;
            match (&mut plant, parameter) {
                (ProblemModel::Quadrotor(q), MismatchParameter::Mass) => q.mass *= k,
                (ProblemModel::Quadrotor(q), MismatchParameter::Gravity) => q.gravity *= k,
                (ProblemModel::Bicycles(b), MismatchParameter::Wheelbase) => b.wheelbase *= k,
                _ => {}
            }
        }
        plant
    }

    /// The constant acceleration added to the plant's state derivative (length n), or
    /// `None`.
    pub fn disturbance(&self, model: &ProblemModel<f64>) -> Option<Vec<f64>> {
        let Self::Disturbance { accel, torque } = *self else {
            return None;
        };
        let mut d = match model {
            ProblemModel::Quadrotor(_) => vec![0.0; 12],
            ProblemModel::Bicycles(b) => vec![0.0; 4 * b.count],
        };
        match model {
            ProblemModel::Quadrotor(_) => {
                d[6] = accel;
                d[7] = accel;
                d[9] = torque;
                d[10] = torque;
                d[11] = torque;
            }
            ProblemModel::Bicycles(_) => {
                for block in d.chunks_exact_mut(4) {
                    block[2] = torque;
                    block[3] = accel;
                }
            }
        }
        Some(d)
    }

    /// The actuator limits (lo, hi) per control coordinate under this scenario.
    pub fn actuator_limits(&self, model: &ProblemModel<f64>) -> Vec<(f64, f64)> {
        use controller_core::Problem;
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

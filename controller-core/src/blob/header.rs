//! [`BlobHeader`]: what a blob says about itself (problem, network shape, solver
//! settings, provenance, bounds, payload), and its validation against the problem and
//! [`crate::limits`].

use core::fmt;

use serde::{Deserialize, Serialize};

use super::error::{invalid, BlobError};
use super::format::{ElementType, MAX_BOUND_PATTERN};
use crate::fixed_point::FixedPointSettings;
use crate::limits::StepDimensions;
use crate::models::{ProblemModel, BICYCLE_CONTROL_DIM, QUADROTOR_CONTROL_DIM};
use crate::problem::Problem;
use crate::scalar::Real;
use crate::value_net::NetworkShape;

/// The activation function of the value network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// σ(x) = log(eˣ + e⁻ˣ), the antiderivative of tanh (the paper's; see
    /// [`crate::value_net`]).
    LogCosh,
}

/// How the network was trained (docs/method.md, "The method, discretized").
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum GradientMode {
    /// Jacobian-free backpropagation (the default).
    Jfb,
    /// The exact gradient of the implicit map.
    Implicit,
    /// Differentiation through `k` unrolled fixed-point iterations.
    Unrolled {
        /// Number of iterations K.
        k: u32,
    },
    /// Jacobian-free backpropagation through the Newton-scaled (diagonally
    /// preconditioned) map.
    JfbDiagonal,
    /// Jacobian-free backpropagation through `k` applications of the map.
    JfbSteps {
        /// Number of attached steps K.
        k: u32,
    },
}

impl fmt::Display for GradientMode {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Jfb => f.write_str("jfb"),
            Self::Implicit => f.write_str("implicit"),
            Self::Unrolled { k } => write!(f, "unrolled(k={k})"),
            Self::JfbDiagonal => f.write_str("jfb-diag"),
            Self::JfbSteps { k } => write!(f, "jfb-k(k={k})"),
        }
    }
}

/// Where the weights came from.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Provenance {
    /// The training run's seed.
    pub seed: u64,
    /// Epochs trained.
    pub epochs: u32,
    /// The gradient mode of the training.
    pub mode: GradientMode,
    /// The training loss after the last epoch (finite).
    pub final_loss: f64,
}

/// What the payload holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Payload {
    /// Element encoding.
    pub element: ElementType,
    /// Number of parameters: [`NetworkShape::param_count`] of the header's network
    /// (whatever the element type; the bytes follow from [`ElementType::payload_bytes`]).
    pub len: u32,
}

/// The box bounds of one control coordinate (`None`: unbounded on that side).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct ControlBound {
    /// Lower bound, or `None` for −∞.
    pub lower: Option<f64>,
    /// Upper bound, or `None` for +∞.
    pub upper: Option<f64>,
}

impl ControlBound {
    /// From a problem's `(lo, hi)`, mapping infinities to `None`.
    pub fn from_pair(lo: f64, hi: f64) -> Self {
        let finite = |x: f64| x.is_finite().then_some(x);
        Self {
            lower: finite(lo),
            upper: finite(hi),
        }
    }
}

/// The control bounds as a repeating pattern: control coordinate `j` has the bounds of
/// entry `j mod len` (quadrotor: 4 entries, one per control, all unbounded; bicycles: 2
/// entries, (δ, a), repeated for every bicycle).
pub type BoundPattern = heapless::Vec<ControlBound, MAX_BOUND_PATTERN>;

/// Everything a controller needs besides the weights, postcard-encoded after the
/// version (fields in this order; see `docs/blob-format.md`).
///
/// The horizon T and the number of steps nt (h = T / nt) are constants of the problem.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlobHeader {
    /// The problem with every constant.
    pub problem: ProblemModel<f64>,
    /// n, which must equal the problem's state dimension.
    pub state_dim: u32,
    /// m, which must equal the problem's control dimension.
    pub control_dim: u32,
    /// The value network's dimensions (input_dim = n + 1).
    pub network: NetworkShape,
    /// The activation (always [`Activation::LogCosh`] in version 1).
    pub activation: Activation,
    /// The deployed fixed-point solver's α, tol, max_iter and halvings.
    pub solver: FixedPointSettings<f64>,
    /// The control box, written out for other tools; must equal the one the problem's
    /// constants imply ([`bound_pattern`]).
    pub bounds: BoundPattern,
    /// Training provenance.
    pub provenance: Provenance,
    /// Element type and count of the payload.
    pub payload: Payload,
}

/// The bound pattern the problem's constants imply (see [`BoundPattern`]).
pub fn bound_pattern(problem: &ProblemModel<f64>) -> BoundPattern {
    let block = match problem {
        ProblemModel::Quadrotor(_) => QUADROTOR_CONTROL_DIM,
        ProblemModel::Bicycles(_) => BICYCLE_CONTROL_DIM,
    };
    let mut pattern = BoundPattern::new();
    for j in 0..block.min(MAX_BOUND_PATTERN) {
        if let Some((lo, hi)) = problem.control_bounds(j) {
            // Capacity is MAX_BOUND_PATTERN and j < MAX_BOUND_PATTERN: never full.
            let _ = pattern.push(ControlBound::from_pair(lo, hi));
        }
    }
    pattern
}

/// Checks that every constant of a problem is finite and in its domain (masses, wheel
/// bases, bounds, radii and horizons positive, weights and standard deviations
/// non-negative, δ_max < π/2, at least one step and one bicycle). Generic so that the
/// controller can check the constants again after converting them to f32.
///
/// Then the limits of [`crate::limits::check_model`]: sizes (nt, N, T) and the magnitude
/// of every constant, in `S` ([`BlobError::Limit`]).
pub fn validate_model<S: Real>(model: &ProblemModel<S>) -> Result<(), BlobError> {
    validate_domains(model)?;
    crate::limits::check_model(model).map_err(BlobError::Limit)
}

fn validate_domains<S: Real>(model: &ProblemModel<S>) -> Result<(), BlobError> {
    let pos = |x: S| x.is_finite() && x > S::ZERO;
    let nonneg = |x: S| x.is_finite() && x >= S::ZERO;
    let check = |ok: bool, reason: &'static str| if ok { Ok(()) } else { Err(invalid(reason)) };
    match model {
        ProblemModel::Quadrotor(q) => {
            check(pos(q.mass), "quadrotor mass must be finite and > 0")?;
            check(q.gravity.is_finite(), "quadrotor gravity must be finite")?;
            check(pos(q.beta), "quadrotor beta must be finite and > 0")?;
            check(
                nonneg(q.terminal_weight),
                "quadrotor terminal weight must be ≥ 0",
            )?;
            check(
                q.target.iter().all(|x| x.is_finite()),
                "quadrotor target must be finite",
            )?;
            check(nonneg(q.initial_std), "quadrotor initial std must be ≥ 0")?;
            check(pos(q.horizon), "quadrotor horizon must be finite and > 0")?;
            check(q.steps >= 1, "quadrotor steps must be ≥ 1")
        }
        ProblemModel::Bicycles(b) => {
            check(b.count >= 1, "bicycle count must be ≥ 1")?;
            check(pos(b.wheelbase), "bicycle wheelbase must be finite and > 0")?;
            check(
                pos(b.steer_max) && b.steer_max < S::HALF * S::PI,
                "bicycle steering bound must be in (0, π/2)",
            )?;
            check(pos(b.accel_max), "bicycle acceleration bound must be > 0")?;
            check(b.radius.is_finite(), "bicycle circle radius must be finite")?;
            check(
                nonneg(b.tracking_weight),
                "bicycle tracking weight must be ≥ 0",
            )?;
            check(
                nonneg(b.interaction_weight),
                "bicycle interaction weight must be ≥ 0",
            )?;
            check(
                pos(b.interaction_radius),
                "bicycle interaction radius must be > 0",
            )?;
            check(
                nonneg(b.terminal_weight),
                "bicycle terminal weight must be ≥ 0",
            )?;
            check(nonneg(b.initial_std), "bicycle initial std must be ≥ 0")?;
            check(pos(b.horizon), "bicycle horizon must be finite and > 0")?;
            check(b.steps >= 1, "bicycle steps must be ≥ 1")
        }
    }
}

impl BlobHeader {
    /// A header for `problem` and `network` with every derived field filled in (n, m,
    /// activation, bounds, payload length), validated.
    pub fn new(
        problem: ProblemModel<f64>,
        network: NetworkShape,
        solver: FixedPointSettings<f64>,
        provenance: Provenance,
    ) -> Result<Self, BlobError> {
        let too_big = || invalid("a dimension does not fit in u32");
        let len = network
            .param_count()
            .ok_or_else(|| invalid("network shape: invalid or too large"))?;
        let header = Self {
            state_dim: u32::try_from(problem.state_dim()).map_err(|_| too_big())?,
            control_dim: u32::try_from(problem.control_dim()).map_err(|_| too_big())?,
            bounds: bound_pattern(&problem),
            problem,
            network,
            activation: Activation::LogCosh,
            solver,
            provenance,
            payload: Payload {
                element: ElementType::F32Le,
                len: u32::try_from(len).map_err(|_| too_big())?,
            },
        };
        header.validate()?;
        Ok(header)
    }

    /// Checks the header on its own: the network shape ([`NetworkShape::validate`] and
    /// [`crate::limits::check_shape`]), the problem's constants ([`validate_model`]), n
    /// and m against the problem, the network's input dimension against n + 1, the
    /// solver settings ([`FixedPointSettings::check`]), a finite final loss, the
    /// bounds against the problem, and the payload length against the shape's parameter
    /// count. A header that passes has a finite [`crate::limits::work_bound`].
    pub fn validate(&self) -> Result<(), BlobError> {
        self.network.validate().map_err(|_| {
            invalid("network shape: width, depth and rank must be ≥ 1, input_dim ≥ 2")
        })?;
        crate::limits::check_shape(&self.network).map_err(BlobError::Limit)?;
        validate_model(&self.problem)?;
        let n = self.problem.state_dim();
        let m = self.problem.control_dim();
        check_dim(
            "header state_dim vs the problem's n",
            n,
            self.state_dim as usize,
        )?;
        check_dim(
            "header control_dim vs the problem's m",
            m,
            self.control_dim as usize,
        )?;
        check_dim(
            "network input_dim vs n + 1",
            n.saturating_add(1),
            self.network.input_dim,
        )?;
        self.solver.check().map_err(BlobError::Limit)?;
        if !self.provenance.final_loss.is_finite() {
            return Err(invalid("provenance: final loss must be finite"));
        }
        if self.bounds != bound_pattern(&self.problem) {
            return Err(invalid("bounds differ from the problem's constants"));
        }
        let expected = self
            .network
            .param_count()
            .ok_or_else(|| invalid("network shape: parameter count overflows"))?;
        if self.payload.len as usize != expected {
            return Err(BlobError::PayloadLength {
                expected,
                found: self.payload.len as usize,
            });
        }
        Ok(())
    }

    /// The bytes the payload takes ([`ElementType::payload_bytes`] of the network;
    /// `None` on overflow).
    pub fn payload_bytes(&self) -> Option<usize> {
        self.payload.element.payload_bytes(&self.network)
    }

    /// The same header with another payload element type (the parameter count is the
    /// same for all of them).
    pub fn with_element(mut self, element: ElementType) -> Self {
        self.payload.element = element;
        self
    }
}

fn check_dim(what: &'static str, expected: usize, found: usize) -> Result<(), BlobError> {
    if expected == found {
        Ok(())
    } else {
        Err(BlobError::DimensionMismatch {
            what,
            expected,
            found,
        })
    }
}

impl From<&BlobHeader> for StepDimensions {
    /// The header's network shape, n, m and solver caps, for
    /// [`work_bound`](crate::limits::work_bound).
    fn from(header: &BlobHeader) -> Self {
        StepDimensions {
            network: header.network,
            state_dim: header.state_dim,
            control_dim: header.control_dim,
            max_iter: header.solver.max_iter,
            max_halvings: header.solver.max_halvings,
        }
    }
}

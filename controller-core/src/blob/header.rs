//! [`BlobHeader`]: what a blob says about itself (problem record, network shape, solver
//! settings, provenance, bounds, payload), its validation on its own and against
//! [`crate::limits`], and its check against a problem type.

use core::fmt;

use serde::{Deserialize, Serialize};

use super::error::{invalid, BlobError};
use super::format::{ElementType, MAX_BOUND_PATTERN};
use crate::fixed_point::FixedPointSettings;
use crate::limits::{self, StepDimensions};
use crate::models::ProblemModel;
use crate::problem::Problem;
use crate::record::{FromRecord, ProblemRecord, RecordedProblem};
use crate::scalar::Real;
use crate::value_net::{shared, NetworkShape};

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
/// entry `j mod len`, `len` the smallest period of the bounds (quadrotor: 1 entry,
/// unbounded; bicycles: 2 entries, (δ, a), repeated for every bicycle). Control bounds
/// that do not repeat within [`MAX_BOUND_PATTERN`] controls cannot be written.
pub type BoundPattern = heapless::Vec<ControlBound, MAX_BOUND_PATTERN>;

/// Everything a controller needs besides the weights, postcard-encoded after the
/// version (fields in this order; see `docs/blob-format.md`).
///
/// The problem is a [`ProblemRecord`]: its id, name and named constants. The horizon
/// T and the number of steps nt (h = T / nt) are among its constants.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct BlobHeader {
    /// The problem: id, name and every constant.
    pub problem: ProblemRecord,
    /// n, which must equal the problem's state dimension.
    pub state_dim: u32,
    /// m, which must equal the problem's control dimension.
    pub control_dim: u32,
    /// The value network's dimensions (input_dim = n + 1, or n/K + 1 for a network shared
    /// over the problem's K blocks: `value_net::shared`).
    pub network: NetworkShape,
    /// The activation (always [`Activation::LogCosh`]).
    pub activation: Activation,
    /// The deployed fixed-point solver's α, tol, max_iter and halvings.
    pub solver: FixedPointSettings<f64>,
    /// The control box, written out for tools that do not know the problem; must equal
    /// the one the problem's constants imply ([`bound_pattern`]).
    pub bounds: BoundPattern,
    /// Training provenance.
    pub provenance: Provenance,
    /// Element type and count of the payload.
    pub payload: Payload,
}

/// A problem that a blob header can describe: its [`ProblemRecord`] besides its
/// dimensions and bounds. Every [`RecordedProblem`] in f64 is one, and so is
/// [`ProblemModel`].
pub trait ToRecord: Problem<f64> {
    /// The problem's record.
    fn record(&self) -> Result<ProblemRecord, BlobError>;
}

impl<P: RecordedProblem<f64> + Problem<f64>> ToRecord for P {
    fn record(&self) -> Result<ProblemRecord, BlobError> {
        Ok(self.to_record()?)
    }
}

impl ToRecord for ProblemModel<f64> {
    fn record(&self) -> Result<ProblemRecord, BlobError> {
        Ok(self.to_record()?)
    }
}

/// The bounds of control coordinate `j`, as a [`ControlBound`].
fn control_bound<S: Real, P: Problem<S>>(problem: &P, j: usize) -> Option<ControlBound> {
    problem
        .control_bounds(j)
        .map(|(lo, hi)| ControlBound::from_pair(lo.to_f64(), hi.to_f64()))
}

/// The bound pattern a problem implies (see [`BoundPattern`]): the bounds of the
/// first p controls, p the smallest period of all m. [`BlobError::InvalidHeader`] when
/// the problem has no control or its bounds have no period of at most
/// [`MAX_BOUND_PATTERN`].
pub fn bound_pattern<S: Real, P: Problem<S>>(problem: &P) -> Result<BoundPattern, BlobError> {
    let m = problem.control_dim();
    let period = (1..=m.min(MAX_BOUND_PATTERN))
        .find(|&p| (p..m).all(|j| control_bound(problem, j) == control_bound(problem, j % p)))
        .ok_or(invalid(
            "the control bounds must repeat with a period of at most 16 controls (and m ≥ 1)",
        ))?;
    let mut pattern = BoundPattern::new();
    for j in 0..period {
        let bound = control_bound(problem, j).ok_or(invalid(
            "the problem has fewer control bounds than controls",
        ))?;
        // period ≤ MAX_BOUND_PATTERN, the capacity: never full.
        let _ = pattern.push(bound);
    }
    Ok(pattern)
}

/// Checks that every constant of a built-in problem is finite and in its domain, in the
/// scalar `S` of the model (so that a constant that is finite in f64 but overflows f32
/// is refused): the checks of [`RecordedProblem::to_record`], which name the constant
/// and its domain.
pub fn validate_model<S: Real>(model: &ProblemModel<S>) -> Result<(), BlobError> {
    model.to_record()?;
    Ok(())
}

impl BlobHeader {
    /// A header for `problem` and `network` with every derived field filled in (the
    /// record, n, m, activation, bounds, payload length), validated.
    pub fn new<P: ToRecord>(
        problem: P,
        network: NetworkShape,
        solver: FixedPointSettings<f64>,
        provenance: Provenance,
    ) -> Result<Self, BlobError> {
        let too_big = || invalid("a dimension does not fit in u32");
        let len = network
            .param_count()
            .ok_or_else(|| invalid("network shape: invalid or too large"))?;
        let header = Self {
            problem: problem.record()?,
            state_dim: u32::try_from(problem.state_dim()).map_err(|_| too_big())?,
            control_dim: u32::try_from(problem.control_dim()).map_err(|_| too_big())?,
            network,
            activation: Activation::LogCosh,
            solver,
            bounds: bound_pattern(&problem)?,
            provenance,
            payload: Payload {
                element: ElementType::F32Le,
                len: u32::try_from(len).map_err(|_| too_big())?,
            },
        };
        header.validate()?;
        header.check_problem(&problem)?;
        Ok(header)
    }

    /// Checks the header on its own, without knowing its problem type: the network
    /// shape ([`NetworkShape::validate`] and [`crate::limits::check_shape`]), the
    /// record's constants finite, n and m within [`limits::STATE_DIM`] and
    /// [`limits::CONTROL_DIM`], the network's input dimension against n + 1, the solver
    /// settings ([`FixedPointSettings::check`]), a finite final loss, the bounds well
    /// formed (1 to m entries, finite ends, lower ≤ upper), and the payload length
    /// against the shape's parameter count. A header that passes has a finite
    /// [`crate::limits::work_bound`]. The problem itself (its id, its constants'
    /// domains, n, m and the bounds it implies) is checked when the record is read into
    /// a problem type ([`FromRecord::from_record`], then
    /// [`check_problem`](Self::check_problem)).
    pub fn validate(&self) -> Result<(), BlobError> {
        self.network.validate().map_err(|_| {
            invalid("network shape: width, depth and rank must be ≥ 1, input_dim ≥ 2")
        })?;
        limits::check_shape(&self.network).map_err(BlobError::Limit)?;
        self.problem.validate()?;
        let n = self.state_dim as usize;
        let m = self.control_dim as usize;
        limits::STATE_DIM.check_count(n).map_err(BlobError::Limit)?;
        limits::CONTROL_DIM
            .check_count(m)
            .map_err(BlobError::Limit)?;
        // d = n + 1, or n/K + 1 for a network shared over K blocks (K ≥ 2 dividing
        // n; whether the problem has those blocks is checked with the problem).
        let nb = self.network.state_dim();
        if nb == 0 || !n.is_multiple_of(nb) {
            return Err(BlobError::DimensionMismatch {
                what: "network input_dim vs n + 1 (or n/K + 1, shared over K blocks)",
                expected: n.saturating_add(1),
                found: self.network.input_dim,
            });
        }
        self.solver.check().map_err(BlobError::Limit)?;
        if !self.provenance.final_loss.is_finite() {
            return Err(invalid("provenance: final loss must be finite"));
        }
        if self.bounds.is_empty() || self.bounds.len() > m {
            return Err(invalid(
                "bounds: the pattern needs 1 to m entries (one period of the control bounds)",
            ));
        }
        let finite = |x: Option<f64>| x.is_none_or(f64::is_finite);
        let ordered = |b: &ControlBound| match (b.lower, b.upper) {
            (Some(lo), Some(hi)) => lo <= hi,
            _ => true,
        };
        if !self
            .bounds
            .iter()
            .all(|b| finite(b.lower) && finite(b.upper) && ordered(b))
        {
            return Err(invalid(
                "bounds: every end must be finite (or absent) and lower ≤ upper",
            ));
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

    /// Checks the header against the problem its record was read into: n and m, the
    /// work of a whole closed-loop run ([`limits::check_run`]: nt steps at the per-step
    /// [`limits::work_bound`]), and the bounds against the ones the problem implies ([`bound_pattern`]; compared in
    /// `S` to within 4 ulps, so that a controller in f32 accepts the f64 header of its
    /// own problem).
    pub fn check_problem<S: Real, P: Problem<S>>(&self, problem: &P) -> Result<(), BlobError> {
        check_dim(
            "header state_dim vs the problem's n",
            problem.state_dim(),
            self.state_dim as usize,
        )?;
        check_dim(
            "header control_dim vs the problem's m",
            problem.control_dim(),
            self.control_dim as usize,
        )?;
        shared::blocks_for(&self.network, problem).map_err(|_| BlobError::DimensionMismatch {
            what: "network input_dim vs the problem's n + 1 (or n/K + 1, shared over its K blocks)",
            expected: problem.state_dim().saturating_add(1),
            found: self.network.input_dim,
        })?;
        // The whole run's work (nt steps at the per-step bound), which the per-field
        // limits do not bound on their own.
        let step =
            limits::work_bound(self).ok_or(invalid("the network shape has no work bound"))?;
        limits::check_run(&step, problem.steps()).map_err(BlobError::Limit)?;
        let implied = bound_pattern(problem)?;
        let close = |a: Option<f64>, b: Option<f64>| match (a, b) {
            (None, None) => true,
            (Some(a), Some(b)) => {
                let (a, b) = (S::from_f64(a), S::from_f64(b));
                let tol = S::from_f64(4.0) * S::EPSILON * a.abs().max(b.abs());
                (a - b).abs() <= tol
            }
            _ => false,
        };
        let same = implied.len() == self.bounds.len()
            && implied
                .iter()
                .zip(&self.bounds)
                .all(|(a, b)| close(a.lower, b.lower) && close(a.upper, b.upper));
        if same {
            Ok(())
        } else {
            Err(invalid("bounds differ from the problem's constants"))
        }
    }

    /// The header's problem as the type `P`, in the scalar `S`: the record read into
    /// `P` ([`FromRecord::from_record`]), then [`check_problem`](Self::check_problem).
    /// What every host tool accepts of a header (the compiled controller reads the
    /// record the same way but leaves out the bounds check, see its `check_header`).
    pub fn read_problem<S: Real, P: FromRecord<S>>(&self) -> Result<P, BlobError> {
        let problem = P::from_record(&self.problem)?;
        self.check_problem(&problem)?;
        Ok(problem)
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

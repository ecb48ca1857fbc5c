//! The deployable controller: a blob's weights and header, checked against the
//! compiled problem and network shape, and the control law
//!
//! ```text
//! p  = ∇_zφ_θ(t, z)                                  (one network gradient)
//! u* = fixed point of T(u) = Π_U(u + α ∇_u𝓗(t, z, p, u)),  u⁰ = previous control or 0
//! ```
//!
//! [`Controller`] has every dimension as a const parameter, so all storage is on the
//! stack (the network's scratch, p, and the solver's `4m` scratch) and nothing is
//! allocated. Built from a blob with [`Controller::from_blob`] (f32, weights borrowed in
//! place, e.g. from flash) or from a header and a parameter slice with
//! [`Controller::from_parts`] (any scalar; the host's f64 reference).
//!
//! Loading checks the blob against the compiled controller and fails with a specific
//! [`BlobError`]: [`BlobError::ShapeMismatch`] for another network shape,
//! [`BlobError::ProblemMismatch`] for another problem,
//! [`BlobError::DimensionMismatch`] for another n or m (e.g. a 5-bicycle blob in a
//! 20-bicycle controller), [`BlobError::InvalidCompiledShape`] when D − 1 does not divide N (D = N + 1, or
//! N/K + 1 for a network shared over the problem's K blocks).
//!
//! # Example
//!
//! A small quadrotor controller (the deployed ones are [`QuadrotorController`],
//! [`Bicycles5Controller`] and [`Bicycles20Controller`]), from a blob written on the host:
//!
//! ```
//! use controller_core::blob::{encode, AlignedBytes, BlobHeader, GradientMode, Provenance};
//! use controller_core::controller::{Controller, WarmStart};
//! use controller_core::{FixedPointSettings, ProblemModel, Quadrotor, Termination};
//!
//! // n = 12, m = 4, d = 13, width 8, depth 2, rank 3.
//! type Small<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 2, 3>;
//!
//! // Host: a header and weights (here made up) into a blob.
//! let header = BlobHeader::new(
//!     ProblemModel::Quadrotor(Quadrotor::default()),
//!     Small::SHAPE,
//!     FixedPointSettings::quadrotor(),
//!     Provenance { seed: 1, epochs: 0, mode: GradientMode::Jfb, final_loss: 0.0 },
//! )?;
//! let weights: Vec<f32> = (0..header.payload.len)
//!     .map(|i| 0.05 * ((i % 7) as f32 - 3.0))
//!     .collect();
//! let file: Vec<u8> = encode(&header, &weights)?;
//!
//! // Target: the blob in aligned memory (firmware: `include_blob!`), read in place.
//! let blob = AlignedBytes::from(file);
//! let controller = Small::from_blob(&blob)?;
//! let mut warm = WarmStart::new();
//! let out = controller.control(0.0, &[0.1; 12], &mut warm)?;
//! assert_eq!(out.termination, Termination::Converged);
//! assert!(out.residual < 1e-3);
//! // The next call starts from this control.
//! assert_eq!(warm.get(), Some(&out.u));
//!
//! // A blob for another problem is rejected with a specific error.
//! let err = controller_core::controller::Bicycles5Controller::from_blob(&blob).unwrap_err();
//! assert!(matches!(err, controller_core::blob::BlobError::ShapeMismatch { .. }));
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```
//!
//! In firmware:
//!
//! ```
//! # use controller_core::controller::{Controller, WarmStart};
//! # use controller_core::Quadrotor;
//! # type QuadrotorController<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>;
//! # let read_state = |_k: usize| [0.1f32; 12];
//! # let apply = |_u: [f32; 4]| {};
//! // (with the paper's network this is `controller::QuadrotorController`)
//! static BLOB: &[u8] = controller_core::include_blob!(concat!(
//!     env!("CARGO_MANIFEST_DIR"),
//!     "/../tests/fixtures/quadrotor_w8.blob"
//! ));
//! let controller = QuadrotorController::from_blob(BLOB)?;   // once, at start-up
//! let mut warm = WarmStart::new();
//! for k in 0..10 {
//!     let t = 0.02 * k as f32;
//!     let out = controller.control(t, &read_state(k), &mut warm)?; // every control period
//!     apply(out.u);
//! }
//! # Ok::<(), Box<dyn std::error::Error>>(())
//! ```

use core::fmt;

use crate::blob::{Blob, BlobError, BlobHeader, BlobStorage};
use crate::fixed_point::{fallback_control, solve, FixedPointSettings, Method, Termination};
#[allow(unused_imports)] // rustdoc links
use crate::models::ProblemModel;
use crate::models::{Bicycles, Quadrotor};
use crate::problem::{DimensionError, Problem};
use crate::record::FromRecord;
use crate::scalar::Real;
use crate::value_net::{
    f16, shared, Encoding, NetworkError, NetworkShape, RowScaledI8, ValueNetwork,
};

mod runtime;
pub use runtime::{RuntimeControlReport, RuntimeController};

/// The previous control, from which the next solve starts (u⁰).
///
/// Empty at first and after [`reset`](Self::reset): the solve then starts from u⁰ = 0.
/// [`Controller::control`] stores every control whose solve did not end in
/// [`Termination::NonFinite`], so a bad measurement does not poison the next start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct WarmStart<S, const M: usize> {
    u: [S; M],
    valid: bool,
}

impl<S: Real, const M: usize> WarmStart<S, M> {
    /// An empty warm start (u⁰ = 0).
    pub fn new() -> Self {
        Self {
            u: [S::ZERO; M],
            valid: false,
        }
    }

    /// A warm start holding `u`.
    pub fn from_control(u: [S; M]) -> Self {
        Self { u, valid: true }
    }

    /// Forgets the stored control (e.g. at the start of a new episode).
    pub fn reset(&mut self) {
        *self = Self::new();
    }

    /// Stores `u` as the next start.
    pub fn set(&mut self, u: [S; M]) {
        self.u = u;
        self.valid = true;
    }

    /// The stored control, if any.
    pub fn get(&self) -> Option<&[S; M]> {
        self.valid.then_some(&self.u)
    }

    /// u⁰: the stored control, or zeros.
    fn start(&self) -> [S; M] {
        if self.valid {
            self.u
        } else {
            [S::ZERO; M]
        }
    }
}

impl<S: Real, const M: usize> Default for WarmStart<S, M> {
    fn default() -> Self {
        Self::new()
    }
}

/// One control computation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ControlOutput<S, const M: usize> {
    /// The control u (in U). With [`Termination::NonFinite`]: the fallback, the
    /// projected warm start if it is finite, else Π_U(0).
    pub u: [S; M],
    /// Why the solve stopped.
    pub termination: Termination,
    /// Fixed-point iterations (accepted and rejected steps).
    pub iterations: u32,
    /// Final residual r(u) = ‖T(u) − u‖/α (∞ for [`Termination::NonFinite`]).
    pub residual: S,
    /// φ_θ(t, z) (NaN for [`Termination::NonFinite`]).
    pub value: S,
    /// How often the safeguard halved α.
    pub halvings: u32,
}

/// A failure of [`Controller::control`]. Neither can happen with the built-in models
/// (their dimensions are checked when the controller is built); they exist so that a
/// [`Problem`] implementation that reports an error is passed on instead of panicking.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum ControlError {
    /// The problem rejected a slice length.
    Dimension(DimensionError),
    /// The network rejected its input for a reason other than non-finiteness.
    Network(NetworkError),
}

impl fmt::Display for ControlError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dimension(e) => write!(f, "control: {e}"),
            Self::Network(e) => write!(f, "control: {e}"),
        }
    }
}

impl core::error::Error for ControlError {}

impl From<DimensionError> for ControlError {
    fn from(e: DimensionError) -> Self {
        Self::Dimension(e)
    }
}

/// The deployable controller.
///
/// `S` scalar, `P` the compiled problem type (any [`RecordedProblem`](crate::RecordedProblem), such as
/// [`Quadrotor`] or [`Bicycles`], or [`ProblemModel`] for either built-in one), `N` = n, `M` = m, `D` = n + 1 (or n/K + 1 for a network shared over the problem's K blocks, `value_net::shared`), `W` width, `NTH` depth, `R` rank of
/// the value network. Holds the problem (constants from the blob), the network borrowing
/// the weights, the solver settings and the header.
#[derive(Clone, Debug)]
pub struct Controller<
    'a,
    S: Real,
    P,
    const N: usize,
    const M: usize,
    const D: usize,
    const W: usize,
    const NTH: usize,
    const R: usize,
    E: Encoding<S> = &'a [S],
> {
    problem: P,
    network: ValueNetwork<'a, S, D, W, NTH, R, E>,
    settings: FixedPointSettings<S>,
    method: Method,
    header: BlobHeader,
}

/// The quadrotor with the paper's network (4 × 128, rank 10), f32 weights.
pub type QuadrotorController<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 128, 4, 10>;
/// [`QuadrotorController`] reading binary16 weights (f32 arithmetic).
pub type QuadrotorControllerF16<'a> =
    Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 128, 4, 10, &'a [f16]>;
/// [`QuadrotorController`] reading row-scaled int8 weights (f32 arithmetic).
pub type QuadrotorControllerI8<'a> =
    Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 128, 4, 10, RowScaledI8<'a>>;
/// 5 bicycles with the paper's network (4 × 128, rank 10), f32 weights.
pub type Bicycles5Controller<'a> = Controller<'a, f32, Bicycles<f32>, 20, 10, 21, 128, 4, 10>;
/// [`Bicycles5Controller`] reading binary16 weights.
pub type Bicycles5ControllerF16<'a> =
    Controller<'a, f32, Bicycles<f32>, 20, 10, 21, 128, 4, 10, &'a [f16]>;
/// [`Bicycles5Controller`] reading row-scaled int8 weights.
pub type Bicycles5ControllerI8<'a> =
    Controller<'a, f32, Bicycles<f32>, 20, 10, 21, 128, 4, 10, RowScaledI8<'a>>;
/// 20 bicycles with the paper's network (4 × 128, rank 10), f32 weights.
pub type Bicycles20Controller<'a> = Controller<'a, f32, Bicycles<f32>, 80, 40, 81, 128, 4, 10>;
/// [`Bicycles20Controller`] reading binary16 weights.
pub type Bicycles20ControllerF16<'a> =
    Controller<'a, f32, Bicycles<f32>, 80, 40, 81, 128, 4, 10, &'a [f16]>;
/// [`Bicycles20Controller`] reading row-scaled int8 weights.
pub type Bicycles20ControllerI8<'a> =
    Controller<'a, f32, Bicycles<f32>, 80, 40, 81, 128, 4, 10, RowScaledI8<'a>>;

impl<
        'a,
        P: FromRecord<f32>,
        const N: usize,
        const M: usize,
        const D: usize,
        const W: usize,
        const NTH: usize,
        const R: usize,
        E: BlobStorage<'a>,
    > Controller<'a, f32, P, N, M, D, W, NTH, R, E>
{
    /// Decodes a blob ([`Blob::decode`]), checks it against the compiled shapes and
    /// element type, and borrows its weights in place (no copy). `bytes` must start at
    /// a 4-byte aligned address ([`BlobError::Misaligned`] otherwise): use
    /// [`include_blob!`](crate::include_blob) in firmware, `AlignedBytes` on the host.
    /// A blob of another element type than `E` is refused with
    /// [`BlobError::ElementMismatch`].
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let blob = Blob::decode(bytes)?;
        let (problem, settings) = Self::check_header(blob.header())?;
        let weights = E::from_blob(&blob)?;
        let network = Self::build_network(weights)?;
        Ok(Self {
            problem,
            network,
            settings,
            method: Method::Gradient,
            header: blob.into_header(),
        })
    }
}

impl<
        'a,
        S: Real,
        P: Problem<S>,
        const N: usize,
        const M: usize,
        const D: usize,
        const W: usize,
        const NTH: usize,
        const R: usize,
        E: Encoding<S>,
    > Controller<'a, S, P, N, M, D, W, NTH, R, E>
{
    /// The compiled network shape.
    pub const SHAPE: NetworkShape = ValueNetwork::<'a, S, D, W, NTH, R, E>::SHAPE;

    /// A controller from a header and a parameter storage (borrowed, in
    /// [`NetworkShape`]'s order; a plain `&[S]` for the default `E`), in any scalar
    /// type: the same checks as [`from_blob`](Controller::from_blob) without the
    /// byte-level ones.
    pub fn from_parts(header: BlobHeader, params: E) -> Result<Self, BlobError>
    where
        P: FromRecord<S>,
    {
        let (problem, settings) = Self::check_header(&header)?;
        let network = Self::build_network(params)?;
        Ok(Self {
            problem,
            network,
            settings,
            method: Method::Gradient,
            header,
        })
    }

    /// Checks the header against the compiled controller, in this order: the const
    /// parameters themselves, the header alone ([`BlobHeader::validate`]), the network
    /// shape, the problem (id and constants, read in S), n and m, then the settings
    /// converted to S.
    fn check_header(header: &BlobHeader) -> Result<(P, FixedPointSettings<S>), BlobError>
    where
        P: FromRecord<S>,
    {
        // D = N + 1, or N/K + 1 for a network shared over K blocks.
        let fits = D >= 2 && N > 0 && N.is_multiple_of(D - 1);
        if !fits || M == 0 || Self::SHAPE.validate().is_err() {
            return Err(BlobError::InvalidCompiledShape);
        }
        header.validate()?;
        if header.network != Self::SHAPE {
            return Err(BlobError::ShapeMismatch {
                compiled: Self::SHAPE,
                blob: header.network,
            });
        }
        // The record's constants, read in S: each in its domain after the conversion.
        let problem = P::from_record(&header.problem).map_err(BlobError::from)?;
        let dim = |what, expected, found| {
            if expected == found {
                Ok(())
            } else {
                Err(BlobError::DimensionMismatch {
                    what,
                    expected,
                    found,
                })
            }
        };
        dim("state dimension n (compiled N)", N, problem.state_dim())?;
        // A shared network needs the problem's own K blocks.
        if shared::network_blocks(N, problem.value_blocks(), D).is_none() {
            return Err(BlobError::DimensionMismatch {
                what:
                    "network input dimension (N + 1, or N/K + 1 shared over the problem's K blocks)",
                expected: N.saturating_add(1),
                found: D,
            });
        }
        dim("control dimension m (compiled M)", M, problem.control_dim())?;
        dim(
            "header state_dim vs the problem's n",
            N,
            header.state_dim as usize,
        )?;
        dim(
            "header control_dim vs the problem's m",
            M,
            header.control_dim as usize,
        )?;
        // The header's bounds are for tools that do not know the problem; the control
        // law projects with the problem's own. They are checked where blobs are written
        // and by the host tools (`Blob::problem`), not here: the check's code would cost
        // the smallest images about 1.5 KB of flash.
        let settings = header.solver.cast::<S>();
        if !settings.is_valid() {
            return Err(BlobError::InvalidHeader {
                reason: "solver settings are not representable in the controller's scalar type",
            });
        }
        Ok((problem, settings))
    }

    fn build_network(params: E) -> Result<ValueNetwork<'a, S, D, W, NTH, R, E>, BlobError> {
        let expected = E::expected_len(&Self::SHAPE).ok_or(BlobError::InvalidCompiledShape)?;
        if params.len() != expected {
            return Err(BlobError::PayloadLength {
                expected,
                found: params.len(),
            });
        }
        if let Some(index) = params.first_non_finite(&Self::SHAPE) {
            return Err(BlobError::NonFiniteWeight { index });
        }
        ValueNetwork::from_storage(params).map_err(|e| match e {
            NetworkError::ParameterCount { expected, found } => {
                BlobError::PayloadLength { expected, found }
            }
            NetworkError::NonFinite => BlobError::NonFiniteWeight { index: 0 },
            _ => BlobError::InvalidCompiledShape,
        })
    }

    /// The control at (t, z), starting the fixed-point solve from `warm`.
    ///
    /// One [`ValueNetwork::value_gradient`] gives p = ∇_zφ; then
    /// [`solve`] runs the chosen [`Method`] (by default the gradient iteration,
    /// [`fixed_point`](crate::fixed_point::fixed_point)) from u⁰ = the warm start (0 when
    /// empty) with the blob's settings; on return `warm` holds the new control (unless the result is
    /// [`Termination::NonFinite`]). Non-finite t or z, or a network result that
    /// overflows, give the fallback control with [`Termination::NonFinite`], never a
    /// panic. Stack use: the network's
    /// [`SCRATCH_BYTES`](ValueNetwork::SCRATCH_BYTES) plus (N + 5M) scalars (the solver's
    /// [`scratch_len`](crate::fixed_point::scratch_len)`(M)` = 5M of them).
    pub fn control(
        &self,
        t: S,
        z: &[S; N],
        warm: &mut WarmStart<S, M>,
    ) -> Result<ControlOutput<S, M>, ControlError> {
        let mut p = [S::ZERO; N];
        let gradient = if D == N + 1 {
            self.network.value_gradient(t, z, &mut p)
        } else {
            // Shared over K = N/(D − 1) blocks (`value_net::shared`): one pass per block
            // on z_k − o_k, in D-sized buffers (the last entry unused).
            let (mut shifted, mut offset) = ([S::ZERO; D], [S::ZERO; D]);
            let nb = D.saturating_sub(1);
            shared::sum_over_blocks(
                &self.problem,
                z,
                &mut p,
                &mut shifted[..nb],
                &mut offset[..nb],
                |zk, gk| self.network.value_gradient(t, zk, gk),
            )
        };
        let value = match gradient {
            Ok(vg) => vg.value,
            Err(NetworkError::NonFinite | NetworkError::NonFiniteResult) => {
                return self.fallback(warm);
            }
            Err(e) => return Err(ControlError::Network(e)),
        };
        let mut u = warm.start();
        let mut scratch = [[S::ZERO; M]; 5];
        // 5M entries: exactly `scratch_len(M)`.
        let scratch = scratch.as_flattened_mut();
        let report = solve(
            self.method,
            &self.problem,
            t,
            z,
            &p,
            &mut u,
            &self.settings,
            scratch,
        )?;
        let finite = report.termination != Termination::NonFinite;
        if finite {
            warm.set(u);
        }
        Ok(ControlOutput {
            u,
            termination: report.termination,
            iterations: report.iterations,
            residual: report.residual,
            value: if finite { value } else { S::from_f64(f64::NAN) },
            halvings: report.halvings,
        })
    }

    /// [`control`](Self::control) from u⁰ = 0, without a warm start.
    pub fn control_cold(&self, t: S, z: &[S; N]) -> Result<ControlOutput<S, M>, ControlError> {
        self.control(t, z, &mut WarmStart::new())
    }

    /// The fallback for non-finite inputs: the projected warm start if finite, else
    /// Π_U(0) (as [`fixed_point`](crate::fixed_point::fixed_point) does).
    fn fallback(&self, warm: &WarmStart<S, M>) -> Result<ControlOutput<S, M>, ControlError> {
        let mut u = warm.start();
        fallback_control(&self.problem, &mut u)?;
        Ok(ControlOutput {
            u,
            termination: Termination::NonFinite,
            iterations: 0,
            residual: S::from_f64(f64::INFINITY),
            value: S::from_f64(f64::NAN),
            halvings: 0,
        })
    }

    /// The problem, with the blob's constants.
    pub fn problem(&self) -> &P {
        &self.problem
    }

    /// The value network (borrowing the weights).
    pub fn network(&self) -> &ValueNetwork<'a, S, D, W, NTH, R, E> {
        &self.network
    }

    /// The solver settings, in `S`.
    pub fn settings(&self) -> &FixedPointSettings<S> {
        &self.settings
    }

    /// Replaces the blob's solver settings (for example a tighter tolerance for a
    /// reference run); invalid settings (α ≤ 0, tol < 0, non-finite) are refused with
    /// [`BlobError::InvalidHeader`] and leave the controller unchanged.
    pub fn set_settings(&mut self, settings: FixedPointSettings<S>) -> Result<(), BlobError> {
        if !settings.is_valid() {
            return Err(BlobError::InvalidHeader {
                reason:
                    "solver settings: the step size must be positive and the tolerance non-negative",
            });
        }
        self.settings = settings;
        Ok(())
    }

    /// The iteration that solves for the fixed point ([`Method::Gradient`] unless
    /// [`set_method`](Self::set_method) chose another).
    pub fn method(&self) -> Method {
        self.method
    }

    /// Chooses the iteration of the control solve. The blob does not record it: both
    /// methods stop by the same residual of the blob's settings, so they reach fixed
    /// points of the same map ([`Method::Newton`] in a few iterations where the
    /// Hamiltonian's Hessian is diagonal, as for the bicycles).
    pub fn set_method(&mut self, method: Method) {
        self.method = method;
    }

    /// The blob's header (problem constants, shape, solver, provenance).
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }

    /// The parameter storage (in flash, for a controller from a blob).
    pub fn params(&self) -> E {
        self.network.storage()
    }
}

//! The weight blob: one versioned, checksummed file that holds a trained controller.
//!
//! ```text
//! offset 0   "JFBC"                          magic, 4 bytes
//! offset 4   version                         u16 little-endian (= 1)
//! offset 6   header                          postcard-encoded BlobHeader (variable length)
//!            0–3 zero bytes                  so that the payload starts at a multiple of 4
//! offset P   payload                         header.payload.len × f32 little-endian,
//!                                            in NetworkShape's parameter order
//! offset L−4 CRC-32                          u32 little-endian, IEEE 802.3 (zlib.crc32)
//!                                            of bytes 0 .. L−4
//! ```
//!
//! The total length L is exactly `P + 4·len + 4` (a multiple of 4); any missing or extra
//! byte is an error. The byte-level description of every header field (postcard's
//! varints, f64s, enums, options), a worked hex example and a Python reader are in
//! `docs/blob-format.md` and `scripts/read_blob.py`.
//!
//! # Decoding
//!
//! [`Blob::decode`] is `no_std`, allocation-free and never panics. It checks, in this
//! order (so that any corruption is caught by the checksum before a field is trusted):
//!
//! 1. the fixed parts: length ≥ 10, magic, version ([`BlobError::Truncated`],
//!    [`BlobError::BadMagic`], [`BlobError::UnsupportedVersion`]);
//! 2. the CRC-32 over everything before it ([`BlobError::ChecksumMismatch`]; when the
//!    header is still readable and declares a longer or shorter blob than the one given,
//!    the more telling [`BlobError::Truncated`] or [`BlobError::TrailingBytes`]);
//! 3. the header: postcard decoding ([`BlobError::HeaderUndecodable`]), the zero padding
//!    ([`BlobError::InvalidPadding`]) and [`BlobHeader::validate`] (shape, constants,
//!    solver settings, dimensions, bounds, payload length);
//! 4. the exact total length ([`BlobError::Truncated`], [`BlobError::TrailingBytes`]);
//! 5. every weight finite ([`BlobError::NonFiniteWeight`]).
//!
//! The weights stay where they are: [`Blob::weights`] reinterprets the payload bytes as
//! `&[f32]` (zero copy, e.g. straight from flash), which needs the blob to start at a
//! 4-byte aligned address ([`BlobError::Misaligned`] otherwise). Put a blob into firmware
//! with [`include_blob!`](crate::include_blob), which aligns it; host tools load files
//! into an `AlignedBytes` (feature `encode`). [`Blob::weight_iter`] reads the weights
//! from any address.
//!
//! The checks against a *compiled* controller (network shape, problem kind, n and m)
//! are done by [`Controller::from_blob`](crate::controller::Controller::from_blob).
//!
//! # Encoding
//!
//! With the `encode` feature (host only, needs `alloc`), `encode` writes a blob from a
//! [`BlobHeader`] (build one with [`BlobHeader::new`]) and the f32 weights.
//!
//! The zero-copy cast assumes a little-endian target (every supported target is).

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::fixed_point::FixedPointSettings;
use crate::models::{ProblemModel, BICYCLE_CONTROL_DIM, QUADROTOR_CONTROL_DIM};
use crate::problem::Problem;
use crate::scalar::Real;
use crate::value_net::NetworkShape;

#[cfg(target_endian = "big")]
compile_error!("the weight blob's zero-copy f32 payload needs a little-endian target");

/// The first four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"JFBC";
/// The format version this crate writes and reads.
pub const FORMAT_VERSION: u16 = 1;
/// Length of magic + version: the header starts here.
pub const HEADER_OFFSET: usize = 6;
/// Length of the trailing CRC-32.
pub const CHECKSUM_LEN: usize = 4;
/// The payload starts at an offset that is a multiple of this (and so does every f32).
pub const PAYLOAD_ALIGN: usize = 4;
/// The shortest byte string that can be a blob: magic, version, CRC (the header then
/// fails to decode).
pub const MIN_BLOB_LEN: usize = HEADER_OFFSET + CHECKSUM_LEN;
/// The largest number of entries of [`BlobHeader::bounds`].
pub const MAX_BOUND_PATTERN: usize = 4;

// ---------------------------------------------------------------------------------------
// Header
// ---------------------------------------------------------------------------------------

/// The activation function of the value network.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum Activation {
    /// σ(x) = log(eˣ + e⁻ˣ), the antiderivative of tanh (the paper's; see
    /// [`crate::value_net`]).
    LogCosh,
}

/// How the network was trained (docs/DESIGN.md, "The method, discretized").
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

/// Encoding of one payload element.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub enum ElementType {
    /// IEEE 754 binary32, little-endian, 4 bytes.
    F32Le,
}

impl ElementType {
    /// Bytes per element.
    pub const fn size(self) -> usize {
        match self {
            Self::F32Le => 4,
        }
    }
}

/// What the payload holds.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct Payload {
    /// Element encoding.
    pub element: ElementType,
    /// Number of elements: [`NetworkShape::param_count`] of the header's network.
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

fn invalid(reason: &'static str) -> BlobError {
    BlobError::InvalidHeader { reason }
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
    /// solver settings ([`crate::limits::check_settings`]), a finite final loss, the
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
        crate::limits::check_settings(&self.solver).map_err(BlobError::Limit)?;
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

    /// The bytes the payload takes, `4 · payload.len` (`None` on overflow).
    pub fn payload_bytes(&self) -> Option<usize> {
        (self.payload.len as usize).checked_mul(self.payload.element.size())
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

// ---------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------

/// Why a blob (or a header and weights) could not be loaded. One variant per fault.
#[derive(Clone, Copy, Debug, PartialEq)]
pub enum BlobError {
    /// Shorter than the fixed parts (magic, version, CRC), or than the header declares.
    Truncated {
        /// Bytes needed.
        needed: usize,
        /// Bytes given.
        found: usize,
    },
    /// The first four bytes are not `"JFBC"`.
    BadMagic {
        /// The bytes found.
        found: [u8; 4],
    },
    /// A format version this crate cannot read.
    UnsupportedVersion {
        /// The version found.
        found: u16,
    },
    /// The CRC-32 stored at the end does not match the bytes before it.
    ChecksumMismatch {
        /// The CRC stored in the blob.
        stored: u32,
        /// The CRC of the bytes.
        computed: u32,
    },
    /// The header is not a valid postcard encoding of [`BlobHeader`] (an unknown enum
    /// variant, a varint out of range, too few bytes).
    HeaderUndecodable,
    /// The bytes between the header and the payload are not zero.
    InvalidPadding,
    /// The header decodes but is unusable: the reason names the field (invalid network
    /// shape, a non-finite or out-of-domain constant, invalid solver settings, bounds
    /// that differ from the problem's, constants that overflow the controller's scalar).
    InvalidHeader {
        /// What is wrong.
        reason: &'static str,
    },
    /// The header's payload length (or the number of weights given) is not the network
    /// shape's parameter count.
    PayloadLength {
        /// [`NetworkShape::param_count`] of the shape.
        expected: usize,
        /// The length declared or given.
        found: usize,
    },
    /// More bytes than the header declares.
    TrailingBytes {
        /// The blob length the header implies.
        expected: usize,
        /// Bytes given.
        found: usize,
    },
    /// A dimension disagrees: the header's n or m vs its problem, the network's input
    /// dimension vs n + 1, or the blob vs the compiled controller's N, M.
    DimensionMismatch {
        /// Which dimension.
        what: &'static str,
        /// The value required.
        expected: usize,
        /// The value found.
        found: usize,
    },
    /// The blob is for another kind of problem than the compiled controller.
    ProblemMismatch {
        /// The compiled problem kind.
        expected: &'static str,
        /// The blob's problem kind.
        found: &'static str,
    },
    /// The blob's network shape is not the compiled one.
    ShapeMismatch {
        /// The compiled shape.
        compiled: NetworkShape,
        /// The blob's shape.
        blob: NetworkShape,
    },
    /// A weight is NaN or ±∞.
    NonFiniteWeight {
        /// Its index in the parameter vector.
        index: usize,
    },
    /// The payload is not 4-byte aligned in memory, so it cannot be read as `&[f32]` in
    /// place (load the blob with `include_blob!` or `AlignedBytes`).
    Misaligned {
        /// The payload's address.
        address: usize,
    },
    /// The controller's const parameters are inconsistent (D ≠ N + 1, or a shape that
    /// [`NetworkShape::validate`] rejects).
    InvalidCompiledShape,
    /// A header value is outside the limits of [`crate::limits`] (solver settings,
    /// sizes, the magnitude of a constant).
    Limit(crate::limits::LimitError),
}

impl fmt::Display for BlobError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::Truncated { needed, found } => {
                write!(f, "blob truncated: {found} bytes, needs {needed}")
            }
            Self::BadMagic { found } => write!(
                f,
                "not a controller blob: magic {found:02x?}, expected \"JFBC\""
            ),
            Self::UnsupportedVersion { found } => write!(
                f,
                "blob format version {found} is not supported (this build reads version {FORMAT_VERSION})"
            ),
            Self::ChecksumMismatch { stored, computed } => write!(
                f,
                "blob checksum mismatch: stored {stored:#010x}, computed {computed:#010x} (corrupted file)"
            ),
            Self::HeaderUndecodable => write!(f, "blob header cannot be decoded"),
            Self::InvalidPadding => write!(f, "blob padding before the payload is not zero"),
            Self::InvalidHeader { reason } => write!(f, "invalid blob header: {reason}"),
            Self::PayloadLength { expected, found } => write!(
                f,
                "payload length {found} does not match the network's {expected} parameters"
            ),
            Self::TrailingBytes { expected, found } => write!(
                f,
                "blob has {found} bytes, its header declares {expected} (trailing bytes)"
            ),
            Self::DimensionMismatch {
                what,
                expected,
                found,
            } => write!(f, "dimension mismatch ({what}): expected {expected}, found {found}"),
            Self::ProblemMismatch { expected, found } => write!(
                f,
                "problem mismatch: the controller is compiled for {expected}, the blob is for {found}"
            ),
            Self::ShapeMismatch { compiled, blob } => write!(
                f,
                "network shape mismatch: compiled d={} W={} nTh={} r={}, blob d={} W={} nTh={} r={}",
                compiled.input_dim,
                compiled.width,
                compiled.depth,
                compiled.rank,
                blob.input_dim,
                blob.width,
                blob.depth,
                blob.rank
            ),
            Self::NonFiniteWeight { index } => write!(f, "weight {index} is not finite"),
            Self::Misaligned { address } => write!(
                f,
                "blob payload at address {address:#x} is not 4-byte aligned (use include_blob! or AlignedBytes)"
            ),
            Self::InvalidCompiledShape => write!(
                f,
                "the controller's compiled dimensions are inconsistent (D must be N + 1)"
            ),
            Self::Limit(e) => write!(f, "invalid blob header: {e}"),
        }
    }
}

impl core::error::Error for BlobError {}

// ---------------------------------------------------------------------------------------
// CRC-32
// ---------------------------------------------------------------------------------------

/// The reflected IEEE 802.3 polynomial.
const CRC_POLY: u32 = 0xEDB8_8320;

const fn crc_table() -> [u32; 256] {
    let mut table = [0u32; 256];
    let mut i = 0;
    while i < 256 {
        let mut c = i as u32;
        let mut k = 0;
        while k < 8 {
            c = if c & 1 != 0 {
                CRC_POLY ^ (c >> 1)
            } else {
                c >> 1
            };
            k += 1;
        }
        // Evaluated at compile time with i < 256: in bounds.
        #[allow(clippy::indexing_slicing)]
        {
            table[i] = c;
        }
        i += 1;
    }
    table
}

static CRC_TABLE: [u32; 256] = crc_table();

/// CRC-32 (IEEE 802.3; the one of zlib, PNG and Python's `zlib.crc32`):
/// reflected polynomial 0xEDB88320, initial value and final XOR 0xFFFFFFFF.
/// `crc32(b"123456789") == 0xCBF4_3926`.
pub fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = !0u32;
    for &b in bytes {
        // The index is a u8, always in bounds; `get` keeps the code panic-free and
        // compiles to the plain load.
        let entry = CRC_TABLE
            .get(((crc ^ u32::from(b)) & 0xFF) as usize)
            .copied()
            .unwrap_or(0);
        crc = entry ^ (crc >> 8);
    }
    !crc
}

// ---------------------------------------------------------------------------------------
// Decoding
// ---------------------------------------------------------------------------------------

/// A decoded, validated blob, borrowing its payload from the input bytes.
#[derive(Clone, Debug)]
pub struct Blob<'a> {
    header: BlobHeader,
    payload: &'a [u8],
    payload_offset: usize,
}

/// Where the parts of a blob with a given header length lie.
struct Layout {
    payload_offset: usize,
    total: usize,
}

impl Layout {
    /// `header_end` = offset of the first byte after the postcard header.
    fn new(header_end: usize, header: &BlobHeader) -> Option<Self> {
        let payload_offset = header_end
            .div_ceil(PAYLOAD_ALIGN)
            .checked_mul(PAYLOAD_ALIGN)?;
        let total = payload_offset
            .checked_add(header.payload_bytes()?)?
            .checked_add(CHECKSUM_LEN)?;
        Some(Self {
            payload_offset,
            total,
        })
    }
}

fn read_u32_le(bytes: &[u8]) -> Option<u32> {
    Some(u32::from_le_bytes(bytes.get(..4)?.try_into().ok()?))
}

fn f32_le(bytes: &[u8]) -> Option<f32> {
    Some(f32::from_le_bytes(bytes.get(..4)?.try_into().ok()?))
}

/// Decodes the header that starts at [`HEADER_OFFSET`] of `region`, returning it and
/// the offset (in `region`) just after it.
fn decode_header(region: &[u8]) -> Result<(BlobHeader, usize), BlobError> {
    let after_prefix = region
        .get(HEADER_OFFSET..)
        .ok_or(BlobError::HeaderUndecodable)?;
    let (header, rest) = postcard::take_from_bytes::<BlobHeader>(after_prefix)
        .map_err(|_| BlobError::HeaderUndecodable)?;
    Ok((header, region.len() - rest.len()))
}

/// Explains a checksum failure: a readable header that declares another length points
/// at truncation or trailing bytes rather than at corruption.
fn diagnose_checksum(bytes: &[u8], stored: u32, computed: u32) -> BlobError {
    let mismatch = BlobError::ChecksumMismatch { stored, computed };
    let Ok((header, header_end)) = decode_header(bytes) else {
        return mismatch;
    };
    let Some(layout) = Layout::new(header_end, &header) else {
        return mismatch;
    };
    let found = bytes.len();
    if layout.total > found {
        return BlobError::Truncated {
            needed: layout.total,
            found,
        };
    }
    if layout.total < found {
        // Trailing bytes only if the declared prefix is itself a valid checksummed blob.
        let body_end = layout.total - CHECKSUM_LEN;
        if let (Some(body), Some(crc)) = (bytes.get(..body_end), bytes.get(body_end..)) {
            if read_u32_le(crc) == Some(crc32(body)) {
                return BlobError::TrailingBytes {
                    expected: layout.total,
                    found,
                };
            }
        }
    }
    mismatch
}

impl<'a> Blob<'a> {
    /// Decodes and validates a blob; see the [module documentation](self) for the
    /// checks and their order. Works at any address (only [`Blob::weights`] needs
    /// alignment). Never panics and never allocates.
    ///
    /// ```
    /// use controller_core::blob::{encode, AlignedBytes, Blob, BlobError, BlobHeader, GradientMode, Provenance};
    /// use controller_core::{Bicycles, FixedPointSettings, NetworkShape, ProblemModel};
    ///
    /// let shape = NetworkShape { input_dim: 5, width: 2, depth: 1, rank: 1 };
    /// let provenance = Provenance { seed: 1, epochs: 2, mode: GradientMode::Jfb, final_loss: 0.5 };
    /// let header = BlobHeader::new(
    ///     ProblemModel::Bicycles(Bicycles::new(1)), shape, FixedPointSettings::bicycles(), provenance,
    /// )?;
    /// let weights: Vec<f32> = (0..25).map(|i| i as f32 / 16.0 - 0.75).collect();
    /// let bytes = AlignedBytes::from(encode(&header, &weights)?);
    ///
    /// let blob = Blob::decode(&bytes)?;
    /// assert_eq!(blob.header(), &header);
    /// assert_eq!(blob.weights()?, &weights[..]); // in place: points into `bytes`
    ///
    /// // Any corruption is an error, never a panic.
    /// let mut bad = bytes.to_vec();
    /// bad[100] ^= 1;
    /// assert!(matches!(Blob::decode(&bad), Err(BlobError::ChecksumMismatch { .. })));
    /// assert!(matches!(Blob::decode(&bytes[..200]), Err(BlobError::Truncated { .. })));
    /// # Ok::<(), BlobError>(())
    /// ```
    pub fn decode(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let found = bytes.len();
        let truncated = BlobError::Truncated {
            needed: MIN_BLOB_LEN,
            found,
        };
        // 1. Fixed parts.
        let magic: [u8; 4] = bytes
            .get(..4)
            .and_then(|m| m.try_into().ok())
            .ok_or(truncated)?;
        if magic != MAGIC {
            return Err(BlobError::BadMagic { found: magic });
        }
        let version = bytes
            .get(4..HEADER_OFFSET)
            .and_then(|v| v.try_into().ok())
            .map(u16::from_le_bytes)
            .ok_or(truncated)?;
        if version != FORMAT_VERSION {
            return Err(BlobError::UnsupportedVersion { found: version });
        }
        if found < MIN_BLOB_LEN {
            return Err(truncated);
        }
        // 2. Checksum.
        let (body, crc) = bytes
            .split_at_checked(found - CHECKSUM_LEN)
            .ok_or(truncated)?;
        let stored = read_u32_le(crc).ok_or(truncated)?;
        let computed = crc32(body);
        if stored != computed {
            return Err(diagnose_checksum(bytes, stored, computed));
        }
        // 3. Header: decoding, the zero padding after it, then its fields.
        let (header, header_end) = decode_header(body)?;
        let pad_end = header_end
            .div_ceil(PAYLOAD_ALIGN)
            .saturating_mul(PAYLOAD_ALIGN)
            .min(body.len());
        let padding = body.get(header_end..pad_end).unwrap_or(&[]);
        if padding.iter().any(|&b| b != 0) {
            return Err(BlobError::InvalidPadding);
        }
        header.validate()?;
        // 4. Exact length (a layout that overflows usize needs more bytes than exist).
        let layout = Layout::new(header_end, &header).ok_or(BlobError::Truncated {
            needed: usize::MAX,
            found,
        })?;
        if layout.total > found {
            return Err(BlobError::Truncated {
                needed: layout.total,
                found,
            });
        }
        if layout.total < found {
            return Err(BlobError::TrailingBytes {
                expected: layout.total,
                found,
            });
        }
        let payload = body.get(layout.payload_offset..).ok_or(truncated)?;
        // 5. Finite weights.
        if let Some(index) = payload
            .chunks_exact(4)
            .position(|c| !f32_le(c).is_some_and(f32::is_finite))
        {
            return Err(BlobError::NonFiniteWeight { index });
        }
        Ok(Self {
            header,
            payload,
            payload_offset: layout.payload_offset,
        })
    }

    /// The validated header.
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }

    /// The header, consuming the blob.
    pub fn into_header(self) -> BlobHeader {
        self.header
    }

    /// The payload bytes (`4 · header.payload.len`, little-endian f32).
    pub fn payload_bytes(&self) -> &'a [u8] {
        self.payload
    }

    /// Offset of the payload from the start of the blob (a multiple of 4).
    pub fn payload_offset(&self) -> usize {
        self.payload_offset
    }

    /// The weights in place, without copying: the payload reinterpreted as `&[f32]`.
    ///
    /// Errors: [`BlobError::Misaligned`] if the blob does not start at a 4-byte aligned
    /// address.
    pub fn weights(&self) -> Result<&'a [f32], BlobError> {
        bytemuck::try_cast_slice::<u8, f32>(self.payload).map_err(|_| BlobError::Misaligned {
            address: self.payload.as_ptr() as usize,
        })
    }

    /// The weights read one by one (works at any alignment).
    pub fn weight_iter(&self) -> impl ExactSizeIterator<Item = f32> + 'a {
        // Every chunk has exactly 4 bytes, so `f32_le` always succeeds.
        self.payload
            .chunks_exact(4)
            .map(|c| f32_le(c).unwrap_or(f32::NAN))
    }
}

// ---------------------------------------------------------------------------------------
// Aligned storage
// ---------------------------------------------------------------------------------------

/// A byte array aligned to 4 bytes, for blobs compiled into firmware (see
/// [`include_blob!`](crate::include_blob)).
#[repr(C, align(4))]
#[derive(Clone, Copy, Debug)]
pub struct AlignedBlob<const N: usize>(pub [u8; N]);

// The alignment the payload reads rely on, for every length (checked at compile time).
const _: () = assert!(core::mem::align_of::<AlignedBlob<1>>() >= PAYLOAD_ALIGN);
const _: () = assert!(core::mem::align_of::<AlignedBlob<0>>() >= PAYLOAD_ALIGN);

impl<const N: usize> AlignedBlob<N> {
    /// The bytes.
    pub const fn as_bytes(&self) -> &[u8] {
        &self.0
    }
}

/// Includes a blob file as a 4-byte aligned `&'static [u8]` (in flash on the target),
/// ready for [`Controller::from_blob`](crate::controller::Controller::from_blob).
/// The path is relative to the file that invokes the macro, as for `include_bytes!`.
///
/// ```
/// use controller_core::{Controller, Quadrotor};
///
/// static BLOB: &[u8] = controller_core::include_blob!(concat!(
///     env!("CARGO_MANIFEST_DIR"),
///     "/../tests/fixtures/quadrotor_w8.blob"
/// ));
/// assert_eq!(BLOB.as_ptr() as usize % 4, 0);
/// let controller = Controller::<f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>::from_blob(BLOB)?;
/// # Ok::<(), controller_core::blob::BlobError>(())
/// ```
#[macro_export]
macro_rules! include_blob {
    ($path:expr) => {{
        const LEN: usize = ::core::include_bytes!($path).len();
        static ALIGNED: $crate::blob::AlignedBlob<LEN> =
            $crate::blob::AlignedBlob(*::core::include_bytes!($path));
        // Checked at compile time on the static itself, whatever its type: the payload
        // reads need the blob's start aligned to PAYLOAD_ALIGN.
        const _: () = ::core::assert!(
            ::core::mem::align_of_val(&ALIGNED) >= $crate::blob::PAYLOAD_ALIGN,
            "include_blob!: the blob's storage is not aligned to PAYLOAD_ALIGN"
        );
        ALIGNED.as_bytes()
    }};
}

// ---------------------------------------------------------------------------------------
// Encoding (host)
// ---------------------------------------------------------------------------------------

#[cfg(feature = "encode")]
pub use encoding::{encode, AlignedBytes};

#[cfg(feature = "encode")]
mod encoding {
    use alloc::vec::Vec;

    use super::*;

    /// Writes a blob: validates `header` ([`BlobHeader::validate`]) and `weights`
    /// (exactly `header.payload.len` finite values in [`NetworkShape`]'s order).
    pub fn encode(header: &BlobHeader, weights: &[f32]) -> Result<Vec<u8>, BlobError> {
        header.validate()?;
        if weights.len() != header.payload.len as usize {
            return Err(BlobError::PayloadLength {
                expected: header.payload.len as usize,
                found: weights.len(),
            });
        }
        if let Some(index) = weights.iter().position(|w| !w.is_finite()) {
            return Err(BlobError::NonFiniteWeight { index });
        }
        let header_bytes = postcard::to_allocvec(header)
            .map_err(|_| invalid("the header could not be serialized"))?;
        let mut out = Vec::with_capacity(
            HEADER_OFFSET + header_bytes.len() + PAYLOAD_ALIGN + 4 * weights.len() + CHECKSUM_LEN,
        );
        out.extend_from_slice(&MAGIC);
        out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
        out.extend_from_slice(&header_bytes);
        while out.len() % PAYLOAD_ALIGN != 0 {
            out.push(0);
        }
        for w in weights {
            out.extend_from_slice(&w.to_le_bytes());
        }
        let crc = crc32(&out);
        out.extend_from_slice(&crc.to_le_bytes());
        Ok(out)
    }

    /// Bytes in a 4-byte aligned heap buffer (a `Vec<u32>` underneath), so that
    /// [`Blob::weights`] can borrow them as `&[f32]`. Host tools load blob files into
    /// this: `AlignedBytes::from(std::fs::read(path)?)`.
    #[derive(Clone, Debug, Default, PartialEq, Eq)]
    pub struct AlignedBytes {
        words: Vec<u32>,
        len: usize,
    }

    impl AlignedBytes {
        /// Copies `bytes` into an aligned buffer.
        pub fn new(bytes: &[u8]) -> Self {
            let mut words = alloc::vec![0u32; bytes.len().div_ceil(4)];
            if let Ok(dst) = bytemuck::try_cast_slice_mut::<u32, u8>(&mut words) {
                if let Some(dst) = dst.get_mut(..bytes.len()) {
                    dst.copy_from_slice(bytes);
                }
            }
            Self {
                words,
                len: bytes.len(),
            }
        }

        /// The bytes (4-byte aligned).
        pub fn as_bytes(&self) -> &[u8] {
            bytemuck::try_cast_slice::<u32, u8>(&self.words)
                .ok()
                .and_then(|b| b.get(..self.len))
                .unwrap_or(&[])
        }
    }

    impl From<Vec<u8>> for AlignedBytes {
        fn from(bytes: Vec<u8>) -> Self {
            Self::new(&bytes)
        }
    }

    impl From<&[u8]> for AlignedBytes {
        fn from(bytes: &[u8]) -> Self {
            Self::new(bytes)
        }
    }

    impl core::ops::Deref for AlignedBytes {
        type Target = [u8];
        fn deref(&self) -> &[u8] {
            self.as_bytes()
        }
    }

    impl AsRef<[u8]> for AlignedBytes {
        fn as_ref(&self) -> &[u8] {
            self.as_bytes()
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn crc_check_value() {
        assert_eq!(crc32(b"123456789"), 0xCBF4_3926);
        assert_eq!(crc32(b""), 0);
    }
}

//! [`BlobError`]: every way a blob can be refused, each a specific value.

use core::fmt;

use super::format::{ElementType, FORMAT_VERSION, OLDEST_READ_VERSION};
use crate::limits::LimitError;
use crate::models::BUILT_IN_PROBLEMS;
use crate::record::{ConstantError, Name, RecordError};
use crate::value_net::NetworkShape;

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
    /// The header is not a valid postcard encoding of [`BlobHeader`](crate::BlobHeader) (an unknown enum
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
    /// The blob is for another problem than the one the controller (or the reader) was
    /// built for.
    ProblemMismatch {
        /// The compiled problem's name.
        expected: Name,
        /// Its id.
        expected_id: u32,
        /// The blob's problem name.
        found: Name,
        /// The blob's problem id.
        found_id: u32,
    },
    /// The blob's problem is none of the problems this reader was built with (a
    /// user's problem read by the built-in tools): load it with the tools built for it.
    UnknownProblem {
        /// The blob's problem id.
        id: u32,
        /// The blob's problem name.
        name: Name,
    },
    /// A constant of the blob's problem record is missing, unknown, duplicated,
    /// non-finite or outside its domain.
    Constant(ConstantError),
    /// The blob's network shape is not the compiled one.
    ShapeMismatch {
        /// The compiled shape.
        compiled: NetworkShape,
        /// The blob's shape.
        blob: NetworkShape,
    },
    /// An int8 weight is −128, outside the format's −127 … 127.
    QuantizedOutOfRange {
        /// Its index in the parameter vector.
        index: usize,
    },
    /// A weight is NaN or ±∞ (for int8: its row scale, or the scale times the row's
    /// largest |q|, is not a finite f32).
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
    /// The blob's payload element type is not the one the controller was compiled for
    /// (or the accessor reads).
    ElementMismatch {
        /// The element type the controller or accessor reads.
        expected: ElementType,
        /// The blob's.
        found: ElementType,
    },
    /// A weight cannot be written in the chosen element type (an f16 overflows beyond
    /// ±65504).
    NotRepresentable {
        /// Its index in the parameter vector.
        index: usize,
        /// The element type.
        element: ElementType,
    },
    /// The controller's const parameters are inconsistent (D − 1 does not divide N: D is
    /// N + 1, or N/K + 1 for a network shared over K blocks; or a shape that
    /// [`NetworkShape::validate`] rejects).
    InvalidCompiledShape,
    /// A header value is outside the limits of [`crate::limits`] (solver settings,
    /// sizes, the magnitude of a constant).
    Limit(LimitError),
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
                "blob format version {found} is not supported (this build reads versions \
                 {OLDEST_READ_VERSION} to {FORMAT_VERSION})"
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
            Self::ProblemMismatch {
                expected,
                expected_id,
                found,
                found_id,
            } => write!(
                f,
                "problem mismatch: the controller is built for problem {expected} (id \
                 {expected_id}), the blob is for problem {found} (id {found_id})"
            ),
            Self::UnknownProblem { id, name } => write!(
                f,
                "the blob is for problem {name} (id {id}), which this build does not know (it \
                 knows {BUILT_IN_PROBLEMS}); load it with the tools built for that problem (the \
                 binary of the crate that defines it)"
            ),
            Self::Constant(e) => write!(f, "invalid blob header: {e}"),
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
            Self::QuantizedOutOfRange { index } => write!(
                f,
                "int8 weight {index} is −128; the format stores −127 … 127 (re-export the blob)"
            ),
            Self::Misaligned { address } => write!(
                f,
                "blob payload at address {address:#x} is not 4-byte aligned (use include_blob! or AlignedBytes)"
            ),
            Self::ElementMismatch { expected, found } => write!(
                f,
                "element type mismatch: the controller reads {expected} weights, the blob holds {found} \
                 (export the blob with `--element {expected}`, or compile the controller for {found})"
            ),
            Self::NotRepresentable { index, element } => write!(
                f,
                "weight {index} does not fit in {element} (beyond its finite range)"
            ),
            Self::InvalidCompiledShape => write!(
                f,
                "the controller's compiled dimensions are inconsistent (D must be N + 1, or N/K + 1 for a network shared over K blocks)"
            ),
            Self::Limit(e) => write!(f, "invalid blob header: {e}"),
        }
    }
}

impl core::error::Error for BlobError {}

/// [`BlobError::InvalidHeader`] with `reason`.
pub(super) fn invalid(reason: &'static str) -> BlobError {
    BlobError::InvalidHeader { reason }
}

impl From<RecordError> for BlobError {
    /// The variant of the same name; a problem type's invalid names become
    /// [`BlobError::InvalidHeader`].
    fn from(e: RecordError) -> Self {
        match e {
            RecordError::ProblemMismatch {
                expected,
                expected_id,
                found,
                found_id,
            } => Self::ProblemMismatch {
                expected,
                expected_id,
                found,
                found_id,
            },
            RecordError::UnknownProblem { id, name } => Self::UnknownProblem { id, name },
            RecordError::Constant(c) => Self::Constant(c),
            RecordError::InvalidSpec => {
                invalid("the problem type's NAME or a constant's name is not a valid record name")
            }
        }
    }
}

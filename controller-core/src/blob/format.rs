//! The fixed parts of the byte layout: magic, version, offsets, alignment, and the
//! element types of the payload.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::value_net::{NetworkShape, RowScaledI8};

#[cfg(target_endian = "big")]
compile_error!("the weight blob's zero-copy f32 payload needs a little-endian target");

/// The first four bytes of every blob.
pub const MAGIC: [u8; 4] = *b"JFBC";
/// The format version this crate writes (version 2: the problem as a
/// [`ProblemRecord`](crate::record::ProblemRecord)).
pub const FORMAT_VERSION: u16 = 2;
/// The oldest format version there is (version 1: the problem as a built-in variant;
/// read and upgraded to version 2 with the `v1` feature, a default one).
pub const OLDEST_FORMAT_VERSION: u16 = 1;
/// The oldest format version this build reads: [`OLDEST_FORMAT_VERSION`] with the `v1`
/// feature, else [`FORMAT_VERSION`].
pub const OLDEST_READ_VERSION: u16 = if cfg!(feature = "v1") {
    OLDEST_FORMAT_VERSION
} else {
    FORMAT_VERSION
};
/// Length of magic + version: the header starts here.
pub const HEADER_OFFSET: usize = 6;
/// Length of the trailing CRC-32.
pub const CHECKSUM_LEN: usize = 4;
/// The payload starts at an offset that is a multiple of this (and so does every f32).
pub const PAYLOAD_ALIGN: usize = 4;
/// The shortest byte string that can be a blob: magic, version, CRC (the header then
/// fails to decode).
pub const MIN_BLOB_LEN: usize = HEADER_OFFSET + CHECKSUM_LEN;
/// The largest number of entries of [`BlobHeader::bounds`](crate::BlobHeader::bounds):
/// the control bounds must repeat with a period of at most this many controls.
pub const MAX_BOUND_PATTERN: usize = 16;
/// [`MAX_BOUND_PATTERN`] of format version 1.
pub const MAX_BOUND_PATTERN_V1: usize = 4;

/// Encoding of the payload (see `docs/blob-format.md` for the byte layouts).
///
/// Postcard writes the variant index (0, 1, 2), so every blob written before the
/// compact types existed is an `F32Le` blob, unchanged.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum ElementType {
    /// IEEE 754 binary32, little-endian, 4 bytes per parameter.
    F32Le,
    /// IEEE 754 binary16, little-endian, 2 bytes per parameter, then zero bytes up to a
    /// multiple of 4.
    F16Le,
    /// Every matrix (`K0`, `K1`, …, `A`) as one f32 scale per row followed by int8
    /// values (K_ij = s_i q_ij), padded with zeros to a multiple of 4; every vector
    /// (biases, `w`, `c`, `b`) in f32 ([`RowScaledI8`]).
    I8RowScaled,
}

impl ElementType {
    /// Every element type, in variant order.
    pub const ALL: [ElementType; 3] = [Self::F32Le, Self::F16Le, Self::I8RowScaled];

    /// The payload's size in bytes for a network of `shape` (`None` for an invalid
    /// shape or on overflow). Always a multiple of [`PAYLOAD_ALIGN`].
    pub fn payload_bytes(self, shape: &NetworkShape) -> Option<usize> {
        let count = shape.param_count()?;
        match self {
            Self::F32Le => count.checked_mul(4),
            Self::F16Le => count
                .checked_mul(2)?
                .checked_next_multiple_of(PAYLOAD_ALIGN),
            Self::I8RowScaled => RowScaledI8::bytes_for(shape),
        }
    }

    /// The short name used on the command line: `f32`, `f16` or `int8`.
    pub const fn name(self) -> &'static str {
        match self {
            Self::F32Le => "f32",
            Self::F16Le => "f16",
            Self::I8RowScaled => "int8",
        }
    }
}

impl fmt::Display for ElementType {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

//! The weight blob: one versioned, checksummed file that holds a trained controller.
//!
//! ```text
//! offset 0   "JFBC"                          magic, 4 bytes
//! offset 4   version                         u16 little-endian (= 1)
//! offset 6   header                          postcard-encoded BlobHeader (variable length)
//!            0–3 zero bytes                  so that the payload starts at a multiple of 4
//! offset P   payload                         header.payload.len parameters in
//!                                            NetworkShape's order, in the header's
//!                                            ElementType (f32, f16 or row-scaled int8),
//!                                            padded with zeros to a multiple of 4
//! offset L−4 CRC-32                          u32 little-endian, IEEE 802.3 (zlib.crc32)
//!                                            of bytes 0 .. L−4
//! ```
//!
//! The total length L is exactly `P + payload_bytes + 4` (a multiple of 4), where
//! `payload_bytes` = [`ElementType::payload_bytes`] of the network (4·len for f32,
//! 2·len rounded up to 4 for f16, about 1 byte per matrix entry for int8); any missing
//! or extra byte is an error. The byte-level description of every header field (postcard's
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
//! 5. every stored value finite (f32 and f16 weights, int8 row scales and f32
//!    vectors: [`BlobError::NonFiniteWeight`] with the parameter index) and the padding
//!    inside the payload zero ([`BlobError::InvalidPadding`]).
//!
//! The weights stay where they are: [`Blob::weights`] reinterprets the payload bytes as
//! `&[f32]`, [`Blob::weights_f16`] as `&[f16]`, [`Blob::weights_i8`] as
//! [`RowScaledI8`](crate::value_net::RowScaledI8) (zero copy, e.g. straight from flash),
//! which needs the blob to start at a 4-byte aligned address ([`BlobError::Misaligned`]
//! otherwise); each refuses another element type ([`BlobError::ElementMismatch`]). Put a blob into firmware
//! with [`include_blob!`](crate::include_blob), which aligns it; host tools load files
//! into an `AlignedBytes` (feature `encode`). [`Blob::weight_iter`] reads the weights
//! from any address, as f32, whatever the element type (f16 exactly, int8 dequantized).
//!
//! The checks against a *compiled* controller (network shape, problem kind, n and m)
//! are done by [`Controller::from_blob`](crate::controller::Controller::from_blob).
//!
//! # Encoding
//!
//! With the `encode` feature (host only, needs `alloc`), `encode` writes a blob from a
//! [`BlobHeader`] (build one with [`BlobHeader::new`], choose the element type with
//! [`BlobHeader::with_element`]) and the f32 weights.
//!
//! The zero-copy cast assumes a little-endian target (every supported target is).
//!
//! # Files
//!
//! `format` (the fixed layout constants and [`ElementType`]), `payload` (the per-type
//! decode checks and dequantization), `header` ([`BlobHeader`] and its validation),
//! `error` ([`BlobError`]), `crc` ([`crc32`]), `decode` ([`Blob`], [`AlignedBlob`]) and
//! `encode` (feature `encode`).

#[cfg(target_endian = "big")]
compile_error!("the weight blob's zero-copy f32 payload needs a little-endian target");

mod crc;
mod decode;
#[cfg(feature = "encode")]
mod encode;
mod error;
mod format;
mod header;
mod payload;
#[cfg(feature = "v1")]
pub mod v1;

pub use crc::crc32;
pub use decode::BlobStorage;
pub use decode::{AlignedBlob, Blob};
#[cfg(feature = "encode")]
pub use encode::{encode, reencode, AlignedBytes};
pub use error::BlobError;
pub use format::{
    ElementType, CHECKSUM_LEN, FORMAT_VERSION, HEADER_OFFSET, MAGIC, MAX_BOUND_PATTERN,
    MAX_BOUND_PATTERN_V1, MIN_BLOB_LEN, OLDEST_FORMAT_VERSION, OLDEST_READ_VERSION, PAYLOAD_ALIGN,
};
pub use header::{
    bound_pattern, validate_model, Activation, BlobHeader, BoundPattern, ControlBound,
    GradientMode, Payload, Provenance, ToRecord,
};

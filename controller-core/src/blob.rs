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
//!
//! # Files
//!
//! `format` (the fixed layout constants), `header` ([`BlobHeader`] and its validation),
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

pub use crc::crc32;
pub use decode::BlobStorage;
pub use decode::{AlignedBlob, Blob};
#[cfg(feature = "encode")]
pub use encode::{encode, AlignedBytes};
pub use error::BlobError;
pub use format::{
    ElementType, CHECKSUM_LEN, FORMAT_VERSION, HEADER_OFFSET, MAGIC, MAX_BOUND_PATTERN,
    MIN_BLOB_LEN, PAYLOAD_ALIGN,
};
pub use header::{
    bound_pattern, validate_model, Activation, BlobHeader, BoundPattern, ControlBound,
    GradientMode, Payload, Provenance,
};

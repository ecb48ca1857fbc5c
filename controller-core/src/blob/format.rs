//! The fixed parts of the byte layout: magic, version, offsets, alignment.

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
/// The largest number of entries of [`BlobHeader::bounds`](crate::BlobHeader::bounds).
pub const MAX_BOUND_PATTERN: usize = 4;

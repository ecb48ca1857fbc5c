//! Host-side writing (feature `encode`, needs `alloc`): [`encode`] and [`AlignedBytes`].

use alloc::vec::Vec;

use super::crc::crc32;
use super::error::{invalid, BlobError};
use super::format::{CHECKSUM_LEN, FORMAT_VERSION, HEADER_OFFSET, MAGIC, PAYLOAD_ALIGN};
use super::header::BlobHeader;

/// Writes a blob: validates `header` ([`BlobHeader::validate`]) and `weights`
/// (exactly `header.payload.len` finite values in [`NetworkShape`](crate::NetworkShape)'s order).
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
    let header_bytes =
        postcard::to_allocvec(header).map_err(|_| invalid("the header could not be serialized"))?;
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
/// [`Blob::weights`](crate::Blob::weights) can borrow them as `&[f32]`. Host tools load blob files into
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

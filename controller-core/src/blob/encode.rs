//! Host-side writing (feature `encode`, needs `alloc`): [`encode`] and [`AlignedBytes`].

use alloc::vec::Vec;

use super::crc::crc32;
use super::error::{invalid, BlobError};
use super::format::ElementType;
use super::format::{CHECKSUM_LEN, FORMAT_VERSION, HEADER_OFFSET, MAGIC, PAYLOAD_ALIGN};
use super::header::BlobHeader;
use crate::value_net::{f16, is_matrix};

/// Writes a blob: validates `header` ([`BlobHeader::validate`]) and `weights`
/// (exactly `header.payload.len` finite values in [`NetworkShape`](crate::NetworkShape)'s order),
/// and stores them in the header's element type:
///
/// * [`ElementType::F32Le`]: as given;
/// * [`ElementType::F16Le`]: rounded to the nearest binary16 (ties to even);
///   [`BlobError::NotRepresentable`] for a weight beyond ±65504;
/// * [`ElementType::I8RowScaled`]: per matrix row, s_i = max_j |K_ij| / 127 and
///   q_ij = round(K_ij / s_i) (ties away from zero) in [−127, 127] (a zero row has
///   s_i = 0); vectors as f32.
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
    while !out.len().is_multiple_of(PAYLOAD_ALIGN) {
        out.push(0);
    }
    write_payload(&mut out, header, weights)?;
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// The same blob in the current format version ([`FORMAT_VERSION`]): the decoded
/// header (a version-1 header upgraded) encoded again, then the payload bytes as they
/// are, so the weights do not change by a bit whatever their element type. A
/// version-2 blob comes back byte for byte.
pub fn reencode(blob: &crate::Blob<'_>) -> Result<Vec<u8>, BlobError> {
    let header = blob.header();
    header.validate()?;
    let header_bytes =
        postcard::to_allocvec(header).map_err(|_| invalid("the header could not be serialized"))?;
    let payload = blob.payload_bytes();
    let mut out = Vec::with_capacity(
        HEADER_OFFSET + header_bytes.len() + PAYLOAD_ALIGN + payload.len() + CHECKSUM_LEN,
    );
    out.extend_from_slice(&MAGIC);
    out.extend_from_slice(&FORMAT_VERSION.to_le_bytes());
    out.extend_from_slice(&header_bytes);
    while !out.len().is_multiple_of(PAYLOAD_ALIGN) {
        out.push(0);
    }
    out.extend_from_slice(payload);
    let crc = crc32(&out);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// Appends the payload in the header's element type (see [`encode`]).
fn write_payload(out: &mut Vec<u8>, header: &BlobHeader, weights: &[f32]) -> Result<(), BlobError> {
    let element = header.payload.element;
    match element {
        ElementType::F32Le => {
            for w in weights {
                out.extend_from_slice(&w.to_le_bytes());
            }
        }
        ElementType::F16Le => {
            for (index, &w) in weights.iter().enumerate() {
                let h = f16::from_f32(w);
                if !h.is_finite() {
                    return Err(BlobError::NotRepresentable { index, element });
                }
                out.extend_from_slice(&h.to_le_bytes());
            }
        }
        ElementType::I8RowScaled => {
            let tensors = header
                .network
                .tensors()
                .map_err(|_| invalid("network shape: invalid"))?;
            for info in tensors {
                let values = weights.get(info.range()).ok_or(BlobError::PayloadLength {
                    expected: info.range().end,
                    found: weights.len(),
                })?;
                if !is_matrix(&info) {
                    for w in values {
                        out.extend_from_slice(&w.to_le_bytes());
                    }
                    continue;
                }
                let rows = values.chunks_exact(info.cols);
                let scales: Vec<f32> = rows
                    .clone()
                    .map(|row| row.iter().fold(0.0f32, |m, w| m.max(w.abs())) / 127.0)
                    .collect();
                for s in &scales {
                    out.extend_from_slice(&s.to_le_bytes());
                }
                for (row, &s) in rows.zip(&scales) {
                    for &w in row {
                        let q = if s > 0.0 {
                            libm::roundf(w / s).clamp(-127.0, 127.0)
                        } else {
                            0.0
                        };
                        // In [−127, 127] after the clamp: the cast is exact.
                        out.push((q as i8) as u8);
                    }
                }
                // Each matrix ends at a multiple of 4 (the payload starts at one).
                while !out.len().is_multiple_of(PAYLOAD_ALIGN) {
                    out.push(0);
                }
            }
        }
    }
    while !out.len().is_multiple_of(PAYLOAD_ALIGN) {
        out.push(0);
    }
    Ok(())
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

//! The payload of each [`ElementType`], read byte by byte at any address: the decode
//! checks (every value finite, the padding zero) and the dequantized weight at an
//! index.

use half::f16;

use super::error::BlobError;
use super::format::ElementType;
use crate::value_net::{is_matrix, NetworkShape, RowScaledI8, TensorInfo};

fn f32_at(bytes: &[u8], at: usize) -> Option<f32> {
    let b = bytes.get(at..at.checked_add(4)?)?;
    Some(f32::from_le_bytes(b.try_into().ok()?))
}

fn f16_at(bytes: &[u8], at: usize) -> Option<f16> {
    let b = bytes.get(at..at.checked_add(2)?)?;
    Some(f16::from_le_bytes(b.try_into().ok()?))
}

fn zero(bytes: Option<&[u8]>) -> Result<(), BlobError> {
    match bytes {
        Some(b) if b.iter().all(|&x| x == 0) => Ok(()),
        _ => Err(BlobError::InvalidPadding),
    }
}

/// One tensor of a row-scaled int8 payload: its parameter layout and where its bytes
/// start.
struct RowScaledTensor {
    info: TensorInfo,
    start: usize,
}

/// The tensors of a row-scaled payload with their byte offsets.
fn row_scaled_tensors(shape: &NetworkShape) -> impl Iterator<Item = RowScaledTensor> {
    let mut start = 0usize;
    shape.tensors().into_iter().flatten().map(move |info| {
        let t = RowScaledTensor { info, start };
        start = start.saturating_add(RowScaledI8::tensor_bytes(&info).unwrap_or(usize::MAX));
        t
    })
}

/// Step 5 of the decode: every stored value finite and every padding byte zero.
/// `payload` has exactly `element.payload_bytes(shape)` bytes (checked before).
pub(super) fn check(
    element: ElementType,
    shape: &NetworkShape,
    payload: &[u8],
) -> Result<(), BlobError> {
    let count = shape.param_count().unwrap_or(0);
    let non_finite = |index| Err(BlobError::NonFiniteWeight { index });
    match element {
        ElementType::F32Le => {
            if let Some(index) =
                (0..count).position(|i| !f32_at(payload, 4 * i).is_some_and(f32::is_finite))
            {
                return non_finite(index);
            }
        }
        ElementType::F16Le => {
            if let Some(index) =
                (0..count).position(|i| !f16_at(payload, 2 * i).is_some_and(|h| h.is_finite()))
            {
                return non_finite(index);
            }
            zero(payload.get(2 * count..))?;
        }
        ElementType::I8RowScaled => {
            for RowScaledTensor { info, start } in row_scaled_tensors(shape) {
                if is_matrix(&info) {
                    let values = start + 4 * info.rows;
                    for row in 0..info.rows {
                        let first = info.offset + row * info.cols;
                        let scale = f32_at(payload, start + 4 * row)
                            .filter(|s| s.is_finite())
                            .ok_or(BlobError::NonFiniteWeight { index: first })?;
                        let q = payload
                            .get(values + row * info.cols..values + (row + 1) * info.cols)
                            .ok_or(BlobError::InvalidPadding)?;
                        // −128 is outside the format's −127 … 127 (the writer never makes
                        // it: q = round(K/s) with s = max|K|/127).
                        if let Some(j) = q.iter().position(|&b| b as i8 == i8::MIN) {
                            return Err(BlobError::QuantizedOutOfRange { index: first + j });
                        }
                        // The weights s·q the controller computes must be finite: the
                        // largest |q| of the row decides.
                        let (j, q_max) = q
                            .iter()
                            .map(|&b| (b as i8).unsigned_abs())
                            .enumerate()
                            .fold(
                                (0, 0u8),
                                |best, (j, a)| if a > best.1 { (j, a) } else { best },
                            );
                        if !(scale * f32::from(q_max)).is_finite() {
                            return non_finite(first + j);
                        }
                    }
                    let end = start + RowScaledI8::tensor_bytes(&info).unwrap_or(0);
                    zero(payload.get(values + info.len()..end))?;
                } else if let Some(i) = (0..info.len())
                    .position(|i| !f32_at(payload, start + 4 * i).is_some_and(f32::is_finite))
                {
                    return non_finite(info.offset + i);
                }
            }
        }
    }
    Ok(())
}

/// The weight at parameter `index` as f32 (dequantized: K_ij = s_i q_ij rounded once,
/// as [`RowScaledI8::dequantize`]); `None` past the end.
pub(super) fn weight_at(
    element: ElementType,
    shape: &NetworkShape,
    payload: &[u8],
    index: usize,
) -> Option<f32> {
    match element {
        ElementType::F32Le => f32_at(payload, index.checked_mul(4)?),
        ElementType::F16Le => f16_at(payload, index.checked_mul(2)?).map(f16::to_f32),
        ElementType::I8RowScaled => {
            let t = row_scaled_tensors(shape).find(|t| t.info.range().contains(&index))?;
            let within = index - t.info.offset;
            if is_matrix(&t.info) {
                let row = within / t.info.cols;
                let scale = f32_at(payload, t.start + 4 * row)?;
                let q = *payload.get(t.start + 4 * t.info.rows + within)? as i8;
                Some(scale * f32::from(q))
            } else {
                f32_at(payload, t.start + 4 * within)
            }
        }
    }
}

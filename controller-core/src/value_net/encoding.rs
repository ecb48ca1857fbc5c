//! How the network's parameters are stored: f32 or f64 ([`&[S]`](slice)), IEEE binary16
//! ([`&[f16]`](half::f16)) or int8 with one f32 scale per matrix row ([`RowScaledI8`]).
//!
//! The network reads every weight where it lies (in flash, on the target) and converts
//! it to the working scalar `S` in the kernels' load path; nothing is copied or
//! expanded into RAM. An [`Encoding`] is the whole parameter storage; it hands out one
//! tensor after the other, in [`NetworkShape`]'s order, as a [`MatrixView`] (the
//! matrices `K0`, `K1`, …, `A`) or a [`VectorView`] (the biases, `w`, `c`, `b`).
//!
//! | storage | matrix element | vector element | bytes per parameter |
//! |---|---|---|---|
//! | `&[f32]` / `&[f64]` | S | S | 4 / 8 |
//! | `&[f16]` | binary16, exact to f32 | binary16 | 2 |
//! | [`RowScaledI8`] | `q_ij`, with `K_ij = s_i · q_ij` | f32 | ≈ 1 (+ 4 per row) |
//!
//! # Row-scaled int8
//!
//! Every matrix row i has a scale s_i ≥ 0 and integers q_ij ∈ [−127, 127], with
//! K_ij = s_i q_ij. The products factor the scale out of the sums:
//!
//! ```text
//! (K x)_i      = s_i · Σ_j q_ij x_j
//! (Kᵀ v)_j     = Σ_i q_ij · (s_i v_i)
//! ```
//!
//! so the inner loops run over the int8 values and the scales cost one multiply per
//! row. For an f32 network the vector each product multiplies (x, or s ⊙ v) is itself
//! quantized, to int16 with one power-of-two scale 2^e per vector (X_j = round(x_j 2^e),
//! |X_j| ≤ 32 767), and the sums Σ_j q_ij X_j are exact i32: on a Cortex-M4 the DSP
//! instructions then do two int8 × int16 products per instruction (SXTB16 + SMLAD, about
//! 1.4–2 instructions per weight), where a float product would need a conversion and a
//! VMLA per weight. The result, s_i 2^−e Σ_j q_ij X_j, is the same integer sum on every
//! target, so the host and the target agree to the bit; it differs from the dequantized
//! f32 network by the activations' quantization, at most max_j |x_j| / 32 767 per
//! entry (about 3e-5 of the vector's largest value, a hundredth of the weights' own
//! quantization). An f64 network computes s_i · Σ_j q_ij x_j in f64. The vectors stay in f32: they are 1.3 % of the quadrotor's parameters, and the
//! biases set the operating point of every tanh (an 8-bit bias would move it by up to
//! 0.4 % of the bias range).
//!
//! The byte layout, tensor by tensor in parameter order: a matrix of `rows × cols` is
//! its `rows` f32 scales, then its `rows · cols` int8 values row-major, then zero
//! bytes up to a multiple of 4; a vector is its f32 values. Every part starts at a
//! multiple of 4 from the start of the storage ([`RowScaledI8::bytes_for`]).

use half::f16;

pub use super::element::{Element, Load};
use super::kernels::{
    dot_row, matvec, matvec_i8, matvec_t_acc, matvec_t_acc_i8, portable_matvec,
    portable_matvec_t_acc,
};
use super::shape::{NetworkShape, Tensor, TensorInfo};
use crate::scalar::Real;

/// One stored matrix (`ROWS × COLS`, row-major) and the two products the network needs.
pub trait MatrixView<S: Real>: Copy + Default + core::fmt::Debug {
    /// y = K x.
    fn matvec<const ROWS: usize, const COLS: usize>(self, x: &[S; COLS], y: &mut [S; ROWS]);
    /// y ← y + Kᵀ v.
    fn matvec_t_acc<const ROWS: usize, const COLS: usize>(self, v: &[S; ROWS], y: &mut [S; COLS]);
}

/// One stored vector.
pub trait VectorView<S: Real>: Copy + Default + core::fmt::Debug {
    /// The elements, converted to `S`, in order.
    fn values(self) -> impl Iterator<Item = S>;
    /// Σ_j v_j x_j over the common length (four terms per step, the order of the
    /// native kernels).
    fn dot(self, x: &[S]) -> S;
}

impl<S: Real> MatrixView<S> for &[S] {
    #[inline(always)]
    fn matvec<const ROWS: usize, const COLS: usize>(self, x: &[S; COLS], y: &mut [S; ROWS]) {
        matvec::<S, ROWS, COLS>(self, x, y);
    }
    #[inline(always)]
    fn matvec_t_acc<const ROWS: usize, const COLS: usize>(self, v: &[S; ROWS], y: &mut [S; COLS]) {
        matvec_t_acc::<S, ROWS, COLS>(self, v, y);
    }
}

impl<S: Real> MatrixView<S> for &[f16] {
    #[inline(always)]
    fn matvec<const ROWS: usize, const COLS: usize>(self, x: &[S; COLS], y: &mut [S; ROWS]) {
        super::kernels::matvec_f16::<S, ROWS, COLS>(self, x, y);
    }
    #[inline(always)]
    fn matvec_t_acc<const ROWS: usize, const COLS: usize>(self, v: &[S; ROWS], y: &mut [S; COLS]) {
        super::kernels::matvec_t_acc_f16::<S, ROWS, COLS>(self, v, y);
    }
}

impl<S: Real, E: Load<S>> VectorView<S> for &[E] {
    #[inline(always)]
    fn values(self) -> impl Iterator<Item = S> {
        self.iter().map(|e| e.load())
    }
    #[inline(always)]
    fn dot(self, x: &[S]) -> S {
        dot_row(self, x)
    }
}

/// The parameter storage of a whole network, handing out its tensors in order.
///
/// Implemented by `&[S]` (the native scalar), `&[f16]` and [`RowScaledI8`]. Every method is total: a storage too short for the requested
/// tensor gives `None`.
pub trait Encoding<S: Real>: Copy + core::fmt::Debug {
    /// The view of one matrix.
    type Matrix: MatrixView<S>;
    /// The view of one vector.
    type Vector: VectorView<S>;

    /// The storage's length in its own units for `shape` (elements for a slice,
    /// bytes for [`RowScaledI8`]), `None` if it overflows.
    fn expected_len(shape: &NetworkShape) -> Option<usize>;
    /// The storage's length in the units of [`expected_len`](Self::expected_len).
    fn len(&self) -> usize;
    /// Whether the storage is empty.
    fn is_empty(&self) -> bool {
        self.len() == 0
    }
    /// Takes a `rows × cols` matrix from the front.
    fn take_matrix(&mut self, rows: usize, cols: usize) -> Option<Self::Matrix>;
    /// Takes a vector of `len` elements from the front.
    fn take_vector(&mut self, len: usize) -> Option<Self::Vector>;
    /// The parameter index of the first non-finite stored value, if any (for a
    /// [`RowScaledI8`] scale: the index of its row's first element). `shape` is the
    /// network's, already checked against [`len`](Self::len).
    fn first_non_finite(&self, shape: &NetworkShape) -> Option<usize>;
}

impl<'a, S: Real, E: Load<S>> Encoding<S> for &'a [E]
where
    &'a [E]: MatrixView<S>,
{
    type Matrix = &'a [E];
    type Vector = &'a [E];

    fn expected_len(shape: &NetworkShape) -> Option<usize> {
        shape.param_count()
    }
    fn len(&self) -> usize {
        <[E]>::len(self)
    }
    fn take_matrix(&mut self, rows: usize, cols: usize) -> Option<&'a [E]> {
        self.take_vector(rows.checked_mul(cols)?)
    }
    fn take_vector(&mut self, len: usize) -> Option<&'a [E]> {
        let (head, rest) = self.split_at_checked(len)?;
        *self = rest;
        Some(head)
    }
    fn first_non_finite(&self, _shape: &NetworkShape) -> Option<usize> {
        self.iter().position(|e| !e.is_finite_element())
    }
}

/// One int8 matrix with its row scales (K_ij = s_i q_ij; see [`RowScaledI8`]).
#[derive(Clone, Copy, Debug, Default)]
pub struct RowScaledMatrix<'a> {
    /// s_i, one per row.
    pub scales: &'a [f32],
    /// q_ij, row-major.
    pub values: &'a [i8],
}

impl<S: Real> MatrixView<S> for RowScaledMatrix<'_> {
    #[inline(always)]
    fn matvec<const ROWS: usize, const COLS: usize>(self, x: &[S; COLS], y: &mut [S; ROWS]) {
        // f32: int16 activations, exact integer sums (kernels::matvec_i8).
        if let (Some(xf), Some(yf)) = (S::as_f32_slice(x), S::as_f32_slice_mut(y)) {
            if let (Ok(xf), Ok(yf)) = (
                <&[f32; COLS]>::try_from(xf),
                <&mut [f32; ROWS]>::try_from(yf),
            ) {
                matvec_i8(self.scales, self.values, xf, yf);
                return;
            }
        }
        // y_i = s_i · Σ_j q_ij x_j.
        portable_matvec::<S, i8, ROWS, COLS>(self.values, x, y);
        for (yi, &s) in y.iter_mut().zip(self.scales) {
            *yi *= S::from_f64(f64::from(s));
        }
    }
    #[inline(always)]
    fn matvec_t_acc<const ROWS: usize, const COLS: usize>(self, v: &[S; ROWS], y: &mut [S; COLS]) {
        if let (Some(vf), Some(yf)) = (S::as_f32_slice(v), S::as_f32_slice_mut(y)) {
            if let (Ok(vf), Ok(yf)) = (
                <&[f32; ROWS]>::try_from(vf),
                <&mut [f32; COLS]>::try_from(yf),
            ) {
                matvec_t_acc_i8(self.scales, self.values, vf, yf);
                return;
            }
        }
        // y_j += Σ_i q_ij (s_i v_i).
        let mut scaled = [S::ZERO; ROWS];
        for ((si, &vi), &s) in scaled.iter_mut().zip(v).zip(self.scales) {
            *si = S::from_f64(f64::from(s)) * vi;
        }
        portable_matvec_t_acc::<S, i8, ROWS, COLS>(self.values, &scaled, y);
    }
}

/// Row-scaled int8 storage: the bytes of a blob's `I8RowScaled` payload, read in place
/// (layout: [`ElementType::I8RowScaled`](crate::blob::ElementType::I8RowScaled)).
///
/// Built with [`RowScaledI8::new`], which needs the bytes 4-byte aligned (the scales and
/// vectors are read as `f32`).
#[derive(Clone, Copy, Debug, Default)]
pub struct RowScaledI8<'a> {
    bytes: &'a [u8],
}

/// Rounds up to a multiple of 4.
const fn pad4(n: usize) -> Option<usize> {
    match n.checked_add(3) {
        Some(m) => Some(m / 4 * 4),
        None => None,
    }
}

impl<'a> RowScaledI8<'a> {
    /// Wraps payload bytes; `None` if they do not start at a 4-byte aligned address.
    pub fn new(bytes: &'a [u8]) -> Option<Self> {
        (bytes.as_ptr() as usize)
            .is_multiple_of(4)
            .then_some(Self { bytes })
    }

    /// The bytes.
    pub fn as_bytes(&self) -> &'a [u8] {
        self.bytes
    }

    /// The bytes one tensor takes.
    pub fn tensor_bytes(info: &TensorInfo) -> Option<usize> {
        if is_matrix(info) {
            info.rows.checked_mul(4)?.checked_add(pad4(info.len())?)
        } else {
            info.len().checked_mul(4)
        }
    }

    /// The bytes of the whole storage for `shape` (`None` for an invalid shape or on
    /// overflow).
    pub fn bytes_for(shape: &NetworkShape) -> Option<usize> {
        shape
            .tensors()
            .ok()?
            .try_fold(0usize, |acc, t| acc.checked_add(Self::tensor_bytes(&t)?))
    }

    fn take(&mut self, len: usize) -> Option<&'a [u8]> {
        let (head, rest) = self.bytes.split_at_checked(len)?;
        self.bytes = rest;
        Some(head)
    }

    /// Takes `len` f32 values from the front.
    fn take_f32(&mut self, len: usize) -> Option<&'a [f32]> {
        bytemuck::try_cast_slice(self.take(len.checked_mul(4)?)?).ok()
    }

    /// Dequantizes the whole storage for `shape` into `out` (`shape.param_count()`
    /// values in parameter order): K_ij = s_i q_ij, rounded once to f32. `None` if the
    /// storage or `out` does not fit the shape.
    pub fn dequantize(&self, shape: &NetworkShape, out: &mut [f32]) -> Option<()> {
        let mut storage = *self;
        if out.len() != shape.param_count()? {
            return None;
        }
        for info in shape.tensors().ok()? {
            let dst = out.get_mut(info.range())?;
            if is_matrix(&info) {
                let m = storage.take_matrix_view(info.rows, info.cols)?;
                for ((row, q), &s) in dst
                    .chunks_exact_mut(info.cols)
                    .zip(m.values.chunks_exact(info.cols))
                    .zip(m.scales)
                {
                    for (d, &qi) in row.iter_mut().zip(q) {
                        *d = s * f32::from(qi);
                    }
                }
            } else {
                dst.copy_from_slice(storage.take_f32(info.len())?);
            }
        }
        storage.bytes.is_empty().then_some(())
    }

    fn take_matrix_view(&mut self, rows: usize, cols: usize) -> Option<RowScaledMatrix<'a>> {
        let scales = self.take_f32(rows)?;
        let len = rows.checked_mul(cols)?;
        let block = self.take(pad4(len)?)?;
        let values = bytemuck::try_cast_slice(block.get(..len)?).ok()?;
        Some(RowScaledMatrix { scales, values })
    }
}

/// Whether a tensor is stored as a matrix (the `K`s and `A`).
pub fn is_matrix(info: &TensorInfo) -> bool {
    matches!(info.name, Tensor::K(_) | Tensor::A)
}

impl<'a, S: Real> Encoding<S> for RowScaledI8<'a>
where
    f32: Load<S>,
{
    type Matrix = RowScaledMatrix<'a>;
    type Vector = &'a [f32];

    fn expected_len(shape: &NetworkShape) -> Option<usize> {
        Self::bytes_for(shape)
    }
    fn len(&self) -> usize {
        self.bytes.len()
    }
    fn take_matrix(&mut self, rows: usize, cols: usize) -> Option<RowScaledMatrix<'a>> {
        self.take_matrix_view(rows, cols)
    }
    fn take_vector(&mut self, len: usize) -> Option<&'a [f32]> {
        self.take_f32(len)
    }
    fn first_non_finite(&self, shape: &NetworkShape) -> Option<usize> {
        let mut storage = *self;
        for info in shape.tensors().ok()? {
            if is_matrix(&info) {
                let m = storage.take_matrix_view(info.rows, info.cols)?;
                if let Some(row) = m.scales.iter().position(|s| !s.is_finite()) {
                    return Some(info.offset + row * info.cols);
                }
            } else {
                let v = storage.take_f32(info.len())?;
                if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                    return Some(info.offset + i);
                }
            }
        }
        None
    }
}

#[cfg(test)]
mod tests {
    use super::super::element::widen_f16;
    use super::*;

    /// The field-moving conversion gives `half`'s bits for every one of the 65 536
    /// binary16 values (normal ones by the fast path, the rest by `half`).
    #[test]
    fn widen_f16_is_exact_for_every_value() {
        for bits in 0..=u16::MAX {
            let h = f16::from_bits(bits);
            assert_eq!(
                widen_f16(h).to_bits(),
                h.to_f32().to_bits(),
                "binary16 {bits:#06x}"
            );
        }
    }
}

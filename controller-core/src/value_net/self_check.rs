//! The kernel self-check [`check_f32_kernels`]: the f32 kernels this target dispatches
//! to (the ARM assembly on the firmware) and the portable kernels, against a plain-loop
//! reference, bit for bit.

use core::fmt;

use half::f16;

use super::kernels::{
    activation_scale, dequantize, i8_activation_limit, matvec, matvec_f16, matvec_i8, matvec_t_acc,
    matvec_t_acc_f16, max_magnitude, portable_matvec, portable_matvec_t_acc, rowwise_matvec,
    rowwise_matvec_t_acc,
};

/// A disagreement found by [`check_f32_kernels`].
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct KernelMismatch {
    /// `"matvec"` (y = K x) or `"matvec_t_acc"` (y += Kᵀ v), the kernels this target
    /// dispatches to, or `"portable_matvec"` / `"portable_matvec_t_acc"`.
    pub kernel: &'static str,
    /// Rows of the matrix of the failing case.
    pub rows: usize,
    /// Columns of the matrix of the failing case.
    pub cols: usize,
    /// Index of the first output that differs.
    pub index: usize,
}

impl fmt::Display for KernelMismatch {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "value network kernel self-check: {} {}x{} differs from the plain-loop reference at output {}",
            self.kernel, self.rows, self.cols, self.index
        )
    }
}

/// Checks the f32 matrix kernels that [`ValueNetwork`](crate::ValueNetwork) uses on this target, and the
/// portable Rust kernels, against a plain-loop reference, bit for bit.
///
/// The reference is the definition written as two nested loops (y_i = Σ_j K_ij x_j with
/// the columns summed in order; y_j += Σ_i K_ij v_i with the rows summed in order): the
/// summation order that both the portable kernels (blocks of rows, chunked columns) and
/// the assembly keep, so every correct kernel gives its bits exactly. On ARM hard-float
/// targets (the firmware) the dispatched kernels are the inline assembly (VLDM +
/// VMLA.F32), elsewhere the portable code; either way the portable kernels are checked
/// too, so this can fail on the host as well. It runs on deterministic pseudo-random
/// data for 18 matrix shapes that cover every path of the assembly and of the portable
/// kernels (column counts 1 … 128 exercising the 24-column loop, the 12-, 8-, 4- and
/// 1-column steps and the 16-column strips, and row counts with and without leftover
/// rows) and reports the first difference.
///
/// Meant for the firmware's power-on self-test: it allocates nothing, uses about 5 KiB
/// of stack and runs once; it took about 0.27 M instructions on a Cortex-M4 before the
/// reference side was added, which roughly doubles the portable share of that.
pub fn check_f32_kernels() -> Result<(), KernelMismatch> {
    check_kernel_case::<8, 1>()?;
    check_kernel_case::<9, 2>()?;
    check_kernel_case::<16, 3>()?;
    check_kernel_case::<8, 4>()?;
    check_kernel_case::<10, 5>()?;
    check_kernel_case::<15, 7>()?;
    check_kernel_case::<8, 8>()?;
    check_kernel_case::<17, 11>()?;
    check_kernel_case::<8, 12>()?;
    check_kernel_case::<24, 13>()?;
    check_kernel_case::<13, 20>()?;
    check_kernel_case::<16, 24>()?;
    check_kernel_case::<9, 25>()?;
    check_kernel_case::<8, 31>()?;
    check_kernel_case::<11, 36>()?;
    check_kernel_case::<8, 44>()?;
    check_kernel_case::<16, 47>()?;
    check_kernel_case::<8, 128>()?;
    Ok(())
}

/// Checks the binary16-weight kernels that [`ValueNetwork`](crate::ValueNetwork) uses
/// for f32 on this target (`matvec_f16` / `matvec_t_acc_f16`: on ARM hard-float the
/// VCVTB/VCVTT assembly for even column counts and word-aligned matrices, else the
/// portable kernels with the `half` conversion), and the portable f16 kernels, against
/// the plain-loop reference on the weights widened to f32, bit for bit (f16 → f32 is
/// exact, so every correct kernel gives the reference's bits).
///
/// 19 cases cover the fused assembly's 24-column loop and its 12-, 8-, 4- and
/// 2-column steps, leftover rows, odd column counts (on ARM: blocks widened to f32 on
/// the stack, up to 96 columns: 9 × 17 is past the old bound of 16), and matrices that
/// start 2 bytes off a word (on ARM the row-by-row fallback). The row-by-row kernels
/// are checked on every target. Each shape is a copy of every kernel in flash (a
/// 10 × 81 case cost the PIL image 20 KiB), so the cases are few and small; the
/// bicycles' real shapes are checked end to end by their PIL reports (target and host
/// equal to the last bit). Like [`check_f32_kernels`]: no allocation, a
/// few KiB of stack, meant for a power-on self-test.
pub fn check_f16_kernels() -> Result<(), KernelMismatch> {
    check_f16_case::<8, 2, 0>()?;
    check_f16_case::<8, 4, 0>()?;
    check_f16_case::<9, 6, 0>()?;
    check_f16_case::<8, 8, 0>()?;
    check_f16_case::<16, 10, 0>()?;
    check_f16_case::<8, 12, 0>()?;
    check_f16_case::<13, 14, 0>()?;
    check_f16_case::<8, 24, 0>()?;
    check_f16_case::<11, 26, 0>()?;
    check_f16_case::<8, 36, 0>()?;
    check_f16_case::<8, 46, 0>()?;
    check_f16_case::<8, 128, 0>()?;
    check_f16_case::<10, 13, 0>()?;
    check_f16_case::<17, 7, 0>()?;
    check_f16_case::<8, 13, 0>()?;
    check_f16_case::<16, 15, 0>()?;
    check_f16_case::<9, 17, 0>()?;
    check_f16_case::<8, 12, 1>()?;
    check_f16_case::<8, 13, 1>()?;
    Ok(())
}

/// One f16 case; the matrix starts `OFFSET` halves after a word-aligned start.
fn check_f16_case<const ROWS: usize, const COLS: usize, const OFFSET: usize>(
) -> Result<(), KernelMismatch> {
    // A case larger than the storage does not compile (it cannot pass unchecked).
    const {
        assert!(
            OFFSET + ROWS * COLS <= CHECK_MAX,
            "self-check case larger than CHECK_MAX"
        )
    };
    let mismatch = |kernel, index| KernelMismatch {
        kernel,
        rows: ROWS,
        cols: COLS,
        index,
    };
    // u32 storage: word-aligned, viewed as halves.
    let mut words = [0u32; CHECK_MAX / 2 + 1];
    let halves: &mut [f16] = bytemuck::cast_slice_mut(&mut words);
    // Never `None` (the assertion above); an error rather than a silent pass if it were.
    let Some(k16) = halves.get_mut(OFFSET..OFFSET + ROWS * COLS) else {
        return Err(mismatch("storage (f16)", 0));
    };
    let mut wide = [0.0f32; CHECK_MAX];
    let Some(k) = wide.get_mut(..ROWS * COLS) else {
        return Err(mismatch("storage (f16)", 0));
    };
    fill_check_values(k, (ROWS * 1000 + COLS) as u32 ^ 0x16);
    for (h, w) in k16.iter_mut().zip(k.iter_mut()) {
        *h = f16::from_f32(*w);
        *w = h.to_f32();
    }
    let k: &[f32] = k;
    let k16: &[f16] = k16;

    let mut x = [0.0f32; COLS];
    fill_check_values(&mut x, 1 + COLS as u32);
    let mut reference = [0.0f32; ROWS];
    reference_matvec(k, COLS, &x, &mut reference);
    let mut fast = [f32::NAN; ROWS];
    let mut portable = [f32::NAN; ROWS];
    let mut rowwise = [f32::NAN; ROWS];
    matvec_f16::<f32, ROWS, COLS>(k16, &x, &mut fast);
    portable_matvec::<f32, f16, ROWS, COLS>(k16, &x, &mut portable);
    rowwise_matvec::<f32, f16>(k16, COLS, &x, &mut rowwise);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec_f16", i));
    }
    if let Some(i) = first_difference(&portable, &reference) {
        return Err(mismatch("portable_matvec (f16)", i));
    }
    if let Some(i) = first_difference(&rowwise, &reference) {
        return Err(mismatch("rowwise_matvec (f16)", i));
    }

    let mut v = [0.0f32; ROWS];
    fill_check_values(&mut v, 2 + ROWS as u32);
    let mut reference = [0.0f32; COLS];
    fill_check_values(&mut reference, 3 + COLS as u32);
    let mut fast = reference;
    let mut portable = reference;
    let mut rowwise = reference;
    reference_matvec_t_acc(k, COLS, &v, &mut reference);
    matvec_t_acc_f16::<f32, ROWS, COLS>(k16, &v, &mut fast);
    portable_matvec_t_acc::<f32, f16, ROWS, COLS>(k16, &v, &mut portable);
    rowwise_matvec_t_acc::<f32, f16>(k16, COLS, &v, &mut rowwise);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec_t_acc_f16", i));
    }
    if let Some(i) = first_difference(&portable, &reference) {
        return Err(mismatch("portable_matvec_t_acc (f16)", i));
    }
    if let Some(i) = first_difference(&rowwise, &reference) {
        return Err(mismatch("rowwise_matvec_t_acc (f16)", i));
    }
    Ok(())
}

/// Checks the int8 kernels that [`ValueNetwork`](crate::ValueNetwork) uses for f32 with
/// [`RowScaledI8`](crate::value_net::RowScaledI8) storage on this target (on ARM
/// hard-float the SXTB16 + SMLAD / SMLAxy assembly, elsewhere the portable loops)
/// against a plain-loop reference, bit for bit: the reference quantizes the
/// activations with the same power of two (X_j = round(x_j · 2^e)), sums q_ij X_j
/// row by row (or column by column) in i64 and applies the row scale and 2^−e the same
/// way, so a kernel that sign-extends, pairs or accumulates any weight wrongly
/// differs at that output.
///
/// 14 cases cover the assembly's 8-column loop and its 4-column step, the columns
/// and rows it leaves to Rust (COLS mod 4, ROWS mod 4), rows that are not
/// word-aligned (odd column counts), weights from −127 to 127 and activations of both
/// signs. Like [`check_f32_kernels`]: no allocation, a few KiB of stack, meant for a
/// power-on self-test.
pub fn check_i8_kernels() -> Result<(), KernelMismatch> {
    check_i8_case::<4, 4>()?;
    check_i8_case::<4, 8>()?;
    check_i8_case::<5, 12>()?;
    check_i8_case::<8, 13>()?;
    check_i8_case::<6, 5>()?;
    check_i8_case::<9, 16>()?;
    check_i8_case::<12, 7>()?;
    check_i8_case::<7, 21>()?;
    check_i8_case::<16, 24>()?;
    check_i8_case::<10, 13>()?;
    check_i8_case::<3, 9>()?;
    check_i8_case::<8, 81>()?;
    check_i8_case::<13, 6>()?;
    check_i8_case::<8, 128>()?;
    Ok(())
}

/// One int8 case (see [`check_i8_kernels`]).
fn check_i8_case<const ROWS: usize, const COLS: usize>() -> Result<(), KernelMismatch> {
    const {
        assert!(
            ROWS * COLS <= CHECK_MAX,
            "self-check case larger than CHECK_MAX"
        )
    };
    let mismatch = |kernel, index| KernelMismatch {
        kernel,
        rows: ROWS,
        cols: COLS,
        index,
    };
    let mut storage = [0i8; CHECK_MAX];
    let Some(q) = storage.get_mut(..ROWS * COLS) else {
        return Err(mismatch("storage (int8)", 0));
    };
    let mut state = (ROWS * 1000 + COLS) as u32 ^ 0x18;
    for (i, w) in q.iter_mut().enumerate() {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        // The extremes ±127 and 0 explicitly, the rest spread over −127 … 127.
        *w = match i % 11 {
            0 => 127,
            1 => -127,
            2 => 0,
            _ => (((state >> 16) % 255) as i32 - 127) as i8,
        };
    }
    let q: &[i8] = q;
    let mut scales = [0.0f32; ROWS];
    fill_check_values(&mut scales, 5 + ROWS as u32);

    let mut x = [0.0f32; COLS];
    fill_check_values(&mut x, 1 + COLS as u32);
    let mut reference = [0.0f32; ROWS];
    let Some(max_x) = max_magnitude(&x, None) else {
        return Err(mismatch("reference (int8)", 0));
    };
    let Some((mult, inv)) = activation_scale(max_x, i8_activation_limit(COLS)) else {
        return Err(mismatch("reference (int8)", 0));
    };
    for (i, yi) in reference.iter_mut().enumerate() {
        let mut acc = 0i64;
        for (j, &xj) in x.iter().enumerate() {
            acc +=
                i64::from(q.get(i * COLS + j).copied().unwrap_or(0)) * reference_quantize(xj, mult);
        }
        *yi = dequantize(acc as i32, scales.get(i).copied().unwrap_or(0.0) * inv);
    }
    let mut fast = [f32::NAN; ROWS];
    matvec_i8::<ROWS, COLS>(&scales, q, &x, &mut fast);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec_i8", i));
    }

    let mut v = [0.0f32; ROWS];
    fill_check_values(&mut v, 2 + ROWS as u32);
    let mut reference = [0.0f32; COLS];
    fill_check_values(&mut reference, 3 + COLS as u32);
    let mut fast = reference;
    let Some(max_u) = max_magnitude(&v, Some(&scales)) else {
        return Err(mismatch("reference (int8)", 0));
    };
    let Some((mult, inv)) = activation_scale(max_u, i8_activation_limit(ROWS)) else {
        return Err(mismatch("reference (int8)", 0));
    };
    for (j, yj) in reference.iter_mut().enumerate() {
        let mut acc = 0i64;
        for (i, (&vi, &s)) in v.iter().zip(&scales).enumerate() {
            acc += i64::from(q.get(i * COLS + j).copied().unwrap_or(0))
                * reference_quantize(s * vi, mult);
        }
        *yj += dequantize(acc as i32, inv);
    }
    super::kernels::matvec_t_acc_i8::<ROWS, COLS>(&scales, q, &v, &mut fast);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec_t_acc_i8", i));
    }
    Ok(())
}

/// round(v · mult), ties to even, as the definition (not the kernels' code): the
/// product in f64 (exact: mult is a power of two) rounded by `rint` (to nearest, ties to
/// even).
fn reference_quantize(v: f32, mult: f32) -> i64 {
    libm::rint(f64::from(v) * f64::from(mult)) as i64
}

/// Largest ROWS·COLS of the self-check cases (OFFSET + ROWS·COLS for f16), asserted at
/// compile time for each case.
const CHECK_MAX: usize = 1024;

/// Deterministic test values in ±[2⁻³, 2³), varied in sign and magnitude.
fn fill_check_values(out: &mut [f32], seed: u32) {
    let mut state = seed.wrapping_mul(2_654_435_761).wrapping_add(12_345);
    for (i, v) in out.iter_mut().enumerate() {
        state = state.wrapping_mul(1_664_525).wrapping_add(1_013_904_223);
        let unit = (state >> 8) as f32 / 16_777_216.0 - 0.5; // [−½, ½)
        let scale = [0.25f32, 0.5, 1.0, 2.0, 4.0, 8.0, 16.0];
        *v = unit * scale.get(i % scale.len()).copied().unwrap_or(1.0);
    }
}

fn first_difference(a: &[f32], b: &[f32]) -> Option<usize> {
    a.iter()
        .zip(b)
        .position(|(x, y)| x.to_bits() != y.to_bits())
}

fn check_kernel_case<const ROWS: usize, const COLS: usize>() -> Result<(), KernelMismatch> {
    // A case larger than the storage does not compile (it cannot pass unchecked).
    const {
        assert!(
            ROWS * COLS <= CHECK_MAX,
            "self-check case larger than CHECK_MAX"
        )
    };
    let mismatch = |kernel, index| KernelMismatch {
        kernel,
        rows: ROWS,
        cols: COLS,
        index,
    };
    let mut storage = [0.0f32; CHECK_MAX];
    // Never `None` (the assertion above); an error rather than a silent pass if it were.
    let Some(k) = storage.get_mut(..ROWS * COLS) else {
        return Err(mismatch("storage", 0));
    };
    fill_check_values(k, (ROWS * 1000 + COLS) as u32);
    let k: &[f32] = k;

    let mut x = [0.0f32; COLS];
    fill_check_values(&mut x, 1 + COLS as u32);
    let mut reference = [0.0f32; ROWS];
    reference_matvec(k, COLS, &x, &mut reference);
    // NaN first, so that an output the kernel forgot to write is a difference.
    let mut fast = [f32::NAN; ROWS];
    let mut portable = [f32::NAN; ROWS];
    matvec::<f32, ROWS, COLS>(k, &x, &mut fast);
    portable_matvec::<f32, f32, ROWS, COLS>(k, &x, &mut portable);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec", i));
    }
    if let Some(i) = first_difference(&portable, &reference) {
        return Err(mismatch("portable_matvec", i));
    }

    let mut v = [0.0f32; ROWS];
    fill_check_values(&mut v, 2 + ROWS as u32);
    let mut reference = [0.0f32; COLS];
    fill_check_values(&mut reference, 3 + COLS as u32);
    let mut fast = reference;
    let mut portable = reference;
    reference_matvec_t_acc(k, COLS, &v, &mut reference);
    matvec_t_acc::<f32, ROWS, COLS>(k, &v, &mut fast);
    portable_matvec_t_acc::<f32, f32, ROWS, COLS>(k, &v, &mut portable);
    if let Some(i) = first_difference(&fast, &reference) {
        return Err(mismatch("matvec_t_acc", i));
    }
    if let Some(i) = first_difference(&portable, &reference) {
        return Err(mismatch("portable_matvec_t_acc", i));
    }
    Ok(())
}

/// y = K x by the definition, for the self-check: row by row, the columns summed in
/// order from 0 (`cols` ≥ 1).
#[inline(never)]
fn reference_matvec(k: &[f32], cols: usize, x: &[f32], y: &mut [f32]) {
    if cols == 0 {
        return;
    }
    for (row, yi) in k.chunks_exact(cols).zip(y.iter_mut()) {
        let mut acc = 0.0f32;
        for (&w, &xj) in row.iter().zip(x) {
            acc += w * xj;
        }
        *yi = acc;
    }
}

/// y ← y + Kᵀ v by the definition, for the self-check: column by column, the rows
/// summed in order onto y_j (`cols` ≥ 1).
#[inline(never)]
fn reference_matvec_t_acc(k: &[f32], cols: usize, v: &[f32], y: &mut [f32]) {
    if cols == 0 {
        return;
    }
    for (j, yj) in y.iter_mut().enumerate() {
        let mut acc = *yj;
        for (row, &vi) in k.chunks_exact(cols).zip(v) {
            if let Some(&w) = row.get(j) {
                acc += w * vi;
            }
        }
        *yj = acc;
    }
}

//! The two matrix kernels of the value network, y = K x and y ← y + Kᵀ v, and their
//! dispatch: the ARM assembly (`kernels/arm.rs`, f32 on hard-float ARM) or the portable
//! Rust (`kernels/portable.rs`, every other case), with the same roundings in the same
//! order.
//!
//! These two products are where the time goes (≈ 10⁵ multiply-adds per gradient for
//! the quadrotor). Both take the matrix as a flat row-major slice (it may live in flash)
//! and load each weight exactly once. `matvec` and `matvec_t_acc` dispatch on the scalar
//! type: f32 on an ARM hard-float target goes to the assembly in `arm`, every
//! other case to the portable Rust kernels `portable_matvec` / `portable_matvec_t_acc`.
//! Both forms sum in the same order with the same roundings (the assembly uses VMLA,
//! which rounds the product and then the sum exactly like `a*b + c`), so on the target
//! the two are bit-identical, and so are the host and the target; `check_f32_kernels`
//! verifies both against a plain-loop reference (on the device and in the host tests).
//!
//! int8 weights (f32 network): `matvec_i8` / `matvec_t_acc_i8` quantize the vector to
//! int16 with one power of two and sum q_ij X_j exactly in i32 (the ARM assembly with
//! SXTB16 + SMLAD / SMLAxy in `arm`, the portable loops `i8_dot` / `i8_column_dot`
//! elsewhere; exact integers, so bit-identical); `check_i8_kernels` checks them.
//!
//! Portable kernels:
//! * `portable_matvec` (y = K x): four rows per pass with four independent dot-product
//!   accumulators, so each x value is loaded once per four weights.
//! * `portable_matvec_t_acc` (y += Kᵀ v): strips of 16 columns whose 16 sums stay in
//!   registers while the strip walks down all rows (see its doc for why not a row axpy).
//!
//! The inner loops run over `chunks_exact` of every stream and match the chunks as
//! fixed-size slice patterns, so LLVM sees constant offsets (immediate-offset loads, one
//! address update per stream per step). Plain `a*b + c` rather than `mul_add`: libm's
//! fma is a slow software routine.
//!
//! Addressing on ARMv7-M: VLDR only has an immediate offset of ±1020 bytes. With W = 128
//! (f32) a row is 512 bytes, so rows 0 and 1 of a block are reachable from one base but
//! rows 2 and 3 are not, and when LLVM knows the stride it materialises a separate
//! address for nearly every weight of rows 2 and 3. Passing rows 2–3 through
//! `core::hint::black_box` makes them a second base pointer (a few instructions per
//! block of four rows, not per weight). `black_box` only affects code generation, never
//! the result.
//!
//! What the portable kernels cost on a Cortex-M4 (QEMU instruction counts, one f32
//! quadrotor `gradient`; docs/perf/cortex-m4.md): with `-C target-cpu=cortex-m4` LLVM
//! emits VLDR + VMUL + VADD per multiply-add, 3.5 (`matvec`) and 3.2 (`matvec_t_acc`)
//! instructions per multiply-add over the 128 × 128 layers; for the generic
//! thumbv7em CPU it fuses VMUL + VADD into VMLA, 2.5 and 2.2. The assembly reaches
//! 1.13 and 1.14 with either setting.
//!
//! The matrix slice must hold ROWS·COLS elements; the callers guarantee exactly that
//! (the parameter slice is split by `ValueNetwork::new`). A shorter slice would leave
//! some outputs unwritten but can never panic (nor, on the assembly path, read out of
//! bounds: every block is taken with a checked `get`).

use half::f16;

use crate::scalar::Real;

#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
pub(crate) mod arm;
pub(crate) mod portable;

pub(crate) use portable::{
    dot_row, i8_column_dot, i8_dot, portable_matvec, portable_matvec_t_acc, rowwise_matvec,
    rowwise_matvec_t_acc,
};

/// y = K x with K: ROWS × COLS, row-major: the assembly for f32 on ARM hard-float
/// targets, [`portable_matvec`](portable::portable_matvec) otherwise (bit-identical results).
#[inline(always)]
pub(crate) fn matvec<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[S],
    x: &[S; COLS],
    y: &mut [S; ROWS],
) {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports(COLS) {
        if let (Some(k), Some(x), Some(y)) = (
            S::as_f32_slice(k),
            S::as_f32_slice(x),
            S::as_f32_slice_mut(y),
        ) {
            if let (Ok(x), Ok(y)) = (<&[f32; COLS]>::try_from(x), <&mut [f32; ROWS]>::try_from(y)) {
                arm::matvec(k, x, y);
                return;
            }
        }
    }
    portable_matvec(k, x, y);
}

/// y ← y + Kᵀ v with K: ROWS × COLS, row-major: the assembly for f32 on ARM hard-float
/// targets, [`portable_matvec_t_acc`](portable::portable_matvec_t_acc) otherwise (bit-identical results).
#[inline(always)]
pub(crate) fn matvec_t_acc<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[S],
    v: &[S; ROWS],
    y: &mut [S; COLS],
) {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports(COLS) {
        if let (Some(k), Some(v), Some(y)) = (
            S::as_f32_slice(k),
            S::as_f32_slice(v),
            S::as_f32_slice_mut(y),
        ) {
            if let (Ok(v), Ok(y)) = (<&[f32; ROWS]>::try_from(v), <&mut [f32; COLS]>::try_from(y)) {
                arm::matvec_t_acc(k, v, y);
                return;
            }
        }
    }
    portable_matvec_t_acc(k, v, y);
}

/// y = K x for a binary16 matrix: the kernel converts each weight to `S` as it loads it.
/// For f32 on ARM hard-float targets and a 4-byte aligned matrix, the assembly in
/// `arm`: for an even COLS (the 128 × 128 layers) VLDM of packed halves,
/// VCVTB/VCVTT.F32.F16 and VMLA.F32 fused; for an odd COLS ≤ 96 (the first layers:
/// 128 × 13 for the quadrotor, 128 × 81 for 20 bicycles) each block of 8 rows widened
/// to f32 on the stack, then the f32 kernel;
/// otherwise [`portable_matvec`](portable::portable_matvec) with `E = f16`
/// (the `half` crate's conversion). Both are exact conversions in the same summation
/// order, so the results are bit-identical (`check_f16_kernels`).
///
/// On ARM, a matrix of a shape the assembly handles that is *not* word-aligned (a blob
/// in memory at an odd halfword: never one embedded with `include_blob!`, whose
/// payload and matrices start on words) takes [`rowwise_matvec`](portable::rowwise_matvec),
/// one small copy for every shape, rather than an unrolled portable kernel per shape
/// that a deployed image would carry and never run.
#[inline(always)]
pub(crate) fn matvec_f16<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[f16],
    x: &[S; COLS],
    y: &mut [S; ROWS],
) {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports_f16_matrix(COLS) {
        if let (Some(xf), Some(yf)) = (S::as_f32_slice(x), S::as_f32_slice_mut(y)) {
            if !(k.as_ptr() as usize).is_multiple_of(4) {
                portable::rowwise_matvec(k, COLS, xf, yf);
                return;
            }
            if let (Ok(x), Ok(y)) = (
                <&[f32; COLS]>::try_from(xf),
                <&mut [f32; ROWS]>::try_from(yf),
            ) {
                arm::matvec_f16(k, x, y);
                return;
            }
        }
    }
    portable_matvec(k, x, y);
}

/// y ← y + Kᵀ v for a binary16 matrix (see [`matvec_f16`]).
#[inline(always)]
pub(crate) fn matvec_t_acc_f16<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[f16],
    v: &[S; ROWS],
    y: &mut [S; COLS],
) {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports_f16_matrix(COLS) {
        if let (Some(vf), Some(yf)) = (S::as_f32_slice(v), S::as_f32_slice_mut(y)) {
            if !(k.as_ptr() as usize).is_multiple_of(4) {
                portable::rowwise_matvec_t_acc(k, COLS, vf, yf);
                return;
            }
            if let (Ok(v), Ok(y)) = (
                <&[f32; ROWS]>::try_from(vf),
                <&mut [f32; COLS]>::try_from(yf),
            ) {
                arm::matvec_t_acc_f16(k, v, y);
                return;
            }
        }
    }
    portable_matvec_t_acc(k, v, y);
}

// ---------------------------------------------------------------------------------------
// int8 weights (one f32 scale per row), f32 network
// ---------------------------------------------------------------------------------------

/// A vector of int16 activations, 4-byte aligned: the ARM int8 kernels load them two at a
/// time. Its values are X_j = round(x_j · 2^e) for the power of two of [`activation_scale`].
#[repr(C, align(4))]
pub(crate) struct Quantized<const N: usize> {
    /// The X_j, in the order the kernel reads them (see [`quantize`]).
    pub(crate) values: [i16; N],
}

/// The largest |X_j| allowed for a sum over `terms` int8 × int16 products: 32 767 (the
/// int16 range) while 127 · 32 767 · terms < 2³¹ (up to 516 terms), smaller beyond, so
/// that the i32 sums of the kernels are exact.
pub(crate) const fn i8_activation_limit(terms: usize) -> i32 {
    let terms = if terms == 0 { 1 } else { terms };
    let bound = (i32::MAX as usize) / (127 * terms);
    if bound < 32_767 {
        bound as i32
    } else {
        32_767
    }
}

/// (2^e, 2^−e) for the largest power of two 2^e with `max_abs` · 2^e ≤ `limit`
/// (e clamped to −126 … 100, so both are normal f32; a vector below 2⁻¹⁰⁰ · limit
/// quantizes to zeros). `None` if `max_abs` is not finite (the caller then takes the
/// float path, which propagates the NaN or ∞).
#[inline(always)]
pub(crate) fn activation_scale(max_abs: f32, limit: i32) -> Option<(f32, f32)> {
    if !max_abs.is_finite() {
        return None;
    }
    let t = limit as f32 / max_abs;
    // floor(log2 t) from the exponent field (t ≥ 2⁻¹¹⁵ is normal; +∞ for max_abs = 0
    // has field 255 and is clamped).
    let e = ((t.to_bits() >> 23) & 0xff) as i32 - 127;
    let e = e.clamp(-126, 100);
    let pow2 = |k: i32| f32::from_bits(((k + 127) as u32) << 23);
    Some((pow2(e), pow2(-e)))
}

/// The largest |s_j v_j| (|v_j| without `scales`), `None` if one of them is not finite.
/// Compared as integers: for non-negative floats the bit patterns order like the
/// values, and every NaN or ∞ lies at or above 0x7f80_0000. Not generic, not inlined
/// (one copy in the image for every shape).
#[inline(never)]
pub(crate) fn max_magnitude(v: &[f32], scales: Option<&[f32]>) -> Option<f32> {
    // Four running maxima over groups of four (then the rest): no bounds check, and the
    // four compares of a group do not wait for each other.
    let mag = |x: f32| x.to_bits() & 0x7fff_ffff;
    let mut m = [0u32; 4];
    let mut vs = v.chunks_exact(4);
    match scales {
        None => {
            for x in &mut vs {
                for (mi, &xi) in m.iter_mut().zip(x) {
                    *mi = (*mi).max(mag(xi));
                }
            }
            for &x in vs.remainder() {
                m[0] = m[0].max(mag(x));
            }
        }
        Some(scales) => {
            let mut ss = scales.chunks_exact(4);
            for (x, s) in (&mut vs).zip(&mut ss) {
                for ((mi, &xi), &si) in m.iter_mut().zip(x).zip(s) {
                    *mi = (*mi).max(mag(si * xi));
                }
            }
            for (&x, &s) in vs.remainder().iter().zip(ss.remainder()) {
                m[0] = m[0].max(mag(s * x));
            }
        }
    }
    let m = m[0].max(m[1]).max(m[2].max(m[3]));
    (m < 0x7f80_0000).then(|| f32::from_bits(m))
}

/// round(a), ties to even, for |a| ≤ 2²²: a + 1.5·2²³ is rounded by the f32 addition
/// itself (to nearest, ties to even) to an integer that lies in its low mantissa bits,
/// so the bit pattern of the sum is 0x4B40_0000 + round(a) and its low 16 bits are
/// round(a) as an i16 (the callers guarantee |a| ≤ the activation limit ≤ 32 767).
/// On ARM: one VADD and one VMOV per element, and the store of the low halfword takes
/// no conversion (before stop 27, halves away from zero: a sign copy through a core
/// register, a VADD and a VCVT, about twice the instructions).
#[inline(always)]
fn round_to_i16(a: f32) -> i16 {
    const SHIFTER: f32 = 12_582_912.0; // 1.5 · 2²³
    (a + SHIFTER).to_bits() as u16 as i16
}

/// Stores the four quantized values of columns 4g … 4g+3 into `o`, pair-permuted
/// (4g, 4g+2, 4g+1, 4g+3) or in order.
#[inline(always)]
fn store_group(o: &mut [i16], x: [i16; 4], pair_permuted: bool) {
    if let [o0, o1, o2, o3] = o {
        *o0 = x[0];
        *o3 = x[3];
        if pair_permuted {
            (*o1, *o2) = (x[2], x[1]);
        } else {
            (*o1, *o2) = (x[1], x[2]);
        }
    }
}

/// X_j = round(s_j v_j · 2^e) (v_j · 2^e without `scales`), ties to even (|X_j| ≤ the
/// limit, so it fits), into `out`.
/// With `pair_permuted`, each group of four columns j = 4g … 4g+3 is stored in the
/// order 4g, 4g+2, 4g+1, 4g+3 (what the ARM `matvec` kernel multiplies with the
/// sign-extended byte pairs (q₀, q₂), (q₁, q₃) of one weight word); the last len mod 4
/// stay in place. Both orders hold the same values. `v`, `scales` and `out` have the
/// same length (the callers' arrays); if one were shorter, outputs past it would be left
/// as they are. The loops walk `chunks_exact` of every slice, so there is no bounds
/// check per element. Not generic, not inlined.
#[inline(never)]
pub(crate) fn quantize(
    v: &[f32],
    scales: Option<&[f32]>,
    mult: f32,
    pair_permuted: bool,
    out: &mut [i16],
) {
    let q = |x: f32| round_to_i16(x * mult);
    let mut outs = out.chunks_exact_mut(4);
    let mut vs = v.chunks_exact(4);
    match scales {
        None => {
            for (o, x) in (&mut outs).zip(&mut vs) {
                if let &[x0, x1, x2, x3] = x {
                    store_group(o, [q(x0), q(x1), q(x2), q(x3)], pair_permuted);
                }
            }
            for (o, &x) in outs.into_remainder().iter_mut().zip(vs.remainder()) {
                *o = q(x);
            }
        }
        Some(scales) => {
            let mut ss = scales.chunks_exact(4);
            for ((o, x), s) in (&mut outs).zip(&mut vs).zip(&mut ss) {
                if let (&[x0, x1, x2, x3], &[s0, s1, s2, s3]) = (x, s) {
                    let group = [q(s0 * x0), q(s1 * x1), q(s2 * x2), q(s3 * x3)];
                    store_group(o, group, pair_permuted);
                }
            }
            let rest = outs.into_remainder().iter_mut().zip(vs.remainder());
            for ((o, &x), &s) in rest.zip(ss.remainder()) {
                *o = q(s * x);
            }
        }
    }
}

/// s · 2^−e · acc: one output of an int8 product (the same expression on every path,
/// so the host and the target round alike).
#[inline(always)]
pub(crate) fn dequantize(acc: i32, scale: f32) -> f32 {
    acc as f32 * scale
}

/// y_i = s_i · Σ_j q_ij x_j for int8 `q` (ROWS × COLS, row-major) with row scales
/// `scales`, computed as s_i · 2^−e · Σ_j q_ij X_j with the int16 activations
/// X_j = round(x_j · 2^e) ([`activation_scale`], [`quantize`]): the sums are exact
/// integers, so the ARM assembly (for COLS its blocks support) and the portable loops
/// give the same bits. If x has a non-finite value, every y_i is NaN (the float
/// product would be non-finite in some outputs; the network's result is refused
/// either way).
#[inline(always)]
pub(crate) fn matvec_i8<const ROWS: usize, const COLS: usize>(
    scales: &[f32],
    q: &[i8],
    x: &[f32; COLS],
    y: &mut [f32; ROWS],
) {
    let Some((mult, inv)) =
        max_magnitude(x, None).and_then(|m| activation_scale(m, i8_activation_limit(COLS)))
    else {
        y.fill(f32::NAN);
        return;
    };
    let mut xq = Quantized::<COLS> { values: [0; COLS] };
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports_i8(COLS) {
        quantize(x, None, mult, true, &mut xq.values);
        arm::matvec_i8::<ROWS, COLS>(q, &xq, scales, inv, y);
        return;
    }
    quantize(x, None, mult, false, &mut xq.values);
    if COLS > 0 {
        for ((row, yi), &s) in q.chunks_exact(COLS).zip(y.iter_mut()).zip(scales) {
            *yi = dequantize(i8_dot(row, &xq.values), s * inv);
        }
    }
}

/// y_j ← y_j + Σ_i q_ij s_i v_i for int8 `q` with row scales `scales`, computed as
/// y_j + 2^−e · Σ_i q_ij U_i with U_i = round(s_i v_i · 2^e) (see [`matvec_i8`]; the
/// same exactness; a non-finite s_i v_i makes every y_j NaN).
#[inline(always)]
pub(crate) fn matvec_t_acc_i8<const ROWS: usize, const COLS: usize>(
    scales: &[f32],
    q: &[i8],
    v: &[f32; ROWS],
    y: &mut [f32; COLS],
) {
    let Some((mult, inv)) =
        max_magnitude(v, Some(scales)).and_then(|m| activation_scale(m, i8_activation_limit(ROWS)))
    else {
        y.fill(f32::NAN);
        return;
    };
    let mut uq = Quantized::<ROWS> { values: [0; ROWS] };
    quantize(v, Some(scales), mult, false, &mut uq.values);
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports_i8_t(ROWS, COLS) {
        arm::matvec_t_acc_i8::<ROWS, COLS>(q, &uq, inv, y);
        return;
    }
    for (j, yj) in y.iter_mut().enumerate() {
        *yj += dequantize(i8_column_dot(q, COLS, j, &uq.values), inv);
    }
}

#[cfg(test)]
mod tests {
    extern crate std;
    use super::*;
    use std::vec::Vec;

    /// Deterministic, irregular test values (no RNG needed for this).
    fn values(n: usize, seed: u32) -> Vec<f64> {
        (0..n)
            .map(|i| {
                let k = (i as u32).wrapping_mul(2_654_435_761).wrapping_add(seed) % 1000;
                f64::from(k) / 500.0 - 1.0
            })
            .collect()
    }

    fn check_kernels<const ROWS: usize, const COLS: usize>() {
        let k = values(ROWS * COLS, 1);
        let mut x = [0.0; COLS];
        x.copy_from_slice(&values(COLS, 2));
        let mut v = [0.0; ROWS];
        v.copy_from_slice(&values(ROWS, 3));

        let mut y = [f64::NAN; ROWS];
        matvec::<f64, ROWS, COLS>(&k, &x, &mut y);
        for i in 0..ROWS {
            let expected: f64 = (0..COLS).map(|j| k[i * COLS + j] * x[j]).sum();
            assert!(
                (y[i] - expected).abs() < 1e-12,
                "matvec {ROWS}x{COLS} row {i}"
            );
        }

        let start = values(COLS, 4);
        let mut yt = [0.0; COLS];
        yt.copy_from_slice(&start);
        matvec_t_acc::<f64, ROWS, COLS>(&k, &v, &mut yt);
        for j in 0..COLS {
            let expected: f64 = start[j] + (0..ROWS).map(|i| k[i * COLS + j] * v[i]).sum::<f64>();
            assert!(
                (yt[j] - expected).abs() < 1e-12,
                "matvec_t {ROWS}x{COLS} col {j}"
            );
        }
    }

    #[test]
    fn kernels_match_naive_products() {
        check_kernels::<1, 1>();
        check_kernels::<1, 7>();
        check_kernels::<3, 5>();
        check_kernels::<4, 4>();
        check_kernels::<5, 3>();
        check_kernels::<7, 9>();
        check_kernels::<8, 2>();
        check_kernels::<9, 13>();
        check_kernels::<12, 16>();
        check_kernels::<128, 13>();
        check_kernels::<10, 13>();
    }

    /// The int16 activations round to nearest with ties to even (the 1.5·2²³ shifter),
    /// in order and pair-permuted, with and without row scales; against the definition
    /// (`libm::rint` of the exact product).
    #[test]
    fn quantize_rounds_to_nearest_ties_to_even() {
        let x = [
            0.5f32, 1.5, 2.5, -2.5, -0.5, 3.25, -3.75, 32_766.5, -32_767.0,
        ];
        let expected = [0i16, 2, 2, -2, 0, 3, -4, 32_766, -32_767];
        for (&xi, &e) in x.iter().zip(&expected) {
            assert_eq!(
                libm::rint(f64::from(xi)) as i16,
                e,
                "the definition at {xi}"
            );
        }
        let mut out = [7i16; 9];
        quantize(&x, None, 1.0, false, &mut out);
        assert_eq!(out, expected);
        // Pair-permuted groups of four: (0, 2, 1, 3); the rest in place.
        quantize(&x, None, 1.0, true, &mut out);
        assert_eq!(out, [0, 2, 2, -2, 0, -4, 3, 32_766, -32_767]);
        // With scales s_j = 2 and mult = 0.25: (2 x_j) / 4 = x_j / 2.
        let scales = [2.0f32; 9];
        quantize(&x, Some(&scales), 0.25, false, &mut out);
        let halved: Vec<i16> = x
            .iter()
            .map(|&xi| libm::rint(f64::from(xi) / 2.0) as i16)
            .collect();
        assert_eq!(out.as_slice(), halved.as_slice());
    }

    #[test]
    fn kernels_with_empty_dimensions_do_not_panic() {
        let mut y = [1.0; 3];
        matvec::<f64, 3, 0>(&[], &[], &mut y);
        assert_eq!(y, [0.0; 3]);
        let mut y: [f64; 0] = [];
        matvec_t_acc::<f64, 3, 0>(&[], &[1.0; 3], &mut y);
        matvec::<f64, 0, 3>(&[], &[1.0; 3], &mut []);
        let mut y = [2.0; 3];
        matvec_t_acc::<f64, 0, 3>(&[], &[], &mut y);
        assert_eq!(y, [2.0; 3]);
        // A too-short matrix leaves rows unwritten but does not panic.
        let mut y = [5.0; 4];
        matvec::<f64, 4, 3>(&[1.0; 5], &[1.0; 3], &mut y);
        matvec_t_acc::<f64, 4, 3>(&[1.0; 5], &[1.0; 4], &mut [0.0; 3]);
    }
}

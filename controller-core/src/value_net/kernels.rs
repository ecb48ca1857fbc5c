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

pub(crate) use portable::{dot_row, portable_matvec, portable_matvec_t_acc};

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
/// VCVTB/VCVTT.F32.F16 and VMLA.F32 fused; for an odd COLS ≤ 16 (the 128 × 13 first
/// layer) each block of 8 rows widened to f32 on the stack, then the f32 kernel;
/// otherwise [`portable_matvec`](portable::portable_matvec) with `E = f16`
/// (the `half` crate's conversion). Both are exact conversions in the same summation
/// order, so the results are bit-identical (`check_f16_kernels`).
#[inline(always)]
pub(crate) fn matvec_f16<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[f16],
    x: &[S; COLS],
    y: &mut [S; ROWS],
) {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    if arm::supports_f16_matrix(COLS) && (k.as_ptr() as usize).is_multiple_of(4) {
        if let (Some(x), Some(y)) = (S::as_f32_slice(x), S::as_f32_slice_mut(y)) {
            if let (Ok(x), Ok(y)) = (<&[f32; COLS]>::try_from(x), <&mut [f32; ROWS]>::try_from(y)) {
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
    if arm::supports_f16_matrix(COLS) && (k.as_ptr() as usize).is_multiple_of(4) {
        if let (Some(v), Some(y)) = (S::as_f32_slice(v), S::as_f32_slice_mut(y)) {
            if let (Ok(v), Ok(y)) = (<&[f32; ROWS]>::try_from(v), <&mut [f32; COLS]>::try_from(y)) {
                arm::matvec_t_acc_f16(k, v, y);
                return;
            }
        }
    }
    portable_matvec_t_acc(k, v, y);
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

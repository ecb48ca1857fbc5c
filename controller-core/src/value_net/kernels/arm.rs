//! The f32 kernels for ARM hard-float targets (Cortex-M4F/M7/M33, Cortex-R, ARMv7-A):
//! inline assembly with multi-register loads (VLDM) and VMLA.F32.
//!
//! # Selection
//!
//! Compiled when `target_arch = "arm"` and `target_abi = "eabihf"`, i.e. for
//! `thumbv7em-none-eabihf` with or without `-C target-cpu=cortex-m4`, and for every
//! other hard-float ARM target. Stable Rust exposes no ARM FPU `target_feature`, but
//! the hard-float ABI implies a VFP unit with the 32 single-precision registers, VLDM,
//! VSTM, VPUSH and VMLA.F32 (all VFP versions have them; VFMA would need VFPv4). The
//! dispatchers [`matvec`](super::matvec) and [`matvec_t_acc`](super::matvec_t_acc) come
//! here for f32 (via [`Real::as_f32_slice`]); f64 and every other target use the
//! portable kernels.
//!
//! # Why VMLA and not VFMA
//!
//! Both are one instruction (and 3 cycles on a Cortex-M4). VMLA rounds the product and
//! then the sum, exactly like Rust's `a*b + c`, so these kernels give the same bits as
//! the portable ones, the host simulator the same bits as the target, and
//! [`check_f32_kernels`](crate::value_net::check_f32_kernels) can compare exactly. (Replacing
//! `vmla.f32` by `vfma.f32` in the two row rules of the macros below would give fused rounding instead, on
//! VFPv4 and later only.)
//!
//! # Shape of the code
//!
//! One `asm!` block handles one block of 8 rows: a loop of two steps of 12 columns per
//! iteration (per step one VLDM of 12 x or y values, one VLDM of 12 weights per row,
//! 96 VMLA), then at most one more 12-column step, one of 8, one of 4 and three of 1
//! column, chosen by `.if` on `const` operands (`Split`). Leftover rows (ROWS mod 8)
//! are done in Rust. Every instruction reaches the assembler on its own line (no
//! assembler `.macro`/`.rept`): the `macro_rules!` below (`matvec_step!`,
//! `matvec_t_step!`) only spell the repeated rows and columns out at compile time, into
//! the same text as written by hand (one instruction per line, in the same order):
//! LLVM sizes an inline-asm block by counting its lines, and an underestimate let the
//! constant-island pass put a literal pool out of reach (seen as "out of range
//! pc-relative fixup value" without `-C target-cpu`); `.if` sections that are not
//! assembled only make the estimate larger, which is safe.
//! The 8 rows have 8 row pointers that walk along the rows with write-back, so no
//! address arithmetic is spent inside the loop.
//!
//! * `matvec` (y = K x): the 8 dot products accumulate in s0–s7 (zeroed from a zero
//!   core register), x in s8–s19, weights in s20–s31; y is stored once per block.
//! * `matvec_t_acc` (y += Kᵀ v): a row-block axpy. The 8 v_i of the block sit in
//!   s12–s19; for each 12-column step y is loaded into s0–s11, the 8 rows' weights are
//!   multiplied into it, and it is stored back, so y costs one VLDM and one VSTM per
//!   96 multiply-adds. Per column the sums run over the rows in order, as in the
//!   portable column strips.
//!
//! Stable Rust cannot name FP registers as asm operands on this target (the `sreg`
//! class requires the `vfp2` feature, which includes double precision), so the blocks
//! cannot declare them clobbered: each saves d0–d15 (= s0–s31) with one VPUSH and
//! restores them with one VPOP (128 bytes of stack, 2 instructions per 8-row block).
//!
//! # Soundness
//!
//! The assembly reads exactly 8·COLS weights through the 8 row pointers of a block
//! slice whose length was checked to be 8·COLS, COLS values of x (an `&[f32; COLS]`;
//! COLS = 12·steps + 4·fours + ones, the const operands below), and reads/writes 8
//! values of y or v (`&[f32; 8]` / `&mut [f32; 8]`), or COLS values of y
//! (`&mut [f32; COLS]`). f32 slices are 4-byte aligned, as VLDM/VSTM require. Nothing
//! else is touched except the stack (VPUSH/VPOP, balanced) and the condition flags
//! (`subs`, declared by not using `preserves_flags`). All of this is fixed by the
//! const generics and the checked lengths, so no input from outside (weights, state)
//! can make the assembly misbehave; non-finite values only propagate as in Rust.

use core::mem::MaybeUninit;

use half::f16;

use super::super::element::widen_f16;
use super::portable::dot_row;

/// Rows per `asm!` block.
const BLOCK: usize = 8;
/// Columns per step of the inner loop.
const STEP: usize = 12;

/// How the assembly walks `cols` columns: `pairs` loop iterations of two 12-column
/// steps, then `odd` (0 or 1) more 12-column step, `eight` (0/1) 8-column step,
/// `four` (0/1) 4-column step and `ones` (0–3) single columns.
struct Split {
    pairs: usize,
    odd: usize,
    eight: usize,
    four: usize,
    ones: usize,
}

impl Split {
    const fn of(cols: usize) -> Split {
        let rem = cols % STEP;
        Split {
            pairs: cols / STEP / 2,
            odd: cols / STEP % 2,
            eight: rem / 8,
            four: rem % 8 / 4,
            ones: rem % 4,
        }
    }

    /// The number of columns the steps cover.
    const fn covered(&self) -> usize {
        2 * STEP * self.pairs + STEP * self.odd + 8 * self.eight + 4 * self.four + self.ones
    }
}

/// Whether the assembly handles `cols` columns: at least 1, a loop count that fits
/// the `movw` immediate, and steps that cover exactly `cols` columns (what the
/// SAFETY arguments rely on; true by construction, checked anyway, at compile time
/// since `cols` is a const generic).
pub(super) const fn supports(cols: usize) -> bool {
    let split = Split::of(cols);
    cols > 0 && split.pairs <= 0xffff && split.covered() == cols
}

/// y = K x (see the module doc).
#[inline(never)]
pub(super) fn matvec<const ROWS: usize, const COLS: usize>(
    k: &[f32],
    x: &[f32; COLS],
    y: &mut [f32; ROWS],
) {
    let full = ROWS / BLOCK;
    for b in 0..full {
        let r0 = b * BLOCK;
        let block = k.get(r0 * COLS..(r0 + BLOCK) * COLS);
        let yb = y
            .get_mut(r0..r0 + BLOCK)
            .and_then(|yb| <&mut [f32; BLOCK]>::try_from(yb).ok());
        if let (Some(block), Some(yb)) = (block, yb) {
            outlined_block_matvec(block, x, yb);
        }
    }
    for i in full * BLOCK..ROWS {
        if let (Some(row), Some(yi)) = (k.get(i * COLS..(i + 1) * COLS), y.get_mut(i)) {
            *yi = dot_row(row, x);
        }
    }
}

/// y ← y + Kᵀ v (see the module doc).
#[inline(never)]
pub(super) fn matvec_t_acc<const ROWS: usize, const COLS: usize>(
    k: &[f32],
    v: &[f32; ROWS],
    y: &mut [f32; COLS],
) {
    let full = ROWS / BLOCK;
    for b in 0..full {
        let r0 = b * BLOCK;
        let block = k.get(r0 * COLS..(r0 + BLOCK) * COLS);
        let vb = v
            .get(r0..r0 + BLOCK)
            .and_then(|vb| <&[f32; BLOCK]>::try_from(vb).ok());
        if let (Some(block), Some(vb)) = (block, vb) {
            outlined_block_matvec_t_acc(block, vb, y);
        }
    }
    for i in full * BLOCK..ROWS {
        if let (Some(row), Some(&vi)) = (k.get(i * COLS..(i + 1) * COLS), v.get(i)) {
            for (yj, &w) in y.iter_mut().zip(row) {
                *yj += w * vi;
            }
        }
    }
}

// ---------------------------------------------------------------------------------------
// The repeated blocks, generated
// ---------------------------------------------------------------------------------------
//
// One *step* of `cols` columns (12, 8, 4 or 1) loads `cols` values of x (or y) and, for
// each of the 8 rows, `cols` weights through the row's pointer, then issues `cols`
// VMLA per row. Each macro expands to one string literal, the step's instructions
// separated by "\n" without a leading or trailing one: `asm!` joins its template pieces
// with "\n", so the text the assembler and LLVM's size estimate see is exactly that of
// the hand-written blocks these replace (checked by comparing the inline-asm strings of
// the emitted LLVM IR before and after; the instruction counts of docs/perf/pil are
// unchanged).
//
// Registers: x (or v) values from s8 (s12 for v), weights from s20, accumulators s0–s7
// (matvec: one per row) or s0–s11 (matvec_t: one per column).

/// One step of `block_matvec` (y = K x): `matvec_step!(12 | 8 | 4 | 1)`.
///
/// Per row r (pointer `p<r>`): `vldmia {p<r>}!, {w…}` then, for column j,
/// `vmla.f32 s<r>, s<20+j>, s<8+j>`: the row's dot product accumulates in s<r>.
macro_rules! matvec_step {
    (@row $p:literal, $acc:literal, $w:literal, [$(($wj:literal, $xj:literal)),+]) => {
        concat!("\nvldmia {", $p, "}!, {{", $w, "}}", $("\nvmla.f32 s", $acc, ", s", $wj, ", s", $xj),+)
    };
    (@step $x:literal, $w:literal, $cols:tt) => {
        concat!(
            "vldmia {x}!, {{", $x, "}}",
            matvec_step!(@row "p0", 0, $w, $cols),
            matvec_step!(@row "p1", 1, $w, $cols),
            matvec_step!(@row "p2", 2, $w, $cols),
            matvec_step!(@row "p3", 3, $w, $cols),
            matvec_step!(@row "p4", 4, $w, $cols),
            matvec_step!(@row "p5", 5, $w, $cols),
            matvec_step!(@row "p6", 6, $w, $cols),
            matvec_step!(@row "p7", 7, $w, $cols),
        )
    };
    (12) => {
        matvec_step!(@step "s8-s19", "s20-s31", [
            (20, 8), (21, 9), (22, 10), (23, 11), (24, 12), (25, 13),
            (26, 14), (27, 15), (28, 16), (29, 17), (30, 18), (31, 19)
        ])
    };
    (8) => {
        matvec_step!(@step "s8-s15", "s20-s27", [
            (20, 8), (21, 9), (22, 10), (23, 11), (24, 12), (25, 13), (26, 14), (27, 15)
        ])
    };
    (4) => {
        matvec_step!(@step "s8-s11", "s20-s23", [(20, 8), (21, 9), (22, 10), (23, 11)])
    };
    (1) => {
        matvec_step!(@step "s8", "s20", [(20, 8)])
    };
}

/// One step of `block_matvec_t_acc` (y ← y + Kᵀ v): `matvec_t_step!(12 | 8 | 4 | 1)`.
///
/// `vldmia {y}, {y…}`, then per row r (pointer `p<r>`, v_r in s<12+r>):
/// `vldmia {p<r>}!, {w…}` and, for column j, `vmla.f32 s<j>, s<20+j>, s<12+r>`; then
/// `vstmia {y}!, {y…}`: column j's sum runs over the rows in order.
macro_rules! matvec_t_step {
    (@row $p:literal, $v:literal, $w:literal, [$(($yj:literal, $wj:literal)),+]) => {
        concat!("\nvldmia {", $p, "}!, {{", $w, "}}", $("\nvmla.f32 s", $yj, ", s", $wj, ", s", $v),+)
    };
    (@step $y:literal, $w:literal, $cols:tt) => {
        concat!(
            "vldmia {y}, {{", $y, "}}",
            matvec_t_step!(@row "p0", 12, $w, $cols),
            matvec_t_step!(@row "p1", 13, $w, $cols),
            matvec_t_step!(@row "p2", 14, $w, $cols),
            matvec_t_step!(@row "p3", 15, $w, $cols),
            matvec_t_step!(@row "p4", 16, $w, $cols),
            matvec_t_step!(@row "p5", 17, $w, $cols),
            matvec_t_step!(@row "p6", 18, $w, $cols),
            matvec_t_step!(@row "p7", 19, $w, $cols),
            "\nvstmia {y}!, {{", $y, "}}",
        )
    };
    (12) => {
        matvec_t_step!(@step "s0-s11", "s20-s31", [
            (0, 20), (1, 21), (2, 22), (3, 23), (4, 24), (5, 25),
            (6, 26), (7, 27), (8, 28), (9, 29), (10, 30), (11, 31)
        ])
    };
    (8) => {
        matvec_t_step!(@step "s0-s7", "s20-s27", [
            (0, 20), (1, 21), (2, 22), (3, 23), (4, 24), (5, 25), (6, 26), (7, 27)
        ])
    };
    (4) => {
        matvec_t_step!(@step "s0-s3", "s20-s23", [(0, 20), (1, 21), (2, 22), (3, 23)])
    };
    (1) => {
        matvec_t_step!(@step "s0", "s20", [(0, 20)])
    };
}

/// [`block_matvec`] as a function of its own: the block loop of [`matvec`] calls it
/// rather than LLVM unrolling the loop over the 16 blocks of a 128-row matrix into 16
/// copies of the ~1.2 KiB block (about 19 KiB per 128 × 128 kernel).
#[inline(never)]
fn outlined_block_matvec<const COLS: usize>(block: &[f32], x: &[f32; COLS], y: &mut [f32; BLOCK]) {
    block_matvec(block, x, y);
}

/// [`block_matvec_t_acc`] as a function of its own (see [`outlined_block_matvec`]).
#[inline(never)]
fn outlined_block_matvec_t_acc<const COLS: usize>(
    block: &[f32],
    v: &[f32; BLOCK],
    y: &mut [f32; COLS],
) {
    block_matvec_t_acc(block, v, y);
}

/// y = K x for one block of 8 rows (`block` = the 8 rows, 8·COLS weights).
#[inline(always)]
fn block_matvec<const COLS: usize>(block: &[f32], x: &[f32; COLS], y: &mut [f32; BLOCK]) {
    if block.len() != BLOCK * COLS || !supports(COLS) {
        return;
    }
    let p = block.as_ptr();
    // SAFETY: see the module doc. Row r of the block starts at p + r·COLS and the
    // assembly reads COLS = `Split::of(COLS).covered()` floats (see `supports`) from
    // each row pointer (all inside `block`, whose length was just checked), as many
    // from x (an `&[f32; COLS]`), and writes 8 floats to y. s0–s31 are saved and
    // restored; the flags are clobbered (no `preserves_flags`); the stack use
    // (VPUSH/VPOP) is balanced.
    unsafe {
        core::arch::asm!(
            "vpush {{d0-d15}}",
            "movs {n}, #0",
            "vmov s0, s1, {n}, {n}",
            "vmov s2, s3, {n}, {n}",
            "vmov s4, s5, {n}, {n}",
            "vmov s6, s7, {n}, {n}",
            ".if {pairs}",
            "movw {n}, #{pairs}",
            "2:",
            // Loop: two steps of 12 columns per iteration.
            matvec_step!(12),
            matvec_step!(12),
            "subs {n}, {n}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            // One more step of 12 columns.
            matvec_step!(12),
            ".endif",
            ".if {eight}",
            // 8 columns.
            matvec_step!(8),
            ".endif",
            ".if {four}",
            // 4 columns.
            matvec_step!(4),
            ".endif",
            ".if {ones} >= 1",
            // Single column 1 of up to 3.
            matvec_step!(1),
            ".endif",
            ".if {ones} >= 2",
            // Single column 2 of up to 3.
            matvec_step!(1),
            ".endif",
            ".if {ones} >= 3",
            // Single column 3 of up to 3.
            matvec_step!(1),
            ".endif",
            "vstmia {y}, {{s0-s7}}",
            "vpop {{d0-d15}}",
            p0 = inout(reg) p => _,
            p1 = inout(reg) p.wrapping_add(COLS) => _,
            p2 = inout(reg) p.wrapping_add(2 * COLS) => _,
            p3 = inout(reg) p.wrapping_add(3 * COLS) => _,
            p4 = inout(reg) p.wrapping_add(4 * COLS) => _,
            p5 = inout(reg) p.wrapping_add(5 * COLS) => _,
            p6 = inout(reg) p.wrapping_add(6 * COLS) => _,
            p7 = inout(reg) p.wrapping_add(7 * COLS) => _,
            x = inout(reg) x.as_ptr() => _,
            y = in(reg) y.as_mut_ptr(),
            n = out(reg) _,
            pairs = const Split::of(COLS).pairs,
            odd = const Split::of(COLS).odd,
            eight = const Split::of(COLS).eight,
            four = const Split::of(COLS).four,
            ones = const Split::of(COLS).ones,
        );
    }
}

/// y ← y + (8 rows of K)ᵀ v for one block of 8 rows (`block` = 8·COLS weights).
#[inline(always)]
fn block_matvec_t_acc<const COLS: usize>(block: &[f32], v: &[f32; BLOCK], y: &mut [f32; COLS]) {
    if block.len() != BLOCK * COLS || !supports(COLS) {
        return;
    }
    let p = block.as_ptr();
    // SAFETY: see the module doc. Row r of the block starts at p + r·COLS and the
    // assembly reads COLS floats from each row pointer (all inside `block`, whose
    // length was just checked), 8 floats from v, and reads and writes the COLS
    // floats of y, in steps of 12, 8, 4 and 1 as in `block_matvec`. s0–s31 are
    // saved and restored; the flags are clobbered; the stack use is balanced.
    unsafe {
        core::arch::asm!(
            "vpush {{d0-d15}}",
            "vldmia {vn}, {{s12-s19}}",
            ".if {pairs}",
            "movw {vn}, #{pairs}",
            "2:",
            // Loop: two steps of 12 columns per iteration.
            matvec_t_step!(12),
            matvec_t_step!(12),
            "subs {vn}, {vn}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            // One more step of 12 columns.
            matvec_t_step!(12),
            ".endif",
            ".if {eight}",
            // 8 columns.
            matvec_t_step!(8),
            ".endif",
            ".if {four}",
            // 4 columns.
            matvec_t_step!(4),
            ".endif",
            ".if {ones} >= 1",
            // Single column 1 of up to 3.
            matvec_t_step!(1),
            ".endif",
            ".if {ones} >= 2",
            // Single column 2 of up to 3.
            matvec_t_step!(1),
            ".endif",
            ".if {ones} >= 3",
            // Single column 3 of up to 3.
            matvec_t_step!(1),
            ".endif",
            "vpop {{d0-d15}}",
            p0 = inout(reg) p => _,
            p1 = inout(reg) p.wrapping_add(COLS) => _,
            p2 = inout(reg) p.wrapping_add(2 * COLS) => _,
            p3 = inout(reg) p.wrapping_add(3 * COLS) => _,
            p4 = inout(reg) p.wrapping_add(4 * COLS) => _,
            p5 = inout(reg) p.wrapping_add(5 * COLS) => _,
            p6 = inout(reg) p.wrapping_add(6 * COLS) => _,
            p7 = inout(reg) p.wrapping_add(7 * COLS) => _,
            vn = inout(reg) v.as_ptr() => _,
            y = inout(reg) y.as_mut_ptr() => _,
            pairs = const Split::of(COLS).pairs,
            odd = const Split::of(COLS).odd,
            eight = const Split::of(COLS).eight,
            four = const Split::of(COLS).four,
            ones = const Split::of(COLS).ones,
        );
    }
}

// ---------------------------------------------------------------------------------------
// binary16 weights, f32 arithmetic
// ---------------------------------------------------------------------------------------
//
// The same blocks of 8 rows with 8 walking row pointers, but each row's weights are
// binary16: one VLDM loads `c/2` words (2 weights each, column 2k in the bottom half
// of word k, 2k+1 in the top half: little-endian) into s20…, VCVTT.F32.F16 /
// VCVTB.F32.F16 widen them in place into s20…s(20+c−1) (backwards, so that no packed
// word is overwritten before it is read; f16 → f32 is exact), then the same VMLA.F32
// as the f32 blocks. Per weight: one VCVT, one VMLA and 1/c of a VLDM. Steps of 12, 8,
// 4 and 2 columns, so COLS must be even ([`supports_f16`]) and the matrix 4-byte
// aligned (checked before the assembly; with an even COLS every row then starts on a
// word). VCVT reads IEEE binary16 while FPSCR.AHP is clear (its reset value), and
// keeps subnormal weights while FPSCR.FZ is clear (also the reset value), as the
// f32 kernels need for subnormal f32 weights.

/// How the f16 assembly walks `cols` columns: `pairs` loop iterations of two 12-column
/// steps, then `odd` (0/1) 12-column step, `eight`, `four` and `two` (0/1 each) steps.
struct SplitF16 {
    pairs: usize,
    odd: usize,
    eight: usize,
    four: usize,
    two: usize,
}

impl SplitF16 {
    const fn of(cols: usize) -> SplitF16 {
        let rem = cols % STEP;
        SplitF16 {
            pairs: cols / STEP / 2,
            odd: cols / STEP % 2,
            eight: rem / 8,
            four: rem % 8 / 4,
            two: rem % 4 / 2,
        }
    }

    const fn covered(&self) -> usize {
        2 * STEP * self.pairs + STEP * self.odd + 8 * self.eight + 4 * self.four + 2 * self.two
    }
}

/// Whether the f16 assembly handles `cols` columns: even, at least 2, a loop count that
/// fits `movw`, and steps that cover exactly `cols` columns.
pub(super) const fn supports_f16(cols: usize) -> bool {
    let split = SplitF16::of(cols);
    cols > 0 && cols.is_multiple_of(2) && split.pairs <= 0xffff && split.covered() == cols
}

/// The packed registers of one row's step of `c` binary16 weights.
macro_rules! f16_words {
    (12) => {
        "s20-s25"
    };
    (8) => {
        "s20-s23"
    };
    (4) => {
        "s20-s21"
    };
    (2) => {
        "s20"
    };
}

/// Widens the `c` packed binary16 weights in s20… to f32 in s20…s(20+c−1), from the
/// last word down (word k → s(20+2k), s(20+2k+1); VCVTT before VCVTB for word 0,
/// which is converted in place).
macro_rules! f16_expand {
    (12) => {
        concat!(
            "\nvcvtt.f32.f16 s31, s25\nvcvtb.f32.f16 s30, s25",
            f16_expand!(10)
        )
    };
    (10) => {
        concat!(
            "\nvcvtt.f32.f16 s29, s24\nvcvtb.f32.f16 s28, s24",
            f16_expand!(8)
        )
    };
    (8) => {
        concat!(
            "\nvcvtt.f32.f16 s27, s23\nvcvtb.f32.f16 s26, s23",
            f16_expand!(6)
        )
    };
    (6) => {
        concat!(
            "\nvcvtt.f32.f16 s25, s22\nvcvtb.f32.f16 s24, s22",
            f16_expand!(4)
        )
    };
    (4) => {
        concat!(
            "\nvcvtt.f32.f16 s23, s21\nvcvtb.f32.f16 s22, s21",
            f16_expand!(2)
        )
    };
    (2) => {
        "\nvcvtt.f32.f16 s21, s20\nvcvtb.f32.f16 s20, s20"
    };
}

/// One step of `block_matvec_f16`: as `matvec_step!`, the weights widened after the
/// load. `matvec_f16_step!(12 | 8 | 4 | 2)`.
macro_rules! matvec_f16_step {
    (@row $p:literal, $acc:literal, $c:tt, [$(($wj:literal, $xj:literal)),+]) => {
        concat!(
            "\nvldmia {", $p, "}!, {{", f16_words!($c), "}}",
            f16_expand!($c),
            $("\nvmla.f32 s", $acc, ", s", $wj, ", s", $xj),+
        )
    };
    (@step $x:literal, $c:tt, $cols:tt) => {
        concat!(
            "vldmia {x}!, {{", $x, "}}",
            matvec_f16_step!(@row "p0", 0, $c, $cols),
            matvec_f16_step!(@row "p1", 1, $c, $cols),
            matvec_f16_step!(@row "p2", 2, $c, $cols),
            matvec_f16_step!(@row "p3", 3, $c, $cols),
            matvec_f16_step!(@row "p4", 4, $c, $cols),
            matvec_f16_step!(@row "p5", 5, $c, $cols),
            matvec_f16_step!(@row "p6", 6, $c, $cols),
            matvec_f16_step!(@row "p7", 7, $c, $cols),
        )
    };
    (12) => {
        matvec_f16_step!(@step "s8-s19", 12, [
            (20, 8), (21, 9), (22, 10), (23, 11), (24, 12), (25, 13),
            (26, 14), (27, 15), (28, 16), (29, 17), (30, 18), (31, 19)
        ])
    };
    (8) => {
        matvec_f16_step!(@step "s8-s15", 8, [
            (20, 8), (21, 9), (22, 10), (23, 11), (24, 12), (25, 13), (26, 14), (27, 15)
        ])
    };
    (4) => {
        matvec_f16_step!(@step "s8-s11", 4, [(20, 8), (21, 9), (22, 10), (23, 11)])
    };
    (2) => {
        matvec_f16_step!(@step "s8-s9", 2, [(20, 8), (21, 9)])
    };
}

/// One step of `block_matvec_t_acc_f16`: as `matvec_t_step!`, the weights widened
/// after the load. `matvec_t_f16_step!(12 | 8 | 4 | 2)`.
macro_rules! matvec_t_f16_step {
    (@row $p:literal, $v:literal, $c:tt, [$(($yj:literal, $wj:literal)),+]) => {
        concat!(
            "\nvldmia {", $p, "}!, {{", f16_words!($c), "}}",
            f16_expand!($c),
            $("\nvmla.f32 s", $yj, ", s", $wj, ", s", $v),+
        )
    };
    (@step $y:literal, $c:tt, $cols:tt) => {
        concat!(
            "vldmia {y}, {{", $y, "}}",
            matvec_t_f16_step!(@row "p0", 12, $c, $cols),
            matvec_t_f16_step!(@row "p1", 13, $c, $cols),
            matvec_t_f16_step!(@row "p2", 14, $c, $cols),
            matvec_t_f16_step!(@row "p3", 15, $c, $cols),
            matvec_t_f16_step!(@row "p4", 16, $c, $cols),
            matvec_t_f16_step!(@row "p5", 17, $c, $cols),
            matvec_t_f16_step!(@row "p6", 18, $c, $cols),
            matvec_t_f16_step!(@row "p7", 19, $c, $cols),
            "\nvstmia {y}!, {{", $y, "}}",
        )
    };
    (12) => {
        matvec_t_f16_step!(@step "s0-s11", 12, [
            (0, 20), (1, 21), (2, 22), (3, 23), (4, 24), (5, 25),
            (6, 26), (7, 27), (8, 28), (9, 29), (10, 30), (11, 31)
        ])
    };
    (8) => {
        matvec_t_f16_step!(@step "s0-s7", 8, [
            (0, 20), (1, 21), (2, 22), (3, 23), (4, 24), (5, 25), (6, 26), (7, 27)
        ])
    };
    (4) => {
        matvec_t_f16_step!(@step "s0-s3", 4, [(0, 20), (1, 21), (2, 22), (3, 23)])
    };
    (2) => {
        matvec_t_f16_step!(@step "s0-s1", 2, [(0, 20), (1, 21)])
    };
}

/// y = K x for binary16 K (see the f16 section above). `k` must be 4-byte aligned
/// (the dispatcher checks it) and COLS [`supports_f16_matrix`]. Inlined into the
/// caller (a loop of calls to the non-inlined blocks: no frame of its own on the stack).
#[inline(always)]
pub(super) fn matvec_f16<const ROWS: usize, const COLS: usize>(
    k: &[f16],
    x: &[f32; COLS],
    y: &mut [f32; ROWS],
) {
    let full = ROWS / BLOCK;
    for b in 0..full {
        let r0 = b * BLOCK;
        let block = k.get(r0 * COLS..(r0 + BLOCK) * COLS);
        let yb = y
            .get_mut(r0..r0 + BLOCK)
            .and_then(|yb| <&mut [f32; BLOCK]>::try_from(yb).ok());
        if let (Some(block), Some(yb)) = (block, yb) {
            if supports_f16(COLS) {
                block_matvec_f16(block, x, yb);
            } else {
                widened_block_matvec(block, x, yb);
            }
        }
    }
    for i in full * BLOCK..ROWS {
        if let (Some(row), Some(yi)) = (k.get(i * COLS..(i + 1) * COLS), y.get_mut(i)) {
            *yi = dot_row(row, x);
        }
    }
}

/// y ← y + Kᵀ v for binary16 K (see [`matvec_f16`]).
#[inline(always)]
pub(super) fn matvec_t_acc_f16<const ROWS: usize, const COLS: usize>(
    k: &[f16],
    v: &[f32; ROWS],
    y: &mut [f32; COLS],
) {
    let full = ROWS / BLOCK;
    for b in 0..full {
        let r0 = b * BLOCK;
        let block = k.get(r0 * COLS..(r0 + BLOCK) * COLS);
        let vb = v
            .get(r0..r0 + BLOCK)
            .and_then(|vb| <&[f32; BLOCK]>::try_from(vb).ok());
        if let (Some(block), Some(vb)) = (block, vb) {
            if supports_f16(COLS) {
                block_matvec_t_acc_f16(block, vb, y);
            } else {
                widened_block_matvec_t_acc(block, vb, y);
            }
        }
    }
    for i in full * BLOCK..ROWS {
        if let (Some(row), Some(&vi)) = (k.get(i * COLS..(i + 1) * COLS), v.get(i)) {
            for (yj, &w) in y.iter_mut().zip(row) {
                *yj += widen_f16(w) * vi;
            }
        }
    }
}

/// Whether the f16 block at `p` may be read with VLDM (word-aligned).
#[inline(always)]
fn word_aligned(p: *const f16) -> bool {
    (p as usize).is_multiple_of(4)
}

/// y = K x for one block of 8 binary16 rows. Not inlined: the block is about 2 KiB of
/// code, and LLVM would unroll the 16 blocks of a 128-row matrix (one call costs a few
/// instructions against the block's ~2 000).
#[inline(never)]
fn block_matvec_f16<const COLS: usize>(block: &[f16], x: &[f32; COLS], y: &mut [f32; BLOCK]) {
    if block.len() != BLOCK * COLS || !supports_f16(COLS) || !word_aligned(block.as_ptr()) {
        return;
    }
    let p = block.as_ptr();
    // SAFETY: as `block_matvec`. Row r starts at p + r·COLS (word-aligned: p is, and
    // COLS is even); the assembly reads COLS = `SplitF16::of(COLS).covered()` halves
    // (COLS/2 words) from each row pointer, all inside `block` (length checked), COLS
    // floats from x and writes 8 floats to y. s0–s31 are saved and restored, the flags
    // clobbered, the stack use balanced.
    unsafe {
        core::arch::asm!(
            "vpush {{d0-d15}}",
            "movs {n}, #0",
            "vmov s0, s1, {n}, {n}",
            "vmov s2, s3, {n}, {n}",
            "vmov s4, s5, {n}, {n}",
            "vmov s6, s7, {n}, {n}",
            ".if {pairs}",
            "movw {n}, #{pairs}",
            "2:",
            // Loop: two steps of 12 columns per iteration.
            matvec_f16_step!(12),
            matvec_f16_step!(12),
            "subs {n}, {n}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            matvec_f16_step!(12),
            ".endif",
            ".if {eight}",
            matvec_f16_step!(8),
            ".endif",
            ".if {four}",
            matvec_f16_step!(4),
            ".endif",
            ".if {two}",
            matvec_f16_step!(2),
            ".endif",
            "vstmia {y}, {{s0-s7}}",
            "vpop {{d0-d15}}",
            p0 = inout(reg) p => _,
            p1 = inout(reg) p.wrapping_add(COLS) => _,
            p2 = inout(reg) p.wrapping_add(2 * COLS) => _,
            p3 = inout(reg) p.wrapping_add(3 * COLS) => _,
            p4 = inout(reg) p.wrapping_add(4 * COLS) => _,
            p5 = inout(reg) p.wrapping_add(5 * COLS) => _,
            p6 = inout(reg) p.wrapping_add(6 * COLS) => _,
            p7 = inout(reg) p.wrapping_add(7 * COLS) => _,
            x = inout(reg) x.as_ptr() => _,
            y = in(reg) y.as_mut_ptr(),
            n = out(reg) _,
            pairs = const SplitF16::of(COLS).pairs,
            odd = const SplitF16::of(COLS).odd,
            eight = const SplitF16::of(COLS).eight,
            four = const SplitF16::of(COLS).four,
            two = const SplitF16::of(COLS).two,
        );
    }
}

/// y ← y + (8 binary16 rows of K)ᵀ v for one block (not inlined, as `block_matvec_f16`).
#[inline(never)]
fn block_matvec_t_acc_f16<const COLS: usize>(block: &[f16], v: &[f32; BLOCK], y: &mut [f32; COLS]) {
    if block.len() != BLOCK * COLS || !supports_f16(COLS) || !word_aligned(block.as_ptr()) {
        return;
    }
    let p = block.as_ptr();
    // SAFETY: as `block_matvec_t_acc` and `block_matvec_f16`: COLS/2 words from each of
    // the 8 word-aligned row pointers inside `block`, 8 floats from v, the COLS floats
    // of y read and written. s0–s31 saved and restored, flags clobbered, stack balanced.
    unsafe {
        core::arch::asm!(
            "vpush {{d0-d15}}",
            "vldmia {vn}, {{s12-s19}}",
            ".if {pairs}",
            "movw {vn}, #{pairs}",
            "2:",
            matvec_t_f16_step!(12),
            matvec_t_f16_step!(12),
            "subs {vn}, {vn}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            matvec_t_f16_step!(12),
            ".endif",
            ".if {eight}",
            matvec_t_f16_step!(8),
            ".endif",
            ".if {four}",
            matvec_t_f16_step!(4),
            ".endif",
            ".if {two}",
            matvec_t_f16_step!(2),
            ".endif",
            "vpop {{d0-d15}}",
            p0 = inout(reg) p => _,
            p1 = inout(reg) p.wrapping_add(COLS) => _,
            p2 = inout(reg) p.wrapping_add(2 * COLS) => _,
            p3 = inout(reg) p.wrapping_add(3 * COLS) => _,
            p4 = inout(reg) p.wrapping_add(4 * COLS) => _,
            p5 = inout(reg) p.wrapping_add(5 * COLS) => _,
            p6 = inout(reg) p.wrapping_add(6 * COLS) => _,
            p7 = inout(reg) p.wrapping_add(7 * COLS) => _,
            vn = inout(reg) v.as_ptr() => _,
            y = inout(reg) y.as_mut_ptr() => _,
            pairs = const SplitF16::of(COLS).pairs,
            odd = const SplitF16::of(COLS).odd,
            eight = const SplitF16::of(COLS).eight,
            four = const SplitF16::of(COLS).four,
            two = const SplitF16::of(COLS).two,
        );
    }
}

/// Columns up to which a block of 8 binary16 rows with an odd (or otherwise unfused)
/// column count is widened into a stack buffer (8·COLS f32, at most 3 KiB) and
/// multiplied by the f32 block kernels. 96 covers the first layers of the bicycle
/// presets (4N + 1 inputs: 21 columns for 5 bicycles, 81 for 20; buffers of 672 and
/// 2 592 bytes): the portable f16 kernel they took before converts every weight in
/// software, about 15 instructions a weight against 2.3 widened, and its unrolled
/// copies were 11 KiB of the 20-bicycle image's flash.
const WIDEN_MAX_COLS: usize = 96;

/// Whether the f16 assembly handles a matrix with `cols` columns (4-byte aligned):
/// fused (even `cols`, [`supports_f16`]) or, for odd `cols` up to [`WIDEN_MAX_COLS`]
/// such as the first layers (128 × 13 for the quadrotor, 128 × 81 for 20 bicycles),
/// block by block widened to f32 (8·cols halves from a word-aligned block start, then
/// `block_matvec` / `block_matvec_t_acc`).
pub(super) const fn supports_f16_matrix(cols: usize) -> bool {
    supports_f16(cols) || (cols <= WIDEN_MAX_COLS && supports(cols) && supports_f16(BLOCK * cols))
}

/// One block of 8 binary16 rows widened into a stack buffer, then y = K x by the f32
/// block kernel (same products and sums as the portable kernel: bit-identical).
#[inline(never)]
fn widened_block_matvec<const COLS: usize>(block: &[f16], x: &[f32; COLS], y: &mut [f32; BLOCK]) {
    // Exactly 8·COLS floats (the stack high-water mark counts), not zeroed first
    // (`widen_block` writes every one of them).
    let mut buf = [[MaybeUninit::<f32>::uninit(); COLS]; BLOCK];
    if let Some(wide) = widen_block::<COLS>(block, buf.as_flattened_mut()) {
        block_matvec(wide, x, y);
    }
}

/// As [`widened_block_matvec`], for y ← y + Kᵀ v.
#[inline(never)]
fn widened_block_matvec_t_acc<const COLS: usize>(
    block: &[f16],
    v: &[f32; BLOCK],
    y: &mut [f32; COLS],
) {
    let mut buf = [[MaybeUninit::<f32>::uninit(); COLS]; BLOCK];
    if let Some(wide) = widen_block::<COLS>(block, buf.as_flattened_mut()) {
        block_matvec_t_acc(wide, v, y);
    }
}

/// Widens the 8·COLS halves of `src` (word-aligned) into `dst` (as long) with VLDM,
/// VCVTT/VCVTB.F32.F16 and VSTM, 12 at a time, and returns `dst`, now initialised;
/// `None` (nothing written) if the lengths, the alignment or COLS do not fit.
#[inline(always)]
fn widen_block<'d, const COLS: usize>(
    src: &[f16],
    dst: &'d mut [MaybeUninit<f32>],
) -> Option<&'d [f32]> {
    if src.len() != BLOCK * COLS
        || dst.len() != BLOCK * COLS
        || !supports_f16(BLOCK * COLS)
        || !word_aligned(src.as_ptr())
    {
        return None;
    }
    // SAFETY: reads the 8·COLS halves of `src` (8·COLS/2 words, word-aligned, length
    // checked) and writes as many f32 to `dst` (length checked, f32-aligned), in steps
    // of 12, 8, 4 and 2 (`SplitF16::of(8·COLS)` covers exactly 8·COLS: `supports_f16`).
    // s20–s31 are saved and restored, the flags clobbered, the stack use balanced.
    unsafe {
        core::arch::asm!(
            "vpush {{d10-d15}}",
            ".if {pairs}",
            "movw {n}, #{pairs}",
            "2:",
            "vldmia {src}!, {{s20-s25}}",
            f16_expand!(12),
            "\nvstmia {dst}!, {{s20-s31}}",
            "vldmia {src}!, {{s20-s25}}",
            f16_expand!(12),
            "\nvstmia {dst}!, {{s20-s31}}",
            "subs {n}, {n}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            "vldmia {src}!, {{s20-s25}}",
            f16_expand!(12),
            "\nvstmia {dst}!, {{s20-s31}}",
            ".endif",
            ".if {eight}",
            "vldmia {src}!, {{s20-s23}}",
            f16_expand!(8),
            "\nvstmia {dst}!, {{s20-s27}}",
            ".endif",
            ".if {four}",
            "vldmia {src}!, {{s20-s21}}",
            f16_expand!(4),
            "\nvstmia {dst}!, {{s20-s23}}",
            ".endif",
            ".if {two}",
            "vldmia {src}!, {{s20}}",
            f16_expand!(2),
            "\nvstmia {dst}!, {{s20-s21}}",
            ".endif",
            "vpop {{d10-d15}}",
            src = inout(reg) src.as_ptr() => _,
            dst = inout(reg) dst.as_mut_ptr() => _,
            n = out(reg) _,
            pairs = const SplitF16::of(BLOCK * COLS).pairs,
            odd = const SplitF16::of(BLOCK * COLS).odd,
            eight = const SplitF16::of(BLOCK * COLS).eight,
            four = const SplitF16::of(BLOCK * COLS).four,
            two = const SplitF16::of(BLOCK * COLS).two,
        );
    }
    // SAFETY: the assembly above wrote all `dst.len()` floats; MaybeUninit<f32> has
    // f32's layout.
    Some(unsafe { core::slice::from_raw_parts(dst.as_ptr().cast::<f32>(), dst.len()) })
}

// ---------------------------------------------------------------------------------------
// int8 weights, int16 activations, exact i32 sums (DSP extension)
// ---------------------------------------------------------------------------------------
//
// The network's int8 products (`super::matvec_i8`, `super::matvec_t_acc_i8`) multiply
// the int8 weights q_ij with int16 activations X_j (x quantized with one power-of-two
// scale per vector) and sum in i32, exactly; the row scale and the power of two are
// applied once per output in Rust. FPv4-SP has no vector arithmetic, so a float
// product would cost at least one VCVT and one VMLA per weight plus the byte
// extraction (about 3.5 instructions); the ARMv7E-M DSP instructions do two products
// in one: per word of four weights (one LDR, any alignment: LDR may be unaligned on
// ARMv7-M, the rows of a 13- or 81-column matrix are not word-aligned) two SXTB16
// sign-extend bytes 0 and 2, and 1 and 3 (after a rotation by 8), into halfword pairs,
// and two SMLAD (`matvec`) or four SMLAxy (`matvec_t`) multiply and accumulate them.
//
// * `matvec` (acc_i = Σ_j q_ij X_j): blocks of 4 rows; per group of 4 columns one LDRD
//   of the 4 activations (stored pair-permuted, (X₀, X₂), (X₁, X₃): see
//   `super::quantize`), then per row LDR, 2 SXTB16, 2 SMLAD: 21 instructions per 16
//   weights. Rows 1–3 are immediate offsets from row 0's pointer, which walks with
//   write-back.
// * `matvec_t` (acc_j = Σ_i q_ij U_i): strips of 4 columns down all the rows, the 4
//   sums in registers; per 4 rows two LDR of the activation pairs (U_i, U_i+1), then
//   per row LDR, 2 SXTB16 and 4 SMLAxy (bottom or top half of the pair), one ADDW to
//   the next 4 rows: 31 per 16 weights.
//
// The last COLS mod 4 columns, ROWS mod 4 rows (`matvec`; `matvec_t`: rows beyond the
// last 4) are summed in Rust, in i32 as well. The sums are bounded by
// `i8_activation_limit` (|X| · 127 · terms < 2³¹), so the order does not matter and
// the portable loops give the same integers.

/// Rows per int8 `matvec` block, and per `matvec_t` loop step.
const I8_ROWS: usize = 4;

/// Whether the int8 `matvec` assembly handles `cols` columns: at least one group of 4,
/// row offsets 3·cols within LDR's 12-bit immediate, a loop count that fits `movw`.
pub(super) const fn supports_i8(cols: usize) -> bool {
    cols >= 4 && 3 * cols <= 4095 && cols / 4 / 2 <= 0xffff
}

/// Whether the int8 `matvec_t` assembly handles a `rows × cols` matrix: at least 16
/// rows (a smaller matrix, such as the 10 × D `A`, is not worth a copy of the strip
/// kernel in flash) and 4 columns, the 4-row step 4·cols within ADDW's 12-bit
/// immediate.
pub(super) const fn supports_i8_t(rows: usize, cols: usize) -> bool {
    rows >= 16 && cols >= 4 && 4 * cols <= 4095 && rows / 4 / 2 <= 0xffff
}

/// One group of 4 columns of `block_i8_dots`: the activations, then rows 1, 2, 3 (by
/// offset) and 0 (walking).
macro_rules! i8_matvec_step {
    (@row $load:literal, $acc:literal) => {
        concat!(
            "\n", $load,
            "\nsxtb16 {t}, {w}",
            "\nsxtb16 {w}, {w}, ror #8",
            "\nsmlad {", $acc, "}, {t}, {xa}, {", $acc, "}",
            "\nsmlad {", $acc, "}, {w}, {xb}, {", $acc, "}"
        )
    };
    () => {
        concat!(
            "ldrd {xa}, {xb}, [{x}], #8",
            i8_matvec_step!(@row "ldr {w}, [{p}, #{c1}]", "a1"),
            i8_matvec_step!(@row "ldr {w}, [{p}, #{c2}]", "a2"),
            i8_matvec_step!(@row "ldr {w}, [{p}, #{c3}]", "a3"),
            i8_matvec_step!(@row "ldr {w}, [{p}], #4", "a0"),
        )
    };
}

/// One step of 4 rows of `strip_i8_dots_t`: per pair of rows the activation pair,
/// then each row's word with its activation in the bottom (`b`) or top (`t`) half.
macro_rules! i8_matvec_t_step {
    (@row $load:literal, $half:literal) => {
        concat!(
            "\n", $load,
            "\nsxtb16 {t}, {w}",
            "\nsxtb16 {w}, {w}, ror #8",
            "\nsmlab", $half, " {a0}, {t}, {u}, {a0}",
            "\nsmlat", $half, " {a2}, {t}, {u}, {a2}",
            "\nsmlab", $half, " {a1}, {w}, {u}, {a1}",
            "\nsmlat", $half, " {a3}, {w}, {u}, {a3}"
        )
    };
    () => {
        concat!(
            "ldr {u}, [{up}], #4",
            i8_matvec_t_step!(@row "ldr {w}, [{p}]", "b"),
            i8_matvec_t_step!(@row "ldr {w}, [{p}, #{c1}]", "t"),
            "\nldr {u}, [{up}], #4",
            i8_matvec_t_step!(@row "ldr {w}, [{p}, #{c2}]", "b"),
            i8_matvec_t_step!(@row "ldr {w}, [{p}, #{c3}]", "t"),
            "\naddw {p}, {p}, #{c4}",
        )
    };
}

/// Σ_j q_j X_j over one row whose first `body` activations are stored pair-permuted
/// (see `super::quantize`: a group holds X₀, X₂, X₁, X₃), the rest in place, in i32
/// (the columns and rows the assembly leaves). Not generic and not inlined: it is
/// off the hot path and would otherwise be copied into every shape's kernel.
#[inline(never)]
fn permuted_dot(row: &[i8], x: &[i16], body: usize) -> i32 {
    let (Some((rb, rt)), Some((xb, xt))) = (row.split_at_checked(body), x.split_at_checked(body))
    else {
        return 0;
    };
    let mut acc = super::i8_dot(rt, xt);
    for (q, x) in rb.chunks_exact(4).zip(xb.chunks_exact(4)) {
        if let ([q0, q1, q2, q3], [x0, x2, x1, x3]) = (q, x) {
            for (&q, &x) in [(q0, x0), (q1, x1), (q2, x2), (q3, x3)] {
                acc = acc.wrapping_add(i32::from(q).wrapping_mul(i32::from(x)));
            }
        }
    }
    acc
}

/// y_i = s_i · 2^−e · Σ_j q_ij X_j (`x` pair-permuted, COLS [`supports_i8`]).
#[inline(never)]
pub(super) fn matvec_i8<const ROWS: usize, const COLS: usize>(
    q: &[i8],
    x: &super::Quantized<COLS>,
    scales: &[f32],
    inv: f32,
    y: &mut [f32; ROWS],
) {
    let body = COLS / 4 * 4;
    let full = ROWS / I8_ROWS;
    let blocks = q.chunks_exact(I8_ROWS * COLS).take(full);
    for ((block, yb), sb) in blocks
        .zip(y.chunks_exact_mut(I8_ROWS))
        .zip(scales.chunks_exact(I8_ROWS))
    {
        let acc = block_i8_dots::<COLS>(block, x);
        for (((&a, yi), &s), row) in acc
            .iter()
            .zip(yb.iter_mut())
            .zip(sb)
            .zip(block.chunks_exact(COLS))
        {
            // The last COLS mod 4 columns (none for a constant multiple of 4).
            let tail = if body == COLS {
                0
            } else {
                row.get(body..)
                    .zip(x.values.get(body..))
                    .map_or(0, |(r, x)| super::i8_dot(r, x))
            };
            *yi = super::dequantize(a.wrapping_add(tail), s * inv);
        }
    }
    for i in full * I8_ROWS..ROWS {
        if let (Some(row), Some(yi), Some(&s)) =
            (q.get(i * COLS..(i + 1) * COLS), y.get_mut(i), scales.get(i))
        {
            *yi = super::dequantize(permuted_dot(row, &x.values, body), s * inv);
        }
    }
}

/// y_j ← y_j + 2^−e · Σ_i q_ij U_i (`u` in natural order, [`supports_i8_t`]).
#[inline(never)]
pub(super) fn matvec_t_acc_i8<const ROWS: usize, const COLS: usize>(
    q: &[i8],
    u: &super::Quantized<ROWS>,
    inv: f32,
    y: &mut [f32; COLS],
) {
    let body_rows = ROWS / I8_ROWS * I8_ROWS;
    let mut col0 = 0;
    while col0 + 4 <= COLS {
        let acc = strip_i8_dots_t::<ROWS, COLS>(q, col0, u);
        for (c, &a) in acc.iter().enumerate() {
            let j = col0 + c;
            let mut tail = 0i32;
            // (Empty when 4 divides ROWS: a constant range.)
            for i in body_rows..ROWS {
                if let (Some(&w), Some(&ui)) = (q.get(i * COLS + j), u.values.get(i)) {
                    tail = tail.wrapping_add(i32::from(w).wrapping_mul(i32::from(ui)));
                }
            }
            if let Some(yj) = y.get_mut(j) {
                *yj += super::dequantize(a.wrapping_add(tail), inv);
            }
        }
        col0 += 4;
    }
    for j in col0..COLS {
        if let Some(yj) = y.get_mut(j) {
            *yj += super::dequantize(super::i8_column_dot(q, COLS, j, &u.values), inv);
        }
    }
}

/// The 4 sums Σ_j q_ij X_j (j < 4·⌊COLS/4⌋) of one block of 4 int8 rows.
#[inline(never)]
fn block_i8_dots<const COLS: usize>(block: &[i8], x: &super::Quantized<COLS>) -> [i32; 4] {
    if block.len() != I8_ROWS * COLS || !supports_i8(COLS) {
        return [0; 4];
    }
    let (a0, a1, a2, a3): (i32, i32, i32, i32);
    // SAFETY: row r of the block starts at p + r·COLS; the assembly reads 4·⌊COLS/4⌋
    // bytes from each row (LDR, unaligned allowed on ARMv7-M; all inside `block`,
    // whose length was just checked) and as many halves from x (8 bytes per group by
    // LDRD from a 4-byte aligned `Quantized`, within its COLS values). It writes only
    // its register operands; the flags are clobbered (no `preserves_flags`); no stack.
    unsafe {
        core::arch::asm!(
            "movs {a0}, #0",
            "movs {a1}, #0",
            "movs {a2}, #0",
            "movs {a3}, #0",
            ".if {pairs}",
            "movw {n}, #{pairs}",
            "2:",
            i8_matvec_step!(),
            i8_matvec_step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            i8_matvec_step!(),
            ".endif",
            p = inout(reg) block.as_ptr() => _,
            x = inout(reg) x.values.as_ptr() => _,
            a0 = out(reg) a0,
            a1 = out(reg) a1,
            a2 = out(reg) a2,
            a3 = out(reg) a3,
            w = out(reg) _,
            t = out(reg) _,
            xa = out(reg) _,
            xb = out(reg) _,
            n = out(reg) _,
            c1 = const COLS,
            c2 = const 2 * COLS,
            c3 = const 3 * COLS,
            pairs = const COLS / 4 / 2,
            odd = const COLS / 4 % 2,
            options(nostack),
        );
    }
    [a0, a1, a2, a3]
}

/// The 4 sums Σ_i q_ij U_i (i < 4·⌊ROWS/4⌋) of the columns col0 … col0+3.
#[inline(never)]
fn strip_i8_dots_t<const ROWS: usize, const COLS: usize>(
    q: &[i8],
    col0: usize,
    u: &super::Quantized<ROWS>,
) -> [i32; 4] {
    if q.len() < ROWS * COLS || col0 + 4 > COLS || !supports_i8_t(ROWS, COLS) {
        return [0; 4];
    }
    let (a0, a1, a2, a3): (i32, i32, i32, i32);
    // SAFETY: the assembly reads the 4 bytes col0 … col0+3 of rows 0 … 4·⌊ROWS/4⌋ − 1
    // at p + r·COLS (LDR, unaligned allowed; inside `q`: col0 + 4 ≤ COLS and the
    // length was checked) and 4·⌊ROWS/4⌋ halves of u (word loads from the 4-byte
    // aligned `Quantized`, within its ROWS values). It writes only its register
    // operands; the flags are clobbered; no stack.
    unsafe {
        core::arch::asm!(
            "movs {a0}, #0",
            "movs {a1}, #0",
            "movs {a2}, #0",
            "movs {a3}, #0",
            ".if {pairs}",
            "movw {n}, #{pairs}",
            "2:",
            i8_matvec_t_step!(),
            i8_matvec_t_step!(),
            "subs {n}, {n}, #1",
            "bne 2b",
            ".endif",
            ".if {odd}",
            i8_matvec_t_step!(),
            ".endif",
            p = inout(reg) q.as_ptr().wrapping_add(col0) => _,
            up = inout(reg) u.values.as_ptr() => _,
            a0 = out(reg) a0,
            a1 = out(reg) a1,
            a2 = out(reg) a2,
            a3 = out(reg) a3,
            w = out(reg) _,
            t = out(reg) _,
            u = out(reg) _,
            n = out(reg) _,
            c1 = const COLS,
            c2 = const 2 * COLS,
            c3 = const 3 * COLS,
            c4 = const 4 * COLS,
            pairs = const ROWS / 4 / 2,
            odd = const ROWS / 4 % 2,
            options(nostack),
        );
    }
    [a0, a1, a2, a3]
}

//! The portable Rust kernels (every scalar type and target; bit-identical to the ARM
//! assembly for f32):
//!
//! * [`portable_matvec`]: y = K x, y_i = Σ_j K_ij x_j with the columns summed in
//!   order, four rows per pass with four independent accumulators;
//! * [`portable_matvec_t_acc`]: y ← y + Kᵀ v, y_j ← y_j + Σ_i K_ij v_i with the rows
//!   summed in order, by strips of 16 columns held in registers;
//! * [`dot_row`]: a dot product, four elements per step;
//! * [`rowwise_matvec`], [`rowwise_matvec_t_acc`]: the same sums one row at a time, for
//!   any shape in one copy (the ARM fallback for a matrix off a word boundary).
//!
//! See the [parent module](super) for the code-generation notes (chunked slice
//! patterns, the `black_box` base pointer for rows 2–3) and the measured costs.

use super::super::element::Load;
use crate::scalar::Real;

/// Four rows of a matrix.
type Rows4<'a, S> = (&'a [S], &'a [S], &'a [S], &'a [S]);

/// Splits a block of four rows of `cols` elements into its rows (`None` only if the
/// block is too short, which the callers rule out).
#[inline(always)]
fn four_rows<S>(block: &[S], cols: usize) -> Option<Rows4<'_, S>> {
    let (r01, r23) = block.split_at_checked(2 * cols)?;
    // See "Addressing" in the parent module: a separate base pointer for rows 2 and 3.
    let r23 = core::hint::black_box(r23);
    // black_box also hides the length; restating it keeps the inner loops' trip counts
    // known (no extra exit test per step).
    if r23.len() != 2 * cols {
        return None;
    }
    let (r0, r1) = r01.split_at_checked(cols)?;
    let (r2, r3) = r23.split_at_checked(cols)?;
    Some((r0, r1, r2, r3))
}

/// Dot product over the common length, four elements per step.
#[inline(always)]
pub(crate) fn dot_row<S: Real, E: Load<S>>(row: &[E], x: &[S]) -> S {
    let mut acc = S::ZERO;
    let rc = row.chunks_exact(4);
    let xc = x.chunks_exact(4);
    let (rr, xr) = (rc.remainder(), xc.remainder());
    for (r, xs) in rc.zip(xc) {
        if let ([p0, p1, p2, p3], [x0, x1, x2, x3]) = (r, xs) {
            acc = acc + p0.load() * *x0 + p1.load() * *x1 + p2.load() * *x2 + p3.load() * *x3;
        }
    }
    for (&p, &xj) in rr.iter().zip(xr) {
        acc += p.load() * xj;
    }
    acc
}

/// y = K x with K: ROWS × COLS, row-major (portable Rust).
#[inline(never)]
pub(crate) fn portable_matvec<S: Real, E: Load<S>, const ROWS: usize, const COLS: usize>(
    k: &[E],
    x: &[S; COLS],
    y: &mut [S; ROWS],
) {
    if COLS == 0 {
        // chunks_exact(0) would panic; an empty row has dot product 0.
        y.fill(S::ZERO);
        return;
    }
    let blocks = k.chunks_exact(4 * COLS);
    let rest_rows = blocks.remainder();
    let mut y4 = y.chunks_exact_mut(4);
    for (block, yb) in blocks.zip(&mut y4) {
        let Some((r0, r1, r2, r3)) = four_rows(block, COLS) else {
            continue;
        };
        let (mut s0, mut s1, mut s2, mut s3) = (S::ZERO, S::ZERO, S::ZERO, S::ZERO);
        let xc = x.chunks_exact(4);
        let c0 = r0.chunks_exact(4);
        let c1 = r1.chunks_exact(4);
        let c2 = r2.chunks_exact(4);
        let c3 = r3.chunks_exact(4);
        let xr = xc.remainder();
        let (e0, e1, e2, e3) = (
            c0.remainder(),
            c1.remainder(),
            c2.remainder(),
            c3.remainder(),
        );
        for ((((xs, a), b), c), d) in xc.zip(c0).zip(c1).zip(c2).zip(c3) {
            if let (
                [x0, x1, x2, x3],
                [a0, a1, a2, a3],
                [b0, b1, b2, b3],
                [c0, c1, c2, c3],
                [d0, d1, d2, d3],
            ) = (xs, a, b, c, d)
            {
                s0 = s0 + a0.load() * *x0 + a1.load() * *x1 + a2.load() * *x2 + a3.load() * *x3;
                s1 = s1 + b0.load() * *x0 + b1.load() * *x1 + b2.load() * *x2 + b3.load() * *x3;
                s2 = s2 + c0.load() * *x0 + c1.load() * *x1 + c2.load() * *x2 + c3.load() * *x3;
                s3 = s3 + d0.load() * *x0 + d1.load() * *x1 + d2.load() * *x2 + d3.load() * *x3;
            }
        }
        for ((((&xj, &a), &b), &c), &d) in xr.iter().zip(e0).zip(e1).zip(e2).zip(e3) {
            s0 += a.load() * xj;
            s1 += b.load() * xj;
            s2 += c.load() * xj;
            s3 += d.load() * xj;
        }
        if let [y0, y1, y2, y3] = yb {
            *y0 = s0;
            *y1 = s1;
            *y2 = s2;
            *y3 = s3;
        }
    }
    // The ROWS % 4 leftover rows, one at a time.
    for (row, yi) in rest_rows
        .chunks_exact(COLS)
        .zip(y4.into_remainder().iter_mut())
    {
        *yi = dot_row(row, x);
    }
}

/// y_j ← y_j + Σ_i K_ij v_i for the N columns j = col0 … col0+N−1: one strip of the
/// transposed product, with the N partial sums held in registers over all the rows.
#[inline(always)]
fn column_strip<S: Real, E: Load<S>, const N: usize>(
    k: &[E],
    cols: usize,
    col0: usize,
    v: &[S],
    y: &mut [S],
) {
    let Some(ys) = y.get_mut(col0..col0 + N) else {
        return;
    };
    let mut acc = [S::ZERO; N];
    for (a, &yj) in acc.iter_mut().zip(ys.iter()) {
        *a = yj;
    }
    for (row, &vi) in k.chunks_exact(cols).zip(v) {
        // Loop-invariant check (col0 + N ≤ cols), hoisted out of the loop by LLVM.
        if let Some(seg) = row.get(col0..col0 + N) {
            for (a, &w) in acc.iter_mut().zip(seg) {
                *a += w.load() * vi;
            }
        }
    }
    for (yj, a) in ys.iter_mut().zip(acc) {
        *yj = a;
    }
}

/// y ← y + Kᵀ v with K: ROWS × COLS, row-major (portable Rust).
///
/// Computed by strips of columns rather than as an axpy of each row into y: a strip of
/// 16 columns keeps its 16 sums in registers while it walks down all the rows, so per
/// row it loads one v_i and 16 contiguous weights (immediate offsets from one row
/// pointer) and issues 16 multiply-adds; y is read and written once per strip instead
/// of once per row. (The row-axpy form with four rows per pass costs 2.7 instructions
/// per multiply-add on thumbv7em because every y element is loaded and stored again
/// for every four rows; this form costs 2.2.) Narrower strips take the last COLS % 16
/// columns.
#[inline(never)]
pub(crate) fn portable_matvec_t_acc<S: Real, E: Load<S>, const ROWS: usize, const COLS: usize>(
    k: &[E],
    v: &[S; ROWS],
    y: &mut [S; COLS],
) {
    let mut col0 = 0;
    while col0 + 16 <= COLS {
        column_strip::<S, E, 16>(k, COLS, col0, v, y);
        col0 += 16;
    }
    if col0 + 12 <= COLS {
        column_strip::<S, E, 12>(k, COLS, col0, v, y);
        col0 += 12;
    }
    if col0 + 8 <= COLS {
        column_strip::<S, E, 8>(k, COLS, col0, v, y);
        col0 += 8;
    }
    if col0 + 4 <= COLS {
        column_strip::<S, E, 4>(k, COLS, col0, v, y);
        col0 += 4;
    }
    while col0 < COLS {
        column_strip::<S, E, 1>(k, COLS, col0, v, y);
        col0 += 1;
    }
}

/// acc_i = Σ_j q_ij X_j for one row of int8 weights and int16 activations, exact in
/// i32 (the callers bound |X| so that the sum cannot overflow, see
/// [`i8_activation_limit`](super::i8_activation_limit); wrapping only keeps a wrong
/// caller from panicking).
#[inline(always)]
pub(crate) fn i8_dot(row: &[i8], x: &[i16]) -> i32 {
    row.iter().zip(x).fold(0i32, |acc, (&q, &xj)| {
        acc.wrapping_add(i32::from(q).wrapping_mul(i32::from(xj)))
    })
}

/// y = K x one row at a time, `cols` columns a row (a run-time length: one copy of code
/// for every shape), each row summed by [`dot_row`]: in column order from zero, the
/// same bits as [`portable_matvec`] and the ARM kernels. The fallback for matrices the
/// assembly cannot take at run time (see `super::matvec_f16`), where speed does not
/// matter and flash does. Rows past `k` or `y` are left as they are.
#[inline(never)]
pub(crate) fn rowwise_matvec<S: Real, E: Load<S>>(k: &[E], cols: usize, x: &[S], y: &mut [S]) {
    if cols == 0 {
        y.fill(S::ZERO);
        return;
    }
    for (row, yi) in k.chunks_exact(cols).zip(y) {
        *yi = dot_row(row, x);
    }
}

/// y ← y + Kᵀ v one row at a time (see [`rowwise_matvec`]): y_j gains K_ij v_i for
/// i = 0, 1, … in order, as in [`portable_matvec_t_acc`], so the same bits.
#[inline(never)]
pub(crate) fn rowwise_matvec_t_acc<S: Real, E: Load<S>>(
    k: &[E],
    cols: usize,
    v: &[S],
    y: &mut [S],
) {
    if cols == 0 {
        return;
    }
    for (row, &vi) in k.chunks_exact(cols).zip(v) {
        for (yj, w) in y.iter_mut().zip(row) {
            *yj += w.load() * vi;
        }
    }
}

/// acc_j = Σ_i q_ij U_i over the rows of `k` (ROWS × COLS, row-major) for the column
/// `j`, exact in i32 (see [`i8_dot`]).
#[inline(always)]
pub(crate) fn i8_column_dot(k: &[i8], cols: usize, j: usize, u: &[i16]) -> i32 {
    if cols == 0 {
        return 0;
    }
    k.chunks_exact(cols)
        .zip(u)
        .fold(0i32, |acc, (row, &ui)| match row.get(j) {
            Some(&q) => acc.wrapping_add(i32::from(q).wrapping_mul(i32::from(ui))),
            None => acc,
        })
}

//! The one general matrix product of the trainer, `C ← α A B + β C`, on strided views
//! of plain slices.
//!
//! Two kernels, both single-threaded (parallelism comes from rayon over chunks of the
//! batch, see `toolchain.md`):
//!
//! * f64 products (`--precision f64`, the path the finite-difference checks verify) run
//!   in `matrixmultiply::dgemm`, as they always have, so that f64 runs keep their bits.
//! * f32 products (`--precision f32`, every preset's default) run in the kernels of the
//!   `gemm` crate 0.19 (`gemm-f32`; faer's kernels), compiled for AVX-512 as well as
//!   AVX2 and chosen at run time. On the trainer's 128 × 128 products K h and Kᵀ u they
//!   take 0.63–0.78× matrixmultiply's `sgemm` time on this machine, with the same bits
//!   at these shapes (docs/perf/trainer.md). In f64 (`gemm-f64`) they take 0.87–0.95×
//!   `dgemm`'s time there but round differently, so the f64 path keeps `dgemm`.
//!
//! [`gemm_with`] runs either kernel on either scalar: `bench` measures the machine's f64
//! rate with both, and the tests check both against a naive product.
//!
//! The kernels' interface is a raw pointer plus strides; this module is the only place
//! that calls them, and it checks every dimension and stride against the slice lengths
//! first, so that the rest of the trainer works with safe, checked views.

use thiserror::Error;

/// A matrix view did not fit its slice, or the factors of a product do not conform.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum GemmError {
    /// A view with these dimensions and strides reaches beyond its slice.
    #[error(
        "matrix view {rows}×{cols} with strides ({row_stride}, {col_stride}) needs more \
         than the {len} elements of its slice"
    )]
    OutOfBounds {
        /// Rows of the view.
        rows: usize,
        /// Columns of the view.
        cols: usize,
        /// Distance between consecutive rows.
        row_stride: usize,
        /// Distance between consecutive columns.
        col_stride: usize,
        /// Length of the slice.
        len: usize,
    },
    /// Two distinct elements of the output view would share one slice element.
    #[error("output view {rows}×{cols} with strides ({row_stride}, {col_stride}) overlaps itself")]
    SelfOverlap {
        /// Rows of the view.
        rows: usize,
        /// Columns of the view.
        cols: usize,
        /// Distance between consecutive rows.
        row_stride: usize,
        /// Distance between consecutive columns.
        col_stride: usize,
    },
    /// `A` is m×k, `B` is k'×n and `C` is m'×n' with k ≠ k', m ≠ m' or n ≠ n'.
    #[error("non-conforming product: A is {a_rows}×{a_cols}, B is {b_rows}×{b_cols}, C is {c_rows}×{c_cols}")]
    Shape {
        /// Rows of A.
        a_rows: usize,
        /// Columns of A.
        a_cols: usize,
        /// Rows of B.
        b_rows: usize,
        /// Columns of B.
        b_cols: usize,
        /// Rows of C.
        c_rows: usize,
        /// Columns of C.
        c_cols: usize,
    },
}

/// Dimensions and strides of a matrix view: element (i, j) lives at
/// `i·row_stride + j·col_stride`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
struct Layout {
    rows: usize,
    cols: usize,
    row_stride: usize,
    col_stride: usize,
}

impl Layout {
    /// Index of the last element + 1, or `None` on overflow; 0 for an empty view.
    fn extent(&self) -> Option<usize> {
        if self.rows == 0 || self.cols == 0 {
            return Some(0);
        }
        let last = (self.rows - 1)
            .checked_mul(self.row_stride)?
            .checked_add((self.cols - 1).checked_mul(self.col_stride)?)?;
        last.checked_add(1)
    }

    fn check(&self, len: usize) -> Result<(), GemmError> {
        match self.extent() {
            Some(e) if e <= len && self.fits_isize() => Ok(()),
            _ => Err(GemmError::OutOfBounds {
                rows: self.rows,
                cols: self.cols,
                row_stride: self.row_stride,
                col_stride: self.col_stride,
                len,
            }),
        }
    }

    fn fits_isize(&self) -> bool {
        isize::try_from(self.row_stride).is_ok() && isize::try_from(self.col_stride).is_ok()
    }

    /// `true` when (i, j) ↦ i·rs + j·cs is injective on the view. Sufficient condition
    /// (the one every dense layout meets): one stride is at least the full extent of the
    /// other dimension.
    fn is_injective(&self) -> bool {
        if self.rows <= 1 && self.cols <= 1 {
            return true;
        }
        if self.rows <= 1 {
            return self.col_stride >= 1;
        }
        if self.cols <= 1 {
            return self.row_stride >= 1;
        }
        (self.row_stride >= 1 && self.col_stride >= self.rows.saturating_mul(self.row_stride))
            || (self.col_stride >= 1
                && self.row_stride >= self.cols.saturating_mul(self.col_stride))
    }
}

/// A GEMM kernel the trainer links.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Kernel {
    /// `matrixmultiply` 0.3 (AVX2 + FMA): the f64 products.
    MatrixMultiply,
    /// The `gemm` crate 0.19's kernels, `gemm-f32` and `gemm-f64` (AVX-512 or AVX2 + FMA,
    /// chosen at run time): the f32 products.
    Gemm,
}

impl Kernel {
    /// Both kernels, for `bench`'s sweep.
    pub const ALL: [Kernel; 2] = [Kernel::MatrixMultiply, Kernel::Gemm];

    /// The crate's name, for reports.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::MatrixMultiply => "matrixmultiply",
            Kernel::Gemm => "gemm",
        }
    }
}

/// An element type with GEMM kernels: f64 or f32.
pub trait GemmScalar: Copy + private::Sealed {
    /// The kernel [`gemm()`] uses for this type.
    const KERNEL: Kernel;

    /// `C ← α A B + β C` on raw strided pointers, by `kernel`.
    ///
    /// # Safety
    /// The views must lie inside live allocations, C must be injective and must not
    /// alias A or B (the contract of `matrixmultiply::dgemm` and of `gemm::gemm`).
    #[allow(clippy::too_many_arguments)]
    unsafe fn gemm_raw(
        kernel: Kernel,
        m: usize,
        k: usize,
        n: usize,
        alpha: Self,
        a: *const Self,
        rsa: isize,
        csa: isize,
        b: *const Self,
        rsb: isize,
        csb: isize,
        beta: Self,
        c: *mut Self,
        rsc: isize,
        csc: isize,
    );
}

mod private {
    pub trait Sealed {}
    impl Sealed for f64 {}
    impl Sealed for f32 {}
}

/// `impl GemmScalar for $t`: `$mm` is matrixmultiply's kernel for the type, `$gemm` the
/// `gemm` crates' (`gemm_f32::gemm::f32` or `gemm_f64::gemm::f64`), `$kernel` the one
/// [`gemm()`] uses.
macro_rules! gemm_scalar {
    ($t:ty, $mm:path, $gemm:path, $kernel:expr) => {
        impl GemmScalar for $t {
            const KERNEL: Kernel = $kernel;

            unsafe fn gemm_raw(
                kernel: Kernel,
                m: usize,
                k: usize,
                n: usize,
                alpha: $t,
                a: *const $t,
                rsa: isize,
                csa: isize,
                b: *const $t,
                rsb: isize,
                csb: isize,
                beta: $t,
                c: *mut $t,
                rsc: isize,
                csc: isize,
            ) {
                match kernel {
                    // SAFETY: forwarded from the caller's contract.
                    Kernel::MatrixMultiply => unsafe {
                        $mm(m, k, n, alpha, a, rsa, csa, b, rsb, csb, beta, c, rsc, csc)
                    },
                    Kernel::Gemm => {
                        use $gemm as g;
                        // The `gemm` crate's own entry point, for non-negative strides:
                        // its micro-kernel wants a column-oriented destination, so a
                        // row-oriented C is computed as Cᵀ = Bᵀ Aᵀ. Its convention is
                        // dst ← α·dst + β·lhs·rhs with dst read only when `read_dst`
                        // (matrixmultiply's β = 0, C never read, is read_dst = false),
                        // strides column first.
                        let (m, n, c_cs, c_rs, l, l_cs, l_rs, r, r_cs, r_rs) = if csc < rsc {
                            (n, m, rsc, csc, b, rsb, csb, a, rsa, csa)
                        } else {
                            (m, n, csc, rsc, a, csa, rsa, b, csb, rsb)
                        };
                        // SAFETY: forwarded from the caller's contract (the transposed
                        // views address the same elements).
                        unsafe {
                            g::get_gemm_fn()(
                                m,
                                n,
                                k,
                                c,
                                c_cs,
                                c_rs,
                                beta != 0.0,
                                l,
                                l_cs,
                                l_rs,
                                r,
                                r_cs,
                                r_rs,
                                beta,
                                alpha,
                                false,
                                false,
                                false,
                                gemm_common::Parallelism::None,
                            )
                        }
                    }
                }
            }
        }
    };
}

gemm_scalar!(
    f64,
    matrixmultiply::dgemm,
    gemm_f64::gemm::f64,
    Kernel::MatrixMultiply
);
gemm_scalar!(
    f32,
    matrixmultiply::sgemm,
    gemm_f32::gemm::f32,
    Kernel::Gemm
);

/// A read-only strided matrix view of a slice.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a, T = f64> {
    data: &'a [T],
    layout: Layout,
}

impl<'a, T> MatRef<'a, T> {
    /// A view with explicit strides (element (i, j) at `i·row_stride + j·col_stride`).
    pub fn new(
        data: &'a [T],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Result<Self, GemmError> {
        let layout = Layout {
            rows,
            cols,
            row_stride,
            col_stride,
        };
        layout.check(data.len())?;
        Ok(Self { data, layout })
    }

    /// A dense row-major `rows × cols` view (a weight matrix of the parameter vector).
    pub fn row_major(data: &'a [T], rows: usize, cols: usize) -> Result<Self, GemmError> {
        Self::new(data, rows, cols, cols, 1)
    }

    /// A dense column-major `rows × cols` view (a batch: one sample per column).
    pub fn col_major(data: &'a [T], rows: usize, cols: usize) -> Result<Self, GemmError> {
        Self::new(data, rows, cols, 1, rows)
    }

    /// The transposed view (no copy).
    pub fn t(self) -> Self {
        Self {
            data: self.data,
            layout: Layout {
                rows: self.layout.cols,
                cols: self.layout.rows,
                row_stride: self.layout.col_stride,
                col_stride: self.layout.row_stride,
            },
        }
    }

    /// Number of rows.
    pub fn rows(&self) -> usize {
        self.layout.rows
    }

    /// Number of columns.
    pub fn cols(&self) -> usize {
        self.layout.cols
    }
}

/// A mutable strided matrix view of a slice (distinct elements never alias).
#[derive(Debug)]
pub struct MatMut<'a, T = f64> {
    data: &'a mut [T],
    layout: Layout,
}

impl<'a, T> MatMut<'a, T> {
    /// A view with explicit strides; fails if it leaves the slice or overlaps itself.
    pub fn new(
        data: &'a mut [T],
        rows: usize,
        cols: usize,
        row_stride: usize,
        col_stride: usize,
    ) -> Result<Self, GemmError> {
        let layout = Layout {
            rows,
            cols,
            row_stride,
            col_stride,
        };
        layout.check(data.len())?;
        if !layout.is_injective() {
            return Err(GemmError::SelfOverlap {
                rows,
                cols,
                row_stride,
                col_stride,
            });
        }
        Ok(Self { data, layout })
    }

    /// A dense row-major `rows × cols` view.
    pub fn row_major(data: &'a mut [T], rows: usize, cols: usize) -> Result<Self, GemmError> {
        Self::new(data, rows, cols, cols, 1)
    }

    /// A dense column-major `rows × cols` view.
    pub fn col_major(data: &'a mut [T], rows: usize, cols: usize) -> Result<Self, GemmError> {
        Self::new(data, rows, cols, 1, rows)
    }
}

/// `C ← α A B + β C`, by the type's kernel ([`GemmScalar::KERNEL`]).
///
/// With β = 0 the previous contents of C are ignored (never read), so C may hold
/// anything, NaN included. Fails without touching C when the shapes do not conform.
pub fn gemm<T: GemmScalar>(
    alpha: T,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    beta: T,
    c: MatMut<'_, T>,
) -> Result<(), GemmError> {
    gemm_with(T::KERNEL, alpha, a, b, beta, c)
}

/// [`gemm()`] by a chosen kernel.
pub fn gemm_with<T: GemmScalar>(
    kernel: Kernel,
    alpha: T,
    a: MatRef<'_, T>,
    b: MatRef<'_, T>,
    beta: T,
    c: MatMut<'_, T>,
) -> Result<(), GemmError> {
    let (m, k, n) = (a.layout.rows, a.layout.cols, b.layout.cols);
    if b.layout.rows != k || c.layout.rows != m || c.layout.cols != n {
        return Err(GemmError::Shape {
            a_rows: m,
            a_cols: k,
            b_rows: b.layout.rows,
            b_cols: n,
            c_rows: c.layout.rows,
            c_cols: c.layout.cols,
        });
    }
    if m == 0 || n == 0 {
        return Ok(());
    }
    // Strides fit in isize: checked when the views were built.
    let s = |x: usize| x as isize;
    // SAFETY: every view was checked at construction to lie inside its slice
    // (`Layout::check`: the largest index (rows−1)·rs + (cols−1)·cs is below the slice
    // length, with no overflow, and both strides fit in isize), and `c` was checked to be
    // injective, so the kernel reads only inside `a.data` and `b.data` and writes only
    // inside `c.data`, each C element through exactly one index. `c.data` is borrowed
    // mutably, so it cannot alias `a.data` or `b.data`. For k = 0 the kernel reads no A or
    // B element (it only scales C by β). Both kernels promise that with β = 0 they never
    // read C (matrixmultiply's contract; gemm's `read_dst = false`).
    unsafe {
        T::gemm_raw(
            kernel,
            m,
            k,
            n,
            alpha,
            a.data.as_ptr(),
            s(a.layout.row_stride),
            s(a.layout.col_stride),
            b.data.as_ptr(),
            s(b.layout.row_stride),
            s(b.layout.col_stride),
            beta,
            c.data.as_mut_ptr(),
            s(c.layout.row_stride),
            s(c.layout.col_stride),
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Reference product, element by element.
    fn naive(a: &MatRef<'_>, b: &MatRef<'_>) -> Vec<f64> {
        let (m, k, n) = (a.rows(), a.cols(), b.cols());
        let at = |v: &MatRef<'_>, i: usize, j: usize| {
            v.data[i * v.layout.row_stride + j * v.layout.col_stride]
        };
        let mut out = vec![0.0; m * n];
        for i in 0..m {
            for j in 0..n {
                out[j * m + i] = (0..k).map(|l| at(a, i, l) * at(b, l, j)).sum();
            }
        }
        out
    }

    /// A fresh product into a NaN-filled C (β = 0 must not read it), then an accumulation
    /// with a transposed factor, by `kernel` in the scalar `T` (`to` and `back` convert),
    /// against the naive f64 product within `tol`.
    fn check_kernel<T: GemmScalar>(kernel: Kernel, to: fn(f64) -> T, back: fn(T) -> f64, tol: f64) {
        let a64: Vec<f64> = (0..35).map(|x| (x as f64 * 0.37).sin()).collect();
        let b64: Vec<f64> = (0..77).map(|x| (x as f64 * 0.11).cos()).collect();
        let want = naive(
            &MatRef::row_major(&a64, 5, 7).unwrap(),
            &MatRef::col_major(&b64, 7, 11).unwrap(),
        );
        let (a_data, b_data): (Vec<T>, Vec<T>) = (
            a64.iter().map(|&x| to(x)).collect(),
            b64.iter().map(|&x| to(x)).collect(),
        );
        let a = MatRef::row_major(&a_data, 5, 7).unwrap();
        let b = MatRef::col_major(&b_data, 7, 11).unwrap();
        let mut c = vec![to(f64::NAN); 55];
        let out = MatMut::col_major(&mut c, 5, 11).unwrap();
        gemm_with(kernel, to(1.0), a, b, to(0.0), out).unwrap();
        for (x, y) in c.iter().zip(&want) {
            assert!((back(*x) - y).abs() < tol, "{kernel:?}: {} {y}", back(*x));
        }
        // C ← 2·A·(Bᵀ)ᵀ + C: the same B through the other layout.
        let bt = MatRef::row_major(&b_data, 11, 7).unwrap().t();
        let out = MatMut::col_major(&mut c, 5, 11).unwrap();
        gemm_with(kernel, to(2.0), a, bt, to(1.0), out).unwrap();
        for (x, y) in c.iter().zip(&want) {
            assert!(
                (back(*x) - 3.0 * y).abs() < 3.0 * tol,
                "{kernel:?} accumulate"
            );
        }
    }

    #[test]
    fn every_kernel_matches_the_naive_product_in_f64_and_f32() {
        for kernel in Kernel::ALL {
            check_kernel::<f64>(kernel, |x| x, |x| x, 1e-13);
            check_kernel::<f32>(kernel, |x| x as f32, f64::from, 1e-5);
        }
    }

    /// With an empty inner dimension the product is βC: C scaled, or zeroed (not read)
    /// for β = 0, by either kernel.
    #[test]
    fn an_empty_inner_dimension_scales_c() {
        let (a, b) = ([0.0f32; 0], [0.0f32; 0]);
        let ar = MatRef::col_major(&a, 2, 0).unwrap();
        let br = MatRef::col_major(&b, 0, 3).unwrap();
        for kernel in Kernel::ALL {
            for (beta, before, after) in [(0.5, 3.0, 1.5), (0.0, f32::NAN, 0.0)] {
                let mut c = vec![before; 6];
                let out = MatMut::col_major(&mut c, 2, 3).unwrap();
                gemm_with(kernel, 1.0, ar, br, beta, out).unwrap();
                assert!(c.iter().all(|&x| x == after), "{kernel:?}: {c:?}");
            }
        }
    }

    #[test]
    fn rejects_bad_views_and_shapes() {
        let d = vec![0.0; 10];
        assert!(MatRef::row_major(&d, 3, 4).is_err());
        assert!(MatRef::new(&d, 2, 2, 0, 0).is_ok());
        let mut e = vec![0.0; 10];
        assert!(matches!(
            MatMut::new(&mut e, 2, 2, 0, 1),
            Err(GemmError::SelfOverlap { .. })
        ));
        let a = MatRef::row_major(&d, 2, 5).unwrap();
        let b = MatRef::row_major(&d, 2, 5).unwrap();
        let c = MatMut::row_major(&mut e, 2, 5).unwrap();
        assert!(matches!(
            gemm(1.0, a, b, 0.0, c),
            Err(GemmError::Shape { .. })
        ));
    }

    /// The trainer's real shapes, K (128 × 128, row-major) times 25 or 13 columns (the
    /// batch chunks), into a column-major and a row-major C, by each kernel in f64 and
    /// f32: a fresh product into NaN (β = 0 must not read C), then C ← A B + C.
    ///
    /// Against a naive triple loop in f64 on the same (rounded) inputs, whose products
    /// are exact for f32 inputs. Any summation order of k terms errs by at most
    /// γ_k · Σ_l |a_il b_lj| with γ_k = k u / (1 − k u), u the unit roundoff of the
    /// kernel's scalar (FMA only lowers it); the accumulation adds one more rounding
    /// of |C|, and in f64 the reference errs by as much again.
    #[test]
    fn kernels_match_a_naive_product_at_the_trainers_shapes_in_both_layouts() {
        fn run<T: GemmScalar + Into<f64>>(kernel: Kernel, to: fn(f64) -> T, u: f64) {
            let k = 128;
            let a64: Vec<f64> = (0..k * k)
                .map(|x| to((x as f64 * 0.7093).sin() * 0.3).into())
                .collect();
            for n in [25, 13] {
                let b64: Vec<f64> = (0..k * n)
                    .map(|x| to((x as f64 * 0.1173).cos() * 2.0).into())
                    .collect();
                // Naive f64: C_ij = Σ_l A_il B_lj, A row-major, B column-major.
                let mut want = vec![0.0f64; k * n];
                let mut abs = vec![0.0f64; k * n];
                for i in 0..k {
                    for j in 0..n {
                        for l in 0..k {
                            let p = a64[i * k + l] * b64[j * k + l];
                            want[i * n + j] += p;
                            abs[i * n + j] += p.abs();
                        }
                    }
                }
                let gamma = |m: f64| m * u / (1.0 - m * u);
                let refs = if u < 1e-10 { 2.0 } else { 1.0 }; // f64: the reference errs too
                let a: Vec<T> = a64.iter().map(|&x| to(x)).collect();
                let b: Vec<T> = b64.iter().map(|&x| to(x)).collect();
                for row_major_c in [false, true] {
                    let at = |i: usize, j: usize| if row_major_c { i * n + j } else { j * k + i };
                    let mut c = vec![to(f64::NAN); k * n];
                    fn view<T>(c: &mut [T], k: usize, n: usize, row_major: bool) -> MatMut<'_, T> {
                        if row_major {
                            MatMut::row_major(c, k, n).unwrap()
                        } else {
                            MatMut::col_major(c, k, n).unwrap()
                        }
                    }
                    let am = MatRef::row_major(&a, k, k).unwrap();
                    let bm = MatRef::col_major(&b, k, n).unwrap();
                    gemm_with(
                        kernel,
                        to(1.0),
                        am,
                        bm,
                        to(0.0),
                        view(&mut c, k, n, row_major_c),
                    )
                    .unwrap();
                    for i in 0..k {
                        for j in 0..n {
                            let got: f64 = c[at(i, j)].into();
                            let bound = refs * gamma(k as f64) * abs[i * n + j];
                            assert!(
                                (got - want[i * n + j]).abs() <= bound,
                                "{kernel:?} u={u:e} n={n} row-major C={row_major_c} ({i},{j}): \
                                 {got} vs {} (bound {bound:e})",
                                want[i * n + j]
                            );
                        }
                    }
                    let before: Vec<f64> = c.iter().map(|&x| x.into()).collect();
                    gemm_with(
                        kernel,
                        to(1.0),
                        am,
                        bm,
                        to(1.0),
                        view(&mut c, k, n, row_major_c),
                    )
                    .unwrap();
                    for i in 0..k {
                        for j in 0..n {
                            let got: f64 = c[at(i, j)].into();
                            let prev = before[at(i, j)];
                            let expect = want[i * n + j] + prev;
                            let bound =
                                refs * gamma(k as f64 + 1.0) * (abs[i * n + j] + prev.abs())
                                    + u * expect.abs();
                            assert!(
                                (got - expect).abs() <= bound,
                                "{kernel:?} accumulate u={u:e} n={n} row-major C={row_major_c} \
                                 ({i},{j}): {got} vs {expect} (bound {bound:e})"
                            );
                        }
                    }
                }
            }
        }
        for kernel in Kernel::ALL {
            run::<f64>(kernel, |x| x, f64::EPSILON / 2.0);
            run::<f32>(kernel, |x| x as f32, f64::from(f32::EPSILON) / 2.0);
        }
    }
}

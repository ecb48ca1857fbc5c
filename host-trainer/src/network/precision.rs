//! The arithmetic of the network's large products: f32 (with the activations in f32 too,
//! the built-in training presets' default) or f64 (the path the finite-difference checks
//! verify).
//!
//! With [`Precision::F32`] the W × W and W × d products of every pass (K_l X,
//! K_lᵀ E and E Xᵀ, three quarters of an epoch's instructions) run in single precision:
//! the weights are rounded to f32 once, when the [`BatchNetwork`](super::BatchNetwork) is
//! built, each activation operand is rounded when the product needs it, and the f32
//! product is widened into the f64 buffers of the pass. Everything else stays f64: the
//! activations σ and tanh, the head ½‖A s‖² + cᵀs + b, the rollout, the fixed-point
//! solve, the adjoint recursion and every accumulation across steps, chunks and samples
//! (the weight gradient K̄_l += E Xᵀ is formed in f32 per call and added to the f64 sum).
//! So the rounding error of one product is that of an f32 dot product of length ≤ 2B or
//! W (relative ≈ 1e-7 · √length), and it does not accumulate over the rollout's sums.
//!
//! The f32 products run in the `gemm` crate's kernel (`network::gemm`), the f64 ones in
//! `matrixmultiply::dgemm`. At the trainer's 128 × 128 products the f32 kernel takes
//! 0.36–0.58× `dgemm`'s time on this machine kind, conversions not counted
//! (`scripts/perf/gemm-shapes`); docs/perf/trainer.md has the epochs. Measured against f64: each pass within 1e-5 relative, in
//! every gradient mode every parameter tensor's gradient within
//! [`F32_GRADIENT_TOLERANCE`] (measured 2.0e-5 at most), and trained controllers that
//! score as the f64 ones do. The f32 gradient is also checked against finite differences
//! of the f32 loss, at a tolerance set by f32 rounding (`host-trainer/tests/gradients.rs`,
//! `f32_gradient_matches_finite_differences_of_the_f32_loss`).
//!
//! With [`Precision::F32Act`] the activations σ and tanh are evaluated in f32 as well
//! (`network::activation::single`: the argument a = K h + b rounded to f32 once, σ(a)
//! and tanh(a) widened into the same f64 buffers), which halves their cost, the largest
//! after the products. The same tests hold it to the same bounds: every parameter
//! tensor's gradient within [`F32_GRADIENT_TOLERANCE`] of f64's (measured 2.4e-5 at
//! most), the loss within [`F32_LOSS_TOLERANCE`] (measured 5.3e-7).
//!
//! [`Precision`]'s `Default` is f64, the library's verified path (`EngineConfig::new`);
//! the built-in training presets choose f32-act, a registered problem's default f32
//! (`config::preset`).

use serde::{Deserialize, Serialize};

use super::activation::dispatched;
use super::error::BatchNetworkError;
use super::gemm::{gemm, GemmError, MatMut, MatRef};

/// The largest accepted relative error of the training gradient with f32 products,
/// against the f64 one, **per parameter tensor**: ‖g_f32,t − g_f64,t‖₂ / ‖g_f64,t‖₂ for
/// every weight matrix and bias vector t of the network, in every gradient mode (jfb,
/// jfb-diag, jfb-k, implicit, unrolled), with and without the penalties. README.md
/// quotes it; `host-trainer/tests/gradients.rs` asserts it
/// (`f32_products_give_the_f64_gradient_tensor_by_tensor`, measured at most 2.0e-5, on
/// the bicycles in implicit and unrolled mode, 2.4e-5 with [`Precision::F32Act`]; 1.3e-7
/// on the quadrotor) and checks the quote.
pub const F32_GRADIENT_TOLERANCE: f64 = 1e-4;

/// The largest accepted |L_f32 − L_f64| / |L_f64| of the training loss with f32
/// products (same test and quote as [`F32_GRADIENT_TOLERANCE`]; measured at most
/// 3.4e-7, 5.3e-7 with [`Precision::F32Act`]).
pub const F32_LOSS_TOLERANCE: f64 = 2e-6;

/// The element type of the network passes' products.
#[derive(
    Clone, Copy, Debug, Default, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "lowercase")]
pub enum Precision {
    /// Every product in f64: the path the finite-difference checks verify.
    #[default]
    F64,
    /// The W-sized products in f32, widened into f64; everything else in f64.
    F32,
    /// The W-sized products in f32 as with f32, and the activations σ and tanh in f32 too,
    /// widened into the same f64 buffers; everything else in f64
    // (`network::activation::single`).
    #[serde(rename = "f32-act")]
    #[value(name = "f32-act")]
    F32Act,
}

impl Precision {
    /// The command-line spelling (`f64`, `f32`, `f32-act`).
    pub fn name(self) -> &'static str {
        match self {
            Self::F64 => "f64",
            Self::F32 => "f32",
            Self::F32Act => "f32-act",
        }
    }

    /// The element type of the W-sized products: `f32` for f32 and f32-act, `f64`.
    pub fn product_element(self) -> &'static str {
        if self.single_products() {
            "f32"
        } else {
            "f64"
        }
    }

    /// Whether the W-sized products run in f32.
    pub fn single_products(self) -> bool {
        matches!(self, Self::F32 | Self::F32Act)
    }

    /// Whether the activations run in f32.
    pub fn single_activations(self) -> bool {
        self == Self::F32Act
    }
}

/// The network's layer matrices K_l rounded to f32, built once per parameter vector.
#[derive(Clone, Debug)]
pub(super) struct SingleWeights {
    /// K_l in layer order.
    pub(super) layers: Vec<SingleLayer>,
}

/// One K_l (rows × cols) in f32, stored both ways. The f32 kernel reads a left factor
/// in place when its columns are contiguous (unit row stride) and otherwise packs it on
/// every call: K_l X wants K_l column-major, K_lᵀ E wants K_lᵀ column-major, which is
/// K_l row-major. Keeping both copies (a few hundred KB) spares packing the weights in
/// every forward product; the arithmetic, and so the bits, are the same.
#[derive(Clone, Debug)]
pub(super) struct SingleLayer {
    row_major: Vec<f32>,
    col_major: Vec<f32>,
}

impl SingleWeights {
    /// From each layer's row-major K_l and its number of columns.
    pub(super) fn new<'k>(layers: impl Iterator<Item = (&'k [f64], usize)>) -> Self {
        Self {
            layers: layers
                .map(|(k, cols)| SingleLayer {
                    row_major: narrow_vec(k),
                    col_major: transpose_narrow(k, cols),
                })
                .collect(),
        }
    }
}

/// The row-major `k` (k.len() / `cols` rows) rounded to f32 and stored column-major.
fn transpose_narrow(k: &[f64], cols: usize) -> Vec<f32> {
    (0..cols)
        .flat_map(|c| k.iter().skip(c).step_by(cols))
        .map(|&x| x as f32)
        .collect()
}

fn narrow_vec(x: &[f64]) -> Vec<f32> {
    x.iter().map(|&v| v as f32).collect()
}

/// The f32 operands and result of one product, sized once with the workspace (empty for
/// f64 passes).
#[derive(Clone, Debug, Default)]
pub(super) struct SingleScratch {
    left: Vec<f32>,
    right: Vec<f32>,
    out: Vec<f32>,
}

impl SingleScratch {
    /// Room for every product of a network with input d, width W and up to `capacity`
    /// columns: operands of up to max(W, d) × 2·capacity, results of up to that or W ×
    /// max(W, d) (a weight gradient).
    pub(super) fn new(d: usize, w: usize, capacity: usize) -> Self {
        let rows = w.max(d);
        let operand = rows * 2 * capacity;
        Self {
            left: vec![0.0; operand],
            right: vec![0.0; operand],
            out: vec![0.0; operand.max(w * rows)],
        }
    }

    pub(super) fn bytes(&self) -> usize {
        (self.left.len() + self.right.len() + self.out.len()) * std::mem::size_of::<f32>()
    }
}

/// How a product's result enters its f64 destination C.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(super) enum Update {
    /// C ← A B (β = 0: the previous C is never read).
    Overwrite,
    /// C += A B (β = 1).
    Add,
}

/// The first `len` elements of `buf`, or a capacity error (the workspace was sized for
/// fewer columns; the pass checks the column count first, so this is a guard).
fn prefix(buf: &mut [f32], len: usize) -> Result<&mut [f32], BatchNetworkError> {
    let have = buf.len();
    buf.get_mut(..len).ok_or(BatchNetworkError::Dimension {
        what: "f32 scratch",
        expected: len,
        found: have,
    })
}

#[inline(always)]
fn narrow_body(src: &[f64], dst: &mut [f32]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = s as f32;
    }
}

#[inline(always)]
fn widen_body(src: &[f32], dst: &mut [f64]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d = f64::from(s);
    }
}

#[inline(always)]
fn widen_add_body(src: &[f32], dst: &mut [f64]) {
    for (d, &s) in dst.iter_mut().zip(src) {
        *d += f64::from(s);
    }
}

// The conversions run once per product over every operand element, so they are compiled
// for the widest instruction set, as the activation is (rounding f64 → f32 and widening
// are exact operations of IEEE 754: the same bits on every instruction set).
dispatched! {
    /// `dst ← src` rounded to f32, over the shorter of the two.
    fn narrow(src: &[f64], dst: &mut [f32]) => narrow_body
}

dispatched! {
    /// `dst ← src` widened to f64.
    fn widen_overwrite(src: &[f32], dst: &mut [f64]) => widen_body
}

dispatched! {
    /// `dst += src` widened to f64.
    fn widen_add(src: &[f32], dst: &mut [f64]) => widen_add_body
}

fn widen(src: &[f32], dst: &mut [f64], update: Update) {
    match update {
        Update::Overwrite => widen_overwrite(src, dst),
        Update::Add => widen_add(src, dst),
    }
}

/// The dense shape of a column- or row-major operand.
#[derive(Clone, Copy, Debug)]
pub(super) struct Dense {
    pub rows: usize,
    pub cols: usize,
    pub row_major: bool,
}

impl Dense {
    pub(super) fn col_major(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            row_major: false,
        }
    }

    pub(super) fn row_major(rows: usize, cols: usize) -> Self {
        Self {
            rows,
            cols,
            row_major: true,
        }
    }

    fn view<T>(self, data: &[T]) -> Result<MatRef<'_, T>, GemmError> {
        if self.row_major {
            MatRef::row_major(data, self.rows, self.cols)
        } else {
            MatRef::col_major(data, self.rows, self.cols)
        }
    }

    fn view_mut<T>(self, data: &mut [T]) -> Result<MatMut<'_, T>, GemmError> {
        if self.row_major {
            MatMut::row_major(data, self.rows, self.cols)
        } else {
            MatMut::col_major(data, self.rows, self.cols)
        }
    }
}

/// An operand of a product: an f64 matrix of dense shape `shape`, used as it is or
/// transposed, and for a layer matrix K_l its f32 copy (f32 products round any other
/// operand into the scratch).
#[derive(Clone, Copy, Debug)]
pub(super) struct Operand<'a> {
    data: &'a [f64],
    single: Option<&'a SingleLayer>,
    shape: Dense,
    transpose: bool,
}

impl<'a> Operand<'a> {
    /// A matrix of the pass (activations, cotangents, inputs).
    pub(super) fn new(data: &'a [f64], shape: Dense) -> Self {
        Self {
            data,
            single: None,
            shape,
            transpose: false,
        }
    }

    /// A row-major `rows × cols` layer matrix K_l and its f32 copies, if any.
    pub(super) fn weights(
        data: &'a [f64],
        single: Option<&'a SingleLayer>,
        rows: usize,
        cols: usize,
    ) -> Self {
        Self {
            single,
            ..Self::new(data, Dense::row_major(rows, cols))
        }
    }

    /// The transposed operand (no copy).
    pub(super) fn t(self) -> Self {
        Self {
            transpose: !self.transpose,
            ..self
        }
    }

    fn oriented<T>(&self, v: MatRef<'a, T>) -> MatRef<'a, T> {
        if self.transpose {
            v.t()
        } else {
            v
        }
    }

    fn double(self) -> Result<MatRef<'a, f64>, GemmError> {
        Ok(self.oriented(self.shape.view(self.data)?))
    }

    /// The f32 view: of the f32 copy of K_l whose columns are contiguous in this
    /// orientation, or of `data` rounded into `buf`.
    fn single(self, buf: &'a mut [f32]) -> Result<MatRef<'a, f32>, BatchNetworkError> {
        let Some(k) = self.single else {
            let dst = prefix(buf, self.data.len())?;
            narrow(self.data, dst);
            return Ok(self.oriented(self.shape.view(dst)?));
        };
        if self.transpose {
            // K_lᵀ of the row-major copy: column-major already.
            Ok(self.shape.view(&k.row_major)?.t())
        } else {
            let Dense { rows, cols, .. } = self.shape;
            Ok(Dense::col_major(rows, cols).view(&k.col_major)?)
        }
    }
}

/// `C ← A B` or `C += A B` (`update`) for an f64 destination `c` of dense shape
/// `c_shape`, the product in `precision`: on the f64 operands, or on their f32 views
/// with the result widened into C (each by its kernel, `network::gemm`).
pub(super) fn product(
    precision: Precision,
    a: Operand<'_>,
    b: Operand<'_>,
    c: &mut [f64],
    c_shape: Dense,
    update: Update,
    scratch: &mut SingleScratch,
) -> Result<(), BatchNetworkError> {
    if precision == Precision::F64 {
        let beta = match update {
            Update::Overwrite => 0.0,
            Update::Add => 1.0,
        };
        gemm(1.0, a.double()?, b.double()?, beta, c_shape.view_mut(c)?)?;
        return Ok(());
    }
    let SingleScratch { left, right, out } = scratch;
    let (a, b) = (a.single(left)?, b.single(right)?);
    let out = prefix(out, c.len())?;
    gemm(1.0f32, a, b, 0.0, c_shape.view_mut(out)?)?;
    widen(out, c, update);
    Ok(())
}

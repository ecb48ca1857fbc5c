//! The value network φ_θ(t, z) of the paper and its gradient, on fixed-size storage.
//!
//! # The function
//!
//! With s = (z, t) ∈ R^d, d = n + 1 (the time is the **last** coordinate and is not
//! scaled),
//!
//! ```text
//! φ_θ(s) = wᵀ N(s) + ½ sᵀ(AᵀA) s + cᵀ s + b
//! ```
//!
//! where A ∈ R^{r×d}, c ∈ R^d, b ∈ R, w ∈ R^W and N: R^d → R^W is a residual network
//! of depth nTh ≥ 1 and width W:
//!
//! ```text
//! a₀ = K₀ s + b₀,                 h₀ = σ(a₀)                       (K₀ ∈ R^{W×d})
//! a_i = K_i h_{i−1} + b_i,        h_i = h_{i−1} + (1/(nTh−1)) σ(a_i)   (K_i ∈ R^{W×W}),
//!                                  i = 1 … nTh−1
//! N(s) = h_{nTh−1}
//! ```
//!
//! (with nTh = 1 there is no residual layer and N(s) = h₀). The activation is the
//! antiderivative of tanh, evaluated in a form that cannot overflow:
//!
//! ```text
//! σ(x) = log(eˣ + e⁻ˣ) = |x| + ln(1 + e^{−2|x|}),   σ'(x) = tanh x,   σ''(x) = 1 − tanh² x.
//! ```
//!
//! (σ(x) = ln cosh x + ln 2; the constant ln 2 is part of the paper's definition.)
//!
//! # The gradient
//!
//! ∇_sφ is computed by hand-written reverse mode, which costs one more pass over the
//! weights than the forward pass:
//!
//! ```text
//! g ← w
//! for i = nTh−1 down to 1:   g ← g + (1/(nTh−1)) K_iᵀ (tanh(a_i) ⊙ g)
//! ∇_s φ = K₀ᵀ (tanh(a₀) ⊙ g) + AᵀA s + c
//! ```
//!
//! The first n components are ∇_zφ (the adjoint p of the control problem), the last is
//! ∂φ/∂t.
//!
//! # Parameters
//!
//! All parameters live in one flat slice in the order documented on [`NetworkShape`]
//! (the same order is used by the weight blob, `weights.json` and the trainer).
//! [`ValueNetwork`] borrows that slice and never copies it, so on the target the weights
//! are read directly from flash. Its dimensions are const generics, so every scratch
//! buffer is a fixed-size array on the stack; see [`ValueNetwork::SCRATCH_BYTES`].
//!
//! # Performance
//!
//! For the quadrotor (d = 13, W = 128, nTh = 4) one [`ValueNetwork::value_gradient`] is
//! about 2·d·W + 2·(nTh−1)·W² ≈ 1.0·10⁵ multiply-adds, all in two small private kernels
//! (a four-row dot-product matrix–vector product and a column-strip transposed product)
//! that load each weight exactly once, plus 4·W evaluations of σ and tanh that share
//! one exponential each. [`ValueNetwork::gradient`] skips the last layer's σ when the
//! value is not needed.

use core::fmt;

use serde::{Deserialize, Serialize};

use crate::scalar::Real;

mod runtime;
pub use runtime::RuntimeValueNetwork;

// ---------------------------------------------------------------------------------------
// Errors
// ---------------------------------------------------------------------------------------

/// Why a network could not be built or evaluated.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum NetworkError {
    /// The parameter slice does not have the length the shape requires.
    ParameterCount {
        /// Length required by the shape ([`NetworkShape::param_count`]).
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The state `z` does not have length n = d − 1.
    StateDimension {
        /// n = d − 1.
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The output slice for ∇_zφ does not have length n = d − 1.
    GradientDimension {
        /// n = d − 1.
        expected: usize,
        /// Length of the slice given.
        found: usize,
    },
    /// The shape is unusable: width, depth or rank 0, input dimension below 2, or a
    /// parameter count that overflows `usize`.
    InvalidShape,
    /// An input (t or a component of z) or a parameter is NaN or ±∞.
    NonFinite,
    /// The inputs and parameters were finite but the result overflowed to ±∞ or NaN.
    NonFiniteResult,
}

impl fmt::Display for NetworkError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::ParameterCount { expected, found } => write!(
                f,
                "value network: expected {expected} parameters, found {found}"
            ),
            Self::StateDimension { expected, found } => write!(
                f,
                "value network: expected a state of dimension {expected}, found {found}"
            ),
            Self::GradientDimension { expected, found } => write!(
                f,
                "value network: expected a gradient buffer of length {expected}, found {found}"
            ),
            Self::InvalidShape => write!(
                f,
                "value network: invalid shape (width, depth and rank must be at least 1, \
                 the input dimension at least 2, and the parameter count must fit in usize)"
            ),
            Self::NonFinite => write!(f, "value network: non-finite input or parameter"),
            Self::NonFiniteResult => write!(f, "value network: the result is not finite"),
        }
    }
}

// ---------------------------------------------------------------------------------------
// Activation
// ---------------------------------------------------------------------------------------

/// Below this |x|, tanh is taken from libm; above it, from the e^{−2|x|} that σ needs
/// anyway (saves one libm call per unit). At |x| ≥ 0.55, e^{−2|x|} ≤ 1/3, so
/// (1 − e)/(1 + e) has no cancellation and is accurate to a few ulps; below it the
/// subtraction would lose digits. 0.55 ≈ ln(3)/2 is also where libm's tanh switches
/// formulas.
const TANH_FROM_EXP_ABOVE: f64 = 0.55;

/// The activation σ(x) = log(eˣ + e⁻ˣ) = |x| + ln(1 + e^{−2|x|}).
///
/// Evaluated in the stable form: e^{−2|x|} ∈ (0, 1] never overflows, so σ is finite for
/// every finite x and equals |x| to rounding once |x| exceeds about 9 (f32) or 19 (f64).
/// σ(x) = ln cosh x + ln 2 ≥ ln 2. NaN gives NaN.
///
/// This is the one definition used by the controller and the trainer.
#[inline]
pub fn log_cosh_activation<S: Real>(x: S) -> S {
    let ax = x.abs();
    ax + (-(ax + ax)).exp().ln_1p()
}

/// σ'(x) = tanh x, the derivative of [`log_cosh_activation`].
///
/// Computed as in [`log_cosh_with_derivative`] (bit-identical to its second output);
/// agrees with libm's tanh to a few ulps. NaN gives NaN.
#[inline]
pub fn log_cosh_derivative<S: Real>(x: S) -> S {
    let ax = x.abs();
    tanh_from_exp(x, ax, (-(ax + ax)).exp())
}

/// σ''(x) = 1 − tanh² x = sech² x, the second derivative of [`log_cosh_activation`].
///
/// Evaluated as 4e/(1 + e)² with e = e^{−2|x|}, which (unlike 1 − tanh²) keeps full
/// relative accuracy for large |x|. NaN gives NaN.
#[inline]
pub fn log_cosh_second_derivative<S: Real>(x: S) -> S {
    let ax = x.abs();
    let e = (-(ax + ax)).exp();
    let one_e = S::ONE + e;
    (S::TWO + S::TWO) * e / (one_e * one_e)
}

/// (σ(x), σ'(x)) from a single exponential: bit-identical to
/// ([`log_cosh_activation`]`(x)`, [`log_cosh_derivative`]`(x)`).
///
/// The network's forward pass needs both at every unit; sharing e^{−2|x|} saves one
/// transcendental function per unit.
#[inline]
pub fn log_cosh_with_derivative<S: Real>(x: S) -> (S, S) {
    let ax = x.abs();
    let e = (-(ax + ax)).exp();
    (ax + e.ln_1p(), tanh_from_exp(x, ax, e))
}

/// tanh x given |x| and e = e^{−2|x|}.
#[inline]
fn tanh_from_exp<S: Real>(x: S, ax: S, e: S) -> S {
    // NaN fails the comparison and goes to the second branch, which propagates it.
    let t = if ax < S::from_f64(TANH_FROM_EXP_ABOVE) {
        ax.tanh()
    } else {
        (S::ONE - e) / (S::ONE + e)
    };
    if x < S::ZERO {
        -t
    } else {
        t
    }
}

// ---------------------------------------------------------------------------------------
// Shape and parameter layout
// ---------------------------------------------------------------------------------------

/// The dimensions of a value network, and the layout of its flat parameter vector.
///
/// # Parameter order
///
/// The parameters θ are one flat array (the blob's payload, `weights.json`'s `params`,
/// the trainer's θ), the tensors concatenated in this order **without padding**
/// (d = `input_dim`, W = `width`, nTh = `depth`, r = `rank`):
///
/// | position | name | shape (rows × cols) | length | offset |
/// |---|---|---|---|---|
/// | 0 | `K0` | W × d | W·d | 0 |
/// | 1 | `b0` | W | W | W·d |
/// | 2l (l = 1 … nTh−1) | `K{l}` | W × W | W² | W·d + W + (l−1)(W² + W) |
/// | 2l + 1 | `b{l}` | W | W | offset(`K{l}`) + W² |
/// | 2·nTh | `w` | W | W | P₀ := W·d + W + (nTh−1)(W² + W) |
/// | 2·nTh + 1 | `A` | r × d | r·d | P₀ + W |
/// | 2·nTh + 2 | `c` | d | d | P₀ + W + r·d |
/// | 2·nTh + 3 | `b` | 1 | 1 | P₀ + W + r·d + d |
///
/// Total ([`param_count`](Self::param_count)):
/// W·d + W + (nTh−1)(W² + W) + W + r·d + d + 1.
///
/// Matrices are **row-major**: element (i, j) of a matrix with `cols` columns is at
/// `offset + i·cols + j`. Row i of `K0` gives the pre-activation of hidden unit i; column
/// j of `K0` and of `A` multiplies s_j, where s_j = z_j for j < n and s_n = t (time
/// last). `K{l}` maps h_{l−1} to a_l, so it is exactly a PyTorch `nn.Linear(W, W).weight`
/// (out × in). In NumPy: `K0 = theta[0 : W*d].reshape(W, d)` (C order),
/// `b0 = theta[W*d : W*d + W]`, and so on; the names are those printed by
/// [`Tensor`]'s `Display`. [`tensors`](Self::tensors) yields every tensor's name, shape
/// and offset in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetworkShape {
    /// d = n + 1: the state dimension plus one for the time.
    pub input_dim: usize,
    /// W: the number of units of every hidden layer.
    pub width: usize,
    /// nTh ≥ 1: the number of layers of the residual network (1 opening layer plus
    /// nTh − 1 residual layers).
    pub depth: usize,
    /// r: the number of rows of A in the quadratic term ½ sᵀAᵀA s.
    pub rank: usize,
}

impl NetworkShape {
    /// The paper's architecture for a state of dimension `n`: d = n + 1, width 128,
    /// depth 4, rank min(10, n + 1).
    pub const fn paper(n: usize) -> Self {
        let d = n.saturating_add(1);
        NetworkShape {
            input_dim: d,
            width: 128,
            depth: 4,
            rank: if d < 10 { d } else { 10 },
        }
    }

    /// n = d − 1, the dimension of the state z (0 for an invalid `input_dim` of 0).
    pub const fn state_dim(&self) -> usize {
        self.input_dim.saturating_sub(1)
    }

    /// The number of tensors in the parameter order: 2·nTh + 4 (saturating).
    pub const fn tensor_count(&self) -> usize {
        self.depth.saturating_mul(2).saturating_add(4)
    }

    /// Total number of parameters, W·d + W + (nTh−1)(W² + W) + W + r·d + d + 1, or `None`
    /// when the depth is 0 or the count overflows `usize` (shapes can come from
    /// untrusted blobs).
    pub const fn param_count(&self) -> Option<usize> {
        // `?` is not allowed in const fn; this macro is its stand-in.
        macro_rules! tri {
            ($e:expr) => {
                match $e {
                    Some(v) => v,
                    None => return None,
                }
            };
        }
        let (d, w, r) = (self.input_dim, self.width, self.rank);
        let hidden = tri!(self.depth.checked_sub(1));
        let first = tri!(tri!(w.checked_mul(d)).checked_add(w));
        let layer = tri!(tri!(w.checked_mul(w)).checked_add(w));
        let residual = tri!(hidden.checked_mul(layer));
        let head =
            tri!(tri!(tri!(w.checked_add(tri!(r.checked_mul(d)))).checked_add(d)).checked_add(1));
        tri!(first.checked_add(residual)).checked_add(head)
    }

    /// Checks that the shape can be evaluated: width, depth and rank at least 1, input
    /// dimension at least 2 (n ≥ 1), and a parameter count that fits in `usize`.
    pub const fn validate(&self) -> Result<(), NetworkError> {
        if self.width == 0 || self.depth == 0 || self.rank == 0 || self.input_dim < 2 {
            return Err(NetworkError::InvalidShape);
        }
        match self.param_count() {
            Some(_) => Ok(()),
            None => Err(NetworkError::InvalidShape),
        }
    }

    /// The tensors of the parameter order, with their shapes and offsets, in order.
    ///
    /// Fails with [`NetworkError::InvalidShape`] when [`validate`](Self::validate) does,
    /// so every offset and length yielded fits in `usize`.
    pub fn tensors(&self) -> Result<Tensors, NetworkError> {
        self.validate()?;
        Ok(Tensors {
            shape: *self,
            index: 0,
            offset: 0,
        })
    }

    /// The position, shape and offset of one tensor, or `None` if the shape is invalid or
    /// has no such tensor (e.g. `K(l)` with l ≥ nTh).
    pub fn tensor(&self, name: Tensor) -> Option<TensorInfo> {
        self.tensors().ok()?.find(|info| info.name == name)
    }
}

/// The name of one tensor of the parameter order (see [`NetworkShape`]).
///
/// `Display` writes the names used in `weights.json` and the documentation: `K0`, `b0`,
/// `K1`, `b1`, …, `w`, `A`, `c`, `b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Tensor {
    /// K_l, the weight matrix of layer l (W × d for l = 0, W × W otherwise).
    K(usize),
    /// b_l, the bias of layer l (length W).
    Bias(usize),
    /// w, the output weights of the residual network (length W).
    W,
    /// A, the factor of the quadratic term (r × d).
    A,
    /// c, the linear term (length d).
    C,
    /// b, the constant term (a single scalar).
    B,
}

impl fmt::Display for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::K(l) => write!(f, "K{l}"),
            Self::Bias(l) => write!(f, "b{l}"),
            Self::W => f.write_str("w"),
            Self::A => f.write_str("A"),
            Self::C => f.write_str("c"),
            Self::B => f.write_str("b"),
        }
    }
}

/// Where one tensor lives in the flat parameter vector.
///
/// Vectors are reported as `rows` = length, `cols` = 1; the scalar `b` as 1 × 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// Which tensor.
    pub name: Tensor,
    /// Number of rows (the length, for a vector).
    pub rows: usize,
    /// Number of columns (1 for a vector).
    pub cols: usize,
    /// Index of the tensor's first element in the flat parameter vector.
    pub offset: usize,
}

impl TensorInfo {
    /// Number of elements, rows · cols.
    pub const fn len(&self) -> usize {
        self.rows.saturating_mul(self.cols)
    }

    /// `true` when the tensor has no elements (never, for a valid shape).
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index range `offset .. offset + len` of the tensor in the flat vector.
    pub const fn range(&self) -> core::ops::Range<usize> {
        self.offset..self.offset.saturating_add(self.len())
    }
}

/// Iterator over the [`TensorInfo`]s of a valid shape, in parameter order
/// (from [`NetworkShape::tensors`]).
#[derive(Clone, Debug)]
pub struct Tensors {
    shape: NetworkShape,
    index: usize,
    offset: usize,
}

impl Iterator for Tensors {
    type Item = TensorInfo;

    fn next(&mut self) -> Option<TensorInfo> {
        let NetworkShape {
            input_dim: d,
            width: w,
            depth,
            rank,
        } = self.shape;
        let i = self.index;
        let two_depth = depth.saturating_mul(2);
        let (name, rows, cols) = if i < two_depth {
            let layer = i / 2;
            match (i % 2, layer) {
                (0, 0) => (Tensor::K(0), w, d),
                (0, _) => (Tensor::K(layer), w, w),
                _ => (Tensor::Bias(layer), w, 1),
            }
        } else {
            match i - two_depth {
                0 => (Tensor::W, w, 1),
                1 => (Tensor::A, rank, d),
                2 => (Tensor::C, d, 1),
                3 => (Tensor::B, 1, 1),
                _ => return None,
            }
        };
        let info = TensorInfo {
            name,
            rows,
            cols,
            offset: self.offset,
        };
        // The shape was validated, so the total (hence every partial sum) fits in usize;
        // saturating arithmetic only keeps this obviously panic-free.
        self.offset = self.offset.saturating_add(info.len());
        self.index = i.saturating_add(1);
        Some(info)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.shape.tensor_count().saturating_sub(self.index);
        (left, Some(left))
    }
}

impl ExactSizeIterator for Tensors {}

impl core::iter::FusedIterator for Tensors {}

// ---------------------------------------------------------------------------------------
// Kernels
// ---------------------------------------------------------------------------------------
//
// The two products below are where the time goes (≈ 10⁵ multiply-adds per gradient for
// the quadrotor). Both take the matrix as a flat row-major slice (it may live in flash),
// load each weight exactly once, and have no bounds checks in their inner loops:
// * `matvec` (y = K x): four rows per pass with four independent dot-product
//   accumulators, so each x value is loaded once per four weights.
// * `matvec_t_acc` (y += Kᵀ v): strips of 16 columns whose 16 sums stay in registers
//   while the strip walks down all rows (see its doc for why not a row axpy).
// The inner loops run over `chunks_exact` of every stream and match the chunks as
// fixed-size slice patterns, so LLVM sees constant offsets (immediate-offset loads, one
// address update per stream per step). Plain `a*b + c` rather than `mul_add`: libm's
// fma is a slow software routine; the target's VMLA/VFMA takes `a*b + c` directly when
// LLVM is allowed to use it.
//
// Addressing on ARMv7-M: VLDR only has an immediate offset of ±1020 bytes. With W = 128
// (f32) a row is 512 bytes, so rows 0 and 1 of a block are reachable from one base but
// rows 2 and 3 are not, and when LLVM knows the stride it materialises a separate
// address for nearly every weight of rows 2 and 3 (measured: 2.9 instructions per
// multiply-add in `matvec`). Passing rows 2–3 through `core::hint::black_box` makes
// them a second base pointer (a few instructions per block of four rows, not per
// weight). `black_box` only affects code generation, never the result.
//
// Measured on thumbv7em-none-eabihf (rustc 1.95, opt-level 3, QEMU instruction count,
// one f32 quadrotor `value_gradient`, 340k instructions in total): `matvec` 2.48 and
// `matvec_t_acc` 2.24 instructions per multiply-add over the 128 × 128 layers; the
// rest is σ/tanh (libm exp, log1p, tanh: ≈ 75k) and the activation loops (≈ 22k). The
// floor of this scalar-load form is about 2.25 for `matvec` (one VLDR per weight, one
// VMLA, a quarter of an x load); going lower needs multi-register loads (VLDM), which
// LLVM does not form here.
//
// The matrix slice must hold ROWS·COLS elements; the callers guarantee exactly that
// (the parameter slice is split by `ValueNetwork::new`). A shorter slice would leave
// some outputs unwritten but can never panic.

/// Four rows of a matrix.
type Rows4<'a, S> = (&'a [S], &'a [S], &'a [S], &'a [S]);

/// Splits a block of four rows of `cols` elements into its rows (`None` only if the
/// block is too short, which the callers rule out).
#[inline(always)]
fn four_rows<S>(block: &[S], cols: usize) -> Option<Rows4<'_, S>> {
    let (r01, r23) = block.split_at_checked(2 * cols)?;
    // See "Addressing" above: a separate base pointer for rows 2 and 3.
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
fn dot_row<S: Real>(row: &[S], x: &[S]) -> S {
    let mut acc = S::ZERO;
    let rc = row.chunks_exact(4);
    let xc = x.chunks_exact(4);
    let (rr, xr) = (rc.remainder(), xc.remainder());
    for (r, xs) in rc.zip(xc) {
        if let ([p0, p1, p2, p3], [x0, x1, x2, x3]) = (r, xs) {
            acc = acc + *p0 * *x0 + *p1 * *x1 + *p2 * *x2 + *p3 * *x3;
        }
    }
    for (&p, &xj) in rr.iter().zip(xr) {
        acc += p * xj;
    }
    acc
}

/// y = K x with K: ROWS × COLS, row-major.
#[inline(never)]
fn matvec<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[S],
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
                s0 = s0 + *a0 * *x0 + *a1 * *x1 + *a2 * *x2 + *a3 * *x3;
                s1 = s1 + *b0 * *x0 + *b1 * *x1 + *b2 * *x2 + *b3 * *x3;
                s2 = s2 + *c0 * *x0 + *c1 * *x1 + *c2 * *x2 + *c3 * *x3;
                s3 = s3 + *d0 * *x0 + *d1 * *x1 + *d2 * *x2 + *d3 * *x3;
            }
        }
        for ((((&xj, &a), &b), &c), &d) in xr.iter().zip(e0).zip(e1).zip(e2).zip(e3) {
            s0 += a * xj;
            s1 += b * xj;
            s2 += c * xj;
            s3 += d * xj;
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
fn column_strip<S: Real, const N: usize>(k: &[S], cols: usize, col0: usize, v: &[S], y: &mut [S]) {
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
                *a += w * vi;
            }
        }
    }
    for (yj, a) in ys.iter_mut().zip(acc) {
        *yj = a;
    }
}

/// y ← y + Kᵀ v with K: ROWS × COLS, row-major.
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
fn matvec_t_acc<S: Real, const ROWS: usize, const COLS: usize>(
    k: &[S],
    v: &[S; ROWS],
    y: &mut [S; COLS],
) {
    let mut col0 = 0;
    while col0 + 16 <= COLS {
        column_strip::<S, 16>(k, COLS, col0, v, y);
        col0 += 16;
    }
    if col0 + 12 <= COLS {
        column_strip::<S, 12>(k, COLS, col0, v, y);
        col0 += 12;
    }
    if col0 + 8 <= COLS {
        column_strip::<S, 8>(k, COLS, col0, v, y);
        col0 += 8;
    }
    if col0 + 4 <= COLS {
        column_strip::<S, 4>(k, COLS, col0, v, y);
        col0 += 4;
    }
    while col0 < COLS {
        column_strip::<S, 1>(k, COLS, col0, v, y);
        col0 += 1;
    }
}

// ---------------------------------------------------------------------------------------
// The network
// ---------------------------------------------------------------------------------------

/// φ_θ and ∂φ/∂t at one point, returned by [`ValueNetwork::value_gradient`] (which
/// writes ∇_zφ into the caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValueGradient<S> {
    /// φ_θ(t, z).
    pub value: S,
    /// ∂φ_θ/∂t (t, z).
    pub time_derivative: S,
}

/// The value network with compile-time dimensions, borrowing its parameters.
///
/// `D` = d = n + 1 (input dimension, time last), `W` = width, `NTH` = depth nTh ≥ 1,
/// `R` = rank r of A. `params` is the flat vector in the order documented on
/// [`NetworkShape`]; it is borrowed, never copied (on the target it points into flash).
///
/// Evaluation allocates nothing: all scratch is fixed-size arrays on the stack, at most
/// [`SCRATCH_BYTES`](Self::SCRATCH_BYTES) bytes (about 3.7 KiB for the quadrotor in f32).
#[derive(Clone, Copy, Debug)]
pub struct ValueNetwork<'a, S, const D: usize, const W: usize, const NTH: usize, const R: usize> {
    params: &'a [S],
    /// K₀ (W × D).
    k0: &'a [S],
    /// b₀ (W).
    b0: &'a [S],
    /// (K_i, b_i) for i = 1 … nTh−1, each W² + W elements.
    residual: &'a [S],
    /// w (W).
    w: &'a [S],
    /// A (R × D).
    a: &'a [S],
    /// c (D).
    c: &'a [S],
    /// b.
    b: S,
}

impl<'a, S: Real, const D: usize, const W: usize, const NTH: usize, const R: usize>
    ValueNetwork<'a, S, D, W, NTH, R>
{
    /// The shape these const parameters describe.
    pub const SHAPE: NetworkShape = NetworkShape {
        input_dim: D,
        width: W,
        depth: NTH,
        rank: R,
    };

    /// n = D − 1, the length of z and of the ∇_zφ buffer.
    pub const STATE_DIM: usize = D.saturating_sub(1);

    /// Upper bound of the bytes of scratch arrays that
    /// [`value_gradient`](Self::value_gradient) keeps on the stack:
    /// (2·D + R + (3 + NTH)·W) scalars (s, ∇_sφ, A s, pre-activations, h, g, and the tanh
    /// of every layer). The compiler's own spills come on top.
    pub const SCRATCH_BYTES: usize = core::mem::size_of::<S>().saturating_mul(
        D.saturating_mul(2)
            .saturating_add(R)
            .saturating_add(W.saturating_mul(NTH.saturating_add(3))),
    );

    /// Wraps a parameter slice in the order of [`NetworkShape`].
    ///
    /// Errors: [`NetworkError::InvalidShape`] if the const dimensions are unusable
    /// (see [`NetworkShape::validate`]), [`NetworkError::ParameterCount`] if
    /// `params.len()` is not [`NetworkShape::param_count`], [`NetworkError::NonFinite`]
    /// if any parameter is NaN or ±∞ (checked once here, so that evaluation does not
    /// have to).
    ///
    /// That check reads every parameter (measured: 0.23 M instructions for the
    /// quadrotor's 51 600 on a Cortex-M4): build the network once at start-up and keep
    /// it, not once per control step. It is `Copy` and only holds slices of `params`.
    pub fn new(params: &'a [S]) -> Result<Self, NetworkError> {
        let shape = Self::SHAPE;
        shape.validate()?;
        let expected = shape.param_count().ok_or(NetworkError::InvalidShape)?;
        if params.len() != expected {
            return Err(NetworkError::ParameterCount {
                expected,
                found: params.len(),
            });
        }
        if !params.iter().all(|p| p.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        // The lengths below sum to `expected` (validated, so no overflow), hence every
        // split succeeds; the checked forms only make that visible to the compiler.
        let split = |s: &'a [S], n: usize| s.split_at_checked(n).ok_or(NetworkError::InvalidShape);
        let (k0, rest) = split(params, W * D)?;
        let (b0, rest) = split(rest, W)?;
        let (residual, rest) = split(rest, (NTH - 1) * (W * W + W))?;
        let (w, rest) = split(rest, W)?;
        let (a, rest) = split(rest, R * D)?;
        let (c, rest) = split(rest, D)?;
        let b = match rest {
            [b] => *b,
            _ => return Err(NetworkError::InvalidShape),
        };
        Ok(Self {
            params,
            k0,
            b0,
            residual,
            w,
            a,
            c,
            b,
        })
    }

    /// The parameter slice this network borrows.
    pub fn params(&self) -> &'a [S] {
        self.params
    }

    /// The shape, [`Self::SHAPE`].
    pub const fn shape(&self) -> NetworkShape {
        Self::SHAPE
    }

    /// φ_θ(t, z).
    ///
    /// Errors: [`NetworkError::StateDimension`] if `z.len() != D − 1`,
    /// [`NetworkError::NonFinite`] if t or z is not finite,
    /// [`NetworkError::NonFiniteResult`] if the value overflows.
    pub fn value(&self, t: S, z: &[S]) -> Result<S, NetworkError> {
        let s = Self::input(t, z)?;
        let mut pre = [S::ZERO; W];
        let mut h = [S::ZERO; W];

        // Opening layer.
        matvec::<S, W, D>(self.k0, &s, &mut pre);
        for ((hj, &aj), &bj) in h.iter_mut().zip(&pre).zip(self.b0) {
            *hj = log_cosh_activation(aj + bj);
        }
        // Residual layers.
        let step = Self::residual_step();
        for (k, bias) in self.residual_layers() {
            matvec::<S, W, W>(k, &h, &mut pre);
            for ((hj, &aj), &bj) in h.iter_mut().zip(&pre).zip(bias) {
                *hj += step * log_cosh_activation(aj + bj);
            }
        }

        let mut as_ = [S::ZERO; R];
        matvec::<S, R, D>(self.a, &s, &mut as_);
        let value = self.head(&h, &s, &as_);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(NetworkError::NonFiniteResult)
        }
    }

    /// φ_θ(t, z) and its gradient: ∇_zφ is written into `grad_z`, the value and ∂φ/∂t are
    /// returned.
    ///
    /// Errors: [`NetworkError::StateDimension`] if `z.len() != D − 1`,
    /// [`NetworkError::GradientDimension`] if `grad_z.len() != D − 1`,
    /// [`NetworkError::NonFinite`] if t or z is not finite (then `grad_z` is untouched),
    /// [`NetworkError::NonFiniteResult`] if the value or a derivative overflows (then
    /// `grad_z` holds the non-finite gradient).
    pub fn value_gradient(
        &self,
        t: S,
        z: &[S],
        grad_z: &mut [S],
    ) -> Result<ValueGradient<S>, NetworkError> {
        self.evaluate::<true>(t, z, grad_z)
    }

    /// ∇_zφ (written into `grad_z`) and ∂φ/∂t (returned), without φ itself.
    ///
    /// What the controller needs (p = ∇_zφ); a little cheaper than
    /// [`value_gradient`](Self::value_gradient) because the last layer's σ (only used
    /// by the value) is skipped. The gradient is bit-identical to `value_gradient`'s.
    /// Errors as for [`value_gradient`](Self::value_gradient).
    pub fn gradient(&self, t: S, z: &[S], grad_z: &mut [S]) -> Result<S, NetworkError> {
        self.evaluate::<false>(t, z, grad_z)
            .map(|r| r.time_derivative)
    }

    /// Forward pass storing tanh(a_i), then the reverse pass; φ only if `WITH_VALUE`
    /// (otherwise `value` is 0).
    #[inline(always)]
    fn evaluate<const WITH_VALUE: bool>(
        &self,
        t: S,
        z: &[S],
        grad_z: &mut [S],
    ) -> Result<ValueGradient<S>, NetworkError> {
        if grad_z.len() != Self::STATE_DIM {
            return Err(NetworkError::GradientDimension {
                expected: Self::STATE_DIM,
                found: grad_z.len(),
            });
        }
        let s = Self::input(t, z)?;
        let step = Self::residual_step();

        // Forward, keeping tanh(a_i) of every layer for the backward pass (a_i itself is
        // not needed again: σ' = tanh is all the reverse pass uses). The last layer's
        // h is only needed for the value.
        let mut pre = [S::ZERO; W];
        let mut h = [S::ZERO; W];
        let mut tanh = [[S::ZERO; W]; NTH];
        let (tanh0, tanh_residual) = match tanh.split_first_mut() {
            Some(split) => split,
            None => return Err(NetworkError::InvalidShape),
        };
        matvec::<S, W, D>(self.k0, &s, &mut pre);
        if WITH_VALUE || NTH > 1 {
            for (((hj, tj), &aj), &bj) in h.iter_mut().zip(tanh0.iter_mut()).zip(&pre).zip(self.b0)
            {
                let (sigma, tau) = log_cosh_with_derivative(aj + bj);
                *hj = sigma;
                *tj = tau;
            }
        } else {
            for ((tj, &aj), &bj) in tanh0.iter_mut().zip(&pre).zip(self.b0) {
                *tj = log_cosh_derivative(aj + bj);
            }
        }
        for (layer, ((k, bias), tanh_i)) in self
            .residual_layers()
            .zip(tanh_residual.iter_mut())
            .enumerate()
        {
            matvec::<S, W, W>(k, &h, &mut pre);
            // `layer` counts from 0 for K₁, so the last residual layer is NTH − 2.
            if WITH_VALUE || layer + 2 < NTH {
                for (((hj, tj), &aj), &bj) in
                    h.iter_mut().zip(tanh_i.iter_mut()).zip(&pre).zip(bias)
                {
                    let (sigma, tau) = log_cosh_with_derivative(aj + bj);
                    *hj += step * sigma;
                    *tj = tau;
                }
            } else {
                for ((tj, &aj), &bj) in tanh_i.iter_mut().zip(&pre).zip(bias) {
                    *tj = log_cosh_derivative(aj + bj);
                }
            }
        }
        let mut as_ = [S::ZERO; R];
        matvec::<S, R, D>(self.a, &s, &mut as_);
        let value = if WITH_VALUE {
            self.head(&h, &s, &as_)
        } else {
            S::ZERO
        };

        // Backward. g = ∂φ/∂h_i, starting from ∂φ/∂h_{nTh−1} = w. `pre` is reused for
        // the cotangent of the pre-activations.
        let mut g = [S::ZERO; W];
        for (gj, &wj) in g.iter_mut().zip(self.w) {
            *gj = wj;
        }
        for ((k, _bias), tanh_i) in self.residual_layers().rev().zip(tanh_residual.iter().rev()) {
            for ((uj, &gj), &tj) in pre.iter_mut().zip(&g).zip(tanh_i) {
                *uj = step * (tj * gj);
            }
            matvec_t_acc::<S, W, W>(k, &pre, &mut g);
        }
        for ((uj, &gj), &tj) in pre.iter_mut().zip(&g).zip(tanh0.iter()) {
            *uj = tj * gj;
        }
        // ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s).
        let mut grad_s = [S::ZERO; D];
        for (gs, &cj) in grad_s.iter_mut().zip(self.c) {
            *gs = cj;
        }
        matvec_t_acc::<S, W, D>(self.k0, &pre, &mut grad_s);
        matvec_t_acc::<S, R, D>(self.a, &as_, &mut grad_s);

        let (time_derivative, grad_state) = match grad_s.split_last() {
            Some(split) => (*split.0, split.1),
            None => return Err(NetworkError::InvalidShape),
        };
        let mut finite = value.is_finite() && time_derivative.is_finite();
        for (dst, &src) in grad_z.iter_mut().zip(grad_state) {
            *dst = src;
            finite &= src.is_finite();
        }
        if finite {
            Ok(ValueGradient {
                value,
                time_derivative,
            })
        } else {
            Err(NetworkError::NonFiniteResult)
        }
    }

    /// s = (z, t) after checking the length and finiteness of the inputs.
    #[inline]
    fn input(t: S, z: &[S]) -> Result<[S; D], NetworkError> {
        if z.len() != Self::STATE_DIM {
            return Err(NetworkError::StateDimension {
                expected: Self::STATE_DIM,
                found: z.len(),
            });
        }
        if !t.is_finite() || !z.iter().all(|x| x.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        let mut s = [S::ZERO; D];
        for (dst, &src) in s.iter_mut().zip(z) {
            *dst = src;
        }
        if let Some(last) = s.last_mut() {
            *last = t;
        }
        Ok(s)
    }

    /// (K_i, b_i) for i = 1 … nTh−1, in order.
    #[inline]
    fn residual_layers(&self) -> impl DoubleEndedIterator<Item = (&'a [S], &'a [S])> {
        // `new` split `residual` into exactly (nTh − 1) layers of W² + W elements, so
        // every chunk splits; `filter_map` only keeps this free of panicking paths.
        self.residual
            .chunks_exact(W * W + W)
            .filter_map(|layer| layer.split_at_checked(W * W))
    }

    /// 1/(nTh − 1), the weight of every residual branch (unused when nTh = 1).
    #[inline]
    fn residual_step() -> S {
        S::ONE / S::from_usize(NTH.saturating_sub(1).max(1))
    }

    /// wᵀh + ½‖A s‖² + cᵀs + b, given `as_` = A s.
    #[inline]
    fn head(&self, h: &[S; W], s: &[S; D], as_: &[S; R]) -> S {
        let quad = dot_row(as_, as_);
        dot_row(self.w, h) + S::HALF * quad + dot_row(self.c, s) + self.b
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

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
//! about 2·d·W + 2·(nTh−1)·W² ≈ 1.0·10⁵ multiply-adds, all in two private kernels (y = K x
//! and y += Kᵀ v) that load each weight exactly once, plus 4·W evaluations of σ and tanh
//! that share one exponential each. [`ValueNetwork::gradient`] skips the last layer's σ
//! when the value is not needed.
//!
//! For f32 on ARM hard-float targets (the Cortex-M4F firmware) the two kernels are
//! inline assembly: 8-row blocks, multi-register loads (VLDM) of 12 weights at a time
//! and VMLA.F32, 1.13 instructions per multiply-add; f32 σ and tanh are a short
//! rational evaluation instead of libm (about 59 instructions per unit for both). One
//! f32 quadrotor `gradient` costs 148 k instructions on a Cortex-M4 (was 441 k with
//! `-C target-cpu=cortex-m4`, 335 k without), 3.6 KiB of stack; see
//! `docs/perf/cortex-m4.md`. The assembly rounds exactly like the portable kernels, so
//! the host and the target give the same bits; [`check_f32_kernels`] checks that on
//! the device.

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

/// The activation σ(x) = log(eˣ + e⁻ˣ) = |x| + ln(1 + e^{−2|x|}).
///
/// Evaluated in the stable form: e^{−2|x|} ∈ (0, 1] never overflows, so σ is finite for
/// every finite x and equals |x| to rounding once |x| exceeds about 9 (f32) or 19 (f64).
/// σ(x) = ln cosh x + ln 2 ≥ ln 2. NaN gives NaN.
///
/// This is the one definition used by the controller and the trainer. It is the first
/// output of [`Real::log_cosh_tanh`] (see [`log_cosh_with_derivative`] for how each
/// precision evaluates it).
#[inline]
pub fn log_cosh_activation<S: Real>(x: S) -> S {
    x.log_cosh_tanh().0
}

/// σ'(x) = tanh x, the derivative of [`log_cosh_activation`].
///
/// Bit-identical to the second output of [`log_cosh_with_derivative`]; agrees with
/// libm's tanh to a few ulps (full relative accuracy down to the smallest |x|). NaN
/// gives NaN.
#[inline]
pub fn log_cosh_derivative<S: Real>(x: S) -> S {
    x.log_cosh_tanh().1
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
/// Both come from m = e^{−2|x|} − 1 ∈ (−1, 0], computed once:
///
/// ```text
/// tanh |x| = −m / (2 + m),     σ(x) = |x| + ln(1 + e^{−2|x|}) = |x| + ln(2 + m)
/// ```
///
/// −m/(2+m) has no cancellation at any |x| (m itself is an `expm1`), so tanh keeps full
/// relative accuracy as x → 0. f64 takes m from libm's `expm1` and the logarithm from
/// `log1p`. f32 (the controller on the target, where this runs 4·W times per control
/// step) uses `log_cosh_tanh_f32`: the same formulas with m and the logarithm from short
/// rational approximations, about 50 instructions for both outputs on a Cortex-M4
/// against about 110 for libm's `expm1f` + `log1pf`, and as accurate (the tests bound
/// both precisions against f64 references). When only one output is used, the compiler
/// drops the other's arithmetic.
#[inline]
pub fn log_cosh_with_derivative<S: Real>(x: S) -> (S, S) {
    x.log_cosh_tanh()
}

/// The portable (σ(x), tanh x): one libm `expm1` and one `log1p`. The default of
/// [`Real::log_cosh_tanh`], used by f64.
#[inline]
pub(crate) fn log_cosh_tanh_libm<S: Real>(x: S) -> (S, S) {
    let ax = x.abs();
    // m = e^{−2|x|} − 1 ∈ (−1, 0]; NaN stays NaN through every step below.
    let m = (-(ax + ax)).expm1();
    let t = -m / (S::TWO + m);
    // 1 + m = e^{−2|x|}: exact for m ≤ −½, one rounding (≤ ulp(1)/2 absolute) above,
    // which σ ≥ ln 2 absorbs.
    let sigma = ax + (S::ONE + m).ln_1p();
    // t ≥ 0 up to the sign of a zero; tanh is odd, and tanh(±0) = ±0.
    let t = if x < S::ZERO {
        -t
    } else if x > S::ZERO {
        t
    } else {
        x
    };
    (sigma, t)
}

/// Above this |x|, f32's σ(x) = |x| and tanh x = ±1 exactly, and the evaluation clamps
/// its exponent here: e^{−2·9.5} ≈ 5.6·10⁻⁹ is below half an ulp of 1 (2⁻²⁵) and of
/// |x|, and tanh x rounds to ±1 in f32 from |x| ≈ 9.02 on.
const F32_SATURATION: f32 = 9.5;

/// (σ(x), tanh x) in f32 without libm: [`Real::log_cosh_tanh`] for f32.
///
/// 1. y = −2·min(|x|, 9.5) = k ln 2 + r with k = round(y / ln 2) ∈ [−28, 0] (by the
///    1.5·2²³ rounding trick, which also leaves k in the low mantissa bits) and
///    |r| ≤ ln 2 / 2 (+ rounding).
/// 2. e^r − 1 = 2rO/(E − rO), the [3/3] Padé form with E = 1 + e₁r², O = ½ + o₁r²
///    (coefficients tuned for the interval: relative error 6·10⁻⁹ before rounding).
/// 3. m = e^y − 1 = 2^k (e^r − 1) + (2^k − 1), with 2^k built from k's bits; for k = 0
///    (|x| < 0.17) this is e^r − 1 itself, so small arguments keep full relative
///    accuracy.
/// 4. tanh |x| = −m/(2 + m); ln(1 + e) with e = 1 + m as 2 atanh(u), u = e/(2 + e) ∈
///    [0, ⅓], by an odd polynomial u(2 + u²P(u²)) with a degree-3 minimax P (absolute
///    error 2·10⁻⁹).
///
/// Measured against f64 references (tests): σ within 2 ulps, tanh within 3 ulps over
/// the whole range; σ(x) = |x| and tanh x = ±1 exactly for |x| ≥ 9.5; NaN gives NaN.
/// Plain f32 arithmetic (Rust never fuses it), so the host and the target agree bit for
/// bit.
#[inline(always)]
pub(crate) fn log_cosh_tanh_f32(x: f32) -> (f32, f32) {
    /// 1.5·2²³: adding it rounds a float of magnitude < 2²² to an integer.
    const ROUND: f32 = 12_582_912.0;
    /// O = ½ + O1·r², E = 1 + E1·r² (Padé: 1/120 and 1/10).
    const O1: f32 = 0.008_333_358;
    const E1: f32 = 0.100_000_165;
    /// ln(1 + e) = u (2 + u² (L0 + u² (L1 + u² (L2 + u² L3)))) (Taylor: 2/3, 2/5, 2/7, 2/9).
    const L0: f32 = 0.666_662_7;
    const L1: f32 = 0.400_282_95;
    const L2: f32 = 0.279_065_37;
    const L3: f32 = 0.284_292_34;

    let ax = x.abs();
    // NaN fails the comparison and flows through every step, so both outputs are NaN.
    let a = if ax > F32_SATURATION {
        F32_SATURATION
    } else {
        ax
    };
    let y = -2.0 * a;
    let big = y * core::f32::consts::LOG2_E + ROUND;
    let kf = big - ROUND;
    let r = y - kf * core::f32::consts::LN_2;
    let r2 = r * r;
    let ro = r * (0.5 + r2 * O1);
    let q = (ro + ro) / ((1.0 + r2 * E1) - ro);
    // big = 1.5·2²³ + k, so its bits are 0x4B40_0000 + k and (bits << 23) = k << 23
    // (mod 2³²): adding 1.0's bits gives 2^k (normal: k ≥ −28).
    let scale = f32::from_bits((big.to_bits() << 23).wrapping_add(0x3f80_0000));
    let m = q * scale + (scale - 1.0);
    let t = m / (-2.0 - m);
    let e = 1.0 + m;
    let u = e / (2.0 + e);
    let u2 = u * u;
    let l = u * (2.0 + u2 * (L0 + u2 * (L1 + u2 * (L2 + u2 * L3))));
    // t ≥ 0 up to the sign of a zero; give it x's sign (tanh(±0) = ±0).
    let t = f32::from_bits((t.to_bits() & 0x7fff_ffff) | (x.to_bits() & 0x8000_0000));
    (ax + l, t)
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
// the quadrotor). Both take the matrix as a flat row-major slice (it may live in flash)
// and load each weight exactly once. `matvec` and `matvec_t_acc` dispatch on the scalar
// type: f32 on an ARM hard-float target goes to the assembly in `arm` (below), every
// other case to the portable Rust kernels `portable_matvec` / `portable_matvec_t_acc`.
// Both forms sum in the same order with the same roundings (the assembly uses VMLA,
// which rounds the product and then the sum exactly like `a*b + c`), so on the target
// the two are bit-identical, and so are the host and the target; `check_f32_kernels`
// verifies both against a plain-loop reference (on the device and in the host tests).
//
// Portable kernels:
// * `portable_matvec` (y = K x): four rows per pass with four independent dot-product
//   accumulators, so each x value is loaded once per four weights.
// * `portable_matvec_t_acc` (y += Kᵀ v): strips of 16 columns whose 16 sums stay in
//   registers while the strip walks down all rows (see its doc for why not a row axpy).
// The inner loops run over `chunks_exact` of every stream and match the chunks as
// fixed-size slice patterns, so LLVM sees constant offsets (immediate-offset loads, one
// address update per stream per step). Plain `a*b + c` rather than `mul_add`: libm's
// fma is a slow software routine.
//
// Addressing on ARMv7-M: VLDR only has an immediate offset of ±1020 bytes. With W = 128
// (f32) a row is 512 bytes, so rows 0 and 1 of a block are reachable from one base but
// rows 2 and 3 are not, and when LLVM knows the stride it materialises a separate
// address for nearly every weight of rows 2 and 3. Passing rows 2–3 through
// `core::hint::black_box` makes them a second base pointer (a few instructions per
// block of four rows, not per weight). `black_box` only affects code generation, never
// the result.
//
// What the portable kernels cost on a Cortex-M4 (QEMU instruction counts, one f32
// quadrotor `gradient`; docs/perf/cortex-m4.md): with `-C target-cpu=cortex-m4` LLVM
// emits VLDR + VMUL + VADD per multiply-add, 3.5 (`matvec`) and 3.2 (`matvec_t_acc`)
// instructions per multiply-add over the 128 × 128 layers; for the generic
// thumbv7em CPU it fuses VMUL + VADD into VMLA, 2.5 and 2.2. The assembly reaches
// 1.13 and 1.14 with either setting.
//
// The matrix slice must hold ROWS·COLS elements; the callers guarantee exactly that
// (the parameter slice is split by `ValueNetwork::new`). A shorter slice would leave
// some outputs unwritten but can never panic (nor, on the assembly path, read out of
// bounds: every block is taken with a checked `get`).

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

/// y = K x with K: ROWS × COLS, row-major: the assembly for f32 on ARM hard-float
/// targets, [`portable_matvec`] otherwise (bit-identical results).
#[inline(always)]
fn matvec<S: Real, const ROWS: usize, const COLS: usize>(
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
/// targets, [`portable_matvec_t_acc`] otherwise (bit-identical results).
#[inline(always)]
fn matvec_t_acc<S: Real, const ROWS: usize, const COLS: usize>(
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

/// y = K x with K: ROWS × COLS, row-major (portable Rust).
#[inline(never)]
fn portable_matvec<S: Real, const ROWS: usize, const COLS: usize>(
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
fn portable_matvec_t_acc<S: Real, const ROWS: usize, const COLS: usize>(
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

/// The f32 kernels for ARM hard-float targets (Cortex-M4F/M7/M33, Cortex-R, ARMv7-A):
/// inline assembly with multi-register loads (VLDM) and VMLA.F32.
///
/// # Selection
///
/// Compiled when `target_arch = "arm"` and `target_abi = "eabihf"`, i.e. for
/// `thumbv7em-none-eabihf` with or without `-C target-cpu=cortex-m4`, and for every
/// other hard-float ARM target. Stable Rust exposes no ARM FPU `target_feature`, but
/// the hard-float ABI implies a VFP unit with the 32 single-precision registers, VLDM,
/// VSTM, VPUSH and VMLA.F32 (all VFP versions have them; VFMA would need VFPv4). The
/// dispatchers [`matvec`](super::matvec) and [`matvec_t_acc`](super::matvec_t_acc) come
/// here for f32 (via [`Real::as_f32_slice`]); f64 and every other target use the
/// portable kernels.
///
/// # Why VMLA and not VFMA
///
/// Both are one instruction (and 3 cycles on a Cortex-M4). VMLA rounds the product and
/// then the sum, exactly like Rust's `a*b + c`, so these kernels give the same bits as
/// the portable ones, the host simulator the same bits as the target, and
/// [`check_f32_kernels`](super::check_f32_kernels) can compare exactly. (Replacing
/// `vmla.f32` by `vfma.f32` in the macros below would give fused rounding instead, on
/// VFPv4 and later only.)
///
/// # Shape of the code
///
/// One `asm!` block handles one block of 8 rows: a loop of two steps of 12 columns per
/// iteration (per step one VLDM of 12 x or y values, one VLDM of 12 weights per row,
/// 96 VMLA), then at most one more 12-column step, one of 8, one of 4 and three of 1
/// column, chosen by `.if` on `const` operands (`Split`). Leftover rows (ROWS mod 8)
/// are done in Rust. Every instruction is written out (no assembler `.macro`/`.rept`):
/// LLVM sizes an inline-asm block by counting its lines, and an underestimate let the
/// constant-island pass put a literal pool out of reach (seen as "out of range
/// pc-relative fixup value" without `-C target-cpu`); `.if` sections that are not
/// assembled only make the estimate larger, which is safe.
/// The 8 rows have 8 row pointers that walk along the rows with write-back, so no
/// address arithmetic is spent inside the loop.
///
/// * `matvec` (y = K x): the 8 dot products accumulate in s0–s7 (zeroed from a zero
///   core register), x in s8–s19, weights in s20–s31; y is stored once per block.
/// * `matvec_t_acc` (y += Kᵀ v): a row-block axpy. The 8 v_i of the block sit in
///   s12–s19; for each 12-column step y is loaded into s0–s11, the 8 rows' weights are
///   multiplied into it, and it is stored back, so y costs one VLDM and one VSTM per
///   96 multiply-adds. Per column the sums run over the rows in order, as in the
///   portable column strips.
///
/// Stable Rust cannot name FP registers as asm operands on this target (the `sreg`
/// class requires the `vfp2` feature, which includes double precision), so the blocks
/// cannot declare them clobbered: each saves d0–d15 (= s0–s31) with one VPUSH and
/// restores them with one VPOP (128 bytes of stack, 2 instructions per 8-row block).
///
/// # Soundness
///
/// The assembly reads exactly 8·COLS weights through the 8 row pointers of a block
/// slice whose length was checked to be 8·COLS, COLS values of x (an `&[f32; COLS]`;
/// COLS = 12·steps + 4·fours + ones, the const operands below), and reads/writes 8
/// values of y or v (`&[f32; 8]` / `&mut [f32; 8]`), or COLS values of y
/// (`&mut [f32; COLS]`). f32 slices are 4-byte aligned, as VLDM/VSTM require. Nothing
/// else is touched except the stack (VPUSH/VPOP, balanced) and the condition flags
/// (`subs`, declared by not using `preserves_flags`). All of this is fixed by the
/// const generics and the checked lengths, so no input from outside (weights, state)
/// can make the assembly misbehave; non-finite values only propagate as in Rust.
#[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
mod arm {
    use super::dot_row;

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
                block_matvec(block, x, yb);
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
                block_matvec_t_acc(block, vb, y);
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
                "vldmia {x}!, {{s8-s19}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s8",
                "vmla.f32 s0, s21, s9",
                "vmla.f32 s0, s22, s10",
                "vmla.f32 s0, s23, s11",
                "vmla.f32 s0, s24, s12",
                "vmla.f32 s0, s25, s13",
                "vmla.f32 s0, s26, s14",
                "vmla.f32 s0, s27, s15",
                "vmla.f32 s0, s28, s16",
                "vmla.f32 s0, s29, s17",
                "vmla.f32 s0, s30, s18",
                "vmla.f32 s0, s31, s19",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s1, s20, s8",
                "vmla.f32 s1, s21, s9",
                "vmla.f32 s1, s22, s10",
                "vmla.f32 s1, s23, s11",
                "vmla.f32 s1, s24, s12",
                "vmla.f32 s1, s25, s13",
                "vmla.f32 s1, s26, s14",
                "vmla.f32 s1, s27, s15",
                "vmla.f32 s1, s28, s16",
                "vmla.f32 s1, s29, s17",
                "vmla.f32 s1, s30, s18",
                "vmla.f32 s1, s31, s19",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s2, s20, s8",
                "vmla.f32 s2, s21, s9",
                "vmla.f32 s2, s22, s10",
                "vmla.f32 s2, s23, s11",
                "vmla.f32 s2, s24, s12",
                "vmla.f32 s2, s25, s13",
                "vmla.f32 s2, s26, s14",
                "vmla.f32 s2, s27, s15",
                "vmla.f32 s2, s28, s16",
                "vmla.f32 s2, s29, s17",
                "vmla.f32 s2, s30, s18",
                "vmla.f32 s2, s31, s19",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s3, s20, s8",
                "vmla.f32 s3, s21, s9",
                "vmla.f32 s3, s22, s10",
                "vmla.f32 s3, s23, s11",
                "vmla.f32 s3, s24, s12",
                "vmla.f32 s3, s25, s13",
                "vmla.f32 s3, s26, s14",
                "vmla.f32 s3, s27, s15",
                "vmla.f32 s3, s28, s16",
                "vmla.f32 s3, s29, s17",
                "vmla.f32 s3, s30, s18",
                "vmla.f32 s3, s31, s19",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s4, s20, s8",
                "vmla.f32 s4, s21, s9",
                "vmla.f32 s4, s22, s10",
                "vmla.f32 s4, s23, s11",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s4, s25, s13",
                "vmla.f32 s4, s26, s14",
                "vmla.f32 s4, s27, s15",
                "vmla.f32 s4, s28, s16",
                "vmla.f32 s4, s29, s17",
                "vmla.f32 s4, s30, s18",
                "vmla.f32 s4, s31, s19",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s5, s20, s8",
                "vmla.f32 s5, s21, s9",
                "vmla.f32 s5, s22, s10",
                "vmla.f32 s5, s23, s11",
                "vmla.f32 s5, s24, s12",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s5, s26, s14",
                "vmla.f32 s5, s27, s15",
                "vmla.f32 s5, s28, s16",
                "vmla.f32 s5, s29, s17",
                "vmla.f32 s5, s30, s18",
                "vmla.f32 s5, s31, s19",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s6, s20, s8",
                "vmla.f32 s6, s21, s9",
                "vmla.f32 s6, s22, s10",
                "vmla.f32 s6, s23, s11",
                "vmla.f32 s6, s24, s12",
                "vmla.f32 s6, s25, s13",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s6, s27, s15",
                "vmla.f32 s6, s28, s16",
                "vmla.f32 s6, s29, s17",
                "vmla.f32 s6, s30, s18",
                "vmla.f32 s6, s31, s19",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s7, s20, s8",
                "vmla.f32 s7, s21, s9",
                "vmla.f32 s7, s22, s10",
                "vmla.f32 s7, s23, s11",
                "vmla.f32 s7, s24, s12",
                "vmla.f32 s7, s25, s13",
                "vmla.f32 s7, s26, s14",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s7, s28, s16",
                "vmla.f32 s7, s29, s17",
                "vmla.f32 s7, s30, s18",
                "vmla.f32 s7, s31, s19",
                "vldmia {x}!, {{s8-s19}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s8",
                "vmla.f32 s0, s21, s9",
                "vmla.f32 s0, s22, s10",
                "vmla.f32 s0, s23, s11",
                "vmla.f32 s0, s24, s12",
                "vmla.f32 s0, s25, s13",
                "vmla.f32 s0, s26, s14",
                "vmla.f32 s0, s27, s15",
                "vmla.f32 s0, s28, s16",
                "vmla.f32 s0, s29, s17",
                "vmla.f32 s0, s30, s18",
                "vmla.f32 s0, s31, s19",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s1, s20, s8",
                "vmla.f32 s1, s21, s9",
                "vmla.f32 s1, s22, s10",
                "vmla.f32 s1, s23, s11",
                "vmla.f32 s1, s24, s12",
                "vmla.f32 s1, s25, s13",
                "vmla.f32 s1, s26, s14",
                "vmla.f32 s1, s27, s15",
                "vmla.f32 s1, s28, s16",
                "vmla.f32 s1, s29, s17",
                "vmla.f32 s1, s30, s18",
                "vmla.f32 s1, s31, s19",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s2, s20, s8",
                "vmla.f32 s2, s21, s9",
                "vmla.f32 s2, s22, s10",
                "vmla.f32 s2, s23, s11",
                "vmla.f32 s2, s24, s12",
                "vmla.f32 s2, s25, s13",
                "vmla.f32 s2, s26, s14",
                "vmla.f32 s2, s27, s15",
                "vmla.f32 s2, s28, s16",
                "vmla.f32 s2, s29, s17",
                "vmla.f32 s2, s30, s18",
                "vmla.f32 s2, s31, s19",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s3, s20, s8",
                "vmla.f32 s3, s21, s9",
                "vmla.f32 s3, s22, s10",
                "vmla.f32 s3, s23, s11",
                "vmla.f32 s3, s24, s12",
                "vmla.f32 s3, s25, s13",
                "vmla.f32 s3, s26, s14",
                "vmla.f32 s3, s27, s15",
                "vmla.f32 s3, s28, s16",
                "vmla.f32 s3, s29, s17",
                "vmla.f32 s3, s30, s18",
                "vmla.f32 s3, s31, s19",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s4, s20, s8",
                "vmla.f32 s4, s21, s9",
                "vmla.f32 s4, s22, s10",
                "vmla.f32 s4, s23, s11",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s4, s25, s13",
                "vmla.f32 s4, s26, s14",
                "vmla.f32 s4, s27, s15",
                "vmla.f32 s4, s28, s16",
                "vmla.f32 s4, s29, s17",
                "vmla.f32 s4, s30, s18",
                "vmla.f32 s4, s31, s19",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s5, s20, s8",
                "vmla.f32 s5, s21, s9",
                "vmla.f32 s5, s22, s10",
                "vmla.f32 s5, s23, s11",
                "vmla.f32 s5, s24, s12",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s5, s26, s14",
                "vmla.f32 s5, s27, s15",
                "vmla.f32 s5, s28, s16",
                "vmla.f32 s5, s29, s17",
                "vmla.f32 s5, s30, s18",
                "vmla.f32 s5, s31, s19",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s6, s20, s8",
                "vmla.f32 s6, s21, s9",
                "vmla.f32 s6, s22, s10",
                "vmla.f32 s6, s23, s11",
                "vmla.f32 s6, s24, s12",
                "vmla.f32 s6, s25, s13",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s6, s27, s15",
                "vmla.f32 s6, s28, s16",
                "vmla.f32 s6, s29, s17",
                "vmla.f32 s6, s30, s18",
                "vmla.f32 s6, s31, s19",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s7, s20, s8",
                "vmla.f32 s7, s21, s9",
                "vmla.f32 s7, s22, s10",
                "vmla.f32 s7, s23, s11",
                "vmla.f32 s7, s24, s12",
                "vmla.f32 s7, s25, s13",
                "vmla.f32 s7, s26, s14",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s7, s28, s16",
                "vmla.f32 s7, s29, s17",
                "vmla.f32 s7, s30, s18",
                "vmla.f32 s7, s31, s19",
                "subs {n}, {n}, #1",
                "bne 2b",
                ".endif",
                ".if {odd}",
                // One more step of 12 columns.
                "vldmia {x}!, {{s8-s19}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s8",
                "vmla.f32 s0, s21, s9",
                "vmla.f32 s0, s22, s10",
                "vmla.f32 s0, s23, s11",
                "vmla.f32 s0, s24, s12",
                "vmla.f32 s0, s25, s13",
                "vmla.f32 s0, s26, s14",
                "vmla.f32 s0, s27, s15",
                "vmla.f32 s0, s28, s16",
                "vmla.f32 s0, s29, s17",
                "vmla.f32 s0, s30, s18",
                "vmla.f32 s0, s31, s19",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s1, s20, s8",
                "vmla.f32 s1, s21, s9",
                "vmla.f32 s1, s22, s10",
                "vmla.f32 s1, s23, s11",
                "vmla.f32 s1, s24, s12",
                "vmla.f32 s1, s25, s13",
                "vmla.f32 s1, s26, s14",
                "vmla.f32 s1, s27, s15",
                "vmla.f32 s1, s28, s16",
                "vmla.f32 s1, s29, s17",
                "vmla.f32 s1, s30, s18",
                "vmla.f32 s1, s31, s19",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s2, s20, s8",
                "vmla.f32 s2, s21, s9",
                "vmla.f32 s2, s22, s10",
                "vmla.f32 s2, s23, s11",
                "vmla.f32 s2, s24, s12",
                "vmla.f32 s2, s25, s13",
                "vmla.f32 s2, s26, s14",
                "vmla.f32 s2, s27, s15",
                "vmla.f32 s2, s28, s16",
                "vmla.f32 s2, s29, s17",
                "vmla.f32 s2, s30, s18",
                "vmla.f32 s2, s31, s19",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s3, s20, s8",
                "vmla.f32 s3, s21, s9",
                "vmla.f32 s3, s22, s10",
                "vmla.f32 s3, s23, s11",
                "vmla.f32 s3, s24, s12",
                "vmla.f32 s3, s25, s13",
                "vmla.f32 s3, s26, s14",
                "vmla.f32 s3, s27, s15",
                "vmla.f32 s3, s28, s16",
                "vmla.f32 s3, s29, s17",
                "vmla.f32 s3, s30, s18",
                "vmla.f32 s3, s31, s19",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s4, s20, s8",
                "vmla.f32 s4, s21, s9",
                "vmla.f32 s4, s22, s10",
                "vmla.f32 s4, s23, s11",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s4, s25, s13",
                "vmla.f32 s4, s26, s14",
                "vmla.f32 s4, s27, s15",
                "vmla.f32 s4, s28, s16",
                "vmla.f32 s4, s29, s17",
                "vmla.f32 s4, s30, s18",
                "vmla.f32 s4, s31, s19",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s5, s20, s8",
                "vmla.f32 s5, s21, s9",
                "vmla.f32 s5, s22, s10",
                "vmla.f32 s5, s23, s11",
                "vmla.f32 s5, s24, s12",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s5, s26, s14",
                "vmla.f32 s5, s27, s15",
                "vmla.f32 s5, s28, s16",
                "vmla.f32 s5, s29, s17",
                "vmla.f32 s5, s30, s18",
                "vmla.f32 s5, s31, s19",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s6, s20, s8",
                "vmla.f32 s6, s21, s9",
                "vmla.f32 s6, s22, s10",
                "vmla.f32 s6, s23, s11",
                "vmla.f32 s6, s24, s12",
                "vmla.f32 s6, s25, s13",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s6, s27, s15",
                "vmla.f32 s6, s28, s16",
                "vmla.f32 s6, s29, s17",
                "vmla.f32 s6, s30, s18",
                "vmla.f32 s6, s31, s19",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s7, s20, s8",
                "vmla.f32 s7, s21, s9",
                "vmla.f32 s7, s22, s10",
                "vmla.f32 s7, s23, s11",
                "vmla.f32 s7, s24, s12",
                "vmla.f32 s7, s25, s13",
                "vmla.f32 s7, s26, s14",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s7, s28, s16",
                "vmla.f32 s7, s29, s17",
                "vmla.f32 s7, s30, s18",
                "vmla.f32 s7, s31, s19",
                ".endif",
                ".if {eight}",
                // 8 columns.
                "vldmia {x}!, {{s8-s15}}",
                "vldmia {p0}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s8",
                "vmla.f32 s0, s21, s9",
                "vmla.f32 s0, s22, s10",
                "vmla.f32 s0, s23, s11",
                "vmla.f32 s0, s24, s12",
                "vmla.f32 s0, s25, s13",
                "vmla.f32 s0, s26, s14",
                "vmla.f32 s0, s27, s15",
                "vldmia {p1}!, {{s20-s27}}",
                "vmla.f32 s1, s20, s8",
                "vmla.f32 s1, s21, s9",
                "vmla.f32 s1, s22, s10",
                "vmla.f32 s1, s23, s11",
                "vmla.f32 s1, s24, s12",
                "vmla.f32 s1, s25, s13",
                "vmla.f32 s1, s26, s14",
                "vmla.f32 s1, s27, s15",
                "vldmia {p2}!, {{s20-s27}}",
                "vmla.f32 s2, s20, s8",
                "vmla.f32 s2, s21, s9",
                "vmla.f32 s2, s22, s10",
                "vmla.f32 s2, s23, s11",
                "vmla.f32 s2, s24, s12",
                "vmla.f32 s2, s25, s13",
                "vmla.f32 s2, s26, s14",
                "vmla.f32 s2, s27, s15",
                "vldmia {p3}!, {{s20-s27}}",
                "vmla.f32 s3, s20, s8",
                "vmla.f32 s3, s21, s9",
                "vmla.f32 s3, s22, s10",
                "vmla.f32 s3, s23, s11",
                "vmla.f32 s3, s24, s12",
                "vmla.f32 s3, s25, s13",
                "vmla.f32 s3, s26, s14",
                "vmla.f32 s3, s27, s15",
                "vldmia {p4}!, {{s20-s27}}",
                "vmla.f32 s4, s20, s8",
                "vmla.f32 s4, s21, s9",
                "vmla.f32 s4, s22, s10",
                "vmla.f32 s4, s23, s11",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s4, s25, s13",
                "vmla.f32 s4, s26, s14",
                "vmla.f32 s4, s27, s15",
                "vldmia {p5}!, {{s20-s27}}",
                "vmla.f32 s5, s20, s8",
                "vmla.f32 s5, s21, s9",
                "vmla.f32 s5, s22, s10",
                "vmla.f32 s5, s23, s11",
                "vmla.f32 s5, s24, s12",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s5, s26, s14",
                "vmla.f32 s5, s27, s15",
                "vldmia {p6}!, {{s20-s27}}",
                "vmla.f32 s6, s20, s8",
                "vmla.f32 s6, s21, s9",
                "vmla.f32 s6, s22, s10",
                "vmla.f32 s6, s23, s11",
                "vmla.f32 s6, s24, s12",
                "vmla.f32 s6, s25, s13",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s6, s27, s15",
                "vldmia {p7}!, {{s20-s27}}",
                "vmla.f32 s7, s20, s8",
                "vmla.f32 s7, s21, s9",
                "vmla.f32 s7, s22, s10",
                "vmla.f32 s7, s23, s11",
                "vmla.f32 s7, s24, s12",
                "vmla.f32 s7, s25, s13",
                "vmla.f32 s7, s26, s14",
                "vmla.f32 s7, s27, s15",
                ".endif",
                ".if {four}",
                // 4 columns.
                "vldmia {x}!, {{s8-s11}}",
                "vldmia {p0}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s8",
                "vmla.f32 s0, s21, s9",
                "vmla.f32 s0, s22, s10",
                "vmla.f32 s0, s23, s11",
                "vldmia {p1}!, {{s20-s23}}",
                "vmla.f32 s1, s20, s8",
                "vmla.f32 s1, s21, s9",
                "vmla.f32 s1, s22, s10",
                "vmla.f32 s1, s23, s11",
                "vldmia {p2}!, {{s20-s23}}",
                "vmla.f32 s2, s20, s8",
                "vmla.f32 s2, s21, s9",
                "vmla.f32 s2, s22, s10",
                "vmla.f32 s2, s23, s11",
                "vldmia {p3}!, {{s20-s23}}",
                "vmla.f32 s3, s20, s8",
                "vmla.f32 s3, s21, s9",
                "vmla.f32 s3, s22, s10",
                "vmla.f32 s3, s23, s11",
                "vldmia {p4}!, {{s20-s23}}",
                "vmla.f32 s4, s20, s8",
                "vmla.f32 s4, s21, s9",
                "vmla.f32 s4, s22, s10",
                "vmla.f32 s4, s23, s11",
                "vldmia {p5}!, {{s20-s23}}",
                "vmla.f32 s5, s20, s8",
                "vmla.f32 s5, s21, s9",
                "vmla.f32 s5, s22, s10",
                "vmla.f32 s5, s23, s11",
                "vldmia {p6}!, {{s20-s23}}",
                "vmla.f32 s6, s20, s8",
                "vmla.f32 s6, s21, s9",
                "vmla.f32 s6, s22, s10",
                "vmla.f32 s6, s23, s11",
                "vldmia {p7}!, {{s20-s23}}",
                "vmla.f32 s7, s20, s8",
                "vmla.f32 s7, s21, s9",
                "vmla.f32 s7, s22, s10",
                "vmla.f32 s7, s23, s11",
                ".endif",
                ".if {ones} >= 1",
                // Single column 1 of up to 3.
                "vldmia {x}!, {{s8}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s8",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s1, s20, s8",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s2, s20, s8",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s3, s20, s8",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s4, s20, s8",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s5, s20, s8",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s6, s20, s8",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s7, s20, s8",
                ".endif",
                ".if {ones} >= 2",
                // Single column 2 of up to 3.
                "vldmia {x}!, {{s8}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s8",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s1, s20, s8",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s2, s20, s8",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s3, s20, s8",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s4, s20, s8",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s5, s20, s8",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s6, s20, s8",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s7, s20, s8",
                ".endif",
                ".if {ones} >= 3",
                // Single column 3 of up to 3.
                "vldmia {x}!, {{s8}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s8",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s1, s20, s8",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s2, s20, s8",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s3, s20, s8",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s4, s20, s8",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s5, s20, s8",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s6, s20, s8",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s7, s20, s8",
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
                "vldmia {y}, {{s0-s11}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s12",
                "vmla.f32 s1, s21, s12",
                "vmla.f32 s2, s22, s12",
                "vmla.f32 s3, s23, s12",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s5, s25, s12",
                "vmla.f32 s6, s26, s12",
                "vmla.f32 s7, s27, s12",
                "vmla.f32 s8, s28, s12",
                "vmla.f32 s9, s29, s12",
                "vmla.f32 s10, s30, s12",
                "vmla.f32 s11, s31, s12",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s13",
                "vmla.f32 s1, s21, s13",
                "vmla.f32 s2, s22, s13",
                "vmla.f32 s3, s23, s13",
                "vmla.f32 s4, s24, s13",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s6, s26, s13",
                "vmla.f32 s7, s27, s13",
                "vmla.f32 s8, s28, s13",
                "vmla.f32 s9, s29, s13",
                "vmla.f32 s10, s30, s13",
                "vmla.f32 s11, s31, s13",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s14",
                "vmla.f32 s1, s21, s14",
                "vmla.f32 s2, s22, s14",
                "vmla.f32 s3, s23, s14",
                "vmla.f32 s4, s24, s14",
                "vmla.f32 s5, s25, s14",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s7, s27, s14",
                "vmla.f32 s8, s28, s14",
                "vmla.f32 s9, s29, s14",
                "vmla.f32 s10, s30, s14",
                "vmla.f32 s11, s31, s14",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s15",
                "vmla.f32 s1, s21, s15",
                "vmla.f32 s2, s22, s15",
                "vmla.f32 s3, s23, s15",
                "vmla.f32 s4, s24, s15",
                "vmla.f32 s5, s25, s15",
                "vmla.f32 s6, s26, s15",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s8, s28, s15",
                "vmla.f32 s9, s29, s15",
                "vmla.f32 s10, s30, s15",
                "vmla.f32 s11, s31, s15",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s16",
                "vmla.f32 s1, s21, s16",
                "vmla.f32 s2, s22, s16",
                "vmla.f32 s3, s23, s16",
                "vmla.f32 s4, s24, s16",
                "vmla.f32 s5, s25, s16",
                "vmla.f32 s6, s26, s16",
                "vmla.f32 s7, s27, s16",
                "vmla.f32 s8, s28, s16",
                "vmla.f32 s9, s29, s16",
                "vmla.f32 s10, s30, s16",
                "vmla.f32 s11, s31, s16",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s17",
                "vmla.f32 s1, s21, s17",
                "vmla.f32 s2, s22, s17",
                "vmla.f32 s3, s23, s17",
                "vmla.f32 s4, s24, s17",
                "vmla.f32 s5, s25, s17",
                "vmla.f32 s6, s26, s17",
                "vmla.f32 s7, s27, s17",
                "vmla.f32 s8, s28, s17",
                "vmla.f32 s9, s29, s17",
                "vmla.f32 s10, s30, s17",
                "vmla.f32 s11, s31, s17",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s18",
                "vmla.f32 s1, s21, s18",
                "vmla.f32 s2, s22, s18",
                "vmla.f32 s3, s23, s18",
                "vmla.f32 s4, s24, s18",
                "vmla.f32 s5, s25, s18",
                "vmla.f32 s6, s26, s18",
                "vmla.f32 s7, s27, s18",
                "vmla.f32 s8, s28, s18",
                "vmla.f32 s9, s29, s18",
                "vmla.f32 s10, s30, s18",
                "vmla.f32 s11, s31, s18",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s19",
                "vmla.f32 s1, s21, s19",
                "vmla.f32 s2, s22, s19",
                "vmla.f32 s3, s23, s19",
                "vmla.f32 s4, s24, s19",
                "vmla.f32 s5, s25, s19",
                "vmla.f32 s6, s26, s19",
                "vmla.f32 s7, s27, s19",
                "vmla.f32 s8, s28, s19",
                "vmla.f32 s9, s29, s19",
                "vmla.f32 s10, s30, s19",
                "vmla.f32 s11, s31, s19",
                "vstmia {y}!, {{s0-s11}}",
                "vldmia {y}, {{s0-s11}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s12",
                "vmla.f32 s1, s21, s12",
                "vmla.f32 s2, s22, s12",
                "vmla.f32 s3, s23, s12",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s5, s25, s12",
                "vmla.f32 s6, s26, s12",
                "vmla.f32 s7, s27, s12",
                "vmla.f32 s8, s28, s12",
                "vmla.f32 s9, s29, s12",
                "vmla.f32 s10, s30, s12",
                "vmla.f32 s11, s31, s12",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s13",
                "vmla.f32 s1, s21, s13",
                "vmla.f32 s2, s22, s13",
                "vmla.f32 s3, s23, s13",
                "vmla.f32 s4, s24, s13",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s6, s26, s13",
                "vmla.f32 s7, s27, s13",
                "vmla.f32 s8, s28, s13",
                "vmla.f32 s9, s29, s13",
                "vmla.f32 s10, s30, s13",
                "vmla.f32 s11, s31, s13",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s14",
                "vmla.f32 s1, s21, s14",
                "vmla.f32 s2, s22, s14",
                "vmla.f32 s3, s23, s14",
                "vmla.f32 s4, s24, s14",
                "vmla.f32 s5, s25, s14",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s7, s27, s14",
                "vmla.f32 s8, s28, s14",
                "vmla.f32 s9, s29, s14",
                "vmla.f32 s10, s30, s14",
                "vmla.f32 s11, s31, s14",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s15",
                "vmla.f32 s1, s21, s15",
                "vmla.f32 s2, s22, s15",
                "vmla.f32 s3, s23, s15",
                "vmla.f32 s4, s24, s15",
                "vmla.f32 s5, s25, s15",
                "vmla.f32 s6, s26, s15",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s8, s28, s15",
                "vmla.f32 s9, s29, s15",
                "vmla.f32 s10, s30, s15",
                "vmla.f32 s11, s31, s15",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s16",
                "vmla.f32 s1, s21, s16",
                "vmla.f32 s2, s22, s16",
                "vmla.f32 s3, s23, s16",
                "vmla.f32 s4, s24, s16",
                "vmla.f32 s5, s25, s16",
                "vmla.f32 s6, s26, s16",
                "vmla.f32 s7, s27, s16",
                "vmla.f32 s8, s28, s16",
                "vmla.f32 s9, s29, s16",
                "vmla.f32 s10, s30, s16",
                "vmla.f32 s11, s31, s16",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s17",
                "vmla.f32 s1, s21, s17",
                "vmla.f32 s2, s22, s17",
                "vmla.f32 s3, s23, s17",
                "vmla.f32 s4, s24, s17",
                "vmla.f32 s5, s25, s17",
                "vmla.f32 s6, s26, s17",
                "vmla.f32 s7, s27, s17",
                "vmla.f32 s8, s28, s17",
                "vmla.f32 s9, s29, s17",
                "vmla.f32 s10, s30, s17",
                "vmla.f32 s11, s31, s17",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s18",
                "vmla.f32 s1, s21, s18",
                "vmla.f32 s2, s22, s18",
                "vmla.f32 s3, s23, s18",
                "vmla.f32 s4, s24, s18",
                "vmla.f32 s5, s25, s18",
                "vmla.f32 s6, s26, s18",
                "vmla.f32 s7, s27, s18",
                "vmla.f32 s8, s28, s18",
                "vmla.f32 s9, s29, s18",
                "vmla.f32 s10, s30, s18",
                "vmla.f32 s11, s31, s18",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s19",
                "vmla.f32 s1, s21, s19",
                "vmla.f32 s2, s22, s19",
                "vmla.f32 s3, s23, s19",
                "vmla.f32 s4, s24, s19",
                "vmla.f32 s5, s25, s19",
                "vmla.f32 s6, s26, s19",
                "vmla.f32 s7, s27, s19",
                "vmla.f32 s8, s28, s19",
                "vmla.f32 s9, s29, s19",
                "vmla.f32 s10, s30, s19",
                "vmla.f32 s11, s31, s19",
                "vstmia {y}!, {{s0-s11}}",
                "subs {vn}, {vn}, #1",
                "bne 2b",
                ".endif",
                ".if {odd}",
                // One more step of 12 columns.
                "vldmia {y}, {{s0-s11}}",
                "vldmia {p0}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s12",
                "vmla.f32 s1, s21, s12",
                "vmla.f32 s2, s22, s12",
                "vmla.f32 s3, s23, s12",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s5, s25, s12",
                "vmla.f32 s6, s26, s12",
                "vmla.f32 s7, s27, s12",
                "vmla.f32 s8, s28, s12",
                "vmla.f32 s9, s29, s12",
                "vmla.f32 s10, s30, s12",
                "vmla.f32 s11, s31, s12",
                "vldmia {p1}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s13",
                "vmla.f32 s1, s21, s13",
                "vmla.f32 s2, s22, s13",
                "vmla.f32 s3, s23, s13",
                "vmla.f32 s4, s24, s13",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s6, s26, s13",
                "vmla.f32 s7, s27, s13",
                "vmla.f32 s8, s28, s13",
                "vmla.f32 s9, s29, s13",
                "vmla.f32 s10, s30, s13",
                "vmla.f32 s11, s31, s13",
                "vldmia {p2}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s14",
                "vmla.f32 s1, s21, s14",
                "vmla.f32 s2, s22, s14",
                "vmla.f32 s3, s23, s14",
                "vmla.f32 s4, s24, s14",
                "vmla.f32 s5, s25, s14",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s7, s27, s14",
                "vmla.f32 s8, s28, s14",
                "vmla.f32 s9, s29, s14",
                "vmla.f32 s10, s30, s14",
                "vmla.f32 s11, s31, s14",
                "vldmia {p3}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s15",
                "vmla.f32 s1, s21, s15",
                "vmla.f32 s2, s22, s15",
                "vmla.f32 s3, s23, s15",
                "vmla.f32 s4, s24, s15",
                "vmla.f32 s5, s25, s15",
                "vmla.f32 s6, s26, s15",
                "vmla.f32 s7, s27, s15",
                "vmla.f32 s8, s28, s15",
                "vmla.f32 s9, s29, s15",
                "vmla.f32 s10, s30, s15",
                "vmla.f32 s11, s31, s15",
                "vldmia {p4}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s16",
                "vmla.f32 s1, s21, s16",
                "vmla.f32 s2, s22, s16",
                "vmla.f32 s3, s23, s16",
                "vmla.f32 s4, s24, s16",
                "vmla.f32 s5, s25, s16",
                "vmla.f32 s6, s26, s16",
                "vmla.f32 s7, s27, s16",
                "vmla.f32 s8, s28, s16",
                "vmla.f32 s9, s29, s16",
                "vmla.f32 s10, s30, s16",
                "vmla.f32 s11, s31, s16",
                "vldmia {p5}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s17",
                "vmla.f32 s1, s21, s17",
                "vmla.f32 s2, s22, s17",
                "vmla.f32 s3, s23, s17",
                "vmla.f32 s4, s24, s17",
                "vmla.f32 s5, s25, s17",
                "vmla.f32 s6, s26, s17",
                "vmla.f32 s7, s27, s17",
                "vmla.f32 s8, s28, s17",
                "vmla.f32 s9, s29, s17",
                "vmla.f32 s10, s30, s17",
                "vmla.f32 s11, s31, s17",
                "vldmia {p6}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s18",
                "vmla.f32 s1, s21, s18",
                "vmla.f32 s2, s22, s18",
                "vmla.f32 s3, s23, s18",
                "vmla.f32 s4, s24, s18",
                "vmla.f32 s5, s25, s18",
                "vmla.f32 s6, s26, s18",
                "vmla.f32 s7, s27, s18",
                "vmla.f32 s8, s28, s18",
                "vmla.f32 s9, s29, s18",
                "vmla.f32 s10, s30, s18",
                "vmla.f32 s11, s31, s18",
                "vldmia {p7}!, {{s20-s31}}",
                "vmla.f32 s0, s20, s19",
                "vmla.f32 s1, s21, s19",
                "vmla.f32 s2, s22, s19",
                "vmla.f32 s3, s23, s19",
                "vmla.f32 s4, s24, s19",
                "vmla.f32 s5, s25, s19",
                "vmla.f32 s6, s26, s19",
                "vmla.f32 s7, s27, s19",
                "vmla.f32 s8, s28, s19",
                "vmla.f32 s9, s29, s19",
                "vmla.f32 s10, s30, s19",
                "vmla.f32 s11, s31, s19",
                "vstmia {y}!, {{s0-s11}}",
                ".endif",
                ".if {eight}",
                // 8 columns.
                "vldmia {y}, {{s0-s7}}",
                "vldmia {p0}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s12",
                "vmla.f32 s1, s21, s12",
                "vmla.f32 s2, s22, s12",
                "vmla.f32 s3, s23, s12",
                "vmla.f32 s4, s24, s12",
                "vmla.f32 s5, s25, s12",
                "vmla.f32 s6, s26, s12",
                "vmla.f32 s7, s27, s12",
                "vldmia {p1}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s13",
                "vmla.f32 s1, s21, s13",
                "vmla.f32 s2, s22, s13",
                "vmla.f32 s3, s23, s13",
                "vmla.f32 s4, s24, s13",
                "vmla.f32 s5, s25, s13",
                "vmla.f32 s6, s26, s13",
                "vmla.f32 s7, s27, s13",
                "vldmia {p2}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s14",
                "vmla.f32 s1, s21, s14",
                "vmla.f32 s2, s22, s14",
                "vmla.f32 s3, s23, s14",
                "vmla.f32 s4, s24, s14",
                "vmla.f32 s5, s25, s14",
                "vmla.f32 s6, s26, s14",
                "vmla.f32 s7, s27, s14",
                "vldmia {p3}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s15",
                "vmla.f32 s1, s21, s15",
                "vmla.f32 s2, s22, s15",
                "vmla.f32 s3, s23, s15",
                "vmla.f32 s4, s24, s15",
                "vmla.f32 s5, s25, s15",
                "vmla.f32 s6, s26, s15",
                "vmla.f32 s7, s27, s15",
                "vldmia {p4}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s16",
                "vmla.f32 s1, s21, s16",
                "vmla.f32 s2, s22, s16",
                "vmla.f32 s3, s23, s16",
                "vmla.f32 s4, s24, s16",
                "vmla.f32 s5, s25, s16",
                "vmla.f32 s6, s26, s16",
                "vmla.f32 s7, s27, s16",
                "vldmia {p5}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s17",
                "vmla.f32 s1, s21, s17",
                "vmla.f32 s2, s22, s17",
                "vmla.f32 s3, s23, s17",
                "vmla.f32 s4, s24, s17",
                "vmla.f32 s5, s25, s17",
                "vmla.f32 s6, s26, s17",
                "vmla.f32 s7, s27, s17",
                "vldmia {p6}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s18",
                "vmla.f32 s1, s21, s18",
                "vmla.f32 s2, s22, s18",
                "vmla.f32 s3, s23, s18",
                "vmla.f32 s4, s24, s18",
                "vmla.f32 s5, s25, s18",
                "vmla.f32 s6, s26, s18",
                "vmla.f32 s7, s27, s18",
                "vldmia {p7}!, {{s20-s27}}",
                "vmla.f32 s0, s20, s19",
                "vmla.f32 s1, s21, s19",
                "vmla.f32 s2, s22, s19",
                "vmla.f32 s3, s23, s19",
                "vmla.f32 s4, s24, s19",
                "vmla.f32 s5, s25, s19",
                "vmla.f32 s6, s26, s19",
                "vmla.f32 s7, s27, s19",
                "vstmia {y}!, {{s0-s7}}",
                ".endif",
                ".if {four}",
                // 4 columns.
                "vldmia {y}, {{s0-s3}}",
                "vldmia {p0}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s12",
                "vmla.f32 s1, s21, s12",
                "vmla.f32 s2, s22, s12",
                "vmla.f32 s3, s23, s12",
                "vldmia {p1}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s13",
                "vmla.f32 s1, s21, s13",
                "vmla.f32 s2, s22, s13",
                "vmla.f32 s3, s23, s13",
                "vldmia {p2}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s14",
                "vmla.f32 s1, s21, s14",
                "vmla.f32 s2, s22, s14",
                "vmla.f32 s3, s23, s14",
                "vldmia {p3}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s15",
                "vmla.f32 s1, s21, s15",
                "vmla.f32 s2, s22, s15",
                "vmla.f32 s3, s23, s15",
                "vldmia {p4}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s16",
                "vmla.f32 s1, s21, s16",
                "vmla.f32 s2, s22, s16",
                "vmla.f32 s3, s23, s16",
                "vldmia {p5}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s17",
                "vmla.f32 s1, s21, s17",
                "vmla.f32 s2, s22, s17",
                "vmla.f32 s3, s23, s17",
                "vldmia {p6}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s18",
                "vmla.f32 s1, s21, s18",
                "vmla.f32 s2, s22, s18",
                "vmla.f32 s3, s23, s18",
                "vldmia {p7}!, {{s20-s23}}",
                "vmla.f32 s0, s20, s19",
                "vmla.f32 s1, s21, s19",
                "vmla.f32 s2, s22, s19",
                "vmla.f32 s3, s23, s19",
                "vstmia {y}!, {{s0-s3}}",
                ".endif",
                ".if {ones} >= 1",
                // Single column 1 of up to 3.
                "vldmia {y}, {{s0}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s12",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s0, s20, s13",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s0, s20, s14",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s0, s20, s15",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s0, s20, s16",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s0, s20, s17",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s0, s20, s18",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s0, s20, s19",
                "vstmia {y}!, {{s0}}",
                ".endif",
                ".if {ones} >= 2",
                // Single column 2 of up to 3.
                "vldmia {y}, {{s0}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s12",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s0, s20, s13",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s0, s20, s14",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s0, s20, s15",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s0, s20, s16",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s0, s20, s17",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s0, s20, s18",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s0, s20, s19",
                "vstmia {y}!, {{s0}}",
                ".endif",
                ".if {ones} >= 3",
                // Single column 3 of up to 3.
                "vldmia {y}, {{s0}}",
                "vldmia {p0}!, {{s20}}",
                "vmla.f32 s0, s20, s12",
                "vldmia {p1}!, {{s20}}",
                "vmla.f32 s0, s20, s13",
                "vldmia {p2}!, {{s20}}",
                "vmla.f32 s0, s20, s14",
                "vldmia {p3}!, {{s20}}",
                "vmla.f32 s0, s20, s15",
                "vldmia {p4}!, {{s20}}",
                "vmla.f32 s0, s20, s16",
                "vldmia {p5}!, {{s20}}",
                "vmla.f32 s0, s20, s17",
                "vldmia {p6}!, {{s20}}",
                "vmla.f32 s0, s20, s18",
                "vldmia {p7}!, {{s20}}",
                "vmla.f32 s0, s20, s19",
                "vstmia {y}!, {{s0}}",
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
}

// ---------------------------------------------------------------------------------------
// Kernel self-check
// ---------------------------------------------------------------------------------------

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

/// Checks the f32 matrix kernels that [`ValueNetwork`] uses on this target, and the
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

/// Largest ROWS·COLS of the self-check cases.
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
    let mut storage = [0.0f32; CHECK_MAX];
    let Some(k) = storage.get_mut(..ROWS * COLS) else {
        return Ok(());
    };
    fill_check_values(k, (ROWS * 1000 + COLS) as u32);
    let k: &[f32] = k;
    let mismatch = |kernel, index| KernelMismatch {
        kernel,
        rows: ROWS,
        cols: COLS,
        index,
    };

    let mut x = [0.0f32; COLS];
    fill_check_values(&mut x, 1 + COLS as u32);
    let mut reference = [0.0f32; ROWS];
    reference_matvec(k, COLS, &x, &mut reference);
    // NaN first, so that an output the kernel forgot to write is a difference.
    let mut fast = [f32::NAN; ROWS];
    let mut portable = [f32::NAN; ROWS];
    matvec::<f32, ROWS, COLS>(k, &x, &mut fast);
    portable_matvec::<f32, ROWS, COLS>(k, &x, &mut portable);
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
    portable_matvec_t_acc::<f32, ROWS, COLS>(k, &v, &mut portable);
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
        // not needed again: σ' = tanh is all the reverse pass uses). Each layer's
        // matrix product writes K_i h into that layer's tanh row, and the activation
        // loop turns it into tanh(K_i h + b_i) in place. The last layer's h is only
        // needed for the value.
        let mut h = [S::ZERO; W];
        let mut tanh = [[S::ZERO; W]; NTH];
        let (tanh0, tanh_residual) = match tanh.split_first_mut() {
            Some(split) => split,
            None => return Err(NetworkError::InvalidShape),
        };
        matvec::<S, W, D>(self.k0, &s, tanh0);
        if WITH_VALUE || NTH > 1 {
            for ((hj, tj), &bj) in h.iter_mut().zip(tanh0.iter_mut()).zip(self.b0) {
                let (sigma, tau) = log_cosh_with_derivative(*tj + bj);
                *hj = sigma;
                *tj = tau;
            }
        } else {
            for (tj, &bj) in tanh0.iter_mut().zip(self.b0) {
                *tj = log_cosh_derivative(*tj + bj);
            }
        }
        for (layer, ((k, bias), tanh_i)) in self
            .residual_layers()
            .zip(tanh_residual.iter_mut())
            .enumerate()
        {
            matvec::<S, W, W>(k, &h, tanh_i);
            // `layer` counts from 0 for K₁, so the last residual layer is NTH − 2.
            if WITH_VALUE || layer + 2 < NTH {
                for ((hj, tj), &bj) in h.iter_mut().zip(tanh_i.iter_mut()).zip(bias) {
                    let (sigma, tau) = log_cosh_with_derivative(*tj + bj);
                    *hj += step * sigma;
                    *tj = tau;
                }
            } else {
                for (tj, &bj) in tanh_i.iter_mut().zip(bias) {
                    *tj = log_cosh_derivative(*tj + bj);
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

        // Backward. g = ∂φ/∂h_i, starting from ∂φ/∂h_{nTh−1} = w. h is free now and
        // holds the cotangent u of the pre-activations.
        let u = &mut h;
        let mut g = [S::ZERO; W];
        for (gj, &wj) in g.iter_mut().zip(self.w) {
            *gj = wj;
        }
        for ((k, _bias), tanh_i) in self.residual_layers().rev().zip(tanh_residual.iter().rev()) {
            for ((uj, &gj), &tj) in u.iter_mut().zip(&g).zip(tanh_i) {
                *uj = step * (tj * gj);
            }
            matvec_t_acc::<S, W, W>(k, u, &mut g);
        }
        for ((uj, &gj), &tj) in u.iter_mut().zip(&g).zip(tanh0.iter()) {
            *uj = tj * gj;
        }
        // ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s).
        let mut grad_s = [S::ZERO; D];
        for (gs, &cj) in grad_s.iter_mut().zip(self.c) {
            *gs = cj;
        }
        matvec_t_acc::<S, W, D>(self.k0, u, &mut grad_s);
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

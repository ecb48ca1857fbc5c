//! The scalar type every model, the network and the solver are written over.
//!
//! One definition of each model serves the trainer (f64), the controller on the target
//! (f32) and the plant in the simulator (f64), so the mathematics is written once over
//! [`Real`]. We use a small trait of our own rather than nalgebra's `RealField` because
//! the code needs exactly the elementary functions below, each mapped to `libm` so that
//! the host and the Cortex-M target compute bit-identical f32 results (the same code on
//! both sides), and because `RealField`'s surface (complex fields, SIMD lanes) would make
//! every bound longer without being used.

use core::fmt::Debug;
use core::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

/// A real floating-point scalar: `f32` or `f64`.
///
/// Every method is total: it never panics, and non-finite inputs give non-finite
/// outputs, which the callers detect with [`Real::is_finite`].
pub trait Real:
    Copy
    + Default
    + Debug
    + PartialEq
    + PartialOrd
    + Add<Output = Self>
    + Sub<Output = Self>
    + Mul<Output = Self>
    + Div<Output = Self>
    + Neg<Output = Self>
    + AddAssign
    + SubAssign
    + MulAssign
    + DivAssign
    + Send
    + Sync
    + 'static
{
    /// 0.
    const ZERO: Self;
    /// 1.
    const ONE: Self;
    /// 2.
    const TWO: Self;
    /// ½.
    const HALF: Self;
    /// π.
    const PI: Self;
    /// Machine epsilon of the type.
    const EPSILON: Self;

    /// Converts from f64 (rounding to nearest for f32).
    fn from_f64(x: f64) -> Self;
    /// Converts to f64 (exact).
    fn to_f64(self) -> f64;
    /// Converts a small integer count (loop indices, dimensions).
    fn from_usize(n: usize) -> Self {
        Self::from_f64(n as f64)
    }

    /// eˣ.
    fn exp(self) -> Self;
    /// Natural logarithm.
    fn ln(self) -> Self;
    /// ln(1 + x), accurate for small x.
    fn ln_1p(self) -> Self;
    /// eˣ − 1, accurate for small x.
    fn expm1(self) -> Self;
    /// Hyperbolic tangent.
    fn tanh(self) -> Self;
    /// Sine.
    fn sin(self) -> Self;
    /// Cosine.
    fn cos(self) -> Self;
    /// Tangent.
    fn tan(self) -> Self;
    /// Four-quadrant arctangent of `self / x`.
    fn atan2(self, x: Self) -> Self;
    /// Square root.
    fn sqrt(self) -> Self;
    /// Absolute value.
    fn abs(self) -> Self;
    /// `true` unless NaN or ±∞.
    fn is_finite(self) -> bool;

    /// The larger of two values (NaN-ignoring, as `f64::max`).
    fn max(self, other: Self) -> Self;
    /// The smaller of two values (NaN-ignoring, as `f64::min`).
    fn min(self, other: Self) -> Self;

    /// Clamps into `[lo, hi]`; NaN stays NaN. Never panics, even when `lo > hi`
    /// (then the result is `lo`).
    #[inline]
    fn clamp_to(self, lo: Self, hi: Self) -> Self {
        if self < lo {
            lo
        } else if self > hi {
            hi
        } else {
            self
        }
    }

    /// x².
    #[inline]
    fn sq(self) -> Self {
        self * self
    }

    /// (σ(x), tanh x) for the value network's activation σ(x) = ln(eˣ + e⁻ˣ): what
    /// [`log_cosh_with_derivative`](crate::value_net::log_cosh_with_derivative) returns.
    ///
    /// The default (used by f64) takes one `expm1` and one `ln_1p` from libm. f32
    /// overrides it with an inlined rational evaluation that costs about a fifth of
    /// libm's `expm1f` + `log1pf` on a Cortex-M4 and is as accurate (see
    /// `scalar::log_cosh_tanh_f32`); it is plain Rust, so the host and the target
    /// compute the same bits.
    #[inline]
    fn log_cosh_tanh(self) -> (Self, Self) {
        log_cosh_tanh_libm(self)
    }

    /// `Some(v)` when `Self` is `f32`, else `None`: lets generic code hand f32 data to
    /// f32-only kernels (the value network's Cortex-M assembly) without `unsafe` or
    /// `TypeId`. Monomorphised to a constant, so the test costs nothing.
    #[doc(hidden)]
    #[inline]
    fn as_f32_slice(v: &[Self]) -> Option<&[f32]> {
        let _ = v;
        None
    }

    /// The `&mut` form of [`as_f32_slice`](Self::as_f32_slice).
    #[doc(hidden)]
    #[inline]
    fn as_f32_slice_mut(v: &mut [Self]) -> Option<&mut [f32]> {
        let _ = v;
        None
    }
}

macro_rules! impl_real {
    ($t:ty, $exp:path, $ln:path, $ln1p:path, $expm1:path, $tanh:path, $sin:path, $cos:path,
     $tan:path, $atan2:path, $sqrt:path, $fabs:path, $fmax:path, $fmin:path, $pi:expr,
     { $($extra:item)* }) => {
        impl Real for $t {
            const ZERO: Self = 0.0;
            const ONE: Self = 1.0;
            const TWO: Self = 2.0;
            const HALF: Self = 0.5;
            const PI: Self = $pi;
            const EPSILON: Self = <$t>::EPSILON;

            #[inline]
            fn from_f64(x: f64) -> Self {
                x as $t
            }
            #[inline]
            fn to_f64(self) -> f64 {
                self as f64
            }
            #[inline]
            fn exp(self) -> Self {
                $exp(self)
            }
            #[inline]
            fn ln(self) -> Self {
                $ln(self)
            }
            #[inline]
            fn ln_1p(self) -> Self {
                $ln1p(self)
            }
            #[inline]
            fn expm1(self) -> Self {
                $expm1(self)
            }
            #[inline]
            fn tanh(self) -> Self {
                $tanh(self)
            }
            #[inline]
            fn sin(self) -> Self {
                $sin(self)
            }
            #[inline]
            fn cos(self) -> Self {
                $cos(self)
            }
            #[inline]
            fn tan(self) -> Self {
                $tan(self)
            }
            #[inline]
            fn atan2(self, x: Self) -> Self {
                $atan2(self, x)
            }
            #[inline]
            fn sqrt(self) -> Self {
                $sqrt(self)
            }
            #[inline]
            fn abs(self) -> Self {
                $fabs(self)
            }
            #[inline]
            fn is_finite(self) -> bool {
                <$t>::is_finite(self)
            }
            #[inline]
            fn max(self, other: Self) -> Self {
                $fmax(self, other)
            }
            #[inline]
            fn min(self, other: Self) -> Self {
                $fmin(self, other)
            }
            $($extra)*
        }
    };
}

impl_real!(
    f32,
    libm::expf,
    libm::logf,
    libm::log1pf,
    libm::expm1f,
    libm::tanhf,
    sin_f32,
    cos_f32,
    tan_f32,
    libm::atan2f,
    sqrt_f32,
    libm::fabsf,
    libm::fmaxf,
    libm::fminf,
    core::f32::consts::PI,
    {
        #[inline(always)]
        fn log_cosh_tanh(self) -> (Self, Self) {
            log_cosh_tanh_f32(self)
        }
        #[inline(always)]
        fn as_f32_slice(v: &[Self]) -> Option<&[f32]> {
            Some(v)
        }
        #[inline(always)]
        fn as_f32_slice_mut(v: &mut [Self]) -> Option<&mut [f32]> {
            Some(v)
        }
    }
);
impl_real!(
    f64,
    libm::exp,
    libm::log,
    libm::log1p,
    libm::expm1,
    libm::tanh,
    libm::sin,
    libm::cos,
    libm::tan,
    libm::atan2,
    libm::sqrt,
    libm::fabs,
    libm::fmax,
    libm::fmin,
    core::f64::consts::PI,
    {}
);

/// √x for f32. On a Cortex-M with a single-precision FPU it is one VSQRT.F32: IEEE 754
/// square roots are correctly rounded, as libm's `sqrtf` (which the other targets
/// call, and which on ARM would run a bit-by-bit integer routine and its table), so
/// both give the same bits for every x ≥ 0 and ±0; a NaN for x < 0 on both.
#[inline(always)]
fn sqrt_f32(x: f32) -> f32 {
    #[cfg(all(target_arch = "arm", target_abi = "eabihf"))]
    {
        let bits: u32;
        // SAFETY: FPU and core register moves and VSQRT on s15, which the block saves
        // and restores on the stack (the `sreg` operand class needs a target feature
        // that thumbv7em-none-eabihf does not enable), so no register the compiler
        // uses changes; it touches no memory of the program.
        unsafe {
            core::arch::asm!(
                "vpush {{s15}}",
                "vmov s15, {x}",
                "vsqrt.f32 s15, s15",
                "vmov {y}, s15",
                "vpop {{s15}}",
                x = in(reg) x.to_bits(),
                y = lateout(reg) bits,
                options(pure, nomem, preserves_flags)
            );
        }
        f32::from_bits(bits)
    }
    #[cfg(not(all(target_arch = "arm", target_abi = "eabihf")))]
    {
        libm::sqrtf(x)
    }
}

/// |x| up to which the f32 trigonometric functions use the short polynomials below
/// directly; beyond it, x is first reduced by multiples of π/2 ([`reduce_half_pi`]).
const TRIG_POLY_LIMIT: f32 = core::f32::consts::FRAC_PI_4;

/// sin x for f32, in f32 arithmetic only. libm's `sinf` evaluates its kernel in double
/// precision, which a Cortex-M4F (single-precision FPU) runs in software: about a
/// thousand instructions a call, and about 10 KB of flash for the double routines and
/// the large-argument reduction. For |x| ≤ π/4 (the bicycles' steering angles, in every
/// fixed-point iteration) a degree-9 Taylor polynomial in f32 (truncation error below
/// 2e-9, well under half an ulp) is used; larger finite x are reduced to
/// x = qπ/2 + r, |r| ≤ π/4, in integer arithmetic with 64 fraction bits
/// ([`reduce_half_pi`]), and the quadrant q picks ±sin r or ±cos r. Within 1.5 ulps of
/// f64 libm on every argument the tests try (every binade, and next to the first
/// 100 000 multiples of π/2); NaN for ±∞ and NaN.
#[inline]
fn sin_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        sin_kernel(x)
    } else {
        sin_reduced(x)
    }
}

/// cos x for f32: a degree-10 Taylor polynomial for |x| ≤ π/4, the reduction beyond
/// (see [`sin_f32`]).
#[inline]
fn cos_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        cos_kernel(x)
    } else {
        cos_reduced(x)
    }
}

/// tan x for f32: the quotient of the two polynomials, after the reduction beyond π/4
/// (see [`sin_f32`]).
#[inline]
fn tan_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        sin_kernel(x) / cos_kernel(x)
    } else {
        tan_reduced(x)
    }
}

/// sin r for |r| ≤ π/4: x + x·z·p(z), z = x², the Taylor coefficients to x⁹.
#[inline(always)]
fn sin_kernel(x: f32) -> f32 {
    let z = x * x;
    if z == 0.0 {
        // sin(±0) = ±0 (the sum below would turn −0 into +0).
        return x;
    }
    let p = -1.0 / 6.0 + z * (1.0 / 120.0 + z * (-1.0 / 5040.0 + z * (1.0 / 362_880.0)));
    x + x * z * p
}

/// cos r for |r| ≤ π/4: the Taylor polynomial to x¹⁰ in z = x².
#[inline(always)]
fn cos_kernel(x: f32) -> f32 {
    let z = x * x;
    1.0 + z
        * (-0.5
            + z * (1.0 / 24.0
                + z * (-1.0 / 720.0 + z * (1.0 / 40_320.0 + z * (-1.0 / 3_628_800.0)))))
}

/// sin x for |x| > π/4 or x not finite.
#[inline(never)]
fn sin_reduced(x: f32) -> f32 {
    sin_cos_reduced(x).0
}

/// cos x for |x| > π/4 or x not finite.
#[inline(never)]
fn cos_reduced(x: f32) -> f32 {
    sin_cos_reduced(x).1
}

/// tan x for |x| > π/4 or x not finite: sin x / cos x of [`sin_cos_reduced`] (for odd
/// quadrants that is −cos r / sin r).
#[inline(never)]
fn tan_reduced(x: f32) -> f32 {
    let (s, c) = sin_cos_reduced(x);
    s / c
}

/// (sin x, cos x) from x = ±(kπ/2 + r) ([`reduce_half_pi`]): with q = k mod 4,
/// sin x = ±(sin r, cos r, −sin r, −cos r)[q] (the sign of x) and
/// cos x = (cos r, −sin r, −cos r, sin r)[q]; NaN for ±∞ and NaN. One copy in the image
/// for the three functions.
#[inline(never)]
fn sin_cos_reduced(x: f32) -> (f32, f32) {
    let Some((q, r)) = reduce_half_pi(x) else {
        return (f32::NAN, f32::NAN);
    };
    let (s, c) = (sin_kernel(r), cos_kernel(r));
    let (s, c) = match q {
        0 => (s, c),
        1 => (c, -s),
        2 => (-s, -c),
        _ => (-c, s),
    };
    (if x < 0.0 { -s } else { s }, c)
}

/// The bits of 2/π, most significant first, after 26 zero bits: bit i of this string
/// (bit 31 − i mod 32 of word i / 32) is the bit of weight 2^(25 − i) of 2/π (0 for
/// i ≤ 25, then 0.101000101111100… in binary). The leading zeros let one formula serve
/// every exponent (see [`reduce_half_pi`]); 256 bits cover the largest f32.
/// Computed with exact integer arithmetic (Machin's formula) and checked against
/// 2/π in f64 by the tests.
const TWO_OVER_PI_BITS: [u32; 8] = [
    0x0000_0028,
    0xBE60_DB93,
    0x9105_4A7F,
    0x09D5_F47D,
    0x4D37_7036,
    0xD8A5_664F,
    0x10E4_107F,
    0x9458_EAF7,
];

/// (q, r) with |x| = kπ/2 + r, q = k mod 4 and |r| ≤ π/4, for finite x (`None` for ±∞
/// and NaN; (0, |x|) for |x| ≤ π/4); the Payne–Hanek reduction in integer arithmetic,
/// so that it is the same on every target and needs no double precision.
///
/// |x| = m · 2^E with m < 2²⁴ an integer. Then |x| · 2/π mod 4 = m · 2^E · Σ_k b_k 2^−k
/// mod 4, where the bits b_k with k ≤ E − 2 contribute multiples of 4 and drop out. A
/// 96-bit window W of the bits from k = E − 1 on gives m · W · 2⁻⁹⁴ mod 4 (the bits
/// below the window change it by less than 2⁻⁶⁸): its two integer bits are k mod 4 and
/// its next 64 bits the fraction, rounded to the nearer multiple (q + 1 for a
/// fraction ≥ ½). The fraction f ∈ [−½, ½) times π/2 is then formed from its top 32
/// bits (normalized) times π/2 · 2³¹ in a 64-bit product, rounded once to f32: about
/// half an ulp of r. The closest f32 to a multiple of π/2 is about 2⁻²⁹ away, far above
/// the 2⁻⁶⁴ resolution of f.
fn reduce_half_pi(x: f32) -> Option<(u32, f32)> {
    if !x.is_finite() {
        return None;
    }
    let magnitude = libm::fabsf(x);
    if magnitude <= TRIG_POLY_LIMIT {
        return Some((0, magnitude));
    }
    let bits = magnitude.to_bits();
    let field = bits >> 23; // 126 … 254 from here on
    let m = u64::from((bits & 0x007f_ffff) | 0x0080_0000);
    // E = field − 150; the window starts at bit index (E − 1) + 25 = field − 126 of the
    // table: 0 … 128.
    let start = field.saturating_sub(126) as usize;
    let (word, shift) = (start / 32, (start % 32) as u32);
    let table = |i: usize| u64::from(TWO_OVER_PI_BITS.get(i).copied().unwrap_or(0));
    let window = |i: usize| (((table(i) << 32) | table(i + 1)) >> (32 - shift)) as u32;
    let (w2, w1, w0) = (window(word), window(word + 1), window(word + 2));
    // P = m · W mod 2⁹⁶ in 32-bit limbs p0, p1, p2.
    let p0 = m * u64::from(w0);
    let p1 = m * u64::from(w1) + (p0 >> 32);
    let p2 = (m * u64::from(w2) + (p1 >> 32)) as u32;
    // The binary point of P · 2⁻⁹⁴ is at bit 94: q is bits 94 and 95, the fraction
    // bits 30 … 93.
    let fraction = (u64::from(p2 & 0x3fff_ffff) << 34)
        | (u64::from(p1 as u32) << 2)
        | u64::from(p0 as u32 >> 30);
    let q = ((p2 >> 30) + (fraction >> 63) as u32) & 3;
    // As a signed fraction of π/2 in [−½, ½): the two's complement reading.
    let f = fraction as i64;
    let f_abs = f.unsigned_abs();
    if f_abs == 0 {
        return Some((q, 0.0));
    }
    let lz = f_abs.leading_zeros();
    let top = ((f_abs << lz) >> 32) as u32;
    // π/2 · 2³¹ rounded (0xC90FDAA2); the product has its leading bit at 63 or 62.
    let product = u64::from(top) * 0xC90F_DAA2_u64;
    // r = product · 2⁻⁶³ · 2⁻ˡᶻ (two exact power-of-two scalings: lz ≤ 63).
    let pow2 = |e: u32| f32::from_bits((127 - e) << 23);
    let r = product as f32 * pow2(63) * pow2(lz);
    Some((q, if f < 0 { -r } else { r }))
}

/// Dot product of two slices over their common length.
#[inline]
pub fn dot<S: Real>(a: &[S], b: &[S]) -> S {
    a.iter().zip(b).fold(S::ZERO, |acc, (&x, &y)| acc + x * y)
}

/// Squared Euclidean norm.
#[inline]
pub fn norm_sq<S: Real>(a: &[S]) -> S {
    dot(a, a)
}

/// `true` when every element is finite.
#[inline]
pub fn all_finite<S: Real>(a: &[S]) -> bool {
    a.iter().all(|x| x.is_finite())
}

// ---------------------------------------------------------------------------------------
// The activation's evaluation: (σ(x), tanh x) for σ(x) = ln(eˣ + e⁻ˣ)
// ---------------------------------------------------------------------------------------
//
// The two implementations of [`Real::log_cosh_tanh`]; the activation itself and its
// derivatives are `value_net::activation`, which calls them through the trait. Both
// start from m = e^{−2|x|} − 1 ∈ (−1, 0]:
//
//     tanh |x| = −m / (2 + m),     σ(x) = |x| + ln(1 + e^{−2|x|}) = |x| + ln(2 + m).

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

#[cfg(test)]
mod tests {
    use super::*;

    fn check<S: Real>() {
        let x = S::from_f64(0.3);
        assert!((x.exp().ln() - x).abs().to_f64() < 1e-6);
        assert!((x.sin().sq() + x.cos().sq() - S::ONE).abs().to_f64() < 1e-6);
        assert_eq!(S::from_f64(5.0).clamp_to(S::ZERO, S::ONE), S::ONE);
        assert!(!S::from_f64(f64::NAN).is_finite());
        assert!(S::from_f64(f64::NAN)
            .clamp_to(S::ZERO, S::ONE)
            .to_f64()
            .is_nan());
    }

    /// The error of an f32 result against an f64 reference, in ulps of the reference.
    fn ulps(a: f32, b: f64) -> f64 {
        let ulp = (b.abs() as f32).max(f32::MIN_POSITIVE);
        let ulp = f32::from_bits(ulp.to_bits() + 1) - ulp;
        (a as f64 - b).abs() / ulp as f64
    }

    /// The worst errors (sin, cos, tan) in ulps against f64 libm over `xs`.
    fn worst_ulps(xs: impl Iterator<Item = f32>) -> [f64; 3] {
        let mut worst = [0.0f64; 3];
        for x in xs {
            let xd = x as f64;
            worst[0] = worst[0].max(ulps(Real::sin(x), libm::sin(xd)));
            worst[1] = worst[1].max(ulps(Real::cos(x), libm::cos(xd)));
            worst[2] = worst[2].max(ulps(Real::tan(x), libm::tan(xd)));
        }
        worst
    }

    /// The f32 polynomials against f64 libm: sin and cos within 1.5 ulps, tan (a
    /// quotient of the two) within 3, on [−π/4, π/4].
    #[test]
    fn f32_trigonometry_is_accurate_on_the_polynomials_interval() {
        let worst = worst_ulps((0..=200_000).map(|i| {
            -core::f32::consts::FRAC_PI_4 + (i as f32) * (core::f32::consts::FRAC_PI_2 / 200_000.0)
        }));
        assert!(
            worst[0] <= 1.5 && worst[1] <= 1.5 && worst[2] <= 3.0,
            "worst errors in ulps (sin, cos, tan): {worst:?}"
        );
        assert!(Real::sin(f32::NAN).is_nan() && Real::cos(f32::INFINITY).is_nan());
        assert!(Real::tan(f32::NEG_INFINITY).is_nan() && Real::sin(-f32::INFINITY).is_nan());
        assert_eq!(Real::sin(0.0f32).to_bits(), 0.0f32.to_bits());
        assert_eq!(Real::sin(-0.0f32).to_bits(), (-0.0f32).to_bits());
    }

    /// Beyond π/4, through the integer reduction, against f64 libm (which reduces in
    /// double precision, an independent method): sin and cos within 1.5 ulps, tan within
    /// 3, over every binade up to f32::MAX (both signs), and at the f32 values nearest
    /// the multiples kπ/2 (k ≤ 100 000), where the reduction cancels most, and at the
    /// f32 known to lie nearest a multiple of π/2 (16 367 173 · 2⁷²).
    #[test]
    fn f32_trigonometry_is_accurate_beyond_the_polynomials_interval() {
        // A fixed xorshift sequence: 64 mantissas in each of the binades 2⁻¹ … 2¹²⁷.
        let mut state = 0x9E37_79B9_7F4A_7C15_u64;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let binades = (126u32..=254).flat_map(move |field| {
            (0..64).map(move |_| f32::from_bits((field << 23) | (next() as u32 & 0x007f_ffff)))
        });
        let near_multiples = (1..=100_000u32).flat_map(|k| {
            let near = (k as f64 * core::f64::consts::FRAC_PI_2) as f32;
            [near.next_down(), near, near.next_up()]
        });
        let special = [
            16_367_173.0 * 2f32.powi(72),
            f32::MAX,
            core::f32::consts::FRAC_PI_4.next_up(),
        ];
        let xs = binades
            .chain(near_multiples)
            .chain(special)
            .filter(|&x| x > core::f32::consts::FRAC_PI_4)
            .flat_map(|x| [x, -x]);
        let worst = worst_ulps(xs);
        assert!(
            worst[0] <= 1.5 && worst[1] <= 1.5 && worst[2] <= 3.0,
            "worst errors in ulps (sin, cos, tan): {worst:?}"
        );
    }

    /// The table of 2/π: its first 53 bits after the 26 leading zeros are 2/π in f64.
    #[test]
    fn two_over_pi_table() {
        let mut bits = 0u64;
        for i in 26..26 + 53 {
            let word = super::TWO_OVER_PI_BITS[i / 32];
            bits = (bits << 1) | u64::from((word >> (31 - i % 32)) & 1);
        }
        let value = bits as f64 * 2f64.powi(-53);
        assert!((value - core::f64::consts::FRAC_2_PI).abs() <= 2f64.powi(-53));
        assert_eq!(super::TWO_OVER_PI_BITS[0] >> 6, 0, "26 leading zero bits");
    }

    #[test]
    fn f32_and_f64() {
        check::<f32>();
        check::<f64>();
    }
}

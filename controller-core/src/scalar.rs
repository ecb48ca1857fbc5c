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
    libm::sqrtf,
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

/// |x| up to which the f32 trigonometric functions use the short polynomials below.
const TRIG_POLY_LIMIT: f32 = core::f32::consts::FRAC_PI_4;

/// sin x for f32. libm's `sinf` evaluates its kernel in double precision, which a
/// Cortex-M4F (single-precision FPU) runs in software: about a thousand instructions a
/// call. The models call sin, cos and tan on angles and steering angles that are small
/// (the bicycles' |δ| ≤ δ_max = 0.5, in every fixed-point iteration), so for
/// |x| ≤ π/4 a degree-9 Taylor polynomial in f32 (truncation error below 2e-9, i.e. well
/// under half an ulp) is used; larger or non-finite x go to libm.
#[inline]
fn sin_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        let z = x * x;
        if z == 0.0 {
            // sin(±0) = ±0 (the sum below would turn −0 into +0).
            return x;
        }
        let p = -1.0 / 6.0 + z * (1.0 / 120.0 + z * (-1.0 / 5040.0 + z * (1.0 / 362_880.0)));
        x + x * z * p
    } else {
        libm::sinf(x)
    }
}

/// cos x for f32: a degree-10 Taylor polynomial for |x| ≤ π/4 (see [`sin_f32`]).
#[inline]
fn cos_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        let z = x * x;
        1.0 + z
            * (-0.5
                + z * (1.0 / 24.0
                    + z * (-1.0 / 720.0 + z * (1.0 / 40_320.0 + z * (-1.0 / 3_628_800.0)))))
    } else {
        libm::cosf(x)
    }
}

/// tan x for f32: sin/cos of the polynomials for |x| ≤ π/4 (see [`sin_f32`]).
#[inline]
fn tan_f32(x: f32) -> f32 {
    if libm::fabsf(x) <= TRIG_POLY_LIMIT {
        sin_f32(x) / cos_f32(x)
    } else {
        libm::tanf(x)
    }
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

    /// The f32 polynomials against f64 libm: sin and cos within 1.5 ulps, tan (a
    /// quotient of the two) within 3, on [−π/4, π/4]; libm's own results outside.
    #[test]
    fn f32_trigonometry_is_accurate() {
        let ulps = |a: f32, b: f64| {
            let ulp = (b.abs() as f32).max(f32::MIN_POSITIVE);
            let ulp = f32::from_bits(ulp.to_bits() + 1) - ulp;
            ((a as f64 - b).abs() / ulp as f64) as f32
        };
        let mut worst = [0.0f32; 3];
        for i in 0..=200_000 {
            let x = -core::f32::consts::FRAC_PI_4
                + (i as f32) * (core::f32::consts::FRAC_PI_2 / 200_000.0);
            let xd = x as f64;
            worst[0] = worst[0].max(ulps(Real::sin(x), libm::sin(xd)));
            worst[1] = worst[1].max(ulps(Real::cos(x), libm::cos(xd)));
            worst[2] = worst[2].max(ulps(Real::tan(x), libm::tan(xd)));
        }
        assert!(
            worst[0] <= 1.5 && worst[1] <= 1.5 && worst[2] <= 3.0,
            "worst errors in ulps (sin, cos, tan): {worst:?}"
        );
        for x in [1.0f32, -2.5, 10.0, 1e5] {
            assert_eq!(Real::sin(x), libm::sinf(x));
            assert_eq!(Real::cos(x), libm::cosf(x));
            assert_eq!(Real::tan(x), libm::tanf(x));
        }
        assert!(Real::sin(f32::NAN).is_nan() && Real::cos(f32::INFINITY).is_nan());
        assert_eq!(Real::sin(0.0f32).to_bits(), 0.0f32.to_bits());
        assert_eq!(Real::sin(-0.0f32).to_bits(), (-0.0f32).to_bits());
    }

    #[test]
    fn f32_and_f64() {
        check::<f32>();
        check::<f64>();
    }
}

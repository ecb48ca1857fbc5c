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
    /// `value_net::log_cosh_tanh_f32`); it is plain Rust, so the host and the target
    /// compute the same bits.
    #[inline]
    fn log_cosh_tanh(self) -> (Self, Self) {
        crate::value_net::log_cosh_tanh_libm(self)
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
    libm::sinf,
    libm::cosf,
    libm::tanf,
    libm::atan2f,
    libm::sqrtf,
    libm::fabsf,
    libm::fmaxf,
    libm::fminf,
    core::f32::consts::PI,
    {
        #[inline(always)]
        fn log_cosh_tanh(self) -> (Self, Self) {
            crate::value_net::log_cosh_tanh_f32(self)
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

    #[test]
    fn f32_and_f64() {
        check::<f32>();
        check::<f64>();
    }
}

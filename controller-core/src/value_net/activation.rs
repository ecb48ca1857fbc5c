//! The activation of the value network, σ(x) = log(eˣ + e⁻ˣ), and its derivatives.
//!
//! ```text
//! σ(x)   = log(eˣ + e⁻ˣ) = |x| + ln(1 + e^{−2|x|}) = ln cosh x + ln 2
//! σ'(x)  = tanh x
//! σ''(x) = 1 − tanh² x = sech² x = 4e/(1 + e)²,   e = e^{−2|x|}
//! ```
//!
//! The second form of σ never overflows (e^{−2|x|} ∈ (0, 1]). The network needs σ and σ'
//! of the same argument on every unit, so both come from one exponential
//! ([`log_cosh_with_derivative`]). The numerical evaluation itself is a method of the
//! scalar type, [`Real::log_cosh_tanh`]: libm's `expm1` and `log1p` for f64, a short
//! rational approximation for f32 (the controller on the target), both in
//! [`crate::scalar`]. This module is the one definition that the controller, the
//! run-time network and the trainer call.

use crate::scalar::Real;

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

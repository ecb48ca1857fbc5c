//! The dual number [`Dual`] and its [`Real`] impl (the rules: [`Dual`]'s docs).

use core::cmp::Ordering;
use core::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use crate::scalar::Real;

/// A dual number `value + tangent·ε` with ε² = 0: forward-mode automatic
/// differentiation along one direction.
///
/// `f(Dual::new(x, v))` has value `f(x)` and tangent `f'(x)·v` (for a function of many
/// variables, seed the tangents with a direction `v`; the output's tangent is the
/// directional derivative). `Dual<Dual<S>>` ([`HyperDual`]) carries two independent
/// infinitesimals, and its tangent's tangent is a second derivative.
///
/// ```
/// use controller_core::autodiff::Dual;
/// use controller_core::Real;
///
/// let x = Dual::variable(0.5_f64);
/// let y = x.sin() * x.exp();
/// assert_eq!(y.value, 0.5_f64.sin() * 0.5_f64.exp());
/// let dy = 0.5_f64.exp() * (0.5_f64.sin() + 0.5_f64.cos());
/// assert!((y.tangent - dy).abs() < 1e-15);
/// ```
///
/// # The rules
///
/// Every operation computes its value exactly as `S` computes it (the same `S`
/// operation on the values, so a model evaluated over `Dual<S>` has, in its value
/// parts, the bits of the model evaluated over `S`), and its tangent by the chain rule.
/// The rules, with `x = a + ȧε`:
///
/// | function | tangent | note |
/// |---|---|---|
/// | `x ± y`, `x·y`, `x/y` | `ȧ ± ḃ`, `a ḃ + ȧ b`, `(ȧ − (a/b) ḃ)/b` | |
/// | `exp`, `expm1` | `eᵃ ȧ` | `expm1`'s from `exp`, not `expm1(a) + 1`, which loses the relative precision of `eᵃ` for a ≪ 0 |
/// | `ln`, `ln_1p` | `ȧ/a`, `ȧ/(1 + a)` | |
/// | `tanh` | `sech²a · ȧ = 4e/(1 + e)² ȧ`, `e = e^{−2\|a\|}` | not `1 − tanh²a`, which cancels for large \|a\| |
/// | `sin`, `cos`, `tan` | `cos a ȧ`, `−sin a ȧ`, `(1 + tan²a) ȧ` | |
/// | `atan2(y, x)` | `(x ẏ − y ẋ)/(x² + y²)` | 0 when both tangents are 0 (also at the origin) |
/// | `sqrt` | `ȧ/(2√a)` | 0 when `ȧ = 0` (also at a = 0) |
/// | `abs` | `sign(a) ȧ`, with sign(0) = 0 | the midpoint of the subdifferential at 0 |
/// | `max`, `min`, `clamp_to` | the tangent of the argument chosen | ties: `self`'s; `clamp_to` at a bound: `self`'s |
///
/// Non-finite numbers: where `S` gives a non-finite value, the dual's value is that
/// value (`Dual::is_finite` checks value and tangent), and a NaN or infinite tangent
/// stays non-finite through every function that is differentiable at the value.
/// Where IEEE gives a finite answer for a non-finite argument (exp(−∞) = 0,
/// tanh(∞) = 1, the NaN-ignoring `max` and `min`), the dual gives it too, with a
/// finite tangent. The two zero-tangent rules keep constants constant: `sqrt(0)` and
/// `atan2(0, 0)` have no derivative, but a function of constants only must not get a
/// NaN tangent from them.
///
/// Comparisons: `PartialOrd` orders by the value only, so that model code that branches
/// on a comparison (`if x < lo`, `clamp_to`, `max`) takes, over `Dual<S>`, the branch it
/// takes over `S`, and AD differentiates that branch. `PartialEq` is derived and
/// compares value *and* tangent (so `x == y` can be false while `x.partial_cmp(&y)` is
/// `Some(Equal)`): model code that special-cases equality (`if x == S::ZERO`) may
/// therefore take another branch over `Dual<S>` than over `S` when `x` carries a
/// tangent.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Dual<S> {
    /// The value `a`.
    pub value: S,
    /// The tangent `ȧ` (the coefficient of ε).
    pub tangent: S,
}

/// `Dual<Dual<S>>`: `a + b ε₁ + c ε₂ + d ε₁ε₂` with ε₁² = ε₂² = 0, stored as
/// `Dual { value: Dual { value: a, tangent: b }, tangent: Dual { value: c, tangent: d } }`
/// (ε₁ is the inner infinitesimal, ε₂ the outer). Seeding ε₁ along `v` and ε₂ along
/// `w` gives, in `d`, the second derivative `vᵀ ∇²f w`.
pub type HyperDual<S> = Dual<Dual<S>>;

impl<S: Real> Dual<S> {
    /// `value + tangent·ε`.
    #[inline]
    pub const fn new(value: S, tangent: S) -> Self {
        Self { value, tangent }
    }

    /// A constant: tangent 0.
    #[inline]
    pub const fn constant(value: S) -> Self {
        Self {
            value,
            tangent: S::ZERO,
        }
    }

    /// The variable of differentiation: tangent 1.
    #[inline]
    pub const fn variable(value: S) -> Self {
        Self {
            value,
            tangent: S::ONE,
        }
    }
}

impl<S: Real> HyperDual<S> {
    /// `a + b ε₁ + c ε₂ + d ε₁ε₂` (see [`HyperDual`]).
    #[inline]
    pub const fn hyper(a: S, b: S, c: S, d: S) -> Self {
        Dual {
            value: Dual::new(a, b),
            tangent: Dual::new(c, d),
        }
    }
}

impl<S: Real> PartialOrd for Dual<S> {
    /// Orders by the value only (see the module docs).
    #[inline]
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        self.value.partial_cmp(&other.value)
    }
}

/// `true` when `x` is NaN (at any nesting, by the value: NaN is unordered with itself).
#[inline]
fn is_nan<S: Real>(x: S) -> bool {
    x.partial_cmp(&x).is_none()
}

impl<S: Real> Add for Dual<S> {
    type Output = Self;
    #[inline]
    fn add(self, rhs: Self) -> Self {
        Self::new(self.value + rhs.value, self.tangent + rhs.tangent)
    }
}

impl<S: Real> Sub for Dual<S> {
    type Output = Self;
    #[inline]
    fn sub(self, rhs: Self) -> Self {
        Self::new(self.value - rhs.value, self.tangent - rhs.tangent)
    }
}

impl<S: Real> Mul for Dual<S> {
    type Output = Self;
    #[inline]
    fn mul(self, rhs: Self) -> Self {
        Self::new(
            self.value * rhs.value,
            self.value * rhs.tangent + self.tangent * rhs.value,
        )
    }
}

impl<S: Real> Div for Dual<S> {
    type Output = Self;
    #[inline]
    fn div(self, rhs: Self) -> Self {
        // (a/b)' = (ȧ − (a/b) ḃ)/b: reuses the quotient, and does not form b², which
        // would overflow or underflow long before a/b does.
        let q = self.value / rhs.value;
        Self::new(q, (self.tangent - q * rhs.tangent) / rhs.value)
    }
}

impl<S: Real> Neg for Dual<S> {
    type Output = Self;
    #[inline]
    fn neg(self) -> Self {
        Self::new(-self.value, -self.tangent)
    }
}

impl<S: Real> AddAssign for Dual<S> {
    #[inline]
    fn add_assign(&mut self, rhs: Self) {
        *self = *self + rhs;
    }
}

impl<S: Real> SubAssign for Dual<S> {
    #[inline]
    fn sub_assign(&mut self, rhs: Self) {
        *self = *self - rhs;
    }
}

impl<S: Real> MulAssign for Dual<S> {
    #[inline]
    fn mul_assign(&mut self, rhs: Self) {
        *self = *self * rhs;
    }
}

impl<S: Real> DivAssign for Dual<S> {
    #[inline]
    fn div_assign(&mut self, rhs: Self) {
        *self = *self / rhs;
    }
}

impl<S: Real> Real for Dual<S> {
    const ZERO: Self = Self::constant(S::ZERO);
    const ONE: Self = Self::constant(S::ONE);
    const TWO: Self = Self::constant(S::TWO);
    const HALF: Self = Self::constant(S::HALF);
    const PI: Self = Self::constant(S::PI);
    const EPSILON: Self = Self::constant(S::EPSILON);

    /// A constant (tangent 0).
    #[inline]
    fn from_f64(x: f64) -> Self {
        Self::constant(S::from_f64(x))
    }

    /// The value (the tangent is dropped).
    #[inline]
    fn to_f64(self) -> f64 {
        self.value.to_f64()
    }

    #[inline]
    fn exp(self) -> Self {
        let e = self.value.exp();
        Self::new(e, e * self.tangent)
    }

    #[inline]
    fn ln(self) -> Self {
        Self::new(self.value.ln(), self.tangent / self.value)
    }

    #[inline]
    fn ln_1p(self) -> Self {
        Self::new(self.value.ln_1p(), self.tangent / (S::ONE + self.value))
    }

    #[inline]
    fn expm1(self) -> Self {
        // eᵃ from exp: expm1(a) + 1 would keep only the absolute precision of
        // expm1(a) ≈ −1 for a ≪ 0.
        Self::new(self.value.expm1(), self.value.exp() * self.tangent)
    }

    #[inline]
    fn tanh(self) -> Self {
        // sech²a = 4e/(1 + e)² with e = e^{−2|a|} ∈ (0, 1]: accurate to a few ulps
        // relative for every a (1 − tanh²a cancels to 0 for |a| ≳ 19 in f64). sech² is
        // even, so |a|'s kink at 0 does not show (its slope there is 0).
        let ax = self.value.abs();
        let e = (-(ax + ax)).exp();
        let one_e = S::ONE + e;
        let sech2 = (e + e + e + e) / (one_e * one_e);
        Self::new(self.value.tanh(), sech2 * self.tangent)
    }

    #[inline]
    fn sin(self) -> Self {
        Self::new(self.value.sin(), self.value.cos() * self.tangent)
    }

    #[inline]
    fn cos(self) -> Self {
        Self::new(self.value.cos(), -self.value.sin() * self.tangent)
    }

    #[inline]
    fn tan(self) -> Self {
        // tan' = 1 + tan² = sec²: from the value already computed, no second trig call.
        let t = self.value.tan();
        Self::new(t, (S::ONE + t * t) * self.tangent)
    }

    #[inline]
    fn atan2(self, x: Self) -> Self {
        // ∂atan2(y, x) = (x dy − y dx)/(x² + y²); undefined at the origin, where
        // constants (both tangents 0) keep the tangent 0.
        let (y, dy, xv, dx) = (self.value, self.tangent, x.value, x.tangent);
        let tangent = if dy == S::ZERO && dx == S::ZERO {
            S::ZERO
        } else {
            (xv * dy - y * dx) / (xv * xv + y * y)
        };
        Self::new(y.atan2(xv), tangent)
    }

    #[inline]
    fn sqrt(self) -> Self {
        let s = self.value.sqrt();
        // √ has no derivative at 0 (±∞ for a tangent ≠ 0, which the quotient gives);
        // a constant keeps the tangent 0.
        let tangent = if self.tangent == S::ZERO {
            S::ZERO
        } else {
            self.tangent / (s + s)
        };
        Self::new(s, tangent)
    }

    #[inline]
    fn abs(self) -> Self {
        let tangent = match self.value.partial_cmp(&S::ZERO) {
            Some(Ordering::Greater) => self.tangent,
            Some(Ordering::Less) => -self.tangent,
            // sign(0) = 0; the product keeps a NaN or infinite tangent non-finite.
            Some(Ordering::Equal) => self.tangent * S::ZERO,
            // A NaN value: a NaN tangent too.
            None => self.tangent * self.value,
        };
        Self::new(self.value.abs(), tangent)
    }

    /// Value and tangent finite.
    #[inline]
    fn is_finite(self) -> bool {
        self.value.is_finite() && self.tangent.is_finite()
    }

    /// The value is `S::max` of the values (NaN-ignoring); the tangent is the chosen
    /// argument's (`self`'s at a tie).
    #[inline]
    fn max(self, other: Self) -> Self {
        let take_other = match self.value.partial_cmp(&other.value) {
            Some(Ordering::Less) => true,
            Some(_) => false,
            // One of the two is NaN: the other one is chosen (both NaN: the value is
            // NaN anyway).
            None => is_nan(self.value),
        };
        let tangent = if take_other {
            other.tangent
        } else {
            self.tangent
        };
        Self::new(self.value.max(other.value), tangent)
    }

    /// The value is `S::min` of the values (NaN-ignoring); the tangent is the chosen
    /// argument's (`self`'s at a tie).
    #[inline]
    fn min(self, other: Self) -> Self {
        let take_other = match self.value.partial_cmp(&other.value) {
            Some(Ordering::Greater) => true,
            Some(_) => false,
            None => is_nan(self.value),
        };
        let tangent = if take_other {
            other.tangent
        } else {
            self.tangent
        };
        Self::new(self.value.min(other.value), tangent)
    }

    /// The trait's rule on the values (NaN stays NaN; `lo` when `lo > hi`), with the
    /// chosen argument's tangent: `self`'s inside `[lo, hi]` and on its bounds.
    #[inline]
    fn clamp_to(self, lo: Self, hi: Self) -> Self {
        if self.value < lo.value {
            lo
        } else if self.value > hi.value {
            hi
        } else {
            self
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    type D = Dual<f64>;

    /// Relative error with a floor of 1 on the scale.
    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol * b.abs().max(1.0)
    }

    fn d(f: impl Fn(D) -> D, x: f64) -> (f64, f64) {
        let y = f(D::variable(x));
        (y.value, y.tangent)
    }

    /// Second derivative through a hyper-dual seeded with ε₁ = ε₂ = 1.
    fn d2(f: impl Fn(HyperDual<f64>) -> HyperDual<f64>, x: f64) -> f64 {
        f(HyperDual::hyper(x, 1.0, 1.0, 0.0)).tangent.tangent
    }

    /// Every elementary function's tangent against its derivative written out with
    /// other f64 functions.
    #[test]
    fn elementary_tangents_match_known_derivatives() {
        for &x in &[0.3, 1.7, 2.9, 0.01] {
            let cases: [(&str, (f64, f64), f64); 10] = [
                ("exp", d(|x| x.exp(), x), libm::exp(x)),
                ("ln", d(|x| x.ln(), x), 1.0 / x),
                ("ln_1p", d(|x| x.ln_1p(), x), 1.0 / (1.0 + x)),
                ("expm1", d(|x| x.expm1(), x), libm::exp(x)),
                (
                    "tanh",
                    d(|x| x.tanh(), -x),
                    4.0 / (libm::exp(x) + libm::exp(-x)).powi(2),
                ),
                ("sin", d(|x| x.sin(), x), libm::cos(x)),
                ("cos", d(|x| x.cos(), x), -libm::sin(x)),
                ("tan", d(|x| x.tan(), x), 1.0 / libm::cos(x).powi(2)),
                ("sqrt", d(|x| x.sqrt(), x), 0.5 / libm::sqrt(x)),
                ("abs", d(|x| x.abs(), -x), -1.0),
            ];
            for (name, (_, tangent), exact) in cases {
                assert!(
                    close(tangent, exact, 1e-14),
                    "{name}'({x}) = {tangent}, expected {exact}"
                );
            }
        }
    }

    #[test]
    fn arithmetic_follows_the_product_and_quotient_rules() {
        let (a, b) = (D::new(1.5, 2.0), D::new(-0.7, 0.25));
        assert_eq!(a + b, D::new(0.8, 2.25));
        assert_eq!(a - b, D::new(2.2, 1.75));
        assert_eq!(-a, D::new(-1.5, -2.0));
        let p = a * b;
        assert_eq!(p.value, 1.5 * -0.7);
        assert!(close(p.tangent, 1.5 * 0.25 + 2.0 * -0.7, 1e-15));
        let q = a / b;
        assert_eq!(q.value, 1.5 / -0.7);
        assert!(close(q.tangent, (2.0 * -0.7 - 1.5 * 0.25) / 0.49, 1e-14));
        let mut c = a;
        c += b;
        c -= b;
        c *= b;
        c /= b;
        assert!(close(c.value, a.value, 1e-15) && close(c.tangent, a.tangent, 1e-14));
    }

    /// Branches: the chosen argument's tangent, `self`'s at ties and on a clamp bound;
    /// NaN-ignoring max and min as `f64::max`; sign(0) = 0.
    #[test]
    fn piecewise_functions_take_the_chosen_branch() {
        let (a, b) = (D::new(1.0, 3.0), D::new(2.0, 5.0));
        assert_eq!(a.max(b), b);
        assert_eq!(a.min(b), a);
        assert_eq!(b.max(a), b);
        let tie = D::new(1.0, 7.0);
        assert_eq!(a.max(tie).tangent, 3.0);
        assert_eq!(tie.min(a).tangent, 7.0);
        let nan = D::new(f64::NAN, 1.0);
        assert_eq!(nan.max(a), a);
        assert_eq!(a.max(nan), a);
        assert_eq!(nan.min(b), b);
        assert!(!nan.max(nan).is_finite());
        let (lo, hi) = (D::new(-1.0, 0.5), D::new(1.0, -0.5));
        assert_eq!(D::new(-2.0, 9.0).clamp_to(lo, hi), lo);
        assert_eq!(D::new(2.0, 9.0).clamp_to(lo, hi), hi);
        assert_eq!(D::new(0.5, 9.0).clamp_to(lo, hi).tangent, 9.0);
        assert_eq!(D::new(1.0, 9.0).clamp_to(lo, hi).tangent, 9.0);
        assert!(!nan.clamp_to(lo, hi).is_finite());
        assert_eq!(D::new(0.0, 4.0).abs(), D::new(0.0, 0.0));
        assert_eq!(D::new(-2.0, 4.0).abs(), D::new(2.0, -4.0));
        assert!(!D::new(f64::NAN, 1.0).abs().tangent.is_finite());
        assert!(!D::new(0.0, f64::INFINITY).abs().is_finite());
    }

    /// Constants stay constants at the points where sqrt and atan2 have no
    /// derivative; a tangent there gives a non-finite derivative, not a wrong finite one.
    #[test]
    fn singular_points_keep_constants_constant() {
        assert_eq!(D::constant(0.0).sqrt(), D::constant(0.0));
        assert!(!D::variable(0.0).sqrt().tangent.is_finite());
        assert_eq!(D::constant(0.0).atan2(D::constant(0.0)), D::constant(0.0));
        assert!(!D::variable(0.0).atan2(D::constant(0.0)).is_finite());
        let h = HyperDual::<f64>::constant(D::constant(0.0));
        assert_eq!(h.sqrt(), h);
    }

    /// The atan2 partials: ∂/∂y = x/(x² + y²), ∂/∂x = −y/(x² + y²), in all four
    /// quadrants.
    #[test]
    fn atan2_partials() {
        for &(y, x) in &[(0.3, 1.2), (-0.8, 0.4), (0.5, -2.0), (-1.5, -0.1)] {
            let r2 = x * x + y * y;
            let dy = D::variable(y).atan2(D::constant(x));
            let dx = D::constant(y).atan2(D::variable(x));
            assert_eq!(dy.value, libm::atan2(y, x));
            assert!(close(dy.tangent, x / r2, 1e-15));
            assert!(close(dx.tangent, -y / r2, 1e-15));
        }
    }

    /// Nested duals give second derivatives; a triple nesting a third.
    #[test]
    fn nested_duals_give_higher_derivatives() {
        for &x in &[0.2, 0.9, 1.4, -0.6] {
            assert!(close(d2(|x| x.sin(), x), -libm::sin(x), 1e-14));
            let f = |x: HyperDual<f64>| x.exp() * x * x;
            let exact = libm::exp(x) * (x * x + 4.0 * x + 2.0);
            assert!(close(d2(f, x), exact, 1e-14));
            let t = libm::tan(x);
            assert!(close(d2(|x| x.tan(), x), 2.0 * t * (1.0 + t * t), 1e-14));
            let th = libm::tanh(x);
            assert!(close(
                d2(|x| x.tanh(), x),
                -2.0 * th * (1.0 - th * th),
                1e-14
            ));
            let third = Dual::new(
                HyperDual::hyper(x, 1.0, 1.0, 0.0),
                Dual::constant(Dual::constant(1.0)),
            )
            .sin();
            assert!(close(third.tangent.tangent.tangent, -libm::cos(x), 1e-14));
        }
    }

    #[test]
    fn constants_and_conversions() {
        assert_eq!(D::from_f64(2.5), D::new(2.5, 0.0));
        assert_eq!(D::new(2.5, 9.0).to_f64(), 2.5);
        assert_eq!(D::from_usize(3), D::constant(3.0));
        assert_eq!(<D as Real>::PI, D::constant(core::f64::consts::PI));
        assert_eq!(<D as Real>::EPSILON, D::constant(f64::EPSILON));
        assert!(D::as_f32_slice(&[D::ZERO]).is_none());
        assert!(!D::new(1.0, f64::NAN).is_finite());
        assert!(!D::new(f64::INFINITY, 0.0).is_finite());
        assert!(D::new(1.0, 2.0).is_finite());
        assert!(D::new(1.0, 0.0) < D::new(2.0, -5.0));
        assert_eq!(
            D::new(1.0, 0.0).partial_cmp(&D::new(1.0, 9.0)),
            Some(Ordering::Equal)
        );
    }
}

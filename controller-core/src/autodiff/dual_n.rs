//! The vector-mode dual number [`DualN`]: one value, `K` tangents.

use core::cmp::Ordering;
use core::ops::{Add, AddAssign, Div, DivAssign, Mul, MulAssign, Neg, Sub, SubAssign};

use crate::scalar::Real;

/// A dual number with `K` independent tangents, `value + Σ_k tangent[k]·ε_k` with
/// ε_k ε_l = 0 for every k, l: forward-mode automatic differentiation along `K`
/// directions in one evaluation.
///
/// Seeding input `i`'s lane `k` (tangent e_k) makes every output's lane `k` its partial
/// derivative with respect to input `i`; one evaluation over `DualN<S, K>` thus gives
/// `K` columns of a Jacobian, where [`Dual`](super::Dual) gives one. The value (and
/// every elementary function of it: `sin`, `exp`, …) is computed once for all lanes.
///
/// **Each lane is a [`Dual`](super::Dual).** Every operation applies, lane by lane,
/// exactly the rule of [`Dual`](super::Dual) (the same `S` operations in the same
/// order, including the per-tangent special cases of `sqrt`, `atan2` and `abs`), so
/// lane `k` of an evaluation has the bits of the tangent of the same evaluation over
/// `Dual<S>` seeded with lane `k`'s seeds, and the value has the bits of the
/// evaluation over `S`. `PartialOrd` orders by the value only; `max`, `min` and
/// `clamp_to` choose a whole argument, as [`Dual`](super::Dual) chooses one.
///
/// **Constants are not differentiated.** A `DualN` knows whether its tangents may be
/// non-zero ([`DualN::is_live`]): an operation whose arguments are all constants gives
/// a constant (tangents +0) without computing the lanes, which is where most of a model
/// pass seeded on a few inputs is spent (the bicycles' interaction and tracking terms in
/// a pass seeded on u). This is the one departure from [`Dual`](super::Dual), which
/// computes `a·0 + 0·b`: it gives the same tangents wherever they are finite, except
/// possibly the sign of a zero, and a constant with a NaN or infinite value keeps
/// tangent 0 instead of NaN (a function of constants only is a constant; a NaN still
/// reaches every tangent that depends on a seeded input through it).
///
/// Nested as `DualN<Dual<S>, K>`, it carries one inner infinitesimal ε (the value's and
/// each lane's [`Dual`](super::Dual) tangent) and `K` outer ones: lane `k`'s ε part is
/// the mixed second derivative along ε and e_k, that of [`HyperDual`](super::HyperDual)
/// with ε₂ seeded on lane `k`'s input.
///
/// ```
/// use controller_core::autodiff::DualN;
/// use controller_core::Real;
///
/// // f(x, y) = x·sin y: both partial derivatives in one evaluation.
/// let x = DualN::<f64, 2>::variable(0.5, 0);
/// let y = DualN::<f64, 2>::variable(1.2, 1);
/// let f = x * y.sin();
/// assert_eq!(f.value, 0.5 * 1.2_f64.sin());
/// assert_eq!(f.tangent, [1.2_f64.sin(), 0.5 * 1.2_f64.cos()]);
/// ```
#[derive(Clone, Copy, Debug)]
pub struct DualN<S, const K: usize> {
    /// The value.
    pub value: S,
    /// The tangents, one per direction (lane).
    pub tangent: [S; K],
    /// `false` when every tangent is known to be exactly +0 (a constant: see
    /// [`DualN::is_live`]).
    live: bool,
}

impl<S: PartialEq, const K: usize> PartialEq for DualN<S, K> {
    /// Value and tangents equal (as [`Dual`](super::Dual)'s, which compares both;
    /// whether the number is [live](DualN::is_live) does not count).
    fn eq(&self, other: &Self) -> bool {
        self.value == other.value && self.tangent == other.tangent
    }
}

impl<S: Real, const K: usize> Default for DualN<S, K> {
    fn default() -> Self {
        Self::ZERO
    }
}

impl<S: Real, const K: usize> DualN<S, K> {
    /// `value + Σ_k tangent[k]·ε_k` (live: its tangents are differentiated).
    #[inline]
    pub const fn new(value: S, tangent: [S; K]) -> Self {
        Self {
            value,
            tangent,
            live: true,
        }
    }

    /// A constant: every tangent 0.
    #[inline]
    pub const fn constant(value: S) -> Self {
        Self {
            value,
            tangent: [S::ZERO; K],
            live: false,
        }
    }

    /// The variable of lane `lane`: tangent e_lane (a constant when `lane ≥ K`).
    #[inline]
    pub fn variable(value: S, lane: usize) -> Self {
        let mut x = Self::constant(value);
        x.set_lane(lane, S::ONE);
        x
    }

    /// `false` when every tangent is exactly +0 and the number is treated as a constant
    /// (see [`DualN`]); `true` for [`DualN::new`] and after [`DualN::set_lane`].
    #[inline]
    pub const fn is_live(&self) -> bool {
        self.live
    }

    /// Sets lane `lane`'s tangent (nothing when `lane ≥ K`); the number is live
    /// afterwards unless every tangent is +0 (then it is a constant again).
    #[inline]
    pub fn set_lane(&mut self, lane: usize, tangent: S) {
        if let Some(t) = self.tangent.get_mut(lane) {
            *t = tangent;
        }
        self.live = self
            .tangent
            .iter()
            .any(|&t| t != S::ZERO || t.partial_cmp(&t).is_none());
        if !self.live {
            self.tangent = [S::ZERO; K];
        }
    }

    /// Each lane `t ↦ f(t)`, with the value `value`; a constant stays one.
    #[inline(always)]
    fn map(value: S, x: &Self, f: impl Fn(S) -> S) -> Self {
        let mut out = Self::constant(value);
        if x.live {
            out.live = true;
            for (o, &t) in out.tangent.iter_mut().zip(&x.tangent) {
                *o = f(t);
            }
        }
        out
    }

    /// Each lane `(a, b) ↦ f(a, b)` over the lanes of `x` and `y`, with the value
    /// `value`; constants give a constant.
    #[inline(always)]
    fn zip_map(value: S, x: &Self, y: &Self, f: impl Fn(S, S) -> S) -> Self {
        let mut out = Self::constant(value);
        if x.live || y.live {
            out.live = true;
            for ((o, &a), &b) in out.tangent.iter_mut().zip(&x.tangent).zip(&y.tangent) {
                *o = f(a, b);
            }
        }
        out
    }
}

impl<S: Real, const K: usize> PartialOrd for DualN<S, K> {
    /// Orders by the value only (see [`DualN`]).
    #[inline]
    fn partial_cmp(&self, other: &Self) -> Option<Ordering> {
        self.value.partial_cmp(&other.value)
    }
}

/// `true` when `x` is NaN (by the value: NaN is unordered with itself).
#[inline]
fn is_nan<S: Real>(x: S) -> bool {
    x.partial_cmp(&x).is_none()
}

impl<S: Real, const K: usize> Add for DualN<S, K> {
    type Output = Self;
    #[inline(always)]
    fn add(self, rhs: Self) -> Self {
        Self::zip_map(self.value + rhs.value, &self, &rhs, |a, b| a + b)
    }
}

impl<S: Real, const K: usize> Sub for DualN<S, K> {
    type Output = Self;
    #[inline(always)]
    fn sub(self, rhs: Self) -> Self {
        Self::zip_map(self.value - rhs.value, &self, &rhs, |a, b| a - b)
    }
}

impl<S: Real, const K: usize> Mul for DualN<S, K> {
    type Output = Self;
    // The product rule adds: not a typo for `*`.
    #[allow(clippy::suspicious_arithmetic_impl)]
    #[inline(always)]
    fn mul(self, rhs: Self) -> Self {
        let (a, b) = (self.value, rhs.value);
        // Dual's a ḃ + ȧ b, lane by lane.
        Self::zip_map(a * b, &self, &rhs, |da, db| a * db + da * b)
    }
}

impl<S: Real, const K: usize> Div for DualN<S, K> {
    type Output = Self;
    // The quotient rule subtracts and multiplies.
    #[allow(clippy::suspicious_arithmetic_impl)]
    #[inline(always)]
    fn div(self, rhs: Self) -> Self {
        let b = rhs.value;
        let q = self.value / b;
        Self::zip_map(q, &self, &rhs, |da, db| (da - q * db) / b)
    }
}

impl<S: Real, const K: usize> Neg for DualN<S, K> {
    type Output = Self;
    #[inline(always)]
    fn neg(self) -> Self {
        Self::map(-self.value, &self, |t| -t)
    }
}

impl<S: Real, const K: usize> AddAssign for DualN<S, K> {
    #[inline]
    fn add_assign(&mut self, rhs: Self) {
        *self = *self + rhs;
    }
}

impl<S: Real, const K: usize> SubAssign for DualN<S, K> {
    #[inline]
    fn sub_assign(&mut self, rhs: Self) {
        *self = *self - rhs;
    }
}

impl<S: Real, const K: usize> MulAssign for DualN<S, K> {
    #[inline]
    fn mul_assign(&mut self, rhs: Self) {
        *self = *self * rhs;
    }
}

impl<S: Real, const K: usize> DivAssign for DualN<S, K> {
    #[inline]
    fn div_assign(&mut self, rhs: Self) {
        *self = *self / rhs;
    }
}

impl<S: Real, const K: usize> Real for DualN<S, K> {
    const ZERO: Self = Self::constant(S::ZERO);
    const ONE: Self = Self::constant(S::ONE);
    const TWO: Self = Self::constant(S::TWO);
    const HALF: Self = Self::constant(S::HALF);
    const PI: Self = Self::constant(S::PI);
    const EPSILON: Self = Self::constant(S::EPSILON);

    /// A constant (every tangent 0).
    #[inline]
    fn from_f64(x: f64) -> Self {
        Self::constant(S::from_f64(x))
    }

    /// The value (the tangents are dropped).
    #[inline]
    fn to_f64(self) -> f64 {
        self.value.to_f64()
    }

    #[inline]
    fn exp(self) -> Self {
        let e = self.value.exp();
        Self::map(e, &self, |t| e * t)
    }

    #[inline]
    fn ln(self) -> Self {
        let a = self.value;
        Self::map(a.ln(), &self, |t| t / a)
    }

    #[inline]
    fn ln_1p(self) -> Self {
        let d = S::ONE + self.value;
        Self::map(self.value.ln_1p(), &self, |t| t / d)
    }

    #[inline]
    fn expm1(self) -> Self {
        if !self.live {
            return Self::constant(self.value.expm1());
        }
        let e = self.value.exp();
        Self::map(self.value.expm1(), &self, |t| e * t)
    }

    #[inline]
    fn tanh(self) -> Self {
        if !self.live {
            return Self::constant(self.value.tanh());
        }
        // Dual's sech²a = 4e/(1 + e)², e = e^{−2|a|}.
        let ax = self.value.abs();
        let e = (-(ax + ax)).exp();
        let one_e = S::ONE + e;
        let sech2 = (e + e + e + e) / (one_e * one_e);
        Self::map(self.value.tanh(), &self, |t| sech2 * t)
    }

    #[inline]
    fn sin(self) -> Self {
        if !self.live {
            return Self::constant(self.value.sin());
        }
        let c = self.value.cos();
        Self::map(self.value.sin(), &self, |t| c * t)
    }

    #[inline]
    fn cos(self) -> Self {
        if !self.live {
            return Self::constant(self.value.cos());
        }
        let s = -self.value.sin();
        Self::map(self.value.cos(), &self, |t| s * t)
    }

    #[inline]
    fn tan(self) -> Self {
        let t = self.value.tan();
        let d = S::ONE + t * t;
        Self::map(t, &self, |dt| d * dt)
    }

    #[inline]
    fn atan2(self, x: Self) -> Self {
        // Dual's rule lane by lane: 0 where both tangents are 0.
        let (y, xv) = (self.value, x.value);
        Self::zip_map(y.atan2(xv), &self, &x, |dy, dx| {
            if dy == S::ZERO && dx == S::ZERO {
                S::ZERO
            } else {
                (xv * dy - y * dx) / (xv * xv + y * y)
            }
        })
    }

    #[inline]
    fn sqrt(self) -> Self {
        let s = self.value.sqrt();
        Self::map(
            s,
            &self,
            |t| {
                if t == S::ZERO {
                    S::ZERO
                } else {
                    t / (s + s)
                }
            },
        )
    }

    #[inline]
    fn abs(self) -> Self {
        let a = self.value;
        let order = a.partial_cmp(&S::ZERO);
        Self::map(a.abs(), &self, |t| match order {
            Some(Ordering::Greater) => t,
            Some(Ordering::Less) => -t,
            Some(Ordering::Equal) => t * S::ZERO,
            None => t * a,
        })
    }

    /// The value and every tangent finite.
    #[inline]
    fn is_finite(self) -> bool {
        self.value.is_finite() && self.tangent.iter().all(|t| t.is_finite())
    }

    /// The value is `S::max` of the values (NaN-ignoring); the tangents are the chosen
    /// argument's (`self`'s at a tie).
    #[inline]
    fn max(self, other: Self) -> Self {
        let take_other = match self.value.partial_cmp(&other.value) {
            Some(Ordering::Less) => true,
            Some(_) => false,
            None => is_nan(self.value),
        };
        let chosen = if take_other { other } else { self };
        Self {
            value: self.value.max(other.value),
            ..chosen
        }
    }

    /// The value is `S::min` of the values (NaN-ignoring); the tangents are the chosen
    /// argument's (`self`'s at a tie).
    #[inline]
    fn min(self, other: Self) -> Self {
        let take_other = match self.value.partial_cmp(&other.value) {
            Some(Ordering::Greater) => true,
            Some(_) => false,
            None => is_nan(self.value),
        };
        let chosen = if take_other { other } else { self };
        Self {
            value: self.value.min(other.value),
            ..chosen
        }
    }

    /// [`Dual`](super::Dual)'s rule: the chosen argument whole.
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
    use super::super::dual::Dual;
    use super::*;

    type D = Dual<f64>;
    type D3 = DualN<f64, 3>;
    /// A name, the function over `DualN` and the same function over `Dual`.
    type Case = (&'static str, fn(D3, D3) -> D3, fn(D, D) -> D);

    /// Lane k of every operation has the bits of the `Dual` with lane k's seed.
    #[test]
    fn each_lane_is_the_dual_of_its_seed() {
        let points = [
            (0.3, 1.7),
            (-0.8, 0.4),
            (2.9, -0.01),
            (0.0, 1.0),
            (1.0, 0.0),
        ];
        for &(a, b) in &points {
            // Lanes: x-seed, y-seed, both.
            let x = D3::new(a, [1.0, 0.0, 1.0]);
            let y = D3::new(b, [0.0, 1.0, 1.0]);
            let fs: [Case; 19] = [
                ("add", |x, y| x + y, |x, y| x + y),
                ("sub", |x, y| x - y, |x, y| x - y),
                ("mul", |x, y| x * y, |x, y| x * y),
                ("div", |x, y| x / y, |x, y| x / y),
                ("neg", |x, _| -x, |x, _| -x),
                ("exp", |x, y| (x * y).exp(), |x, y| (x * y).exp()),
                (
                    "ln",
                    |x, y| (x * x + y).abs().ln(),
                    |x, y| (x * x + y).abs().ln(),
                ),
                (
                    "ln_1p",
                    |x, y| (x * y).abs().ln_1p(),
                    |x, y| (x * y).abs().ln_1p(),
                ),
                ("expm1", |x, y| (x - y).expm1(), |x, y| (x - y).expm1()),
                ("tanh", |x, y| (x * y).tanh(), |x, y| (x * y).tanh()),
                ("sin", |x, y| (x + y).sin(), |x, y| (x + y).sin()),
                ("cos", |x, y| (x * y).cos(), |x, y| (x * y).cos()),
                ("tan", |x, y| (x - y).tan(), |x, y| (x - y).tan()),
                ("atan2", |x, y| y.atan2(x), |x, y| y.atan2(x)),
                (
                    "sqrt",
                    |x, y| (x * y).abs().sqrt(),
                    |x, y| (x * y).abs().sqrt(),
                ),
                ("abs", |x, y| (x - y).abs(), |x, y| (x - y).abs()),
                ("max", |x, y| x.max(y), |x, y| x.max(y)),
                ("min", |x, y| x.min(y), |x, y| x.min(y)),
                (
                    "clamp",
                    |x, y| x.clamp_to(-y.abs(), y.abs()),
                    |x, y| x.clamp_to(-y.abs(), y.abs()),
                ),
            ];
            for (name, fn_n, fn_1) in fs {
                let r = fn_n(x, y);
                for (k, (dx, dy)) in [(1.0, 0.0), (0.0, 1.0), (1.0, 1.0)].into_iter().enumerate() {
                    let s = fn_1(D::new(a, dx), D::new(b, dy));
                    assert_eq!(r.value.to_bits(), s.value.to_bits(), "{name}({a}, {b})");
                    assert_eq!(
                        r.tangent[k].to_bits(),
                        s.tangent.to_bits(),
                        "{name}({a}, {b}) lane {k}"
                    );
                }
            }
        }
    }

    /// Nested over `Dual`: lane k's ε part is the hyper-dual's ε₁ε₂ part with ε₂ on
    /// lane k's input.
    #[test]
    fn nested_lanes_are_hyper_duals() {
        type H = DualN<D, 2>;
        let (a, b) = (0.7, -1.3);
        let x = H::new(D::new(a, 1.0), [D::constant(1.0), D::constant(0.0)]);
        let y = H::new(D::constant(b), [D::constant(0.0), D::constant(1.0)]);
        let f = (x * y).sin() * x.exp();
        for (k, (cx, cy)) in [(1.0, 0.0), (0.0, 1.0)].into_iter().enumerate() {
            let xh = Dual::new(D::new(a, 1.0), D::constant(cx));
            let yh = Dual::new(D::constant(b), D::constant(cy));
            let g = (xh * yh).sin() * xh.exp();
            assert_eq!(f.value, g.value);
            assert_eq!(f.tangent[k], g.tangent, "lane {k}");
        }
    }

    #[test]
    fn constants_seeds_and_finiteness() {
        assert_eq!(D3::from_f64(2.5), D3::new(2.5, [0.0; 3]));
        assert_eq!(D3::default(), D3::ZERO);
        assert_eq!(D3::variable(1.5, 1).tangent, [0.0, 1.0, 0.0]);
        assert_eq!(D3::variable(1.5, 3), D3::constant(1.5));
        assert_eq!(D3::new(2.5, [9.0; 3]).to_f64(), 2.5);
        assert!(!D3::new(1.0, [0.0, f64::NAN, 0.0]).is_finite());
        assert!(!D3::new(f64::INFINITY, [0.0; 3]).is_finite());
        assert!(D3::new(1.0, [2.0; 3]).is_finite());
        assert!(D3::new(1.0, [5.0; 3]) < D3::new(2.0, [-5.0; 3]));
        let nan = D3::new(f64::NAN, [1.0; 3]);
        let one = D3::new(1.0, [3.0; 3]);
        assert_eq!(nan.max(one), one);
        assert_eq!(one.min(nan), one);
    }
}

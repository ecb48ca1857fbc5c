//! The activation σ(x) = log(eˣ + e⁻ˣ) and σ' = tanh for the batched passes.
//!
//! The function is controller-core's ([`controller_core::value_net::log_cosh_activation`],
//! [`controller_core::value_net::log_cosh_derivative`]); this is a faster evaluation of
//! the same mathematics for the trainer's hot loops, where it runs W·nTh times per
//! column in each of the two passes and was, with core's form, about 40 % of the epoch.
//! One exponential and one logarithm from the platform's libm (about 9 ns together,
//! against about 21 ns for core's exp + log1p + tanh from the portable `libm` crate):
//!
//! ```text
//! e = e^{−2|x|} ∈ (0, 1],   σ = |x| + ln(1 + e),   tanh x = sign(x) (1 − e)/(1 + e)
//! ```
//!
//! ln(1 + e) instead of ln_1p(e) costs at most one rounding of 1 + e, i.e. 1.1·10⁻¹⁶
//! absolute, and σ ≥ ln 2. (1 − e)/(1 + e) has absolute error ~10⁻¹⁶ but loses relative
//! accuracy as x → 0, so below |x| = 1/64 tanh comes from its Taylor series to x⁹ (the
//! next term is below 10⁻²⁰ relative there). The unit test bounds the difference from
//! core's functions. The trainer does not need bit-identity with the controller (which
//! runs in f32 anyway), only agreement to rounding.

/// Below this |x| tanh is taken from its Taylor series.
const TAYLOR_BELOW: f64 = 1.0 / 64.0;

/// (σ(x), tanh x). NaN gives NaN.
#[inline(always)]
pub fn log_cosh_and_tanh(x: f64) -> (f64, f64) {
    let y = x.abs();
    let e = (-2.0 * y).exp();
    (y + (1.0 + e).ln(), tanh_from_exp(x, y, e))
}

/// tanh x alone (where σ(x) is not needed: the last layer's σ enters only φ itself,
/// never ∇φ, so the gradient pass without φ and the second-order pass skip its
/// logarithm).
#[inline(always)]
pub fn tanh(x: f64) -> f64 {
    let y = x.abs();
    tanh_from_exp(x, y, (-2.0 * y).exp())
}

/// tanh x from y = |x| and e = e^{−2y}.
#[inline(always)]
fn tanh_from_exp(x: f64, y: f64, e: f64) -> f64 {
    let t = if y < TAYLOR_BELOW {
        let y2 = y * y;
        // tanh y = y − y³/3 + 2y⁵/15 − 17y⁷/315 + 62y⁹/2835 − …
        y * (1.0
            + y2 * (-1.0 / 3.0 + y2 * (2.0 / 15.0 + y2 * (-17.0 / 315.0 + y2 * (62.0 / 2835.0)))))
    } else {
        (1.0 - e) / (1.0 + e)
    };
    if x < 0.0 {
        -t
    } else {
        t
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use controller_core::value_net::{log_cosh_activation, log_cosh_derivative};

    #[test]
    fn agrees_with_core_to_rounding() {
        let mut worst_sigma: f64 = 0.0;
        let mut worst_tanh_abs: f64 = 0.0;
        let mut worst_tanh_rel: f64 = 0.0;
        let mut x = -40.0;
        while x <= 40.0 {
            for xx in [x, x * 1e-3, x * 1e-9] {
                let (s, t) = log_cosh_and_tanh(xx);
                let (cs, ct) = (log_cosh_activation(xx), log_cosh_derivative(xx));
                worst_sigma = worst_sigma.max((s - cs).abs() / cs);
                worst_tanh_abs = worst_tanh_abs.max((t - ct).abs());
                assert_eq!(t.to_bits(), tanh(xx).to_bits());
                if ct != 0.0 {
                    worst_tanh_rel = worst_tanh_rel.max((t - ct).abs() / ct.abs());
                }
            }
            x += 0.00137;
        }
        println!(
            "σ rel {worst_sigma:.1e}, tanh abs {worst_tanh_abs:.1e}, rel {worst_tanh_rel:.1e}"
        );
        assert!(worst_sigma <= 4e-16);
        assert!(worst_tanh_abs <= 4e-16);
        assert!(worst_tanh_rel <= 2e-14);
        assert!(log_cosh_and_tanh(f64::NAN).0.is_nan() && log_cosh_and_tanh(f64::NAN).1.is_nan());
        assert_eq!(log_cosh_and_tanh(0.0), (std::f64::consts::LN_2, 0.0));
        assert_eq!(log_cosh_and_tanh(1e300).1, 1.0);
        assert_eq!(log_cosh_and_tanh(-1e300), (1e300, -1.0));
    }
}

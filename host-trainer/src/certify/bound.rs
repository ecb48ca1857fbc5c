//! The binomial (Clopper–Pearson) upper confidence bound behind a certificate.
//!
//! If each of N i.i.d. initial states fails (closed-loop cost above R × the optimum, or
//! an optimum that did not converge) with unknown probability p, and k of them failed,
//! then with confidence 1 − β
//!
//! ```text
//! p ≤ ε(N, k, β),   the p with P(Binomial(N, p) ≤ k) = β   (ε = 1 when k = N),
//! ```
//!
//! the one-sided Clopper–Pearson bound, equal to the (1 − β)-quantile of
//! Beta(k + 1, N − k). It is exact (never below the nominal confidence), not an
//! approximation. Two cases have closed forms, used by the tests: k = 0 gives
//! ε = 1 − β^{1/N} (so N = ln β / ln(1 − ε) states certify ε with no failure), and
//! k = N − 1 gives ε = (1 − β)^{1/N}.
//!
//! The binomial CDF is summed in log space (its terms underflow f64 for N in the
//! thousands) and ε is found by bisection on p, on which the CDF is strictly decreasing.

/// What is wrong with the arguments of [`clopper_pearson_upper`].
#[derive(Clone, Copy, Debug, PartialEq, thiserror::Error)]
pub enum BoundError {
    /// N = 0: nothing was observed.
    #[error("the bound needs at least one state (N = 0)")]
    NoStates,
    /// More failures than states.
    #[error("{k} failures among {n} states")]
    TooManyFailures {
        /// Failures.
        k: u64,
        /// States.
        n: u64,
    },
    /// β outside (0, 1).
    #[error("β = {0} is not in (0, 1)")]
    Beta(f64),
}

/// ln P(Binomial(n, p) ≤ k) for 0 < p < 1 and k < n.
fn ln_binomial_cdf(k: u64, n: u64, p: f64) -> f64 {
    // ln t_0 = n ln(1 − p); t_{i+1} / t_i = (n − i)/(i + 1) · p/(1 − p).
    let odds = p.ln() - (-p).ln_1p();
    let mut ln_term = n as f64 * (-p).ln_1p();
    // Running log-sum-exp: Σ exp(ln t_i) = exp(top) · sum.
    let (mut top, mut sum) = (ln_term, 1.0f64);
    for i in 0..k {
        ln_term += ((n - i) as f64).ln() - ((i + 1) as f64).ln() + odds;
        if ln_term > top {
            sum = sum * (top - ln_term).exp() + 1.0;
            top = ln_term;
        } else {
            sum += (ln_term - top).exp();
        }
    }
    top + sum.ln()
}

/// ε(N = `n`, k, β): with confidence 1 − β, the failure probability is at most ε (see
/// the module documentation). Accurate to a few units in the last place of f64.
pub fn clopper_pearson_upper(n: u64, k: u64, beta: f64) -> Result<f64, BoundError> {
    if n == 0 {
        return Err(BoundError::NoStates);
    }
    if k > n {
        return Err(BoundError::TooManyFailures { k, n });
    }
    if !(beta > 0.0 && beta < 1.0) {
        return Err(BoundError::Beta(beta));
    }
    if k == n {
        return Ok(1.0);
    }
    let target = beta.ln();
    let (mut lo, mut hi) = (0.0f64, 1.0f64);
    // Each halving gains a bit; below 2⁻¹⁰²² the midpoint stops moving, so this ends.
    loop {
        let mid = 0.5 * (lo + hi);
        if mid <= lo || mid >= hi {
            return Ok(hi);
        }
        if ln_binomial_cdf(k, n, mid) > target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
}

/// The number of states that certify `epsilon` at confidence 1 − β when none fails:
/// the smallest N with (1 − ε)^N ≤ β, i.e. ⌈ln β / ln(1 − ε)⌉ (1,375 for ε = 1 %,
/// β = 10⁻⁶). `None` unless 0 < ε < 1 and 0 < β < 1.
pub fn states_for_no_failure(epsilon: f64, beta: f64) -> Option<u64> {
    if !(epsilon > 0.0 && epsilon < 1.0 && beta > 0.0 && beta < 1.0) {
        return None;
    }
    let n = (beta.ln() / (-epsilon).ln_1p()).ceil();
    // A float's rounding may leave N one short of the inequality; check it exactly.
    let mut n = n.max(1.0) as u64;
    while (n as f64) * (-epsilon).ln_1p() > beta.ln() {
        n += 1;
    }
    Some(n)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, rel: f64) -> bool {
        (a - b).abs() <= rel * b.abs()
    }

    /// Independent values: `scripts/clopper-pearson-values.py` (mpmath 1.3.0, 50-digit
    /// bisection on the regularized incomplete beta function I_p(k + 1, N − k) = 1 − β,
    /// i.e. scipy.stats.beta.ppf(1 − β, k + 1, N − k)), printed to 17 digits and
    /// copied here as printed; computed 2026-12-24.
    #[allow(clippy::excessive_precision)]
    const MPMATH: [(u64, u64, f64, f64); 9] = [
        (1375, 0, 1e-6, 0.009_997_335_103_181_152_4),
        (1375, 1, 1e-6, 0.012_068_043_600_232_442),
        (1375, 14, 1e-6, 0.029_542_265_375_662_705),
        (200, 0, 1e-3, 0.033_949_121_010_186_626),
        (200, 3, 1e-3, 0.063_689_859_173_983_406),
        (100, 10, 0.05, 0.163_717_623_275_814_79),
        (20, 5, 0.1, 0.414_890_388_323_330_05),
        (10, 9, 0.5, 0.933_032_991_536_807_42),
        (5000, 250, 1e-9, 0.070_816_112_253_932_8),
    ];

    #[test]
    fn matches_the_mpmath_values() {
        for (n, k, beta, expected) in MPMATH {
            let eps = clopper_pearson_upper(n, k, beta).unwrap();
            assert!(
                close(eps, expected, 1e-12),
                "N {n} k {k} β {beta}: {eps} vs {expected}"
            );
        }
    }

    #[test]
    fn no_failure_is_one_minus_beta_to_the_one_over_n() {
        for n in [1u64, 2, 7, 200, 1375, 100_000] {
            for beta in [0.5, 0.05, 1e-3, 1e-6, 1e-12] {
                let eps = clopper_pearson_upper(n, 0, beta).unwrap();
                let closed = 1.0 - beta.powf(1.0 / n as f64);
                assert!(
                    close(eps, closed, 1e-10),
                    "N {n} β {beta}: {eps} vs {closed}"
                );
            }
        }
        // The issue's figure: 1,375 states, none above R, β = 1e-6 → ε = 1 %.
        let eps = clopper_pearson_upper(1375, 0, 1e-6).unwrap();
        assert!((eps - 0.01).abs() < 3e-6, "{eps}");
    }

    #[test]
    fn one_success_is_one_minus_beta_to_the_one_over_n_the_other_way() {
        for n in [2u64, 10, 333] {
            for beta in [0.5, 1e-3] {
                let eps = clopper_pearson_upper(n, n - 1, beta).unwrap();
                let closed = (1.0 - beta).powf(1.0 / n as f64);
                assert!(
                    close(eps, closed, 1e-12),
                    "N {n} β {beta}: {eps} vs {closed}"
                );
            }
        }
    }

    #[test]
    fn all_failed_bounds_nothing_and_more_failures_loosen_the_bound() {
        assert_eq!(clopper_pearson_upper(8, 8, 0.1).unwrap(), 1.0);
        let mut last = 0.0;
        for k in 0..50 {
            let eps = clopper_pearson_upper(50, k, 1e-3).unwrap();
            assert!(eps > last && eps <= 1.0, "k {k}: {eps}");
            last = eps;
        }
    }

    #[test]
    fn bad_arguments_are_errors() {
        assert_eq!(clopper_pearson_upper(0, 0, 0.1), Err(BoundError::NoStates));
        assert_eq!(
            clopper_pearson_upper(3, 4, 0.1),
            Err(BoundError::TooManyFailures { k: 4, n: 3 })
        );
        for beta in [0.0, 1.0, -1.0, f64::NAN, f64::INFINITY] {
            assert!(clopper_pearson_upper(3, 0, beta).is_err(), "β {beta}");
        }
    }

    #[test]
    fn states_for_no_failure_inverts_the_bound() {
        assert_eq!(states_for_no_failure(0.01, 1e-6), Some(1375));
        for (eps, beta) in [(0.01, 1e-6), (0.05, 1e-3), (0.2, 0.5), (1e-4, 1e-9)] {
            let n = states_for_no_failure(eps, beta).unwrap();
            assert!(clopper_pearson_upper(n, 0, beta).unwrap() <= eps * (1.0 + 1e-12));
            assert!(clopper_pearson_upper(n - 1, 0, beta).unwrap() > eps);
        }
        assert_eq!(states_for_no_failure(0.0, 0.1), None);
        assert_eq!(states_for_no_failure(0.1, 1.0), None);
    }
}

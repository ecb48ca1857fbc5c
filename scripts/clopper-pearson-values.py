#!/usr/bin/env python3
"""The Clopper–Pearson upper bounds that host-trainer/src/certify/bound.rs is tested
against, computed independently with mpmath (arbitrary precision, 50 digits).

eps(N, k, beta) is the p in (0, 1) with P(Binomial(N, p) <= k) = beta, i.e. the
(1 - beta)-quantile of Beta(k + 1, N - k) (scipy.stats.beta.ppf(1 - beta, k + 1, N - k)).
Here it is the root of the regularized incomplete beta function
I_p(k + 1, N - k) = 1 - beta, found by bisection on [0, 1] in 50-digit arithmetic.

Run: python3 scripts/clopper-pearson-values.py (mpmath 1.3.0 gave the literals in the test).
"""
import mpmath

mpmath.mp.dps = 50

CASES = [
    (1375, 0, "1e-6"),
    (1375, 1, "1e-6"),
    (1375, 14, "1e-6"),
    (200, 0, "1e-3"),
    (200, 3, "1e-3"),
    (100, 10, "0.05"),
    (20, 5, "0.1"),
    (10, 9, "0.5"),
    (5000, 250, "1e-9"),
]


def upper(n, k, beta):
    beta = mpmath.mpf(beta)
    lo, hi = mpmath.mpf(0), mpmath.mpf(1)
    for _ in range(300):
        mid = (lo + hi) / 2
        # P(X <= k) = 1 - I_p(k + 1, N - k)
        cdf = 1 - mpmath.betainc(k + 1, n - k, 0, mid, regularized=True)
        if cdf > beta:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


for n, k, beta in CASES:
    print(f"({n}, {k}, {beta}, {mpmath.nstr(upper(n, k, beta), 17)}),")

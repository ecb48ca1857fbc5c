//! The solver oracles of docs/problems.md, written independently of the solver. Shared by
//! controller-core's fixed-point tests and host-trainer's Newton tests (included there
//! with `#[path]`), so both check against the same references.
#![allow(dead_code)]

use controller_core::models::{Bicycles, Quadrotor};
use controller_core::FixedPointSettings;

/// The principal branch W₀ of the Lambert W function for x ≥ 0 (Halley's iteration).
pub fn lambert_w0(x: f64) -> f64 {
    let mut w = (1.0 + x).ln();
    for _ in 0..100 {
        let e = w.exp();
        let f = w * e - x;
        let step = f / (e * (w + 1.0) - (w + 2.0) * f / (2.0 * w + 2.0));
        w -= step;
        if step.abs() < 1e-16 * (1.0 + w.abs()) {
            break;
        }
    }
    w
}

/// Costate p at z = 0 that gives b = (∂_u f)ᵀp equal to `b` (thrust direction (0, 0, 1)).
pub fn costate_for(q: &Quadrotor<f64>, b: [f64; 4]) -> [f64; 12] {
    let mut p = [0.0; 12];
    p[8] = b[0] * q.mass;
    p[9] = b[1];
    p[10] = b[2];
    p[11] = b[3];
    p
}

/// `s` solved to tol 1e-12 with room for 20 000 iterations.
pub fn tight(mut s: FixedPointSettings<f64>) -> FixedPointSettings<f64> {
    s.tol = 1e-12;
    s.max_iter = 20_000;
    s
}

/// Root of δ + c sec²δ = 0 on (lo, hi) by bisection (unique for |c| < ~0.2 in the box).
pub fn steering_root(c: f64, lo: f64, hi: f64) -> Option<f64> {
    let f = |d: f64| d + c / d.cos().powi(2);
    let (mut a, mut b) = (lo, hi);
    if f(a) * f(b) > 0.0 {
        return None;
    }
    for _ in 0..200 {
        let mid = 0.5 * (a + b);
        if f(a) * f(mid) <= 0.0 {
            b = mid;
        } else {
            a = mid;
        }
    }
    Some(0.5 * (a + b))
}

/// State and costate of bicycle 0 giving c = p_ψ v / K and p_v, at speed v.
pub fn bicycle_case(b: &Bicycles<f64>, c: f64, p_v: f64, v: f64) -> (Vec<f64>, Vec<f64>) {
    let mut z = vec![0.0; 4];
    z[3] = v;
    let mut p = vec![0.0; 4];
    p[2] = c * b.wheelbase / v;
    p[3] = p_v;
    (z, p)
}

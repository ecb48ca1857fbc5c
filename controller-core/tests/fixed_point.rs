//! The fixed-point solver against the oracles of docs/problems.md.

use controller_core::fixed_point::{
    fixed_point, fixed_point_observed, scratch_len, FixedPointSettings, StopRule, Termination,
};
use controller_core::models::{Bicycles, Quadrotor};
use controller_core::Problem;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "common/oracles.rs"]
mod oracles;
use oracles::{bicycle_case, costate_for, lambert_w0, steering_root, tight};

#[test]
fn lambert_w_is_right() {
    for x in [0.0, 1e-3, 0.5, 1.0, 10.0, 200.0] {
        let w = lambert_w0(x);
        assert!((w * w.exp() - x).abs() <= 1e-13 * x.max(1.0));
    }
}

#[test]
fn quadrotor_matches_the_lambert_w_oracle() {
    let q = Quadrotor::<f64>::default();
    let settings = tight(FixedPointSettings::quadrotor());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let z = [0.0; 12];
    let mut worst: f64 = 0.0;
    for k in 0..=60 {
        // ‖b‖ log-spaced from 0.01 to 20.
        let norm = 0.01 * (2000.0f64).powf(k as f64 / 60.0);
        let dir: Vec<f64> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let dn = dir.iter().map(|x| x * x).sum::<f64>().sqrt();
        let b = [0, 1, 2, 3].map(|i| norm * dir[i] / dn);
        let p = costate_for(&q, b);
        // The model must see the b we built.
        let got = q.control_gain(&z, &p).unwrap();
        assert!(got.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-14));

        let beta = q.beta;
        let rho = (lambert_w0(norm * norm / (2.0 * beta)) / (2.0 * beta)).sqrt();
        let oracle = b.map(|bi| -rho * bi / norm);

        let mut u = [0.0; 4];
        let mut scratch = [0.0; scratch_len(4)];
        let report = fixed_point(&q, 0.0, &z, &p, &mut u, &settings, &mut scratch).unwrap();
        assert_eq!(
            report.termination,
            Termination::Converged,
            "‖b‖ = {norm}: {report:?}"
        );
        let err = u
            .iter()
            .zip(&oracle)
            .map(|(a, o)| (a - o).abs())
            .fold(0.0, f64::max);
        worst = worst.max(err);
        assert!(err <= 1e-9, "‖b‖ = {norm}: |u − u*| = {err:e} ({report:?})");
        // α = 0.1 contracts only while ‖b‖ ≲ 6: beyond, the safeguard must have acted.
        if norm > 8.0 {
            assert!(report.halvings > 0, "‖b‖ = {norm}: no halving ({report:?})");
        }
    }
    println!("quadrotor: worst |u − u*| over ‖b‖ ∈ [0.01, 20] = {worst:.2e}");
}

#[test]
fn bicycle_interior_steering_matches_bisection() {
    let b = Bicycles::<f64>::new(1);
    let settings = tight(FixedPointSettings::bicycles());
    for &c in &[-0.2, -0.1, -0.03, 0.0, 0.01, 0.07, 0.15, 0.2] {
        for &p_v in &[-3.0, -1.0, 0.0, 0.5, 2.5] {
            let (z, p) = bicycle_case(&b, c, p_v, 1.3);
            let mut u = [0.0; 2];
            let mut scratch = [0.0; scratch_len(2)];
            let report = fixed_point(&b, 0.0, &z, &p, &mut u, &settings, &mut scratch).unwrap();
            assert_eq!(report.termination, Termination::Converged, "c = {c}");
            let delta = steering_root(c, -b.steer_max, b.steer_max).expect("interior root");
            let accel = (-p_v).clamp(-b.accel_max, b.accel_max);
            assert!(
                (u[0] - delta).abs() <= 1e-9,
                "c = {c}: δ = {} vs {delta}",
                u[0]
            );
            assert!(
                (u[1] - accel).abs() <= 1e-9,
                "p_v = {p_v}: a = {} vs {accel}",
                u[1]
            );
        }
    }
}

/// KKT conditions of max over |δ| ≤ δ_max of −c tan δ − ½δ² (derivative d(δ) = −δ − c sec²δ).
fn kkt_holds(c: f64, delta: f64, delta_max: f64, tol: f64) -> bool {
    let d = -delta - c / delta.cos().powi(2);
    if (delta - delta_max).abs() <= 1e-12 {
        d >= -tol // at the upper bound the derivative points out of the box (or is 0)
    } else if (delta + delta_max).abs() <= 1e-12 {
        d <= tol
    } else {
        delta.abs() < delta_max && d.abs() <= tol
    }
}

#[test]
fn bicycle_large_costates_reach_kkt_points_or_bounds() {
    let b = Bicycles::<f64>::new(1);
    let settings = tight(FixedPointSettings::bicycles());
    let mut saw_bound = 0;
    for &c in &[-5.0, -2.0, -0.9, -0.5, -0.3, 0.3, 0.5, 0.9, 2.0, 5.0] {
        let (z, p) = bicycle_case(&b, c, 7.0, 0.8);
        let mut u = [0.0; 2];
        let mut scratch = [0.0; scratch_len(2)];
        let report = fixed_point(&b, 0.0, &z, &p, &mut u, &settings, &mut scratch).unwrap();
        assert_eq!(
            report.termination,
            Termination::Converged,
            "c = {c}: {report:?}"
        );
        assert!(
            kkt_holds(c, u[0], b.steer_max, 1e-9),
            "c = {c}: δ = {} is no KKT point",
            u[0]
        );
        // p_v = 7 asks for a = −7: the acceleration sits on its bound.
        assert_eq!(u[1], -b.accel_max);
        if (u[0].abs() - b.steer_max).abs() < 1e-12 {
            saw_bound += 1;
        }
    }
    assert!(
        saw_bound >= 4,
        "large |c| should put the steering on its bound"
    );
}

#[test]
fn non_finite_inputs_give_the_fallback_not_a_panic() {
    let q = Quadrotor::<f64>::default();
    let settings = FixedPointSettings::quadrotor();
    let mut scratch = [0.0; scratch_len(4)];
    let mut p = [0.0; 12];
    p[8] = f64::NAN;
    let mut u = [0.3, 0.0, 0.0, 0.0];
    let r = fixed_point(&q, 0.0, &[0.0; 12], &p, &mut u, &settings, &mut scratch).unwrap();
    assert_eq!(r.termination, Termination::NonFinite);
    assert_eq!(u, [0.3, 0.0, 0.0, 0.0], "finite warm start is the fallback");
    let mut u = [f64::INFINITY, 0.0, 0.0, 0.0];
    let mut z = [0.0; 12];
    z[4] = f64::NAN;
    let r = fixed_point(&q, 0.0, &z, &[0.0; 12], &mut u, &settings, &mut scratch).unwrap();
    assert_eq!(r.termination, Termination::NonFinite);
    assert_eq!(u, [0.0; 4]);
    // A NaN warm start with finite data is repaired and the solve converges.
    let mut u = [f64::NAN; 4];
    let r = fixed_point(
        &q,
        0.0,
        &[0.0; 12],
        &[0.1; 12],
        &mut u,
        &settings,
        &mut scratch,
    )
    .unwrap();
    assert_eq!(r.termination, Termination::Converged);
    // Bicycles: an infinite costate (sec² blows up the map) still terminates.
    let b = Bicycles::<f64>::new(2);
    let mut u = [0.0; 4];
    let mut s = [0.0; scratch_len(4)];
    let p = [0.0, 0.0, 1e308, 1e308, 0.0, 0.0, -1e308, 0.0];
    let z = [0.0, 0.0, 0.0, 1e10, 1.0, 1.0, 0.0, 1e10];
    let r = fixed_point(
        &b,
        0.0,
        &z,
        &p,
        &mut u,
        &FixedPointSettings::bicycles(),
        &mut s,
    )
    .unwrap();
    assert!(u.iter().all(|x| x.is_finite()));
    assert!(u[0].abs() <= b.steer_max && u[1].abs() <= b.accel_max);
    assert!(r.iterations <= 1000);
    // Invalid settings.
    let bad = FixedPointSettings {
        step_size: -1.0,
        ..settings
    };
    let mut u = [0.0; 4];
    let r = fixed_point(&q, 0.0, &[0.0; 12], &[0.0; 12], &mut u, &bad, &mut scratch).unwrap();
    assert_eq!(r.termination, Termination::NonFinite);
}

#[test]
fn iteration_limit_is_reported_and_bounds_the_work() {
    let q = Quadrotor::<f64>::default();
    let settings = FixedPointSettings {
        max_iter: 3,
        tol: 1e-14,
        ..FixedPointSettings::quadrotor()
    };
    let p = costate_for(&q, [2.0, 1.0, -1.0, 0.5]);
    let mut u = [0.0; 4];
    let mut scratch = [0.0; scratch_len(4)];
    let r = fixed_point(&q, 0.0, &[0.0; 12], &p, &mut u, &settings, &mut scratch).unwrap();
    assert_eq!(r.termination, Termination::IterationLimit);
    assert_eq!(r.iterations, 3);
    assert!(r.residual > settings.tol);
}

#[test]
fn exact_iteration_count_and_observer_records() {
    let q = Quadrotor::<f64>::default();
    let settings = FixedPointSettings::quadrotor();
    // Large ‖b‖: α = 0.1 overshoots, so the safeguard must reject steps.
    let p = costate_for(&q, [15.0, -4.0, 3.0, 2.0]);
    let mut u = [0.0; 4];
    let mut scratch = [0.0; scratch_len(4)];
    let mut seen = Vec::new();
    let r = fixed_point_observed(
        &q,
        0.0,
        &[0.0; 12],
        &p,
        &mut u,
        &settings,
        StopRule::Exactly(40),
        &mut scratch,
        &mut |it| seen.push((it.index, it.control.to_vec(), it.step_size, it.accepted)),
    )
    .unwrap();
    assert_eq!(r.iterations, 40);
    assert_eq!(seen.len(), 40);
    assert!(seen.iter().any(|s| !s.3), "expected a rejected step");
    // Replaying the records reproduces the final control exactly.
    let mut v = [0.0; 4];
    let mut g = [0.0; 4];
    for (j, (index, before, alpha, accepted)) in seen.iter().enumerate() {
        assert_eq!(*index as usize, j);
        assert_eq!(&v[..], &before[..]);
        if *accepted {
            q.hamiltonian_grad_u(0.0, &[0.0; 12], &p, &v, &mut g)
                .unwrap();
            for k in 0..4 {
                v[k] += alpha * g[k];
            }
        }
    }
    assert_eq!(v, u);
    // The halved step sizes never grow and stay powers of two below α.
    assert!(seen.windows(2).all(|w| w[1].2 <= w[0].2));
    assert_eq!(
        r.step_size,
        seen.last().unwrap().2 * if seen.last().unwrap().3 { 1.0 } else { 0.5 }
    );
}

#[test]
fn f32_solve_agrees_with_f64() {
    let q = Quadrotor::<f64>::default();
    let q32: Quadrotor<f32> = q.cast();
    let p = costate_for(&q, [1.5, -0.3, 0.2, 0.4]);
    let mut u = [0.0; 4];
    let mut scratch = [0.0; scratch_len(4)];
    fixed_point(
        &q,
        0.0,
        &[0.0; 12],
        &p,
        &mut u,
        &tight(FixedPointSettings::quadrotor()),
        &mut scratch,
    )
    .unwrap();
    let p32 = p.map(|x| x as f32);
    let mut u32_ = [0.0f32; 4];
    let mut s32 = [0.0f32; scratch_len(4)];
    let s = FixedPointSettings::<f32> {
        tol: 1e-5,
        ..FixedPointSettings::quadrotor()
    };
    let r = fixed_point(&q32, 0.0, &[0.0; 12], &p32, &mut u32_, &s, &mut s32).unwrap();
    assert_eq!(r.termination, Termination::Converged);
    for k in 0..4 {
        assert!((u32_[k] as f64 - u[k]).abs() <= 1e-4 * u[k].abs().max(1e-2));
    }
}

/// Issue 11, defect 2: with α = 1e-30 the f32 squared residual underflowed, so every
/// solve reported `Converged` with u = 0; tol = 1e30 accepted anything. Both are now
/// refused by the limits, in f32 and f64, and never reported as converged.
#[test]
fn extreme_step_size_and_tolerance_never_report_convergence() {
    fn check<S: controller_core::Real>() {
        let q = Quadrotor::<S>::default();
        let mut p = [S::ZERO; 12];
        p[8] = S::from_f64(-1.0); // upward thrust wanted: ∇_u𝓗 at u = 0 is large
        let z = [S::ZERO; 12];
        let mut scratch = [S::ZERO; scratch_len(4)];
        for (alpha, tol) in [
            (1e-30, 1e-3),
            (1e-12, 1e-3),
            (0.1, 1e30),
            (0.1, 2.0),
            (1e-30, 1e30),
        ] {
            let settings = FixedPointSettings {
                step_size: S::from_f64(alpha),
                tol: S::from_f64(tol),
                ..FixedPointSettings::quadrotor()
            };
            assert!(!settings.is_valid(), "α = {alpha}, tol = {tol}");
            let mut u = [S::ZERO; 4];
            let r = fixed_point(&q, S::ZERO, &z, &p, &mut u, &settings, &mut scratch).unwrap();
            assert_ne!(
                r.termination,
                Termination::Converged,
                "α = {alpha}, tol = {tol}"
            );
            let mut u = [S::ZERO; 4];
            let r = controller_core::fixed_point::newton::newton_fixed_point(
                &q,
                S::ZERO,
                &z,
                &p,
                &mut u,
                &settings,
                &mut controller_core::fixed_point::newton::DiagonalNewton,
                &mut scratch,
            )
            .unwrap();
            assert_ne!(r.solve.termination, Termination::Converged);
        }
    }
    check::<f32>();
    check::<f64>();
}

/// The residual without cancellation: at α = 1e-30 `apply_map`'s ‖T(u) − u‖/α is 0 in
/// f32 (and in f64 from a non-zero u) while the projected gradient is large;
/// `projected_gradient_norm` gives the gradient's norm at every α, in both types.
#[test]
fn projected_gradient_norm_is_scale_aware() {
    use controller_core::fixed_point::{apply_map, projected_gradient_norm};
    fn check<S: controller_core::Real>(u0: f64) {
        let q = Quadrotor::<S>::default();
        let u = [S::from_f64(u0); 4];
        let g = [S::from_f64(3.0), S::from_f64(-4.0), S::ZERO, S::ZERO];
        for alpha in [1e-30, 1e-6, 0.1, 1.0, 1e3] {
            let a = S::from_f64(alpha);
            let honest = projected_gradient_norm(&q, &u, &g, a).to_f64();
            assert!((honest - 5.0).abs() < 1e-5, "α = {alpha}: {honest}");
        }
        let mut image = [S::ZERO; 4];
        let cheap = apply_map(&q, &u, &g, S::from_f64(1e-30), &mut image).unwrap();
        assert!(
            cheap.to_f64() < 1e-3,
            "the cheap residual is fooled: {cheap:?}"
        );
        // Bounds: at the upper bound a gradient pointing outwards counts 0.
        let b = Bicycles::<S>::new(1);
        let u = [b.steer_max, S::ZERO];
        let g = [S::from_f64(2.0), S::from_f64(-1.0)];
        let honest = projected_gradient_norm(&b, &u, &g, S::from_f64(1e-30)).to_f64();
        assert!((honest - 1.0).abs() < 1e-6, "{honest}");
    }
    check::<f32>(0.0);
    check::<f64>(1.0);
}

/// At the smallest accepted α (1e-6) a warm start of 1000 makes u + αg round to u in
/// f32 while |∇_u𝓗| ≈ 5e-3 > tol: the solve stops at once, unconverged, with the honest
/// residual, instead of reporting `Converged` on an unmoved control.
#[test]
fn a_step_lost_to_rounding_is_not_convergence() {
    let q = Quadrotor::<f32> {
        beta: 1e-6,
        ..Default::default()
    };
    let settings = FixedPointSettings {
        step_size: 1e-6,
        ..FixedPointSettings::<f32>::quadrotor()
    };
    assert!(settings.is_valid());
    let mut u = [1000.0f32, 0.0, 0.0, 0.0];
    let mut scratch = [0.0f32; scratch_len(4)];
    let r = fixed_point(
        &q,
        0.0,
        &[0.0; 12],
        &[0.0; 12],
        &mut u,
        &settings,
        &mut scratch,
    )
    .unwrap();
    assert_eq!(r.termination, Termination::IterationLimit, "{r:?}");
    assert!(r.residual > settings.tol, "{r:?}");
    assert!(r.iterations <= settings.max_iter);
}

/// Settings outside the limits, and a non-finite t, z or p, are refused before any
/// iteration: `NonFinite`, 0 iterations and the fallback control (the projected warm
/// start), in both solvers. The non-finite coordinates are ones ∇_u𝓗 does not read
/// (a position, its costate, the time), so only the input check can catch them
/// (cargo-mutants: each `||` → `&&` of that check survived in both solvers).
#[test]
fn bad_settings_and_non_finite_inputs_are_refused_before_any_iteration() {
    use controller_core::fixed_point::newton::{newton_fixed_point, DiagonalNewton};
    let q = Quadrotor::<f64>::default();
    let p0 = costate_for(&q, [2.0, 1.0, -1.0, 0.5]);
    let z0 = [0.1; 12];
    let mut scratch = [0.0; scratch_len(4)];
    let base = FixedPointSettings::quadrotor();
    let mut cases = vec![];
    for bad in [
        FixedPointSettings {
            step_size: 1e-30,
            ..base
        },
        FixedPointSettings { tol: 1e30, ..base },
        FixedPointSettings {
            step_size: f64::NAN,
            ..base
        },
        FixedPointSettings { tol: -1.0, ..base },
    ] {
        assert!(!bad.is_valid(), "{bad:?}");
        cases.push((format!("{bad:?}"), bad, 0.0, z0, p0));
    }
    let (mut z_nan, mut p_nan, mut z_inf) = (z0, p0, z0);
    z_nan[0] = f64::NAN;
    p_nan[0] = f64::NAN;
    z_inf[1] = f64::INFINITY;
    cases.push(("z[0] NaN".into(), base, 0.0, z_nan, p0));
    cases.push(("z[1] ∞".into(), base, 0.0, z_inf, p0));
    cases.push(("p[0] NaN".into(), base, 0.0, z0, p_nan));
    cases.push(("t NaN".into(), base, f64::NAN, z0, p0));
    for (label, settings, t, z, p) in cases {
        let warm = [0.5, -0.25, 0.125, 1.0];
        let mut u = warm;
        let r = fixed_point(&q, t, &z, &p, &mut u, &settings, &mut scratch).unwrap();
        assert_eq!(r.termination, Termination::NonFinite, "{label}");
        assert_eq!((r.iterations, r.halvings), (0, 0), "{label}");
        assert_eq!(
            u, warm,
            "{label}: the fallback is the (projected) warm start"
        );
        let mut u = warm;
        let r = newton_fixed_point(
            &q,
            t,
            &z,
            &p,
            &mut u,
            &settings,
            &mut DiagonalNewton,
            &mut scratch,
        )
        .unwrap();
        assert_eq!(r.solve.termination, Termination::NonFinite, "{label}");
        assert_eq!(r.solve.iterations, 0, "{label}");
        assert_eq!(u, warm, "{label}");
    }
}

/// A direction that proposes nothing (`Ok(false)`) and one that always proposes a worse
/// point (u − α g, away from the maximum): the Newton solve must then be the safeguarded
/// gradient iteration, to the bit, with every accepted step a gradient step and no
/// Newton step accepted (cargo-mutants: accepting any finite candidate, not counting
/// gradient steps, and accepting a gradient step only when r_v = r all survived).
#[test]
fn newton_without_a_useful_direction_is_the_gradient_iteration() {
    use controller_core::fixed_point::newton::{newton_fixed_point, NewtonDirection};
    use controller_core::DimensionError;
    /// `Backwards(false)` proposes nothing; `Backwards(true)` proposes u − αg.
    struct Backwards(bool);
    impl NewtonDirection<f64, Quadrotor<f64>> for Backwards {
        fn candidate(
            &mut self,
            _: &Quadrotor<f64>,
            _: f64,
            _: &[f64],
            _: &[f64],
            u: &[f64],
            g: &[f64],
            alpha: f64,
            v: &mut [f64],
        ) -> Result<bool, DimensionError> {
            for ((vj, &uj), &gj) in v.iter_mut().zip(u).zip(g) {
                *vj = uj - alpha * gj;
            }
            Ok(self.0)
        }
    }
    let q = Quadrotor::<f64>::default();
    let p = costate_for(&q, [2.0, 1.0, -1.0, 0.5]);
    let z = [0.0; 12];
    let mut scratch = [0.0; scratch_len(4)];
    // α = 1.5 so that the safeguard halves it; room to converge.
    let settings = FixedPointSettings {
        step_size: 1.5,
        max_iter: 5000,
        ..FixedPointSettings::quadrotor()
    };
    let mut ug = [0.0; 4];
    let g = fixed_point(&q, 0.0, &z, &p, &mut ug, &settings, &mut scratch).unwrap();
    assert_eq!(g.termination, Termination::Converged);
    assert!(g.halvings > 0, "α = 1.5 was never halved");

    let newton = |backwards: bool| {
        let mut u = [0.0; 4];
        let mut scratch = [0.0; scratch_len(4)];
        let d = &mut Backwards(backwards);
        let n = newton_fixed_point(&q, 0.0, &z, &p, &mut u, &settings, d, &mut scratch);
        (n.unwrap(), u)
    };
    let (n, u) = newton(false);
    assert_eq!(
        n.solve, g,
        "no candidate: the report is the gradient iteration's"
    );
    assert_eq!(u.map(f64::to_bits), ug.map(f64::to_bits));
    assert_eq!((n.newton_steps, n.gradient_steps), (0, g.iterations));

    let (n, u) = newton(true);
    assert_eq!(n.newton_steps, 0, "a worse candidate was accepted");
    assert_eq!(n.gradient_steps, g.iterations);
    assert_eq!(u.map(f64::to_bits), ug.map(f64::to_bits));
    assert_eq!(
        (n.solve.termination, n.solve.step_size, n.solve.halvings),
        (g.termination, g.step_size, g.halvings)
    );
    // Every gradient step but those right after a halving was preceded by a candidate.
    assert!(
        n.solve.iterations > g.iterations,
        "{} vs {}",
        n.solve.iterations,
        g.iterations
    );
}

/// `apply_map` returns the residual of its definition, ‖Π_U(u + α g) − u‖₂ / α: with no
/// bound active that is ‖g‖ at every α, and a bound cuts the step (cargo-mutants: `/ α`
/// → `* α` survived, because every accept decision compares residuals at one α and the
/// convergence test recomputes the residual).
#[test]
fn apply_map_returns_the_residual_of_its_definition() {
    use controller_core::fixed_point::apply_map;
    let q = Quadrotor::<f64>::default(); // U = R⁴
    let (u, g) = ([0.5, -1.0, 0.25, 2.0], [3.0, 0.0, -4.0, 0.0]);
    for alpha in [0.25, 0.1, 2.0] {
        let mut image = [0.0; 4];
        let r = apply_map(&q, &u, &g, alpha, &mut image).unwrap();
        assert!((r - 5.0).abs() < 1e-12, "α = {alpha}: r = {r}");
        for ((&y, &uj), &gj) in image.iter().zip(&u).zip(&g) {
            assert_eq!(y, uj + alpha * gj);
        }
    }
    // One bicycle: steering in [−s, s]; a step past the bound stops on it.
    let b = Bicycles::<f64>::new(1);
    let s = b.steer_max;
    let (u, g) = ([s - 0.1, 0.0], [1.0, 0.0]);
    let mut image = [0.0; 2];
    let r = apply_map(&b, &u, &g, 0.5, &mut image).unwrap();
    assert_eq!(image[0], s);
    assert!((r - 0.1 / 0.5).abs() < 1e-12, "r = {r}");
}

/// The presets pass the limits (`FixedPointSettings::check`, which `BlobHeader::validate`
/// and `is_valid` use), and hostile settings are refused with the limit that failed.
#[test]
fn settings_check_against_the_limits() {
    FixedPointSettings::<f32>::quadrotor().check().unwrap();
    FixedPointSettings::<f32>::bicycles().check().unwrap();
    let mut s = FixedPointSettings::<f64>::quadrotor();
    s.max_iter = u32::MAX;
    let e = s.check().unwrap_err();
    assert_eq!(e.limit, controller_core::limits::MAX_ITER);
    assert!(!s.is_valid());
    let mut s = FixedPointSettings::<f64>::quadrotor();
    s.step_size = 1e-30;
    assert_eq!(
        s.check().unwrap_err().limit,
        controller_core::limits::STEP_SIZE
    );
}

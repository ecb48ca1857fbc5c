//! The swarm's own Newton candidate (`Problem::newton_candidate`): the maximiser of 𝓗 in
//! closed form through Lambert's W. Checked against the definition of W, against the
//! first-order condition ∇_u𝓗 = 0 at random points, and against the gradient iteration
//! run to a tight tolerance (an independent route to the same fixed point).

use controller_core::fixed_point::{
    fixed_point, scratch_len, solve, FixedPointSettings, Method, Termination,
};
use controller_core::Problem;
use quadrotor_swarm_example::{lambert_w, train, Swarm, AGENT_CONTROL_DIM, AGENT_STATE_DIM};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[test]
fn lambert_w_solves_w_exp_w_equals_x() {
    for log_x in [
        -700.0, -30.0, -5.0, -1.0, 0.0, 0.5, 0.999, 1.0, 1.001, 3.0, 20.0, 300.0, 700.0,
    ] {
        let w: f64 = lambert_w(log_x);
        assert!(w >= 0.0, "{log_x}: {w}");
        // w e^w = x in logarithms (w + ln w = ln x) where w is not tiny, else directly.
        if w > 1e-3 {
            let r = w + w.ln() - log_x;
            assert!(r.abs() < 1e-13 * log_x.abs().max(1.0), "{log_x}: {w}, {r}");
        } else {
            let x = f64::exp(log_x);
            assert!((w * w.exp() - x).abs() <= 1e-15 * x, "{log_x}: {w}");
        }
        let w32: f32 = lambert_w(log_x as f32);
        assert!(
            ((w32 as f64) - w).abs() <= 2e-6 * w.max(1e-30) + 1e-38,
            "{log_x}: {w32} {w}"
        );
    }
    assert_eq!(lambert_w(f64::NEG_INFINITY), 0.0);
    assert!(lambert_w(f64::NAN).is_nan());
    assert_eq!(lambert_w(f64::INFINITY), f64::INFINITY);
}

/// A random (z, p) of the scale training visits (costates up to ±`p_scale`).
fn point(count: usize, p_scale: f64, rng: &mut ChaCha8Rng) -> (Vec<f64>, Vec<f64>) {
    let n = AGENT_STATE_DIM * count;
    let z = (0..n).map(|_| rng.random_range(-1.0..1.0)).collect();
    let p = (0..n)
        .map(|_| p_scale * rng.random_range(-1.0..1.0))
        .collect();
    (z, p)
}

#[test]
fn the_candidate_is_the_maximiser() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    for count in [1, 2, 6] {
        let swarm = Swarm::<f64>::with_count(count);
        let m = AGENT_CONTROL_DIM * count;
        for p_scale in [0.0, 1e-6, 0.3, 3.0, 30.0] {
            let (z, p) = point(count, p_scale, &mut rng);
            let u: Vec<f64> = (0..m).map(|_| rng.random_range(-1.0..1.0)).collect();
            let mut g = vec![0.0; m];
            swarm.hamiltonian_grad_u(0.5, &z, &p, &u, &mut g).unwrap();
            let mut v = vec![0.0; m];
            assert!(swarm.newton_candidate(0.5, &z, &p, &u, &g, &mut v).unwrap());
            // ∇_u𝓗(v) = −b − k(v) v = 0, relative to the size of b.
            let mut b = vec![0.0; m];
            swarm.prepare_hamiltonian(0.5, &z, &p, &mut b).unwrap();
            let b_norm = b.iter().map(|x| x * x).sum::<f64>().sqrt();
            swarm.hamiltonian_grad_u(0.5, &z, &p, &v, &mut g).unwrap();
            let g_norm = g.iter().map(|x| x * x).sum::<f64>().sqrt();
            assert!(
                g_norm <= 1e-12 * b_norm.max(1e-300),
                "N {count}, p {p_scale}: {g_norm} {b_norm}"
            );

            // f32: the same maximiser to f32 accuracy.
            let s32 = swarm.cast::<f32>();
            let c = |x: &[f64]| x.iter().map(|&a| a as f32).collect::<Vec<f32>>();
            let mut v32 = vec![0.0f32; m];
            assert!(s32
                .newton_candidate(0.5, &c(&z), &c(&p), &c(&u), &vec![0.0; m], &mut v32)
                .unwrap());
            for (a, b) in v32.iter().zip(&v) {
                assert!((*a as f64 - b).abs() <= 1e-5 * (1.0 + b.abs()), "{a} {b}");
            }
        }
    }
}

#[test]
fn newton_reaches_the_gradient_iterations_fixed_point_in_one_candidate() {
    let mut rng = ChaCha8Rng::seed_from_u64(9);
    let swarm = Swarm::<f64>::default();
    let m = swarm.control_dim();
    let tight = FixedPointSettings {
        tol: 1e-9,
        max_iter: 20_000,
        ..train::solver(6)
    };
    let deployed = train::solver(6);
    let mut scratch = vec![0.0; scratch_len(m)];
    for _ in 0..20 {
        let (z, p) = point(6, 2.0, &mut rng);
        let mut u_ref = vec![0.0; m];
        let r = fixed_point(&swarm, 0.0, &z, &p, &mut u_ref, &tight, &mut scratch).unwrap();
        assert_eq!(r.termination, Termination::Converged);
        let mut u = vec![0.0; m];
        let n = solve(
            Method::Newton,
            &swarm,
            0.0,
            &z,
            &p,
            &mut u,
            &deployed,
            &mut scratch,
        )
        .unwrap();
        assert_eq!(n.termination, Termination::Converged);
        assert_eq!(n.halvings, 0);
        assert!(n.iterations <= 1, "{n:?}");
        for (a, b) in u.iter().zip(&u_ref) {
            assert!((a - b).abs() < 1e-8, "{a} {b}");
        }
    }
}

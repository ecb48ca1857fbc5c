//! The swarm's hand-written derivatives: against central differences
//! (`controller_core::check`) at random points for N = 1, 2 and 6; against automatic
//! differentiation of the same primal methods (`Autodiff`) for N = 2 and 3; the cached
//! and combined paths against the plain ones; and N = 1 against controller-core's own
//! quadrotor, which it must coincide with.

use controller_core::autodiff::{scratch_len, Autodiff, GenericModel, PrimalProblem};
use controller_core::check::{check_derivatives, Point, Tolerance};
use controller_core::problem::DimensionError;
use controller_core::{Problem, Quadrotor, Real, TrainingProblem};
use quadrotor_swarm_example::riccati::RiccatiModel;
use quadrotor_swarm_example::{Swarm, AGENT_CONTROL_DIM, AGENT_STATE_DIM};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A random evaluation point: states and costates of the scale training visits
/// (positions within ±1.2: the quadrotors fly to one common target, so they stay close,
/// and the pairs' gradient stays well above the rounding of central differences of L,
/// whose value is dominated by the control term; angles within ±1, velocities within
/// ±2), controls within ±1.5.
fn point(count: usize, rng: &mut ChaCha8Rng) -> Point {
    let (n, m) = (AGENT_STATE_DIM * count, AGENT_CONTROL_DIM * count);
    let z = (0..n)
        .map(|i| {
            let s = match i % AGENT_STATE_DIM {
                0..=2 => 1.2,
                3..=5 => 1.0,
                _ => 2.0,
            };
            rng.random_range(-s..s)
        })
        .collect();
    let mut v = |len: usize, s: f64| (0..len).map(|_| rng.random_range(-s..s)).collect();
    Point {
        t: 1.3,
        z,
        u: v(m, 1.5),
        p: v(n, 3.0),
        lambda: v(n, 2.0),
        w: v(m, 1.0),
    }
}

#[test]
fn hand_written_derivatives_pass_the_finite_difference_check() {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for (count, points) in [(1, 30), (2, 20), (6, 6)] {
        let swarm = Swarm::<f64>::with_count(count);
        for _ in 0..points {
            let at = point(count, &mut rng);
            let report = check_derivatives(&swarm, &at, &Tolerance::default())
                .unwrap_or_else(|e| panic!("N = {count}: {e}"));
            assert!(report.worst().1 < 1e-6, "N = {count}: {report:?}");
        }
    }
}

#[test]
fn pairs_closer_and_farther_than_two_radii_both_count() {
    // The released code drops pairs farther apart than 2r; this model keeps them (L is
    // smooth): at distance 3 the pair's term is (α_I/(2N)) exp(−9/2).
    let swarm = Swarm::<f64>::with_count(2);
    let u = vec![0.0; 8];
    let l = |d: f64| {
        let mut z = vec![0.0; 24];
        z[12] = d;
        Problem::running_cost(&swarm, 0.0, &z, &u).unwrap() - 1.0
    };
    let expected = |d: f64| 0.1 / 4.0 * (-d * d / 2.0).exp();
    for d in [0.5, 1.9, 2.1, 3.0] {
        assert!((l(d) - expected(d)).abs() < 1e-15, "d = {d}: {}", l(d));
    }
    // And across d = 2r the cost is continuous.
    assert!((l(2.0 - 1e-9) - l(2.0 + 1e-9)).abs() < 1e-9);
}

/// The swarm's primal methods for automatic differentiation (a wrapper, so that the
/// library type keeps one set of method names).
#[derive(Clone, Copy, Debug)]
struct Primal<S>(Swarm<S>);

impl<S: Real> PrimalProblem<S> for Primal<S> {
    fn state_dim(&self) -> usize {
        Problem::state_dim(&self.0)
    }
    fn control_dim(&self) -> usize {
        Problem::control_dim(&self.0)
    }
    fn horizon(&self) -> S {
        self.0.horizon
    }
    fn steps(&self) -> usize {
        self.0.steps
    }
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        Problem::dynamics(&self.0, t, z, u, out)
    }
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        Problem::running_cost(&self.0, t, z, u)
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        Problem::terminal_cost(&self.0, z)
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        Problem::control_bounds(&self.0, j)
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        Problem::initial_mean(&self.0, out)
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        Problem::initial_std(&self.0, out)
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        Problem::target_error(&self.0, z)
    }
}

impl<S: Real> GenericModel for Primal<S> {
    type Scalar = S;
    type Over<T: Real> = Primal<T>;
    fn cast_to<T: Real>(&self) -> Primal<T> {
        Primal(self.0.cast())
    }
}

/// Every derivative of `a` and `b` at `at`, as named vectors.
fn derivatives<P: TrainingProblem<f64>>(p: &P, at: &Point) -> Vec<(&'static str, Vec<f64>)> {
    let (n, m) = (p.state_dim(), p.control_dim());
    let Point {
        t,
        z,
        u,
        p: costate,
        lambda,
        w,
    } = at;
    let t = *t;
    let mut out = Vec::new();
    let mut vn = vec![0.0; n];
    let mut vm = vec![0.0; m];
    let mut hess = vec![0.0; m * m];
    p.dynamics_vjp_z(t, z, u, lambda, &mut vn).unwrap();
    out.push(("(∂_z f)ᵀλ", vn.clone()));
    p.dynamics_vjp_u(t, z, u, lambda, &mut vm).unwrap();
    out.push(("(∂_u f)ᵀλ", vm.clone()));
    p.dynamics_jvp_u(t, z, u, w, &mut vn).unwrap();
    out.push(("(∂_u f)w", vn.clone()));
    p.running_cost_grad_z(t, z, u, &mut vn).unwrap();
    out.push(("∇_z L", vn.clone()));
    p.running_cost_grad_u(t, z, u, &mut vm).unwrap();
    out.push(("∇_u L", vm.clone()));
    p.terminal_cost_grad(z, &mut vn).unwrap();
    out.push(("∇G", vn.clone()));
    p.hamiltonian_grad_u(t, z, costate, u, &mut vm).unwrap();
    out.push(("∇_u𝓗", vm.clone()));
    p.hamiltonian_grad_u_vjp_z(t, z, costate, u, w, &mut vn)
        .unwrap();
    out.push(("(∂_z g)ᵀw", vn.clone()));
    p.hamiltonian_hess_uu(t, z, costate, u, &mut hess).unwrap();
    out.push(("∂²_uu𝓗", hess.clone()));
    p.hamiltonian_hess_uu_diag(t, z, costate, u, &mut vm)
        .unwrap();
    out.push(("diag ∂²_uu𝓗", vm.clone()));
    out
}

fn assert_close(what: &str, a: &[f64], b: &[f64], tol: f64) {
    let scale = b.iter().fold(1e-300_f64, |s, x| s.max(x.abs()));
    let err = a
        .iter()
        .zip(b)
        .fold(0.0_f64, |e, (x, y)| e.max((x - y).abs()));
    assert_eq!(a.len(), b.len(), "{what}");
    assert!(
        err <= tol * scale.max(1.0),
        "{what}: max difference {err:e} (scale {scale:e})\n  {a:?}\n  {b:?}"
    );
}

#[test]
fn hand_written_derivatives_equal_automatic_differentiation() {
    type Ad2 = Autodiff<Primal<f64>, { scratch_len(24, 8) }, 8>;
    type Ad3 = Autodiff<Primal<f64>, { scratch_len(36, 12) }, 8>;
    let mut rng = ChaCha8Rng::seed_from_u64(12);
    let ad2 = Ad2::new(Primal(Swarm::with_count(2)));
    let ad3 = Ad3::new(Primal(Swarm::with_count(3)));
    for _ in 0..10 {
        for count in [2, 3] {
            let at = point(count, &mut rng);
            let hand = derivatives(&Swarm::<f64>::with_count(count), &at);
            let auto = if count == 2 {
                derivatives(&ad2, &at)
            } else {
                derivatives(&ad3, &at)
            };
            for ((name, h), (_, a)) in hand.iter().zip(&auto) {
                assert_close(&format!("N = {count}, {name}"), h, a, 1e-12);
            }
        }
    }
}

#[test]
fn cached_and_combined_paths_equal_the_plain_ones_bit_for_bit() {
    let mut rng = ChaCha8Rng::seed_from_u64(13);
    for count in [1, 4] {
        let swarm = Swarm::<f64>::with_count(count);
        let (n, m) = (12 * count, 4 * count);
        for _ in 0..10 {
            let at = point(count, &mut rng);
            let mut cache = vec![0.0; swarm.hamiltonian_cache_len()];
            swarm
                .prepare_hamiltonian(at.t, &at.z, &at.p, &mut cache)
                .unwrap();
            let (mut g1, mut g2) = (vec![0.0; m], vec![0.0; m]);
            swarm
                .hamiltonian_grad_u(at.t, &at.z, &at.p, &at.u, &mut g1)
                .unwrap();
            swarm
                .hamiltonian_grad_u_cached(&cache, &at.u, &mut g2)
                .unwrap();
            assert_eq!(g1, g2);
            let (mut d1, mut d2) = (vec![0.0; n], vec![7.0; n]);
            swarm
                .running_cost_grad_z(at.t, &at.z, &at.u, &mut d1)
                .unwrap();
            let l = swarm
                .running_cost_with_grad_z(at.t, &at.z, &at.u, &mut d2)
                .unwrap();
            assert_eq!(d1, d2);
            assert_eq!(
                l,
                Problem::running_cost(&swarm, at.t, &at.z, &at.u).unwrap()
            );
        }
    }
}

/// N = 1 is one of controller-core's quadrotors: β/N = β, α_G/(4N) = α_G/4, the target
/// (2, 2, 2, 0, …), no pairs. Every method agrees with the built-in model.
#[test]
fn one_quadrotor_is_the_built_in_quadrotor() {
    let swarm = Swarm::<f64>::with_count(1);
    let quad = Quadrotor::<f64> {
        beta: 0.5,
        terminal_weight: 250.0,
        horizon: 4.5,
        steps: 160,
        ..Quadrotor::default()
    };
    assert_eq!(swarm.agent(), quad);
    let mut rng = ChaCha8Rng::seed_from_u64(14);
    for _ in 0..20 {
        let at = point(1, &mut rng);
        for ((name, s), (_, q)) in derivatives(&swarm, &at)
            .iter()
            .zip(&derivatives(&quad, &at))
        {
            assert_close(name, s, q, 1e-14);
        }
        let (mut fs, mut fq) = ([0.0; 12], [0.0; 12]);
        Problem::dynamics(&swarm, at.t, &at.z, &at.u, &mut fs).unwrap();
        Problem::dynamics(&quad, at.t, &at.z, &at.u, &mut fq).unwrap();
        assert_eq!(fs, fq);
        let ls = Problem::running_cost(&swarm, at.t, &at.z, &at.u).unwrap();
        let lq = Problem::running_cost(&quad, at.t, &at.z, &at.u).unwrap();
        assert!((ls - lq).abs() <= 1e-14 * lq, "{ls} {lq}");
        let gs = Problem::terminal_cost(&swarm, &at.z).unwrap();
        let gq = Problem::terminal_cost(&quad, &at.z).unwrap();
        assert!((gs - gq).abs() <= 1e-13 * gq, "{gs} {gq}");
    }
    let (mut ms, mut mq, mut ss, mut sq) = ([1.0; 12], [1.0; 12], [1.0; 12], [1.0; 12]);
    Problem::initial_mean(&swarm, &mut ms).unwrap();
    Problem::initial_mean(&quad, &mut mq).unwrap();
    Problem::initial_std(&swarm, &mut ss).unwrap();
    Problem::initial_std(&quad, &mut sq).unwrap();
    assert_eq!((ms, ss), (mq, sq));
}

/// For N > 1 each agent's block of f and of its products is the quadrotor's on that
/// block alone (no coupling in f).
#[test]
fn each_agent_moves_as_the_built_in_quadrotor() {
    let swarm = Swarm::<f64>::with_count(5);
    let quad = swarm.agent();
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let at = point(5, &mut rng);
    let mut f = vec![0.0; 60];
    Problem::dynamics(&swarm, at.t, &at.z, &at.u, &mut f).unwrap();
    let mut vjp = vec![0.0; 60];
    swarm
        .dynamics_vjp_z(at.t, &at.z, &at.u, &at.lambda, &mut vjp)
        .unwrap();
    for i in 0..5 {
        let (s, c) = (12 * i..12 * i + 12, 4 * i..4 * i + 4);
        let mut fi = [0.0; 12];
        Problem::dynamics(&quad, at.t, &at.z[s.clone()], &at.u[c.clone()], &mut fi).unwrap();
        assert_eq!(&f[s.clone()], &fi);
        quad.dynamics_vjp_z(
            at.t,
            &at.z[s.clone()],
            &at.u[c],
            &at.lambda[s.clone()],
            &mut fi,
        )
        .unwrap();
        assert_eq!(&vjp[s], &fi);
    }
}

#[test]
fn wrong_lengths_are_errors_not_panics() {
    let swarm = Swarm::<f64>::with_count(3);
    let (z, u) = (vec![0.0; 36], vec![0.0; 12]);
    let mut out = vec![0.0; 36];
    assert!(Problem::dynamics(&swarm, 0.0, &z[..35], &u, &mut out).is_err());
    assert!(Problem::dynamics(&swarm, 0.0, &z, &u[..11], &mut out).is_err());
    assert!(Problem::running_cost(&swarm, 0.0, &z, &u[..3]).is_err());
    let mut hess = vec![0.0; 143];
    assert!(swarm
        .hamiltonian_hess_uu(0.0, &z, &z, &u, &mut hess)
        .is_err());
    let mut cache = vec![0.0; 11];
    assert!(swarm.prepare_hamiltonian(0.0, &z, &z, &mut cache).is_err());
}

/// The value prior (τ > 0) is the plain swarm at the costate p + c(t)(z − z*), with
/// c(t) = e^{−(T − t)/τ} α_G/(2N); its (∂_z g)ᵀw, which gains −c (∂_u f)w, against
/// central differences of ⟨w, g(z)⟩; and the gain is 0 without a prior.
#[test]
fn the_value_prior_shifts_the_costate_and_its_derivative_is_checked() {
    let mut rng = ChaCha8Rng::seed_from_u64(17);
    for count in [1, 3] {
        let plain = Swarm::<f64>::with_count(count);
        let prior = Swarm {
            value_prior_time: 0.4,
            ..plain
        };
        for t in [0.0, 3.1, 4.4] {
            let mut at = point(count, &mut rng);
            at.t = t;
            let c = (-(plain.horizon - t) / 0.4_f64).exp() * 1000.0 / (2.0 * count as f64);
            assert!((prior.prior_gain(t) - c).abs() <= 1e-12 * c, "c({t})");
            assert_eq!(plain.prior_gain(t), 0.0);
            let shifted: Vec<f64> =
                at.p.iter()
                    .zip(&at.z)
                    .enumerate()
                    .map(|(k, (&p, &z))| {
                        let target = if k % 12 < 3 { 2.0 } else { 0.0 };
                        p + prior.prior_gain(t) * (z - target)
                    })
                    .collect();
            check_shifted_costate(
                &prior,
                &plain,
                &at,
                &shifted,
                &format!("N = {count}, t = {t}"),
            );
        }
    }
}

/// The Riccati prior's P(τ) and a(τ) (without the lead) against their definitions, from
/// the model's own functions and not from the chains the prior is written with:
/// P(0) = q I with q = α_G/(2N) the curvature of G and a(0) = 0, P symmetric positive
/// definite, dP/dτ = AᵀP + PA − P B R⁻¹ Bᵀ P and da/dτ = Aᵀa − P B R⁻¹ (Bᵀa + ℓ)
/// (central differences in τ), with A and B the central-difference Jacobians of the
/// quadrotor's dynamics at hover over the target, R the diagonal of
/// ∂²L/∂u² = −∂²𝓗/∂u² of agent 0 and ℓ agent 0's ∂L/∂u, both at every agent's hover
/// control.
#[test]
#[allow(clippy::needless_range_loop)] // matrices written as in the equations
fn the_riccati_prior_solves_the_riccati_equation_of_the_hover_linearisation() {
    for count in [1, 6] {
        let swarm = Swarm::<f64> {
            riccati_prior: 1.0,
            ..Swarm::with_count(count)
        };
        let quad = swarm.agent();
        let hover_thrust = swarm.mass * swarm.gravity;
        let mut z_star = [0.0; 12];
        z_star[..3].copy_from_slice(&swarm.target);
        let u_h = [hover_thrust, 0.0, 0.0, 0.0];
        let f = |z: &[f64], u: &[f64]| {
            let mut out = [0.0; 12];
            Problem::dynamics(&quad, 0.0, z, u, &mut out).unwrap();
            out
        };
        let h = 1e-6;
        let mut a_mat = [[0.0; 12]; 12];
        for j in 0..12 {
            let (mut zp, mut zm) = (z_star, z_star);
            zp[j] += h;
            zm[j] -= h;
            let (fp, fm) = (f(&zp, &u_h), f(&zm, &u_h));
            for i in 0..12 {
                a_mat[i][j] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let a = a_mat;
        let mut b = [[0.0; 4]; 12];
        for j in 0..4 {
            let (mut up, mut um) = (u_h, u_h);
            up[j] += h;
            um[j] -= h;
            let (fp, fm) = (f(&z_star, &up), f(&z_star, &um));
            for i in 0..12 {
                b[i][j] = (fp[i] - fm[i]) / (2.0 * h);
            }
        }
        let (n, m) = (12 * count, 4 * count);
        let hover: Vec<f64> = (0..m)
            .map(|k| if k % 4 == 0 { hover_thrust } else { 0.0 })
            .collect();
        let mut hess = vec![0.0; m * m];
        swarm
            .hamiltonian_hess_uu(0.0, &vec![0.0; n], &vec![0.0; n], &hover, &mut hess)
            .unwrap();
        let r: Vec<f64> = (0..4).map(|j| -hess[j * m + j]).collect();
        let mut grad_u = vec![0.0; m];
        swarm
            .running_cost_grad_u(0.0, &vec![0.0; n], &hover, &mut grad_u)
            .unwrap();
        let ell = &grad_u[..4];

        let model = RiccatiModel {
            count: count as f64,
            mass: swarm.mass,
            gravity: swarm.gravity,
            beta: swarm.beta,
            terminal_weight: swarm.terminal_weight,
            step: 0.0,
        };
        let at = |tau: f64| model.gain::<f64>(1.0, tau).dense();
        let affine = |tau: f64| model.gain::<f64>(1.0, tau).affine();
        assert_eq!(affine(0.0), [0.0; 12]);
        let q = swarm.terminal_weight / (2.0 * count as f64);
        let p0 = at(0.0);
        for i in 0..12 {
            for j in 0..12 {
                let want = if i == j { q } else { 0.0 };
                assert!(
                    (p0[i][j] - want).abs() <= 1e-9 * q,
                    "N = {count}: P(0)[{i}][{j}]"
                );
            }
        }
        for tau in [0.05, 0.3, 1.0, 2.5, 4.5] {
            let p = at(tau);
            let dt = 1e-5 * tau;
            let (pp, pm) = (at(tau + dt), at(tau - dt));
            let scale = p.iter().flatten().fold(0.0_f64, |s, x| s.max(x.abs()));
            for i in 0..12 {
                for j in 0..12 {
                    assert!((p[i][j] - p[j][i]).abs() <= 1e-12 * scale, "symmetric");
                    let mut rhs = 0.0;
                    for k in 0..12 {
                        rhs += a[k][i] * p[k][j] + p[i][k] * a[k][j];
                        for l in 0..12 {
                            let bb: f64 = (0..4).map(|c| b[k][c] * b[l][c] / r[c]).sum();
                            rhs -= p[i][k] * bb * p[l][j];
                        }
                    }
                    let fd = (pp[i][j] - pm[i][j]) / (2.0 * dt);
                    assert!(
                        (fd - rhs).abs() <= 1e-5 * scale.max(1.0),
                        "N = {count}, τ = {tau}: dP/dτ[{i}][{j}] = {fd:e}, the equation's {rhs:e}"
                    );
                }
            }
            let a = affine(tau);
            let (ap, am) = (affine(tau + dt), affine(tau - dt));
            // s = R⁻¹ (Bᵀa + ℓ), then da/dτ = Aᵀa − P B s.
            let sv: Vec<f64> = (0..4)
                .map(|c| ((0..12).map(|k| b[k][c] * a[k]).sum::<f64>() + ell[c]) / r[c])
                .collect();
            let a_scale = a.iter().fold(1e-3_f64, |s, x| s.max(x.abs()));
            for i in 0..12 {
                let mut rhs: f64 = (0..12).map(|k| a_mat_t(&a_mat, i, k) * a[k]).sum();
                for k in 0..12 {
                    rhs -= p[i][k] * (0..4).map(|c| b[k][c] * sv[c]).sum::<f64>();
                }
                let fd = (ap[i] - am[i]) / (2.0 * dt);
                assert!(
                    (fd - rhs).abs() <= 1e-5 * a_scale.max(scale),
                    "N = {count}, τ = {tau}: da/dτ[{i}] = {fd:e}, the equation's {rhs:e}"
                );
            }
            // Positive definite: the diagonal is positive and P's Cholesky exists, tried
            // here as xᵀPx > 0 on the unit vectors and random directions.
            let mut rng = ChaCha8Rng::seed_from_u64(23);
            for _ in 0..20 {
                let x: Vec<f64> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
                let quad: f64 = (0..12)
                    .map(|i| (0..12).map(|j| x[i] * p[i][j] * x[j]).sum::<f64>())
                    .sum();
                assert!(quad > 0.0, "N = {count}, τ = {tau}: xᵀPx = {quad:e}");
            }
        }
        assert_eq!(
            Swarm::<f64>::with_count(count).riccati_gain(1.0).dense(),
            [[0.0; 12]; 12]
        );
    }
}

/// (Aᵀ)_ik.
fn a_mat_t(a: &[[f64; 12]; 12], i: usize, k: usize) -> f64 {
    a[k][i]
}

/// With the lead, the gain of each chain's driven coordinate stays within one Euler
/// step, h (b²/r) P_ll ≤ 1, at every step of the horizon (the continuous P(0) = qI gives
/// about 12 at N = 6); the driven coordinates are v_z (b = 1/M) and the three angular
/// rates (b = 1), r the curvature of L at hover as in the test above.
#[test]
fn the_riccati_prior_never_asks_for_more_than_one_euler_step() {
    for count in [1, 6, 100] {
        let swarm = Swarm::<f64> {
            riccati_prior: 1.0,
            ..Swarm::with_count(count)
        };
        let h = swarm.horizon / swarm.steps as f64;
        let c = 2.0 * swarm.beta / count as f64;
        let thrust = swarm.mass * swarm.gravity;
        let k_h = c * (swarm.beta * thrust * thrust).exp();
        let r_thrust = k_h * (1.0 + c * thrust * thrust);
        let driven = [
            (8, 1.0 / swarm.mass, r_thrust),
            (9, 1.0, k_h),
            (10, 1.0, k_h),
            (11, 1.0, k_h),
        ];
        let mut largest = 0.0_f64;
        for k in 0..=swarm.steps {
            let p = swarm.riccati_gain(k as f64 * h).dense();
            for &(i, b, r) in &driven {
                let rate = h * b * b / r * p[i][i];
                assert!(
                    rate > 0.0 && rate <= 1.0,
                    "N = {count}, step {k}, coordinate {i}: {rate}"
                );
                largest = largest.max(rate);
            }
        }
        // Not vacuous: near t = T the rate is of the bound's order (0.36–0.38 measured
        // at N = 1, 6 and 100).
        assert!(largest > 0.25, "N = {count}: {largest}");
    }
}

/// The Riccati prior (w > 0) is the plain swarm at the costate p + w (P (z − z*) + a),
/// agent by agent; its (∂_z g)ᵀw, which gains −w P (∂_u f)w, against central
/// differences of ⟨w, g(z)⟩, alone and with the exponential prior. (The other
/// derivatives do not see the prior: it enters through the costate only.)
#[test]
fn the_riccati_prior_shifts_the_costate_and_its_derivatives_are_checked() {
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    for count in [1, 3] {
        let plain = Swarm::<f64>::with_count(count);
        for (w, tau_exp) in [(0.6, 0.0), (1.0, 0.4)] {
            let prior = Swarm {
                riccati_prior: w,
                value_prior_time: tau_exp,
                ..plain
            };
            for t in [0.0, 3.1, 4.4] {
                let mut at = point(count, &mut rng);
                at.t = t;
                let gain = prior.riccati_gain(t).dense();
                let affine = prior.riccati_gain(t).affine();
                let c = prior.prior_gain(t);
                let mut shifted = at.p.clone();
                for (i, s) in shifted.iter_mut().enumerate() {
                    let (agent, k) = (i / 12, i % 12);
                    let e = |j: usize| at.z[12 * agent + j] - if j < 3 { 2.0 } else { 0.0 };
                    *s += c * e(k) + (0..12).map(|j| gain[k][j] * e(j)).sum::<f64>() + affine[k];
                }
                let what = format!("N = {count}, w = {w}, t = {t}");
                check_shifted_costate(&prior, &plain, &at, &shifted, &what);
            }
        }
    }
}

/// A prior's swarm `prior` at `at` is the plain swarm at the costate `shifted`
/// (g to 1e-12), and its (∂_z g)ᵀw equals central differences of ⟨w, g(z)⟩.
fn check_shifted_costate(
    prior: &Swarm<f64>,
    plain: &Swarm<f64>,
    at: &Point,
    shifted: &[f64],
    what: &str,
) {
    let (n, m) = (at.z.len(), at.u.len());
    let t = at.t;
    let (mut a, mut b) = (vec![0.0; m], vec![0.0; m]);
    prior
        .hamiltonian_grad_u(t, &at.z, &at.p, &at.u, &mut a)
        .unwrap();
    plain
        .hamiltonian_grad_u(t, &at.z, shifted, &at.u, &mut b)
        .unwrap();
    assert_close(&format!("{what}: g"), &a, &b, 1e-12);
    let mut vjp = vec![0.0; n];
    prior
        .hamiltonian_grad_u_vjp_z(t, &at.z, &at.p, &at.u, &at.w, &mut vjp)
        .unwrap();
    let wg = |z: &[f64]| {
        let mut g = vec![0.0; m];
        prior
            .hamiltonian_grad_u(t, z, &at.p, &at.u, &mut g)
            .unwrap();
        g.iter().zip(&at.w).map(|(x, y)| x * y).sum::<f64>()
    };
    let fd: Vec<f64> = (0..n)
        .map(|i| {
            let h = 1e-6;
            let (mut zp, mut zm) = (at.z.clone(), at.z.clone());
            zp[i] += h;
            zm[i] -= h;
            (wg(&zp) - wg(&zm)) / (2.0 * h)
        })
        .collect();
    assert_close(&format!("{what}: (∂_z g)ᵀw"), &vjp, &fd, 1e-6);
}

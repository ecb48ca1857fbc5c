//! The supervised start (`host_trainer::supervised`): its samples pair each state with
//! the costate that the controller's p should equal, its gradient is the derivative of
//! its loss, and the fit lowers that loss reproducibly.

use controller_core::{NetworkShape, Problem, Quadrotor};
use host_trainer::network::init::{initial_parameters, InitConfig};
use host_trainer::network::{BatchNetwork, Precision, TimeScale};
use host_trainer::supervised::{
    costate_loss_and_gradient, costate_samples, fit, CostateSamples, SupervisedConfig,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The quadrotor on a short grid, so that the open-loop solves take milliseconds.
fn problem() -> Quadrotor<f64> {
    Quadrotor {
        steps: 12,
        horizon: 1.0,
        ..Quadrotor::default()
    }
}

fn config() -> SupervisedConfig {
    SupervisedConfig {
        states: 3,
        steps: 300,
        batch: 16,
        lr: 3e-3,
        tol: 1e-9,
        max_iters: 20_000,
        weight: 0.0,
        guide_epochs: 0,
    }
}

fn initial_states(p: &Quadrotor<f64>, count: usize) -> Vec<f64> {
    let n = p.state_dim();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let mut mean = vec![0.0; n];
    let mut std = vec![0.0; n];
    p.initial_mean(&mut mean).unwrap();
    p.initial_std(&mut std).unwrap();
    (0..count * n)
        .map(|i| mean[i % n] + std[i % n] * rng.random_range(-1.0..1.0))
        .collect()
}

fn samples() -> (Quadrotor<f64>, CostateSamples) {
    let p = problem();
    let x0 = initial_states(&p, config().states);
    let (s, report) = costate_samples(&p, &x0, &config()).unwrap();
    assert_eq!(report.unconverged, 0);
    assert!(report.worst_gradient <= 1e-9, "{report:?}");
    (p, s)
}

fn shape(n: usize) -> NetworkShape {
    NetworkShape {
        input_dim: n + 1,
        width: 6,
        depth: 3,
        rank: 3,
    }
}

/// Cost-to-go from z at step k with the controls u_k … u_{nt−1} fixed:
/// Σ_{j≥k} h L(t_j, z_j, u_j) + G(z_nt).
fn cost_to_go(p: &Quadrotor<f64>, k: usize, z: &[f64], controls: &[f64]) -> f64 {
    let (n, m, nt) = (p.state_dim(), p.control_dim(), p.steps());
    let h = p.horizon() / nt as f64;
    let mut z = z.to_vec();
    let mut f = vec![0.0; n];
    let mut j = 0.0;
    for (i, step) in (k..nt).enumerate() {
        let t = step as f64 * h;
        let u = &controls[i * m..(i + 1) * m];
        p.dynamics(t, &z, u, &mut f).unwrap();
        j += h * p.running_cost(t, &z, u).unwrap();
        for (zj, fj) in z.iter_mut().zip(&f) {
            *zj += h * fj;
        }
    }
    j + p.terminal_cost(&z).unwrap()
}

#[test]
fn each_sample_pairs_z_k_with_the_gradient_of_the_cost_to_go_from_step_k_plus_1() {
    // λ_{k+1} = ∂/∂z_{k+1} [Σ_{j>k} h L_j + G] with the optimal controls held fixed,
    // checked by central differences from z_{k+1} = z_k + h f(t_k, z_k, u_k).
    let (p, s) = samples();
    let (n, m, nt) = (p.state_dim(), p.control_dim(), p.steps());
    let h = p.horizon() / nt as f64;
    assert_eq!(s.len(), config().states * nt);
    for state in 0..config().states {
        // The optimal controls of this state's solution, from its samples.
        let controls: Vec<f64> = (0..nt)
            .flat_map(|k| s.get(state * nt + k).unwrap().control.to_vec())
            .collect();
        for k in [0, nt / 2, nt - 2, nt - 1] {
            let sample = s.get(state * nt + k).unwrap();
            let (t, z, u, lambda) = (sample.time, sample.state, sample.control, sample.costate);
            assert_eq!(t, k as f64 * h);
            let mut f = vec![0.0; n];
            p.dynamics(t, z, u, &mut f).unwrap();
            let next: Vec<f64> = z.iter().zip(&f).map(|(a, b)| a + h * b).collect();
            for i in 0..n {
                let e = 1e-6;
                let (mut plus, mut minus) = (next.clone(), next.clone());
                plus[i] += e;
                minus[i] -= e;
                let rest = &controls[(k + 1) * m..];
                let fd = (cost_to_go(&p, k + 1, &plus, rest) - cost_to_go(&p, k + 1, &minus, rest))
                    / (2.0 * e);
                assert!(
                    (fd - lambda[i]).abs() <= 1e-6 * (1.0 + fd.abs()),
                    "state {state}, step {k}, coordinate {i}: lambda {} against {fd}",
                    lambda[i]
                );
            }
        }
    }
}

#[test]
fn the_costate_error_gradient_matches_finite_differences() {
    let (p, s) = samples();
    let shape = shape(p.state_dim());
    let mut theta = initial_parameters(shape, 3, InitConfig::PAPER).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    for x in &mut theta {
        *x += rng.random_range(-0.3..0.3);
    }
    // More samples than one parallel chunk (250), so that the chunk sum is covered too.
    let indices: Vec<usize> = (0..300).map(|i| (i * 7) % s.len()).collect();
    let loss = |th: &[f64]| {
        let net = BatchNetwork::new(shape, th).unwrap();
        costate_loss_and_gradient(&net, &s, &indices).unwrap()
    };
    let (_, grad) = loss(&theta);
    let mut worst: f64 = 0.0;
    for i in 0..theta.len() {
        let e = 1e-6 * theta[i].abs().max(1.0);
        let (mut plus, mut minus) = (theta.clone(), theta.clone());
        plus[i] += e;
        minus[i] -= e;
        let fd = (loss(&plus).0 - loss(&minus).0) / (2.0 * e);
        worst = worst.max((fd - grad[i]).abs() / (1.0 + fd.abs()));
    }
    assert!(worst < 1e-6, "largest error {worst:e}");
}

#[test]
fn the_fit_lowers_the_costate_error_the_same_way_at_any_thread_count() {
    let (p, s) = samples();
    let shape = shape(p.state_dim());
    let scale = TimeScale::new(shape, 1.0);
    // The fit from θ₀ of seed 3 with minibatch seed `seed`.
    let fitted = |seed: u64| {
        let mut theta = initial_parameters(shape, 3, InitConfig::PAPER).unwrap();
        let report = fit(
            &p,
            shape,
            Precision::F64,
            &scale,
            &mut theta,
            &s,
            &config(),
            seed,
        )
        .unwrap();
        (theta, report)
    };
    let run = |threads: usize| {
        let pool = rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .unwrap();
        pool.install(|| fitted(5))
    };
    let (theta1, report1) = run(1);
    let (theta2, report2) = run(2);
    assert_eq!(theta1, theta2, "the fit depends on the thread count");
    assert_eq!(report1, report2);
    // The zero gradient's error is the targets' scale; the fit must do far better.
    assert!(
        report1.final_loss < 0.1 * report1.target_scale,
        "{report1:?}"
    );
    assert!(report1.final_loss < report1.first_loss, "{report1:?}");
    let (theta3, _) = fitted(6);
    assert_ne!(theta1, theta3, "the seed does not reach the minibatches");
}

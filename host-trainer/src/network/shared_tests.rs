//! A network shared over blocks (`Blocks`): every pass against the same network over
//! the shifted blocks one by one, against controller-core's single-state evaluation
//! (`value_net::shared`), and against central finite differences.

use controller_core::value_net::{shared, RuntimeValueNetwork};
use controller_core::{Bicycles, Problem};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

/// Six bicycles on three circles: K = 3 blocks of n_b = 8 (n = 24), with offsets.
fn problem() -> Bicycles<f64> {
    Bicycles {
        circles: 3,
        ..Bicycles::new(6)
    }
}

const K: usize = 3;
const NB: usize = 8;
const N: usize = K * NB;

fn block_shape() -> NetworkShape {
    NetworkShape {
        input_dim: NB + 1,
        width: 8,
        depth: 3,
        rank: 4,
    }
}

fn random(len: usize, scale: f64, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..len).map(|_| rng.random_range(-scale..scale)).collect()
}

/// Initial-like states about the problem's mean (so that the offsets matter).
fn states(cols: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut mean = vec![0.0; N];
    problem().initial_mean(&mut mean).unwrap();
    let noise = random(cols * N, 0.3, seed);
    let z = noise
        .iter()
        .enumerate()
        .map(|(i, e)| mean[i % N] + e)
        .collect();
    let t = random(cols, 2.0, seed + 1)
        .iter()
        .map(|x| x.abs())
        .collect();
    (t, z)
}

fn shared_net(params: &[f64]) -> BatchNetwork<'_> {
    BatchNetwork::new(block_shape(), params)
        .unwrap()
        .for_problem(&problem())
        .unwrap()
}

/// (∇_zφ, ∂_tφ, φ) of a batch network (shared or not) at `states`.
fn pass(net: &BatchNetwork<'_>, times: &[f64], states: &[f64]) -> [Vec<f64>; 3] {
    let (gz, td, v) = super::tests::gradient(net, times, states);
    [gz, td, v]
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let diff = a.iter().zip(b).map(|(x, y)| (x - y).powi(2)).sum::<f64>();
    let norm = b.iter().map(|y| y * y).sum::<f64>();
    (diff / norm.max(1e-300)).sqrt()
}

#[test]
fn a_shared_network_is_the_sum_of_its_blocks() {
    let params = random(block_shape().param_count().unwrap(), 0.8, 1);
    let net = shared_net(&params);
    assert_eq!(net.columns_per_state(), K);
    assert_eq!(net.state_dim(), N);
    let cols = 5;
    let (times, z) = states(cols, 2);
    let [gz, td, v] = pass(&net, &times, &z);

    // The same network over the blocks z_k − o_k, one column each.
    let p = problem();
    let mut offset = vec![0.0; NB];
    let mut shifted = Vec::new();
    let mut block_times = Vec::new();
    for (b, zb) in z.chunks_exact(N).enumerate() {
        for (k, zk) in zb.chunks_exact(NB).enumerate() {
            p.block_offset(k, &mut offset).unwrap();
            shifted.extend(zk.iter().zip(&offset).map(|(x, o)| x - o));
            block_times.push(times[b]);
        }
    }
    assert!(offset.iter().any(|&o| o != 0.0), "the test needs offsets");
    let plain = BatchNetwork::new(block_shape(), &params).unwrap();
    let [gz1, td1, v1] = pass(&plain, &block_times, &shifted);
    assert!(rel_err(&gz, &gz1) <= 1e-15, "{}", rel_err(&gz, &gz1));
    for b in 0..cols {
        let sum = |x: &[f64]| x[b * K..(b + 1) * K].iter().sum::<f64>();
        assert!((td[b] - sum(&td1)).abs() <= 1e-14 * (1.0 + td[b].abs()));
        assert!((v[b] - sum(&v1)).abs() <= 1e-14 * (1.0 + v[b].abs()));
    }

    // controller-core's evaluation of one state (what the deployed controller runs).
    let runtime = RuntimeValueNetwork::new(block_shape(), &params).unwrap();
    let mut scratch = vec![0.0; shared::scratch_len(&block_shape())];
    for b in 0..cols {
        let mut g = vec![0.0; N];
        let zb = &z[b * N..(b + 1) * N];
        let r =
            shared::value_gradient(&runtime, &p, K, times[b], zb, &mut g, &mut scratch).unwrap();
        assert!(rel_err(&g, &gz[b * N..(b + 1) * N]) <= 1e-13);
        assert!((r.value - v[b]).abs() <= 1e-13 * (1.0 + v[b].abs()));
        assert!((r.time_derivative - td[b]).abs() <= 1e-13 * (1.0 + td[b].abs()));
    }
}

/// Central differences of `f` in every coordinate of `x`.
fn fd(x: &[f64], f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let h = 1e-6 * (1.0 + x[i].abs());
            let mut y = x.to_vec();
            y[i] = x[i] + h;
            let up = f(&y);
            y[i] = x[i] - h;
            (up - f(&y)) / (2.0 * h)
        })
        .collect()
}

#[test]
fn the_shared_second_order_and_value_passes_match_finite_differences() {
    let params = random(block_shape().param_count().unwrap(), 0.8, 3);
    let net = shared_net(&params);
    let cols = 3;
    let (times, z) = states(cols, 4);
    let pbar = random(cols * N, 1.0, 5);
    let tau = [1.5, -0.4, 0.9];
    let weights = [0.7, -1.3, 2.0];

    let mut ws = net.workspace(cols).unwrap();
    let mut grad = vec![0.0; params.len()];
    let mut hvp = vec![f64::NAN; cols * N];
    net.second_order_with_time(&times, &z, &pbar, Some(&tau), &mut ws, &mut grad, &mut hvp)
        .unwrap();
    // Σ_b ⟨p̄_b, ∇_zφ⟩ + τ_b ∂_tφ of the shared network, from its gradient pass.
    let psi = |p: &[f64], z: &[f64]| {
        let [gz, td, _] = pass(&shared_net(p), &times, z);
        let dot = |a: &[f64], b: &[f64]| a.iter().zip(b).map(|(x, y)| x * y).sum::<f64>();
        dot(&gz, &pbar) + dot(&td, &tau)
    };
    let e = rel_err(&grad, &fd(&params, |p| psi(p, &z)));
    assert!(e <= 1e-6, "∇_θ of the second-order pass: {e:e}");
    let e = rel_err(&hvp, &fd(&z, |z| psi(&params, z)));
    assert!(e <= 1e-6, "∇²_zzφ·p̄ + τ∇_z∂_tφ: {e:e}");

    let mut grad = vec![0.0; params.len()];
    net.value_parameter_gradient(&times, &z, &weights, &mut ws, &mut grad)
        .unwrap();
    let weighted = |p: &[f64]| {
        let [_, _, v] = pass(&shared_net(p), &times, &z);
        v.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
    };
    let e = rel_err(&grad, &fd(&params, weighted));
    assert!(e <= 1e-6, "∇_θ Σ c_b φ: {e:e}");
    // ∇_zφ of the gradient pass against the value's finite differences.
    let value = |z: &[f64]| pass(&net, &times, z)[2].iter().sum::<f64>();
    let [gz, _, _] = pass(&net, &times, &z);
    let e = rel_err(&gz, &fd(&z, value));
    assert!(e <= 1e-7, "∇_zφ: {e:e}");
}

#[test]
fn a_network_that_fits_no_blocks_of_the_problem_is_refused() {
    let shape = |d| NetworkShape {
        input_dim: d,
        ..block_shape()
    };
    let p = problem();
    assert!(Blocks::of(shape(N + 1), &p).unwrap().is_none());
    assert_eq!(Blocks::of(shape(NB + 1), &p).unwrap().unwrap().count(), K);
    assert!(Blocks::of(shape(NB + 2), &p).is_err());
    // One circle: no blocks, so only n + 1 fits.
    let one = Bicycles::<f64>::new(6);
    assert!(Blocks::of(shape(NB + 1), &one).is_err());
    // A workspace of the unshared network does not serve the shared one.
    let params = random(block_shape().param_count().unwrap(), 0.8, 1);
    let net = shared_net(&params);
    let plain_ws = BatchNetwork::new(block_shape(), &params)
        .unwrap()
        .workspace(6)
        .unwrap();
    let (times, z) = states(2, 9);
    let mut ws = plain_ws;
    let (mut gz, mut td) = (vec![0.0; 2 * N], vec![0.0; 2]);
    let r = net.value_gradient(
        &times,
        &z,
        &mut ws,
        GradientOutput {
            grad_z: &mut gz,
            time_derivative: &mut td,
            value: None,
        },
    );
    assert!(r.is_err());
}

//! The batched passes against controller-core's single-sample network (gradient pass)
//! and against central finite differences of the gradient pass (second-order pass).

use controller_core::ValueNetwork;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::*;

const D: usize = 13;
const W: usize = 8;
const NTH: usize = 3;
const R: usize = 4;
const N: usize = D - 1;

fn shape() -> NetworkShape {
    ValueNetwork::<f64, D, W, NTH, R>::SHAPE
}

/// Every parameter random (biases, c and b too, so that every path is exercised).
fn random_params(shape: NetworkShape, seed: u64) -> Vec<f64> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..shape.param_count().unwrap())
        .map(|_| rng.random_range(-0.8..0.8))
        .collect()
}

fn random_batch(cols: usize, seed: u64) -> (Vec<f64>, Vec<f64>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let times = (0..cols).map(|_| rng.random_range(0.0..2.0)).collect();
    let states = (0..cols * N).map(|_| rng.random_range(-1.5..1.5)).collect();
    (times, states)
}

/// (∇_zφ, ∂_tφ, φ) of a batch network (shared over blocks or not) at `states`.
pub(super) fn gradient(
    net: &BatchNetwork<'_>,
    times: &[f64],
    states: &[f64],
) -> (Vec<f64>, Vec<f64>, Vec<f64>) {
    let cols = times.len();
    let mut ws = net.workspace(cols).unwrap();
    let (mut gz, mut td, mut v) = (vec![0.0; states.len()], vec![0.0; cols], vec![0.0; cols]);
    net.value_gradient(
        times,
        states,
        &mut ws,
        GradientOutput {
            grad_z: &mut gz,
            time_derivative: &mut td,
            value: Some(&mut v),
        },
    )
    .unwrap();
    (gz, td, v)
}

#[test]
fn gradient_pass_matches_single_sample_network() {
    let params = random_params(shape(), 1);
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let single = ValueNetwork::<f64, D, W, NTH, R>::new(&params).unwrap();
    let cols = 7;
    let (times, states) = random_batch(cols, 2);
    let (gz, td, v) = gradient(&net, &times, &states);
    let mut worst: f64 = 0.0;
    for b in 0..cols {
        let mut g1 = [0.0; N];
        let z = &states[b * N..(b + 1) * N];
        let r = single.value_gradient(times[b], z, &mut g1).unwrap();
        let scale = 1.0 + r.value.abs();
        worst = worst.max((r.value - v[b]).abs() / scale);
        worst = worst.max((r.time_derivative - td[b]).abs() / scale);
        for (x, y) in g1.iter().zip(&gz[b * N..(b + 1) * N]) {
            worst = worst.max((x - y).abs() / scale);
        }
    }
    println!("gradient pass vs ValueNetwork: max error {worst:.2e}");
    assert!(worst <= 1e-12, "max error {worst:e}");
}

#[test]
fn gradient_pass_handles_depth_one_and_partial_batches() {
    type Net1 = ValueNetwork<'static, f64, 4, 5, 1, 2>;
    let shape = Net1::SHAPE;
    let params = random_params(shape, 3);
    let net = BatchNetwork::new(shape, &params).unwrap();
    let single = ValueNetwork::<f64, 4, 5, 1, 2>::new(&params).unwrap();
    let times = [0.3, 1.1];
    let states = [0.1, -0.2, 0.3, 0.5, 0.4, -0.6];
    // A workspace larger than the batch is fine.
    let mut ws = NetworkWorkspace::new(shape, 5).unwrap();
    let (mut gz, mut td, mut v) = ([0.0; 6], [0.0; 2], [0.0; 2]);
    net.value_gradient(
        &times,
        &states,
        &mut ws,
        GradientOutput {
            grad_z: &mut gz,
            time_derivative: &mut td,
            value: Some(&mut v),
        },
    )
    .unwrap();
    for b in 0..2 {
        let mut g1 = [0.0; 3];
        let r = single
            .value_gradient(times[b], &states[3 * b..3 * b + 3], &mut g1)
            .unwrap();
        assert!((r.value - v[b]).abs() < 1e-13);
        for (x, y) in g1.iter().zip(&gz[3 * b..3 * b + 3]) {
            assert!((x - y).abs() < 1e-13);
        }
    }
}

/// ψ(θ, z) = Σ_b ⟨p̄_b, ∇_zφ_θ(t_b, z_b)⟩ from the gradient pass.
fn psi(params: &[f64], times: &[f64], states: &[f64], pbar: &[f64]) -> f64 {
    let net = BatchNetwork::new(shape(), params).unwrap();
    let (gz, _, _) = gradient(&net, times, states);
    gz.iter().zip(pbar).map(|(a, b)| a * b).sum()
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let diff: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let norm: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    diff / norm.max(1e-300)
}

#[test]
fn second_order_pass_matches_finite_differences() {
    let params = random_params(shape(), 4);
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let cols = 3;
    let (times, states) = random_batch(cols, 5);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let pbar: Vec<f64> = (0..cols * N).map(|_| rng.random_range(-1.0..1.0)).collect();

    let mut ws = NetworkWorkspace::new(shape(), cols).unwrap();
    let mut grad = vec![0.5; params.len()]; // accumulates onto what is there
    let mut hvp = vec![f64::NAN; cols * N]; // overwritten
    net.second_order(&times, &states, &pbar, &mut ws, &mut grad, &mut hvp)
        .unwrap();
    for g in &mut grad {
        *g -= 0.5;
    }

    // θ, tensor by tensor.
    let eps_rel = 1e-6;
    let mut fd = vec![0.0; params.len()];
    for (i, fdi) in fd.iter_mut().enumerate() {
        let h = eps_rel * (1.0 + params[i].abs());
        let mut p = params.clone();
        p[i] = params[i] + h;
        let up = psi(&p, &times, &states, &pbar);
        p[i] = params[i] - h;
        let down = psi(&p, &times, &states, &pbar);
        *fdi = (up - down) / (2.0 * h);
    }
    let layout = ParamLayout::new(shape()).unwrap();
    for info in layout.tensors() {
        let e = rel_err(&grad[info.range()], &fd[info.range()]);
        println!(
            "second-order pass, ∇_θ {}: relative error {e:.2e}",
            info.name
        );
        // b does not enter ∇_zφ: both are exactly zero.
        if info.name == Tensor::B {
            assert!(grad[info.range()].iter().all(|&x| x == 0.0));
            continue;
        }
        assert!(e <= 1e-6, "tensor {}: {e:e}", info.name);
    }

    // z: ∇²_zzφ p̄ per column.
    let mut fd_z = vec![0.0; cols * N];
    for (i, fdi) in fd_z.iter_mut().enumerate() {
        let h = eps_rel * (1.0 + states[i].abs());
        let mut z = states.clone();
        z[i] = states[i] + h;
        let up = psi(&params, &times, &z, &pbar);
        z[i] = states[i] - h;
        let down = psi(&params, &times, &z, &pbar);
        *fdi = (up - down) / (2.0 * h);
    }
    let e = rel_err(&hvp, &fd_z);
    println!("second-order pass, ∇²_zzφ·p̄: relative error {e:.2e}");
    assert!(e <= 1e-6, "{e:e}");
}

#[test]
fn rejects_mismatched_inputs() {
    let params = random_params(shape(), 1);
    assert!(matches!(
        BatchNetwork::new(shape(), &params[1..]),
        Err(BatchNetworkError::Network(
            NetworkError::ParameterCount { .. }
        ))
    ));
    let mut bad = params.clone();
    bad[3] = f64::NAN;
    assert!(BatchNetwork::new(shape(), &bad).is_err());
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let mut ws = NetworkWorkspace::new(shape(), 1).unwrap();
    let (times, states) = random_batch(2, 1);
    let (mut gz, mut td, mut v) = (vec![0.0; 2 * N], vec![0.0; 2], vec![0.0; 2]);
    let r = net.value_gradient(
        &times,
        &states,
        &mut ws,
        GradientOutput {
            grad_z: &mut gz,
            time_derivative: &mut td,
            value: Some(&mut v),
        },
    );
    assert!(matches!(r, Err(BatchNetworkError::Capacity { .. })));
}

#[test]
fn skipping_the_value_changes_nothing_else() {
    let params = random_params(shape(), 9);
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let cols = 4;
    let (times, states) = random_batch(cols, 10);
    let (gz, td, _) = gradient(&net, &times, &states);
    let mut ws = NetworkWorkspace::new(shape(), cols).unwrap();
    let (mut gz2, mut td2) = (vec![0.0; N * cols], vec![0.0; cols]);
    net.value_gradient(
        &times,
        &states,
        &mut ws,
        GradientOutput {
            grad_z: &mut gz2,
            time_derivative: &mut td2,
            value: None,
        },
    )
    .unwrap();
    assert_eq!(gz, gz2);
    assert_eq!(td, td2);
}

/// Central differences of `f` in every parameter, step relative to the parameter.
fn fd_params(params: &[f64], f: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    (0..params.len())
        .map(|i| {
            let h = 1e-6 * (1.0 + params[i].abs());
            let mut p = params.to_vec();
            p[i] = params[i] + h;
            let up = f(&p);
            p[i] = params[i] - h;
            let down = f(&p);
            (up - down) / (2.0 * h)
        })
        .collect()
}

#[test]
fn value_parameter_gradient_matches_finite_differences() {
    let params = random_params(shape(), 11);
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let cols = 4;
    let (times, states) = random_batch(cols, 12);
    let weights = [0.7, -1.3, 0.2, 2.0];

    let mut ws = NetworkWorkspace::new(shape(), cols).unwrap();
    let mut grad = vec![0.25; params.len()]; // accumulates onto what is there
    net.value_parameter_gradient(&times, &states, &weights, &mut ws, &mut grad)
        .unwrap();
    for g in &mut grad {
        *g -= 0.25;
    }
    // Σ_b c_b φ(t_b, z_b), from the gradient pass's value.
    let weighted_value = |p: &[f64]| {
        let net = BatchNetwork::new(shape(), p).unwrap();
        let (_, _, v) = gradient(&net, &times, &states);
        v.iter().zip(&weights).map(|(a, b)| a * b).sum::<f64>()
    };
    let fd = fd_params(&params, weighted_value);
    let layout = ParamLayout::new(shape()).unwrap();
    for info in layout.tensors() {
        let e = rel_err(&grad[info.range()], &fd[info.range()]);
        println!("value pass, ∇_θ {}: relative error {e:.2e}", info.name);
        assert!(e <= 1e-6, "tensor {}: {e:e}", info.name);
    }
}

#[test]
fn second_order_pass_with_a_time_cotangent_matches_finite_differences() {
    let params = random_params(shape(), 13);
    let net = BatchNetwork::new(shape(), &params).unwrap();
    let cols = 3;
    let (times, states) = random_batch(cols, 14);
    let mut rng = ChaCha8Rng::seed_from_u64(15);
    let pbar: Vec<f64> = (0..cols * N).map(|_| rng.random_range(-1.0..1.0)).collect();
    let tau = [1.5, -0.4, 0.9];

    let mut ws = NetworkWorkspace::new(shape(), cols).unwrap();
    let mut grad = vec![0.0; params.len()];
    let mut hvp = vec![f64::NAN; cols * N];
    net.second_order_with_time(
        &times,
        &states,
        &pbar,
        Some(&tau),
        &mut ws,
        &mut grad,
        &mut hvp,
    )
    .unwrap();
    // Σ_b ⟨p̄_b, ∇_zφ⟩ + τ_b ∂_tφ, from the gradient pass.
    let psi_t = |p: &[f64], z: &[f64]| {
        let net = BatchNetwork::new(shape(), p).unwrap();
        let (gz, td, _) = gradient(&net, &times, z);
        gz.iter().zip(&pbar).map(|(a, b)| a * b).sum::<f64>()
            + td.iter().zip(&tau).map(|(a, b)| a * b).sum::<f64>()
    };
    let fd = fd_params(&params, |p| psi_t(p, &states));
    let layout = ParamLayout::new(shape()).unwrap();
    for info in layout.tensors() {
        if info.name == Tensor::B {
            assert!(grad[info.range()].iter().all(|&x| x == 0.0));
            continue;
        }
        let e = rel_err(&grad[info.range()], &fd[info.range()]);
        println!(
            "second-order pass with τ, ∇_θ {}: relative error {e:.2e}",
            info.name
        );
        assert!(e <= 1e-6, "tensor {}: {e:e}", info.name);
    }
    let fd_z = fd_params(&states, |z| psi_t(&params, z));
    let e = rel_err(&hvp, &fd_z);
    assert!(e <= 1e-6, "z-gradient with τ: {e:e}");
    // τ must matter: without it the parameter gradient differs.
    let mut grad0 = vec![0.0; params.len()];
    net.second_order(&times, &states, &pbar, &mut ws, &mut grad0, &mut hvp)
        .unwrap();
    assert!(rel_err(&grad0, &grad) > 1e-3);
}

/// Issue 11, defect 6: a network error in a batched pass said "value network: value
/// network: …" (both layers added the prefix). It is said once.
#[test]
fn network_errors_name_the_value_network_once() {
    use controller_core::NetworkError;
    let errors = [
        NetworkError::ParameterCount {
            expected: 3,
            found: 2,
        },
        NetworkError::StateDimension {
            expected: 3,
            found: 2,
        },
        NetworkError::GradientDimension {
            expected: 3,
            found: 2,
        },
        NetworkError::InvalidShape,
        NetworkError::NonFinite,
        NetworkError::NonFiniteResult,
    ];
    for e in errors {
        let msg = BatchNetworkError::from(e).to_string();
        assert_eq!(msg.matches("value network").count(), 1, "{msg}");
    }
}

/// `Precision::F32`: each pass agrees with the f64 pass to single-precision rounding
/// (relative 1e-5 on a width-64 network, whose f32 dot products have length 64 and 2B),
/// and is not bit-equal to it (the f32 products are really used).
#[test]
fn f32_products_agree_with_f64_in_every_pass() {
    type Wide = ValueNetwork<'static, f64, D, 64, NTH, R>;
    let shape = Wide::SHAPE;
    let params = random_params(shape, 11);
    let (double, single) = (
        BatchNetwork::new(shape, &params).unwrap(),
        BatchNetwork::with_precision(shape, &params, Precision::F32).unwrap(),
    );
    assert_eq!(single.precision(), Precision::F32);
    let cols = 9;
    let (times, states) = random_batch(cols, 12);
    let pbar: Vec<f64> = random_batch(cols, 13).1;
    let weights: Vec<f64> = (0..cols).map(|b| 0.5 + b as f64 * 0.1).collect();
    let check = |what: &str, a: &[f64], b: &[f64]| {
        let e = rel_err(a, b);
        println!("{what}: f32 against f64 {e:.2e}");
        assert!(e < 1e-5 && e > 0.0, "{what}: {e:e}");
    };
    let (g64, t64, v64) = gradient(&double, &times, &states);
    let (g32, t32, v32) = gradient(&single, &times, &states);
    check("grad_z", &g32, &g64);
    check("time derivative", &t32, &t64);
    check("value", &v32, &v64);
    let second = |net: &BatchNetwork<'_>| {
        let mut ws = net.workspace(cols).unwrap();
        let (mut grad, mut hvp) = (vec![0.0; params.len()], vec![0.0; N * cols]);
        net.second_order(&times, &states, &pbar, &mut ws, &mut grad, &mut hvp)
            .unwrap();
        (grad, hvp)
    };
    let ((p64, h64), (p32, h32)) = (second(&double), second(&single));
    check("second-order parameter gradient", &p32, &p64);
    check("Hessian-vector product", &h32, &h64);
    let value_grad = |net: &BatchNetwork<'_>| {
        let mut ws = net.workspace(cols).unwrap();
        let mut grad = vec![0.0; params.len()];
        net.value_parameter_gradient(&times, &states, &weights, &mut ws, &mut grad)
            .unwrap();
        grad
    };
    check(
        "value parameter gradient",
        &value_grad(&single),
        &value_grad(&double),
    );
    // An f64 workspace has no f32 scratch: the pass says so instead of panicking.
    let mut ws = NetworkWorkspace::new(shape, cols).unwrap();
    let (mut gz, mut td) = (vec![0.0; N * cols], vec![0.0; cols]);
    let err = single
        .value_gradient(
            &times,
            &states,
            &mut ws,
            GradientOutput {
                grad_z: &mut gz,
                time_derivative: &mut td,
                value: None,
            },
        )
        .unwrap_err();
    assert!(err.to_string().contains("f32 scratch"), "{err}");
}

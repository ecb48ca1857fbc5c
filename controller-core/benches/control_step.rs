//! Benchmarks of the controller's hot paths on the host, on the committed 4 × 128 blobs
//! of docs/perf/blobs: the value network's gradient ∇_zφ (quadrotor, f32 and f64 on the
//! same weights) and one control step, i.e. the gradient plus the fixed-point solve
//! (quadrotor cold start; trained 5 bicycles with the gradient iteration and with
//! Newton).
//!
//! `cargo bench -p controller-core --bench control_step`. `cargo test --all-targets` (the
//! project's test command) runs each benchmark once, so they keep compiling and working.

use std::hint::black_box;

use controller_core::blob::Blob;
use controller_core::controller::{Bicycles5Controller, QuadrotorController, WarmStart};
use controller_core::fixed_point::Method;
use controller_core::value_net::ValueNetwork;
use controller_core::{Problem, ProblemModel};
use criterion::{criterion_group, criterion_main, Criterion};

static QUADROTOR: &[u8] =
    controller_core::include_blob!("../../docs/perf/blobs/quadrotor_4x128.blob");
static BICYCLES5: &[u8] =
    controller_core::include_blob!("../../docs/perf/blobs/bicycles5_trained_4x128.blob");

/// The problem's mean initial state.
fn initial_state<const N: usize>(blob: &[u8]) -> [f64; N] {
    let mut z = [0.0; N];
    Blob::decode(blob)
        .unwrap()
        .problem::<ProblemModel<f64>>()
        .unwrap()
        .initial_mean(&mut z)
        .unwrap();
    z
}

fn network_gradient(c: &mut Criterion) {
    let blob = Blob::decode(QUADROTOR).unwrap();
    let w32: Vec<f32> = blob.weight_iter().collect();
    let w64: Vec<f64> = w32.iter().map(|&w| f64::from(w)).collect();
    let z64 = initial_state::<12>(QUADROTOR);
    let z32 = z64.map(|x| x as f32);
    let net32 = ValueNetwork::<f32, 13, 128, 4, 10>::new(&w32).unwrap();
    let net64 = ValueNetwork::<f64, 13, 128, 4, 10>::new(&w64).unwrap();
    let mut group = c.benchmark_group("network_gradient/quadrotor_4x128");
    group.bench_function("f32", |b| {
        let mut p = [0.0f32; 12];
        b.iter(|| {
            net32
                .value_gradient(black_box(0.5), black_box(&z32), &mut p)
                .unwrap()
        })
    });
    group.bench_function("f64", |b| {
        let mut p = [0.0f64; 12];
        b.iter(|| {
            net64
                .value_gradient(black_box(0.5), black_box(&z64), &mut p)
                .unwrap()
        })
    });
    group.finish();
}

fn control_step(c: &mut Criterion) {
    let mut group = c.benchmark_group("control_step");
    let quadrotor = QuadrotorController::from_blob(QUADROTOR).unwrap();
    let z = initial_state::<12>(QUADROTOR).map(|x| x as f32);
    group.bench_function("quadrotor_4x128_cold", |b| {
        b.iter(|| {
            let mut warm = WarmStart::new();
            quadrotor.control(0.0, black_box(&z), &mut warm).unwrap()
        })
    });
    let mut bicycles = Bicycles5Controller::from_blob(BICYCLES5).unwrap();
    let z = initial_state::<20>(BICYCLES5).map(|x| x as f32);
    for (name, method) in [
        ("bicycles5_trained_gradient_cold", Method::Gradient),
        ("bicycles5_trained_newton_cold", Method::Newton),
    ] {
        bicycles.set_method(method);
        group.bench_function(name, |b| {
            b.iter(|| {
                let mut warm = WarmStart::new();
                bicycles.control(0.0, black_box(&z), &mut warm).unwrap()
            })
        });
    }
    group.finish();
}

criterion_group!(benches, network_gradient, control_step);
criterion_main!(benches);

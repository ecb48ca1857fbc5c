//! Benchmarks of the trainer: one training epoch of the quadrotor preset (loss and JFB
//! gradient, B = 50, nt = 250, 4 × 128; the figure `host-trainer bench` and the README
//! quote) and the batched f64 network gradient that dominates it (W = 128, one chunk of
//! 25 columns).
//!
//! `cargo bench -p host-trainer --bench training`. `cargo test --all-targets` (the
//! project's test command) runs each benchmark once, so they keep compiling and working.

use std::hint::black_box;
use std::time::Duration;

use controller_core::fixed_point::FixedPointSettings;
use controller_core::{NetworkShape, Problem, Quadrotor};
use criterion::{criterion_group, criterion_main, Criterion};
use host_support::states::sample_states;
use host_trainer::engine::{initial_parameters, Engine, EngineConfig, GradientMode, InitConfig};
use host_trainer::network::{BatchNetwork, GradientOutput, NetworkWorkspace};

fn preset() -> (Quadrotor<f64>, NetworkShape, Vec<f64>, Vec<f64>) {
    let problem = Quadrotor::<f64>::default();
    let shape = NetworkShape::paper(problem.state_dim());
    let theta = initial_parameters(shape, 0, InitConfig::PAPER).unwrap();
    let n = problem.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    problem.initial_mean(&mut mean).unwrap();
    problem.initial_std(&mut std).unwrap();
    let states = sample_states(&mean, &std, 50, 1)
        .unwrap()
        .as_flat()
        .to_vec();
    (problem, shape, theta, states)
}

fn epoch(c: &mut Criterion) {
    let (problem, shape, theta, states) = preset();
    let config = EngineConfig::new(GradientMode::Jfb, FixedPointSettings::quadrotor());
    let engine = Engine::new(&problem, shape, &theta, config).unwrap();
    let mut group = c.benchmark_group("epoch");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    group.bench_function("quadrotor_preset_jfb", |b| {
        b.iter(|| engine.loss_and_gradient(black_box(&states)).unwrap().loss)
    });
    group.finish();
}

fn batched_gradient(c: &mut Criterion) {
    let (_, shape, theta, states) = preset();
    let cols = 25;
    let n = shape.input_dim - 1;
    let net = BatchNetwork::new(shape, &theta).unwrap();
    let mut ws = NetworkWorkspace::new(shape, cols).unwrap();
    let times = vec![0.5; cols];
    let z = &states[..n * cols];
    let (mut grad, mut dt) = (vec![0.0; n * cols], vec![0.0; cols]);
    c.bench_function("network_gradient/quadrotor_4x128_f64_batch25", |b| {
        b.iter(|| {
            net.value_gradient(
                black_box(&times),
                black_box(z),
                &mut ws,
                GradientOutput {
                    grad_z: &mut grad,
                    time_derivative: &mut dt,
                    value: None,
                },
            )
            .unwrap()
        })
    });
}

criterion_group!(benches, epoch, batched_gradient);
criterion_main!(benches);

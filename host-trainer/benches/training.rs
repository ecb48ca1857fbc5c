//! Benchmarks of the trainer: one training epoch of each preset as `train` runs it (loss
//! and gradient over the preset's batch, its gradient mode, f32 products; what
//! `host-trainer bench` times and the README quotes) and the batched f64 network gradient
//! (W = 128, one chunk of 25 columns).
//!
//! `cargo bench -p host-trainer --bench training`. `cargo test --all-targets` (the
//! project's test command) runs each benchmark once, so they keep compiling and working.

use std::hint::black_box;
use std::time::Duration;

use controller_core::{NetworkShape, Problem, Quadrotor};
use criterion::{criterion_group, criterion_main, Criterion};
use host_support::states::sample_states;
use host_trainer::config::{ProblemConfig, TrainConfig};
use host_trainer::engine::bench::PresetWorkload;
use host_trainer::engine::{initial_parameters, InitConfig};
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

/// One epoch (loss and gradient over the preset's batch) of each training preset as
/// `train` runs it: the preset's gradient mode (jfb for the quadrotor, jfb-diag for the
/// bicycles), solve, f32 products and initialisation (`engine::bench::PresetWorkload`).
fn epoch(c: &mut Criterion) {
    let mut group = c.benchmark_group("epoch");
    group.sample_size(10);
    group.measurement_time(Duration::from_secs(20));
    for (name, problem) in [
        ("quadrotor_preset", ProblemConfig::default_quadrotor()),
        ("bicycles5_preset", ProblemConfig::default_bicycles(5)),
        ("bicycles20_preset", ProblemConfig::default_bicycles(20)),
    ] {
        let batch = TrainConfig::preset(problem.clone()).training.batch;
        let workload = PresetWorkload::new(problem, batch, 0).unwrap();
        let engine = workload.engine().unwrap();
        group.bench_function(name, |b| {
            b.iter(|| {
                engine
                    .loss_and_gradient(black_box(&workload.states))
                    .unwrap()
                    .loss
            })
        });
    }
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

//! The same seed gives bit-identical losses and gradients, whatever the number of
//! threads, and two calls give identical results: the batch is cut into chunks whose
//! boundaries depend only on the chunk size, and the per-chunk results are summed in
//! chunk order.

use controller_core::fixed_point::FixedPointSettings;
use controller_core::{Bicycles, NetworkShape, Quadrotor, TrainingProblem};
use host_trainer::engine::{Engine, EngineConfig, GradientMode, LossGradient, WarmStart};
use host_trainer::network::init::{initial_parameters, InitConfig};
use host_trainer::network::Precision;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

fn states<P: TrainingProblem<f64>>(problem: &P, batch: usize, seed: u64) -> Vec<f64> {
    let n = problem.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    problem.initial_mean(&mut mean).unwrap();
    problem.initial_std(&mut std).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    (0..batch)
        .flat_map(|_| {
            (0..n)
                .map(|j| mean[j] + std[j] * normal.sample(&mut rng))
                .collect::<Vec<_>>()
        })
        .collect()
}

fn pool(threads: usize) -> rayon::ThreadPool {
    rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap()
}

fn bits(g: &LossGradient) -> (u64, Vec<u64>, Vec<u64>) {
    (
        g.loss.to_bits(),
        g.gradient.iter().map(|x| x.to_bits()).collect(),
        g.costs.iter().map(|x| x.to_bits()).collect(),
    )
}

/// Loss and gradient of a fresh run from `seed` (θ₀ and the states both from the seed).
fn run<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    config: EngineConfig,
    seed: u64,
) -> LossGradient {
    let n = problem.state_dim();
    let shape = NetworkShape {
        input_dim: n + 1,
        width: 16,
        depth: 3,
        rank: (n + 1).min(10),
    };
    let theta = initial_parameters(shape, seed, InitConfig::PAPER).unwrap();
    let x0 = states(problem, 10, seed);
    Engine::new(problem, shape, &theta, config)
        .unwrap()
        .loss_and_gradient(&x0)
        .unwrap()
}

fn check<P: TrainingProblem<f64> + Sync>(
    label: &str,
    problem: &P,
    settings: FixedPointSettings<f64>,
) {
    for (mode, precision) in [
        (GradientMode::Jfb, Precision::F64),
        (GradientMode::Implicit, Precision::F64),
        (GradientMode::Unrolled { iterations: 5 }, Precision::F64),
        (GradientMode::Jfb, Precision::F32),
        (GradientMode::Jfb, Precision::F32Act),
    ] {
        let config = EngineConfig {
            // 10 samples in chunks of 4: three chunks, the last one short.
            chunk_size: 4,
            warm_start: WarmStart::PreviousStep,
            precision,
            ..EngineConfig::new(mode, settings)
        };
        let one = pool(1).install(|| run(problem, config, 7));
        let two = pool(2).install(|| run(problem, config, 7));
        let again = pool(2).install(|| run(problem, config, 7));
        assert_eq!(
            bits(&one),
            bits(&two),
            "{label} {} {precision:?}: 1 vs 2 threads",
            mode.name()
        );
        assert_eq!(
            bits(&two),
            bits(&again),
            "{label} {} {precision:?}: two calls",
            mode.name()
        );
        assert_eq!(one.counters, two.counters);
        assert!(one.loss.is_finite());
        println!(
            "{label} {} {precision:?}: loss {:.12}, identical bits with 1 and 2 threads",
            mode.name(),
            one.loss
        );
    }
}

#[test]
fn one_and_two_threads_give_identical_bits() {
    let q = Quadrotor {
        steps: 40,
        ..Quadrotor::default()
    };
    check("quadrotor", &q, FixedPointSettings::quadrotor());
    let b = Bicycles {
        steps: 20,
        ..Bicycles::new(3)
    };
    check("3 bicycles", &b, FixedPointSettings::bicycles());
}

#[test]
fn different_seeds_differ() {
    let q = Quadrotor {
        steps: 10,
        ..Quadrotor::default()
    };
    let config = EngineConfig::new(GradientMode::Jfb, FixedPointSettings::quadrotor());
    assert_ne!(bits(&run(&q, config, 1)), bits(&run(&q, config, 2)));
}

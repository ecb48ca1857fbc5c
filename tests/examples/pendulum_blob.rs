//! Writes `tests/fixtures/pendulum_w16.blob`, the blob of the user problem of
//! `examples/pendulum` (record id 1024) that `firmware-sim pil --problem-crate
//! examples/pendulum --problem-type pendulum_example::PendulumProblem` builds into the
//! PIL and lean images (docs/perf/pil/pendulum_w16.json, docs/extending.md "Run it on
//! the target").
//!
//! It trains exactly as the pendulum's own test does, through the library only
//! (host-trainer's engine and Adam, JFB): network 16 wide, 2 layers, rank 3, 200 Adam
//! steps (learning rate 1e-2) on 64 states drawn from the problem's initial
//! distribution, seed 4, with f64 products; then encodes the f32 weights (element f32)
//! with the problem's record. `tests/tests/blob_fixtures.rs` runs the same function and
//! requires the committed file to be identical, byte for byte.
//!
//! ```sh
//! cargo run -p e2e-tests --example pendulum_blob -- tests/fixtures/pendulum_w16.blob
//! ```

use controller_core::autodiff::PrimalProblem;
use controller_core::blob::{encode, BlobHeader, GradientMode as BlobMode, Provenance};
use controller_core::fixed_point::Method;
use controller_core::{FixedPointSettings, NetworkShape};
use host_trainer::engine::{
    initial_parameters, Engine, EngineConfig, GradientMode, InitConfig, Penalties, WarmStart,
};
use host_trainer::network::Precision;
use host_trainer::optim::Adam;
use pendulum_example::{problem, Pendulum};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// d = n + 1 = 3, width 16, depth 2, rank 3 (as in the pendulum's test).
pub const SHAPE: NetworkShape = NetworkShape {
    input_dim: 3,
    width: 16,
    depth: 2,
    rank: 3,
};
/// Adam steps.
const EPOCHS: u32 = 200;
/// Training states.
const BATCH: usize = 64;
/// Seed of the initial parameters.
const SEED: u64 = 4;

/// The deployed solver (the pendulum test's).
fn solver() -> FixedPointSettings<f64> {
    FixedPointSettings {
        step_size: 0.2,
        tol: 1e-4,
        max_iter: 500,
        max_halvings: 20,
    }
}

/// Initial states from the problem's distribution (independent normals, Box–Muller).
fn states(count: usize, seed: u64) -> Vec<f64> {
    let p = Pendulum::<f64>::default();
    let (mut mean, mut std) = ([0.0; 2], [0.0; 2]);
    PrimalProblem::initial_mean(&p, &mut mean).expect("n = 2");
    PrimalProblem::initial_std(&p, &mut std).expect("n = 2");
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .flat_map(|_| {
            (0..2)
                .map(|i| {
                    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
                    let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    mean[i] + std[i] * normal
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

/// The blob's bytes and the final training loss: the whole recipe above, deterministic
/// (tests/tests/blob_fixtures.rs requires the committed file to equal these bytes).
pub fn pendulum_blob() -> Result<(Vec<u8>, f64), Box<dyn std::error::Error>> {
    let pendulum = problem::<f64>();
    let train = states(BATCH, 2);
    let mut params = initial_parameters(SHAPE, SEED, InitConfig::SMALL_GRADIENT)?;
    // Every setting spelled out (not EngineConfig::new's defaults, which may change):
    // f64 products, the gradient iteration from u = 0, one chunk of 25 samples after
    // another, no penalties.
    let config = EngineConfig {
        mode: GradientMode::Jfb,
        fixed_point: solver(),
        warm_start: WarmStart::Zero,
        method: Method::Gradient,
        chunk_size: 25,
        penalties: Penalties::default(),
        damping: 0.0,
        precision: Precision::F64,
    };
    let mut adam = Adam::new(params.len(), 1e-2);
    let mut loss = f64::NAN;
    for _ in 0..EPOCHS {
        let g = Engine::new(&pendulum, SHAPE, &params, config)?.loss_and_gradient(&train)?;
        loss = g.loss;
        adam.step(&mut params, &g.gradient);
    }
    let provenance = Provenance {
        seed: SEED,
        epochs: EPOCHS,
        mode: BlobMode::Jfb,
        final_loss: loss,
    };
    let header = BlobHeader::new(pendulum, SHAPE, solver(), provenance)?;
    let weights: Vec<f32> = params.iter().map(|&x| x as f32).collect();
    Ok((encode(&header, &weights)?, loss))
}

#[allow(dead_code)] // tests/tests/blob_fixtures.rs includes this file for pendulum_blob()
fn main() -> Result<(), Box<dyn std::error::Error>> {
    let out = std::env::args()
        .nth(1)
        .ok_or("usage: pendulum_blob OUT.blob")?;
    let (bytes, loss) = pendulum_blob()?;
    std::fs::write(&out, bytes)?;
    println!(
        "{out}: pendulum, {EPOCHS} Adam steps on {BATCH} states, final training loss {loss:.6}"
    );
    Ok(())
}

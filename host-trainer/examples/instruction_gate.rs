//! The workloads of the instruction-count gate (`scripts/instruction-gate.py`, run in CI
//! under `valgrind --tool=callgrind`): one training gradient of each preset as `train`
//! runs it (the preset's gradient mode, solve and f32 products, θ₀ at the preset's
//! initialisation, a batch of 2 states), and one control step of the f32 controller on
//! the host (the committed 4×128 quadrotor blob, cold start at the mean initial state).
//!
//! `instruction_gate WORKLOAD` runs one of them once; only what runs inside
//! [`measured`] is counted (`--toggle-collect=*measured*`), on the calling thread (a
//! one-thread rayon pool that uses it), so set-up, thread start and rayon's idle spinning
//! stay out of the count. Without an argument it runs them all once and prints their
//! results (`cargo test --all-targets` builds it; CI runs it under callgrind).

use std::hint::black_box;
use std::process::ExitCode;

use controller_core::controller::{QuadrotorController, WarmStart};
use controller_core::{Problem, ProblemModel};
use host_trainer::config::ProblemConfig;
use host_trainer::engine::bench::PresetWorkload;

static QUADROTOR: &[u8] =
    controller_core::include_blob!("../../docs/perf/blobs/quadrotor_4x128.blob");

/// The workloads, by name.
const WORKLOADS: [&str; 4] = [
    "gradient-quadrotor",
    "gradient-bicycles5",
    "gradient-bicycles20",
    "control-step-quadrotor",
];

/// The states of one gated gradient: small, so that the gate stays within seconds under
/// callgrind, and larger than one so that the batched products are matrix products.
const BATCH: usize = 2;

/// The counted region: callgrind collects only while this function is on the stack.
#[inline(never)]
fn measured<R>(work: impl FnOnce() -> R) -> R {
    black_box(work())
}

fn gradient(pool: &rayon::ThreadPool, problem: ProblemConfig) -> f64 {
    let workload = PresetWorkload::new(problem, BATCH, 0).expect("the preset builds");
    let engine = workload.engine().expect("the preset's engine builds");
    let out = pool.install(|| measured(|| engine.loss_and_gradient(&workload.states)));
    out.expect("the gradient is finite at θ₀").loss
}

fn control_step() -> f64 {
    let controller = QuadrotorController::from_blob(QUADROTOR).expect("the committed blob");
    let mut z = [0.0f64; 12];
    controller_core::blob::Blob::decode(QUADROTOR)
        .and_then(|b| b.problem::<ProblemModel<f64>>())
        .expect("the blob's problem")
        .initial_mean(&mut z)
        .expect("n = 12");
    let z = z.map(|x| x as f32);
    let mut warm = WarmStart::new();
    let out = measured(|| controller.control(0.0, black_box(&z), &mut warm));
    f64::from(out.expect("a control").u[0])
}

fn run(pool: &rayon::ThreadPool, name: &str) -> Option<f64> {
    Some(match name {
        "gradient-quadrotor" => gradient(pool, ProblemConfig::default_quadrotor()),
        "gradient-bicycles5" => gradient(pool, ProblemConfig::default_bicycles(5)),
        "gradient-bicycles20" => gradient(pool, ProblemConfig::default_bicycles(20)),
        "control-step-quadrotor" => control_step(),
        _ => return None,
    })
}

fn main() -> ExitCode {
    let names: Vec<String> = match std::env::args().nth(1) {
        Some(name) => vec![name],
        None => WORKLOADS.iter().map(|s| s.to_string()).collect(),
    };
    // The calling thread is the pool's one worker (a thread joins one pool only).
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .use_current_thread()
        .build()
        .expect("a one-thread pool");
    for name in &names {
        match run(&pool, name) {
            Some(result) => println!("{name}: {result}"),
            None => {
                eprintln!(
                    "error: unknown workload `{name}`; one of: {}",
                    WORKLOADS.join(", ")
                );
                return ExitCode::from(2);
            }
        }
    }
    ExitCode::SUCCESS
}

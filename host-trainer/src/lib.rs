//! # host-trainer
//!
//! Trains optimal feedback controllers on the host, in f64: a neural value function φ_θ,
//! the control u(t, z) = fixed point of the projected gradient-ascent map
//! T(u) = Π_U(u + α∇_u𝓗(t, z, ∇_zφ_θ(t, z), u)), trained end to end on the trajectory
//! cost with Jacobian-free backpropagation (see `docs/method.md` and `docs/problems.md`), and exports
//! them for the `controller-core` crate that runs on Cortex-M.
//!
//! This crate is both a library (everything below) and the `host-trainer` binary, whose
//! `main` only installs the [`host_support::alloc_counter::CountingAlloc`] global
//! allocator and calls [`app::main`]. The host plumbing it shares with the simulator
//! (atomic writes, state files, guards, figure style, float serde) is the `host-support`
//! crate.
//!
//! ## Modules
//!
//! | module | what it holds |
//! |---|---|
//! | [`app`] | the program: parse, then run the subcommand |
//! | [`cli`] | the command line (clap): flags as overrides of [`config::TrainConfig`], with messages that name the flag |
//! | [`config`] | the run configuration as library types: [`config::TrainConfig`], presets, builder, `validate()` |
//! | [`commands`] | the bodies of the subcommands and run-directory helpers |
//! | [`certify`] | `host-trainer certify`: the optimality-gap certificate over the initial distribution (docs/certify.md) |
//! | [`autodiff_bench`] | `host-trainer bench --autodiff`: the epoch with hand-written against automatic derivatives |
//! | [`error`] | [`error::Error`] and the exit codes |
//! | [`optim`] | Adam and the learning-rate schedules, bit-compatible with PyTorch |
//! | [`partial`] | `optimal`'s partial results (OUT.partial), so that `--resume` loses nothing |
//! | [`checkpoint`] | resumable checkpoints, exact f64 round trips |
//! | [`loss_figure`] | the four-panel loss figure of a run (PNG) |
//! | [`metrics`] | `metrics.csv`, `summary.json`, the run-directory layout |
//! | [`quickstart`] | `host-trainer quickstart`: train, export and simulate in one command |
//! | [`progress`] | the epoch progress bar |
//! | [`network`] | batched f64 passes of the value network: ∇_zφ and the second-order pass |
//! | [`experiment`] | `host-trainer experiment`: the paper's experiments, scaling, cosine and fixed-point studies, with figures and tables |
//! | [`engine`] | rollout, discrete adjoint, the three gradient modes, the loss, the open-loop reference, the epoch benchmark |
//!
//! Outputs are deterministic: no hash-map iteration order reaches a file, and every random
//! draw comes from a seeded ChaCha8 generator.

pub mod app;
pub mod autodiff_bench;
pub mod certify;
pub mod checkpoint;
pub mod cli;
pub mod commands;
pub mod config;
pub mod engine;
pub mod error;
pub mod experiment;
pub mod export;
pub mod loss_figure;
pub mod metrics;
pub mod network;
pub mod optim;
pub mod partial;
pub mod progress;
pub mod quickstart;
pub mod starts;
pub mod supervised;
pub mod training;

pub use error::Error;
/// The simulator and the PIL runner, for the programs [`app::ProblemApp`] builds.
pub use firmware_sim;
/// The host plumbing, with the registry of problem types ([`host_support::problems`]).
pub use host_support;

//! # host-support
//!
//! The host plumbing that the trainer (`host-trainer`) and the simulator (`firmware-sim`)
//! share, so that neither depends on the other for it: every output is written
//! atomically, state files have one format and one reader, guards refuse work that
//! cannot fit, and figures have one style.
//!
//! | module | what it holds |
//! |---|---|
//! | [`atomic`] | atomic file writes (temporary file, `fsync`, rename), used by every output |
//! | [`states`] | the initial-state CSV format, its streaming reader, reproducible sampling |
//! | [`guard`] | the run-directory lock, output-over-input refusal, memory estimates, quoting |
//! | [`figure`] | PNG line and band figures in the house style (embedded font, fixed palette) |
//! | [`float_serde`] | JSON serde for f64 that may be NaN or infinite |
//! | [`args`] | command-line value types both binaries accept (`--solver`) |
//! | [`cli_fuzz`] | the command-line fuzz harness of both binaries' tests (issue 25) |
//! | [`alloc_counter`] | the counting global allocator (peak heap) |
//! | [`problems`] | [`problems::HostProblem`]: the built-in problems and those a user's crate registers |
//! | [`process`] | process set-up shared by the binaries (SIGPIPE) |
//! | [`hash`] | SHA-256 of input files, as `sha256sum` prints it |
//! | [`work`] | the process's counted work (the fuzz test's bound on a run) |
//!
//! Errors are typed per module ([`atomic::WriteError`], [`states::StatesError`],
//! [`guard::GuardError`], [`figure::PlotError`]); the binaries decide the exit codes.

pub mod alloc_counter;
pub mod args;
pub mod atomic;
pub mod cli_fuzz;
pub mod figure;
pub mod float_serde;
pub mod guard;
pub mod hash;
pub mod problems;
pub mod process;
pub mod states;
pub mod work;

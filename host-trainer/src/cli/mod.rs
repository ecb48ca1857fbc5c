//! The command line: argument structs (clap derive) that turn flags into overrides of the
//! library's configuration ([`crate::config`]).
//!
//! Flags that are omitted take the training presets ([`crate::config::preset()`]) and
//! controller-core's problem constants. [`TrainArgs::resolve`] applies the flags to
//! [`TrainConfig::preset`] and validates them with messages that name the flag; the
//! result is a [`TrainConfig`] that records every resolved value.
//!
//! Every check that can fail on user input produces a [`Error::Usage`] that names the
//! flag, the value, the requirement and what to do; `main` turns it into exit code 2.
//!
//! Subcommands: `train`, `grad`, `eval`, `optimal`, `certify`, `bench`, `sample`, `export`, `experiment` and
//! `quickstart`; their bodies are in [`crate::commands`], [`crate::experiment`] and
//! [`crate::quickstart`], and [`crate::app`] dispatches to them.
//!
//! | module | the flags of |
//! |---|---|
//! | `problem` | `--problem` and the problem's constants |
//! | `train` | `train`: network, solver, gradient, optimisation, run |
//! | `tools` | `grad`, `eval`, `optimal`, `bench`, `sample`, `export` |
//! | `certify` | `certify` |
//! | `experiment` | `experiment` |
//! | `quickstart` | `quickstart` |
//! | `validate` | checks of single values, with messages that name the flag |

mod certify;
mod experiment;
mod problem;
mod quickstart;
#[cfg(test)]
mod tests;
mod tools;
mod train;
mod validate;

use std::ffi::OsString;

use clap::error::ErrorKind;
use clap::{Parser, Subcommand, ValueEnum};
use serde::{Deserialize, Serialize};

use crate::config::*;
use crate::error::Error;
pub use certify::{CertifyArgs, DEFAULT_CERTIFY_TOL};
pub use experiment::{
    ExperimentArgs, ExperimentKind, DEFAULT_MAX_HEAP_GIB, DEFAULT_REFERENCE_STATES,
};
pub use host_support::args::{BlobElement, SolverMethod};
pub use problem::{constants_help, read_constants, ProblemArgs, ProblemChoice};
pub use quickstart::QuickstartArgs;
pub use tools::{BenchArgs, BenchPreset, EvalArgs, ExportArgs, GradArgs, OptimalArgs, SampleArgs};
pub use train::{GradientArgs, NetworkArgs, SolverArgs, SolverOverrides, TrainArgs};
pub(crate) use validate::count_limit;

/// Learning-rate schedule.
#[derive(ValueEnum, Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SchedulerKind {
    /// Keep the learning rate fixed.
    Constant,
    /// Multiply the learning rate by --plateau-factor when the training loss stops improving.
    Plateau,
    /// Cosine annealing from --lr to --min-lr over the run.
    Cosine,
    /// Cosine annealing restarted at --lr after cycles of --restart-period, then
    /// --restart-mult times as long, … (SGDR).
    WarmRestarts,
}

// ---------------------------------------------------------------------------------------
// Argument structs
// ---------------------------------------------------------------------------------------

/// Top-level command line.
#[derive(Parser, Debug)]
#[command(
    name = "host-trainer",
    version,
    about = "Train optimal feedback controllers (neural value function, control = fixed point of a projected gradient-ascent map on the Hamiltonian) and export them for Cortex-M.",
    long_about = "Train optimal feedback controllers with Jacobian-free backpropagation.\n\n\
        The controller is u(t, z) = fixed point of T(u) = Π_U(u + α ∇_u H(t, z, ∇_z φ(t, z), u)), \
        where φ is a neural value function trained end to end on the trajectory cost of the \
        problem (docs/problems.md). Omitted flags take the presets (the paper's, except where docs/RESULTS.md section 8 found better: see --mode, --scheduler, --epochs).\n\n\
        Exit codes: 0 success, 1 runtime failure, 2 bad flags or bad input files.",
    after_help = "Examples:\n  host-trainer train --problem quadrotor --out runs/quad\n  host-trainer train --problem bicycles --bicycles 20 --out runs/b20\n  host-trainer sample --problem bicycles --count 100 --seed 1 --out states.csv"
)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
// Parsed once per process: the size difference between the variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(Subcommand, Debug)]
pub enum Command {
    /// Train a controller; writes metrics.csv, summary.json, weights.json, controller.blob
    /// and figures/loss.png to --out.
    Train(TrainArgs),
    /// Compute the loss gradient of trained weights on a set of states (for checking the
    /// gradient modes against each other).
    Grad(GradArgs),
    /// Evaluate trained weights: closed-loop trajectory cost of each state of a states file.
    Eval(EvalArgs),
    /// Solve the open-loop optimal control problem from each state of a states file (the
    /// reference the learned controller is compared with).
    Optimal(OptimalArgs),
    /// Measure the speed of the training kernels on this machine.
    Bench(BenchArgs),
    /// Draw initial states from the problem's initial distribution into a states file.
    Sample(SampleArgs),
    /// Write a controller blob from trained weights (weights.json, or another blob) with
    /// f32, f16 or int8 weights.
    #[command(
        after_help = "Examples:\n  host-trainer export --weights runs/quad/weights.json --element f16 --out quad_f16.blob\n  host-trainer export --blob runs/quad/controller.blob --element int8 --out quad_i8.blob\n\nCheck the result with `firmware-sim inspect --blob FILE` and `firmware-sim simulate`."
    )]
    Export(ExportArgs),
    /// Certify a controller's optimality gap over its problem's initial distribution: N
    /// fresh states, closed-loop cost against the multi-start optimum, and the binomial
    /// bound ε of the fraction above R (docs/certify.md).
    #[command(
        after_help = "Examples:\n  host-trainer certify --weights runs/quad/weights.json --ratio 1.02 --out cert/quad\n  host-trainer certify --blob runs/quad/controller.blob --count 200 --ratio 1.05 --confidence 0.999 --out cert/quad-f32\n\nExit codes: 0 (the statement is printed), 1 when --max-epsilon is given and ε exceeds it, 2 for bad flags or input files."
    )]
    Certify(CertifyArgs),
    /// Run an experiment (several seeds and gradient modes, figures and result tables);
    /// rerun the same command to resume it.
    Experiment(ExperimentArgs),
    /// The whole pipeline on the quadrotor preset: train with JFB, export, simulate the
    /// blob nominally and with a 10% heavier plant, and summarize.
    Quickstart(QuickstartArgs),
}

// ---------------------------------------------------------------------------------------
// Entry point
// ---------------------------------------------------------------------------------------

/// Parses `args`; `Ok(None)` when help or the version was printed.
pub fn parse_from<I, T>(args: I) -> Result<Option<Cli>, Error>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let args: Vec<OsString> = args.into_iter().map(Into::into).collect();
    let echoed: Vec<String> = args
        .iter()
        .map(|a| a.to_string_lossy().into_owned())
        .collect();
    match Cli::try_parse_from(args) {
        Ok(cli) => Ok(Some(cli)),
        Err(e) => parse_error(
            e,
            &echoed,
            "train, grad, eval, optimal, certify, bench, sample, export, experiment, quickstart",
        )
        .map(|()| None),
    }
}

/// A clap error as this program reports it: help and the version are printed and are
/// not errors (`Ok`); a missing subcommand prints the help and is a usage error; every
/// other error is clap's message (without its `error: ` prefix, values echoed at most 80
/// characters long).
pub fn parse_error(e: clap::Error, echoed: &[String], subcommands: &str) -> Result<(), Error> {
    match e.kind() {
        ErrorKind::DisplayHelp | ErrorKind::DisplayVersion => {
            // A closed stdout (e.g. `| head`) is not worth an error.
            let _ = e.print();
            Ok(())
        }
        ErrorKind::DisplayHelpOnMissingArgumentOrSubcommand => {
            let _ = e.print();
            Err(Error::Usage(format!(
                "no subcommand given; choose one of {subcommands} (see --help)"
            )))
        }
        _ => {
            let text = e.render().to_string();
            let text = text.trim_end();
            let text = text.strip_prefix("error: ").unwrap_or(text);
            Err(Error::Usage(host_support::guard::shorten_echoed_args(
                text, echoed,
            )))
        }
    }
}

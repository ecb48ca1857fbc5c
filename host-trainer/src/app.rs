//! The `host-trainer` program: parse the command line, run the subcommand.
//!
//! This is the one place that knows every subcommand's body; [`crate::cli`] only defines
//! and resolves the flags, so neither imports the other in a circle.

use std::ffi::OsString;

use crate::cli::Command;
use crate::commands;
use crate::error::Error;

/// Parses the process arguments and runs the command (called by the binary).
pub fn main() -> Result<(), Error> {
    main_from(std::env::args_os())
}

/// Parses `args` (the first is the program name) and runs the command.
///
/// `--help` and `--version` print to stdout and succeed; every parse error becomes a
/// [`Error::Usage`] carrying clap's message (without its `error: ` prefix, which the
/// binary adds).
pub fn main_from<I, T>(args: I) -> Result<(), Error>
where
    I: IntoIterator<Item = T>,
    T: Into<OsString> + Clone,
{
    let cli = crate::cli::parse_from(args)?;
    match cli {
        Some(cli) => dispatch(cli.command),
        None => Ok(()),
    }
}

/// Runs one subcommand.
pub fn dispatch(command: Command) -> Result<(), Error> {
    match command {
        Command::Train(a) => commands::run_train(a),
        Command::Grad(a) => commands::run_grad(a),
        Command::Eval(a) => commands::run_eval(a),
        Command::Optimal(a) => commands::run_optimal(a),
        Command::Bench(a) if a.autodiff => crate::autodiff_bench::run_autodiff_bench(&a),
        Command::Bench(a) => commands::run_bench(a),
        Command::Sample(a) => commands::run_sample(a),
        Command::Export(a) => commands::run_export(a),
        Command::Experiment(a) => crate::experiment::run_experiment(a),
        Command::Quickstart(a) => crate::quickstart::quickstart(&a),
    }
}

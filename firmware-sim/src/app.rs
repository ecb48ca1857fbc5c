//! The `firmware-sim` program: parse the command line ([`crate::cli`]), run the command
//! ([`crate::commands`]).

use clap::Parser;

use crate::cli::{Cli, Command};
use crate::commands;
use crate::error::Error;

/// Parses the process arguments and runs the command.
pub fn main() -> Result<(), Error> {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            use clap::error::ErrorKind;
            if matches!(e.kind(), ErrorKind::DisplayHelp | ErrorKind::DisplayVersion) {
                print!("{e}");
                return Ok(());
            }
            let msg = e.to_string();
            // At most 80 characters of a value echoed (issue 25, minor).
            let args: Vec<String> = std::env::args_os()
                .map(|a| a.to_string_lossy().into_owned())
                .collect();
            return Err(Error::usage(host_support::guard::shorten_echoed_args(
                msg.trim_start_matches("error: ").trim_end(),
                &args,
            )));
        }
    };
    match cli.command {
        Command::Simulate(a) => commands::simulate(&a).map(|_| ()),
        Command::Inspect(a) => commands::inspect(&a),
        Command::Pil(a) => commands::run_pil(&a).map(|_| ()),
        Command::Quickstart(a) => commands::quickstart(&a),
    }
}

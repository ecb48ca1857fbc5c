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
        Command::Certify(a) => crate::certify::run_certify(&a).map(drop),
        Command::Bench(a) if a.autodiff => crate::autodiff_bench::run_autodiff_bench(&a),
        Command::Bench(a) => commands::run_bench(a),
        Command::Sample(a) => commands::run_sample(a),
        Command::Export(a) => commands::run_export(a),
        Command::Experiment(a) => crate::experiment::run_experiment(a),
        Command::Quickstart(a) => crate::quickstart::quickstart(&a),
    }
}

// ---------------------------------------------------------------------------------------
// The entry point of a user's problem
// ---------------------------------------------------------------------------------------

/// The subcommands of a problem's own program ([`ProblemApp`]).
// Parsed once per process: the size difference between the variants costs nothing.
#[allow(clippy::large_enum_variant)]
#[derive(clap::Subcommand, Debug)]
pub enum ProblemCommand {
    /// Train a controller; writes metrics.csv, summary.json, weights.json, controller.blob
    /// and figures/loss.png to --out.
    Train(crate::cli::TrainArgs),
    /// Compute the loss gradient of trained weights on a set of states.
    Grad(crate::cli::GradArgs),
    /// Evaluate trained weights: closed-loop trajectory cost of each state of a states file.
    Eval(crate::cli::EvalArgs),
    /// Solve the open-loop optimal control problem from each state of a states file.
    Optimal(crate::cli::OptimalArgs),
    /// Certify a controller's optimality gap over the problem's initial distribution
    /// (docs/certify.md): writes certificate.json, per_state.csv and figures/ratio.png.
    Certify(crate::cli::CertifyArgs),
    /// Draw initial states from the problem's initial distribution into a states file.
    Sample(crate::cli::SampleArgs),
    /// Write a controller blob from trained weights with f32, f16 or int8 weights.
    Export(crate::cli::ExportArgs),
    /// Closed-loop simulation of a blob's controller (f32, as on the target) against the
    /// problem's plant (f64), under a scenario.
    Simulate(firmware_sim::cli::SimulateArgs),
    /// Print a blob's header (problem, network, solver, provenance).
    Inspect(firmware_sim::cli::InspectArgs),
    /// Build the blob into the Cortex-M4F image, run it under QEMU and compare it with the
    /// host simulation; report instructions per step, flash, RAM and stack.
    Pil(firmware_sim::cli::PilArgs),
}

/// The command line of a problem's own program.
#[derive(clap::Parser, Debug)]
pub struct ProblemCli {
    /// What to do.
    #[command(subcommand)]
    pub command: ProblemCommand,
}

/// The tools for one problem type of a user's crate: `train`, `grad`, `eval`,
/// `optimal`, `certify`, `sample`, `export`, `simulate`, `inspect` and `pil`, with `--problem`
/// set to it and its constants read from `--constants FILE.json` (docs/extending.md).
///
/// ```no_run
/// # struct MyProblem;
/// # impl host_support::problems::ProblemType for MyProblem {
/// #     type F64 = controller_core::Quadrotor<f64>;
/// #     type F32 = controller_core::Quadrotor<f32>;
/// # }
/// fn main() -> std::process::ExitCode {
///     host_trainer::app::ProblemApp::new::<MyProblem>().run()
/// }
/// ```
#[derive(Debug, Clone)]
pub struct ProblemApp {
    entry: host_support::problems::ProblemEntry,
    registered: Result<(), host_support::problems::RegisterError>,
    preset: Option<crate::config::Preset>,
    firmware: Option<(&'static str, &'static str)>,
}

impl ProblemApp {
    /// The program for problem type `T` (registered here for the whole process).
    pub fn new<T: host_support::problems::ProblemType>() -> Self {
        Self {
            entry: host_support::problems::ProblemEntry::of::<T>(),
            registered: host_support::problems::register::<T>(),
            preset: None,
            firmware: None,
        }
    }

    /// What `train` does with no other flag (default:
    /// [`crate::config::registered_default`]).
    pub fn preset(mut self, preset: crate::config::Preset) -> Self {
        self.preset = Some(preset);
        self
    }

    /// The crate directory and the problem type (a path generic over the scalar, e.g.
    /// `pendulum_example::PendulumProblem`) that `pil` builds its images with: the
    /// defaults of its `--problem-crate` and `--problem-type`
    /// ([`problem_main!`](crate::problem_main) passes the calling crate's directory).
    pub fn firmware(mut self, crate_dir: &'static str, problem_type: &'static str) -> Self {
        self.firmware = Some((crate_dir, problem_type));
        self
    }

    /// Parses the process arguments, runs the command, prints an error as one
    /// `error: …` line; exit code 0, 1 (the work failed) or 2 (bad flags or input).
    pub fn run(self) -> std::process::ExitCode {
        host_support::process::restore_default_sigpipe();
        let result = self.run_from(std::env::args_os());
        // The counted work, for the command-line fuzz test (only when it asks).
        host_support::work::report();
        match result {
            Ok(()) => std::process::ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("error: {e}");
                std::process::ExitCode::from(e.exit_code())
            }
        }
    }

    /// [`ProblemApp::run`] on `args` (the first is the program name), returning the error.
    pub fn run_from<I, T>(self, args: I) -> Result<(), Error>
    where
        I: IntoIterator<Item = T>,
        T: Into<std::ffi::OsString> + Clone,
    {
        use clap::{CommandFactory, FromArgMatches};
        self.registered.clone().map_err(|e| {
            Error::Usage(format!("this program's problem cannot be registered: {e}"))
        })?;
        if let Some(p) = &self.preset {
            crate::config::register_preset(self.entry.id, p.clone());
        }
        let args: Vec<std::ffi::OsString> = args.into_iter().map(Into::into).collect();
        let echoed: Vec<String> = args
            .iter()
            .map(|a| a.to_string_lossy().into_owned())
            .collect();
        let name = self.entry.name;
        let constants = crate::cli::constants_help(&self.entry);
        let mut command = ProblemCli::command()
            .name(name)
            .about(format!(
                "Train, export, simulate and run on the target an optimal feedback controller for the {name} problem (id {})",
                self.entry.id
            ))
            .after_help(constants.clone());
        for sub in ["train", "optimal", "sample"] {
            let constants = constants.clone();
            command = command.mut_subcommand(sub, |c| {
                c.mut_arg("problem", |a| a.default_value(name).required(false))
                    .after_help(constants)
            });
        }
        // The epochs' default is this problem's preset, not the built-in ones that the
        // flag's own help names.
        let preset = self
            .preset
            .clone()
            .unwrap_or_else(crate::config::registered_default);
        let epochs_help = format!(
            "Number of epochs (one pass over the training set = one Adam step with the default training-set size). [default: {} for the {name} problem (its preset)]",
            preset.epochs
        );
        command = command.mut_subcommand("train", |c| c.mut_arg("epochs", |a| a.help(epochs_help)));
        if let Some((dir, ty)) = self.firmware {
            command = command.mut_subcommand("pil", |c| {
                c.mut_arg("problem_crate", |a| a.default_value(dir))
                    .mut_arg("problem_type", |a| a.default_value(ty))
            });
        }
        let matches =
            match command.try_get_matches_from(args) {
                Ok(m) => m,
                Err(e) => return crate::cli::parse_error(
                    e,
                    &echoed,
                    "train, grad, eval, optimal, certify, sample, export, simulate, inspect, pil",
                ),
            };
        let cli =
            ProblemCli::from_arg_matches(&matches).map_err(|e| Error::Usage(e.to_string()))?;
        match cli.command {
            ProblemCommand::Train(a) => commands::run_train(a),
            ProblemCommand::Grad(a) => commands::run_grad(a),
            ProblemCommand::Eval(a) => commands::run_eval(a),
            ProblemCommand::Optimal(a) => commands::run_optimal(a),
            ProblemCommand::Certify(a) => crate::certify::run_certify(&a).map(drop),
            ProblemCommand::Sample(a) => commands::run_sample(a),
            ProblemCommand::Export(a) => commands::run_export(a),
            ProblemCommand::Simulate(a) => Ok(firmware_sim::commands::simulate(&a).map(drop)?),
            ProblemCommand::Inspect(a) => Ok(firmware_sim::commands::inspect(&a)?),
            ProblemCommand::Pil(a) => Ok(firmware_sim::commands::run_pil(&a).map(drop)?),
        }
    }
}

/// `fn main` of a problem's own program: [`ProblemApp`] for the problem type, and the
/// counting allocator that the training summary's peak-heap figure reads. Optional:
/// `preset = EXPR` ([`ProblemApp::preset`]) and `firmware = PATH`, the library's problem
/// type generic over the scalar, which `pil` builds into the images with the calling
/// crate ([`ProblemApp::firmware`]).
///
/// ```text
/// host_trainer::problem_main!(
///     Pendulum,
///     preset = pendulum_example::tools::preset(),
///     firmware = pendulum_example::PendulumProblem,
/// );
/// ```
#[macro_export]
macro_rules! problem_main {
    ($problem:ty $(, preset = $preset:expr)? $(, firmware = $firmware:path)? $(,)?) => {
        #[global_allocator]
        static ALLOC: $crate::host_support::alloc_counter::CountingAlloc =
            $crate::host_support::alloc_counter::CountingAlloc;
        fn main() -> ::std::process::ExitCode {
            let app = $crate::app::ProblemApp::new::<$problem>();
            $(let app = app.preset($preset);)?
            $(let app = app.firmware(env!("CARGO_MANIFEST_DIR"), stringify!($firmware));)?
            app.run()
        }
    };
}

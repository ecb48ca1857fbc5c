//! The `firmware-sim` command line: the flags of `simulate`, `inspect`, `pil` and
//! `quickstart` (clap derive). The commands' bodies are [`crate::commands`];
//! [`crate::app`] parses and dispatches.

use std::path::PathBuf;

use clap::{Args, Parser, Subcommand, ValueEnum};
use host_support::args::SolverMethod;
use host_support::problems::HostProblem;

use crate::error::Error;
use crate::scenario::{MismatchParameter, Scenario};

/// Software- and processor-in-the-loop checks of exported controllers.
#[derive(Debug, Parser)]
#[command(name = "firmware-sim", version, about, long_about = None)]
pub struct Cli {
    /// What to do.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Closed-loop simulation of a blob's controller (f32, as on the target) against the
    /// problem's plant (f64), under a scenario.
    Simulate(SimulateArgs),
    /// Print a blob's header (problem, network, solver, provenance).
    Inspect(InspectArgs),
    /// Build the blob into the Cortex-M4F image, run it under QEMU and compare it with the
    /// host simulation; report instructions per step, flash, RAM and stack.
    Pil(PilArgs),
    /// The whole pipeline on the quadrotor preset: train with JFB, export, simulate the
    /// blob nominally and with a 10% heavier plant, and summarize.
    Quickstart(QuickstartArgs),
}

/// `quickstart` arguments.
#[derive(Debug, Args)]
pub struct QuickstartArgs {
    /// Output directory (train/, states.csv, sil-nominal/, sil-mismatch/).
    #[arg(long, default_value = "runs/quickstart")]
    pub out: PathBuf,
    /// Training epochs (the paper's preset: 600).
    #[arg(long, default_value_t = 600)]
    pub epochs: u64,
    /// Initial states simulated.
    #[arg(long, default_value_t = 100)]
    pub samples: usize,
    /// Training seed.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Fresh states of the closing certificate (`host-trainer certify`, into --out's
    /// certificate/); 0 leaves it out.
    #[arg(long, value_name = "N", default_value_t = 200)]
    pub certify_count: usize,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Which scenario, on the command line.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, ValueEnum)]
pub enum ScenarioKind {
    /// The training discretization exactly.
    #[default]
    Nominal,
    /// RK4 plant with sub-steps (`--substeps`).
    Rk4,
    /// Gaussian measurement noise (`--sigma`, `--noise-seed`).
    Noise,
    /// Constant unmodelled accelerations (`--accel`, `--torque`).
    Disturbance,
    /// A plant constant off by a fraction (`--parameter`, `--fraction`).
    Mismatch,
    /// Tighter actuator limits (`--fraction` of the bounds, `--limit` for unbounded).
    Saturation,
}

/// Scenario parameters. Each belongs to one scenario (two for `--fraction`); a flag of
/// another scenario than the one chosen is refused rather than ignored.
#[derive(Debug, Clone, Args, Default)]
pub struct ScenarioArgs {
    /// Test condition of the closed loop.
    #[arg(long, value_enum, default_value_t = ScenarioKind::Nominal)]
    pub scenario: ScenarioKind,
    /// rk4: RK4 sub-steps per control step. [default: 8]
    #[arg(long)]
    pub substeps: Option<u32>,
    /// noise: standard deviation of the measurement noise, per state coordinate.
    /// [default: 0.01]
    #[arg(long, allow_negative_numbers = true)]
    pub sigma: Option<f64>,
    /// noise: seed of the noise sequence. [default: 0]
    #[arg(long)]
    pub noise_seed: Option<u64>,
    /// disturbance: constant linear acceleration on the problem's linear channels
    /// (quadrotor: vx and vy; bicycles: every speed). [default: 0.05]
    #[arg(long, allow_negative_numbers = true)]
    pub accel: Option<f64>,
    /// disturbance: constant angular acceleration on the problem's angular channels
    /// (quadrotor: every angular rate; bicycles: every heading rate). [default: 0]
    #[arg(long, allow_negative_numbers = true)]
    pub torque: Option<f64>,
    /// mismatch: which plant constant is off, by its name in the problem record (mass,
    /// gravity: quadrotor; wheelbase: bicycles; any real constant of a registered
    /// problem). Default: mass for the quadrotor, wheelbase for the bicycles.
    #[arg(long, value_name = "CONSTANT")]
    pub parameter: Option<MismatchParameter>,
    /// mismatch: relative error of the plant constant (0.1 = 10% more) [default: 0.1];
    /// saturation: bounded controls are clipped to this fraction of their bounds
    /// [default: 0.8].
    #[arg(long, allow_negative_numbers = true)]
    pub fraction: Option<f64>,
    /// saturation: |u_j| limit for unbounded controls (the quadrotor). [default: 1]
    #[arg(long, allow_negative_numbers = true)]
    pub limit: Option<f64>,
}

impl ScenarioArgs {
    /// The flags given that `scenario` does not take (issue 25, minor: `--sigma` with
    /// the nominal scenario was ignored).
    fn foreign_flags(&self) -> Vec<&'static str> {
        use ScenarioKind as K;
        let k = self.scenario;
        let given = [
            ("--substeps", self.substeps.is_some(), k == K::Rk4),
            ("--sigma", self.sigma.is_some(), k == K::Noise),
            ("--noise-seed", self.noise_seed.is_some(), k == K::Noise),
            ("--accel", self.accel.is_some(), k == K::Disturbance),
            ("--torque", self.torque.is_some(), k == K::Disturbance),
            ("--parameter", self.parameter.is_some(), k == K::Mismatch),
            (
                "--fraction",
                self.fraction.is_some(),
                matches!(k, K::Mismatch | K::Saturation),
            ),
            ("--limit", self.limit.is_some(), k == K::Saturation),
        ];
        given
            .iter()
            .filter(|(_, present, applies)| *present && !applies)
            .map(|(flag, _, _)| *flag)
            .collect()
    }

    /// The scenario for `model`, validated.
    pub fn resolve(&self, model: &HostProblem<f64>) -> Result<Scenario, Error> {
        let foreign = self.foreign_flags();
        if !foreign.is_empty() {
            let name = self
                .scenario
                .to_possible_value()
                .map(|v| v.get_name().to_owned())
                .unwrap_or_default();
            return Err(Error::usage(format!(
                "{} {} not apply to --scenario {name}; remove {} or choose the scenario {} belong{} to (see --help)",
                foreign.join(", "),
                if foreign.len() == 1 { "does" } else { "do" },
                if foreign.len() == 1 { "it" } else { "them" },
                if foreign.len() == 1 { "it" } else { "they" },
                if foreign.len() == 1 { "s" } else { "" },
            )));
        }
        let s = match self.scenario {
            ScenarioKind::Nominal => Scenario::Nominal,
            ScenarioKind::Rk4 => Scenario::Rk4 {
                substeps: self.substeps.unwrap_or(8),
            },
            ScenarioKind::Noise => Scenario::Noise {
                sigma: self.sigma.unwrap_or(0.01),
                seed: self.noise_seed.unwrap_or(0),
            },
            ScenarioKind::Disturbance => Scenario::Disturbance {
                accel: self.accel.unwrap_or(0.05),
                torque: self.torque.unwrap_or(0.0),
            },
            ScenarioKind::Mismatch => Scenario::Mismatch {
                parameter: match self.parameter.or_else(|| MismatchParameter::default_for(model)) {
                    Some(p) => p,
                    None => {
                        return Err(Error::usage(format!(
                            "--scenario mismatch needs --parameter NAME for the {} problem: the name of one of its real constants",
                            model.name()
                        )))
                    }
                },
                fraction: self.fraction.unwrap_or(0.1),
            },
            ScenarioKind::Saturation => Scenario::Saturation {
                fraction: self.fraction.unwrap_or(0.8),
                limit: self.limit.unwrap_or(1.0),
            },
        };
        s.validate(model)?;
        Ok(s)
    }
}

/// A count or size flag inside its limit of controller-core's "Command-line counts"
/// ([`controller_core::limits::STATE_COUNT`], …), with a message that names the flag
/// and the range (exit code 2). Every count and size flag of `firmware-sim` passes one.
pub fn count_flag<T: Copy + std::fmt::Display + TryInto<u64>>(
    flag: &str,
    limit: &controller_core::limits::Limit,
    v: T,
) -> Result<T, Error> {
    let as_f64 = v.try_into().map_or(f64::INFINITY, |x: u64| x as f64);
    limit.check(as_f64).map(|_| v).map_err(|_| {
        Error::usage(format!(
            "--{flag} {v} is not valid: {} must be between {} and {} ({}); omit --{flag} to use the default",
            limit.what, limit.min, limit.max, limit.reason
        ))
    })
}

/// `simulate` arguments.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// The controller blob (`controller.blob` of a training run).
    #[arg(long)]
    pub blob: PathBuf,
    /// Initial states, one per row (header z0,z1,…); per-state results keep the order.
    #[arg(long, conflicts_with = "samples")]
    pub states: Option<PathBuf>,
    /// Or: this many initial states drawn from the problem's initial distribution.
    #[arg(long)]
    pub samples: Option<usize>,
    /// Seed of the drawn initial states.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Scenario.
    #[command(flatten)]
    pub scenario: ScenarioArgs,
    /// Iteration of the controller's fixed-point solve: gradient (u ← T(u), what the
    /// trainer uses by default) or newton (`Controller::set_method(Method::Newton)`: the
    /// same stopping residual in a few iterations where ∇²_uu H is diagonal, as for the
    /// bicycles; the gradient iteration elsewhere). The blob does not record it.
    #[arg(long, value_enum, default_value = "gradient")]
    pub solver: SolverMethod,
    /// Output directory (report.json, per_state.csv, trajectories.csv, figures/).
    #[arg(long)]
    pub out: PathBuf,
    /// Print nothing but errors.
    #[arg(long)]
    pub quiet: bool,
}

/// `inspect` arguments.
#[derive(Debug, Args)]
pub struct InspectArgs {
    /// The controller blob.
    #[arg(long)]
    pub blob: PathBuf,
    /// Print the header as JSON instead of text.
    #[arg(long)]
    pub json: bool,
}

/// `pil` arguments.
#[derive(Debug, Args)]
pub struct PilArgs {
    /// The controller blob.
    #[arg(long)]
    pub blob: PathBuf,
    /// Initial state: row `--index` of this CSV (default: the mean of the problem's
    /// initial distribution).
    #[arg(long)]
    pub states: Option<PathBuf>,
    /// Row of `--states` to run.
    #[arg(long, default_value_t = 0)]
    pub index: usize,
    /// Control steps to run (default: the problem's nt).
    #[arg(long)]
    pub steps: Option<usize>,
    /// Largest accepted relative difference between the target's and the host's
    /// states, max over steps of ‖z_pil − z_sil‖∞ / max(1, ‖z_sil‖∞), with the solver
    /// converged to f32 precision on both sides (the firmware's reference pass).
    #[arg(long, default_value_t = 1e-4)]
    pub tolerance: f64,
    /// QEMU time limit in seconds.
    #[arg(long, default_value_t = 300)]
    pub timeout: u64,
    /// Fixed-point method compiled into the image (and its host twin): gradient or
    /// newton (see `simulate --solver`).
    #[arg(long, value_enum, default_value = "gradient")]
    pub solver: SolverMethod,
    /// Output directory (pil.json, pil.log).
    #[arg(long)]
    pub out: PathBuf,
    /// Cargo target directory of the three images (the measurement image, its host
    /// twin and the minimal image; default OUT/build). Give several runs the same one
    /// to compile the dependencies once: only the image crates, which embed the blob,
    /// are rebuilt.
    #[arg(long, value_name = "DIR")]
    pub build_dir: Option<PathBuf>,
    /// Cargo opt-level of the minimal image (`firmware-sim/lean`): "s" (its profile's,
    /// for size), or 0–3 or "z". The controller's code is generic, so it takes this
    /// level; 2 trades flash for instructions (the 20-bicycle int8 controller: 119.5 KB
    /// and 298 k instructions a step at 2, 101.7 KB and 314 k at "s"). Recorded in
    /// pil.json as `lean.opt_level`.
    #[arg(long, value_name = "LEVEL", default_value = "s",
          value_parser = ["0", "1", "2", "3", "s", "z"])]
    pub lean_opt_level: String,
    /// A problem type of your own crate (`--problem-crate`, `--problem-type`).
    #[command(flatten)]
    pub problem: crate::pil::ProblemCrateArgs,
}

//! `host-trainer quickstart`: the whole pipeline in one command, on the quadrotor
//! preset. It trains with JFB, exports the f32 blob, simulates it on fresh initial states
//! nominally and with a 10 % heavier plant (through the `firmware-sim` library), and
//! prints a summary. It lives here because this crate has both the trainer and the
//! simulator; `firmware-sim quickstart` runs this command.

use std::path::PathBuf;

use clap::Args;
use controller_core::Problem;
use firmware_sim::cli::{load_blob, simulate, ScenarioArgs, ScenarioKind, SimulateArgs};
use firmware_sim::report::Report;
use firmware_sim::scenario::MismatchParameter;
use host_support::args::SolverMethod;
use host_support::states::{sample_states, write_states};

use crate::error::CliError;

/// `quickstart` arguments.
#[derive(Debug, Args, Clone)]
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
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}
/// `quickstart`: train, export, simulate, summarize.
pub fn quickstart(args: &QuickstartArgs) -> Result<(), CliError> {
    use crate::cli::{parse_from, Command as TrainCommand};
    // Checked before the training, which takes minutes.
    if args.samples == 0 {
        return Err(CliError::usage(
            "--samples 0 is not valid: the simulations need at least 1 initial state; omit --samples to use the default",
        ));
    }
    let train_dir = args.out.join("train");
    let epochs = args.epochs.to_string();
    let seed = args.seed.to_string();
    let train_argv = [
        "host-trainer",
        "train",
        "--problem",
        "quadrotor",
        "--mode",
        "jfb",
        "--epochs",
        &epochs,
        "--seed",
        &seed,
        "--val-every",
        "10",
        "--out",
    ];
    let mut argv: Vec<std::ffi::OsString> = train_argv.iter().map(Into::into).collect();
    argv.push(train_dir.clone().into_os_string());
    if args.quiet {
        argv.push("--quiet".into());
    }
    let Some(cli) = parse_from(argv)? else {
        return Ok(());
    };
    let TrainCommand::Train(train_args) = cli.command else {
        return Err(CliError::runtime(
            "internal: the quickstart did not build a train command",
        ));
    };
    println!(
        "1/3 training the quadrotor preset with JFB ({} epochs) into {}",
        args.epochs,
        train_dir.display()
    );
    crate::commands::run_train(train_args)?;

    let blob = train_dir.join(crate::metrics::BLOB_FILE);
    let states_path = args.out.join("states.csv");
    let loaded = load_blob(&blob)?;
    let controller = loaded.controller().map_err(firmware_sim::Error::from)?;
    let model = controller.header().problem;
    let n = model.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    model
        .initial_mean(&mut mean)
        .map_err(firmware_sim::Error::from)?;
    model
        .initial_std(&mut std)
        .map_err(firmware_sim::Error::from)?;
    let states = sample_states(&mean, &std, args.samples, args.seed.wrapping_add(1_000))
        .map_err(firmware_sim::Error::from)?;
    write_states(&states_path, &states)?;

    let sim = |kind: ScenarioKind, dir: &str| -> Result<Report, CliError> {
        let scenario = ScenarioArgs {
            scenario: kind,
            parameter: Some(MismatchParameter::Mass),
            fraction: Some(0.1),
            ..ScenarioArgs::default()
        };
        Ok(simulate(&SimulateArgs {
            blob: blob.clone(),
            states: Some(states_path.clone()),
            samples: None,
            seed: 0,
            scenario,
            solver: SolverMethod::Gradient,
            out: args.out.join(dir),
            quiet: true,
        })?)
    };
    println!(
        "2/3 simulating the exported f32 controller on {} initial states",
        args.samples
    );
    let nominal = sim(ScenarioKind::Nominal, "sil-nominal")?;
    println!("3/3 simulating with a 10% heavier plant (mismatch)");
    let mismatch = sim(ScenarioKind::Mismatch, "sil-mismatch")?;
    println!();
    println!("summary ({} initial states)", args.samples);
    for (name, r) in [("nominal", &nominal), ("mass +10%", &mismatch)] {
        println!(
            "  {name:<10} cost {:>9.4} mean  target error {:.4} mean, {:.4} max  controller latency {:.1} µs median, {:.1} µs max",
            r.cost.mean,
            r.target_error.mean,
            r.target_error.max,
            r.latency_ns.median as f64 / 1e3,
            r.latency_ns.max as f64 / 1e3
        );
    }
    println!(
        "outputs: {}/train (metrics.csv, controller.blob, figures/loss.png), sil-nominal/ and sil-mismatch/ (report.json, figures/quadrotor.png)",
        args.out.display()
    );
    Ok(())
}

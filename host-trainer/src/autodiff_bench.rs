//! `host-trainer bench --autodiff`: each preset's epoch with its hand-written derivatives
//! against the same epoch with every derivative from forward-mode automatic
//! differentiation ([`crate::engine::bench::bench_autodiff`]).

use crate::cli::{BenchArgs, BenchPreset};
use crate::config::{ProblemConfig, TrainConfig};
use crate::engine::bench::{bench_autodiff, BenchSettings};
use crate::error::Error;
use crate::training::Setup;

/// Times every `--presets` preset (its batch, solve, gradient mode and products; B = 5
/// and one timed epoch with `--quick`, else 3 of each, interleaved) and prints one line
/// per preset, `autodiff NAME: X s per epoch hand-written, Y s with automatic
/// differentiation (R×); …`; writes the figures as JSON to `--out` when given.
pub fn run_autodiff_bench(args: &BenchArgs) -> Result<(), Error> {
    let mut json = Vec::new();
    for &preset in &args.presets {
        let (name, problem) = match preset {
            BenchPreset::Quadrotor => ("quadrotor", ProblemConfig::default_quadrotor()),
            BenchPreset::Bicycles5 => ("5 bicycles", ProblemConfig::default_bicycles(5)),
            BenchPreset::Bicycles20 => ("20 bicycles", ProblemConfig::default_bicycles(20)),
        };
        let mut config = TrainConfig::preset(problem);
        if let Some(p) = args.precision {
            config.gradient.precision = p;
        }
        let setup = Setup::new(&config)?;
        let settings = BenchSettings {
            batch: if args.quick { 5 } else { config.training.batch },
            epochs: if args.quick { 1 } else { 3 },
            init: config.network.init,
            ..BenchSettings::quadrotor_preset()
        };
        let Some(model) = setup.model.built_in() else {
            return Err(Error::usage(
                "bench --autodiff compares the built-in problems' hand-written derivatives; a registered problem has none here",
            ));
        };
        let report = bench_autodiff(
            model,
            setup.shape,
            &settings,
            setup.engine_config(setup.mode),
        )?;
        println!("{}", report.line(name));
        json.push(serde_json::json!({
            "preset": name,
            "precision": config.gradient.precision.name(),
            "batch": settings.batch,
            "epochs": report.epochs,
            "hand_written_seconds": report.hand_seconds,
            "autodiff_seconds": report.autodiff_seconds,
            "ratio": report.ratio(),
            "gradient_difference": report.gradient_difference,
            "loss_difference": report.loss_difference,
        }));
    }
    if let Some(out) = &args.out {
        host_support::atomic::write_json_atomic(out, &json)?;
    }
    Ok(())
}

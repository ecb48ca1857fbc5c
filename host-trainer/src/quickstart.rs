//! `host-trainer quickstart`: the whole pipeline in one command, on the quadrotor
//! preset. It trains with JFB, exports the f32 blob, simulates it on fresh initial states
//! nominally and with a 10 % heavier plant (through the `firmware-sim` library), prints a
//! summary, and ends with the blob's gap to the open-loop optimum on those states and a
//! short certificate ([`crate::certify`]) on fresh ones. It lives here because this crate has both the trainer and the
//! simulator; `firmware-sim quickstart` runs this command.

use firmware_sim::cli::{ScenarioArgs, ScenarioKind, SimulateArgs};
use firmware_sim::commands::simulate;
use firmware_sim::report::Report;
use firmware_sim::scenario::MismatchParameter;
use host_support::args::SolverMethod;
use host_support::states::write_states;

use crate::cli::QuickstartArgs;
use crate::config::{GradMode, ProblemConfig, TrainConfig};
use crate::error::Error;

/// `quickstart`: train, export, simulate, summarize.
pub fn quickstart(args: &QuickstartArgs) -> Result<(), Error> {
    // Checked before the training, which takes minutes.
    if args.samples == 0 {
        return Err(Error::usage(
            "--samples 0 is not valid: the simulations need at least 1 initial state; omit --samples to use the default",
        ));
    }
    crate::cli::count_limit(
        "samples",
        &controller_core::limits::STATE_COUNT,
        args.samples,
    )?;
    crate::cli::count_limit("epochs", &controller_core::limits::EPOCHS, args.epochs)?;
    if args.certify_count > 0 {
        crate::cli::count_limit(
            "certify-count",
            &controller_core::limits::STATE_COUNT,
            args.certify_count,
        )?;
    }
    let train_dir = args.out.join("train");
    let config = TrainConfig::preset(ProblemConfig::default_quadrotor())
        .with_mode(GradMode::Jfb)
        .with_epochs(args.epochs)
        .with_seed(args.seed)
        .validate()?;
    // Every output after the training, checked before it (a file named sil-nominal was
    // found only after the 600 epochs).
    let model = config.problem.to_model();
    host_support::guard::check_output_file("out", &args.out.join("states.csv"))?;
    let files = firmware_sim::commands::simulation_files(&model);
    let names: Vec<&str> = files.iter().map(String::as_str).collect();
    for dir in ["sil-nominal", "sil-mismatch"] {
        host_support::guard::check_output_dir("out", &args.out.join(dir), &names)?;
    }
    if args.certify_count > 0 {
        host_support::guard::check_output_dir(
            "out",
            &args.out.join("certificate"),
            &crate::certify::OUTPUT_FILES,
        )?;
    }
    // The two simulations' outputs and the states file, against the free space, before
    // the training (`--samples 1e7` trained, wrote 1.4 GB of states, then was refused by
    // simulate's own estimate).
    let per_simulation = firmware_sim::commands::simulation_disk_estimate(&model, args.samples);
    let states_bytes = host_support::guard::f64_bytes(&[
        args.samples,
        controller_core::Problem::state_dim(&model),
        3,
    ]);
    host_support::guard::check_disk(
        &args.out,
        &format!("--samples {}", args.samples),
        per_simulation
            .and_then(|b| b.checked_mul(2))
            .zip(states_bytes)
            .and_then(|(a, b)| a.checked_add(b)),
        "simulate fewer states (--samples), or choose an --out on a file system with more room",
    )?;
    host_support::guard::check_memory(
        &format!("--samples {}", args.samples),
        host_support::guard::f64_bytes(&[
            args.samples,
            controller_core::Problem::state_dim(&model),
        ]),
        "simulate fewer states (--samples)",
    )?;
    println!(
        "1/3 training the quadrotor preset with JFB ({} epochs) into {}",
        args.epochs,
        train_dir.display()
    );
    // Issue 25 item 14 (a): a quickstart killed after its first checkpoint was told to
    // "add --resume", which quickstart did not have.
    let finished = [
        crate::metrics::SUMMARY_FILE,
        crate::metrics::WEIGHTS_FILE,
        crate::metrics::BLOB_FILE,
    ]
    .iter()
    .all(|f| train_dir.join(f).is_file());
    let done = args.resume
        && finished
        && crate::checkpoint::Checkpoint::<TrainConfig>::load_for_resume(
            &train_dir,
            &config,
            TrainConfig::RESUME_MAY_DIFFER,
        )
        .is_ok_and(|c| c.epoch >= config.training.epochs);
    if done {
        println!(
            "    {} holds a finished training; not training again",
            train_dir.display()
        );
    } else {
        crate::commands::train_into(&config, &train_dir, args.resume, args.quiet)?;
    }

    let blob = train_dir.join(crate::metrics::BLOB_FILE);
    let states_path = args.out.join("states.csv");
    // The same draws as `sample --problem quadrotor --seed <seed + 1000>`.
    let states = config
        .problem
        .sample(args.samples, args.seed.wrapping_add(1_000))?;
    write_states(&states_path, &states)?;

    let sim = |kind: ScenarioKind, dir: &str| -> Result<Report, Error> {
        let mismatch = kind == ScenarioKind::Mismatch;
        let scenario = ScenarioArgs {
            scenario: kind,
            parameter: mismatch.then(MismatchParameter::mass),
            fraction: mismatch.then_some(0.1),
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
    gap_and_certificate(args, &blob, &states)?;
    println!(
        "outputs: {}/train (metrics.csv, controller.blob, figures/loss.png), sil-nominal/ and sil-mismatch/ (report.json, figures/quadrotor.png), certificate/ (certificate.json, per_state.csv, figures/ratio.png)",
        args.out.display()
    );
    Ok(())
}

/// R of the quickstart's certificate.
pub const QUICKSTART_RATIO: f64 = 1.05;
/// Its confidence 1 − β.
pub const QUICKSTART_CONFIDENCE: f64 = 0.999;

/// The blob's gap to the optimum on the simulated states, then the certificate on
/// `--certify-count` fresh ones.
fn gap_and_certificate(
    args: &QuickstartArgs,
    blob: &std::path::Path,
    states: &host_support::states::StateSet,
) -> Result<(), Error> {
    use crate::certify::{gap_on_states, tally, OptimumSettings};
    use crate::engine::optimal::OpenLoopSettings;
    let settings = OptimumSettings {
        open_loop: OpenLoopSettings {
            tolerance: crate::cli::DEFAULT_CERTIFY_TOL,
            max_iter: crate::config::DEFAULT_OPTIMAL_MAX_ITERS,
            ..OpenLoopSettings::default()
        },
        perturbed: 0,
        perturb_scale: 0.3,
        seed: args.seed,
    };
    let records = gap_on_states(blob, states, &settings)?;
    let t = tally(&records, QUICKSTART_RATIO, 1.0 - QUICKSTART_CONFIDENCE)?;
    let (worst_state, worst) = t.worst.first().copied().unwrap_or((0, f64::NAN));
    println!(
        "  gap to the optimum on these {} states: closed-loop cost / optimum {:.4} mean, {:.4} worst (state {worst_state}); {} of them above {QUICKSTART_RATIO}",
        records.len(),
        t.mean_ratio,
        worst,
        t.failures
    );
    if args.certify_count == 0 {
        return Ok(());
    }
    println!(
        "  certifying the controller on {} fresh states (host-trainer certify --blob {} --count {} --ratio {QUICKSTART_RATIO} --confidence {QUICKSTART_CONFIDENCE})",
        args.certify_count,
        blob.display(),
        args.certify_count
    );
    // Always a new certificate: a resumed quickstart may have trained another blob, whose
    // certificate --resume would refuse to continue.
    let out = args.out.join("certificate");
    for f in crate::certify::outputs(&out) {
        match std::fs::remove_file(&f) {
            Err(e) if e.kind() != std::io::ErrorKind::NotFound => {
                return Err(Error::runtime(format!(
                    "cannot remove the previous certificate's {}: {e}",
                    f.display()
                )))
            }
            _ => {}
        }
    }
    crate::certify::certify(&crate::cli::CertifyArgs {
        weights: None,
        blob: Some(blob.to_path_buf()),
        count: args.certify_count,
        ratio: QUICKSTART_RATIO,
        confidence: QUICKSTART_CONFIDENCE,
        max_epsilon: None,
        seed: args.seed,
        perturbed: settings.perturbed,
        perturb_scale: settings.perturb_scale,
        tol: settings.open_loop.tolerance,
        max_iters: settings.open_loop.max_iter,
        solver: SolverMethod::Gradient,
        threads: 0,
        out,
        resume: false,
        quiet: true,
    })?;
    Ok(())
}

//! The swarm's own program (`src/bin/quadrotor-swarm.rs`, `host_trainer::problem_main!`):
//! every tool for a problem this workspace does not know, from the user's crate, with
//! N and nt from a constants file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use controller_core::record::RecordedProblem;
use quadrotor_swarm_example::Swarm;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_quadrotor-swarm"))
        .args(args)
        .output()
        .expect("the program starts")
}

fn ok(args: &[&str]) -> String {
    let o = run(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(o.status.success(), "{args:?} failed: {err}");
    String::from_utf8_lossy(&o.stdout).into_owned() + &err
}

fn mean_cost(csv: &Path) -> f64 {
    let text = std::fs::read_to_string(csv).unwrap();
    let costs: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    costs.iter().sum::<f64>() / costs.len() as f64
}

/// Two quadrotors, 20 steps: the defaults otherwise.
fn constants(dir: &Path) -> PathBuf {
    let mut c: serde_json::Map<String, serde_json::Value> =
        <Swarm<f64> as RecordedProblem<f64>>::CONSTANTS
            .iter()
            .map(|c| (c.name.to_owned(), serde_json::json!(c.default)))
            .collect();
    c.insert("count".into(), serde_json::json!(2));
    c.insert("steps".into(), serde_json::json!(20));
    let path = dir.join("constants.json");
    std::fs::write(&path, serde_json::to_string(&c).unwrap()).unwrap();
    path
}

#[test]
fn every_tool_runs_for_the_swarm_from_its_own_crate() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let file = constants(dir.path());
    let file = file.to_str().unwrap();
    ok(&[
        "sample",
        "--constants",
        file,
        "--count",
        "4",
        "--seed",
        "5",
        "--out",
        &d("held_out.csv"),
    ]);
    let header = std::fs::read_to_string(d("held_out.csv")).unwrap();
    assert!(
        header.starts_with("z0,") && header.lines().next().unwrap().ends_with(",z23"),
        "n = 24"
    );
    ok(&[
        "train",
        "--constants",
        file,
        "--epochs",
        "3",
        "--width",
        "16",
        "--depth",
        "2",
        "--alpha",
        "1",
        "--batch",
        "8",
        "--val-size",
        "4",
        "--quiet",
        "--out",
        &d("run"),
    ]);
    let weights = d("run/weights.json");
    ok(&[
        "eval",
        "--weights",
        &weights,
        "--states",
        &d("held_out.csv"),
        "--out",
        &d("eval.csv"),
    ]);
    ok(&[
        "optimal",
        "--constants",
        file,
        "--states",
        &d("held_out.csv"),
        "--max-iters",
        "200",
        "--out",
        &d("optimal.csv"),
    ]);
    let (learned, optimum) = (
        mean_cost(Path::new(&d("eval.csv"))),
        mean_cost(Path::new(&d("optimal.csv"))),
    );
    assert!(
        learned.is_finite() && optimum.is_finite() && optimum <= learned,
        "the open-loop optimum {optimum} is below a 3-epoch controller's {learned}"
    );
    ok(&[
        "export",
        "--weights",
        &weights,
        "--element",
        "f16",
        "--out",
        &d("swarm_f16.blob"),
    ]);
    let inspect = ok(&["inspect", "--blob", &d("swarm_f16.blob")]);
    assert!(
        inspect.contains("quadrotor_swarm") && inspect.contains("1025"),
        "{inspect}"
    );

    let simulate = |name: &str, extra: &[&str]| -> f64 {
        let (blob, states, out) = (d("run/controller.blob"), d("held_out.csv"), d(name));
        let mut args = vec![
            "simulate", "--blob", &blob, "--states", &states, "--quiet", "--out", &out,
        ];
        args.extend(extra);
        ok(&args);
        let report: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(name).join("report.json")).unwrap(),
        )
        .unwrap();
        report["cost"]["mean"].as_f64().unwrap()
    };
    let nominal = simulate("sim", &[]);
    assert!(
        (nominal - learned).abs() <= 1e-3 * learned,
        "the f32 controller's closed loop {nominal} is not the trainer's f64 evaluation {learned}"
    );
    assert!(dir.path().join("sim/figures/quadrotor_swarm.png").exists());
    let heavier = simulate(
        "sim_mass",
        &[
            "--scenario",
            "mismatch",
            "--parameter",
            "mass",
            "--fraction",
            "0.2",
        ],
    );
    assert!(heavier != nominal, "a 20 % heavier swarm changes the cost");
    let wind = simulate("sim_wind", &["--scenario", "disturbance", "--accel", "0.3"]);
    assert!(wind != nominal, "wind on every quadrotor changes the cost");
}

#[test]
fn train_help_gives_this_problems_preset_epochs() {
    let help = ok(&["train", "--help"]);
    let epochs = quadrotor_swarm_example::train::program_preset().epochs;
    assert!(
        help.contains(&format!(
            "[default: {epochs} for the quadrotor_swarm problem"
        )),
        "{help}"
    );
}

/// A missing states file points at this program's own `sample` (it said `host-trainer
/// sample`, which cannot draw the swarm's states).
#[test]
fn a_missing_states_file_points_at_this_programs_sample() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("o.csv");
    let o = run(&[
        "optimal",
        "--states",
        dir.path().join("none.csv").to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    let err = String::from_utf8_lossy(&o.stderr);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("`quadrotor-swarm sample`"), "{err}");
}

/// The swarm declares its agents as blocks (`Problem::value_blocks`): `--value-network
/// shared` trains one ψ of 12 + 1 inputs for every quadrotor, and the blob it exports
/// is read back as shared over N blocks and flies.
#[test]
fn the_agents_share_one_value_network_on_request() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let file = constants(dir.path());
    let file = file.to_str().unwrap();
    ok(&[
        "sample",
        "--constants",
        file,
        "--count",
        "3",
        "--seed",
        "5",
        "--out",
        &d("s.csv"),
    ]);
    ok(&[
        "train",
        "--constants",
        file,
        "--epochs",
        "2",
        "--width",
        "8",
        "--depth",
        "2",
        "--alpha",
        "1",
        "--batch",
        "4",
        "--val-size",
        "2",
        "--value-network",
        "shared",
        "--quiet",
        "--out",
        &d("run"),
    ]);
    let weights: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(d("run/weights.json")).unwrap()).unwrap();
    assert_eq!(
        weights["header"]["network"]["input_dim"],
        serde_json::json!(13),
        "the weights give ψ the 12 states of one quadrotor and t"
    );
    let inspect = ok(&["inspect", "--blob", &d("run/controller.blob")]);
    assert!(
        inspect.contains("over each of the problem's 2 blocks of 12 states"),
        "{inspect}"
    );
    ok(&[
        "eval",
        "--weights",
        &d("run/weights.json"),
        "--states",
        &d("s.csv"),
        "--out",
        &d("eval.csv"),
    ]);
    ok(&[
        "simulate",
        "--blob",
        &d("run/controller.blob"),
        "--states",
        &d("s.csv"),
        "--quiet",
        "--out",
        &d("sim"),
    ]);
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("sim/report.json")).unwrap())
            .unwrap();
    let (flown, evaluated) = (
        report["cost"]["mean"].as_f64().unwrap(),
        mean_cost(Path::new(&d("eval.csv"))),
    );
    assert!(
        (flown - evaluated).abs() <= 1e-3 * evaluated,
        "the shared f32 controller's closed loop {flown} is not the trainer's evaluation {evaluated}"
    );
}

/// A run whose constants file gives the value priors at 0 (what their absence stands
/// for) writes the record of the problem without them, as `Swarm::to_record` does and a
/// run without the file does: one problem, one record, and blobs of runs without a
/// prior keep the bytes they had before the priors existed.
#[test]
fn constants_at_their_absent_value_are_left_out_of_the_record() {
    use controller_core::blob::{AlignedBytes, Blob};
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let file = constants(dir.path());
    let given: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&file).unwrap()).unwrap();
    assert_eq!(given["riccati_prior"], serde_json::json!(0.0));
    assert_eq!(given["value_prior_time"], serde_json::json!(0.0));
    let train = |constants: Option<&str>, out: &str| {
        let mut args = vec!["train", "--epochs", "1", "--width", "8", "--depth", "2"];
        args.extend(["--batch", "4", "--val-size", "2", "--quiet", "--out", out]);
        if let Some(c) = constants {
            args.extend(["--constants", c]);
        }
        ok(&args);
        AlignedBytes::from(std::fs::read(dir.path().join(out).join("controller.blob")).unwrap())
    };
    let with_file = train(Some(file.to_str().unwrap()), &d("file"));
    let blob = Blob::decode(&with_file).unwrap();
    let swarm = Swarm::<f64> {
        count: 2,
        steps: 20,
        ..Swarm::default()
    };
    assert_eq!(blob.header().problem, swarm.to_record().unwrap());
    assert_eq!(blob.header().problem.get("riccati_prior"), None);
    let defaults = train(None, &d("defaults"));
    assert_eq!(
        Blob::decode(&defaults).unwrap().header().problem,
        Swarm::<f64>::default().to_record().unwrap()
    );
}

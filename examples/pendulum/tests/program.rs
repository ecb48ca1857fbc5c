//! The pendulum's own program (`src/bin/pendulum.rs`, ten lines over
//! `host_trainer::problem_main!`): every tool for a problem that this workspace does
//! not know, from the user's crate, and the refusals of a bad constants file.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use controller_core::record::RecordedProblem;
use pendulum_example::Pendulum;

fn program() -> Command {
    Command::new(env!("CARGO_BIN_EXE_pendulum"))
}

fn run(args: &[&str]) -> Output {
    program().args(args).output().expect("the program starts")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

fn ok(args: &[&str]) -> Output {
    let o = run(args);
    assert!(
        o.status.success(),
        "{args:?} failed: {}{}",
        stdout(&o),
        stderr(&o)
    );
    o
}

/// Every constant of the pendulum at its default, as a JSON object.
fn defaults() -> serde_json::Map<String, serde_json::Value> {
    <Pendulum<f64> as RecordedProblem<f64>>::CONSTANTS
        .iter()
        .map(|c| (c.name.to_owned(), serde_json::json!(c.default)))
        .collect()
}

fn write_json(dir: &Path, name: &str, text: &str) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, text).unwrap();
    path
}

fn mean_cost(csv: &Path) -> f64 {
    let text = std::fs::read_to_string(csv).unwrap();
    let costs: Vec<f64> = text
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert!(!costs.is_empty());
    costs.iter().sum::<f64>() / costs.len() as f64
}

#[test]
fn help_lists_every_constant_with_its_default() {
    let help = stdout(&ok(&["train", "--help"]));
    for c in <Pendulum<f64> as RecordedProblem<f64>>::CONSTANTS {
        let line = help
            .lines()
            .find(|l| l.trim_start().starts_with(&format!("{} ", c.name)))
            .unwrap_or_else(|| panic!("--help does not list {}:\n{help}", c.name));
        assert!(
            line.contains(&format!("default {}", c.default)),
            "{line:?} does not give the default {}",
            c.default
        );
    }
    assert!(help.contains("--constants"), "{help}");
}

#[test]
fn a_bad_constants_file_is_refused_with_the_constant_and_its_domain() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("states.csv");
    let sample = |file: &Path| {
        run(&[
            "sample",
            "--constants",
            file.to_str().unwrap(),
            "--count",
            "3",
            "--seed",
            "0",
            "--out",
            out.to_str().unwrap(),
        ])
    };
    let mut missing = defaults();
    missing.remove("damping");
    let mut unknown = defaults();
    unknown.insert("friction".into(), serde_json::json!(0.1));
    let mut outside = defaults();
    outside.insert("horizon".into(), serde_json::json!(-1.0));
    let mut fractional = defaults();
    fractional.insert("steps".into(), serde_json::json!(60.5));
    let cases = [
        (
            "missing",
            serde_json::to_string(&missing).unwrap(),
            vec!["`damping`", "missing", "domain"],
        ),
        (
            "unknown",
            serde_json::to_string(&unknown).unwrap(),
            vec!["`friction`", "not a constant", "gravity_over_length"],
        ),
        (
            "outside",
            serde_json::to_string(&outside).unwrap(),
            vec!["`horizon`", "-1", "domain"],
        ),
        (
            "fractional",
            serde_json::to_string(&fractional).unwrap(),
            vec!["`steps`", "whole number"],
        ),
        (
            "not json",
            "{\"damping\": ".to_owned(),
            vec!["not a constants file"],
        ),
        (
            "not numbers",
            "{\"damping\": \"a lot\"}".to_owned(),
            vec!["not a constants file"],
        ),
        (
            "twice",
            "{\"damping\": 0.1, \"damping\": 0.2}".to_owned(),
            vec!["constant `damping` appears twice"],
        ),
    ];
    for (what, text, needles) in cases {
        let file = write_json(
            dir.path(),
            &format!("{}.json", what.replace(' ', "_")),
            &text,
        );
        let o = sample(&file);
        let msg = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{what}: {msg}");
        assert!(msg.starts_with("error: "), "{what}: {msg}");
        assert!(!msg.contains("panicked"), "{what}: {msg}");
        for needle in needles {
            assert!(msg.contains(needle), "{what}: {needle:?} not in {msg}");
        }
        assert!(!out.exists(), "{what}: an output was written");
    }
    // The built-in problems' constant flags are not the pendulum's.
    let o = run(&[
        "sample",
        "--mass",
        "2",
        "--count",
        "3",
        "--seed",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--mass"), "{}", stderr(&o));
}

/// sample → train → eval → optimal → export → simulate (three scenarios) → inspect,
/// with non-default constants from a file: the blob carries them, and the f32
/// controller under simulation scores as the trainer's f64 evaluation does.
#[test]
fn every_tool_runs_for_the_pendulum_from_its_own_crate() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let mut constants = defaults();
    constants.insert("damping".into(), serde_json::json!(0.25));
    constants.insert("steps".into(), serde_json::json!(30));
    let file = write_json(
        dir.path(),
        "constants.json",
        &serde_json::to_string(&constants).unwrap(),
    );
    let file = file.to_str().unwrap();

    ok(&[
        "sample",
        "--constants",
        file,
        "--count",
        "8",
        "--seed",
        "11",
        "--out",
        &d("held_out.csv"),
    ]);
    ok(&[
        "train",
        "--constants",
        file,
        "--epochs",
        "30",
        "--width",
        "16",
        "--depth",
        "2",
        "--batch",
        "32",
        "--val-size",
        "16",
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
        "--out",
        &d("optimal.csv"),
    ]);
    let (learned, optimum) = (
        mean_cost(Path::new(&d("eval.csv"))),
        mean_cost(Path::new(&d("optimal.csv"))),
    );
    assert!(
        learned.is_finite() && optimum.is_finite() && optimum <= learned * (1.0 + 1e-6),
        "the open-loop optimum {optimum} is below every feedback controller's cost {learned}"
    );

    // certify, with no code of the pendulum's: the f64 law and the f32 blob, each on 6
    // fresh states; the closed-loop costs are eval's and the optima optimal's on the
    // certificate's own states.csv.
    for (flag, controller, name) in [
        ("--weights", weights.clone(), "cert_f64"),
        ("--blob", d("run/controller.blob"), "cert_f32"),
    ] {
        let o = ok(&[
            "certify",
            flag,
            &controller,
            "--count",
            "6",
            "--ratio",
            "100",
            "--confidence",
            "0.9",
            "--quiet",
            "--out",
            &d(name),
        ]);
        let line = stdout(&o);
        assert!(
            line.contains("initial distribution of the pendulum") && line.contains("N = 6"),
            "{line}"
        );
        let cert: serde_json::Value = serde_json::from_str(
            &std::fs::read_to_string(dir.path().join(name).join("certificate.json")).unwrap(),
        )
        .unwrap();
        assert_eq!(cert["count"], 6);
        assert_eq!(cert["failures"], 0, "{cert}");
        // k = 0: ε = 1 − β^{1/N}.
        let eps = cert["epsilon"].as_f64().unwrap();
        assert!((eps - (1.0 - 0.1f64.powf(1.0 / 6.0))).abs() < 1e-9, "{eps}");
        let rows: Vec<Vec<String>> =
            std::fs::read_to_string(dir.path().join(name).join("per_state.csv"))
                .unwrap()
                .lines()
                .skip(1)
                .map(|l| l.split(',').map(str::to_owned).collect())
                .collect();
        assert_eq!(rows.len(), 6);
        let states = d(&format!("{name}/states.csv"));
        // optimal from the same starts (u = 0 and the f64 law's closed loop).
        ok(&[
            "optimal",
            "--constants",
            file,
            "--states",
            &states,
            "--weights",
            &weights,
            "--perturbed",
            "0",
            "--out",
            &d(&format!("{name}_opt.csv")),
        ]);
        let reference: Vec<f64> = std::fs::read_to_string(d(&format!("{name}_opt.csv")))
            .unwrap()
            .lines()
            .skip(1)
            .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
            .collect();
        for (row, r) in rows.iter().zip(&reference) {
            let (closed, optimum): (f64, f64) = (row[1].parse().unwrap(), row[2].parse().unwrap());
            assert!(
                (optimum - r).abs() <= 1e-7 * r.abs(),
                "optimum {optimum} vs optimal's {r}"
            );
            assert!(
                closed >= optimum * (1.0 - 1e-9),
                "{closed} below the optimum {optimum}"
            );
        }
        if flag == "--weights" {
            ok(&[
                "eval",
                "--weights",
                &weights,
                "--states",
                &states,
                "--out",
                &d("cert_eval.csv"),
            ]);
            let eval: Vec<f64> = std::fs::read_to_string(d("cert_eval.csv"))
                .unwrap()
                .lines()
                .skip(1)
                .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
                .collect();
            for (row, e) in rows.iter().zip(&eval) {
                let closed: f64 = row[1].parse().unwrap();
                assert!(
                    (closed - e).abs() <= 1e-12 * e.abs(),
                    "closed loop {closed} vs eval {e}"
                );
            }
        }
    }

    ok(&[
        "export",
        "--weights",
        &weights,
        "--element",
        "f16",
        "--out",
        &d("pendulum_f16.blob"),
    ]);
    let inspect = stdout(&ok(&["inspect", "--blob", &d("pendulum_f16.blob")]));
    assert!(inspect.contains("pendulum"), "{inspect}");
    assert!(inspect.contains("1024"), "{inspect}");
    assert!(
        inspect.contains("0.25"),
        "the blob carries damping = 0.25: {inspect}"
    );

    let simulate = |name: &str, extra: &[&str]| -> serde_json::Value {
        let (blob, states, out) = (d("run/controller.blob"), d("held_out.csv"), d(name));
        let mut args = vec![
            "simulate", "--blob", &blob, "--states", &states, "--quiet", "--out", &out,
        ];
        args.extend(extra);
        ok(&args);
        let report = std::fs::read_to_string(dir.path().join(name).join("report.json")).unwrap();
        serde_json::from_str(&report).unwrap()
    };
    let nominal = simulate("sim_nominal", &[]);
    let sim_cost = nominal["cost"]["mean"].as_f64().unwrap();
    assert!(
        (sim_cost - learned).abs() <= 1e-3 * learned,
        "the f32 controller's closed-loop cost {sim_cost} is not the trainer's f64 evaluation {learned}"
    );
    assert!(dir.path().join("sim_nominal/figures/pendulum.png").exists());

    let heavier = simulate(
        "sim_mismatch",
        &[
            "--scenario",
            "mismatch",
            "--parameter",
            "gain",
            "--fraction",
            "-0.3",
        ],
    );
    assert_eq!(heavier["scenario"]["parameter"], "gain");
    let weaker = heavier["cost"]["mean"].as_f64().unwrap();
    assert!(
        weaker != sim_cost,
        "a 30 % weaker actuator changes the cost"
    );

    let pushed = simulate(
        "sim_disturbance",
        &[
            "--scenario",
            "disturbance",
            "--accel",
            "0",
            "--torque",
            "0.5",
        ],
    );
    let disturbed = pushed["cost"]["mean"].as_f64().unwrap();
    assert!(disturbed != sim_cost, "a torque on ω changes the cost");

    // A constant the problem does not have, and the built-in default that does not apply.
    let o = run(&[
        "simulate",
        "--blob",
        &d("run/controller.blob"),
        "--samples",
        "2",
        "--scenario",
        "mismatch",
        "--parameter",
        "mass",
        "--out",
        &d("sim_bad"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(
        stderr(&o).contains("mass") && stderr(&o).contains("gain"),
        "{}",
        stderr(&o)
    );
    let o = run(&[
        "simulate",
        "--blob",
        &d("run/controller.blob"),
        "--samples",
        "2",
        "--scenario",
        "mismatch",
        "--out",
        &d("sim_bad"),
    ]);
    assert_eq!(o.status.code(), Some(2), "{}", stderr(&o));
    assert!(stderr(&o).contains("--parameter"), "{}", stderr(&o));
}

/// docs/extending.md's tutorial with a shorter budget: the preset, cut to 150 of its
/// 800 epochs, reaches 1.03 × the multi-start open-loop optimum on 100 held-out states
/// (the full preset measures 1.001× on 200; docs/extending.md, section 8).
#[test]
fn the_tutorial_preset_comes_within_3_percent_of_the_optimum() {
    let dir = tempfile::tempdir().unwrap();
    let d = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    ok(&[
        "sample",
        "--count",
        "100",
        "--seed",
        "12345",
        "--out",
        &d("held_out.csv"),
    ]);
    ok(&["train", "--epochs", "150", "--quiet", "--out", &d("run")]);
    ok(&[
        "eval",
        "--weights",
        &d("run/weights.json"),
        "--states",
        &d("held_out.csv"),
        "--out",
        &d("eval.csv"),
    ]);
    ok(&[
        "optimal",
        "--states",
        &d("held_out.csv"),
        "--out",
        &d("optimal.csv"),
    ]);
    let learned = mean_cost(Path::new(&d("eval.csv")));
    let optimum = mean_cost(Path::new(&d("optimal.csv")));
    let ratio = learned / optimum;
    assert!(
        (1.0 - 1e-6..=1.03).contains(&ratio),
        "closed loop {learned} against the optimum {optimum}: {ratio}×"
    );
}

/// `examples/pendulum/constants.json`, the template docs/extending.md starts from, gives
/// every constant at its default, and the program reads it.
#[test]
fn the_committed_constants_file_gives_the_defaults() {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/constants.json");
    let file: serde_json::Map<String, serde_json::Value> =
        serde_json::from_str(&std::fs::read_to_string(path).unwrap()).unwrap();
    let defaults = defaults();
    assert_eq!(file.len(), defaults.len());
    for (name, value) in &defaults {
        assert_eq!(file[name].as_f64(), value.as_f64(), "{name}");
    }
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.csv");
    ok(&[
        "sample",
        "--constants",
        path,
        "--count",
        "2",
        "--seed",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
}

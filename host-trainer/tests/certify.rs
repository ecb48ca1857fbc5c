//! `host-trainer certify`: a controller trained for a few epochs fails its certificate
//! and a trained one passes it; `--resume` re-evaluates at another R without new work
//! and extends to a larger N; the certificate's states are none of the training or
//! validation states; bad input is a usage error (exit code 2).

use std::path::Path;
use std::process::Command;

fn host_trainer(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(args)
        .output()
        .expect("run host-trainer");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn certificate(dir: &Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("certificate.json")).unwrap()).unwrap()
}

fn rows(path: &Path) -> Vec<String> {
    std::fs::read_to_string(path)
        .unwrap()
        .lines()
        .skip(1)
        .map(str::to_owned)
        .collect()
}

fn repo(path: &str) -> String {
    format!("{}/../{path}", env!("CARGO_MANIFEST_DIR"))
}

/// A quadrotor controller of width 8 trained for 2 epochs (its cost is several times the
/// optimum) fails a certificate at R = 1.02, every state counted; at R = 10⁶ the same
/// states pass, re-evaluated from per_state.csv without new work.
#[test]
fn a_controller_trained_for_two_epochs_fails_and_resume_reevaluates() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_owned();
    let (code, _, err) = host_trainer(&[
        "train",
        "--problem",
        "quadrotor",
        "--epochs",
        "2",
        "--width",
        "8",
        "--batch",
        "8",
        "--val-size",
        "4",
        "--seed",
        "3",
        "--quiet",
        "--out",
        &p("run"),
    ]);
    assert_eq!(code, 0, "{err}");
    let weights = p("run/weights.json");
    let cert = dir.path().join("cert");
    let args = |extra: &[&str]| {
        let count: &[&str] = if extra.contains(&"--count") {
            &[]
        } else {
            &["--count", "6"]
        };
        let mut a = vec![
            "certify",
            "--weights",
            &weights,
            "--confidence",
            "0.9",
            "--max-epsilon",
            "0.5",
            "--quiet",
            "--out",
        ];
        a.push(cert.to_str().unwrap());
        a.extend_from_slice(count);
        if !extra.contains(&"--seed") {
            a.extend_from_slice(&["--seed", "3"]);
        }
        a.extend_from_slice(extra);
        a.iter().map(|s| s.to_string()).collect::<Vec<String>>()
    };
    let run = |extra: &[&str]| {
        let a = args(extra);
        host_trainer(&a.iter().map(String::as_str).collect::<Vec<_>>())
    };
    let (code, stdout, err) = run(&["--ratio", "1.02"]);
    assert_eq!(code, 1, "the certificate fails: {stdout}{err}");
    assert!(err.contains("the certificate fails"), "{err}");
    assert!(stdout.contains("k = 6 failed"), "{stdout}");
    let c = certificate(&cert);
    assert_eq!(c["failures"], 6);
    assert_eq!(c["epsilon"], 1.0);
    assert_eq!(c["passed"], false);
    assert!(c["worst_ratio"].as_f64().unwrap() > 1.02, "{c}");
    assert_eq!(c["inputs"]["controller"], "weights");
    assert!(dir.path().join("cert/figures/ratio.png").is_file());
    let first = rows(&cert.join("per_state.csv"));
    assert_eq!(first.len(), 6);

    // Another R: the same rows, now all passing; ε for k = 0 is 1 − β^{1/N}.
    let (code, stdout, err) = run(&["--ratio", "1e6", "--resume"]);
    assert_eq!(code, 0, "{stdout}{err}");
    let c = certificate(&cert);
    assert_eq!(c["failures"], 0);
    let eps = c["epsilon"].as_f64().unwrap();
    assert!(
        (eps - (1.0 - 0.1f64.powf(1.0 / 6.0))).abs() < 1e-12,
        "{eps}"
    );
    assert_eq!(
        rows(&cert.join("per_state.csv")),
        first,
        "nothing recomputed"
    );

    // A larger N continues the same stream: the first rows are kept.
    let (code, _, err) = run(&["--ratio", "1e6", "--resume", "--count", "8"]);
    assert_eq!(code, 0, "{err}");
    let more = rows(&cert.join("per_state.csv"));
    assert_eq!(more.len(), 8);
    assert_eq!(more[..6], first[..]);
    let states = rows(&cert.join("states.csv"));
    assert_eq!(states.len(), 8);

    // None of them is a training state (seed 3, first epoch's set) or a validation
    // state (the validation seed of 3).
    let salt: u64 = 0x5EED_0000_7A11_DA7E;
    for (seed, what) in [(3u64, "training"), (3 ^ salt, "validation")] {
        let out = p(&format!("{what}.csv"));
        let (code, _, err) = host_trainer(&[
            "sample",
            "--problem",
            "quadrotor",
            "--count",
            "8",
            "--seed",
            &seed.to_string(),
            "--out",
            &out,
        ]);
        assert_eq!(code, 0, "{err}");
        let drawn = rows(Path::new(&out));
        for s in &states {
            assert!(
                !drawn.contains(s),
                "a certificate state is a {what} state: {s}"
            );
        }
    }

    // Other inputs are not resumed.
    let (code, _, err) = run(&["--ratio", "1.02", "--resume", "--seed", "4"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--seed 3, now 4"), "{err}");
    // Without --resume an existing certificate is not overwritten.
    let (code, _, err) = run(&["--ratio", "1.02"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already holds a certificate"), "{err}");
    // A smaller N is refused, and the solved rows stay (it cut them to N before).
    let (code, _, err) = run(&["--ratio", "1e6", "--resume", "--count", "3"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("already holds 8 solved states"), "{err}");
    assert_eq!(rows(&cert.join("per_state.csv")), more);
    // Rows without the inputs they belong to are not silently started over.
    std::fs::remove_file(cert.join("inputs.json")).unwrap();
    let (code, _, err) = run(&["--ratio", "1e6", "--resume", "--count", "8"]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("no inputs.json"), "{err}");
    assert_eq!(rows(&cert.join("per_state.csv")), more);
}

/// The committed trained quadrotor blob (600 epochs, docs/perf/blobs) passes where the
/// two-epoch controller fails, in its deployed f32 arithmetic.
#[test]
fn the_trained_quadrotor_blob_passes() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("cert");
    let (code, stdout, err) = host_trainer(&[
        "certify",
        "--blob",
        &repo("docs/perf/blobs/quadrotor_4x128.blob"),
        "--count",
        "4",
        "--ratio",
        "1.05",
        "--confidence",
        "0.9",
        "--max-epsilon",
        "0.5",
        "--quiet",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{stdout}{err}");
    let c = certificate(&out);
    assert_eq!(c["failures"], 0, "{c}");
    assert_eq!(c["passed"], true);
    assert_eq!(c["inputs"]["arithmetic"], "f32");
    let w = c["worst_ratio"].as_f64().unwrap();
    assert!((1.0..1.05).contains(&w), "{w}");
    assert!(c["largest_start_spread"].as_f64().unwrap() < 1e-9, "{c}");
    // The hash is of the file as `sha256sum` reads it: 64 hex digits.
    let sha = c["inputs"]["controller_sha256"].as_str().unwrap();
    assert!(
        sha.len() == 64 && sha.chars().all(|c| c.is_ascii_hexdigit()),
        "{sha}"
    );
}

#[test]
fn bad_input_is_a_usage_error() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("c");
    let out = out.to_str().unwrap();
    let blob = repo("tests/fixtures/quadrotor_w8.blob");
    let file = dir.path().join("file");
    std::fs::write(&file, "x").unwrap();
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (
            vec!["--blob", &blob, "--count", "0", "--ratio", "1.1"],
            "--count 0",
        ),
        (vec!["--blob", &blob, "--ratio", "0.5"], "--ratio 0.5"),
        (vec!["--blob", &blob, "--ratio", "nan"], "--ratio NaN"),
        (
            vec!["--blob", &blob, "--ratio", "1.1", "--confidence", "1"],
            "--confidence 1",
        ),
        (
            vec!["--blob", &blob, "--ratio", "1.1", "--max-epsilon", "0"],
            "--max-epsilon 0",
        ),
        (
            vec!["--blob", &blob, "--ratio", "1.1", "--tol", "0"],
            "--tol",
        ),
        (vec!["--ratio", "1.1"], "--weights"),
        (
            vec!["--blob", &blob, "--weights", &blob, "--ratio", "1.1"],
            "cannot be used with",
        ),
        (
            vec!["--blob", "/nonexistent.blob", "--ratio", "1.1"],
            "cannot read",
        ),
        (
            vec!["--blob", file.to_str().unwrap(), "--ratio", "1.1"],
            "not a usable controller blob",
        ),
        (vec!["--weights", &blob, "--ratio", "1.1"], "weights.json"),
    ];
    for (extra, needle) in cases {
        let mut args = vec!["certify"];
        args.extend(extra.iter().copied());
        args.extend(["--out", out]);
        let (code, _, err) = host_trainer(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{err}");
    }
    let (code, _, err) = host_trainer(&[
        "certify",
        "--blob",
        &blob,
        "--ratio",
        "1.1",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is a file"), "{err}");
}

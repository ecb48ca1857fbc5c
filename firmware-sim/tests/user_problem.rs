//! `pil --problem-crate DIR --problem-type PATH` (issue 23 item 4) on bad input: a
//! message that names the flag and what is wrong, exit code 2, never a panic. The
//! checks of the crate and of the path's form run before any build; a type that does
//! not exist, and a blob that the named type refuses, are found by the image's build
//! (its generated build script), and reported the same way.
//!
//! The good path (the pendulum of examples/pendulum through all three images under
//! QEMU) is CI's PIL step (`.ci/run`), checked against docs/perf/pil/pendulum_w16.json.

use std::path::{Path, PathBuf};
use std::process::Command;

fn firmware_sim(args: &[&str]) -> (i32, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(args)
        .output()
        .expect("run firmware-sim");
    let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
    assert!(!stderr.contains("panicked"), "a panic: {stderr}");
    (out.status.code().unwrap_or(-1), stderr)
}

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn pendulum_blob() -> String {
    workspace()
        .join("tests/fixtures/pendulum_w16.blob")
        .display()
        .to_string()
}

fn pendulum_crate() -> String {
    workspace().join("examples/pendulum").display().to_string()
}

/// A crate in `dir` with this Cargo.toml body after `[package]` and these files.
fn make_crate(dir: &Path, deps: &str, files: &[(&str, &str)]) -> String {
    std::fs::create_dir_all(dir.join("src")).unwrap();
    std::fs::write(
        dir.join("Cargo.toml"),
        format!("[package]\nname = \"not-a-problem\"\nversion = \"0.1.0\"\nedition = \"2021\"\n\n[workspace]\n\n[dependencies]\n{deps}"),
    )
    .unwrap();
    for (name, text) in files {
        std::fs::write(dir.join(name), text).unwrap();
    }
    dir.display().to_string()
}

/// `pil` with `--problem-crate crate_dir --problem-type ty` into `out`.
fn pil(blob: &str, crate_dir: &str, ty: &str, out: &Path, extra: &[&str]) -> (i32, String) {
    let out = out.display().to_string();
    let mut args = vec![
        "pil",
        "--blob",
        blob,
        "--problem-crate",
        crate_dir,
        "--problem-type",
        ty,
        "--out",
        &out,
    ];
    args.extend(extra);
    firmware_sim(&args)
}

#[test]
fn a_bad_problem_crate_is_refused_before_any_build() {
    let tmp = tempfile::tempdir().unwrap();
    let blob = pendulum_blob();
    let ty = "pendulum_example::PendulumProblem";
    let no_lib = make_crate(
        &tmp.path().join("no-lib"),
        "",
        &[("src/main.rs", "fn main() {}\n")],
    );
    let no_core = make_crate(
        &tmp.path().join("no-core"),
        "",
        &[("src/lib.rs", "//! Nothing.\n")],
    );
    let missing = tmp.path().join("missing").display().to_string();
    let empty_dir = tmp.path().join("empty");
    std::fs::create_dir_all(&empty_dir).unwrap();
    let empty = empty_dir.display().to_string();
    let root = workspace().display().to_string();
    let cases = [
        (missing.as_str(), "No such file or directory"),
        (empty.as_str(), "has no Cargo.toml"),
        (root.as_str(), "a workspace's, not a package's"),
        (no_lib.as_str(), "has no library"),
        (no_core.as_str(), "no dependency on controller-core"),
    ];
    for (dir, expected) in cases {
        let out = tmp.path().join("out");
        let (code, err) = pil(&blob, dir, ty, &out, &[]);
        assert_eq!(code, 2, "{dir}: {err}");
        assert!(
            err.contains("--problem-crate") && err.contains(expected),
            "{dir}: {err}"
        );
        assert!(!out.join("build").exists(), "{dir}: built before the check");
    }
    // One flag without the other is a usage error.
    let out = tmp.path().join("out").display().to_string();
    let (code, err) = firmware_sim(&[
        "pil",
        "--blob",
        &blob,
        "--problem-crate",
        &pendulum_crate(),
        "--out",
        &out,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--problem-type"), "{err}");
}

#[test]
fn a_problem_type_that_is_not_a_type_path_of_the_crate_is_refused_before_any_build() {
    let tmp = tempfile::tempdir().unwrap();
    let (blob, krate) = (pendulum_blob(), pendulum_crate());
    for (ty, expected) in [
        ("PendulumProblem", "is not a type path"),
        (
            "pendulum_example::PendulumProblem<f32>",
            "is not a type path",
        ),
        (
            "pendulum_example::PendulumProblem; fn x() {}",
            "is not a type path",
        ),
        ("pendulum_example::", "is not a type path"),
        ("crate::PendulumProblem", "is not a type path"),
        (
            "other_crate::Problem",
            "must start with the crate's name `pendulum_example`",
        ),
    ] {
        let out = tmp.path().join("out");
        let (code, err) = pil(&blob, &krate, ty, &out, &[]);
        assert_eq!(code, 2, "{ty}: {err}");
        assert!(
            err.contains("--problem-type") && err.contains(expected),
            "{ty}: {err}"
        );
        assert!(!out.join("build").exists(), "{ty}: built before the check");
    }
}

/// The build directory CI's PIL step uses too, so that the images' dependencies are
/// compiled once.
fn shared_build_dir() -> String {
    workspace()
        .join("target/ci-pil/build")
        .display()
        .to_string()
}

#[test]
fn a_missing_type_or_a_blob_the_type_refuses_is_reported_by_the_image_build() {
    let tmp = tempfile::tempdir().unwrap();
    let krate = pendulum_crate();
    let build = shared_build_dir();
    let extra = ["--build-dir", build.as_str()];
    let out = tmp.path().join("out");
    // A type the crate does not have: the compiler's error, named.
    let (code, err) = pil(
        &pendulum_blob(),
        &krate,
        "pendulum_example::NoSuchProblem",
        &out,
        &extra,
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--problem-type pendulum_example::NoSuchProblem")
            && err.contains("is not a problem type the images can be built for")
            && err.contains("NoSuchProblem"),
        "{err}"
    );
    // A function of the crate, not a type.
    let (code, err) = pil(
        &pendulum_blob(),
        &krate,
        "pendulum_example::problem",
        &out,
        &extra,
    );
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is not a problem type"), "{err}");
    // The quadrotor's blob: the pendulum type refuses its record, by id and name.
    let quadrotor = workspace()
        .join("tests/fixtures/quadrotor_w8.blob")
        .display()
        .to_string();
    let (code, err) = pil(
        &quadrotor,
        &krate,
        "pendulum_example::PendulumProblem",
        &out,
        &extra,
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("refuses the blob's record")
            && err.contains("pendulum_example::PendulumProblem")
            && err.contains("quadrotor"),
        "{err}"
    );
    // More steps than the problem's nt (60), which only the image's build knows.
    let (code, err) = pil(
        &pendulum_blob(),
        &krate,
        "pendulum_example::PendulumProblem",
        &out,
        &["--build-dir", build.as_str(), "--steps", "61"],
    );
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("--steps must be between 1 and the problem's nt = 60"),
        "{err}"
    );
}

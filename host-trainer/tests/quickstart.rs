//! `host-trainer quickstart`, the README's first command: it runs as the README gives it,
//! writes what the README lists, and checks its flags before it trains.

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

/// The README's first command, `quickstart`, as the README gives it (its arguments read
/// from the Quick start section) on a smoke budget (2 epochs, 3 states): it succeeds,
/// prints its summary, and writes every file the README lists.
#[test]
fn readme_quickstart_runs_on_a_smoke_budget() {
    let readme =
        std::fs::read_to_string(format!("{}/../README.md", env!("CARGO_MANIFEST_DIR"))).unwrap();
    let line = readme
        .lines()
        .find(|l| l.starts_with("cargo run --release -p host-trainer -- quickstart"))
        .expect("the README's quickstart command");
    let mut args: Vec<String> = line
        .split_once(" -- ")
        .unwrap()
        .1
        .split_whitespace()
        .map(str::to_owned)
        .collect();
    // The README's output directory, replaced by a temporary one.
    let at = args.iter().position(|a| a == "--out").expect("--out");
    let readme_out = args.remove(at + 1);
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("quickstart");
    args.insert(at + 1, out.to_str().unwrap().to_owned());
    args.extend(
        [
            "--epochs",
            "2",
            "--samples",
            "3",
            "--certify-count",
            "3",
            "--quiet",
        ]
        .map(str::to_owned),
    );
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let (code, stdout, err) = host_trainer(&args);
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("summary (3 initial states)"), "{stdout}");
    assert!(stdout.contains("mass +10%"), "{stdout}");
    // It ends with the gap to the optimum on its states and a certificate on fresh ones.
    assert!(
        stdout.contains("gap to the optimum on these 3 states: closed-loop cost / optimum"),
        "{stdout}"
    );
    assert!(
        stdout.contains("certificate: with confidence 1 − 1e-3")
            && stdout.contains("≤ 1.05 × the optimum (N = 3,"),
        "{stdout}"
    );
    // "`quickstart` writes `runs/quickstart/train/` (metrics.csv, …) and …": every
    // `dir/` followed by its parenthesised file list, as written in the README.
    let section = readme
        .split_once("`quickstart` writes ")
        .unwrap()
        .1
        .split("\n\n")
        .next()
        .unwrap()
        .split_whitespace()
        .collect::<Vec<_>>()
        .join(" ");
    let mut checked = 0;
    let mut pending_dirs: Vec<String> = Vec::new();
    let mut rest = section.as_str();
    while let Some(start) = rest.find('`') {
        let after = &rest[start + 1..];
        let Some(end) = after.find('`') else { break };
        let path = &after[..end];
        rest = &after[end + 1..];
        if let Some(sub) = path.strip_prefix(&format!("{readme_out}/")) {
            pending_dirs.push(sub.to_owned());
        }
        let trimmed = rest.trim_start_matches([',', ' ']);
        if let Some(list) = trimmed.strip_prefix('(') {
            let files = &list[..list.find(')').unwrap()];
            for sub in pending_dirs.drain(..) {
                for f in files.split(',').map(str::trim) {
                    let p = out.join(&sub).join(f);
                    assert!(p.is_file(), "{} missing (README lists it)", p.display());
                    checked += 1;
                }
            }
        }
    }
    // train/ has 5 files, each of the two sil-*/ directories 4, certificate/ 4.
    assert_eq!(
        checked, 17,
        "the README's list of quickstart outputs was not parsed"
    );
}

/// Issue 11, defect 6: `quickstart --samples 0` trained for minutes and then failed.
/// It is refused before the training starts: quickly, and with no run directory.
#[test]
fn quickstart_checks_its_flags_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    let (code, _, err) = host_trainer(&[
        "quickstart",
        "--samples",
        "0",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--samples 0"), "{err}");
    // Refused before any work (no wall-clock limit: the counted work is nothing written).
    assert!(!out.exists(), "it wrote {} before refusing", out.display());
}

/// Issue 25 item 14 (a): a quickstart killed after its first checkpoint was told by the
/// rerun to "add --resume", and quickstart had no --resume. Here the training's final
/// outputs are removed after its epoch-2 checkpoint (what a kill leaves), and the rerun
/// with 3 epochs: refused without --resume, finished with it; then --resume once more
/// only simulates.
#[test]
fn item_14a_quickstart_resumes_a_stopped_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    let o = out.to_str().unwrap();
    let base = [
        "quickstart",
        "--out",
        o,
        "--samples",
        "2",
        "--certify-count",
        "2",
        "--quiet",
    ];
    let (code, _, err) = host_trainer(&[&base[..], &["--epochs", "2"]].concat());
    assert_eq!(code, 0, "{err}");
    let train = out.join("train");
    assert!(train.join("checkpoint.json").is_file());
    for f in ["summary.json", "weights.json", "controller.blob"] {
        std::fs::remove_file(train.join(f)).unwrap();
    }
    let (code, _, err) = host_trainer(&[&base[..], &["--epochs", "3"]].concat());
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("--resume"), "{err}");
    let (code, stdout, err) = host_trainer(&[&base[..], &["--epochs", "3", "--resume"]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("summary (2 initial states)"), "{stdout}");
    assert!(train.join("summary.json").is_file());
    let (code, stdout, err) = host_trainer(&[&base[..], &["--epochs", "3", "--resume"]].concat());
    assert_eq!(code, 0, "{err}");
    assert!(stdout.contains("not training again"), "{stdout}");
}

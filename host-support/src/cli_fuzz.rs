//! The command-line fuzz harness that the binaries' tests share (issue 25): every
//! numeric flag of every subcommand, found from the clap definition, with hostile
//! values; each case runs the binary in a sandbox directory and checks what a hostile
//! user may expect — exit code 0, 1 or 2, no panic, no signal, a bounded run, no write
//! outside `--out`, no input file changed.
//!
//! A run is bounded in *counted work*, not seconds: the binary reports the work units it
//! charged ([`crate::work`], the units of controller-core's `limits`) and [`check`]
//! compares them with the caller's limit, so the bound means the same on a loaded
//! machine, a slow runner or under a sanitizer. The watchdog of [`run`] stays, as the
//! guard against a loop that charges nothing (a figure library spinning, a deadlock); a
//! run it kills is a finding too.
//!
//! It is used by `host-trainer/tests/hostile.rs` and `firmware-sim/tests/cli.rs`; the
//! tests choose the base command lines (tiny budgets) and the subset of values.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

/// The hostile values of the issue: 0, 1, −1, 2³²−1, 2³², 2⁶⁴−1, 1e308, −1e308, NaN, ∞.
pub const VALUES: [&str; 10] = [
    "0",
    "1",
    "-1",
    "4294967295",
    "4294967296",
    "18446744073709551615",
    "1e308",
    "-1e308",
    "NaN",
    "inf",
];

/// The tiny-budget base line of both binaries' `quickstart` (the same flags): one epoch,
/// one simulated state and one certified state (the default 200 multi-start optima are
/// a minute of work that no fuzzed flag changes).
pub const QUICKSTART_BASE: [&str; 7] = [
    "--epochs",
    "1",
    "--samples",
    "1",
    "--certify-count",
    "1",
    "--quiet",
];

/// The numeric flags of every subcommand of `cli`: `(subcommand, flag)` for every long
/// flag that takes a value and is not a path (value names FILE, DIR, a path value
/// hint) or a choice (possible values: enums, booleans). What remains is the numbers.
pub fn numeric_flags(cli: &clap::Command) -> Vec<(String, String)> {
    let mut out = Vec::new();
    for sub in cli.get_subcommands() {
        for arg in sub.get_arguments() {
            let Some(long) = arg.get_long() else {
                continue;
            };
            if !arg.get_action().takes_values() || !arg.get_possible_values().is_empty() {
                continue;
            }
            let names: Vec<String> = arg
                .get_value_names()
                .map(|v| v.iter().map(|s| s.to_string()).collect())
                .unwrap_or_default();
            let path_like = names
                .iter()
                .any(|n| n.contains("FILE") || n.contains("DIR"))
                || matches!(
                    arg.get_value_hint(),
                    clap::ValueHint::AnyPath | clap::ValueHint::FilePath | clap::ValueHint::DirPath
                )
                || arg
                    .get_value_parser()
                    .type_id()
                    .eq(&clap::builder::ValueParser::path_buf().type_id());
            if !path_like {
                out.push((sub.get_name().to_owned(), long.to_owned()));
            }
        }
    }
    out
}

/// What one run did.
#[derive(Debug)]
pub struct Outcome {
    /// The exit code (`None`: killed by a signal or by the watchdog).
    pub code: Option<i32>,
    /// The signal that ended it, if any.
    pub signal: Option<i32>,
    /// Killed by the watchdog (it did not end within the limit).
    pub hung: bool,
    /// The work units the process and the binaries it ran reported
    /// ([`crate::work::report`]); `None` when it wrote no report (it did not leave
    /// `main` normally).
    pub work: Option<u64>,
    /// Its standard error.
    pub stderr: String,
}

/// Runs `exe args` in `cwd` with `env` set, killing it after `limit` (a hang is a
/// finding, not a stuck CI job), and reads the work it reports. Standard output is
/// discarded.
pub fn run(
    exe: &Path,
    args: &[String],
    cwd: &Path,
    env: &[(&str, &str)],
    limit: Duration,
) -> Outcome {
    use std::io::Read;
    use std::os::unix::process::ExitStatusExt;
    use std::sync::atomic::{AtomicU64, Ordering};
    // The report goes beside the sandbox, never into it (the caller snapshots `cwd`).
    static NEXT: AtomicU64 = AtomicU64::new(0);
    let report = std::env::temp_dir().join(format!(
        "cli-fuzz-work-{}-{}",
        std::process::id(),
        NEXT.fetch_add(1, Ordering::Relaxed)
    ));
    let _ = std::fs::remove_file(&report);
    let mut cmd = Command::new(exe);
    cmd.env(crate::work::REPORT_VAR, &report);
    cmd.args(args)
        .current_dir(cwd)
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::piped());
    for (k, v) in env {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("the binary starts");
    // Standard error is read on its own thread, so a chatty child never blocks.
    let mut pipe = child.stderr.take().expect("stderr is piped");
    let reader = std::thread::spawn(move || {
        let mut s = String::new();
        let _ = pipe.read_to_string(&mut s);
        s
    });
    let start = Instant::now();
    let (status, hung) = loop {
        if let Some(status) = child.try_wait().expect("wait for the child") {
            break (status, false);
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            break (child.wait().expect("wait for the killed child"), true);
        }
        std::thread::sleep(Duration::from_millis(5));
    };
    let work = std::fs::read_to_string(&report)
        .ok()
        .and_then(|s| crate::work::read_report(&s));
    let _ = std::fs::remove_file(&report);
    Outcome {
        code: status.code(),
        signal: status.signal(),
        hung,
        work,
        stderr: reader.join().unwrap_or_default(),
    }
}

/// Every file under `dir` (recursively) with its bytes, and every directory (with no
/// bytes): what a run must leave unchanged outside `--out`.
pub fn snapshot(dir: &Path) -> BTreeMap<PathBuf, Option<Vec<u8>>> {
    let mut out = BTreeMap::new();
    let mut stack = vec![dir.to_path_buf()];
    while let Some(d) = stack.pop() {
        let Ok(entries) = std::fs::read_dir(&d) else {
            continue;
        };
        for e in entries.flatten() {
            let p = e.path();
            let rel = p.strip_prefix(dir).unwrap_or(&p).to_path_buf();
            match std::fs::symlink_metadata(&p) {
                Ok(m) if m.is_dir() => {
                    out.insert(rel, None);
                    stack.push(p);
                }
                _ => {
                    out.insert(rel, std::fs::read(&p).ok());
                }
            }
        }
    }
    out
}

/// A finding: what ran and what went wrong. `work_limit` is the most work units a
/// case may do.
pub fn check(outcome: &Outcome, args: &[String], work_limit: u64) -> Result<(), String> {
    let what = args.join(" ");
    if outcome.hung {
        return Err(format!("{what}: did not end within the watchdog's limit"));
    }
    if let Some(sig) = outcome.signal {
        return Err(format!(
            "{what}: killed by signal {sig}: {}",
            tail(&outcome.stderr)
        ));
    }
    if !matches!(outcome.code, Some(0..=2)) {
        return Err(format!(
            "{what}: exit code {:?}: {}",
            outcome.code,
            tail(&outcome.stderr)
        ));
    }
    if outcome.stderr.contains("panicked") {
        return Err(format!("{what}: panicked: {}", tail(&outcome.stderr)));
    }
    match outcome.work {
        None => Err(format!(
            "{what}: wrote no work report (it did not return from main): {}",
            tail(&outcome.stderr)
        )),
        Some(w) if w > work_limit => Err(format!(
            "{what}: did {w} work units, more than the limit of {work_limit}"
        )),
        Some(_) => Ok(()),
    }
}

fn tail(s: &str) -> String {
    let lines: Vec<&str> = s.lines().collect();
    lines[lines.len().saturating_sub(3)..].join(" | ")
}

#[cfg(test)]
mod tests {
    use super::*;

    fn outcome(code: i32, work: Option<u64>) -> Outcome {
        Outcome {
            code: Some(code),
            signal: None,
            hung: false,
            work,
            stderr: String::new(),
        }
    }

    #[test]
    fn a_run_over_its_work_limit_is_a_finding() {
        let args = vec!["train".to_owned()];
        assert!(check(&outcome(0, Some(100)), &args, 100).is_ok());
        let over = check(&outcome(0, Some(101)), &args, 100).unwrap_err();
        assert!(over.contains("101 work units"), "{over}");
        // No report: the process left main another way (an abort, an exit).
        assert!(check(&outcome(2, None), &args, 100).is_err());
        assert!(check(&outcome(3, Some(0)), &args, 100).is_err());
    }

    #[test]
    fn the_work_a_child_reports_is_read_back() {
        // The shell appends two lines, as two processes' work::report calls do.
        let o = run(
            Path::new("/bin/sh"),
            &[
                "-c".to_owned(),
                "echo 40 >> \"$CONTROLLER_WORK_REPORT\"; echo 2 >> \"$CONTROLLER_WORK_REPORT\""
                    .to_owned(),
            ],
            Path::new("."),
            &[],
            Duration::from_secs(30),
        );
        assert_eq!(o.code, Some(0));
        assert_eq!(o.work, Some(42));
    }
}

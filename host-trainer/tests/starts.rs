//! `train --starts K --start-epochs E` (`host_trainer::starts`): the candidates are scored
//! on one validation set, the lowest is continued, the result is the plain run of its
//! seed bit for bit, an interrupted run resumes to the same weights, and the flags are
//! checked.

use std::fs;
use std::path::Path;
use std::process::{Command, Output, Stdio};
use std::time::{Duration, Instant};

use serde_json::Value;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_host-trainer"))
}

fn run(args: &[&str]) -> Output {
    bin().args(args).output().expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

fn read_json(p: &Path) -> Value {
    serde_json::from_str(&fs::read_to_string(p).unwrap()).unwrap()
}

/// The flags of a short quadrotor run (the preset's constant rate) into `out`, then
/// `extra`.
fn train_args<'a>(out: &'a Path, extra: &[&'a str]) -> Vec<&'a str> {
    let mut args = vec![
        "train",
        "--problem",
        "quadrotor",
        "--val-size",
        "16",
        "--width",
        "16",
        "--threads",
        "2",
        "--checkpoint-every",
        "1",
        "--quiet",
        "--out",
        path_str(out),
    ];
    args.extend_from_slice(extra);
    args
}

fn train(out: &Path, extra: &[&str]) -> Output {
    run(&train_args(out, extra))
}

#[test]
fn the_lowest_scored_start_is_continued_and_is_the_plain_run_of_its_seed() {
    let dir = tempfile::tempdir().unwrap();
    let multi = dir.path().join("multi");
    let flags = ["--epochs", "7", "--resample", "--nt", "40", "--batch", "12"];
    let o = train(
        &multi,
        &[&flags[..], &["--starts", "3", "--start-epochs", "3"]].concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let report = read_json(&multi.join("starts.json"));
    let candidates = report["candidates"].as_array().unwrap();
    assert_eq!(candidates.len(), 3);
    let scores: Vec<f64> = candidates
        .iter()
        .map(|c| c["validation_loss"].as_f64().unwrap())
        .collect();
    let seeds: Vec<u64> = candidates
        .iter()
        .map(|c| c["seed"].as_u64().unwrap())
        .collect();
    // The first candidate is the run's own seed (the default, 0); the others differ.
    assert_eq!(seeds[0], 0);
    assert!(seeds[1] != seeds[0] && seeds[2] != seeds[0] && seeds[1] != seeds[2]);
    // Three different seeds end at three different scores, and the chosen one is the
    // lowest.
    assert!(scores.iter().all(|s| s.is_finite()), "{scores:?}");
    assert!(
        scores[0] != scores[1] && scores[1] != scores[2],
        "{scores:?}"
    );
    let chosen = report["chosen"].as_u64().unwrap() as usize;
    let lowest = (0..3)
        .min_by(|&a, &b| scores[a].partial_cmp(&scores[b]).unwrap())
        .unwrap();
    assert_eq!(chosen, lowest, "{scores:?}");
    assert_eq!(report["chosen_seed"].as_u64().unwrap(), seeds[chosen]);

    // The plain run of the chosen seed gives the same weights and blob, bit for bit.
    let plain = dir.path().join("plain");
    let seed = seeds[chosen].to_string();
    let o = train(&plain, &[&flags[..], &["--seed", &seed]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        fs::read(multi.join("weights.json")).unwrap(),
        fs::read(plain.join("weights.json")).unwrap()
    );
    assert_eq!(
        fs::read(multi.join("controller.blob")).unwrap(),
        fs::read(plain.join("controller.blob")).unwrap()
    );
    // The run's time counts every candidate: more than the chosen one's E epochs and
    // its continuation alone.
    let summary = read_json(&multi.join("summary.json"));
    let plain_summary = read_json(&plain.join("summary.json"));
    let work = |s: &Value| s["total_work_units"].as_u64().unwrap();
    let candidate_work: u64 = candidates
        .iter()
        .map(|c| c["counters"]["work_units"].as_u64().unwrap())
        .sum();
    let chosen_work = candidates[chosen]["counters"]["work_units"]
        .as_u64()
        .unwrap();
    assert_eq!(
        work(&summary),
        work(&plain_summary) + candidate_work - chosen_work,
        "{summary}"
    );
    // The configuration records the multi-start; the run's seed stays its own.
    assert_eq!(summary["config"]["training"]["starts"]["count"], 3);
    assert_eq!(summary["config"]["training"]["seed"], 0);
}

/// Kills the run once its checkpoint holds candidate `current` (or a later one) in
/// training, before the selection, and
/// returns whether it got there before the run ended.
fn kill_during_candidate(out: &Path, args: &[&str], current: u64) -> bool {
    let mut child = bin()
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let ckpt = out.join("checkpoint.json");
    let clock = Instant::now();
    loop {
        if let Ok(Some(_)) = child.try_wait() {
            return false;
        }
        let at = fs::read_to_string(&ckpt)
            .ok()
            .and_then(|s| serde_json::from_str::<Value>(&s).ok())
            .filter(|v| v["extra"]["starts"]["chosen"].is_null())
            .and_then(|v| v["extra"]["starts"]["current"].as_u64());
        if at.is_some_and(|at| at >= current) {
            child.kill().unwrap();
            child.wait().unwrap();
            return true;
        }
        assert!(clock.elapsed() < Duration::from_secs(300), "the run hangs");
        std::thread::sleep(Duration::from_millis(2));
    }
}

#[test]
fn a_multi_start_killed_in_its_second_candidate_resumes_to_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let whole = dir.path().join("whole");
    let cut = dir.path().join("cut");
    // More epochs per candidate and a larger batch than above, so that the kill has
    // time to land inside candidate 1.
    let flags = [
        "--epochs",
        "24",
        "--starts",
        "3",
        "--start-epochs",
        "10",
        "--batch",
        "40",
        "--nt",
        "80",
    ];
    let o = train(&whole, &flags);
    assert!(o.status.success(), "{}", stderr(&o));
    let args = train_args(&cut, &flags);
    assert!(
        kill_during_candidate(&cut, &args, 1),
        "the run ended before its second candidate was checkpointed"
    );
    assert!(!cut.join("weights.json").exists());
    let mut resumed = train_args(&cut, &flags);
    resumed.retain(|a| *a != "--quiet");
    resumed.push("--resume");
    let o = run(&resumed);
    let err = stderr(&o);
    assert!(o.status.success(), "{err}");
    // It went on where it stopped: the first candidate, finished before the kill, is
    // not trained again; the last one is.
    assert!(!err.contains("start 1 of 3"), "{err}");
    assert!(err.contains("start 3 of 3 (seed"), "{err}");
    assert_eq!(
        fs::read(whole.join("weights.json")).unwrap(),
        fs::read(cut.join("weights.json")).unwrap()
    );
    let strip = |v: Value| -> Value {
        let mut v = v;
        for c in v["candidates"].as_array_mut().unwrap() {
            c.as_object_mut().unwrap().remove("counters");
        }
        v
    };
    assert_eq!(
        strip(read_json(&whole.join("starts.json"))),
        strip(read_json(&cut.join("starts.json")))
    );
}

#[test]
fn the_starts_flags_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("r");
    for (extra, needles) in [
        (&["--starts", "0"][..], &["--starts 0", "at least one"][..]),
        (&["--starts", "65"], &["--starts 65", "at most 64"]),
        (&["--start-epochs", "2"], &["--start-epochs", "--starts K"]),
        (
            &["--starts", "2", "--start-epochs", "6"],
            &["--start-epochs 6", "at most --epochs (5)"],
        ),
        (
            &["--starts", "2", "--start-epochs", "0"],
            &["--start-epochs 0", "at least 1"],
        ),
        (
            &["--starts", "2", "--supervised-start", "3"],
            &["--starts", "--supervised-start"],
        ),
    ] {
        let o = train(
            &out,
            &[&["--epochs", "5", "--nt", "40"][..], extra].concat(),
        );
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{extra:?}: {err}");
        assert!(err.contains("error:") && !err.contains("panicked"), "{err}");
        for n in needles {
            assert!(err.contains(n), "{extra:?}: expected `{n}` in:\n{err}");
        }
        assert!(!out.exists(), "{extra:?} touched the output directory");
    }
}

#[test]
fn whole_runs_as_candidates_keep_the_best_of_them() {
    let dir = tempfile::tempdir().unwrap();
    let multi = dir.path().join("multi");
    let flags = ["--epochs", "4", "--nt", "40", "--batch", "12"];
    let o = train(
        &multi,
        &[&flags[..], &["--starts", "2", "--start-epochs", "4"]].concat(),
    );
    assert!(o.status.success(), "{}", stderr(&o));
    let report = read_json(&multi.join("starts.json"));
    let scores: Vec<f64> = report["candidates"]
        .as_array()
        .unwrap()
        .iter()
        .map(|c| c["validation_loss"].as_f64().unwrap())
        .collect();
    let chosen = report["chosen"].as_u64().unwrap() as usize;
    assert_eq!(chosen, if scores[1] < scores[0] { 1 } else { 0 });
    let plain = dir.path().join("plain");
    let seed = report["chosen_seed"].as_u64().unwrap().to_string();
    let o = train(&plain, &[&flags[..], &["--seed", &seed]].concat());
    assert!(o.status.success(), "{}", stderr(&o));
    assert_eq!(
        fs::read(multi.join("weights.json")).unwrap(),
        fs::read(plain.join("weights.json")).unwrap()
    );
    // No epoch beyond the candidates: the kept run is the whole run.
    let summary = read_json(&multi.join("summary.json"));
    assert_eq!(summary["epochs_completed"], 4);
}

//! Issue 11: hostile flags and files give a clear error (exit code 2), never a hang, an
//! abort or a lost run. One test per defect of the issue.

use std::fs;
use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::Duration;

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn p(path: &Path) -> &str {
    path.to_str().expect("temporary paths are UTF-8")
}

/// Every file under `path` (or `path` itself) with its contents, in order: what a
/// command wrote there.
fn tree(path: &Path) -> Vec<(PathBuf, Vec<u8>)> {
    let mut files = Vec::new();
    let mut pending = vec![path.to_path_buf()];
    while let Some(p) = pending.pop() {
        if p.is_dir() {
            files.push((p.clone(), Vec::new()));
            for entry in fs::read_dir(&p).unwrap() {
                pending.push(entry.unwrap().path());
            }
        } else if p.exists() {
            let bytes = fs::read(&p).unwrap();
            files.push((p, bytes));
        }
    }
    files.sort();
    files
}

/// Exit code 2, with every needle in stderr, and no work done: the `--out` path is
/// exactly as before (no file created, changed or removed). That is the counted work of
/// a refusal (zero bytes written), where a wall-clock limit used to stand, which a
/// loaded machine can break and a quick wrong run can pass.
fn refused(args: &[&str], needles: &[&str]) -> String {
    refused_with(args, needles, true)
}

/// Exit code 2 with every needle in stderr, for the refusals that come after the work
/// and keep its outputs (the costs of the finite states, a trained run's weights).
fn refused_after_writing(args: &[&str], needles: &[&str]) -> String {
    refused_with(args, needles, false)
}

fn refused_with(args: &[&str], needles: &[&str], before_any_work: bool) -> String {
    let out = args
        .iter()
        .position(|a| *a == "--out")
        .and_then(|i| args.get(i + 1))
        .map(PathBuf::from);
    let before = out.as_deref().filter(|_| before_any_work).map(tree);
    let o = run(args);
    let err = stderr(&o);
    assert_eq!(
        out.as_deref().filter(|_| before_any_work).map(tree),
        before,
        "{args:?} wrote to its --out before refusing: {err}"
    );
    assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: expected `{n}` in:\n{err}");
    }
    err
}

const TINY: [&str; 12] = [
    "--problem",
    "quadrotor",
    "--epochs",
    "1",
    "--batch",
    "2",
    "--val-size",
    "2",
    "--nt",
    "4",
    "--width",
    "4",
];

fn train(out: &Path, extra: &[&str]) -> Output {
    let mut args = vec!["train"];
    args.extend(TINY);
    args.extend(["--quiet", "--threads", "1", "--out", p(out)]);
    args.extend(extra);
    run(&args)
}

/// Defect 1: sizes that passed validation and then aborted on allocation or hung.
#[test]
fn huge_sizes_are_refused_before_any_allocation() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let o = p(&out);
    let q = ["train", "--problem", "quadrotor", "--out", o];
    let with = |extra: &[&'static str]| -> Vec<&str> {
        let mut v = q.to_vec();
        v.extend_from_slice(extra);
        v
    };
    refused(
        &with(&["--nt", "1000000000"]),
        &["--nt 1000000000", "time steps"],
    );
    refused(&with(&["--width", "100000"]), &["--width 100000", "width"]);
    refused(
        &with(&["--mode", "unrolled", "--unroll-k", "4000000000"]),
        &["--unroll-k 4000000000"],
    );
    refused(
        &with(&["--threads", "100000"]),
        &["--threads 100000", "at most"],
    );
    refused(
        &with(&["--batch", "100000000", "--nt", "100000"]),
        &["GiB", "--batch"],
    );
    refused(
        &[
            "sample",
            "--problem",
            "quadrotor",
            "--count",
            "4611686018427387904",
            "--seed",
            "1",
            "--out",
            p(&dir.path().join("s.csv")),
        ],
        &["--count 4611686018427387904"],
    );
    assert!(!out.exists() || !out.join("metrics.csv").exists());
}

/// Defect 1: a weights.json whose header claims 4.29e9 parameters made `eval` abort on a
/// 34 GB allocation before the tensors were checked.
#[test]
fn a_weights_header_with_billions_of_parameters_is_an_input_error() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let states = dir.path().join("s.csv");
    let s = run(&[
        "sample",
        "--problem",
        "quadrotor",
        "--count",
        "2",
        "--seed",
        "1",
        "--out",
        p(&states),
    ]);
    assert!(s.status.success());
    let mut json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run_dir.join("weights.json")).unwrap()).unwrap();
    // width 65535, depth 2: W² + … ≈ 4.29e9 parameters.
    json["header"]["network"]["width"] = 65535.into();
    json["header"]["network"]["depth"] = 2.into();
    // A length that fits the header's u32, so that the limits, not the parser, refuse it.
    json["header"]["payload"]["len"] = 4_000_000_000u64.into();
    let bad = dir.path().join("bad.json");
    fs::write(&bad, json.to_string()).unwrap();
    let err = refused(
        &[
            "eval",
            "--weights",
            p(&bad),
            "--states",
            p(&states),
            "--out",
            p(&dir.path().join("c.csv")),
        ],
        &["bad.json"],
    );
    assert!(err.contains("width") || err.contains("parameters"), "{err}");
}

/// Defect 2: `train --alpha 1e-30` and `--tol 1e30` were accepted (and gave a
/// controller that does nothing while reporting convergence).
#[test]
fn absurd_step_size_and_tolerance_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let o = dir.path().join("run");
    refused(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--alpha",
            "1e-30",
            "--out",
            p(&o),
        ],
        &["--alpha", "step size"],
    );
    refused(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--tol",
            "1e30",
            "--out",
            p(&o),
        ],
        &["--tol", "tolerance"],
    );
}

/// Defect 3: a second `train` into the --out of a running one is refused while the
/// first holds the run's lock.
#[test]
fn a_second_writer_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let lock = host_support::guard::lock_run_dir(&out).unwrap();
    let o = train(&out, &["--seed", "1"]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("in use") && err.contains("train.lock"),
        "{err}"
    );
    assert!(!out.join("metrics.csv").exists());
    drop(lock);
    let o = train(&out, &["--seed", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

/// Defect 4: `eval --out` equal to `--weights` replaced the trained weights with a CSV;
/// grad and optimal did the same to the states file.
#[test]
fn an_output_that_is_an_input_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    assert!(train(&run_dir, &[]).status.success());
    let w = run_dir.join("weights.json");
    let states = dir.path().join("s.csv");
    assert!(run(&[
        "sample",
        "--problem",
        "quadrotor",
        "--count",
        "2",
        "--seed",
        "1",
        "--out",
        p(&states),
    ])
    .status
    .success());
    let before_w = fs::read(&w).unwrap();
    let before_s = fs::read(&states).unwrap();
    // The same file under another spelling.
    let w_alias = run_dir.join("..").join("run").join("weights.json");
    refused(
        &[
            "eval",
            "--weights",
            p(&w),
            "--states",
            p(&states),
            "--out",
            p(&w_alias),
        ],
        &["same file", "--weights"],
    );
    refused(
        &[
            "grad",
            "--weights",
            p(&w),
            "--states",
            p(&states),
            "--out",
            p(&states),
        ],
        &["same file", "--states"],
    );
    refused(
        &[
            "optimal",
            "--problem",
            "quadrotor",
            "--states",
            p(&states),
            "--out",
            p(&states),
        ],
        &["same file", "--states"],
    );
    assert_eq!(fs::read(&w).unwrap(), before_w);
    assert_eq!(fs::read(&states).unwrap(), before_s);
}

/// Defect 5: a run killed before its first checkpoint (a metrics.csv, no checkpoint)
/// was a dead end: `train` said "add --resume", `--resume` said "start without
/// --resume". Now `train` starts it again in place.
#[test]
fn a_run_killed_before_its_first_checkpoint_restarts_in_place() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    fs::create_dir_all(&out).unwrap();
    fs::write(out.join("metrics.csv"), "epoch,train_loss\n1,3.0\n").unwrap();
    let o = train(&out, &["--checkpoint-every", "1"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("weights.json").exists());
    // Now a real run is there: it is protected again.
    let o = train(&out, &[]);
    assert_eq!(o.status.code(), Some(2));
    assert!(stderr(&o).contains("--resume"));
}

/// Defect 6: an error quoted the whole offending input (a 200 MB cell gave a 209 MB
/// line) and printed ANSI escapes raw.
#[test]
fn messages_quote_little_and_escape_control_characters() {
    let dir = tempfile::tempdir().unwrap();
    let states = dir.path().join("s.csv");
    let mut text = String::from("z0,z1,z2,z3,z4,z5,z6,z7,z8,z9,z10,z11\n");
    // 100 kB: long enough to be cut, short of the 1 MiB line limit (a longer line is
    // refused as such before its cells are read).
    text.push_str(&"9".repeat(100_000));
    text.push_str("x,0,0,0,0,0,0,0,0,0,0,0\n");
    fs::write(&states, &text).unwrap();
    let out = dir.path().join("o.csv");
    let err = refused(
        &[
            "optimal",
            "--problem",
            "quadrotor",
            "--states",
            p(&states),
            "--out",
            p(&out),
        ],
        &["more bytes"],
    );
    assert!(err.len() < 2000, "{} bytes of stderr", err.len());
    fs::write(&states, "z0,\u{1b}[31mred\n1,2\n").unwrap();
    let err = refused(
        &[
            "optimal",
            "--problem",
            "quadrotor",
            "--states",
            p(&states),
            "--out",
            p(&out),
        ],
        &["\\u{1b}"],
    );
    assert!(!err.contains('\u{1b}'), "{err}");
}

/// Defect 6: absurd but finite states (1e308) made `grad` blame the weights
/// ("parameter 0 (K0) is not finite") and `eval` report a mean cost of inf with exit
/// code 0. Both now name the states whose closed loop overflows, and exit with code 2.
#[test]
fn states_that_overflow_are_named_not_the_weights() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let w = run_dir.join("weights.json");
    let states = dir.path().join("huge.csv");
    let header = (0..12)
        .map(|i| format!("z{i}"))
        .collect::<Vec<_>>()
        .join(",");
    let ordinary = ["0.1"; 12].join(",");
    let huge = std::iter::once("1e308")
        .chain(["0"; 11])
        .collect::<Vec<_>>()
        .join(",");
    fs::write(&states, format!("{header}\n{ordinary}\n{huge}\n")).unwrap();
    let grad_out = dir.path().join("grad.json");
    let err = refused(
        &[
            "grad",
            "--weights",
            p(&w),
            "--states",
            p(&states),
            "--out",
            p(&grad_out),
        ],
        &["huge.csv", "not finite", "data row 2", "1e308"],
    );
    assert!(!err.contains("K0"), "blames the weights: {err}");
    assert!(!grad_out.exists());
    let costs = dir.path().join("costs.csv");
    // A refused evaluation writes nothing (it replaced a previous --out with the rows
    // of the refused run; the second pass of issue 25's audit): the message names the
    // state and gives the others' mean.
    fs::write(&costs, "index,cost\n0,1.5\n").unwrap();
    let err = refused(
        &[
            "eval",
            "--weights",
            p(&w),
            "--states",
            p(&states),
            "--out",
            p(&costs),
        ],
        &[
            "1 of 2 states",
            "data row 2",
            "1e308",
            "mean over the 1 others",
            "was not written",
        ],
    );
    assert!(!err.contains("mean closed-loop cost inf"), "{err}");
    assert_eq!(fs::read_to_string(&costs).unwrap(), "index,cost\n0,1.5\n");
}

/// Defect 6: `train --lr 1e308` said "value network: value network: …". The learning
/// rate is now checked against its limit before any work, and a network error carries
/// its prefix once.
#[test]
fn an_absurd_learning_rate_is_refused_once_and_clearly() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let err = refused(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--lr",
            "1e308",
            "--out",
            p(&out),
        ],
        &["--lr", "learning rate"],
    );
    assert!(err.matches("value network").count() <= 1, "{err}");
    // The value as a number, not 309 digits.
    assert!(err.contains("--lr 1e308 ") && err.len() < 400, "{err}");
    assert!(!out.join("metrics.csv").exists());
}

/// Writes a file of `count` ordinary quadrotor states and returns its path.
fn quadrotor_states(dir: &Path, count: usize) -> std::path::PathBuf {
    let path = dir.join("states.csv");
    let header: Vec<String> = (0..12).map(|i| format!("z{i}")).collect();
    let mut text = header.join(",") + "\n";
    for _ in 0..count {
        text.push_str(&["0.1"; 12].join(","));
        text.push('\n');
    }
    fs::write(&path, text).unwrap();
    path
}

/// Issue 25 items 2 and 3: `optimal --perturbed 2⁶⁴−1` panicked with "capacity
/// overflow" and `--perturbed 2³²−1` aborted on a 103 GB allocation; `experiment
/// --seeds` did the same with 2⁶⁴−1 and 2³². Both flags have an upper limit from
/// controller-core's table, and a message that names the flag (exit code 2).
#[test]
fn item_2_3_optimal_perturbed_and_experiment_seeds_have_limits() {
    let dir = tempfile::tempdir().unwrap();
    let states = quadrotor_states(dir.path(), 1);
    let out = dir.path().join("optimal.csv");
    for n in ["18446744073709551615", "4294967295", "1001"] {
        refused(
            &[
                "optimal",
                "--problem",
                "quadrotor",
                "--nt",
                "4",
                "--states",
                p(&states),
                "--perturbed",
                n,
                "--out",
                p(&out),
            ],
            &[&format!("--perturbed {n}"), "perturbed starts", "1000"],
        );
    }
    assert!(!out.exists());
    let exp = dir.path().join("exp");
    for n in ["18446744073709551615", "4294967296", "1001"] {
        refused(
            &[
                "experiment",
                "quadrotor",
                "--smoke",
                "--quiet",
                "--seeds",
                n,
                "--out",
                p(&exp),
            ],
            &[&format!("--seeds {n}"), "number of seeds", "1000"],
        );
    }
    assert!(!exp.join("runs").exists());
}

/// Issue 25, the class of items 2 and 3: every count and size flag of `host-trainer`
/// has an upper limit (controller-core's "Command-line counts"), and 2⁶⁴−1 is refused
/// with a message that names the flag.
#[test]
fn item_2_3_every_count_flag_has_an_upper_limit() {
    let dir = tempfile::tempdir().unwrap();
    let states = quadrotor_states(dir.path(), 1);
    let s = p(&states);
    let out = dir.path().join("out");
    let o = p(&out);
    let max = "18446744073709551615";
    let train = |flag: &'static str, extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = ["train", "--problem", "quadrotor", "--out", o]
            .iter()
            .map(|x| x.to_string())
            .collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v.extend([format!("--{flag}"), max.to_owned()]);
        v
    };
    let mut cases: Vec<(String, Vec<String>)> = Vec::new();
    for flag in [
        "epochs",
        "batch",
        "val-size",
        "checkpoint-every",
        "val-every",
        "chunk-size",
        "cosine-every",
        "threads",
        "width",
        "depth",
        "rank",
        "max-iter",
        "nt",
    ] {
        cases.push((flag.to_owned(), train(flag, &[])));
    }
    cases.push(("bicycles".into(), {
        let mut v = train("bicycles", &[]);
        v[2] = "bicycles".into();
        v
    }));
    cases.push((
        "plateau-patience".into(),
        train("plateau-patience", &["--scheduler", "plateau"]),
    ));
    cases.push((
        "restart-period".into(),
        train("restart-period", &["--scheduler", "warm-restarts"]),
    ));
    cases.push((
        "restart-mult".into(),
        train("restart-mult", &["--scheduler", "warm-restarts"]),
    ));
    cases.push(("unroll-k".into(), train("unroll-k", &["--mode", "jfb-k"])));
    let tool = |cmd: &str, flag: &str, extra: &[&str]| -> (String, Vec<String>) {
        let mut v: Vec<String> = [cmd].iter().map(|x| x.to_string()).collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v.extend([
            format!("--{flag}"),
            max.to_owned(),
            "--out".into(),
            o.into(),
        ]);
        (flag.to_owned(), v)
    };
    let q = ["--problem", "quadrotor"];
    cases.push(tool(
        "sample",
        "count",
        &[&q[..], &["--seed", "1"]].concat(),
    ));
    cases.push(tool(
        "optimal",
        "max-iters",
        &[&q[..], &["--states", s]].concat(),
    ));
    cases.push(tool(
        "optimal",
        "perturbed",
        &[&q[..], &["--states", s]].concat(),
    ));
    cases.push(tool(
        "optimal",
        "threads",
        &[&q[..], &["--states", s]].concat(),
    ));
    for flag in [
        "seeds",
        "epochs",
        "unroll-k",
        "val-every",
        "reference-states",
        "batch",
        "cosine-every",
        "fp-states",
        "threads",
    ] {
        cases.push(tool(
            "experiment",
            flag,
            &["quadrotor", "--smoke", "--quiet"],
        ));
    }
    cases.push(tool("quickstart", "epochs", &["--quiet"]));
    cases.push(tool("quickstart", "samples", &["--quiet"]));
    for (flag, args) in &cases {
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let o = run(&args);
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
        assert!(
            err.contains(&format!("--{flag}")),
            "{args:?}: the message does not name --{flag}: {err}"
        );
    }
    assert!(!out.exists() || fs::read_dir(&out).unwrap().count() == 0);
}

/// Issue 25 item 5: `export --weights q/weights.json --out q/weights.json` exited 0 and
/// replaced the run's only f64 weights with a blob, and `export --blob B --out B`
/// replaced its blob; `--out` through a symbolic link to the input too. All are
/// refused now (exit code 2), and the inputs keep their bytes.
#[test]
fn item_5_export_refuses_to_overwrite_its_input() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("q");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let weights = run_dir.join("weights.json");
    let blob = run_dir.join("controller.blob");
    let link = dir.path().join("link.json");
    std::os::unix::fs::symlink(&weights, &link).unwrap();
    let before_w = fs::read(&weights).unwrap();
    let before_b = fs::read(&blob).unwrap();
    refused(
        &["export", "--weights", p(&weights), "--out", p(&weights)],
        &["same file", "--weights"],
    );
    refused(
        &["export", "--weights", p(&weights), "--out", p(&link)],
        &["same file", "--weights"],
    );
    refused(
        &[
            "export",
            "--blob",
            p(&blob),
            "--element",
            "int8",
            "--out",
            p(&blob),
        ],
        &["same file", "--blob"],
    );
    assert_eq!(fs::read(&weights).unwrap(), before_w);
    assert_eq!(fs::read(&blob).unwrap(), before_b);
    assert!(fs::symlink_metadata(&link)
        .unwrap()
        .file_type()
        .is_symlink());
}

/// Issue 25 item 6: with `train.lock` a symbolic link to another file, `train` wrote its
/// process id into that file, even when the run was then refused (a `--resume` of a
/// finished run), because the lock was taken before the run was checked. The link is
/// refused, and a refused run does not touch the lock at all.
#[test]
fn item_6_the_run_lock_follows_no_link_and_comes_after_the_checks() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &["--checkpoint-every", "1"]);
    assert!(t.status.success(), "{}", stderr(&t));
    let victim = dir.path().join("victim.txt");
    fs::write(&victim, "precious").unwrap();
    let lock = run_dir.join("train.lock");
    let _ = fs::remove_file(&lock);
    // A finished run, resumed: refused before the lock is taken.
    refused(
        &[
            &["train"][..],
            &TINY[..],
            &["--quiet", "--resume", "--out", p(&run_dir)],
        ]
        .concat(),
        &["already"],
    );
    assert!(!lock.exists(), "a refused run created the lock file");
    // A link as the lock file: refused, and the file it points to is unchanged.
    std::os::unix::fs::symlink(&victim, &lock).unwrap();
    let fresh = dir.path().join("fresh");
    fs::create_dir(&fresh).unwrap();
    std::os::unix::fs::symlink(&victim, fresh.join("train.lock")).unwrap();
    refused(
        &[&["train"][..], &TINY[..], &["--quiet", "--out", p(&fresh)]].concat(),
        &["symbolic link", "train.lock"],
    );
    assert_eq!(fs::read(&victim).unwrap(), b"precious");
    assert!(!fresh.join("metrics.csv").exists());
}

/// Issue 25 item 10: `optimal` reported success on nonsense: `--tol 1e308` gave 0
/// iterations and "Converged", a state with z0 = 1e308 exited 0 with a mean cost of
/// inf, and `--perturb-scale 1e308` dropped the non-finite starts silently. All three
/// are refused (exit code 2), naming the flag or the states file and its row.
#[test]
fn item_10_optimal_refuses_nonsense_instead_of_converging() {
    let dir = tempfile::tempdir().unwrap();
    let states = quadrotor_states(dir.path(), 1);
    let out = dir.path().join("o.csv");
    let base = [
        "optimal",
        "--problem",
        "quadrotor",
        "--nt",
        "4",
        "--threads",
        "1",
        "--out",
        p(&out),
    ];
    fn with<'a>(base: &[&'a str], extra: &[&'a str]) -> Vec<&'a str> {
        [base, extra].concat()
    }
    refused(
        &with(&base, &["--states", p(&states), "--tol", "1e308"]),
        &["--tol 1e308"],
    );
    refused(
        &with(&base, &["--states", p(&states), "--perturb-scale", "1e308"]),
        &["--perturb-scale 1e308"],
    );
    // The screen and the hops: a screen that keeps nothing, a hop of no or infinite
    // spread, more hops than the limit.
    refused(
        &with(&base, &["--states", p(&states), "--keep", "0"]),
        &["--keep 0"],
    );
    for scale in ["0", "nan", "1e308"] {
        let args = with(&base, &["--states", p(&states), "--hop-scale", scale]);
        let err = refused(&args, &["--hop-scale"]);
        assert!(err.contains("not valid"), "{err}");
    }
    refused(
        &with(&base, &["--states", p(&states), "--hops", "100000"]),
        &["--hops", "100000", "basin hops"],
    );
    let huge = dir.path().join("huge.csv");
    let header: Vec<String> = (0..12).map(|i| format!("z{i}")).collect();
    let mut row = vec!["0.01".to_owned(); 12];
    row[0] = "1e308".to_owned();
    fs::write(&huge, format!("{}\n{}\n", header.join(","), row.join(","))).unwrap();
    refused(
        &with(&base, &["--states", p(&huge)]),
        &["huge.csv", "row 1", "not finite", "was not written"],
    );
}

/// Issue 25 item 11: with every weight of A at 1e30, `grad` said "2 of 2 states have a
/// closed-loop cost that is not finite … pass states of the problem's scale", while
/// `eval` on the same pair gave a finite cost. The cause is the weights: the value
/// gradient they give overflows the Hamiltonian, every control solve is non-finite and
/// keeps its fallback control (which eval scores), and jfb's step from it is not finite.
/// grad now names the weights file, the failed solves and the largest weight.
#[test]
fn item_11_grad_blames_the_weights_not_the_states() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("q");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let states = quadrotor_states(dir.path(), 2);
    let mut json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(run_dir.join("weights.json")).unwrap()).unwrap();
    for tensor in json["tensors"].as_array_mut().unwrap() {
        if tensor["name"] == "A" {
            for x in tensor["data"].as_array_mut().unwrap() {
                *x = 1e30.into();
            }
        }
    }
    let bad = dir.path().join("bad.json");
    fs::write(&bad, json.to_string()).unwrap();
    let e = run(&[
        "eval",
        "--weights",
        p(&bad),
        "--states",
        p(&states),
        "--out",
        p(&dir.path().join("c.csv")),
    ]);
    assert!(e.status.success(), "eval: {}", stderr(&e));
    let out = dir.path().join("g.json");
    let err = refused(
        &[
            "grad",
            "--weights",
            p(&bad),
            "--states",
            p(&states),
            "--out",
            p(&out),
        ],
        &[
            "bad.json",
            "control solves",
            "not finite",
            "tensor A",
            "1e30",
        ],
    );
    assert!(!err.contains("Pass states"), "{err}");
    assert!(!out.exists());
}

/// Issue 25 item 14 (b): `train --element f16` with a weight beyond f16's range trained
/// every epoch, then failed to write controller.blob; summary.json was never written,
/// and `--resume --element int8` was refused ("already completed"). Now the run writes
/// its f64 weights, metrics and summary, exits 2 naming the weight and what to do, and
/// a `--resume` with another `--element` writes the blob. (The checkpoint's offset b is
/// set to 1e5 to get such a weight; b does not move ∇Φ.)
#[test]
fn item_14b_weights_beyond_f16_keep_the_run_and_resume_writes_the_blob() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &["--checkpoint-every", "1"]);
    assert!(t.status.success(), "{}", stderr(&t));
    let ckpt = run_dir.join("checkpoint.json");
    let mut json: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&ckpt).unwrap()).unwrap();
    let params = json["params"].as_array_mut().unwrap();
    *params.last_mut().unwrap() = 1e5.into();
    fs::write(&ckpt, json.to_string()).unwrap();
    for f in ["summary.json", "weights.json", "controller.blob"] {
        fs::remove_file(run_dir.join(f)).unwrap();
    }
    let mut args: Vec<&str> = vec!["train"];
    args.extend(TINY);
    let at = args.iter().position(|a| *a == "--epochs").unwrap();
    args[at + 1] = "2";
    args.extend([
        "--quiet",
        "--threads",
        "1",
        "--resume",
        "--out",
        p(&run_dir),
    ]);
    let f16 = [&args[..], &["--element", "f16"]].concat();
    refused_after_writing(
        &f16,
        &["f16", "65504", "(b)", "--element f32", "weights.json"],
    );
    assert!(run_dir.join("summary.json").is_file());
    assert!(run_dir.join("weights.json").is_file());
    assert!(!run_dir.join("controller.blob").exists());
    let int8 = [&args[..], &["--element", "int8"]].concat();
    let o = run(&int8);
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(run_dir.join("controller.blob").is_file());
    // A finished run with its blob is still refused.
    refused(&int8, &["already completed"]);
}

/// Issue 25 (minor): `--unroll-k 0` was reported as "the iteration cap max_iter must
/// be …", a flag the command line did not have.
#[test]
fn item_minor_unroll_k_0_names_k_not_max_iter() {
    let dir = tempfile::tempdir().unwrap();
    for mode in ["unrolled", "jfb-k"] {
        let out = dir.path().join(mode);
        let args = [
            &["train"][..],
            &TINY[..],
            &[
                "--quiet",
                "--mode",
                mode,
                "--unroll-k",
                "0",
                "--out",
                p(&out),
            ],
        ]
        .concat();
        let err = refused(&args, &["--unroll-k 0", "differentiated"]);
        assert!(!err.contains("max_iter"), "{err}");
    }
}

/// Issue 25 (minor): command-line values were echoed whole: a 100 kB `--problem` gave
/// 100 kB of stderr. A parse error now echoes at most 80 characters of a value.
#[test]
fn item_minor_a_huge_value_is_echoed_truncated() {
    let huge = "x".repeat(100_000);
    let err = refused(&["train", "--problem", &huge], &["--problem", "more bytes"]);
    assert!(err.len() < 2_000, "{} bytes of stderr", err.len());
}

/// Issue 25 (minor): `bench --out` was checked only after the measurement. A missing
/// directory or a directory as --out is refused before it (exit code 2).
#[test]
fn item_minor_bench_out_is_checked_before_the_measurement() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("no").join("b.json");
    refused(&["bench", "--out", p(&missing)], &["does not exist"]);
    refused(&["bench", "--out", p(dir.path())], &["is a directory"]);
}

/// Issue 25 item 12: `--hjb-penalty 1e308` (and `--terminal-penalty`) reported
/// "Training diverged" with a finite loss. A penalty weight beyond 1e6 is refused
/// before the run, with the flag named.
#[test]
fn item_12_a_huge_penalty_weight_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    for flag in ["--hjb-penalty", "--terminal-penalty"] {
        let out = dir.path().join(&flag[2..]);
        let args = [
            &["train"][..],
            &TINY[..],
            &["--quiet", flag, "1e308", "--out", p(&out)],
        ]
        .concat();
        refused(&args, &[&format!("{flag} 1e308"), "penalty weight"]);
        assert!(!out.exists());
    }
}

/// Issue 25 item 13: `--min-lr` had no upper bound: `--scheduler cosine --min-lr 10`
/// raised the rate to 7.5, `--min-lr 1e308` failed with a network error that named
/// neither. A floor above the learning rate is refused, naming `--min-lr` and `--lr`.
#[test]
fn item_13_min_lr_is_at_most_the_learning_rate() {
    let dir = tempfile::tempdir().unwrap();
    for v in ["10", "1e308"] {
        let out = dir.path().join(v);
        let args = [
            &["train"][..],
            &TINY[..],
            &[
                "--quiet",
                "--scheduler",
                "cosine",
                "--lr",
                "1e-3",
                "--min-lr",
                v,
                "--out",
                p(&out),
            ],
        ]
        .concat();
        refused(&args, &["--min-lr", "--lr"]);
        assert!(!out.exists());
    }
}

/// Issue 25 item 4: `train --mode jfb-k --unroll-k 100000` aborted under an
/// address-space limit (`ulimit -v`): its memory estimate was compared with the
/// machine's MemAvailable only. Under a 2 GiB limit, a run whose estimate is about
/// 3 GB (far below this machine's memory) is refused with the estimate (exit code 2).
#[test]
fn item_4_the_memory_estimate_respects_the_address_space_limit() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let exe = env!("CARGO_BIN_EXE_host-trainer");
    let o = Command::new("sh")
        .arg("-c")
        .arg(format!(
            "ulimit -v 2097152 && exec '{exe}' train --problem quadrotor --epochs 1 --batch 188 --val-size 2 --nt 4 --width 4 --threads 1 --quiet --mode jfb-k --unroll-k 100000 --out '{}'",
            p(&out)
        ))
        .output()
        .unwrap();
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(err.contains("GiB") && err.contains("ulimit"), "{err}");
    assert!(!out.join("metrics.csv").exists());
}

/// The values a flag is fuzzed with (issue 25, the command-line fuzz test). Every
/// numeric flag gets all ten hostile values, except where a value cannot find more than
/// another one already does and costs seconds: a seed flag (any u64 is a valid seed and
/// only seeds a generator) gets −1, 2⁶⁴−1 and NaN, and `quickstart` (whose accepted
/// runs take seconds each) gets the values that its limits refuse or clap rejects, plus
/// 2⁶⁴−1 for its seed.
fn fuzz_values(command: &str, flag: &str) -> Vec<&'static str> {
    use host_support::cli_fuzz::VALUES;
    if flag.ends_with("seed") {
        return vec!["-1", "18446744073709551615", "NaN"];
    }
    if command == "quickstart" {
        return VALUES
            .iter()
            .copied()
            .filter(|v| !["1", "4294967295", "4294967296"].contains(v))
            .collect();
    }
    VALUES.to_vec()
}

/// The command line of one fuzz case: a tiny-budget base command of `command` with
/// the flags `flag` needs to apply (its problem, mode or schedule), then `--flag value`.
fn fuzz_args(command: &str, flag: &str, value: &str, inputs: &Path, out: &Path) -> Vec<String> {
    let bicycles_only = [
        "bicycles",
        "wheelbase",
        "delta-max",
        "accel-max",
        "radius",
        "tracking-weight",
        "interaction-weight",
        "interaction-radius",
    ];
    let (problem, states): (&[&str], _) = if bicycles_only.contains(&flag) {
        (
            &["--problem", "bicycles", "--bicycles", "2"],
            inputs.join("states_b.csv"),
        )
    } else {
        (&["--problem", "quadrotor"], inputs.join("states.csv"))
    };
    let weights = inputs.join("weights.json");
    let (w, s) = (p(&weights).to_owned(), p(&states).to_owned());
    let mut v: Vec<String> = vec![command.to_owned()];
    let mut add = |xs: &[&str]| v.extend(xs.iter().map(|x| x.to_string()));
    let tiny = [
        "--epochs",
        "1",
        "--batch",
        "2",
        "--val-size",
        "2",
        "--nt",
        "4",
        "--width",
        "4",
    ];
    match command {
        "train" => {
            add(problem);
            add(&tiny);
            add(&["--threads", "1", "--quiet"]);
        }
        "grad" | "eval" => add(&["--weights", &w, "--states", &s, "--threads", "1"]),
        "optimal" => {
            add(problem);
            add(&[
                "--nt",
                "4",
                "--states",
                &s,
                "--max-iters",
                "20",
                "--threads",
                "1",
            ]);
        }
        "sample" => {
            add(problem);
            add(&["--count", "2", "--seed", "1"]);
        }
        "export" => add(&["--weights", &w, "--quiet"]),
        "experiment" => add(&[
            "quadrotor",
            "--smoke",
            "--quiet",
            "--seeds",
            "1",
            "--modes",
            "jfb",
            "--threads",
            "1",
        ]),
        "quickstart" => add(&host_support::cli_fuzz::QUICKSTART_BASE),
        _ => {}
    }
    match (command, flag) {
        ("train" | "grad", "unroll-k") => add(&["--mode", "jfb-k"]),
        ("train" | "grad", "damping") => add(&["--mode", "implicit"]),
        ("experiment", "unroll-k") => add(&["--modes", "unrolled"]),
        ("train", "plateau-factor" | "plateau-patience") => add(&["--scheduler", "plateau"]),
        ("train", "restart-period" | "restart-mult") => add(&["--scheduler", "warm-restarts"]),
        ("train", "min-lr") => add(&["--scheduler", "cosine"]),
        _ => {}
    }
    let file_out = ["grad", "eval", "optimal", "sample", "export", "bench"].contains(&command);
    let out = if file_out {
        out.join("result")
    } else {
        out.join("run")
    };
    // A flag of the base line is given again: clap refuses a repeated flag, so drop it.
    if let Some(i) = v.iter().position(|a| *a == format!("--{flag}")) {
        v.drain(i..i + 2);
    }
    v.extend([
        format!("--{flag}"),
        value.to_owned(),
        "--out".into(),
        p(&out).into(),
    ]);
    v
}

/// Issue 25, the fuzz test's bound is counted work: a run's count grows with what its
/// flags ask for. Every epoch of a tiny run adds about the same count (the same rollouts
/// and gradients), and at least its forward and reverse network columns, one each per
/// (state, step) of its batch, each of the size that controller-core's
/// `limits::network_units` gives the run's network.
#[test]
fn item_fuzz_counted_work_grows_with_the_run() {
    let dir = tempfile::tempdir().unwrap();
    let work = |epochs: &str| -> (u64, controller_core::NetworkShape) {
        let out = dir.path().join(format!("e{epochs}"));
        let report = dir.path().join(format!("work{epochs}"));
        let o = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
            .args([
                "train",
                "--problem",
                "quadrotor",
                "--epochs",
                epochs,
                "--batch",
                "2",
            ])
            .args([
                "--val-size",
                "2",
                "--nt",
                "4",
                "--width",
                "128",
                "--threads",
                "1",
            ])
            .args(["--quiet", "--checkpoint-every", "0", "--out", p(&out)])
            .env(host_support::work::REPORT_VAR, &report)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", stderr(&o));
        let units = host_support::work::read_report(&fs::read_to_string(&report).unwrap())
            .expect("one work report");
        let weights: serde_json::Value =
            serde_json::from_slice(&fs::read(out.join("weights.json")).unwrap()).unwrap();
        let net = &weights["header"]["network"];
        let dim = |k: &str| net[k].as_u64().unwrap() as usize;
        let shape = controller_core::NetworkShape {
            input_dim: dim("input_dim"),
            width: dim("width"),
            depth: dim("depth"),
            rank: dim("rank"),
        };
        (units, shape)
    };
    let ((w1, shape), (w2, _), (w4, _)) = (work("1"), work("2"), work("4"));
    assert!(w1 < w2 && w2 < w4, "{w1} {w2} {w4}");
    let per_epoch = w2 - w1;
    // The network columns are the same every epoch; the fixed-point iterations move with
    // the weights, so the epochs agree to within a quarter, not exactly.
    let later = (w4 - w2) as f64 / 2.0;
    assert!(
        (later / per_epoch as f64 - 1.0).abs() < 0.25,
        "{w1} {w2} {w4}"
    );
    let column = controller_core::limits::network_units(&shape).unwrap();
    // jfb: one gradient column (forward) and one second-order column (reverse) per
    // (state, step) of the batch of 2 states × 4 steps. At width 128 the columns outweigh
    // the solves, so a count that misses either pass falls below this.
    assert!(
        per_epoch >= 2 * 2 * 4 * column,
        "{per_epoch} < 16 × {column}"
    );
}

/// The most work units (controller-core's `limits` units, counted by the binary) one
/// fuzz case may do: the bound on a run's time, the same on any machine. The heaviest
/// legitimate case is a `quickstart` epoch of the quadrotor preset with one certified
/// state, about 2.4·10¹⁰ units (mostly its validation pass); every other case is below
/// 10⁸. A case above 10¹¹ does the work of several preset epochs on a tiny budget.
const FUZZ_WORK_LIMIT: u64 = 100_000_000_000;

/// The fuzz cases' watchdog: a guard against a loop that charges no work, never the bound
/// on a run (that is [`FUZZ_WORK_LIMIT`]); generous, so that a loaded or slow machine never
/// trips it.
const WATCHDOG: Duration = Duration::from_secs(300);

/// Issue 25, the command-line fuzz test: every numeric flag of every `host-trainer`
/// subcommand (from its clap definition) with the hostile values of [`fuzz_values`],
/// on tiny budgets, two processes at a time. Each run must exit with 0, 1 or 2, without
/// a panic, a signal or a hang (a 60 s watchdog), write nothing outside `--out` and
/// change no input. It found items 2 and 3 on the commit before their fix.
#[test]
fn item_fuzz_every_numeric_flag_of_host_trainer() {
    use clap::CommandFactory;
    use host_support::cli_fuzz;
    // HOST_TRAINER_FUZZ_EXE runs the cases against another build (the proof that the
    // test finds items 2 and 3 on the commit before their fix); the inputs are made
    // with this one.
    let other = std::env::var_os("HOST_TRAINER_FUZZ_EXE").map(std::path::PathBuf::from);
    let exe = other
        .as_deref()
        .unwrap_or(Path::new(env!("CARGO_BIN_EXE_host-trainer")));
    let seed = tempfile::tempdir().unwrap();
    let inputs = seed.path().join("in");
    fs::create_dir(&inputs).unwrap();
    let t = train(&seed.path().join("q"), &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    fs::copy(
        seed.path().join("q/weights.json"),
        inputs.join("weights.json"),
    )
    .unwrap();
    quadrotor_states(&inputs, 2);
    let row = ["0.1"; 8].join(",");
    fs::write(
        inputs.join("states_b.csv"),
        format!("z0,z1,z2,z3,z4,z5,z6,z7\n{row}\n{row}\n"),
    )
    .unwrap();
    let flags = cli_fuzz::numeric_flags(&host_trainer::cli::Cli::command());
    assert!(flags.len() > 60, "only {} numeric flags found", flags.len());
    let cases: Vec<(String, String, &str)> = flags
        .iter()
        .flat_map(|(c, f)| {
            fuzz_values(c, f)
                .into_iter()
                .map(move |v| (c.clone(), f.clone(), v))
        })
        .collect();
    let next = std::sync::atomic::AtomicUsize::new(0);
    let findings = std::sync::Mutex::new(Vec::<String>::new());
    let heaviest = std::sync::Mutex::new(Vec::<(u64, String)>::new());
    let parsed = std::sync::Mutex::new(std::collections::BTreeSet::<String>::new());
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                let sandbox = tempfile::tempdir().unwrap();
                let inp = sandbox.path().join("in");
                fs::create_dir(&inp).unwrap();
                for e in fs::read_dir(&inputs).unwrap() {
                    let e = e.unwrap();
                    fs::copy(e.path(), inp.join(e.file_name())).unwrap();
                }
                let before = cli_fuzz::snapshot(sandbox.path());
                let out = sandbox.path().join("out");
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some((command, flag, value)) = cases.get(i) else {
                        break;
                    };
                    fs::create_dir(&out).unwrap();
                    let args = fuzz_args(command, flag, value, &inp, &out);
                    let o = cli_fuzz::run(exe, &args, sandbox.path(), &[], WATCHDOG);
                    let mut found = cli_fuzz::check(&o, &args, FUZZ_WORK_LIMIT).err();
                    heaviest
                        .lock()
                        .unwrap()
                        .push((o.work.unwrap_or(0), args.join(" ")));
                    fs::remove_dir_all(&out).unwrap();
                    if found.is_none() && cli_fuzz::snapshot(sandbox.path()) != before {
                        found = Some(format!(
                            "{}: wrote outside --out or changed an input",
                            args.join(" ")
                        ));
                        // Restore the sandbox for the next case.
                        for (rel, bytes) in &before {
                            if let Some(b) = bytes {
                                fs::write(sandbox.path().join(rel), b).unwrap();
                            }
                        }
                    }
                    if !o.stderr.contains("invalid value") {
                        parsed.lock().unwrap().insert(format!("{command} --{flag}"));
                    }
                    if let Some(f) = found {
                        findings.lock().unwrap().push(f);
                    }
                }
            });
        }
    });
    let findings = findings.into_inner().unwrap();
    let mut heaviest = heaviest.into_inner().unwrap();
    heaviest.sort();
    for (w, case) in heaviest.iter().rev().take(6) {
        eprintln!("{w:>14} work units: {case}");
    }
    assert!(
        findings.is_empty(),
        "{} findings of {} cases:\n{}",
        findings.len(),
        cases.len(),
        findings.join("\n")
    );
    // Every flag took at least one of the values past the parser into the command.
    let parsed = parsed.into_inner().unwrap();
    let unparsed: Vec<String> = flags
        .iter()
        .map(|(c, f)| format!("{c} --{f}"))
        .filter(|k| !parsed.contains(k))
        .collect();
    assert!(unparsed.is_empty(), "never parsed: {unparsed:?}");
    eprintln!("fuzzed {} cases of {} flags", cases.len(), flags.len());
}

/// Issue 25 (minor): `eval --alpha 1e-6` doubled the cost and reported no max_iter hits.
/// The summary names the solves that stopped at --max-iter, and a converged run says
/// nothing of them.
#[test]
fn item_minor_eval_reports_solves_that_stop_at_max_iter() {
    let dir = tempfile::tempdir().unwrap();
    let states = quadrotor_states(dir.path(), 3);
    let weights = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../tests/fixtures/quadrotor_w8.weights.json"
    );
    let out = dir.path().join("eval.csv");
    let eval = |extra: &[&str]| {
        let mut args = vec![
            "eval",
            "--weights",
            weights,
            "--states",
            p(&states),
            "--out",
            p(&out),
        ];
        args.extend(extra);
        let o = run(&args);
        assert!(o.status.success(), "{}", stderr(&o));
        stderr(&o)
    };
    let slow = eval(&["--alpha", "1e-6", "--max-iter", "50"]);
    assert!(
        slow.contains("control solves stopped at --max-iter 50 before the tolerance"),
        "{slow}"
    );
    let fine = eval(&[]);
    assert!(!fine.contains("warning"), "{fine}");
}

/// Issue 25 (minor): `experiment fixed-point --trained <a file>` ignored the file and
/// studied the initial network. A `--trained` that is not a directory is refused.
#[test]
fn item_minor_experiment_trained_must_be_a_directory() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("weights.json");
    fs::write(&file, "{}").unwrap();
    let out = dir.path().join("fp");
    for trained in [p(&file), "/nonexistent/run"] {
        refused(
            &[
                "experiment",
                "fixed-point",
                "--smoke",
                "--trained",
                trained,
                "--out",
                p(&out),
            ],
            &["--trained", "is not a directory"],
        );
    }
    assert!(!out.exists(), "nothing was written");
}

/// A one-epoch quadrotor run's weights.json and a states file of `count` states for it,
/// in `dir`.
fn tiny_weights_and_states(dir: &Path, count: &str) -> (PathBuf, PathBuf) {
    let run_dir = dir.join("run");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let states = dir.join("s.csv");
    let o = run(&[
        "sample",
        "--problem",
        "quadrotor",
        "--count",
        count,
        "--seed",
        "1",
        "--out",
        p(&states),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    (run_dir.join("weights.json"), states)
}

/// The second pass of issue 25's audit (2026-12-25): an `--out` that cannot be written
/// (a directory, a path under a file, a FIFO or device, a file inside a run directory
/// that is a directory) is refused before the work, with exit code 2, and the thing in
/// the way is left as it was. Before, `eval`, `grad`, `sample` and `export` did all
/// their work and then failed with exit code 1, `train` trained every epoch first, and
/// the atomic rename replaced a FIFO (or, as root, /dev/null) with a regular file.
#[test]
fn second_pass_an_unusable_out_is_refused_before_the_work() {
    let dir = tempfile::tempdir().unwrap();
    let (w, states) = tiny_weights_and_states(dir.path(), "2");
    let a_dir = dir.path().join("a-dir");
    fs::create_dir(&a_dir).unwrap();
    let a_file = dir.path().join("a-file");
    fs::write(&a_file, "keep").unwrap();
    let under_file = a_file.join("x.csv");
    let fifo = dir.path().join("fifo");
    let made = Command::new("mkfifo").arg(&fifo).status().unwrap();
    assert!(made.success());
    let commands = |out: &Path| -> Vec<Vec<String>> {
        let s = |v: &[&str]| v.iter().map(|x| (*x).to_owned()).collect::<Vec<_>>();
        vec![
            s(&[
                "eval",
                "--weights",
                p(&w),
                "--states",
                p(&states),
                "--out",
                p(out),
            ]),
            s(&[
                "grad",
                "--weights",
                p(&w),
                "--states",
                p(&states),
                "--out",
                p(out),
            ]),
            s(&[
                "sample",
                "--problem",
                "quadrotor",
                "--count",
                "2",
                "--seed",
                "1",
                "--out",
                p(out),
            ]),
            s(&["export", "--weights", p(&w), "--out", p(out)]),
            s(&[
                "optimal",
                "--problem",
                "quadrotor",
                "--nt",
                "4",
                "--states",
                p(&states),
                "--out",
                p(out),
            ]),
        ]
    };
    for (out, needle) in [
        (&a_dir, "is a directory, not a regular file"),
        (&under_file, "is a file, not a directory"),
    ] {
        for args in commands(out) {
            let args: Vec<&str> = args.iter().map(String::as_str).collect();
            refused(&args, &[needle, "--out"]);
        }
    }
    // (Not `refused`: its snapshot of --out would read the FIFO and block.)
    for args in commands(&fifo) {
        let o = run(&args.iter().map(String::as_str).collect::<Vec<_>>());
        let err = stderr(&o);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains("a device, FIFO or socket"), "{args:?}: {err}");
    }
    use std::os::unix::fs::FileTypeExt;
    assert!(
        fs::metadata(&fifo).unwrap().file_type().is_fifo(),
        "the FIFO was replaced"
    );
    assert_eq!(fs::read_to_string(&a_file).unwrap(), "keep");
    // A run directory with a directory where its blob goes: refused before epoch 1.
    let run2 = dir.path().join("run2");
    fs::create_dir_all(run2.join("controller.blob")).unwrap();
    let mut args = vec!["train"];
    args.extend(TINY);
    args.extend(["--quiet", "--threads", "1", "--out", p(&run2)]);
    refused(&args, &["controller.blob", "is a directory"]);
    assert!(!run2.join("metrics.csv").exists());
}

/// A states file without line breaks (/dev/zero, a pipe) grew the reader's buffer
/// without bound (2 GB after 6 s, then an abort); a line beyond 1 MiB is now refused.
#[test]
fn second_pass_a_states_stream_without_lines_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &[]);
    assert!(t.status.success(), "{}", stderr(&t));
    let out = dir.path().join("costs.csv");
    refused(
        &[
            "eval",
            "--weights",
            p(&run_dir.join("weights.json")),
            "--states",
            "/dev/zero",
            "--out",
            p(&out),
        ],
        &["/dev/zero", "longer than 1 MiB"],
    );
}

/// A checkpoint edited to values no run of Adam has (a negative rate trained uphill and
/// exited 0) is refused on --resume, naming the checkpoint; and a cosine run resumed with
/// another --epochs is told which flag changed the period.
#[test]
fn second_pass_an_impossible_checkpoint_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let run_dir = dir.path().join("run");
    let t = train(&run_dir, &["--checkpoint-every", "1"]);
    assert!(t.status.success(), "{}", stderr(&t));
    let ckpt = run_dir.join("checkpoint.json");
    let good = fs::read_to_string(&ckpt).unwrap();
    let mut value: serde_json::Value = serde_json::from_str(&good).unwrap();
    value["adam"]["lr"] = serde_json::json!(-1.0);
    fs::write(&ckpt, serde_json::to_string(&value).unwrap()).unwrap();
    // The tiny run again, resumed to 2 epochs.
    let resumed = |out: &Path, extra: &[&str]| {
        let mut args = vec!["train"];
        args.extend(TINY);
        let epochs = args.iter().position(|a| *a == "--epochs").unwrap();
        args[epochs + 1] = "2";
        args.extend([
            "--quiet",
            "--threads",
            "1",
            "--checkpoint-every",
            "1",
            "--resume",
        ]);
        args.extend(extra);
        args.extend(["--out", p(out)]);
        run(&args)
    };
    let weights = fs::read(run_dir.join("weights.json")).unwrap();
    let o = resumed(&run_dir, &[]);
    let err = stderr(&o);
    assert_eq!(o.status.code(), Some(2), "{err}");
    assert!(
        err.contains("checkpoint.json") && err.contains("learning rate is -1"),
        "{err}"
    );
    assert_eq!(fs::read(run_dir.join("weights.json")).unwrap(), weights);
    // The cosine's period is --epochs (the bicycles' and the swarm's preset schedule).
    let cos = dir.path().join("cos");
    let cosine = ["--scheduler", "cosine"];
    let t = train(&cos, &[&cosine[..], &["--checkpoint-every", "1"]].concat());
    assert!(t.status.success(), "{}", stderr(&t));
    let o = resumed(&cos, &cosine);
    assert_eq!(o.status.code(), Some(2));
    assert!(
        stderr(&o).contains("resumes with its own --epochs 1"),
        "{}",
        stderr(&o)
    );
}

/// `--circles` beyond the number of bicycles was accepted (empty circles spread the
/// layout); it is refused, naming both.
#[test]
fn second_pass_more_circles_than_bicycles_is_refused() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("s.csv");
    refused(
        &[
            "sample",
            "--problem",
            "bicycles",
            "--bicycles",
            "5",
            "--circles",
            "6",
            "--count",
            "1",
            "--seed",
            "0",
            "--out",
            p(&out),
        ],
        &["--circles 6", "5 bicycles"],
    );
}

/// A blob given where weights.json goes said "invalid utf-8 sequence"; it is named as a
/// blob, with the file to pass instead.
#[test]
fn second_pass_a_blob_as_weights_is_named() {
    let dir = tempfile::tempdir().unwrap();
    let (w, states) = tiny_weights_and_states(dir.path(), "1");
    let out = dir.path().join("e.csv");
    refused(
        &[
            "eval",
            "--weights",
            p(&w.with_file_name("controller.blob")),
            "--states",
            p(&states),
            "--out",
            p(&out),
        ],
        &["this is a controller blob", "weights.json"],
    );
}

/// `quickstart --samples 1e7` trained, wrote 1.4 GB of states and only then was refused
/// by simulate's disk estimate; the estimate of its two simulations and the states file
/// now comes before the training.
#[test]
fn second_pass_quickstart_checks_its_simulations_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    refused(
        &[
            "quickstart",
            "--epochs",
            "1",
            "--samples",
            "100000000",
            "--certify-count",
            "1",
            "--out",
            p(&out),
        ],
        &["--samples 100000000", "GiB"],
    );
    assert!(!out.exists());
}

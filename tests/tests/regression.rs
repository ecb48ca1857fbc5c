//! Committed trained blobs with recorded closed-loop figures: this test fails when the
//! controller's result drifts (a change of the network evaluation, the solver, the
//! models or the blob decoding that changes what a deployed controller does).
//!
//! Tolerance: 1e-6 relative on each state's cost and absolute on its final target
//! error. The code is deterministic (libm, no fused operations on the host), so the
//! figures reproduce to the last bit on one machine; the tolerance leaves room for
//! another libm build, not for a behavioural change.
//!
//! Besides the recorded figures, every run checks that the figures are plausible: finite,
//! and a trained controller's mean cost at most [`OPTIMALITY_BOUND`] times the mean
//! optimal cost of the same states (`*_optimal.csv`, from `host-trainer optimal`), with
//! no exemption: a fixture that fails this is retrained, not listed.
//!
//! # Provenance
//!
//! Every file of `tests/fixtures/regression` but the figures is written by a command of
//! `tests/fixtures/regression/provenance.txt`, which gives every flag the bytes depend on
//! (checked by [`the_provenance_pins_every_flag_of_its_commands`]) and states the
//! arithmetic (f32 products, f32 weights). The `*_reproduces_from_its_provenance`
//! tests run those commands in this process (the library behind the `host-trainer`
//! binary, in this test profile) and require the committed files to be identical, byte
//! for byte; they train with different thread counts, since the bytes must not depend on
//! them.
//!
//! # Re-blessing
//!
//! Regenerate deliberately with `scripts/make-regression-blobs.sh`. Only
//! `BLESS_REGRESSION=1` writes the `.sil.json` files (any other value, or none, checks).
//! A bless prints the old figures against the new ones and refuses (the test fails,
//! nothing is written) when any figure moves by more than [`BLESS_BOUND`] unless
//! `BLESS_ALLOW_CHANGE=1` is set too; the plausibility checks and the comparison with
//! the file just written run in bless mode as well. Review the printed table and the
//! diff before committing.

use std::path::{Path, PathBuf};

use controller_core::blob::Blob;
use firmware_sim::cli::{ScenarioArgs, SimulateArgs};
use firmware_sim::commands::simulate;
use host_support::args::SolverMethod;
use host_support::states::read_states;
use serde_json::{json, Value};

const TOL: f64 = 1e-6;

/// The largest accepted ratio of a fixture controller's mean closed-loop cost to the mean
/// optimal cost of the same states (issue 24: bounded by the optimum, not by doing
/// nothing). Measured at the last bless: quadrotor_w16 1.144, bicycles5_w16 1.162.
const OPTIMALITY_BOUND: f64 = 1.5;

/// The largest change a re-bless accepts without `BLESS_ALLOW_CHANGE=1`: relative on
/// each state's cost, absolute on its target error. Well above another libm's last bits,
/// well below any change of what the controller does.
const BLESS_BOUND: f64 = 1e-4;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/regression")
}

/// `true` only when the variable is set to exactly `1`.
fn flag(name: &str) -> bool {
    std::env::var_os(name).is_some_and(|v| v == "1")
}

fn nominal() -> ScenarioArgs {
    ScenarioArgs::default()
}

/// Simulates `name.blob` on `states` and returns (cost, target error) per state.
fn figures(name: &str, states: &str) -> Vec<(f64, f64)> {
    figures_with(name, states, SolverMethod::Gradient).0
}

/// [`figures`] with a chosen solve method; also the mean fixed-point iterations per step.
fn figures_with(name: &str, states: &str, solver: SolverMethod) -> (Vec<(f64, f64)>, f64) {
    let out = tempfile::tempdir().unwrap();
    let report = simulate(&SimulateArgs {
        blob: fixtures().join(format!("{name}.blob")),
        states: Some(fixtures().join(states)),
        samples: None,
        seed: 0,
        scenario: nominal(),
        solver,
        out: out.path().to_path_buf(),
        quiet: true,
    })
    .unwrap();
    let csv = std::fs::read_to_string(out.path().join("per_state.csv")).unwrap();
    let rows = csv
        .lines()
        .skip(1)
        .map(|l| {
            let f: Vec<&str> = l.split(',').collect();
            (f[1].parse().unwrap(), f[2].parse().unwrap())
        })
        .collect();
    (rows, report.iterations_mean)
}

/// The blob's header and weights (widened to f64), and the states.
fn load(
    name: &str,
    states: &str,
) -> (
    controller_core::blob::BlobHeader,
    Vec<f64>,
    host_support::states::StateSet,
) {
    let bytes = std::fs::read(fixtures().join(format!("{name}.blob"))).unwrap();
    let blob = Blob::decode(&bytes).unwrap();
    let header = blob.header().clone();
    let params = blob.weight_iter().map(f64::from).collect();
    let set = read_states(&fixtures().join(states), header.state_dim as usize).unwrap();
    (header, params, set)
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

/// The column `cost` of an `optimal` output (one row per state, in the states' order).
fn optimal_costs(path: &Path) -> Vec<f64> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("{}: {e} (see provenance.txt)", path.display()));
    let mut lines = text.lines();
    let header: Vec<&str> = lines.next().unwrap().split(',').collect();
    let col = header.iter().position(|h| *h == "cost").unwrap();
    lines
        .map(|l| l.split(',').nth(col).unwrap().parse().unwrap())
        .collect()
}

/// Checks that hold for any sensible trained controller, recorded or not: one finite
/// figure per state, no state below its optimal cost (the open-loop optimum bounds every
/// control sequence of the same discrete problem from below, so a controller under it
/// means that the optimal costs are not those of these states), and a mean cost at most
/// [`OPTIMALITY_BOUND`] times the mean optimal cost.
fn check_plausible(name: &str, states: &str, got: &[(f64, f64)]) {
    let (_, _, set) = load(name, states);
    assert_eq!(got.len(), set.len(), "{name}: one figure per state");
    assert!(
        got.iter()
            .all(|(c, e)| c.is_finite() && *c > 0.0 && e.is_finite()),
        "{name}: non-finite or non-positive figures {got:?}"
    );
    let optimal_file = states.replace("_states.csv", "_optimal.csv");
    let optimal = optimal_costs(&fixtures().join(&optimal_file));
    assert_eq!(
        optimal.len(),
        got.len(),
        "{name}: one optimal cost per state"
    );
    for (i, ((c, _), o)) in got.iter().zip(&optimal).enumerate() {
        // 1e-6 relative: room for an optimum found slightly short (the solver stops at a
        // projected-gradient norm of 1e-8), far below the closest state's real gap
        // (4.9 % on the quadrotor at the last bless).
        assert!(
            *c >= o * (1.0 - 1e-6),
            "{name} state {i}: closed-loop cost {c} below the optimal {o} of {optimal_file}"
        );
    }
    let trained = mean(got.iter().map(|g| g.0));
    let best = mean(optimal.iter().copied());
    eprintln!(
        "{name}: mean cost {trained:.6}, {:.3} times the mean optimal cost {best:.6}",
        trained / best
    );
    assert!(
        trained <= OPTIMALITY_BOUND * best,
        "{name}: the controller's mean cost {trained} is more than {OPTIMALITY_BOUND} times \
         the mean optimal cost {best} ({optimal_file}); retrain it (provenance.txt)"
    );
}

/// The recorded figures of `path`, if the file exists.
fn recorded(path: &std::path::Path) -> Option<(Vec<f64>, Vec<f64>)> {
    let text = std::fs::read_to_string(path).ok()?;
    let doc: Value = serde_json::from_str(&text).unwrap();
    let cost = serde_json::from_value(doc["cost"].clone()).unwrap();
    let err = serde_json::from_value(doc["target_error"].clone()).unwrap();
    Some((cost, err))
}

/// Prints the recorded figures against the new ones and returns the largest change
/// (relative on costs, absolute on target errors; infinite if the counts differ).
fn compare_for_bless(name: &str, old: &(Vec<f64>, Vec<f64>), got: &[(f64, f64)]) -> f64 {
    eprintln!("{name}: recorded -> new (cost, target error)");
    let mut worst: f64 = if old.0.len() == got.len() {
        0.0
    } else {
        f64::INFINITY
    };
    for (i, ((c, e), (oc, oe))) in got.iter().zip(old.0.iter().zip(&old.1)).enumerate() {
        let dc = (c - oc).abs() / oc.abs();
        let de = (e - oe).abs();
        worst = worst.max(dc).max(de);
        eprintln!("  state {i}: cost {oc} -> {c} ({dc:.2e} relative), target error {oe} -> {e} ({de:.2e})");
    }
    eprintln!(
        "  {} recorded states, {} new; largest change {worst:.3e} (bound {BLESS_BOUND:.0e})",
        old.0.len(),
        got.len()
    );
    worst
}

/// Writes the figures (bless mode), after showing and bounding the change.
fn bless(name: &str, states: &str, got: &[(f64, f64)], path: &std::path::Path) {
    match recorded(path) {
        Some(old) => {
            let worst = compare_for_bless(name, &old, got);
            assert!(
                worst.is_finite() && worst <= BLESS_BOUND || flag("BLESS_ALLOW_CHANGE"),
                "{name}: refusing to re-bless a change of {worst:.3e} (> {BLESS_BOUND:.0e}); \
                 review the figures above and rerun with BLESS_ALLOW_CHANGE=1 to accept them"
            );
        }
        None => eprintln!(
            "{name}: no recorded figures yet, recording {} states",
            got.len()
        ),
    }
    let doc = json!({
        "blob": format!("{name}.blob"),
        "states": states,
        "scenario": "nominal",
        "cost": got.iter().map(|g| g.0).collect::<Vec<_>>(),
        "target_error": got.iter().map(|g| g.1).collect::<Vec<_>>(),
    });
    std::fs::write(path, serde_json::to_string_pretty(&doc).unwrap() + "\n").unwrap();
}

fn check(name: &str, states: &str) {
    let got = figures(name, states);
    check_plausible(name, states, &got);
    let path = fixtures().join(format!("{name}.sil.json"));
    if flag("BLESS_REGRESSION") {
        bless(name, states, &got, &path);
    }
    let (want_cost, want_err) = recorded(&path).unwrap_or_else(|| {
        panic!(
            "{}: missing (run scripts/make-regression-blobs.sh)",
            path.display()
        )
    });
    assert_eq!(got.len(), want_cost.len(), "{name}: number of states");
    for (i, ((c, e), (wc, we))) in got.iter().zip(want_cost.iter().zip(&want_err)).enumerate() {
        assert!(
            (c - wc).abs() <= TOL * wc.abs(),
            "{name} state {i}: cost {c} drifted from the recorded {wc}"
        );
        assert!(
            (e - we).abs() <= TOL,
            "{name} state {i}: target error {e} drifted from the recorded {we}"
        );
    }
}

#[test]
fn trained_quadrotor_blob_reproduces_its_recorded_closed_loop() {
    check("quadrotor_w16", "quadrotor_states.csv");
}

#[test]
fn trained_bicycles_blob_reproduces_its_recorded_closed_loop() {
    check("bicycles5_w16", "bicycles5_states.csv");
}

/// The three numbers of the README's sentence on the Newton solve ("On the trained
/// 5-bicycle regression blob it takes N iterations per step instead of G, and the
/// closed-loop costs agree within R relative").
fn readme_newton_figures() -> (String, String, String) {
    let readme =
        std::fs::read_to_string(PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../README.md"))
            .unwrap();
    let text = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    let after = |s: &str, key: &str| -> String {
        let at = s
            .find(key)
            .unwrap_or_else(|| panic!("README: `{key}` not found"));
        s[at + key.len()..]
            .split(|c: char| c.is_whitespace() || c == ',')
            .next()
            .unwrap()
            .to_owned()
    };
    let start = text
        .find("On the trained 5-bicycle regression blob it takes ")
        .expect("README: the Newton sentence");
    let s = &text[start..];
    (
        after(s, "it takes "),
        after(s, "instead of "),
        after(s, "agree within "),
    )
}

/// The Newton solve in the closed loop: the trained bicycle controller's costs and
/// target errors stay those of the gradient iteration (both stop at the blob's
/// tolerance, so the controls differ by about that much), with far fewer iterations per
/// step. The figures the README quotes (iterations per step of each method, the largest
/// relative cost difference) are the measured ones, rounded as printed there, so the
/// test allows no more than the quoted difference (which RESULTS.md cites too), and a
/// re-blessed fixture that changes them fails until the README says what it measures.
#[test]
fn newton_solver_keeps_the_bicycles_closed_loop() {
    let (gradient, it_gradient) = figures_with(
        "bicycles5_w16",
        "bicycles5_states.csv",
        SolverMethod::Gradient,
    );
    let (newton, it_newton) = figures_with(
        "bicycles5_w16",
        "bicycles5_states.csv",
        SolverMethod::Newton,
    );
    assert!(
        it_newton * 10.0 < it_gradient,
        "{it_newton} vs {it_gradient} iterations per step"
    );
    let (q_newton, q_gradient, q_rel) = readme_newton_figures();
    // The quoted difference, as printed with one decimal ("2.4e-4"): anything that rounds
    // to it is below its value plus half a unit of that decimal.
    let quoted_rel: f64 = q_rel.parse().unwrap();
    let exponent: i32 = q_rel.split('e').nth(1).unwrap().parse().unwrap();
    let bound = quoted_rel + 0.05 * 10f64.powi(exponent);
    let mut worst: f64 = 0.0;
    for (i, ((cg, eg), (cn, en))) in gradient.iter().zip(&newton).enumerate() {
        let rel = (cg - cn).abs() / cg.abs();
        worst = worst.max(rel);
        assert!(
            rel < bound,
            "state {i}: cost {cn} (newton) vs {cg} (gradient), {rel:.2e} relative, more than the README's {q_rel}"
        );
        // Both solves stop at tol 1e-4, and the interior controls of a trained controller
        // then differ by about that much per step; over 60 steps the target errors of the
        // re-blessed fixture differ by up to 1.9e-3 relative (the stalled fixture before
        // it had every control on a bound, where both methods land on the same point).
        assert!(
            (eg - en).abs() <= 1e-2 * eg.abs().max(1e-2),
            "state {i}: target error {en} vs {eg}"
        );
    }
    eprintln!(
        "bicycles5_w16: {it_newton:.1} (newton) vs {it_gradient:.1} (gradient) iterations per \
         step, costs within {worst:.1e} relative"
    );
    assert_eq!(
        (
            format!("{it_newton:.1}"),
            format!("{it_gradient:.1}"),
            format!("{worst:.1e}")
        ),
        (q_newton, q_gradient, q_rel),
        "measured (newton iterations, gradient iterations, cost difference) vs the README's"
    );
}

/// "Nominal costs match `host-trainer eval` to 1e-3" (README) on the bicycles: the f32
/// controller of the blob in the simulator against the trainer's f64 evaluation of the
/// same weights (pipeline.rs checks the quadrotor).
#[test]
fn bicycles_nominal_costs_match_the_trainers_evaluation() {
    let name = "bicycles5_w16";
    let states = "bicycles5_states.csv";
    let (header, params, set) = load(name, states);
    let sil = figures(name, states);
    let eval = host_trainer::commands::evaluate_costs(
        &header,
        &params,
        &set,
        header.solver,
        controller_core::fixed_point::Method::Gradient,
    )
    .unwrap();
    assert_eq!(sil.len(), eval.len());
    for (i, ((a, _), b)) in sil.iter().zip(&eval).enumerate() {
        let rel = (a - b).abs() / b.abs();
        assert!(
            rel <= 1e-3,
            "state {i}: SIL cost {a} vs eval {b} (relative {rel:.2e})"
        );
    }
}

// ---------------------------------------------------------------------------------------
// Provenance: the fixtures reproduce from the commands of provenance.txt
// ---------------------------------------------------------------------------------------

/// One entry of `provenance.txt`: the file it writes and the `host-trainer` arguments
/// (subcommand first) that write it.
struct Recipe {
    file: String,
    args: Vec<String>,
}

/// The entries of `provenance.txt`, in order (`#` comments and blank lines dropped,
/// indented lines continuing the entry above; the format that
/// `scripts/make-regression-blobs.sh` reads too).
fn provenance() -> Vec<Recipe> {
    let text = std::fs::read_to_string(fixtures().join("provenance.txt")).unwrap();
    let mut entries: Vec<Vec<String>> = Vec::new();
    for line in text.lines() {
        if line.starts_with('#') || line.trim().is_empty() {
            continue;
        }
        let words = line.split_whitespace().map(str::to_owned);
        match entries.last_mut() {
            Some(entry) if line.starts_with([' ', '\t']) => entry.extend(words),
            _ => entries.push(words.collect()),
        }
    }
    entries
        .into_iter()
        .map(|mut words| Recipe {
            file: words.remove(0),
            args: words,
        })
        .collect()
}

/// Runs `recipe` in this process into `dir`, as the script runs it in the outputs'
/// directory: arguments that name an earlier entry's file are that file in `dir`.
fn make(recipe: &Recipe, dir: &Path, earlier: &[String]) {
    let mut args: Vec<std::ffi::OsString> = vec!["host-trainer".into()];
    for a in &recipe.args {
        args.push(if earlier.contains(a) {
            dir.join(a).into()
        } else {
            a.into()
        });
    }
    let train = recipe.args[0] == "train";
    let out = dir.join(if train {
        format!("{}.run", recipe.file)
    } else {
        recipe.file.clone()
    });
    args.extend(["--out".into(), out.clone().into()]);
    if train {
        args.push("--quiet".into());
    }
    host_trainer::app::main_from(args)
        .unwrap_or_else(|e| panic!("{}: the command of provenance.txt failed: {e}", recipe.file));
    if train {
        std::fs::copy(out.join("controller.blob"), dir.join(&recipe.file)).unwrap();
    }
}

/// Writes `file` into a temporary directory with its command of `provenance.txt` (and
/// the earlier entries it reads, the states), on a pool of `threads` worker threads, and
/// requires each file made to equal the committed one, byte for byte.
fn reproduce(file: &str, threads: usize) {
    let dir = tempfile::tempdir().unwrap();
    let recipes = provenance();
    let target = recipes
        .iter()
        .position(|r| r.file == file)
        .unwrap_or_else(|| panic!("provenance.txt has no entry for {file}"));
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .unwrap();
    let mut made = Vec::new();
    for (i, r) in recipes.iter().enumerate().take(target + 1) {
        if i != target && !recipes[target].args.contains(&r.file) {
            continue;
        }
        let start = std::time::Instant::now();
        pool.install(|| make(r, dir.path(), &made));
        eprintln!(
            "{}: made in {:.1} s on {threads} threads",
            r.file,
            start.elapsed().as_secs_f64()
        );
        made.push(r.file.clone());
    }
    for file in &made {
        let new = std::fs::read(dir.path().join(file)).unwrap();
        let committed = std::fs::read(fixtures().join(file)).unwrap();
        let first = new.iter().zip(&committed).position(|(a, b)| a != b);
        assert!(
            new == committed,
            "{file}: the command of provenance.txt writes other bytes than the committed file \
             ({} against {} bytes, first difference at byte {first:?}); if the change is \
             deliberate, run scripts/make-regression-blobs.sh",
            new.len(),
            committed.len()
        );
    }
}

// One test per file, so that they run side by side. The committed files were made by
// the release binary on two worker threads; the trainings here run on one, the optimal
// solves (parallel over the states) on three.

#[test]
fn quadrotor_blob_reproduces_from_its_provenance() {
    reproduce("quadrotor_w16.blob", 1);
}

#[test]
fn quadrotor_optimum_reproduces_from_its_provenance() {
    reproduce("quadrotor_optimal.csv", 3);
}

#[test]
fn bicycles5_blob_reproduces_from_its_provenance() {
    reproduce("bicycles5_w16.blob", 1);
}

#[test]
fn bicycles5_optimum_reproduces_from_its_provenance() {
    reproduce("bicycles5_optimal.csv", 3);
}

/// Every entry of `provenance.txt` is reproduced by one of the tests above.
#[test]
fn every_fixture_of_the_provenance_is_reproduced() {
    let reproduced = [
        "quadrotor_w16.blob",
        "quadrotor_optimal.csv",
        "bicycles5_w16.blob",
        "bicycles5_optimal.csv",
    ];
    let recipes = provenance();
    for r in &recipes {
        let read_by = |f: &str| {
            recipes
                .iter()
                .any(|t| t.file == f && t.args.contains(&r.file))
        };
        assert!(
            reproduced.contains(&r.file.as_str()) || reproduced.iter().any(|f| read_by(f)),
            "{}: add a test that reproduces it",
            r.file
        );
    }
    // Every committed file but the recorded figures and this list comes from there.
    for entry in std::fs::read_dir(fixtures()).unwrap() {
        let name = entry.unwrap().file_name().into_string().unwrap();
        assert!(
            name.ends_with(".sil.json")
                || name == "provenance.txt"
                || recipes.iter().any(|r| r.file == name),
            "{name}: not written by a command of provenance.txt"
        );
    }
}

/// The flags of a command that `provenance.txt` need not give (every other flag that
/// takes a value must be given), and when: `None` always, `Some(words)` unless one of
/// those words is given (the flags that apply only to other modes, schedules or
/// problems; the command refuses them here).
const UNPINNED: &[(&str, Option<&[&str]>, &str)] = &[
    ("out", None, "the runner gives it"),
    (
        "threads",
        None,
        "the bytes do not depend on it (the reproduce tests use 1 and 3 threads, the committed files 2)",
    ),
    ("constants", None, "registered problems only"),
    (
        "weights",
        None,
        "optimal: the reference must not start from the controller it judges",
    ),
    ("bicycles", Some(&["bicycles"]), "the bicycles only"),
    (
        "start-epochs",
        None,
        "applies only with --starts K > 1; the fixtures pin --starts 1",
    ),
    ("unroll-k", Some(&["unrolled", "jfb-k"]), "--mode unrolled and jfb-k only"),
    ("damping", Some(&["implicit"]), "--mode implicit only"),
    ("plateau-factor", Some(&["plateau"]), "--scheduler plateau only"),
    ("plateau-patience", Some(&["plateau"]), "--scheduler plateau only"),
    (
        "min-lr",
        Some(&["plateau", "cosine", "warm-restarts"]),
        "not with --scheduler constant",
    ),
    ("restart-period", Some(&["warm-restarts"]), "--scheduler warm-restarts only"),
    ("restart-mult", Some(&["warm-restarts"]), "--scheduler warm-restarts only"),
    (
        "supervised-steps",
        None,
        "only with --supervised-start S > 0 (the recipes pin it to 0: no supervised start)",
    ),
    ("supervised-batch", None, "only with --supervised-start S > 0"),
    ("supervised-lr", None, "only with --supervised-start S > 0"),
    ("supervised-tol", None, "only with --supervised-start S > 0"),
    ("supervised-weight", None, "only with --supervised-start S > 0"),
    ("supervised-epochs", None, "only with --supervised-start S > 0"),
];

/// Every flag that takes a value, of every command of `provenance.txt`, is given there
/// (but those of [`UNPINNED`]): a preset or a default that changes cannot change the
/// fixtures, and a flag added to `train` later fails here until the provenance gives it.
/// The problem constants of the other problem are refused by the commands, so only the
/// recipe's own problem's are required.
#[test]
fn the_provenance_pins_every_flag_of_its_commands() {
    let cli = <host_trainer::cli::Cli as clap::CommandFactory>::command();
    let mut checked = 0;
    for r in provenance() {
        let sub = cli
            .find_subcommand(&r.args[0])
            .unwrap_or_else(|| panic!("{}: no subcommand {}", r.file, r.args[0]));
        let given = |long: &str| {
            r.args
                .iter()
                .any(|a| a == &format!("--{long}") || a.starts_with(&format!("--{long}=")))
        };
        let problem = r
            .args
            .iter()
            .position(|a| a == "--problem")
            .map(|i| r.args[i + 1].as_str());
        for arg in sub.get_arguments() {
            let Some(long) = arg.get_long() else { continue };
            if !arg.get_action().takes_values() {
                continue; // switches (--quiet, --resume, --help) change no bytes
            }
            let other_problem = match arg.get_help_heading() {
                Some("Quadrotor constants") => problem != Some("quadrotor"),
                Some("Bicycle constants") => problem != Some("bicycles"),
                _ => false,
            };
            let exempt = UNPINNED.iter().any(|(name, unless, _)| {
                *name == long
                    && unless
                        .is_none_or(|words| !words.iter().any(|w| r.args.iter().any(|a| a == w)))
            });
            if other_problem || exempt {
                continue;
            }
            assert!(
                given(long),
                "{}: provenance.txt does not give --{long} to `{}`; pin it (its default may \
                 change) or list it in UNPINNED with the reason",
                r.file,
                r.args[0]
            );
            checked += 1;
        }
    }
    // Six commands with 13 to 53 pinned flags each.
    assert!(checked > 100, "only {checked} flags checked");
}

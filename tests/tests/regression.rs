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
//! and a trained controller's mean cost below that of doing nothing (u = 0 on every
//! step, simulated by the same closed loop), with no exemption: a fixture that fails
//! this is retrained, not listed (`bicycles5_w16`, trained before the bicycle
//! initialisation fix, was retrained by `scripts/make-regression-blobs.sh`).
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

use std::path::PathBuf;

use controller_core::blob::Blob;
use controller_core::fixed_point::Termination;
use controller_core::Problem;
use firmware_sim::cli::{ScenarioArgs, SimulateArgs};
use firmware_sim::commands::simulate;
use firmware_sim::scenario::Scenario;
use firmware_sim::sim::{ClosedLoop, Policy, StepInfo};
use host_support::args::SolverMethod;
use host_support::states::read_states;
use serde_json::{json, Value};

const TOL: f64 = 1e-6;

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

/// Doing nothing: u = 0 on every step.
struct ZeroControl(usize, usize);

impl Policy for ZeroControl {
    fn state_dim(&self) -> usize {
        self.0
    }
    fn control_dim(&self) -> usize {
        self.1
    }
    fn reset(&mut self) {}
    fn control(&mut self, _t: f64, _z: &[f64], u: &mut [f64]) -> StepInfo {
        u.fill(0.0);
        StepInfo {
            iterations: 0,
            termination: Termination::Converged,
            residual: 0.0,
        }
    }
}

fn mean(v: impl Iterator<Item = f64>) -> f64 {
    let (s, n) = v.fold((0.0, 0usize), |(s, n), x| (s + x, n + 1));
    s / n as f64
}

/// Checks that hold for any sensible trained controller, recorded or not: one finite
/// figure per state, and a mean cost below doing nothing.
fn check_plausible(name: &str, states: &str, got: &[(f64, f64)]) {
    let (header, _, set) = load(name, states);
    assert_eq!(got.len(), set.len(), "{name}: one figure per state");
    assert!(
        got.iter()
            .all(|(c, e)| c.is_finite() && *c > 0.0 && e.is_finite()),
        "{name}: non-finite or non-positive figures {got:?}"
    );
    let model = controller_core::ProblemModel::<f64>::from_record(&header.problem).unwrap();
    let lp = ClosedLoop::new(model, Scenario::Nominal).expect("the nominal scenario applies");
    let mut zero = ZeroControl(model.state_dim(), model.control_dim());
    let idle = mean(
        set.iter()
            .enumerate()
            .map(|(i, z0)| lp.run(&mut zero, i, z0).unwrap().1.cost),
    );
    let trained = mean(got.iter().map(|g| g.0));
    assert!(
        trained < idle,
        "{name}: the controller's mean cost {trained} is not below doing nothing ({idle})"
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

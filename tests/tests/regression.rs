//! Committed trained blobs with recorded closed-loop figures: this test fails when the
//! controller's result drifts (a change of the network evaluation, the solver, the
//! models or the blob decoding that changes what a deployed controller does).
//!
//! Tolerance: 1e-6 relative on each state's cost and absolute on its final target
//! error. The code is deterministic (libm, no fused operations on the host), so the
//! figures reproduce to the last bit on one machine; the tolerance leaves room for
//! another libm build, not for a behavioural change.
//!
//! Regenerate deliberately with `scripts/make-regression-blobs.sh` (it sets
//! `BLESS_REGRESSION=1`).

use std::path::PathBuf;

use firmware_sim::cli::{simulate, ScenarioArgs, ScenarioKind, SimulateArgs};
use host_trainer::cli::SolverMethod;
use serde_json::{json, Value};

const TOL: f64 = 1e-6;

fn fixtures() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("fixtures/regression")
}

fn nominal() -> ScenarioArgs {
    ScenarioArgs {
        scenario: ScenarioKind::Nominal,
        substeps: 8,
        sigma: 0.01,
        noise_seed: 0,
        accel: 0.05,
        torque: 0.0,
        parameter: None,
        fraction: None,
        limit: 1.0,
    }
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

fn check(name: &str, states: &str) {
    let got = figures(name, states);
    let path = fixtures().join(format!("{name}.sil.json"));
    if std::env::var_os("BLESS_REGRESSION").is_some() {
        let doc = json!({
            "blob": format!("{name}.blob"),
            "states": states,
            "scenario": "nominal",
            "cost": got.iter().map(|g| g.0).collect::<Vec<_>>(),
            "target_error": got.iter().map(|g| g.1).collect::<Vec<_>>(),
        });
        std::fs::write(&path, serde_json::to_string_pretty(&doc).unwrap() + "\n").unwrap();
        return;
    }
    let text = std::fs::read_to_string(&path).unwrap_or_else(|e| {
        panic!(
            "{}: {e} (run scripts/make-regression-blobs.sh)",
            path.display()
        )
    });
    let doc: Value = serde_json::from_str(&text).unwrap();
    let want_cost: Vec<f64> = serde_json::from_value(doc["cost"].clone()).unwrap();
    let want_err: Vec<f64> = serde_json::from_value(doc["target_error"].clone()).unwrap();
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

/// The Newton solve in the closed loop: the trained bicycle controller's costs and
/// target errors stay those of the gradient iteration (both stop at the blob's
/// tolerance, so the controls differ by about that much; measured: costs within
/// 2.4e-4 relative), with far fewer
/// iterations per step.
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
    for (i, ((cg, eg), (cn, en))) in gradient.iter().zip(&newton).enumerate() {
        assert!(
            (cg - cn).abs() <= 1e-3 * cg.abs(),
            "state {i}: cost {cn} (newton) vs {cg} (gradient)"
        );
        assert!(
            (eg - en).abs() <= 1e-3 * eg.abs().max(1e-2),
            "state {i}: target error {en} vs {eg}"
        );
    }
}

//! `host-trainer experiment`: the smoke path end to end, resume and skip, and the
//! accelerated (Newton) control solve against controller-core's fixed point on the
//! oracles of docs/problems.md.

use std::path::Path;

use controller_core::fixed_point::{fixed_point, scratch_len, FixedPointSettings, Termination};
use controller_core::models::{Bicycles, Quadrotor};
use host_trainer::experiment::newton::newton_fixed_point;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

#[path = "../../controller-core/tests/common/oracles.rs"]
mod oracles;
use oracles::{bicycle_case, costate_for, lambert_w0, steering_root, tight};

fn run(args: &[&str]) -> Result<(), host_trainer::Error> {
    let mut argv = vec!["host-trainer", "experiment"];
    argv.extend_from_slice(args);
    host_trainer::app::main_from(argv)
}

fn assert_png(path: &Path) {
    let bytes = std::fs::read(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert_eq!(&bytes[..8], b"\x89PNG\r\n\x1a\n", "{}", path.display());
    let img = image::load_from_memory_with_format(&bytes, image::ImageFormat::Png).unwrap();
    assert!(img.width() >= 800 && img.height() >= 600);
}

fn read_json(path: &Path) -> serde_json::Value {
    serde_json::from_slice(&std::fs::read(path).unwrap()).unwrap()
}

#[test]
fn smoke_experiment_writes_figure_tables_and_skips_on_rerun() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b5");
    let command = [
        "bicycles5",
        "--smoke",
        "--quiet",
        "--seeds",
        "2",
        "--out",
        out.to_str().unwrap(),
    ];
    run(&command).unwrap();

    assert_png(&out.join("figures/bicycles5.png"));
    let results = read_json(&out.join("results.json"));
    let modes = results["modes"].as_array().unwrap();
    let names: Vec<&str> = modes.iter().map(|m| m["mode"].as_str().unwrap()).collect();
    assert_eq!(names, ["jfb", "jfb-diag", "implicit", "unrolled"]);
    assert_eq!(results["runs"].as_array().unwrap().len(), 8);
    let optimum = results["reference"]["mean_optimal_cost"].as_f64().unwrap();
    assert!(optimum > 0.0);
    let runs = results["runs"].as_array().unwrap();
    for m in modes {
        assert_eq!(m["finished"], 2, "{m}");
        let mode = m["mode"].as_str().unwrap();
        let of_mode: Vec<&serde_json::Value> = runs.iter().filter(|r| r["mode"] == mode).collect();
        assert_eq!(of_mode.len(), 2, "{mode}");
        for r in &of_mode {
            // The open-loop optimum bounds every closed-loop controller from below (on
            // the same states), so a controller trained for 2 smoke epochs is above it.
            let learned = r["learned_reference_cost"].as_f64().unwrap();
            let gap = r["gap_percent"].as_f64().unwrap();
            assert!(
                learned > optimum,
                "{mode}: learned {learned} vs optimum {optimum}"
            );
            assert!(gap > 0.0, "{mode}: gap {gap} %");
            assert!(r["final_val_loss"].as_f64().unwrap() > 0.0, "{r}");
        }
        // The mode's means are the means over its two runs.
        for (key, field) in [
            ("final_val_loss", "final_val_loss"),
            ("gap_percent", "gap_percent"),
        ] {
            let mean = of_mode
                .iter()
                .map(|r| r[field].as_f64().unwrap())
                .sum::<f64>()
                / 2.0;
            let got = m[key]["mean"].as_f64().unwrap();
            assert!(
                (got - mean).abs() <= 1e-12 * mean.abs(),
                "{mode} {key}: {got} vs {mean}"
            );
        }
    }
    let md = std::fs::read_to_string(out.join("results.md")).unwrap();
    for mode in ["jfb", "jfb-diag", "implicit", "unrolled"] {
        assert_eq!(
            md.lines()
                .filter(|l| l.starts_with(&format!("| {mode} |")))
                .count(),
            1,
            "{md}"
        );
    }

    // A second invocation trains nothing: every summary is untouched.
    let summaries: Vec<_> = ["jfb-s0", "implicit-s1", "unrolled-s0"]
        .iter()
        .map(|r| out.join("runs").join(r).join("summary.json"))
        .collect();
    let before: Vec<_> = summaries
        .iter()
        .map(|p| {
            (
                std::fs::read(p).unwrap(),
                std::fs::metadata(p).unwrap().modified().unwrap(),
            )
        })
        .collect();
    run(&command).unwrap();
    for (p, (bytes, mtime)) in summaries.iter().zip(&before) {
        assert_eq!(&std::fs::read(p).unwrap(), bytes);
        assert_eq!(&std::fs::metadata(p).unwrap().modified().unwrap(), mtime);
    }
}

#[test]
fn unfinished_runs_resume_from_their_checkpoint() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("q");
    let o = out.to_str().unwrap();
    let base = [
        "quadrotor",
        "--smoke",
        "--quiet",
        "--seeds",
        "1",
        "--modes",
        "jfb",
    ];
    let with = |epochs: &'static str| {
        let mut v = base.to_vec();
        v.extend(["--epochs", epochs, "--out", o]);
        v
    };
    run(&with("2")).unwrap();
    let run_dir = out.join("runs/jfb-s0");
    assert_eq!(
        read_json(&run_dir.join("summary.json"))["epochs_completed"],
        2
    );
    run(&with("3")).unwrap();
    let s = read_json(&run_dir.join("summary.json"));
    assert_eq!(s["epochs_completed"], 3);
    assert_eq!(s["resumed_from_epoch"], 2);
    assert_png(&out.join("figures/quadrotor.png"));
    // Fewer epochs than done is refused with a usage error.
    let e = run(&with("1")).unwrap_err();
    assert!(
        matches!(
            e,
            host_trainer::Error::Usage(_) | host_trainer::Error::Input { .. }
        ),
        "{e}"
    );
}

#[test]
fn unrolled_runs_over_the_memory_cap_are_stopped_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("b20");
    let o = out.to_str().unwrap();
    // The smoke unrolled tape (4 × 10 × 5 × 41 × 8 bytes ≈ 64 KiB) exceeds a 16 KiB cap.
    let argv = [
        "bicycles20",
        "--smoke",
        "--quiet",
        "--seeds",
        "1",
        "--modes",
        "jfb,unrolled",
        "--max-heap-gib",
        "0.000015",
        "--out",
        o,
    ];
    for _ in 0..2 {
        run(&argv).unwrap();
        let results = read_json(&out.join("results.json"));
        let unrolled = &results["modes"][1];
        assert_eq!(unrolled["mode"], "unrolled");
        assert_eq!(unrolled["finished"], 0);
        let md = std::fs::read_to_string(out.join("results.md")).unwrap();
        let row = md.lines().find(|l| l.starts_with("| unrolled |")).unwrap();
        assert!(
            row.contains("stopped: peak") && row.contains("at K = 5"),
            "{row}"
        );
        assert!(!out.join("runs/unrolled-s0/metrics.csv").exists());
        assert_eq!(results["modes"][0]["finished"], 1);
    }
    assert_png(&out.join("figures/bicycles20.png"));
}

#[test]
fn bad_experiment_flags_exit_with_code_2() {
    let e = run(&["nonsense", "--out", "x"]).unwrap_err();
    assert!(
        matches!(
            e,
            host_trainer::Error::Usage(_) | host_trainer::Error::Input { .. }
        ),
        "{e}"
    );
    let e = run(&["scaling", "--counts", "0", "--out", "x"]).unwrap_err();
    assert!(
        matches!(
            e,
            host_trainer::Error::Usage(_) | host_trainer::Error::Input { .. }
        ),
        "{e}"
    );
    assert!(e.to_string().contains("--counts 0"), "{e}");
}

// --- The Newton solve against controller-core's fixed point and the shared oracles.

fn max_diff(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f64::max)
}

#[test]
fn newton_matches_the_quadrotor_lambert_w_oracle_and_controller_core() {
    let q = Quadrotor::<f64>::default();
    let settings = tight(FixedPointSettings::quadrotor());
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let z = [0.0; 12];
    let (mut it_newton, mut it_core) = (0u64, 0u64);
    for k in 0..=60 {
        let norm = 0.01 * (2000.0f64).powf(k as f64 / 60.0);
        let dir: Vec<f64> = (0..4).map(|_| rng.random_range(-1.0..1.0)).collect();
        let dn = dir.iter().map(|x| x * x).sum::<f64>().sqrt();
        let b = [0, 1, 2, 3].map(|i| norm * dir[i] / dn);
        let p = costate_for(&q, b);
        let beta = q.beta;
        let rho = (lambert_w0(norm * norm / (2.0 * beta)) / (2.0 * beta)).sqrt();
        let oracle = b.map(|bi| -rho * bi / norm);

        let mut u_core = [0.0; 4];
        let mut scratch = [0.0; scratch_len(4)];
        let rc = fixed_point(&q, 0.0, &z, &p, &mut u_core, &settings, &mut scratch).unwrap();
        let mut u = [0.0; 4];
        let rn = newton_fixed_point(&q, 0.0, &z, &p, &mut u, &settings).unwrap();
        assert_eq!(
            rn.solve.termination,
            Termination::Converged,
            "‖b‖ = {norm}: {rn:?}"
        );
        assert!(
            max_diff(&u, &oracle) <= 1e-9,
            "‖b‖ = {norm}: {u:?} vs {oracle:?}"
        );
        assert!(
            max_diff(&u, &u_core) <= 1e-9,
            "‖b‖ = {norm}: {u:?} vs {u_core:?}"
        );
        it_newton += u64::from(rn.solve.iterations);
        it_core += u64::from(rc.iterations);
    }
    assert!(
        it_newton * 3 < it_core,
        "newton {it_newton} vs gradient {it_core} iterations"
    );
}

#[test]
fn newton_matches_the_bicycle_bisection_oracle_and_controller_core() {
    let b = Bicycles::<f64>::new(1);
    let settings = tight(FixedPointSettings::bicycles());
    let (mut it_newton, mut it_core) = (0u64, 0u64);
    for &c in &[-0.2, -0.1, -0.03, 0.0, 0.01, 0.07, 0.15, 0.2] {
        for &p_v in &[-3.0, -1.0, 0.0, 0.5, 2.5] {
            let (z, p) = bicycle_case(&b, c, p_v, 1.3);
            let mut u_core = [0.0; 2];
            let mut scratch = [0.0; scratch_len(2)];
            let rc = fixed_point(&b, 0.0, &z, &p, &mut u_core, &settings, &mut scratch).unwrap();
            let mut u = [0.0; 2];
            let rn = newton_fixed_point(&b, 0.0, &z, &p, &mut u, &settings).unwrap();
            assert_eq!(
                rn.solve.termination,
                Termination::Converged,
                "c = {c}: {rn:?}"
            );
            let delta = steering_root(c, -b.steer_max, b.steer_max).unwrap();
            let accel = (-p_v).clamp(-b.accel_max, b.accel_max);
            assert!(
                (u[0] - delta).abs() <= 1e-9,
                "c = {c}: δ = {} vs {delta}",
                u[0]
            );
            assert!(
                (u[1] - accel).abs() <= 1e-9,
                "p_v = {p_v}: a = {} vs {accel}",
                u[1]
            );
            assert!(max_diff(&u, &u_core) <= 1e-9);
            it_newton += u64::from(rn.solve.iterations);
            it_core += u64::from(rc.iterations);
        }
    }
    assert!(
        it_newton * 3 < it_core,
        "newton {it_newton} vs gradient {it_core} iterations"
    );
}

#[test]
fn newton_reaches_the_same_bound_solutions_for_large_costates() {
    // Large |c|: the steering sits on its bound or at a KKT point; both solvers agree.
    let b = Bicycles::<f64>::new(1);
    let settings = tight(FixedPointSettings::bicycles());
    for &c in &[-5.0, -2.0, -0.9, -0.5, -0.3, 0.3, 0.5, 0.9, 2.0, 5.0] {
        let (z, p) = bicycle_case(&b, c, 7.0, 0.8);
        let mut u_core = [0.0; 2];
        let mut scratch = [0.0; scratch_len(2)];
        fixed_point(&b, 0.0, &z, &p, &mut u_core, &settings, &mut scratch).unwrap();
        let mut u = [0.0; 2];
        let rn = newton_fixed_point(&b, 0.0, &z, &p, &mut u, &settings).unwrap();
        assert_eq!(
            rn.solve.termination,
            Termination::Converged,
            "c = {c}: {rn:?}"
        );
        assert!(
            max_diff(&u, &u_core) <= 1e-9,
            "c = {c}: {u:?} vs {u_core:?}"
        );
        assert_eq!(u[1], -b.accel_max);
    }
}

#[test]
fn newton_on_many_bicycles_with_random_costates_agrees_with_controller_core() {
    let b = Bicycles::<f64>::new(5);
    let settings = tight(FixedPointSettings::bicycles());
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    for _ in 0..50 {
        let z: Vec<f64> = (0..20)
            .map(|i| {
                if i % 4 == 3 {
                    rng.random_range(0.3..2.0)
                } else {
                    rng.random_range(-2.0..2.0)
                }
            })
            .collect();
        let p: Vec<f64> = (0..20).map(|_| rng.random_range(-1.0..1.0)).collect();
        let mut u_core = vec![0.0; 10];
        let mut scratch = vec![0.0; scratch_len(10)];
        let rc = fixed_point(&b, 0.0, &z, &p, &mut u_core, &settings, &mut scratch).unwrap();
        let mut u = vec![0.0; 10];
        let rn = newton_fixed_point(&b, 0.0, &z, &p, &mut u, &settings).unwrap();
        assert_eq!(rc.termination, Termination::Converged);
        assert_eq!(rn.solve.termination, Termination::Converged, "{rn:?}");
        assert!(max_diff(&u, &u_core) <= 1e-8, "{u:?} vs {u_core:?}");
    }
}

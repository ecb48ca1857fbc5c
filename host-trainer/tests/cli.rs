//! The `host-trainer` binary as a user meets it: help texts, exit codes, and the messages
//! for bad flags and bad files (exit code 2, one clear `error:` line, never a panic).

use std::fs;
use std::path::Path;
use std::process::{Command, Output};

fn run(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(args)
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn stdout(o: &Output) -> String {
    String::from_utf8_lossy(&o.stdout).into_owned()
}

/// Asserts exit code 2 with an `error:` message containing every one of `needles`.
fn assert_usage_error(args: &[&str], needles: &[&str]) -> String {
    let o = run(args);
    let err = stderr(&o);
    assert_eq!(
        o.status.code(),
        Some(2),
        "{args:?}: status {:?}, stderr:\n{err}",
        o.status
    );
    assert!(err.contains("error:"), "{args:?}: {err}");
    assert!(!err.contains("panicked"), "{args:?}: {err}");
    for n in needles {
        assert!(err.contains(n), "{args:?}: expected `{n}` in:\n{err}");
    }
    err
}

fn path_str(p: &Path) -> &str {
    p.to_str().expect("temporary paths are UTF-8")
}

#[test]
fn help_lists_the_subcommands_and_explains_flags() {
    let o = run(&["--help"]);
    assert!(o.status.success());
    let out = stdout(&o);
    for sub in [
        "train", "grad", "eval", "optimal", "bench", "sample", "export",
    ] {
        assert!(out.contains(sub), "missing {sub} in:\n{out}");
    }
    assert!(out.contains("Exit codes"), "{out}");

    let o = run(&["train", "--help"]);
    assert!(o.status.success());
    let out = stdout(&o);
    for needle in [
        "--epochs",
        "--lr",
        "--mode",
        "--horizon <SECONDS>",
        "Quadrotor constants",
        "Bicycle constants",
        "--delta-max <RAD>",
        "quadrotor 600; bicycles 800",
        "where the paper has plateau",
        "--resume",
        "--quiet",
    ] {
        assert!(
            out.contains(needle),
            "missing `{needle}` in train --help:\n{out}"
        );
    }
}

#[test]
fn version_succeeds() {
    let o = run(&["--version"]);
    assert!(o.status.success());
    assert!(stdout(&o).contains("host-trainer"));
}

#[test]
fn no_subcommand_is_a_usage_error() {
    assert_usage_error(&[], &["subcommand"]);
}

#[test]
fn invalid_numbers_exit_with_code_2() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let out = path_str(&out);
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--epochs",
            "0",
            "--out",
            out,
        ],
        &["--epochs 0", "at least 1"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--alpha",
            "-1",
            "--out",
            out,
        ],
        &["--alpha -1", "greater than 0"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--tol",
            "nan",
            "--out",
            out,
        ],
        &["--tol NaN", "finite"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "bicycles",
            "--bicycles",
            "1001",
            "--out",
            out,
        ],
        &["between 1 and 1000"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--epochs",
            "ten",
            "--out",
            out,
        ],
        &["invalid value 'ten'"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--wheelbase",
            "1",
            "--out",
            out,
        ],
        &["--wheelbase does not apply"],
    );
    // Nothing was created for a rejected run.
    assert!(!dir.path().join("run").exists());
}

#[test]
fn missing_and_unknown_flags_exit_with_code_2() {
    assert_usage_error(&["train", "--problem", "quadrotor"], &["--out"]);
    assert_usage_error(
        &["train", "--problem", "plane", "--out", "x"],
        &["invalid value 'plane'", "quadrotor"],
    );
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--out",
            "x",
            "--colour",
            "red",
        ],
        &["--colour"],
    );
}

#[test]
fn sample_writes_a_reproducible_states_file() {
    let dir = tempfile::tempdir().unwrap();
    let a = dir.path().join("nested/a.csv");
    let b = dir.path().join("b.csv");
    let c = dir.path().join("c.csv");
    for (path, seed) in [(&a, "3"), (&b, "3"), (&c, "4")] {
        let o = run(&[
            "sample",
            "--problem",
            "quadrotor",
            "--count",
            "5",
            "--seed",
            seed,
            "--out",
            path_str(path),
        ]);
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let text = fs::read_to_string(&a).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 6);
    assert_eq!(lines[0], "z0,z1,z2,z3,z4,z5,z6,z7,z8,z9,z10,z11");
    // Velocities start at rest.
    assert!(
        lines[1].ends_with(",0.0,0.0,0.0,0.0,0.0,0.0"),
        "{}",
        lines[1]
    );
    assert_eq!(text, fs::read_to_string(&b).unwrap());
    assert_ne!(text, fs::read_to_string(&c).unwrap());

    let d = dir.path().join("d.csv");
    let o = run(&[
        "sample",
        "--problem",
        "bicycles",
        "--bicycles",
        "20",
        "--count",
        "2",
        "--seed",
        "0",
        "--out",
        path_str(&d),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let text = fs::read_to_string(&d).unwrap();
    assert_eq!(text.lines().next().unwrap().split(',').count(), 80);
    assert!(text.lines().next().unwrap().ends_with("z79"));

    assert_usage_error(
        &[
            "sample",
            "--problem",
            "quadrotor",
            "--count",
            "0",
            "--seed",
            "1",
            "--out",
            path_str(&d),
        ],
        &["--count 0"],
    );
}

#[test]
fn bad_states_files_exit_with_code_2_and_say_where() {
    let dir = tempfile::tempdir().unwrap();
    let missing = dir.path().join("missing.csv");
    let err = assert_usage_error(
        &[
            "optimal",
            "--problem",
            "quadrotor",
            "--states",
            path_str(&missing),
            "--out",
            "o.csv",
        ],
        &["missing.csv", "cannot read"],
    );
    assert!(err.contains("sample"), "{err}");

    let wrong_cols = dir.path().join("wrong.csv");
    fs::write(&wrong_cols, "z0,z1,z2,z3\n0,0,0,0\n").unwrap();
    assert_usage_error(
        &[
            "optimal",
            "--problem",
            "quadrotor",
            "--states",
            path_str(&wrong_cols),
            "--out",
            "o.csv",
        ],
        &["wrong.csv", "4 columns", "n = 12"],
    );

    let bad_value = dir.path().join("bad.csv");
    fs::write(&bad_value, "z0,z1,z2,z3\n0,0,0,0\n0,1,inf,0\n").unwrap();
    assert_usage_error(
        &[
            "grad",
            "--weights",
            path_str(&bad_value),
            "--states",
            path_str(&bad_value),
            "--out",
            "g.json",
        ],
        &["bad.csv", "line 3 (state 2), column 3 (z2)", "`inf`"],
    );

    let weights = dir.path().join("weights.json");
    assert_usage_error(
        &[
            "eval",
            "--weights",
            path_str(&weights),
            "--states",
            path_str(&bad_value),
            "--out",
            "c.csv",
        ],
        &["weights.json", "cannot read the weights file"],
    );
}

#[test]
fn resume_and_output_directory_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    fs::create_dir(&out).unwrap();
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--resume",
            "--out",
            path_str(&out),
        ],
        &["no checkpoint found", "without --resume"],
    );
    fs::write(
        out.join("checkpoint.json"),
        "{\"format_version\": 1, \"config\"",
    )
    .unwrap();
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--resume",
            "--out",
            path_str(&out),
        ],
        &["checkpoint.json", "not a valid checkpoint"],
    );
    assert_usage_error(
        &["train", "--problem", "quadrotor", "--out", path_str(&out)],
        &["already holds a training run", "--resume"],
    );
}

/// Output into a closed pipe (`host-trainer … | head`) ends the process quietly: no
/// panic trace on stderr, no exit code 101.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let o = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(["bench", "--quick", "--presets", "quadrotor"])
        .stdout(writer)
        .output()
        .unwrap();
    let err = stderr(&o);
    assert!(!err.contains("panicked"), "{err}");
    assert_ne!(o.status.code(), Some(101), "{err}");
}

/// `bench` times each preset and prints one line per preset against the machine bound:
/// the model's FLOPs over (cores × the best GEMM rate at any shape).
#[test]
fn bench_prints_one_line_per_preset_against_the_machine_bound() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("bench.json");
    let o = run(&[
        "bench",
        "--quick",
        "--presets",
        "quadrotor,bicycles5",
        "--out",
        path_str(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out
        .lines()
        .filter(|l| l.ends_with("× the machine bound)"))
        .collect();
    assert_eq!(lines.len(), 2, "{out}");
    assert!(lines[0].starts_with("quadrotor: ") && lines[1].starts_with("5 bicycles: "));
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let presets = v.as_array().unwrap();
    assert_eq!(presets.len(), 2);
    // The quadrotor's F by the performance model of docs/method.md, worked out by hand:
    // M = 2·d·W + 2·(nTh − 1)·W² = 2·13·128 + 2·3·128² = 101,632 multiply-adds, and
    // F = 2·4M·B·nt with B = 5 (--quick) and nt = 250: 1.01632 GFLOP.
    assert_eq!(
        (presets[0]["batch"].as_u64(), presets[0]["steps"].as_u64()),
        (Some(5), Some(250))
    );
    let f = presets[0]["model_gflop"].as_f64().unwrap();
    assert!((f - 1.01632).abs() <= 1e-12, "quadrotor model GFLOP {f}");
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    for (p, line) in presets.iter().zip(&lines) {
        assert_eq!(p["cores"].as_u64(), Some(cores as u64), "{p}");
        assert_eq!(p["batch"].as_u64(), Some(5), "{p}");
        // The line prints the JSON's figures (not other quantities under their names).
        let bound = p["machine_bound_seconds"].as_f64().unwrap();
        let ratio = p["machine_ratio"].as_f64().unwrap();
        assert!(bound > 0.0 && ratio > 0.0, "{p}");
        assert!(
            line.contains(&format!("machine bound {bound:.3} s = ")),
            "{line} vs {p}"
        );
        assert!(
            line.contains(&format!("({ratio:.1}× the machine bound)")),
            "{line} vs {p}"
        );
        assert!(line.contains(&format!("({cores} cores × ")), "{line}");
        // The best rate names the linked kernel that reached it, and the line says so.
        let kernel = p["machine_gemm"]["kernel"].as_str().unwrap();
        assert!(["matrixmultiply", "gemm"].contains(&kernel), "{kernel}");
        assert!(out.contains(&format!(" by {kernel})")), "{out}");
        // The presets' own arithmetic, and the bound at its peak (issue 26): the epoch
        // over F / (cores × the best f32 GEMM rate), printed as the JSON has it.
        assert_eq!(p["precision"], "f32-act");
        let own = p["arithmetic_bound_seconds"].as_f64().unwrap();
        let own_ratio = p["arithmetic_ratio"].as_f64().unwrap();
        let own_gflops = p["arithmetic_gemm"]["gflops"].as_f64().unwrap();
        assert!(own > 0.0 && own_ratio > 0.0 && own_gflops > 0.0, "{p}");
        assert!(
            line.contains(&format!(
                "f32 bound {own:.3} s ({cores} cores × {own_gflops:.1} GFLOP/s, f32 GEMM"
            )),
            "{line} vs {p}"
        );
        assert!(
            line.contains(&format!("({own_ratio:.1}× the f32 bound)")),
            "{line} vs {p}"
        );
    }
    assert!(
        lines
            .iter()
            .all(|l| l.contains("(f32 products, f32 activations)")),
        "{out}"
    );
    // `--precision f64` times the f64 path against the same bound.
    let o = run(&[
        "bench",
        "--quick",
        "--presets",
        "bicycles5",
        "--precision",
        "f64",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let line = out
        .lines()
        .find(|l| l.starts_with("5 bicycles: ") && l.contains("(f64 products)"))
        .unwrap_or_else(|| panic!("{out}"));
    // f64 products: the bound of their arithmetic is the f64 machine bound.
    let ratio = |what: &str| -> String {
        let end = line
            .find(&format!("× the {what})"))
            .unwrap_or_else(|| panic!("{line}"));
        let start = line[..end].rfind('(').unwrap() + 1;
        line[start..end].to_owned()
    };
    assert_eq!(ratio("f64 bound"), ratio("machine bound"), "{line}");
    assert_usage_error(&["bench", "--presets", "bicycles7"], &["bicycles7"]);
    assert_usage_error(&["bench", "--precision", "f8"], &["f8"]);
}

/// `bench --autodiff` prints, per preset, the epoch with hand-written derivatives
/// against the same epoch with automatic differentiation (the line, not its value), and
/// the figures as JSON.
#[test]
fn bench_autodiff_prints_one_line_per_preset() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("autodiff.json");
    let o = run(&[
        "bench",
        "--quick",
        "--autodiff",
        "--presets",
        "quadrotor,bicycles5",
        "--out",
        path_str(&json),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let out = stdout(&o);
    let lines: Vec<&str> = out.lines().filter(|l| l.starts_with("autodiff ")).collect();
    assert_eq!(lines.len(), 2, "{out}");
    for (line, name) in lines.iter().zip(["quadrotor", "5 bicycles"]) {
        assert!(line.starts_with(&format!("autodiff {name}: ")), "{line}");
        assert!(line.contains(" s per epoch hand-written, "), "{line}");
        assert!(
            line.contains(" s with automatic differentiation ("),
            "{line}"
        );
    }
    // Only the comparison: not the figures against the bound.
    assert!(!out.contains("× the machine bound)"), "{out}");
    let v: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    let presets = v.as_array().unwrap();
    assert_eq!(presets.len(), 2);
    for p in presets {
        let (hand, ad) = (
            p["hand_written_seconds"].as_f64().unwrap(),
            p["autodiff_seconds"].as_f64().unwrap(),
        );
        assert!(hand > 0.0 && ad > 0.0, "{p}");
        assert!((p["ratio"].as_f64().unwrap() - ad / hand).abs() < 1e-12 * ad / hand);
        assert!(
            p["gradient_difference"].as_f64().unwrap().is_finite(),
            "{p}"
        );
    }
}

/// `optimal --weights` adds the learned controller's closed-loop controls as a start; the
/// weights must be for the problem given, and every state reports its best start and the
/// spread between the starts.
#[test]
fn optimal_starts_from_the_controller_and_reports_the_spread() {
    let dir = tempfile::tempdir().unwrap();
    let fixtures = Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures");
    let weights = fixtures.join("bicycles3_w8.weights.json");
    let states = dir.path().join("s.csv");
    let o = run(&[
        "sample",
        "--problem",
        "bicycles",
        "--bicycles",
        "3",
        "--count",
        "2",
        "--seed",
        "5",
        "--out",
        path_str(&states),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    // Weights for 3 bicycles, problem flags (and states) for 5: refused, naming both.
    let states5 = dir.path().join("s5.csv");
    let o = run(&[
        "sample",
        "--problem",
        "bicycles",
        "--count",
        "1",
        "--seed",
        "5",
        "--out",
        path_str(&states5),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_usage_error(
        &[
            "optimal",
            "--problem",
            "bicycles",
            "--states",
            path_str(&states5),
            "--weights",
            path_str(&weights),
            "--out",
            path_str(&dir.path().join("x.csv")),
        ],
        &["n = 12", "n = 20"],
    );
    let out = dir.path().join("opt.csv");
    let o = run(&[
        "optimal",
        "--problem",
        "bicycles",
        "--bicycles",
        "3",
        "--states",
        path_str(&states),
        "--weights",
        path_str(&weights),
        "--perturbed",
        "1",
        "--max-iters",
        "300",
        "--out",
        path_str(&out),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = fs::read_to_string(&out).unwrap();
    let mut lines = csv.lines();
    assert_eq!(
        lines.next().unwrap(),
        "index,cost,projected_gradient_norm,iterations,termination,best_start,starts,start_spread,start_costs"
    );
    for line in lines {
        let f: Vec<&str> = line.split(',').collect();
        assert_eq!(f.len(), 9, "{line}");
        assert!(
            ["zero", "controller", "perturbed"].contains(&f[5]),
            "{line}"
        );
        assert_eq!(f[6], "3", "{line}");
        let spread: f64 = f[7].parse().unwrap();
        assert!(spread >= 0.0 && spread.is_finite(), "{line}");
        // Every start's cost: three of them, the best is the row's cost, and their
        // range is the spread.
        let each: Vec<f64> = f[8].split(';').map(|c| c.parse().unwrap()).collect();
        assert_eq!(each.len(), 3, "{line}");
        let cost: f64 = f[1].parse().unwrap();
        let lo = each.iter().copied().fold(f64::INFINITY, f64::min);
        let hi = each.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        assert_eq!(lo, cost, "{line}");
        assert_eq!(hi - lo, spread, "{line}");
    }
}

fn fixture(name: &str) -> String {
    format!("{}/../tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"))
}

/// `export --weights W.json --element E` for each element type: the blob decodes with
/// E, the header is the weights file's but for the element, and every weight is within
/// the element's rounding of the f64 weight (f32 exactly f64 → f32; f16 half a unit in
/// the last place; int8 half a step s_i = max |row| / 127 of its matrix row).
#[test]
fn export_writes_each_element_type_from_weights_json() {
    use controller_core::blob::{Blob, ElementType};
    use controller_core::value_net::is_matrix;

    let dir = tempfile::tempdir().unwrap();
    let weights = fixture("quadrotor_w8.weights.json");
    let (header, params) =
        host_trainer::export::load_weights_json(Path::new(&weights)).expect("fixture");
    for (name, element) in [
        ("f32", ElementType::F32Le),
        ("f16", ElementType::F16Le),
        ("int8", ElementType::I8RowScaled),
    ] {
        let out = dir.path().join(format!("{name}.blob"));
        let o = run(&[
            "export",
            "--weights",
            &weights,
            "--element",
            name,
            "--out",
            path_str(&out),
        ]);
        assert!(o.status.success(), "{name}: {}", stderr(&o));
        assert!(stdout(&o).contains(&format!("as {name}")), "{}", stdout(&o));
        let bytes = fs::read(&out).unwrap();
        let blob = Blob::decode(&bytes).unwrap();
        assert_eq!(blob.element(), element);
        assert_eq!(blob.header(), &header.clone().with_element(element));
        assert_eq!(
            blob.payload_bytes().len(),
            element.payload_bytes(&header.network).unwrap()
        );
        let got: Vec<f64> = blob.weight_iter().map(f64::from).collect();
        for info in header.network.tensors().unwrap() {
            let range = info.range();
            let row_max = |i: usize| {
                let row = (i - range.start) / info.cols;
                let start = range.start + row * info.cols;
                params[start..start + info.cols]
                    .iter()
                    .fold(0.0_f64, |m, w| m.max(w.abs()))
            };
            for i in range.clone() {
                let (w, g) = (params[i], got[i]);
                let bound = match element {
                    ElementType::F32Le => (w as f32 as f64 - w).abs(),
                    // Half an f16 ulp (relative 2⁻¹¹), or of the subnormal step 2⁻²⁴.
                    ElementType::F16Le => (w.abs() * 2f64.powi(-11)).max(2f64.powi(-25)) * 1.0001,
                    ElementType::I8RowScaled if is_matrix(&info) => {
                        row_max(i) / 127.0 * 0.5 * 1.0001 + 1e-7 * w.abs()
                    }
                    ElementType::I8RowScaled => (w as f32 as f64 - w).abs(),
                };
                assert!(
                    (g - w).abs() <= bound,
                    "{name}: weight {i} ({}) {w} stored as {g} (bound {bound:e})",
                    info.name
                );
            }
        }
        // The compact blobs are smaller.
        if element != ElementType::F32Le {
            let f32_len = fs::read(dir.path().join("f32.blob")).unwrap().len();
            assert!(bytes.len() < f32_len, "{name}: {} bytes", bytes.len());
        }
    }
    // From a blob instead of weights.json: the f32 blob converts to the same f16 blob.
    let again = dir.path().join("again.blob");
    let o = run(&[
        "export",
        "--blob",
        path_str(&dir.path().join("f32.blob")),
        "--element",
        "f16",
        "--out",
        path_str(&again),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (a, b) = (
        fs::read(dir.path().join("f16.blob")).unwrap(),
        fs::read(&again).unwrap(),
    );
    let (a, b) = (Blob::decode(&a).unwrap(), Blob::decode(&b).unwrap());
    assert!(a.weight_iter().eq(b.weight_iter()));
}

#[test]
fn export_flags_and_inputs_are_checked() {
    let dir = tempfile::tempdir().unwrap();
    let weights = fixture("quadrotor_w8.weights.json");
    let out = dir.path().join("x.blob");
    let out = path_str(&out);
    assert_usage_error(
        &[
            "export",
            "--weights",
            &weights,
            "--element",
            "f8",
            "--out",
            out,
        ],
        &["--element", "f8", "f32", "f16", "int8"],
    );
    assert_usage_error(
        &["export", "--element", "f16", "--out", out],
        &["--weights", "--blob"],
    );
    let blob = fixture("quadrotor_w8.blob");
    assert_usage_error(
        &[
            "export",
            "--weights",
            &weights,
            "--blob",
            &blob,
            "--out",
            out,
        ],
        &["--blob"],
    );
    assert!(
        !Path::new(out).exists(),
        "nothing is written on a usage error"
    );

    // A weight beyond f16's range: named, exit 2, no output; f32 still takes it.
    let mut v: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&weights).unwrap()).unwrap();
    v["tensors"][0]["data"][3] = serde_json::json!(1.0e5);
    let big = dir.path().join("big.json");
    fs::write(&big, serde_json::to_string(&v).unwrap()).unwrap();
    let err = assert_usage_error(
        &[
            "export",
            "--weights",
            path_str(&big),
            "--element",
            "f16",
            "--out",
            out,
        ],
        &["big.json", "f16"],
    );
    assert!(err.contains('3'), "names the weight: {err}");
    assert!(!Path::new(out).exists());
    let o = run(&["export", "--weights", path_str(&big), "--out", out]);
    assert!(o.status.success(), "{}", stderr(&o));

    let o = run(&["export", "--help"]);
    assert!(o.status.success());
    let help = stdout(&o);
    for needle in ["--weights", "--blob", "--element", "f16", "int8", "--out"] {
        assert!(help.contains(needle), "{needle} in:\n{help}");
    }
    let o = run(&["train", "--help"]);
    assert!(stdout(&o).contains("--element"), "{}", stdout(&o));
}

/// Issue 25, item 17: a run whose closed loop (nt steps at the per-step work bound)
/// is beyond the limit is refused before training, naming what to lower, instead of
/// training and then writing a blob that no tool loads.
#[test]
fn item_17_a_run_beyond_the_whole_run_work_limit_is_refused_before_training() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let err = assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--nt",
            "20000",
            "--max-iter",
            "100000",
            "--epochs",
            "1",
            "--batch",
            "2",
            "--val-size",
            "2",
            "--width",
            "8",
            "--quiet",
            "--out",
            path_str(&out),
        ],
        &["closed-loop run", "--max-iter"],
    );
    assert!(!out.join("metrics.csv").exists(), "it trained: {err}");
}

/// The tensors of a weights.json-layout document, flattened in file order.
fn flat_tensors(doc: &serde_json::Value) -> Vec<f64> {
    doc["tensors"]
        .as_array()
        .expect("a list of tensors")
        .iter()
        .flat_map(|t| t["data"].as_array().expect("tensor data").clone())
        .map(|x| x.as_f64().expect("a number"))
        .collect()
}

fn bits(v: &[f64]) -> Vec<u64> {
    v.iter().map(|x| x.to_bits()).collect()
}

/// What `grad` and `eval` write on success is the library's own result, bit for bit:
/// grad.json's loss, costs and gradient tensors against `Engine::loss_and_gradient`,
/// and eval's CSV against `commands::evaluate_costs`, on the same weights and states
/// (the cross-check against an independent implementation reads these files).
#[test]
fn grad_and_eval_outputs_equal_the_library_results_bit_for_bit() {
    use controller_core::fixed_point::Method;
    use host_trainer::engine::{Engine, EngineConfig, GradientMode};
    use host_trainer::network::Precision;
    let dir = tempfile::tempdir().unwrap();
    let weights =
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/fixtures/quadrotor_w8.weights.json");
    let states = dir.path().join("s.csv");
    let o = run(&[
        "sample",
        "--problem",
        "quadrotor",
        "--count",
        "3",
        "--seed",
        "7",
        "--out",
        path_str(&states),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (header, params) = host_trainer::export::load_weights_json(&weights).unwrap();
    // The flattening below is the library's parameter order.
    let doc: serde_json::Value =
        serde_json::from_str(&fs::read_to_string(&weights).unwrap()).unwrap();
    assert_eq!(bits(&flat_tensors(&doc)), bits(&params));
    let set = host_support::states::read_states(&states, header.state_dim as usize).unwrap();

    let grad = dir.path().join("grad.json");
    let o = run(&[
        "grad",
        "--weights",
        path_str(&weights),
        "--states",
        path_str(&states),
        "--mode",
        "jfb",
        "--precision",
        "f32",
        "--threads",
        "1",
        "--out",
        path_str(&grad),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let got: serde_json::Value = serde_json::from_str(&fs::read_to_string(&grad).unwrap()).unwrap();
    let model = host_trainer::export::header_problem(&header).unwrap();
    let engine = Engine::new(
        &model,
        header.network,
        &params,
        EngineConfig {
            method: Method::default(),
            damping: 0.0,
            precision: Precision::F32,
            ..EngineConfig::new(GradientMode::Jfb, header.solver)
        },
    )
    .unwrap();
    let want = engine.loss_and_gradient(set.as_flat()).unwrap();
    assert_eq!(got["mode"], "jfb");
    assert_eq!(got["states"], 3);
    assert_eq!(got["loss"].as_f64().unwrap().to_bits(), want.loss.to_bits());
    let costs: Vec<f64> = serde_json::from_value(got["costs"].clone()).unwrap();
    assert_eq!(bits(&costs), bits(&want.costs));
    assert_eq!(flat_tensors(&got).len(), params.len());
    assert_eq!(bits(&flat_tensors(&got)), bits(&want.gradient));

    let eval = dir.path().join("eval.csv");
    let o = run(&[
        "eval",
        "--weights",
        path_str(&weights),
        "--states",
        path_str(&states),
        "--threads",
        "1",
        "--out",
        path_str(&eval),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let csv = fs::read_to_string(&eval).unwrap();
    let mut lines = csv.lines();
    assert_eq!(lines.next(), Some("index,cost"));
    let costs: Vec<f64> = lines
        .enumerate()
        .map(|(i, l)| {
            let (index, cost) = l.split_once(',').unwrap();
            assert_eq!(index, i.to_string());
            cost.parse().unwrap()
        })
        .collect();
    let want = host_trainer::commands::evaluate_costs(
        &header,
        &params,
        &set,
        header.solver,
        Method::Gradient,
    )
    .unwrap();
    assert_eq!(want.len(), 3);
    assert_eq!(bits(&costs), bits(&want));
}

/// A tiny quadrotor run (as tests/hostile.rs's): 4 steps, width 4, 2 states.
const TINY_RUN: [&str; 14] = [
    "--problem",
    "quadrotor",
    "--batch",
    "2",
    "--val-size",
    "2",
    "--nt",
    "4",
    "--width",
    "4",
    "--quiet",
    "--threads",
    "1",
    "--checkpoint-every",
];

fn tiny_train(out: &Path, extra: &[&str]) {
    let mut args = vec!["train"];
    args.extend(TINY_RUN);
    args.extend(["1", "--out", path_str(out)]);
    args.extend(extra);
    let o = run(&args);
    assert!(o.status.success(), "{args:?}: {}", stderr(&o));
}

/// `train --element int8` writes a row-scaled int8 blob of the trained weights (each
/// weight within half a quantisation step of weights.json's, the step being its row's
/// largest magnitude / 127), and the element type may change on `--resume` (it is in
/// `RESUME_MAY_DIFFER`): 1 epoch as f32, resumed to 2 as int8, ends with the weights and
/// the very blob bytes of an uninterrupted 2-epoch int8 run.
#[test]
fn train_writes_int8_blobs_and_resume_may_change_the_element_type() {
    use controller_core::blob::{Blob, ElementType};
    let dir = tempfile::tempdir().unwrap();
    let straight = dir.path().join("straight");
    tiny_train(&straight, &["--epochs", "2", "--element", "int8"]);
    let bytes = fs::read(straight.join("controller.blob")).unwrap();
    let blob = Blob::decode(&bytes).unwrap();
    assert_eq!(blob.element(), ElementType::I8RowScaled);
    let (_, params) =
        host_trainer::export::load_weights_json(&straight.join("weights.json")).unwrap();
    let stored: Vec<f64> = blob.weight_iter().map(f64::from).collect();
    assert_eq!(stored.len(), params.len());
    let largest = params.iter().fold(0.0f64, |m, p| m.max(p.abs()));
    let mut worst: f64 = 0.0;
    for (i, (s, p)) in stored.iter().zip(&params).enumerate() {
        // Half a step of the coarsest row, plus f32 rounding of the scale.
        assert!(
            (s - p).abs() <= largest / 254.0 * (1.0 + 1e-6) + 1e-7 * p.abs(),
            "weight {i}: int8 {s} vs {p}"
        );
        worst = worst.max((s - p).abs());
    }
    // An f32 blob would be within f32 rounding (6e-8 relative) of every weight.
    assert!(
        worst > 1e-5 * largest,
        "largest error {worst:e}: not quantised"
    );

    let resumed = dir.path().join("resumed");
    tiny_train(&resumed, &["--epochs", "1"]);
    let f32_blob = Blob::decode(&fs::read(resumed.join("controller.blob")).unwrap())
        .unwrap()
        .element();
    assert_eq!(f32_blob, ElementType::F32Le);
    tiny_train(
        &resumed,
        &["--epochs", "2", "--element", "int8", "--resume"],
    );
    assert_eq!(
        fs::read(resumed.join("weights.json")).unwrap(),
        fs::read(straight.join("weights.json")).unwrap(),
        "resumed weights differ from the uninterrupted run's"
    );
    assert_eq!(
        fs::read(resumed.join("controller.blob")).unwrap(),
        bytes,
        "the resumed int8 blob differs from the uninterrupted run's"
    );
}

#[test]
fn the_supervised_start_flags_are_checked_and_a_run_with_one_is_reproducible() {
    assert_usage_error(
        &[
            "train",
            "--problem",
            "quadrotor",
            "--out",
            "x",
            "--supervised-steps",
            "10",
        ],
        &["--supervised-steps", "--supervised-start"],
    );
    for (flag, value) in [
        ("--supervised-lr", "-1"),
        ("--supervised-tol", "nan"),
        ("--supervised-steps", "0"),
        ("--supervised-batch", "0"),
        ("--supervised-weight", "-1"),
        ("--supervised-weight", "inf"),
    ] {
        assert_usage_error(
            &[
                "train",
                "--problem",
                "quadrotor",
                "--out",
                "x",
                "--supervised-start",
                "2",
                flag,
                value,
            ],
            &[flag],
        );
    }
    let dir = tempfile::tempdir().unwrap();
    // A 2-epoch quadrotor run of 10 steps into `out`, then `extra`.
    let tiny = |out: &str, extra: &[&str]| {
        let mut args = vec![
            "train",
            "--problem",
            "quadrotor",
            "--nt",
            "10",
            "--horizon",
            "1",
            "--epochs",
            "2",
            "--batch",
            "4",
            "--val-size",
            "2",
            "--out",
            out,
        ];
        args.extend_from_slice(extra);
        run(&args)
    };
    let train = |out: &str| {
        tiny(
            out,
            &[
                "--checkpoint-every",
                "1",
                "--supervised-start",
                "2",
                "--supervised-steps",
                "20",
                "--supervised-batch",
                "8",
            ],
        )
    };
    let a = dir.path().join("a");
    let b = dir.path().join("b");
    for out in [&a, &b] {
        let o = train(path_str(out));
        assert!(o.status.success(), "{}", stderr(&o));
        assert!(
            stderr(&o).contains("costate fit over 20 samples"),
            "{}",
            stderr(&o)
        );
    }
    assert_eq!(
        fs::read(a.join("weights.json")).unwrap(),
        fs::read(b.join("weights.json")).unwrap(),
        "the same seed gave other weights"
    );
    let summary = fs::read_to_string(a.join("summary.json")).unwrap();
    assert!(summary.contains("\"supervised\""), "{summary}");

    // The guidance term alone (no fit) changes the weights, reproducibly.
    let guided = |out: &str, weight: &str| {
        tiny(
            out,
            &[
                "--checkpoint-every",
                "0",
                "--supervised-start",
                "2",
                "--supervised-steps",
                "0",
                "--supervised-batch",
                "8",
                "--supervised-weight",
                weight,
                "--supervised-epochs",
                "2",
            ],
        )
    };
    let plain = dir.path().join("plain");
    let o = tiny(path_str(&plain), &["--checkpoint-every", "0"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let (g1, g2) = (dir.path().join("g1"), dir.path().join("g2"));
    for out in [&g1, &g2] {
        let o = guided(path_str(out), "100");
        assert!(o.status.success(), "{}", stderr(&o));
    }
    let weights = |d: &Path| fs::read(d.join("weights.json")).unwrap();
    assert_eq!(
        weights(&g1),
        weights(&g2),
        "the guided run is not reproducible"
    );
    assert_ne!(
        weights(&g1),
        weights(&plain),
        "the guidance term changed nothing"
    );
}

/// OUT.partial for OUT.
fn partial_of(out: &Path) -> std::path::PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".partial");
    name.into()
}

/// `optimal` keeps every finished state in OUT.partial: killed part-way, `--resume`
/// solves only the rest and writes the bytes of the uninterrupted run; without
/// `--resume`, or with other flags, the partial file is refused and left as it was.
#[test]
fn an_interrupted_optimal_resumes_to_the_same_file() {
    let dir = tempfile::tempdir().unwrap();
    let states = dir.path().join("s.csv");
    let o = run(&[
        "sample",
        "--problem",
        "bicycles",
        "--count",
        "6",
        "--seed",
        "9",
        "--out",
        path_str(&states),
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let flags = |out: &Path| -> Vec<String> {
        [
            "optimal",
            "--problem",
            "bicycles",
            "--states",
            path_str(&states),
            "--perturbed",
            "1",
            "--max-iters",
            "400",
            "--out",
            path_str(out),
        ]
        .iter()
        .map(|s| s.to_string())
        .collect()
    };
    // A directory as the output: refused before any solve, nothing written beside it.
    assert_usage_error(
        &flags(dir.path())
            .iter()
            .map(String::as_str)
            .collect::<Vec<_>>(),
        &["is a directory"],
    );
    assert!(!partial_of(dir.path()).exists());
    let full = dir.path().join("full.csv");
    let mut args = flags(&full);
    args.extend(["--threads".into(), "1".into()]);
    let o = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(&args)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        !dir.path().join("full.csv.partial").exists(),
        "removed on success"
    );

    // The same run, killed once its first state is in the partial file.
    let cut = dir.path().join("cut.csv");
    let partial = dir.path().join("cut.csv.partial");
    let mut child = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(&args[..args.len() - 4])
        .args(["--out", path_str(&cut), "--threads", "1"])
        .stderr(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let rows = |text: &str| text.lines().count().saturating_sub(2);
    let start = std::time::Instant::now();
    loop {
        if fs::read_to_string(&partial).is_ok_and(|t| rows(&t) >= 1) {
            break;
        }
        assert!(
            child.try_wait().unwrap().is_none(),
            "the run ended before a partial file with a row was seen"
        );
        assert!(
            start.elapsed().as_secs() < 120,
            "no partial file after 2 minutes"
        );
        std::thread::sleep(std::time::Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(!cut.exists(), "the killed run wrote no output");
    let kept = fs::read_to_string(&partial).unwrap();
    assert!((1..6).contains(&rows(&kept)), "{kept}");

    // Not resumed: refused, the partial file untouched.
    assert_usage_error(
        &flags(&cut).iter().map(String::as_str).collect::<Vec<_>>(),
        &["cut.csv.partial", "--resume"],
    );
    assert_eq!(fs::read_to_string(&partial).unwrap(), kept);
    // Resumed with another flag: refused, untouched.
    let mut other = flags(&cut);
    other[6] = "2".into(); // --perturbed 2
    other.push("--resume".into());
    assert_usage_error(
        &other.iter().map(String::as_str).collect::<Vec<_>>(),
        &["another run"],
    );
    assert_eq!(fs::read_to_string(&partial).unwrap(), kept);
    // Resumed (at another thread count): the uninterrupted run's bytes.
    let mut resume = flags(&cut);
    resume.extend(["--resume".into(), "--threads".into(), "2".into()]);
    let o = Command::new(env!("CARGO_BIN_EXE_host-trainer"))
        .args(&resume)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(
        stderr(&o).contains(&format!("{} of them from", rows(&kept))),
        "{}",
        stderr(&o)
    );
    assert_eq!(fs::read(&cut).unwrap(), fs::read(&full).unwrap());
    assert!(!partial.exists(), "removed once the output is whole");
}

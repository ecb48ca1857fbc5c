//! The `firmware-sim` binary on bad input: a specific message and exit code 2, never a
//! panic trace; on a good blob, `inspect` prints the header.

use std::process::Command;

fn firmware_sim(args: &[&str]) -> (i32, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(args)
        .output()
        .expect("run firmware-sim");
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

fn fixture(name: &str) -> String {
    format!("{}/../tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn malformed_blobs_exit_with_code_2_and_a_specific_error() {
    let dir = tempfile::tempdir().unwrap();
    let good = std::fs::read(fixture("quadrotor_w8.blob")).unwrap();
    let cases: Vec<(&str, Vec<u8>, &str)> = vec![
        ("magic", b"NOPE and more bytes".to_vec(), "magic"),
        ("truncated", good[..good.len() / 2].to_vec(), "runcated"),
        (
            "flipped",
            {
                let mut b = good.clone();
                b[good.len() / 2] ^= 0x10;
                b
            },
            "checksum",
        ),
    ];
    for (name, bytes, needle) in cases {
        let path = dir.path().join(format!("{name}.blob"));
        std::fs::write(&path, bytes).unwrap();
        for cmd in ["inspect", "simulate", "pil"] {
            let p = path.to_str().unwrap();
            let out = dir.path().join(format!("{name}-{cmd}"));
            let args: Vec<&str> = match cmd {
                "inspect" => vec!["inspect", "--blob", p],
                "simulate" => vec![
                    "simulate",
                    "--blob",
                    p,
                    "--samples",
                    "2",
                    "--out",
                    out.to_str().unwrap(),
                ],
                _ => vec!["pil", "--blob", p, "--out", out.to_str().unwrap()],
            };
            let (code, _, err) = firmware_sim(&args);
            assert_eq!(code, 2, "{cmd} {name}: exit code {code}, stderr: {err}");
            assert!(err.starts_with("error: "), "{cmd} {name}: {err}");
            assert!(
                err.to_lowercase().contains(needle),
                "{cmd} {name}: `{needle}` not in {err}"
            );
            assert!(!err.contains("panicked"), "{cmd} {name}: {err}");
        }
    }
    let (code, _, err) = firmware_sim(&["inspect", "--blob", "/nonexistent/x.blob"]);
    assert_eq!(code, 2, "{err}");
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &fixture("quadrotor_w8.blob"),
        "--out",
        "x",
    ]);
    assert_eq!(code, 2, "no states given: {err}");
    assert!(err.contains("--samples"), "{err}");
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &fixture("quadrotor_w8.blob"),
        "--samples",
        "1",
        "--scenario",
        "rk4",
        "--substeps",
        "0",
        "--out",
        dir.path().join("r").to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "bad scenario parameter: {err}");
}

#[test]
fn inspect_prints_the_header() {
    let (code, out, err) = firmware_sim(&["inspect", "--blob", &fixture("bicycles3_w8.blob")]);
    assert_eq!(code, 0, "{err}");
    assert!(out.contains("bicycles (id 1, n = 12, m = 6)"), "{out}");
    assert!(out.contains("format version 2"), "{out}");
    assert!(
        out.contains("count 3,") && out.contains("wheelbase 0.5"),
        "{out}"
    );
    assert!(out.contains("width 8, depth 3, rank 4"), "{out}");
    let (code, out, _) =
        firmware_sim(&["inspect", "--json", "--blob", &fixture("bicycles3_w8.blob")]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["state_dim"], 12);
}

/// The work bound that README.md and docs/blob-format.md quote for the 4×128 quadrotor
/// blob is the one `inspect` prints for it.
#[test]
fn the_quoted_work_bound_is_what_inspect_prints() {
    let root = format!("{}/..", env!("CARGO_MANIFEST_DIR"));
    let blob = format!("{root}/docs/perf/blobs/quadrotor_4x128.blob");
    let (code, out, err) = firmware_sim(&["inspect", "--blob", &blob]);
    assert_eq!(code, 0, "{err}");
    let line = out
        .lines()
        .find(|l| l.starts_with("work bound"))
        .unwrap_or_else(|| panic!("no work bound in {out}"));
    let units: String = line
        .trim_start_matches("work bound")
        .trim()
        .chars()
        .take_while(|c| c.is_ascii_digit())
        .collect();
    let quoted = format!(
        "{},{:03} units",
        units.parse::<u64>().unwrap() / 1000,
        units.parse::<u64>().unwrap() % 1000
    );
    for doc in ["README.md", "docs/blob-format.md"] {
        let text = std::fs::read_to_string(format!("{root}/{doc}")).unwrap();
        assert!(
            text.contains(&format!("is {quoted}")),
            "{doc} should quote the bound `inspect` prints: {quoted}"
        );
    }
}

/// Output into a closed pipe (`firmware-sim … | head`) ends the process quietly: no
/// panic trace on stderr, no exit code 101.
#[test]
fn a_closed_stdout_is_not_a_panic() {
    let (reader, writer) = std::io::pipe().unwrap();
    drop(reader);
    let out = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(["inspect", "--blob", &fixture("quadrotor_w8.blob")])
        .stdout(writer)
        .stderr(std::process::Stdio::piped())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(!stderr.contains("panicked"), "{stderr}");
    assert_ne!(out.status.code(), Some(101), "{stderr}");
}

/// Issue 11, defect 6: `simulate --out <a regular file>` said "File exists (os error
/// 17)"; it now says that --out must be a directory, and leaves the file alone.
#[test]
fn simulate_into_a_regular_file_names_the_problem() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("report.txt");
    std::fs::write(&file, "keep me").unwrap();
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &fixture("quadrotor_w8.blob"),
        "--samples",
        "1",
        "--out",
        file.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("is a file, not a directory"), "{err}");
    assert!(!err.contains("os error"), "{err}");
    assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep me");
}

/// The second pass of issue 25's audit: `simulate` into a directory whose report.json
/// is a directory ran the whole simulation, failed with exit code 1 and left the new
/// CSVs beside the old report. It is refused before the first state, writing nothing.
#[test]
fn simulate_checks_every_output_before_the_simulation() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    std::fs::create_dir_all(out.join("report.json")).unwrap();
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &fixture("quadrotor_w8.blob"),
        "--samples",
        "1",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("report.json") && err.contains("is a directory"),
        "{err}"
    );
    assert!(!out.join("per_state.csv").exists());
    assert!(!out.join("trajectories.csv").exists());
}

/// Runs a copy of the firmware-sim binary placed alone in `dir` (so that what lies beside
/// it is what the test put there, whatever cargo built) with `args`.
fn firmware_sim_copy_in(dir: &std::path::Path, args: &[&str]) -> (i32, String) {
    let exe = dir.join("firmware-sim");
    if !exe.is_file() {
        std::fs::copy(env!("CARGO_BIN_EXE_firmware-sim"), &exe).unwrap();
    }
    // A file just written can be "busy" (ETXTBSY) while another test thread's forked
    // child still holds its descriptor, until that child execs: retry briefly.
    let mut tries = 0;
    let out = loop {
        match Command::new(&exe).args(args).output() {
            Ok(out) => break out,
            Err(e) if tries < 100 && e.raw_os_error() == Some(26) => {
                tries += 1;
                std::thread::sleep(std::time::Duration::from_millis(10));
            }
            Err(e) => panic!("run {}: {e}", exe.display()),
        }
    };
    (
        out.status.code().unwrap_or(-1),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// `firmware-sim quickstart` without a `host-trainer` beside it: exit code 1 and the
/// message says how to build it; nothing trained.
#[test]
fn quickstart_without_the_trainer_says_how_to_build_it() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("qs");
    let (code, err) = firmware_sim_copy_in(
        dir.path(),
        &[
            "quickstart",
            "--samples",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
    );
    assert_eq!(code, 1, "{err}");
    assert!(
        err.contains("cargo run --release -p host-trainer -- quickstart"),
        "{err}"
    );
    assert!(!out.exists(), "it wrote {}", out.display());
}

/// `firmware-sim quickstart` runs the `host-trainer` beside it with exactly its own
/// flags, and keeps the meaning of its exit code (0 → 0, 2 → 2 usage, other → 1). The
/// trainer here is a stand-in script that records its arguments.
#[cfg(unix)]
#[test]
fn quickstart_forwards_its_flags_and_the_trainers_exit_code() {
    use std::os::unix::fs::PermissionsExt;
    let dir = tempfile::tempdir().unwrap();
    let record = dir.path().join("args.txt");
    let trainer = dir.path().join("host-trainer");
    let out = dir.path().join("qs");
    let out = out.to_str().unwrap();
    for (trainer_code, want) in [(0, 0), (2, 2), (3, 1)] {
        std::fs::write(
            &trainer,
            format!(
                "#!/bin/sh\nprintf '%s\\n' \"$@\" > '{}'\nexit {trainer_code}\n",
                record.display()
            ),
        )
        .unwrap();
        std::fs::set_permissions(&trainer, std::fs::Permissions::from_mode(0o755)).unwrap();
        // The stand-in was just written: firmware-sim's spawn of it can meet ETXTBSY
        // like ours (see `firmware_sim_copy_in`), reported as "Text file busy".
        let (code, err) = (0..100)
            .map(|_| {
                firmware_sim_copy_in(
                    dir.path(),
                    &[
                        "quickstart",
                        "--epochs",
                        "3",
                        "--samples",
                        "7",
                        "--seed",
                        "11",
                        "--certify-count",
                        "5",
                        "--quiet",
                        "--out",
                        out,
                    ],
                )
            })
            .find(|(_, err)| !err.contains("Text file busy"))
            .expect("the stand-in trainer stays busy");
        assert_eq!(code, want, "trainer exit {trainer_code}: {err}");
        let args = std::fs::read_to_string(&record).unwrap();
        assert_eq!(
            args.lines().collect::<Vec<_>>(),
            [
                "quickstart",
                "--out",
                out,
                "--epochs",
                "3",
                "--samples",
                "7",
                "--seed",
                "11",
                "--certify-count",
                "5",
                "--quiet"
            ],
            "trainer exit {trainer_code}"
        );
        std::fs::remove_file(&record).unwrap();
    }
}

/// The quadrotor fixture with its mass (the f64 after the record's name `mass`, which
/// postcard writes as its length 4 and its bytes) replaced and the CRC made valid again.
fn quadrotor_with_mass(mass: f64) -> Vec<u8> {
    let mut bytes = std::fs::read(fixture("quadrotor_w8.blob")).unwrap();
    let at = bytes
        .windows(5)
        .position(|w| w == b"\x04mass")
        .expect("the record names the mass")
        + 5;
    assert_eq!(
        f64::from_le_bytes(bytes[at..at + 8].try_into().unwrap()),
        0.5,
        "the layout of docs/blob-format.md"
    );
    bytes[at..at + 8].copy_from_slice(&mass.to_le_bytes());
    let body = bytes.len() - 4;
    let crc = controller_core::blob::crc32(&bytes[..body]);
    bytes[body..].copy_from_slice(&crc.to_le_bytes());
    bytes
}

/// Issue 11, defect 6: a mass of 1e300 (valid CRC) was accepted by `inspect` and
/// overflowed f32 in `simulate`. Both refuse it now, naming the limit; a mass within
/// the limits still simulates.
#[test]
fn a_mass_that_overflows_f32_is_refused_by_inspect_and_simulate() {
    let dir = tempfile::tempdir().unwrap();
    let bad = dir.path().join("heavy.blob");
    std::fs::write(&bad, quadrotor_with_mass(1e300)).unwrap();
    let b = bad.to_str().unwrap();
    let out = dir.path().join("sim");
    for args in [
        vec!["inspect", "--blob", b],
        vec![
            "simulate",
            "--blob",
            b,
            "--samples",
            "1",
            "--out",
            out.to_str().unwrap(),
        ],
    ] {
        let (code, _, err) = firmware_sim(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains("positive problem constant"), "{args:?}: {err}");
        assert!(err.contains("1e300"), "{args:?}: {err}");
    }
    assert!(!out.join("report.json").exists());
    let ok = dir.path().join("ok.blob");
    std::fs::write(&ok, quadrotor_with_mass(0.6)).unwrap();
    let (code, out_text, err) = firmware_sim(&["inspect", "--blob", ok.to_str().unwrap()]);
    assert_eq!(code, 0, "{err}");
    assert!(out_text.contains("work bound"), "{out_text}");
}

/// Issue 11, defects 1 and 7: a simulation too large for the machine is refused before
/// any work, with the memory estimate in the message; a bad states row is reported
/// before any state is simulated, and leaves no output behind.
#[test]
fn simulate_refuses_what_cannot_fit_and_checks_the_states_first() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    let o = out.to_str().unwrap();
    let blob = fixture("quadrotor_w8.blob");
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &blob,
        "--samples",
        "10000000000",
        "--out",
        o,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(
        err.contains("GiB") && err.contains("--samples 10000000000"),
        "{err}"
    );
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &blob,
        "--samples",
        "4611686018427387904",
        "--out",
        o,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("memory"), "{err}");
    let states = dir.path().join("s.csv");
    let header = (0..12)
        .map(|i| format!("z{i}"))
        .collect::<Vec<_>>()
        .join(",");
    let row = ["0.1"; 12].join(",");
    let mut text = format!("{header}\n");
    for _ in 0..5 {
        text.push_str(&row);
        text.push('\n');
    }
    text.push_str("0.1,0.1,x,0,0,0,0,0,0,0,0,0\n");
    std::fs::write(&states, text).unwrap();
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &blob,
        "--states",
        states.to_str().unwrap(),
        "--out",
        o,
    ]);
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("line 7 (state 6), column 3 (z2)"), "{err}");
    // The whole file is checked before the first state is simulated: nothing at all is
    // written, not even the temporary files the streamed outputs start as (the counted
    // work of the refusal, instead of a wall-clock limit).
    let written: Vec<_> = std::fs::read_dir(&out)
        .map(|d| d.map(|e| e.unwrap().file_name()).collect())
        .unwrap_or_default();
    assert!(written.is_empty(), "simulated before refusing: {written:?}");
}

/// `inspect` and `simulate` take blobs of every element type: `inspect` names the
/// element and the payload's size, `simulate` runs the dequantized controller.
#[test]
fn inspect_and_simulate_read_every_element_type() {
    use controller_core::blob::{encode, Blob, ElementType};

    let dir = tempfile::tempdir().unwrap();
    let bytes = std::fs::read(fixture("quadrotor_w8.blob")).unwrap();
    let blob = Blob::decode(&bytes).unwrap();
    let weights: Vec<f32> = blob.weight_iter().collect();
    for element in ElementType::ALL {
        let header = blob.header().clone().with_element(element);
        let path = dir.path().join(format!("{element}.blob"));
        std::fs::write(&path, encode(&header, &weights).unwrap()).unwrap();
        let p = path.to_str().unwrap();
        let (code, out, err) = firmware_sim(&["inspect", "--blob", p]);
        assert_eq!(code, 0, "{element}: {err}");
        let payload = element.payload_bytes(&header.network).unwrap();
        assert!(
            out.contains(&format!("payload       element {element}, {payload} bytes")),
            "{element}: {out}"
        );
        let (code, out, _) = firmware_sim(&["inspect", "--json", "--blob", p]);
        assert_eq!(code, 0);
        let v: serde_json::Value = serde_json::from_str(&out).unwrap();
        assert_eq!(v["payload"]["element"], format!("{element:?}"));
        let sil = dir.path().join(format!("sil-{element}"));
        let (code, _, err) = firmware_sim(&[
            "simulate",
            "--blob",
            p,
            "--samples",
            "2",
            "--quiet",
            "--out",
            sil.to_str().unwrap(),
        ]);
        assert_eq!(code, 0, "{element}: {err}");
        let report: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(sil.join("report.json")).unwrap())
                .unwrap();
        assert_eq!(report["cost"]["non_finite"], 0, "{element}: {report}");
    }
}

/// Runs firmware-sim and kills it after `limit` (a hang is a failure, not a stuck CI
/// job); `None` when it had to be killed.
fn firmware_sim_within(args: &[&str], limit: std::time::Duration) -> Option<(i32, String)> {
    use std::io::Read;
    let mut child = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
        .args(args)
        .stdout(std::process::Stdio::null())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run firmware-sim");
    let start = std::time::Instant::now();
    loop {
        if let Some(status) = child.try_wait().expect("wait for firmware-sim") {
            let mut err = String::new();
            let _ = child.stderr.take().map(|mut e| e.read_to_string(&mut err));
            return Some((status.code().unwrap_or(-1), err));
        }
        if start.elapsed() > limit {
            let _ = child.kill();
            let _ = child.wait();
            return None;
        }
        std::thread::sleep(std::time::Duration::from_millis(50));
    }
}

/// Issue 25 item 1: `simulate` never returned when a state coordinate was near f64's
/// maximum (the figure's axis layout spun for ever), nor with `--accel 5e307`. Both
/// now finish, with the figure written.
#[test]
fn item_1_simulate_returns_on_huge_states() {
    let dir = tempfile::tempdir().unwrap();
    let blob = fixture("quadrotor_w8.blob");
    let states = dir.path().join("s.csv");
    let header = (0..12)
        .map(|i| format!("z{i}"))
        .collect::<Vec<_>>()
        .join(",");
    let mut row = vec!["0.01".to_owned(); 12];
    row[0] = "1.7976931348623157e308".to_owned();
    std::fs::write(&states, format!("{header}\n{}\n", row.join(","))).unwrap();
    let cases: [(&str, Vec<&str>); 2] = [
        ("state", vec!["--states", states.to_str().unwrap()]),
        (
            "accel",
            vec![
                "--samples",
                "1",
                "--scenario",
                "disturbance",
                "--accel",
                "5e307",
            ],
        ),
    ];
    for (name, extra) in cases {
        let out = dir.path().join(name);
        let mut args = vec!["simulate", "--blob", &blob, "--out", out.to_str().unwrap()];
        args.extend(extra);
        let result = firmware_sim_within(&args, std::time::Duration::from_secs(120));
        let (code, err) = result.unwrap_or_else(|| panic!("{name}: simulate hung"));
        assert!(!err.contains("panicked"), "{name}: {err}");
        assert!([0, 1, 2].contains(&code), "{name}: exit code {code}: {err}");
        assert!(out.join("report.json").exists(), "{name}: {err}");
        assert!(
            out.join("figures").read_dir().unwrap().count() > 0,
            "{name}: {err}"
        );
    }
}

/// Issue 25, the class of items 2 and 3: every count and size flag of `firmware-sim`
/// has an upper limit from controller-core's "Command-line counts", refused with a
/// message that names the flag (exit code 2) before any work; `pil --timeout 0` is
/// refused before the build (a minor item).
#[test]
fn item_2_3_every_count_flag_of_firmware_sim_has_a_limit() {
    let dir = tempfile::tempdir().unwrap();
    let blob = fixture("quadrotor_w8.blob");
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    let max = "18446744073709551615";
    let cases: Vec<(&str, Vec<&str>)> = vec![
        (
            "substeps",
            vec![
                "simulate",
                "--blob",
                &blob,
                "--samples",
                "1",
                "--scenario",
                "rk4",
                "--substeps",
                "4294967295",
                "--out",
                o,
            ],
        ),
        (
            "samples",
            vec![
                "simulate",
                "--blob",
                &blob,
                "--samples",
                "100000001",
                "--out",
                o,
            ],
        ),
        (
            "timeout",
            vec!["pil", "--blob", &blob, "--timeout", max, "--out", o],
        ),
        (
            "timeout",
            vec!["pil", "--blob", &blob, "--timeout", "0", "--out", o],
        ),
        (
            "lean-opt-level",
            vec!["pil", "--blob", &blob, "--lean-opt-level", "4", "--out", o],
        ),
        ("epochs", vec!["quickstart", "--epochs", max, "--out", o]),
        ("samples", vec!["quickstart", "--samples", max, "--out", o]),
    ];
    for (flag, args) in cases {
        let (code, _, err) = firmware_sim(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains(&format!("--{flag}")), "{args:?}: {err}");
        assert!(!err.contains("panicked"), "{args:?}: {err}");
    }
    assert!(!out.join("build").exists(), "pil built before its checks");
}

/// Issue 25 item 5, the class: one guard checks every file `simulate` and `pil` write
/// against every file they read, so states kept as `DIR/per_state.csv` or a blob kept
/// as `DIR/pil.log` are refused as inputs of a run into DIR (exit code 2), unchanged.
#[test]
fn item_5_simulate_and_pil_refuse_outputs_over_their_inputs() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out");
    std::fs::create_dir(&out).unwrap();
    let states = out.join("per_state.csv");
    let header = (0..12)
        .map(|i| format!("z{i}"))
        .collect::<Vec<_>>()
        .join(",");
    let text = format!("{header}\n{}\n", ["0.1"; 12].join(","));
    std::fs::write(&states, &text).unwrap();
    let blob = out.join("pil.log");
    std::fs::copy(fixture("quadrotor_w8.blob"), &blob).unwrap();
    let before = std::fs::read(&blob).unwrap();
    let o = out.to_str().unwrap();
    let b = blob.to_str().unwrap();
    let s = states.to_str().unwrap();
    for (needle, args) in [
        (
            "--states",
            vec!["simulate", "--blob", b, "--states", s, "--out", o],
        ),
        ("--blob", vec!["pil", "--blob", b, "--out", o]),
    ] {
        let (code, _, err) = firmware_sim(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(err.contains("same file") && err.contains(needle), "{err}");
    }
    assert_eq!(std::fs::read_to_string(&states).unwrap(), text);
    assert_eq!(std::fs::read(&blob).unwrap(), before);
}

/// Issue 25 item 7: `simulate`'s summary said "0.0 iterations per step, 0 steps at
/// max_iter" while every step returned the fallback control (report.json had
/// `"non_finite_steps": 500`), and per_state.csv said `finite` was true. The summary
/// counts the non-finite steps and warns, and `finite` is false.
#[test]
fn item_7_simulate_summary_reports_non_finite_steps() {
    let dir = tempfile::tempdir().unwrap();
    let states = dir.path().join("s.csv");
    let header = (0..12)
        .map(|i| format!("z{i}"))
        .collect::<Vec<_>>()
        .join(",");
    let mut row = vec!["0.01".to_owned(); 12];
    row[0] = "1e20".to_owned();
    std::fs::write(&states, format!("{header}\n{}\n", row.join(","))).unwrap();
    let out = dir.path().join("sim");
    let (code, stdout, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &fixture("quadrotor_w8.blob"),
        "--states",
        states.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, 0, "{err}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("report.json")).unwrap()).unwrap();
    let n = report["non_finite_steps"].as_u64().unwrap();
    assert!(n > 0, "{report}");
    assert!(
        stdout.contains(&format!("{n} non-finite steps")) && stdout.contains("warning"),
        "{stdout}"
    );
    let per_state = std::fs::read_to_string(out.join("per_state.csv")).unwrap();
    let row = per_state.lines().nth(1).unwrap();
    assert!(row.ends_with(",false"), "{per_state}");
}

/// The values a flag is fuzzed with: all ten hostile values, except a seed flag (any
/// u64 is a valid seed: −1, 2⁶⁴−1 and NaN) and `quickstart`'s counts (an accepted run
/// trains for seconds: the values that its limits refuse or clap rejects).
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

/// The most work units (controller-core's `limits` units, counted by the binary) one
/// fuzz case may do: the bound on a run's time, the same on any machine. The heaviest
/// legitimate case is a `quickstart` epoch of the quadrotor preset with one certified
/// state, about 2.4·10¹⁰ units (mostly its validation pass); every other case is below
/// 10⁸. A case above 10¹¹ does the work of several preset epochs on a tiny budget.
const FUZZ_WORK_LIMIT: u64 = 100_000_000_000;

/// The fuzz cases' watchdog: a guard against a loop that charges no work, never the bound
/// on a run (that is [`FUZZ_WORK_LIMIT`]); generous, so that a loaded or slow machine never
/// trips it.
const WATCHDOG: std::time::Duration = std::time::Duration::from_secs(300);

/// Issue 25, the command-line fuzz test: every numeric flag of every `firmware-sim`
/// subcommand (from its clap definition) with the hostile values of [`fuzz_values`],
/// on tiny budgets (2 sampled states of the 8-wide fixture blob), two processes at a
/// time. `pil` runs with `CARGO=false`, so that every check before the image build runs
/// and the build fails at once. Each run must exit with 0, 1 or 2, without a panic, a
/// signal or a hang (a 60 s watchdog), write nothing outside `--out` and change no
/// input.
#[test]
fn item_fuzz_every_numeric_flag_of_firmware_sim() {
    use clap::CommandFactory;
    use host_support::cli_fuzz;
    let exe = std::path::Path::new(env!("CARGO_BIN_EXE_firmware-sim"));
    let flags = cli_fuzz::numeric_flags(&firmware_sim::cli::Cli::command());
    assert!(
        flags.len() >= 15,
        "only {} numeric flags: {flags:?}",
        flags.len()
    );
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
    std::thread::scope(|scope| {
        for _ in 0..2 {
            scope.spawn(|| {
                let sandbox = tempfile::tempdir().unwrap();
                let inp = sandbox.path().join("in");
                std::fs::create_dir(&inp).unwrap();
                let blob = inp.join("q.blob");
                std::fs::copy(fixture("quadrotor_w8.blob"), &blob).unwrap();
                let states = inp.join("s.csv");
                let header = (0..12).map(|i| format!("z{i}")).collect::<Vec<_>>();
                let row = ["0.1"; 12].join(",");
                std::fs::write(&states, format!("{}\n{row}\n{row}\n", header.join(","))).unwrap();
                let before = cli_fuzz::snapshot(sandbox.path());
                let out = sandbox.path().join("out");
                loop {
                    let i = next.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
                    let Some((command, flag, value)) = cases.get(i) else {
                        break;
                    };
                    std::fs::create_dir(&out).unwrap();
                    let (b, s) = (blob.to_str().unwrap(), states.to_str().unwrap());
                    let mut args: Vec<&str> = vec![command];
                    match command.as_str() {
                        "simulate" => args.extend(["--blob", b, "--samples", "2", "--quiet"]),
                        "pil" => args.extend(["--blob", b, "--states", s]),
                        "quickstart" => args.extend(cli_fuzz::QUICKSTART_BASE),
                        _ => {}
                    }
                    let scenario = match flag.as_str() {
                        "substeps" => Some("rk4"),
                        "sigma" | "noise-seed" => Some("noise"),
                        "accel" | "torque" => Some("disturbance"),
                        "fraction" => Some("mismatch"),
                        "limit" => Some("saturation"),
                        _ => None,
                    };
                    if let Some(sc) = scenario {
                        args.extend(["--scenario", sc]);
                    }
                    let dashed = format!("--{flag}");
                    if let Some(i) = args.iter().position(|a| *a == dashed) {
                        args.drain(i..i + 2);
                    }
                    let run_dir = out.join("run");
                    args.extend([dashed.as_str(), value, "--out", run_dir.to_str().unwrap()]);
                    let args: Vec<String> = args.iter().map(|a| a.to_string()).collect();
                    let o =
                        cli_fuzz::run(exe, &args, sandbox.path(), &[("CARGO", "false")], WATCHDOG);
                    let mut found = cli_fuzz::check(&o, &args, FUZZ_WORK_LIMIT).err();
                    heaviest
                        .lock()
                        .unwrap()
                        .push((o.work.unwrap_or(0), args.join(" ")));
                    std::fs::remove_dir_all(&out).unwrap();
                    if found.is_none() && cli_fuzz::snapshot(sandbox.path()) != before {
                        found = Some(format!(
                            "{}: wrote outside --out or changed an input",
                            args.join(" ")
                        ));
                        for (rel, bytes) in &before {
                            if let Some(b) = bytes {
                                std::fs::write(sandbox.path().join(rel), b).unwrap();
                            }
                        }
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
    eprintln!("fuzzed {} cases of {} flags", cases.len(), flags.len());
}

/// Issue 25 item 15: `inspect` of an 8 GiB file read it whole (29 s, 8 GB RSS) only to
/// report a bad magic number. A file longer than the largest blob the format allows
/// (about 64 MiB) is refused by its length before it is read, by every command.
#[test]
fn item_15_a_file_longer_than_any_blob_is_refused_before_reading() {
    let dir = tempfile::tempdir().unwrap();
    let big = dir.path().join("big.blob");
    let f = std::fs::File::create(&big).unwrap();
    f.set_len(host_support::guard::MAX_BLOB_FILE_BYTES + 1)
        .unwrap(); // sparse
    let b = big.to_str().unwrap();
    let out = dir.path().join("out");
    let o = out.to_str().unwrap();
    for args in [
        vec!["inspect", "--blob", b],
        vec!["simulate", "--blob", b, "--samples", "1", "--out", o],
        vec!["pil", "--blob", b, "--out", o],
    ] {
        let (code, _, err) = firmware_sim(&args);
        assert_eq!(code, 2, "{args:?}: {err}");
        assert!(
            err.contains("more than the largest blob"),
            "{args:?}: {err}"
        );
    }
}

/// Issue 25 item 16: `simulate` estimated memory but not disk (200,000 states wrote an
/// 18.9 GB trajectories.csv). 5e7 states need about 100 GiB of outputs but little
/// memory: refused before any file is written, with the estimate and the free space.
/// (This assumes the test's file system has less than about 100 GiB free.)
#[test]
fn item_16_simulate_refuses_outputs_larger_than_the_free_disk() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("sim");
    let blob = fixture("quadrotor_w8.blob");
    let args = [
        "simulate",
        "--blob",
        &blob,
        "--samples",
        "50000000",
        "--out",
        out.to_str().unwrap(),
    ];
    let (code, err) = firmware_sim_within(&args, std::time::Duration::from_secs(30))
        .expect("simulate did not return within 30 s: it simulated instead of refusing");
    assert_eq!(code, 2, "{err}");
    assert!(err.contains("free") && err.contains("GiB"), "{err}");
    assert!(err.contains("fewer states"), "{err}");
    assert!(
        !out.exists(),
        "a refused simulation created {}",
        out.display()
    );
}

/// Issue 25 item 16: a killed `simulate` left `.trajectories.csv.PID-1.tmp` (6.3 GB after
/// 2 minutes) behind. On SIGTERM and SIGINT the temporaries are removed, and the process
/// still ends by the signal.
#[test]
fn item_16_an_interrupted_simulate_removes_its_temporaries() {
    use std::os::unix::process::ExitStatusExt;
    for signal in ["TERM", "INT"] {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("sim");
        let mut child = Command::new(env!("CARGO_BIN_EXE_firmware-sim"))
            .args([
                "simulate",
                "--blob",
                &fixture("quadrotor_w8.blob"),
                "--samples",
                "100000",
                "--out",
                out.to_str().unwrap(),
            ])
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::null())
            .spawn()
            .unwrap();
        let temps = || -> Vec<String> {
            std::fs::read_dir(&out)
                .map(|d| {
                    d.filter_map(|e| e.ok()?.file_name().into_string().ok())
                        .filter(|n| n.ends_with(".tmp"))
                        .collect()
                })
                .unwrap_or_default()
        };
        // Waits (without a deadline on the result) for the streamed temporaries.
        while temps().len() < 2 {
            assert!(child.try_wait().unwrap().is_none(), "simulate ended early");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        let kill = Command::new("kill")
            .args([&format!("-{signal}"), &child.id().to_string()])
            .status()
            .unwrap();
        assert!(kill.success());
        let status = child.wait().unwrap();
        assert!(status.signal().is_some(), "SIG{signal}: {status:?}");
        assert_eq!(
            temps(),
            Vec::<String>::new(),
            "SIG{signal} left temporaries"
        );
    }
}

/// Issue 25 (minor): command-line values were echoed whole by parse errors. At most 80
/// characters of a value are echoed now.
#[test]
fn item_minor_a_huge_value_is_echoed_truncated() {
    let huge = "x".repeat(100_000);
    let (code, _, err) = firmware_sim(&["simulate", "--scenario", &huge]);
    assert_eq!(code, 2, "{}", &err[..err.len().min(300)]);
    assert!(err.contains("more bytes"), "{}", &err[..err.len().min(300)]);
    assert!(err.len() < 2_000, "{} bytes of stderr", err.len());
}

/// Issue 25 (minor): `simulate` accepted other scenarios' flags (`--sigma` with the
/// nominal scenario) and ignored them. They are refused, naming the flag and the
/// scenario; the flags of the chosen scenario are accepted.
#[test]
fn item_minor_simulate_refuses_other_scenarios_flags() {
    let dir = tempfile::tempdir().unwrap();
    let blob = fixture("quadrotor_w8.blob");
    let out = dir.path().join("sim");
    let o = out.to_str().unwrap();
    for (scenario, flag, value) in [
        ("nominal", "--sigma", "0.1"),
        ("nominal", "--fraction", "0.2"),
        ("rk4", "--accel", "1"),
        ("noise", "--substeps", "4"),
        ("mismatch", "--limit", "2"),
        ("saturation", "--parameter", "mass"),
        ("disturbance", "--noise-seed", "3"),
    ] {
        let (code, _, err) = firmware_sim(&[
            "simulate",
            "--blob",
            &blob,
            "--samples",
            "1",
            "--scenario",
            scenario,
            flag,
            value,
            "--quiet",
            "--out",
            o,
        ]);
        assert_eq!(code, 2, "{scenario} {flag}: {err}");
        assert!(
            err.contains(flag) && err.contains(&format!("--scenario {scenario}")),
            "{scenario} {flag}: {err}"
        );
        assert!(!out.exists(), "{scenario} {flag}: an output was written");
    }
    let (code, _, err) = firmware_sim(&[
        "simulate",
        "--blob",
        &blob,
        "--samples",
        "1",
        "--scenario",
        "saturation",
        "--fraction",
        "0.5",
        "--limit",
        "2",
        "--quiet",
        "--out",
        o,
    ]);
    assert_eq!(code, 0, "{err}");
}

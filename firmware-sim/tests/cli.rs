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
    assert!(out.contains("bicycles (n = 12, m = 6)"), "{out}");
    assert!(out.contains("width 8, depth 3, rank 4"), "{out}");
    let (code, out, _) =
        firmware_sim(&["inspect", "--json", "--blob", &fixture("bicycles3_w8.blob")]);
    assert_eq!(code, 0);
    let v: serde_json::Value = serde_json::from_str(&out).unwrap();
    assert_eq!(v["state_dim"], 12);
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

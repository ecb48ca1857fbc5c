//! Processor in the loop: builds the bare-metal image (`firmware-sim/firmware`) with a
//! blob embedded, runs it under `qemu-system-arm` (Cortex-M4F, mps2-an386, with
//! `-icount shift=0` so that SysTick counts instructions), and parses what it prints.
//!
//! The image's output protocol is documented in `firmware-sim/firmware/src/main.rs`.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use serde::Serialize;

/// One control step as the firmware reports it.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PilStep {
    /// Step index k.
    pub k: usize,
    /// Instructions of the `control` call (SysTick ticks × 40).
    pub instructions: u64,
    /// Fixed-point iterations.
    pub iterations: u32,
    /// Termination status.
    pub termination: String,
    /// State z_k before the step.
    pub state: Vec<f64>,
    /// Applied control u_k.
    pub control: Vec<f64>,
}

/// A parsed firmware run.
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct PilRun {
    /// Problem name.
    pub problem: String,
    /// The blob's weight element type as the image reports it (`f32`, `f16`, `int8`).
    pub element: String,
    /// State dimension.
    pub n: usize,
    /// Control dimension.
    pub m: usize,
    /// Instructions of `Controller::from_blob` (decode, CRC, finiteness checks).
    pub load_instructions: u64,
    /// The steps.
    pub steps: Vec<PilStep>,
    /// Final state.
    pub final_state: Vec<f64>,
    /// Closed-loop cost J computed on the target.
    pub cost: f64,
    /// Stack high-water mark of the control calls, in bytes.
    pub stack_bytes: u64,
    /// Stack high-water mark of the whole program (with semihosting output), in bytes.
    pub stack_total_bytes: u64,
    /// The reference pass's solver tolerance and iteration cap.
    pub reference_settings: (f64, u32),
    /// The reference pass (the solver converged to f32 precision).
    pub reference_steps: Vec<PilStep>,
    /// Final state of the reference pass.
    pub reference_final_state: Vec<f64>,
    /// Cost of the reference pass.
    pub reference_cost: f64,
}

/// Flash and RAM footprint of the image (from `size`-style section totals).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Footprint {
    /// `.text` + `.rodata` + `.data` initialisers: what is programmed into flash.
    pub flash_bytes: u64,
    /// Of which the embedded blob (weights included).
    pub blob_bytes: u64,
    /// `.data` + `.bss` + `.uninit`: static RAM.
    pub static_ram_bytes: u64,
}

/// A failure of the PIL pipeline.
#[derive(Debug, thiserror::Error)]
pub enum PilError {
    /// A tool is missing.
    #[error("`{tool}` was not found: {hint}")]
    MissingTool {
        /// The program.
        tool: String,
        /// How to install it.
        hint: String,
    },
    /// Building the firmware failed.
    #[error("building the firmware failed:\n{0}")]
    Build(String),
    /// QEMU failed or the firmware reported an error.
    #[error("the firmware run failed: {0}")]
    Run(String),
    /// The output could not be parsed.
    #[error("cannot parse the firmware output, line {line}: {msg}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        msg: String,
    },
    /// I/O.
    #[error("{0}")]
    Io(#[from] std::io::Error),
}

/// Where the firmware crate lives (next to this crate's manifest).
pub fn firmware_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("firmware")
}

/// Where the minimal deployment image lives (`firmware-sim/lean`).
pub fn lean_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("lean")
}

/// Where the host twin lives (`firmware-sim/pil-host`).
pub fn host_twin_dir() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("pil-host")
}

/// Which build of the closed loop.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Build {
    /// The Cortex-M4F image (thumbv7em-none-eabihf), run under QEMU.
    Firmware,
    /// The host twin: the same closed-loop code and controller type, for this machine.
    HostTwin,
    /// The minimal deployment image (`firmware-sim/lean`): one controller, no
    /// formatting, built for size; run under QEMU for its footprint and step cost.
    Lean,
}

/// Builds the image (or its host twin) for `blob` with the initial state `z0`, `steps`
/// control steps and the fixed-point `method`; returns the path of the executable. The build uses its own
/// target directory under `target_dir`, so concurrent runs with different blobs do
/// not overwrite each other.
pub fn build(
    which: Build,
    blob: &Path,
    z0: &[f64],
    steps: usize,
    method: controller_core::fixed_point::Method,
    target_dir: &Path,
) -> Result<PathBuf, PilError> {
    let blob = std::fs::canonicalize(blob)?;
    // Cargo runs in the crate's directory: a relative target directory would be
    // resolved there, not here.
    let target_dir = &std::path::absolute(target_dir)?;
    let z0: Vec<String> = z0.iter().map(|x| format!("{x:?}")).collect();
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let (dir, target, exe) = match which {
        Build::Firmware => (
            firmware_dir(),
            Some("thumbv7em-none-eabihf"),
            target_dir.join("thumbv7em-none-eabihf/release/jfb-firmware"),
        ),
        Build::HostTwin => (
            host_twin_dir(),
            None,
            target_dir.join("release/jfb-pil-host"),
        ),
        Build::Lean => (
            lean_dir(),
            Some("thumbv7em-none-eabihf"),
            target_dir.join("thumbv7em-none-eabihf/release/jfb-lean"),
        ),
    };
    let mut cmd = Command::new(cargo);
    cmd.current_dir(dir)
        .args(["build", "--release", "--quiet", "--target-dir"])
        .arg(target_dir);
    if let Some(t) = target {
        cmd.args(["--target", t]);
    }
    let output = cmd
        .env("JFB_BLOB", &blob)
        .env("JFB_INITIAL_STATE", z0.join(","))
        .env("JFB_STEPS", steps.to_string())
        .env(
            "JFB_SOLVER",
            match method {
                controller_core::fixed_point::Method::Gradient => "gradient",
                controller_core::fixed_point::Method::Newton => "newton",
            },
        )
        // The host build's flags (coverage, sanitizers) must not leak into the image.
        .env_remove("RUSTFLAGS")
        .env_remove("CARGO_ENCODED_RUSTFLAGS")
        .env_remove("CARGO_BUILD_TARGET")
        .stdin(Stdio::null())
        .output()
        .map_err(|e| PilError::MissingTool {
            tool: "cargo".into(),
            hint: e.to_string(),
        })?;
    if !output.status.success() {
        let mut msg = String::from_utf8_lossy(&output.stderr).into_owned();
        if msg.contains("thumbv7em-none-eabihf") && msg.contains("target may not be installed") {
            msg.push_str("\nhint: rustup target add thumbv7em-none-eabihf");
        }
        return Err(PilError::Build(msg));
    }
    Ok(exe)
}

/// Runs the host twin and returns its standard output.
pub fn run_host_twin(exe: &Path) -> Result<String, PilError> {
    let out = Command::new(exe).stdin(Stdio::null()).output()?;
    let text = String::from_utf8_lossy(&out.stdout).into_owned();
    if let Some(line) = text.lines().find(|l| l.starts_with("ERROR")) {
        return Err(PilError::Run(format!("host twin: {line}")));
    }
    if !out.status.success() {
        return Err(PilError::Run(format!(
            "the host twin exited with {}",
            out.status
        )));
    }
    Ok(text)
}

/// Runs the image under QEMU (with a time limit) and returns its standard output.
pub fn run_qemu(elf: &Path, timeout: Duration) -> Result<String, PilError> {
    let mut child = Command::new("qemu-system-arm")
        .args([
            "-cpu",
            "cortex-m4",
            "-machine",
            "mps2-an386",
            "-nographic",
            "-monitor",
            "none",
            "-serial",
            "none",
            "-semihosting-config",
            "enable=on,target=native",
            "-icount",
            "shift=0",
            "-kernel",
        ])
        .arg(elf)
        .stdin(Stdio::null())
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .map_err(|_| PilError::MissingTool {
            tool: "qemu-system-arm".into(),
            hint: "install it (Debian: apt-get install qemu-system-arm)".into(),
        })?;
    // Read the pipes on threads so that a chatty image cannot block on a full pipe.
    let mut stdout = child
        .stdout
        .take()
        .ok_or_else(|| PilError::Run("no stdout".into()))?;
    let mut stderr = child
        .stderr
        .take()
        .ok_or_else(|| PilError::Run("no stderr".into()))?;
    let out_thread = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stdout, &mut s).map(|_| s)
    });
    let err_thread = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).map(|_| s)
    });
    let start = std::time::Instant::now();
    let status = loop {
        if let Some(status) = child.try_wait()? {
            break status;
        }
        if start.elapsed() > timeout {
            let _ = child.kill();
            let _ = child.wait();
            return Err(PilError::Run(format!(
                "QEMU did not finish within {timeout:?}"
            )));
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let out = out_thread
        .join()
        .map_err(|_| PilError::Run("reader thread".into()))??;
    let err = err_thread
        .join()
        .map_err(|_| PilError::Run("reader thread".into()))??;
    if let Some(line) = out.lines().find(|l| l.starts_with("ERROR")) {
        return Err(PilError::Run(line.to_owned()));
    }
    if !status.success() {
        return Err(PilError::Run(format!("QEMU exited with {status}: {err}")));
    }
    Ok(out)
}

/// Parses the firmware's output protocol.
pub fn parse_output(text: &str) -> Result<PilRun, PilError> {
    let mut run = PilRun {
        problem: String::new(),
        element: String::new(),
        n: 0,
        m: 0,
        load_instructions: 0,
        steps: Vec::new(),
        final_state: Vec::new(),
        cost: f64::NAN,
        stack_bytes: 0,
        stack_total_bytes: 0,
        reference_settings: (f64::NAN, 0),
        reference_steps: Vec::new(),
        reference_final_state: Vec::new(),
        reference_cost: f64::NAN,
    };
    let mut saw_end = false;
    let mut saw_selfcheck = false;
    for (i, line) in text.lines().enumerate() {
        let bad = |msg: &str| PilError::Parse {
            line: i + 1,
            msg: format!("{msg}: `{line}`"),
        };
        let mut f = line.split_whitespace();
        let num = |s: Option<&str>| -> Result<f64, PilError> {
            s.ok_or_else(|| bad("missing field"))?
                .parse::<f64>()
                .map_err(|_| bad("not a number"))
        };
        match f.next() {
            Some("JFB-PIL") if f.next() != Some("1") => {
                return Err(bad("unknown protocol version"));
            }
            Some("PROBLEM") => {
                run.problem = f.next().ok_or_else(|| bad("missing name"))?.to_owned();
                run.n = num(f.next())? as usize;
                run.m = num(f.next())? as usize;
            }
            Some("ELEMENT") => {
                run.element = f
                    .next()
                    .ok_or_else(|| bad("missing element type"))?
                    .to_owned();
            }
            Some("SELFCHECK") => saw_selfcheck = f.next() == Some("ok"),
            Some("LOAD") => run.load_instructions = num(f.next())? as u64,
            Some(tag @ ("STEP" | "REF")) => {
                let k = num(f.next())? as usize;
                let instructions = num(f.next())? as u64;
                let iterations = num(f.next())? as u32;
                let termination = f
                    .next()
                    .ok_or_else(|| bad("missing termination"))?
                    .to_owned();
                let _residual = num(f.next())?;
                let values: Vec<f64> = f
                    .map(|s| s.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad("not a number"))?;
                if values.len() != run.n + run.m {
                    return Err(bad("wrong number of values"));
                }
                let step = PilStep {
                    k,
                    instructions,
                    iterations,
                    termination,
                    state: values[..run.n].to_vec(),
                    control: values[run.n..].to_vec(),
                };
                if tag == "STEP" {
                    run.steps.push(step);
                } else {
                    run.reference_steps.push(step);
                }
            }
            Some("REFERENCE") => {
                run.reference_settings = (num(f.next())?, num(f.next())? as u32);
            }
            Some("REFFINAL") => {
                run.reference_final_state = f
                    .map(|s| s.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad("not a number"))?;
            }
            Some("REFCOST") => run.reference_cost = num(f.next())?,
            Some("FINAL") => {
                run.final_state = f
                    .map(|s| s.parse::<f64>())
                    .collect::<Result<_, _>>()
                    .map_err(|_| bad("not a number"))?;
            }
            Some("COST") => run.cost = num(f.next())?,
            Some("STACK") => run.stack_bytes = num(f.next())? as u64,
            Some("STACKTOTAL") => run.stack_total_bytes = num(f.next())? as u64,
            Some("END") => saw_end = true,
            _ => {}
        }
    }
    if !saw_selfcheck {
        return Err(PilError::Parse {
            line: 0,
            msg: "the firmware did not report a passing kernel self-check".into(),
        });
    }
    if !saw_end {
        return Err(PilError::Parse {
            line: text.lines().count(),
            msg: "the run did not reach END".into(),
        });
    }
    Ok(run)
}

/// What the minimal deployment image reports (see `firmware-sim/lean/src/main.rs`).
#[derive(Clone, Debug, PartialEq, Serialize)]
pub struct LeanRun {
    /// The weight element type.
    pub element: String,
    /// Stack of the first control call, bytes.
    pub stack_bytes: u64,
    /// Instructions of each control call.
    pub step_instructions: Vec<u64>,
}

/// Parses the minimal image's output.
pub fn parse_lean_output(text: &str) -> Result<LeanRun, PilError> {
    let mut run = LeanRun {
        element: String::new(),
        stack_bytes: 0,
        step_instructions: Vec::new(),
    };
    let mut saw_header = false;
    let mut saw_end = false;
    for (i, line) in text.lines().enumerate() {
        let bad = |msg: &str| PilError::Parse {
            line: i + 1,
            msg: format!("{msg}: `{line}`"),
        };
        let mut f = line.split_whitespace();
        let tag = f.next();
        let mut int = || -> Result<u64, PilError> {
            f.next()
                .ok_or_else(|| bad("missing field"))?
                .parse::<u64>()
                .map_err(|_| bad("not a whole number"))
        };
        match tag {
            Some("JFB-LEAN") => {
                if int()? != 1 {
                    return Err(bad("unknown protocol version"));
                }
                saw_header = true;
            }
            Some("ELEMENT") => {
                run.element = line.split_whitespace().nth(1).unwrap_or("").to_owned();
            }
            Some("STACK") => run.stack_bytes = int()?,
            Some("S") => run.step_instructions.push(int()?),
            Some("END") => saw_end = true,
            _ => {}
        }
    }
    if !saw_header || !saw_end {
        return Err(PilError::Parse {
            line: text.lines().count(),
            msg: "the minimal image's output lacks JFB-LEAN 1 or END".into(),
        });
    }
    Ok(run)
}

/// Flash and static RAM of the image, from its section headers (`llvm-size -A` or
/// `arm-none-eabi-size -A`).
pub fn footprint(elf: &Path, blob_bytes: u64) -> Result<Footprint, PilError> {
    let tools = ["arm-none-eabi-size", "llvm-size"];
    let mut last = None;
    for tool in tools {
        match Command::new(tool).arg("-A").arg(elf).output() {
            Ok(out) if out.status.success() => {
                let text = String::from_utf8_lossy(&out.stdout);
                let mut fp = Footprint {
                    flash_bytes: 0,
                    blob_bytes,
                    static_ram_bytes: 0,
                };
                for line in text.lines() {
                    let mut f = line.split_whitespace();
                    let (Some(name), Some(size)) = (f.next(), f.next()) else {
                        continue;
                    };
                    let Ok(size) = size.parse::<u64>() else {
                        continue;
                    };
                    match name {
                        ".vector_table" | ".text" | ".rodata" => fp.flash_bytes += size,
                        ".data" => {
                            fp.flash_bytes += size;
                            fp.static_ram_bytes += size;
                        }
                        ".bss" | ".uninit" => fp.static_ram_bytes += size,
                        _ => {}
                    }
                }
                return Ok(fp);
            }
            Ok(out) => last = Some(String::from_utf8_lossy(&out.stderr).into_owned()),
            Err(e) => last = Some(e.to_string()),
        }
    }
    Err(PilError::MissingTool {
        tool: "arm-none-eabi-size or llvm-size".into(),
        hint: format!(
            "install binutils-arm-none-eabi (Debian) or the llvm-tools component ({})",
            last.unwrap_or_default()
        ),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_the_protocol_and_rejects_broken_output() {
        let text = "JFB-PIL 1\nSELFCHECK ok\nPROBLEM quadrotor 2 1 2\nELEMENT f16\nLOAD 400\n\
                    STEP 0 1200 3 converged 1e-6 0.5 -1 2\n\
                    STEP 1 1160 2 converged 2e-6 0.4 -0.9 1.5\n\
                    FINAL 0.3 -0.8\nCOST 4.5e0\nREFERENCE 1e-6 5000\n\
                    REF 0 1300 9 converged 1e-7 0.5 -1 2.1\nREFFINAL 0.2 -0.7\nREFCOST 4.4\n\
                    STACK 4096\nEND\n";
        let run = parse_output(text).unwrap();
        assert_eq!((run.n, run.m, run.steps.len()), (2, 1, 2));
        assert_eq!(run.steps[1].state, vec![0.4, -0.9]);
        assert_eq!(run.steps[1].control, vec![1.5]);
        assert_eq!(run.steps[0].instructions, 1200);
        assert_eq!(run.element, "f16");
        assert_eq!(run.final_state, vec![0.3, -0.8]);
        assert_eq!(
            (run.cost, run.stack_bytes, run.load_instructions),
            (4.5, 4096, 400)
        );
        assert!(parse_output(&text.replace("END\n", "")).is_err());
        assert!(parse_output(&text.replace("0.4 -0.9 1.5", "0.4 1.5")).is_err());
        assert!(parse_output(&text.replace("JFB-PIL 1", "JFB-PIL 9")).is_err());
        assert!(parse_output(&text.replace("SELFCHECK ok\n", "")).is_err());
    }

    #[test]
    fn parses_the_lean_protocol_and_rejects_broken_output() {
        let text = "JFB-LEAN 1\nELEMENT f16\nSTACK 4056\nS 274880\nS 275000\nEND\n";
        let run = parse_lean_output(text).unwrap();
        assert_eq!(run.element, "f16");
        assert_eq!(run.stack_bytes, 4056);
        assert_eq!(run.step_instructions, vec![274_880, 275_000]);
        assert!(parse_lean_output(&text.replace("END\n", "")).is_err());
        assert!(parse_lean_output(&text.replace("JFB-LEAN 1", "JFB-LEAN 2")).is_err());
        assert!(parse_lean_output(&text.replace("S 275000", "S x")).is_err());
    }
}

//! Processor in the loop: builds the bare-metal image (`firmware-sim/firmware`) with a
//! blob embedded, runs it under `qemu-system-arm` (Cortex-M4F, mps2-an386, with
//! `-icount shift=0` so that SysTick counts instructions), and parses what it prints.
//!
//! The image's output protocol is documented in `firmware-sim/firmware/src/main.rs`.
//!
//! # User images: a problem type of the user's crate
//!
//! The image crates (`firmware-sim/firmware`, `pil-host`, `lean`) compile a controller
//! of a built-in problem, chosen by their build scripts from the blob's record. For a
//! problem of a crate the user owns ([`UserProblem`]: `--problem-crate DIR
//! --problem-type PATH`), [`build`] generates, under the build directory, one small
//! wrapper crate per image (`user-images/<image>/`): the image's own `Cargo.toml`
//! (profiles, dependencies) with its relative paths made absolute, the user's crate
//! added as a dependency and a build dependency, its `Cargo.lock`, and a `[[bin]]`
//! whose source is the image's own `src/main.rs`; its generated build script calls
//! `shape_gen::generate_for::<PATH<f64>>`, so the compiled types are `PATH<f32>` (the
//! controller's problem) and `PATH<f64>` (the plant). Cargo runs in the image's
//! directory, so the image's `.cargo/config.toml` (target, `-Tlink.x`, target-cpu)
//! applies too. Everything but the problem type is the built-in images' code and
//! settings, and the built-in images themselves are built as before.
//!
//! Why wrappers: Cargo cannot add a dependency from the command line, and the image
//! must be compiled with the user's crate as one. Turning each image into a library
//! generic over the controller type (problem, n, m, network shape, weight storage) with
//! thin binaries would have changed the built-in images' code and their committed
//! instruction counts for nothing; a wrapper compiles the very same `main.rs` with the
//! same profile and locked dependencies, so a user's figures are measured exactly as
//! the built-in ones, and the built-in images do not change at all (their generated
//! `shape.rs`, and so their instructions per step, flash, RAM and stack, are
//! identical).

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use clap::Args;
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
    /// `--problem-crate` / `--problem-type` do not name a problem type that the images
    /// can be built for, or that type refuses the blob (the caller's mistake).
    #[error("{0}")]
    Problem(String),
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
/// control steps and the fixed-point `method`; returns the path of the executable. The
/// build uses its own target directory under `target_dir`, so concurrent runs with
/// different blobs do not overwrite each other.
///
/// `problem`: `None` for a blob of a built-in problem; a [`UserProblem`] builds the
/// image for that type (see the module docs, "User images"). `z0` and `steps` `None`:
/// the problem's initial mean and nt, as the image's build script computes them.
/// `lean_opt_level`: the opt-level of the [`Build::Lean`] image (its profile's own,
/// "s", if `None`); the other builds keep their profiles' levels.
#[allow(clippy::too_many_arguments)] // the image's inputs, each a build setting
pub fn build(
    which: Build,
    blob: &Path,
    z0: Option<&[f64]>,
    steps: Option<usize>,
    method: controller_core::fixed_point::Method,
    target_dir: &Path,
    problem: Option<&UserProblem>,
    lean_opt_level: Option<&str>,
) -> Result<PathBuf, PilError> {
    let blob = std::fs::canonicalize(blob)?;
    // Cargo runs in the crate's directory: a relative target directory would be
    // resolved there, not here.
    let target_dir = &std::path::absolute(target_dir)?;
    let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
    let (dir, target, mut exe) = match which {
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
    cmd.current_dir(&dir)
        .args(["build", "--release", "--quiet", "--target-dir"])
        .arg(target_dir);
    if let Some(t) = target {
        cmd.args(["--target", t]);
    }
    if let Some(user) = problem {
        let (manifest, bin) = user_image(which, &dir, user, target_dir)?;
        cmd.arg("--manifest-path").arg(manifest);
        exe.set_file_name(bin);
    }
    match z0 {
        Some(z0) => {
            let z0: Vec<String> = z0.iter().map(|x| format!("{x:?}")).collect();
            cmd.env("JFB_INITIAL_STATE", z0.join(","));
        }
        None => {
            cmd.env_remove("JFB_INITIAL_STATE");
        }
    }
    match steps {
        Some(steps) => cmd.env("JFB_STEPS", steps.to_string()),
        None => cmd.env_remove("JFB_STEPS"),
    };
    // Cargo's profile override by environment: only for the minimal image, and never
    // inherited from the caller's environment.
    match (which, lean_opt_level) {
        (Build::Lean, Some(level)) => cmd.env("CARGO_PROFILE_RELEASE_OPT_LEVEL", level),
        _ => cmd.env_remove("CARGO_PROFILE_RELEASE_OPT_LEVEL"),
    };
    let output = cmd
        .env("JFB_BLOB", &blob)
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
        if let Some(user) = problem {
            if let Some(e) = user.build_error(&msg) {
                return Err(e);
            }
        }
        if msg.contains("thumbv7em-none-eabihf") && msg.contains("target may not be installed") {
            msg.push_str("\nhint: rustup target add thumbv7em-none-eabihf");
        }
        return Err(PilError::Build(msg));
    }
    Ok(exe)
}

/// `--problem-crate` and `--problem-type` of `pil`: the images for a problem type of a
/// crate the user owns (see the module docs, "User images").
#[derive(Clone, Debug, Default, Args)]
pub struct ProblemCrateArgs {
    /// For a blob of a problem of your own crate: the directory of that crate (its
    /// `Cargo.toml`; it must depend on this workspace's controller-core by path). The
    /// images are built with it as a dependency; nothing in this workspace changes.
    #[arg(long, value_name = "DIR", requires = "problem_type")]
    pub problem_crate: Option<PathBuf>,
    /// With --problem-crate: the problem type, a path generic over the scalar, as in
    /// `pendulum_example::PendulumProblem` (the image compiles `PATH<f32>` for the
    /// controller and `PATH<f64>` for the plant; both must read the blob's record).
    #[arg(long, value_name = "PATH", requires = "problem_crate")]
    pub problem_type: Option<String>,
}

impl ProblemCrateArgs {
    /// The user's problem, checked (`None` without the flags: a built-in problem).
    pub fn resolve(&self) -> Result<Option<UserProblem>, PilError> {
        match (&self.problem_crate, &self.problem_type) {
            (Some(dir), Some(ty)) => UserProblem::new(dir, ty).map(Some),
            (None, None) => Ok(None),
            _ => Err(PilError::Problem(
                "--problem-crate and --problem-type go together".into(),
            )),
        }
    }
}

/// A problem type of a user's crate that the images are built for.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UserProblem {
    /// The crate's directory (canonical).
    pub crate_dir: PathBuf,
    /// Its package name (as in `Cargo.toml`).
    pub package: String,
    /// Its library's crate name (what Rust paths start with).
    pub lib: String,
    /// The problem type's path, generic over the scalar (`lib::Type`).
    pub type_path: String,
}

/// A Rust identifier (not a keyword that cannot start or continue a type path here).
fn is_identifier(s: &str) -> bool {
    let mut chars = s.chars();
    let head = chars
        .next()
        .is_some_and(|c| c.is_ascii_alphabetic() || c == '_');
    head && chars.all(|c| c.is_ascii_alphanumeric() || c == '_')
        && s != "_"
        && !matches!(s, "crate" | "self" | "super" | "Self")
}

impl UserProblem {
    /// Checks `crate_dir` (a package with a library that depends on this workspace's
    /// controller-core by path, read with `cargo metadata`) and `type_path` (a path
    /// `lib::…::Type` of identifiers, without generic arguments). Whether the type
    /// exists, is generic over the scalar and reads the blob's record is found when
    /// the image is built ([`build`] reports it as [`PilError::Problem`]).
    pub fn new(crate_dir: &Path, type_path: &str) -> Result<Self, PilError> {
        let shown = crate_dir.display();
        let problem = |msg: String| PilError::Problem(format!("--problem-crate {shown}: {msg}"));
        let dir = std::fs::canonicalize(crate_dir)
            .map_err(|e| problem(format!("{e} (pass the directory of your problem's crate)")))?;
        if !dir.is_dir() {
            return Err(problem(
                "not a directory (pass the directory of your problem's crate)".into(),
            ));
        }
        let manifest = dir.join("Cargo.toml");
        if !manifest.is_file() {
            return Err(problem(
                "has no Cargo.toml (pass the directory of your problem's crate)".into(),
            ));
        }
        let cargo = std::env::var_os("CARGO").unwrap_or_else(|| "cargo".into());
        let out = Command::new(cargo)
            .args([
                "metadata",
                "--no-deps",
                "--format-version",
                "1",
                "--manifest-path",
            ])
            .arg(&manifest)
            .stdin(Stdio::null())
            .output()
            .map_err(|e| PilError::MissingTool {
                tool: "cargo".into(),
                hint: e.to_string(),
            })?;
        if !out.status.success() {
            let err = String::from_utf8_lossy(&out.stderr);
            return Err(problem(format!(
                "cargo cannot read its Cargo.toml: {}",
                err.trim()
            )));
        }
        let meta: serde_json::Value = serde_json::from_slice(&out.stdout)
            .map_err(|e| problem(format!("cannot parse `cargo metadata`: {e}")))?;
        let package = meta["packages"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|p| {
                p["manifest_path"]
                    .as_str()
                    .and_then(|m| std::fs::canonicalize(m).ok())
                    .is_some_and(|m| m == manifest)
            })
            .ok_or_else(|| {
                problem("its Cargo.toml is a workspace's, not a package's (pass the directory of the crate that defines the problem type)".into())
            })?;
        let name = package["name"].as_str().unwrap_or_default().to_owned();
        let lib = package["targets"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|t| {
                t["kind"]
                    .as_array()
                    .is_some_and(|k| k.iter().any(|k| k == "lib" || k == "rlib"))
            })
            .and_then(|t| t["name"].as_str())
            .map(|n| n.replace('-', "_"))
            .ok_or_else(|| {
                problem(format!(
                    "the package `{name}` has no library (the images depend on it as a library: add src/lib.rs)"
                ))
            })?;
        // Its problem type must implement this workspace's controller-core traits.
        let core = std::fs::canonicalize(
            Path::new(env!("CARGO_MANIFEST_DIR")).join("../controller-core"),
        )?;
        let core_dep = package["dependencies"]
            .as_array()
            .into_iter()
            .flatten()
            .find(|d| d["name"] == "controller-core" && d["kind"].is_null());
        let same_core = core_dep
            .and_then(|d| d["path"].as_str())
            .and_then(|p| std::fs::canonicalize(p).ok())
            .is_some_and(|p| p == core);
        if !same_core {
            let found = match core_dep {
                None => "no dependency on controller-core".to_owned(),
                Some(d) => format!(
                    "controller-core from {}",
                    d["path"]
                        .as_str()
                        .or(d["source"].as_str())
                        .unwrap_or("elsewhere")
                ),
            };
            return Err(problem(format!(
                "the package `{name}` has {found}; the images need it to depend on controller-core = {{ path = \"{}\" }} (this workspace's), so that its problem type implements the images' traits",
                core.display()
            )));
        }
        let segments: Vec<&str> = type_path.split("::").collect();
        let path_ok = segments.len() >= 2 && segments.iter().all(|s| is_identifier(s));
        if !path_ok {
            return Err(PilError::Problem(format!(
                "--problem-type {type_path:?} is not a type path: give it as `{lib}::Type` (identifiers separated by `::`, without the generic scalar, e.g. `pendulum_example::PendulumProblem`)"
            )));
        }
        if segments[0] != lib && segments[0] != "controller_core" {
            return Err(PilError::Problem(format!(
                "--problem-type {type_path}: the path must start with the crate's name `{lib}` (the library of --problem-crate {shown})"
            )));
        }
        Ok(Self {
            crate_dir: dir,
            package: name,
            lib,
            type_path: type_path.to_owned(),
        })
    }

    /// The user's mistake in a failed build's output, if it is one: a blob that the type
    /// refuses (or a bad `--steps`), reported by the generated build script; a type that
    /// does not compile as the images' problem.
    fn build_error(&self, stderr: &str) -> Option<PilError> {
        if let Some(line) = stderr
            .lines()
            .find_map(|l| l.trim_start().strip_prefix(USER_ERROR_MARKER))
        {
            return Some(PilError::Problem(line.trim().to_owned()));
        }
        // rustc's first error and its location, of the generated build script (which
        // names only the type) or of the image compiled with it.
        let first = stderr.lines().position(|l| l.starts_with("error"))?;
        let detail: Vec<&str> = stderr.lines().skip(first).take(12).collect();
        let compiled = stderr.contains("could not compile `jfb-");
        compiled.then(|| {
            PilError::Problem(format!(
                "--problem-type {} (crate {}) is not a problem type the images can be built for: it must be a type generic over the scalar S whose `{0}<f32>` and `{0}<f64>` implement controller_core::FromRecord (as `Autodiff<Model<S>, …>` does). The compiler said:\n{}",
                self.type_path,
                self.crate_dir.display(),
                detail.join("\n")
            ))
        })
    }
}

/// Must equal `USER_ERROR_MARKER` of `firmware/shape_gen.rs` (checked by a test).
const USER_ERROR_MARKER: &str = "jfb-image error: ";

/// A TOML (and JSON) basic string holding `path`.
fn toml_path(path: &Path) -> Result<String, PilError> {
    let s = path.to_str().ok_or_else(|| {
        PilError::Problem(format!(
            "{}: the images' build needs UTF-8 paths",
            path.display()
        ))
    })?;
    Ok(serde_json::to_string(s).unwrap_or_default())
}

/// Writes `path` unless it already holds `contents` (an unchanged file keeps its
/// modification time, so that Cargo does not rebuild the image).
fn write_if_changed(path: &Path, contents: &str) -> Result<(), PilError> {
    if std::fs::read(path).ok().as_deref() != Some(contents.as_bytes()) {
        std::fs::write(path, contents)?;
    }
    Ok(())
}

/// Generates the wrapper crate of the image in `image_dir` for `user` under
/// `target_dir` (see the module docs); returns its manifest and binary name.
fn user_image(
    which: Build,
    image_dir: &Path,
    user: &UserProblem,
    target_dir: &Path,
) -> Result<(PathBuf, String), PilError> {
    let image_dir = std::fs::canonicalize(image_dir)?;
    let image = image_dir
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    let dir = target_dir.join("user-images").join(&image);
    std::fs::create_dir_all(&dir)?;
    let bin = format!("jfb-{image}-user");
    let manifest = std::fs::read_to_string(image_dir.join("Cargo.toml"))?;
    // Without the crate's default features: those may be host-only (the pendulum's
    // `tools`, its program over host-trainer); the images need only its library.
    let user_dep = format!(
        "{} = {{ path = {}, default-features = false }}",
        user.package,
        toml_path(&user.crate_dir)?
    );
    let mut out = String::from(
        "# Generated by `firmware-sim pil --problem-crate --problem-type` from the image's\n\
         # Cargo.toml (firmware-sim/src/pil.rs, \"User images\"): do not edit.\n",
    );
    let (mut deps, mut build_deps) = (false, false);
    for line in manifest.lines() {
        // `path = "../../controller-core"` → absolute.
        let line = match line.split_once("path = \"") {
            Some((head, rest)) => match rest.split_once('"') {
                Some((rel, tail)) if Path::new(rel).is_relative() => {
                    let abs = std::fs::canonicalize(image_dir.join(rel))?;
                    format!("{head}path = {}{tail}", toml_path(&abs)?)
                }
                _ => line.to_owned(),
            },
            None => line.to_owned(),
        };
        out.push_str(&line);
        out.push('\n');
        match line.trim() {
            "[dependencies]" => {
                deps = true;
                out.push_str(&user_dep);
                out.push('\n');
            }
            "[build-dependencies]" => {
                build_deps = true;
                out.push_str(&user_dep);
                out.push('\n');
            }
            _ => {}
        }
    }
    if !deps || !build_deps {
        return Err(PilError::Build(format!(
            "{}: no [dependencies] or [build-dependencies] table to add the problem's crate to",
            image_dir.join("Cargo.toml").display()
        )));
    }
    out.push_str(&format!(
        "\n[[bin]]\nname = \"{bin}\"\npath = {}\ntest = false\nbench = false\n",
        toml_path(&image_dir.join("src/main.rs"))?
    ));
    write_if_changed(&dir.join("Cargo.toml"), &out)?;
    // The image's locked dependency versions (Cargo adds the user's crate to the copy),
    // copied again when the image's lockfile changes.
    let image_lock = std::fs::read_to_string(image_dir.join("Cargo.lock"))?;
    let copied = dir.join("Cargo.lock.image");
    if std::fs::read_to_string(&copied).ok().as_deref() != Some(image_lock.as_str()) {
        std::fs::write(dir.join("Cargo.lock"), &image_lock)?;
        std::fs::write(&copied, &image_lock)?;
    }
    let shape_gen = std::fs::canonicalize(firmware_dir().join("shape_gen.rs"))?;
    let memory = std::fs::canonicalize(firmware_dir().join("memory.x"))?;
    // The PIL and lean images link with memory.x; the host twin does not. The lean
    // image's cortex-m-rt `device` feature includes a device.x (empty: its own
    // `__INTERRUPTS` names the handlers; firmware-sim/lean/build.rs).
    let link = if which != Build::HostTwin {
        format!(
            "    let out = std::path::PathBuf::from(std::env::var_os(\"OUT_DIR\").expect(\"cargo sets OUT_DIR\"));\n    \
             std::fs::copy({memory:?}, out.join(\"memory.x\")).expect(\"copy memory.x\");\n    \
             std::fs::write(out.join(\"device.x\"), \"\").expect(\"write device.x\");\n    \
             println!(\"cargo:rustc-link-search={{}}\", out.display());\n    \
             println!(\"cargo:rerun-if-changed={}\");\n",
            memory.display()
        )
    } else {
        String::new()
    };
    let ty = &user.type_path;
    let build_rs = format!(
        "//! Generated by `firmware-sim pil --problem-crate --problem-type`: the image's\n\
         //! shapes for the problem type `{ty}` (firmware-sim/firmware/shape_gen.rs).\n\n\
         #[allow(dead_code)] // `generate` is the built-in images' entry point\n\
         #[path = {shape_gen:?}]\nmod shape_gen;\n\n\
         fn main() {{\n{link}    \
         println!(\"cargo:rerun-if-changed=build.rs\");\n    \
         println!(\"cargo:rerun-if-changed={}\");\n    \
         shape_gen::generate_for::<{ty}<f64>>({ty:?});\n}}\n",
        shape_gen.display()
    );
    write_if_changed(&dir.join("build.rs"), &build_rs)?;
    Ok((dir.join("Cargo.toml"), bin))
}

/// The header of the blob at `path`, decoded and checked whole (CRC, header, payload)
/// without reading its problem record into a type: for a blob of a user's problem,
/// whose type only the images know.
pub fn read_header(path: &Path) -> Result<controller_core::BlobHeader, crate::Error> {
    let bytes = host_support::guard::read_limited(
        path,
        host_support::guard::MAX_BLOB_FILE_BYTES,
        "blob the format allows",
    )
    .map_err(|source| crate::Error::BlobRead {
        path: path.to_path_buf(),
        source,
    })?;
    let bytes = controller_core::blob::AlignedBytes::from(bytes);
    controller_core::blob::Blob::decode(bytes.as_bytes())
        .map(|b| b.into_header())
        .map_err(|source| crate::Error::Blob {
            path: path.to_path_buf(),
            context: "not a usable controller blob: ",
            source,
        })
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
    fn the_user_error_marker_is_the_one_the_build_scripts_print() {
        let shape_gen = include_str!("../firmware/shape_gen.rs");
        let declared = format!("pub const USER_ERROR_MARKER: &str = {USER_ERROR_MARKER:?};");
        assert!(shape_gen.contains(&declared), "{declared}");
        let stderr = format!("  --- stderr\n  {USER_ERROR_MARKER}b.blob: refused\n");
        let user = UserProblem {
            crate_dir: PathBuf::from("/c"),
            package: "c".into(),
            lib: "c".into(),
            type_path: "c::P".into(),
        };
        match user.build_error(&stderr) {
            Some(PilError::Problem(msg)) => assert_eq!(msg, "b.blob: refused"),
            other => panic!("{other:?}"),
        }
        assert!(user.build_error("error: linker failed\n").is_none());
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

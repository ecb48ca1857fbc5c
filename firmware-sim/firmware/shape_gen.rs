//! Generates the compiled controller type and the run's constants from a blob header.
//! Shared by the firmware's and the host twin's build scripts (`#[path]`-included), so
//! both compile exactly the same controller.
//!
//! * `JFB_BLOB`: path of the blob to embed (default: the committed quadrotor fixture).
//! * `JFB_INITIAL_STATE`: comma-separated initial state of the closed-loop run
//!   (default: the mean of the problem's initial distribution).
//! * `JFB_STEPS`: number of control steps (default: the problem's nt).
//! * `JFB_SOLVER`: `gradient` or `newton`, the controller's fixed-point method
//!   (default: gradient).
//!
//! The images' own build scripts call [`generate`], for a blob of a built-in problem.
//! For a problem type of a user's crate, `firmware-sim pil --problem-crate
//! --problem-type` generates a wrapper crate around each image's sources
//! (`firmware-sim/src/pil.rs`, "user images") whose build script calls
//! [`generate_for`] with that type; everything else is the same code.

use std::{env, fs, path::Path, path::PathBuf};

use controller_core::blob::{Blob, ElementType};
use controller_core::models::ProblemModel;
use controller_core::{FromRecord, Problem};

/// What a user image's build script prints before a message that `firmware-sim pil`
/// reports as the user's mistake (a blob its problem type refuses, a bad `--steps`).
pub const USER_ERROR_MARKER: &str = "jfb-image error: ";

/// Writes `OUT_DIR/controller.blob` and `OUT_DIR/shape.rs` for a blob of a built-in
/// problem; `default_blob` is used when `JFB_BLOB` is not set.
pub fn generate(default_blob: &Path) {
    let (blob_path, bytes) = read_blob(Some(default_blob)).unwrap_or_else(|e| panic!("{e}"));
    let blob = Blob::decode(&bytes).unwrap_or_else(|e| {
        panic!(
            "{} is not a valid controller blob: {e}",
            blob_path.display()
        )
    });
    let problem = blob.problem::<ProblemModel<f64>>().unwrap_or_else(|e| {
        panic!(
            "{} is not a blob of a built-in problem: {e}",
            blob_path.display()
        )
    });
    let (model_type, n, m) = match &problem {
        ProblemModel::Quadrotor(_) => ("controller_core::Quadrotor", 12usize, 4usize),
        ProblemModel::Bicycles(b) => ("controller_core::Bicycles", 4 * b.count, 2 * b.count),
    };
    emit(&blob_path, &blob, &problem, model_type, n, m, false).unwrap_or_else(|e| panic!("{e}"));
}

/// Like [`generate`], for the problem type `P` (in f64) that `model_type` names generic
/// over the scalar (`model_type<f32>` is the controller's problem, `model_type<f64>`
/// the plant's). n and m are the blob header's; `P` must accept the blob's record.
/// `JFB_BLOB` must be set. A failure prints [`USER_ERROR_MARKER`] and its message and
/// ends the build script with exit code 1.
pub fn generate_for<P: FromRecord<f64>>(model_type: &str) {
    let result = read_blob(None).and_then(|(blob_path, bytes)| {
        let blob = Blob::decode(&bytes).map_err(|e| {
            format!(
                "{} is not a valid controller blob: {e}",
                blob_path.display()
            )
        })?;
        let problem = blob.problem::<P>().map_err(|e| {
            format!(
                "{}: the problem type {model_type} refuses the blob's record: {e}",
                blob_path.display()
            )
        })?;
        let h = blob.header();
        let (n, m) = (h.state_dim as usize, h.control_dim as usize);
        emit(&blob_path, &blob, &problem, model_type, n, m, true)
    });
    if let Err(e) = result {
        eprintln!("{USER_ERROR_MARKER}{e}");
        std::process::exit(1);
    }
}

/// The blob named by `JFB_BLOB` (or `default_blob`): its path and bytes.
fn read_blob(default_blob: Option<&Path>) -> Result<(PathBuf, Vec<u8>), String> {
    println!("cargo:rerun-if-env-changed=JFB_BLOB");
    println!("cargo:rerun-if-env-changed=JFB_INITIAL_STATE");
    println!("cargo:rerun-if-env-changed=JFB_STEPS");
    println!("cargo:rerun-if-env-changed=JFB_SOLVER");
    let blob_path = match (env::var_os("JFB_BLOB"), default_blob) {
        (Some(p), _) => PathBuf::from(p),
        (None, Some(d)) => d.to_path_buf(),
        (None, None) => return Err("JFB_BLOB is not set".into()),
    };
    println!("cargo:rerun-if-changed={}", blob_path.display());
    let bytes = fs::read(&blob_path).map_err(|e| {
        format!(
            "cannot read the blob {}: {e} (set JFB_BLOB)",
            blob_path.display()
        )
    })?;
    Ok((blob_path, bytes))
}

/// Writes the blob (in the current format version) and `shape.rs` for `problem`, whose
/// compiled type is `model_type<S>`. `check_steps`: refuse a `JFB_STEPS` outside 1..=nt
/// (the host checks it for the built-in problems).
fn emit<P: Problem<f64>>(
    blob_path: &Path,
    blob: &Blob<'_>,
    problem: &P,
    model_type: &str,
    n: usize,
    m: usize,
    check_steps: bool,
) -> Result<(), String> {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let h = blob.header();
    let mut z0 = vec![0.0f64; n];
    problem
        .initial_mean(&mut z0)
        .map_err(|e| format!("the problem's initial mean: {e}"))?;
    if let Ok(s) = env::var("JFB_INITIAL_STATE") {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| x.trim().parse::<f64>())
            .collect::<Result<_, _>>()
            .map_err(|_| "JFB_INITIAL_STATE: comma-separated numbers".to_string())?;
        if v.len() != n {
            return Err(format!(
                "JFB_INITIAL_STATE has {} entries, the problem has n = {n}",
                v.len()
            ));
        }
        z0 = v;
    }
    let steps: usize = match env::var("JFB_STEPS") {
        Ok(s) => s
            .parse()
            .map_err(|_| "JFB_STEPS: a whole number".to_string())?,
        Err(_) => problem.steps(),
    };
    if check_steps && (steps == 0 || steps > problem.steps()) {
        return Err(format!(
            "--steps must be between 1 and the problem's nt = {}",
            problem.steps()
        ));
    }
    let method = match env::var("JFB_SOLVER").as_deref() {
        Err(_) | Ok("gradient") => "Gradient",
        Ok("newton") => "Newton",
        Ok(other) => {
            return Err(format!(
                "JFB_SOLVER must be gradient or newton, not {other:?}"
            ))
        }
    };
    let net = h.network;
    // The weight storage: the controller reads the blob's element type in place.
    let (storage, element) = match h.payload.element {
        ElementType::F32Le => ("&'static [f32]", "f32"),
        ElementType::F16Le => ("&'static [controller_core::value_net::f16]", "f16"),
        ElementType::I8RowScaled => ("controller_core::value_net::RowScaledI8<'static>", "int8"),
    };
    // The image embeds the blob in the current format version (a version-1 blob's
    // header upgraded, the payload bytes unchanged), so that images built without
    // controller-core's `v1` feature read it.
    let current = controller_core::blob::reencode(blob)
        .map_err(|e| format!("{}: cannot re-encode: {e}", blob_path.display()))?;
    fs::write(out.join("controller.blob"), current).expect("write the blob");
    let z0s: Vec<String> = z0.iter().map(|x| format!("{x:?}")).collect();
    // The same state rounded to f32, for the lean image's f32 plant (which would
    // otherwise convert the f64 one with software double routines).
    let z0s_f32: Vec<String> = z0.iter().map(|&x| format!("{:?}", x as f32)).collect();
    let code = format!(
        "/// The compiled problem type.\npub type Model = {model_type}<f32>;\n\
         /// The plant: the same problem in f64.\npub type Plant = {model_type}<f64>;\n\
         /// The controller type for the embedded blob.\n\
         pub type Ctrl = controller_core::Controller<'static, f32, Model, {n}, {m}, {d}, {w}, {nth}, {r}, {storage}>;\n\
         /// The blob's weight element type (`f32`, `f16` or `int8`).\npub const ELEMENT: &str = \"{element}\";\n\
         /// State dimension.\npub const N: usize = {n};\n/// Control dimension.\npub const M: usize = {m};\n\
         /// Control steps of the run.\npub const STEPS: usize = {steps};\n\
         /// Initial state of the run.\npub static INITIAL_STATE: [f64; {n}] = [{z0}];\n\
         /// The initial state rounded to f32 (the lean image's; the PIL image steps an f64 plant).\n#[allow(dead_code)]\npub static INITIAL_STATE_F32: [f32; {n}] = [{z0_f32}];\n\
         /// The fixed-point method of the controller.\n\
         pub const METHOD: controller_core::fixed_point::Method = controller_core::fixed_point::Method::{method};\n",
        d = net.input_dim,
        w = net.width,
        nth = net.depth,
        r = net.rank,
        z0 = z0s.join(", "),
        z0_f32 = z0s_f32.join(", "),
    );
    fs::write(out.join("shape.rs"), code).expect("write shape.rs");
    Ok(())
}

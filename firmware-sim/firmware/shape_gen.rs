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

use std::{env, fs, path::Path, path::PathBuf};

use controller_core::blob::{Blob, ElementType};
use controller_core::models::ProblemModel;
use controller_core::Problem;

/// Writes `OUT_DIR/controller.blob` and `OUT_DIR/shape.rs`; `default_blob` is used when
/// `JFB_BLOB` is not set.
pub fn generate(default_blob: &Path) {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    println!("cargo:rerun-if-env-changed=JFB_BLOB");
    println!("cargo:rerun-if-env-changed=JFB_INITIAL_STATE");
    println!("cargo:rerun-if-env-changed=JFB_STEPS");
    println!("cargo:rerun-if-env-changed=JFB_SOLVER");
    let blob_path = env::var_os("JFB_BLOB")
        .map(PathBuf::from)
        .unwrap_or_else(|| default_blob.to_path_buf());
    println!("cargo:rerun-if-changed={}", blob_path.display());
    let bytes = fs::read(&blob_path).unwrap_or_else(|e| {
        panic!(
            "cannot read the blob {}: {e} (set JFB_BLOB)",
            blob_path.display()
        )
    });
    let blob = Blob::decode(&bytes).unwrap_or_else(|e| {
        panic!(
            "{} is not a valid controller blob: {e}",
            blob_path.display()
        )
    });
    let h = blob.header();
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
    let mut z0 = vec![0.0f64; n];
    problem
        .initial_mean(&mut z0)
        .expect("n matches the problem");
    if let Ok(s) = env::var("JFB_INITIAL_STATE") {
        let v: Vec<f64> = s
            .split(',')
            .map(|x| {
                x.trim()
                    .parse::<f64>()
                    .expect("JFB_INITIAL_STATE: comma-separated numbers")
            })
            .collect();
        assert_eq!(
            v.len(),
            n,
            "JFB_INITIAL_STATE has {} entries, the problem has n = {n}",
            v.len()
        );
        z0 = v;
    }
    let steps: usize = env::var("JFB_STEPS")
        .ok()
        .map(|s| s.parse().expect("JFB_STEPS: a whole number"))
        .unwrap_or(problem.steps());
    let method = match env::var("JFB_SOLVER").as_deref() {
        Err(_) | Ok("gradient") => "Gradient",
        Ok("newton") => "Newton",
        Ok(other) => panic!("JFB_SOLVER must be gradient or newton, not {other:?}"),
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
    let current = controller_core::blob::reencode(&blob)
        .unwrap_or_else(|e| panic!("{}: cannot re-encode: {e}", blob_path.display()));
    fs::write(out.join("controller.blob"), current).expect("write the blob");
    let z0s: Vec<String> = z0.iter().map(|x| format!("{x:?}")).collect();
    let code = format!(
        "/// The compiled problem type.\npub type Model = {model_type}<f32>;\n\
         /// The plant: the same problem in f64.\npub type Plant = {model_type}<f64>;\n\
         /// The controller type for the embedded blob.\n\
         pub type Ctrl = controller_core::Controller<'static, f32, Model, {n}, {m}, {d}, {w}, {nth}, {r}, {storage}>;\n\
         /// The blob's weight element type (`f32`, `f16` or `int8`).\npub const ELEMENT: &str = \"{element}\";\n\
         /// State dimension.\npub const N: usize = {n};\n/// Control dimension.\npub const M: usize = {m};\n\
         /// Control steps of the run.\npub const STEPS: usize = {steps};\n\
         /// Initial state of the run.\npub static INITIAL_STATE: [f64; {n}] = [{z0}];\n\
         /// The fixed-point method of the controller.\n\
         pub const METHOD: controller_core::fixed_point::Method = controller_core::fixed_point::Method::{method};\n",
        d = net.input_dim,
        w = net.width,
        nth = net.depth,
        r = net.rank,
        z0 = z0s.join(", "),
    );
    fs::write(out.join("shape.rs"), code).expect("write shape.rs");
}

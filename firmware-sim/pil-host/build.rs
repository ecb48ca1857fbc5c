//! The same generated shapes as the firmware (`../firmware/shape_gen.rs`).

use std::{env, path::PathBuf};

#[path = "../firmware/shape_gen.rs"]
#[allow(dead_code)] // `generate_for` is the user images' entry point (firmware-sim/src/pil.rs)
mod shape_gen;

fn main() {
    let manifest =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../firmware/shape_gen.rs");
    shape_gen::generate(&manifest.join("../../tests/fixtures/quadrotor_w8.blob"));
}

//! The same generated controller type as the PIL image (`../firmware/shape_gen.rs`)
//! and the same `memory.x`.

use std::{env, fs, path::PathBuf};

#[path = "../firmware/shape_gen.rs"]
#[allow(dead_code)] // `generate_for` is the user images' entry point (firmware-sim/src/pil.rs)
mod shape_gen;

fn main() {
    let out = PathBuf::from(env::var_os("OUT_DIR").expect("cargo sets OUT_DIR"));
    let manifest =
        PathBuf::from(env::var_os("CARGO_MANIFEST_DIR").expect("cargo sets CARGO_MANIFEST_DIR"));
    fs::copy("../firmware/memory.x", out.join("memory.x")).expect("copy memory.x");
    // cortex-m-rt's `device` feature includes a device.x of interrupt handler names;
    // the image's `__INTERRUPTS` names its handlers itself, so the file is empty.
    fs::write(out.join("device.x"), "").expect("write device.x");
    println!("cargo:rustc-link-search={}", out.display());
    println!("cargo:rerun-if-changed=../firmware/memory.x");
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../firmware/shape_gen.rs");
    shape_gen::generate(&manifest.join("../../tests/fixtures/quadrotor_w8.blob"));
}

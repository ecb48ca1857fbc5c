//! Host twin of the processor-in-the-loop image: the firmware's closed loop
//! (`../firmware/src/closed_loop.rs`, included as is) and the same compiled controller
//! type, built for the host. `firmware-sim pil` compares its output with the image's
//! under QEMU: the Cortex-M4F assembly kernels round like the portable Rust ones, so
//! the two must agree to the last bit. It prints the firmware's protocol (with zero
//! instruction counts and stack figures, which only the target measures).

use std::fmt::Write as _;
use std::io::Write as _;
use std::process::ExitCode;

#[path = "../../firmware/src/closed_loop.rs"]
mod closed_loop;
mod shape {
    include!(concat!(env!("OUT_DIR"), "/shape.rs"));
}
use shape::{Ctrl, ELEMENT, M, METHOD, N, STEPS};

static BLOB: &[u8] = controller_core::include_blob!(concat!(env!("OUT_DIR"), "/controller.blob"));

/// No instruction clock on the host.
struct NoClock;

impl closed_loop::Clock for NoClock {
    fn start(&self) -> u32 {
        0
    }
    fn instructions_since(&self, _start: u32) -> u32 {
        0
    }
}

fn main() -> ExitCode {
    let controller = match Ctrl::from_blob(BLOB) {
        Ok(mut c) => {
            c.set_method(METHOD);
            c
        }
        Err(e) => {
            println!("ERROR the embedded blob does not match the compiled controller: {e}");
            return ExitCode::FAILURE;
        }
    };
    let mut out = String::new();
    let problem = &controller.header().problem;
    let _ = writeln!(out, "JFB-PIL 1\nSELFCHECK ok");
    let _ = writeln!(out, "PROBLEM {} {} {} {}", problem.name, N, M, STEPS);
    let _ = writeln!(out, "ELEMENT {ELEMENT}");
    let _ = writeln!(out, "LOAD 0\nSTACK 0");
    if let Err(msg) = closed_loop::both_passes(&controller, &NoClock, &mut out) {
        println!("ERROR {msg}");
        return ExitCode::FAILURE;
    }
    let _ = writeln!(out, "STACKTOTAL 0\nEND");
    let mut stdout = std::io::stdout().lock();
    if stdout.write_all(out.as_bytes()).is_err() {
        return ExitCode::FAILURE;
    }
    ExitCode::SUCCESS
}

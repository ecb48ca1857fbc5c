//! # firmware-sim
//!
//! Closes the loop between an exported controller and a plant model:
//!
//! * software in the loop ([`sim`]): controller-core's controller in f32, built from the
//!   blob, against the same problem model in f64, under the [`scenario`]s;
//! * processor in the loop: the same controller code as a bare-metal Cortex-M4F image
//!   (`firmware-sim/firmware`) under QEMU.

pub mod app;
pub mod cli;
pub mod commands;
pub mod error;
pub mod figures;
pub mod pil;
pub mod policy;
pub mod report;
pub mod scenario;
pub mod sim;

pub use error::Error;

//! `firmware-sim`: software- and processor-in-the-loop checks of exported controllers.
//! Errors are one `error: …` line on stderr, exit code 2 for bad flags or input files
//! and 1 for runtime failures.

use std::process::ExitCode;

use firmware_sim::Error;
use host_support::alloc_counter::CountingAlloc;
use host_support::guard::GuardError;

/// Counted allocations, so that the memory tests can measure `simulate`'s peak heap.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn main() -> ExitCode {
    host_support::process::restore_default_sigpipe();
    let result = firmware_sim::app::main();
    // The counted work, for the command-line fuzz test (only when it asks).
    host_support::work::report();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 when the caller can fix it (flags, blob and state files, work that cannot fit),
/// 1 when the work itself failed.
fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Usage(_)
        | Error::BlobRead { .. }
        | Error::Blob { .. }
        | Error::Scenario(_)
        | Error::States(_) => 2,
        // A --problem-crate / --problem-type that names no usable problem type, or a
        // blob that the named type refuses.
        Error::Pil(firmware_sim::pil::PilError::Problem(_)) => 2,
        Error::Guard(GuardError::Write(_)) => 1,
        Error::Guard(_) => 2,
        _ => 1,
    }
}

//! The `host-trainer` binary: installs the counting allocator (for the peak-heap metric)
//! and runs the command line. Errors are printed as one `error: …` message on stderr, with
//! exit code 2 for bad flags or input files and 1 for runtime failures.

use std::process::ExitCode;

use host_support::alloc_counter::CountingAlloc;
use host_trainer::Error;

/// Every allocation of the process is counted, so `peak_heap_bytes` is exact.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn main() -> ExitCode {
    host_support::process::restore_default_sigpipe();
    match host_trainer::app::main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(exit_code(&e))
        }
    }
}

/// 2 when the caller can fix it (flags, input files), 1 when the work itself failed.
fn exit_code(e: &Error) -> u8 {
    match e {
        Error::Usage(_) | Error::Input { .. } => 2,
        _ => 1,
    }
}

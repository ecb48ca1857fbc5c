//! The `host-trainer` binary: installs the counting allocator (for the peak-heap metric)
//! and runs the command line. Errors are printed as one `error: …` message on stderr, with
//! exit code 2 for bad flags or input files and 1 for runtime failures.

use std::process::ExitCode;

use host_support::alloc_counter::CountingAlloc;

/// Every allocation of the process is counted, so `peak_heap_bytes` is exact.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn main() -> ExitCode {
    host_support::process::restore_default_sigpipe();
    let result = host_trainer::app::main();
    // The counted work, for the command-line fuzz test (only when it asks).
    host_support::work::report();
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(e.exit_code())
        }
    }
}

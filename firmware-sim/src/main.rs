//! `firmware-sim`: software- and processor-in-the-loop checks of exported controllers.
//! Errors are one `error: …` line on stderr, exit code 2 for bad flags or input files
//! and 1 for runtime failures.

use std::process::ExitCode;

use host_trainer::alloc_counter::CountingAlloc;

/// Counted allocations, so that the training run of `quickstart` reports its peak heap.
#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn main() -> ExitCode {
    host_trainer::process::restore_default_sigpipe();
    match firmware_sim::cli::main() {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::from(u8::try_from(e.exit_code()).unwrap_or(1))
        }
    }
}

//! Process-level behaviour shared by the command-line binaries.

/// Restores the default action of `SIGPIPE` (terminate quietly), as command-line tools
/// do. Rust ignores the signal, so a write to a closed pipe (`host-trainer … | head`)
/// becomes an error, and `println!` turns that error into a panic trace. Call this
/// first in `main`. It does nothing on platforms without the signal.
pub fn restore_default_sigpipe() {
    #[cfg(unix)]
    // SAFETY: `signal` with `SIG_DFL` installs no handler code. It only changes this
    // process's disposition of SIGPIPE, and it runs at the start of `main`, before any
    // other thread exists.
    unsafe {
        libc::signal(libc::SIGPIPE, libc::SIG_DFL);
    }
}

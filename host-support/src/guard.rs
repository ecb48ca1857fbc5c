//! Guards against lost or mixed runs and against work that cannot fit: the advisory
//! lock of a run directory, the check that an output is not one of the inputs, memory
//! estimates against the machine's memory, and the quoting of offending input in
//! messages.

use std::fs::{File, OpenOptions};
use std::io::Write;
use std::os::fd::AsRawFd;
use std::path::{Path, PathBuf};

use crate::atomic::WriteError;

/// Why a guard refused the work. The variants say whose fault it is: [`GuardError::Lock`]
/// is an unusable run directory (an input problem); the others are requests that cannot
/// be carried out as given (usage problems), except [`GuardError::Write`].
#[derive(Debug, thiserror::Error)]
pub enum GuardError {
    /// Another process holds the run directory's lock.
    #[error("--out {} is in use: {holder} is training into it (it holds {}); wait for that run to end, or choose another --out directory", dir.display(), lock.display())]
    InUse {
        /// The run directory.
        dir: PathBuf,
        /// The lock file.
        lock: PathBuf,
        /// Who holds it ("process 1234", or "another process").
        holder: String,
    },
    /// The lock file cannot be opened or locked.
    #[error("{}: {what}: {source}", path.display())]
    Lock {
        /// The lock file.
        path: PathBuf,
        /// What failed ("cannot open the run's lock file", …).
        what: &'static str,
        /// The operating system's error.
        source: std::io::Error,
    },
    /// An output path is one of the inputs.
    #[error("--{out_flag} {} is the same file as --{flag} {}; writing it would destroy the input. Choose another --{out_flag} path", out.display(), input.display())]
    OutputIsInput {
        /// The output's flag name, without dashes (`out`).
        out_flag: String,
        /// The output path (a file the command writes, inside --out for a directory).
        out: PathBuf,
        /// The input's flag name, without dashes.
        flag: String,
        /// The input path.
        input: PathBuf,
    },
    /// An output that the command could not write, found before its work (issue 25's
    /// second pass: `eval`, `grad`, `sample`, `export`, `train` and `simulate` did all
    /// their work first, then failed on a directory, a read-only place or a device).
    #[error("--{flag} {}: {reason}", path.display())]
    Unwritable {
        /// The flag, without dashes (`out`).
        flag: String,
        /// The path that cannot be written (the flag's, or a file inside it).
        path: PathBuf,
        /// Why, and what to do.
        reason: String,
    },
    /// The work's size overflows the address space.
    #[error("{what} would need more memory than can be addressed; {hint}")]
    Unaddressable {
        /// The data that would not fit.
        what: String,
        /// What to change.
        hint: String,
    },
    /// The work's memory estimate exceeds the available memory.
    #[error("{what} would need about {:.1} GiB, and this process has {:.1} GiB available (the machine's available memory, within the address-space limit `ulimit -v`); {hint}", gib(*.needed), gib(*.available))]
    OutOfMemory {
        /// The data that would not fit.
        what: String,
        /// Bytes needed.
        needed: u64,
        /// Bytes available.
        available: u64,
        /// What to change.
        hint: String,
    },
    /// The work's disk estimate exceeds the free space of its output directory.
    #[error("{what} would write about {:.1} GiB into {}, and its file system has {:.1} GiB free; {hint}", gib(*.needed), dir.display(), gib(*.available))]
    OutOfDisk {
        /// The data that would not fit.
        what: String,
        /// The output directory.
        dir: PathBuf,
        /// Bytes needed.
        needed: u64,
        /// Bytes free (for an unprivileged user).
        available: u64,
        /// What to change.
        hint: String,
    },
    /// The run directory cannot be created.
    #[error(transparent)]
    Write(#[from] WriteError),
}

fn gib(bytes: u64) -> f64 {
    bytes as f64 / (1u64 << 30) as f64
}

/// The lock file `train` holds in its `--out` directory for the whole run.
pub const LOCK_FILE: &str = "train.lock";

/// An exclusive advisory lock (`flock`) on `DIR/train.lock`, released when dropped
/// (and by the kernel when the process dies, so a killed run leaves no stale lock).
#[derive(Debug)]
pub struct RunLock {
    _file: File,
    path: PathBuf,
}

impl RunLock {
    /// The lock file's path.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

/// Takes the lock of the run directory `dir` (created if missing), or refuses with a
/// message naming the process that holds it.
///
/// The lock file is opened with `O_NOFOLLOW` and must be a regular file: a
/// `train.lock` that is a symbolic link is refused instead of followed (issue 25 item 6:
/// `train` wrote its process id into the file the link pointed to).
pub fn lock_run_dir(dir: &Path) -> Result<RunLock, GuardError> {
    use std::os::unix::fs::OpenOptionsExt;
    crate::atomic::ensure_dir(dir)?;
    let path = dir.join(LOCK_FILE);
    let mut file = OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(false)
        .custom_flags(libc::O_NOFOLLOW | libc::O_CLOEXEC | libc::O_NONBLOCK)
        .open(&path)
        .map_err(|source| GuardError::Lock {
            path: path.clone(),
            what: if source.raw_os_error() == Some(libc::ELOOP) {
                "the run's lock file is a symbolic link, which is never followed; remove it (the lock file is recreated)"
            } else {
                "cannot open the run's lock file"
            },
            source,
        })?;
    if !file.metadata().is_ok_and(|m| m.is_file()) {
        return Err(GuardError::Lock {
            path,
            what:
                "the run's lock file is not a regular file; remove it (the lock file is recreated)",
            source: std::io::Error::from(std::io::ErrorKind::InvalidInput),
        });
    }
    // flock(LOCK_EX | LOCK_NB) (written when the MSRV was 1.88, before std's File::try_lock).
    // SAFETY: flock on the open file's valid descriptor.
    let rc = unsafe { libc::flock(file.as_raw_fd(), libc::LOCK_EX | libc::LOCK_NB) };
    if rc != 0 {
        let e = std::io::Error::last_os_error();
        if e.raw_os_error() == Some(libc::EWOULDBLOCK) {
            let holder = std::fs::read_to_string(&path).unwrap_or_default();
            let holder = holder.trim();
            let holder = if holder.is_empty() {
                "another process".to_owned()
            } else {
                format!("process {}", quote(holder))
            };
            return Err(GuardError::InUse {
                dir: dir.to_path_buf(),
                lock: path,
                holder,
            });
        }
        return Err(GuardError::Lock {
            path,
            what: "cannot lock the run directory",
            source: e,
        });
    }
    // Record the holder for the message above (best effort: the lock is what counts).
    let _ = file.set_len(0);
    let _ = writeln!(file, "{}", std::process::id());
    Ok(RunLock { _file: file, path })
}

/// Checks, before the work, that the file output `path` of `--flag` can be written
/// atomically: not a directory, device or FIFO, and a temporary can be made beside it
/// ([`crate::atomic::probe_writable`]); or, where its directory does not exist yet (the
/// commands create it), that the directory can be created. The target is not touched.
pub fn check_output_file(flag: &str, path: &Path) -> Result<(), GuardError> {
    match path.parent().filter(|p| !p.as_os_str().is_empty()) {
        Some(parent) if !parent.exists() && fs_entry(parent).is_none() => {
            check_creatable(flag, parent)
        }
        Some(parent) if !parent.is_dir() => Err(not_a_directory(flag, parent)),
        _ => crate::atomic::probe_writable(path).map_err(|e| unwritable(flag, path, e)),
    }
}

/// Checks, before the work, that the directory output `dir` of `--flag` and the files
/// `files` (paths relative to it, such as `figures/loss.png`) can be written: `dir` is a
/// directory or can be created, and every listed file passes [`check_output_file`].
pub fn check_output_dir(flag: &str, dir: &Path, files: &[&str]) -> Result<(), GuardError> {
    if dir.exists() {
        if !dir.is_dir() {
            return Err(GuardError::Unwritable {
                flag: flag.to_owned(),
                path: dir.to_path_buf(),
                reason: "is a file, not a directory; give a directory for the outputs".to_owned(),
            });
        }
    } else {
        check_creatable(flag, dir)?;
    }
    for file in files {
        check_output_file(flag, &dir.join(file))?;
    }
    Ok(())
}

/// Something at `path` (a dangling link included), without following it.
fn fs_entry(path: &Path) -> Option<std::fs::Metadata> {
    std::fs::symlink_metadata(path).ok()
}

fn not_a_directory(flag: &str, path: &Path) -> GuardError {
    GuardError::Unwritable {
        flag: flag.to_owned(),
        path: path.to_path_buf(),
        reason: "is a file, not a directory; move it away, or choose another output path"
            .to_owned(),
    }
}

/// The directory `dir` does not exist: its nearest existing ancestor must be a
/// directory in which it can be created.
fn check_creatable(flag: &str, dir: &Path) -> Result<(), GuardError> {
    let mut ancestor = dir.parent();
    while let Some(a) = ancestor.filter(|a| !a.as_os_str().is_empty() && fs_entry(a).is_none()) {
        ancestor = a.parent();
    }
    let base = ancestor
        .filter(|a| !a.as_os_str().is_empty())
        .unwrap_or(Path::new("."));
    if !base.is_dir() {
        return Err(not_a_directory(flag, base));
    }
    crate::atomic::probe_dir_writable(base).map_err(|e| unwritable(flag, dir, e))
}

fn unwritable(flag: &str, path: &Path, e: WriteError) -> GuardError {
    let reason = match e {
        WriteError::NotAFile { what, .. } => {
            format!("is {what}, not a regular file; give the path of a file to write")
        }
        WriteError::Io { source, .. } => format!(
            "cannot be written ({source}); check that its directory exists and is writable, or choose another path"
        ),
        WriteError::Serialize { msg, .. } => format!("cannot be written ({msg})"),
    };
    GuardError::Unwritable {
        flag: flag.to_owned(),
        path: path.to_path_buf(),
        reason,
    }
}

/// Refuses an output path that is one of the inputs: [`refuse_outputs_over_inputs`]
/// with the one output `--out`.
pub fn refuse_output_over_input(out: &Path, inputs: &[(&str, &Path)]) -> Result<(), GuardError> {
    refuse_outputs_over_inputs(&[("out", out)], inputs)
}

/// The identity of an existing file: its device and inode (through symbolic links),
/// `None` when it does not exist.
fn file_identity(path: &Path) -> Option<(u64, u64)> {
    use std::os::unix::fs::MetadataExt;
    std::fs::metadata(path).ok().map(|m| (m.dev(), m.ino()))
}

/// The one check of a command's outputs against its inputs: refuses when any output
/// path (`(flag, path)`: every file the command writes, a directory output's files
/// included) is the same file as any input path, so that writing it would replace the
/// input with the output. Paths are compared by the file they reach (device and inode,
/// through symbolic links, `..` and hard links), so `./w.json`, `runs/../w.json` and a
/// link to it are caught.
///
/// The writes themselves never follow a symbolic link: [`crate::atomic`] creates a new
/// temporary file (`create_new`, which refuses any existing name, a link included) and
/// renames it over the target, which replaces a link instead of writing through it.
pub fn refuse_outputs_over_inputs(
    outputs: &[(&str, &Path)],
    inputs: &[(&str, &Path)],
) -> Result<(), GuardError> {
    for (out_flag, out) in outputs {
        let Some(out_id) = file_identity(out) else {
            // The output does not exist yet, so it cannot be an existing input.
            continue;
        };
        for (flag, input) in inputs {
            if file_identity(input) == Some(out_id) {
                return Err(GuardError::OutputIsInput {
                    out_flag: (*out_flag).to_owned(),
                    out: out.to_path_buf(),
                    flag: (*flag).to_owned(),
                    input: input.to_path_buf(),
                });
            }
        }
    }
    Ok(())
}

/// Bytes of memory this process can still use now: the machine's `MemAvailable`
/// (/proc/meminfo) and, under an address-space limit (`RLIMIT_AS`, `ulimit -v`), the
/// room left below it, whichever is smaller; `None` where neither is known. (Issue 25
/// item 4: a 6.4 GB tape estimate was compared with MemAvailable only, and `train`
/// aborted under a 6 GiB `ulimit -v`.)
pub fn available_memory() -> Option<u64> {
    match (machine_available_memory(), address_space_room()) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

/// `MemAvailable` of /proc/meminfo, in bytes.
fn machine_available_memory() -> Option<u64> {
    let text = std::fs::read_to_string("/proc/meminfo").ok()?;
    let line = text.lines().find(|l| l.starts_with("MemAvailable:"))?;
    let kib: u64 = line.split_whitespace().nth(1)?.parse().ok()?;
    kib.checked_mul(1024)
}

/// The address space left below the soft `RLIMIT_AS` (its limit minus the process's
/// `VmSize`), `None` when there is no limit.
fn address_space_room() -> Option<u64> {
    let mut lim = libc::rlimit {
        rlim_cur: 0,
        rlim_max: 0,
    };
    // SAFETY: getrlimit writes the limit into the struct it is given.
    if unsafe { libc::getrlimit(libc::RLIMIT_AS, &mut lim) } != 0
        || lim.rlim_cur == libc::RLIM_INFINITY
    {
        return None;
    }
    let limit: u64 = lim.rlim_cur;
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    let used_kib: u64 = status
        .lines()
        .find(|l| l.starts_with("VmSize:"))
        .and_then(|l| l.split_whitespace().nth(1)?.parse().ok())
        .unwrap_or(0);
    Some(limit.saturating_sub(used_kib.saturating_mul(1024)))
}

/// Refuses work whose memory estimate (`None`: the size overflows) exceeds the
/// available memory, with the estimate in the message; `what` names the data and
/// `hint` the flag to change.
pub fn check_memory(what: &str, estimate: Option<u64>, hint: &str) -> Result<(), GuardError> {
    match (estimate, available_memory()) {
        (None, _) => Err(GuardError::Unaddressable {
            what: what.to_owned(),
            hint: hint.to_owned(),
        }),
        (Some(needed), Some(available)) if needed > available => Err(GuardError::OutOfMemory {
            what: what.to_owned(),
            needed,
            available,
            hint: hint.to_owned(),
        }),
        _ => Ok(()),
    }
}

/// Bytes an unprivileged user can still write on the file system of `dir` or, when it
/// does not exist yet, of its nearest existing ancestor (`statvfs`: `f_bavail` ·
/// `f_frsize`); `None` when unknown.
pub fn available_disk(dir: &Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let absolute = std::path::absolute(dir).ok()?;
    let existing = absolute.ancestors().find(|a| a.exists())?;
    let c = std::ffi::CString::new(existing.as_os_str().as_bytes()).ok()?;
    // SAFETY: an all-zero statvfs is a valid value of this plain C struct.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    // SAFETY: `c` is a NUL-terminated path and `st` a struct statvfs fills in.
    if unsafe { libc::statvfs(c.as_ptr(), &mut st) } != 0 {
        return None;
    }
    // The field types differ between platforms (u64 on 64-bit Linux).
    #[allow(clippy::useless_conversion)]
    let (free_blocks, block_size) = (u64::from(st.f_bavail), u64::from(st.f_frsize));
    free_blocks.checked_mul(block_size)
}

/// Refuses work whose disk estimate (`None`: the size overflows) exceeds the free space
/// of `dir`'s file system ([`available_disk`]), with both in the message (issue 25 item
/// 16: 200,000 states wrote an 18.9 GB trajectories.csv).
pub fn check_disk(
    dir: &Path,
    what: &str,
    estimate: Option<u64>,
    hint: &str,
) -> Result<(), GuardError> {
    match (estimate, available_disk(dir)) {
        (None, _) => Err(GuardError::Unaddressable {
            what: what.to_owned(),
            hint: hint.to_owned(),
        }),
        (Some(needed), Some(available)) if needed > available => Err(GuardError::OutOfDisk {
            what: what.to_owned(),
            dir: dir.to_path_buf(),
            needed,
            available,
            hint: hint.to_owned(),
        }),
        _ => Ok(()),
    }
}

/// `∏ factors · 8` bytes (f64 values), `None` on overflow.
pub fn f64_bytes(factors: &[usize]) -> Option<u64> {
    factors
        .iter()
        .try_fold(8u64, |acc, &f| acc.checked_mul(u64::try_from(f).ok()?))
}

/// The largest file a blob can be: 2²⁴ f32 parameters (`limits::PARAMS`, 64 MiB) and
/// 1 MiB for the header and everything else. A larger file is refused before it is
/// read (issue 25 item 15: `inspect` of an 8 GiB file ran for 29 s at 8 GB RSS only
/// to report a bad magic number).
pub const MAX_BLOB_FILE_BYTES: u64 = (controller_core::limits::PARAMS.max as u64) * 4 + (1 << 20);

/// Reads at most `max` bytes of `path`: a file whose length exceeds `max` is refused
/// before any byte is read (`what` names the format in the message), and a file that
/// grows or has no length (a device, a FIFO) is read no further than `max + 1` bytes.
pub fn read_limited(path: &Path, max: u64, what: &str) -> std::io::Result<Vec<u8>> {
    use std::io::Read;
    let too_large = |len: u64| {
        std::io::Error::new(
            std::io::ErrorKind::InvalidData,
            format!(
                "the file is {len} bytes, more than the largest {what} ({max} bytes); it is not one. Pass the right file"
            ),
        )
    };
    let file = File::open(path)?;
    let len = file.metadata()?.len();
    if len > max {
        return Err(too_large(len));
    }
    let mut bytes = Vec::with_capacity(usize::try_from(len).unwrap_or(0));
    file.take(max + 1).read_to_end(&mut bytes)?;
    if bytes.len() as u64 > max {
        return Err(too_large(bytes.len() as u64));
    }
    Ok(bytes)
}

/// The most characters of a command-line value a parse error echoes.
pub const ECHO_MAX: usize = 80;

/// `message` with every command-line argument longer than [`ECHO_MAX`] characters that
/// it echoes cut to its first [`ECHO_MAX`] characters and "… (N more bytes)" (issue 25,
/// minor: a 100 kB `--problem` value gave 100 kB of stderr).
pub fn shorten_echoed_args(message: &str, args: &[String]) -> String {
    let mut out = message.to_owned();
    for arg in args {
        let Some((cut, _)) = arg.char_indices().nth(ECHO_MAX) else {
            continue;
        };
        if out.contains(arg.as_str()) {
            let short = format!("{}… ({} more bytes)", &arg[..cut], arg.len() - cut);
            out = out.replace(arg.as_str(), &short);
        }
    }
    out
}

/// The most characters of offending input a message quotes.
pub const QUOTE_MAX: usize = 100;

/// Offending input for a message: at most [`QUOTE_MAX`] characters (then "… (N more
/// bytes)"), control characters escaped (`\u{1b}` for ESC), in backticks.
pub fn quote(text: &str) -> String {
    let mut out = String::from("`");
    let mut end = 0usize;
    for (i, c) in text.char_indices().take(QUOTE_MAX) {
        if c.is_control() || c == '`' || c == '\\' {
            out.extend(c.escape_default());
        } else {
            out.push(c);
        }
        end = i + c.len_utf8();
    }
    out.push('`');
    if end < text.len() {
        out.push_str(&format!("… ({} more bytes)", text.len() - end));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn unwritable_outputs_are_found_before_the_work_and_left_alone() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let d = dir.path();
        let file = d.join("f");
        std::fs::write(&file, "keep").unwrap();
        let fifo = d.join("fifo");
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let reason = |r: Result<(), GuardError>| match r {
            Err(GuardError::Unwritable { reason, .. }) => reason,
            other => panic!("not refused: {other:?}"),
        };
        // Files: a new one, an existing one, one in a directory still to be made.
        check_output_file("out", &d.join("new.csv")).unwrap();
        check_output_file("out", &file).unwrap();
        check_output_file("out", &d.join("a/b/new.csv")).unwrap();
        assert!(reason(check_output_file("out", d)).contains("is a directory"));
        assert!(reason(check_output_file("out", &fifo)).contains("device, FIFO or socket"));
        assert!(reason(check_output_file("out", Path::new("/dev/null"))).contains("device"));
        assert!(reason(check_output_file("out", &file.join("x.csv"))).contains("is a file"));
        assert!(reason(check_output_file("out", &file.join("a/x.csv"))).contains("is a file"));
        let long = d.join("n".repeat(300));
        assert!(reason(check_output_file("out", &long)).contains("cannot be written"));
        // Directories: new, existing, a file in the way, a directory where a file goes.
        check_output_dir("out", &d.join("run"), &["figures/loss.png"]).unwrap();
        check_output_dir("out", d, &["f", "figures/loss.png"]).unwrap();
        assert!(reason(check_output_dir("out", &file, &[])).contains("is a file"));
        assert!(reason(check_output_dir("out", &file.join("run"), &[])).contains("is a file"));
        std::fs::create_dir(d.join("blob")).unwrap();
        assert!(reason(check_output_dir("out", d, &["blob"])).contains("is a directory"));
        // Nothing was touched, and no probe is left behind.
        assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
        assert_eq!(std::fs::read_to_string(&file).unwrap(), "keep");
        let mut names: Vec<String> = std::fs::read_dir(d)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        assert_eq!(names, ["blob", "f", "fifo"]);
    }

    #[test]
    fn quote_truncates_and_escapes() {
        let long = "x".repeat(10_000);
        let q = quote(&long);
        assert!(q.len() < 140, "{q}");
        assert!(q.contains("9900 more bytes"), "{q}");
        let q = quote("a\u{1b}[31mred\n");
        assert!(!q.contains('\u{1b}') && !q.contains('\n'), "{q}");
        assert!(q.contains("\\u{1b}"), "{q}");
    }

    #[test]
    fn sizes_overflow_to_none() {
        assert_eq!(f64_bytes(&[2, 3]), Some(48));
        assert_eq!(f64_bytes(&[usize::MAX, 4]), None);
        assert!(check_memory("x", f64_bytes(&[1 << 40, 1 << 20]), "h").is_err());
        assert!(check_memory("x", Some(8), "h").is_ok());
    }

    /// Issue 25 item 5: one guard for every output against every input, by the file
    /// reached (a symbolic link and a hard link to an input are caught too).
    #[test]
    fn item_5_every_output_is_checked_against_every_input() {
        let dir = tempfile::tempdir().unwrap();
        let input = dir.path().join("weights.json");
        std::fs::write(&input, "{}").unwrap();
        let other = dir.path().join("other.csv");
        std::fs::write(&other, "z0\n1\n").unwrap();
        let link = dir.path().join("link.blob");
        std::os::unix::fs::symlink(&input, &link).unwrap();
        let hard = dir.path().join("hard.blob");
        std::fs::hard_link(&input, &hard).unwrap();
        let fresh = dir.path().join("fresh.blob");
        let inputs = [("states", other.as_path()), ("weights", input.as_path())];
        for out in [&input, &link, &hard] {
            let e = refuse_outputs_over_inputs(&[("out", &fresh), ("out", out)], &inputs)
                .unwrap_err()
                .to_string();
            assert!(e.contains("--weights") && e.contains("same file"), "{e}");
        }
        refuse_outputs_over_inputs(&[("out", &fresh)], &inputs).unwrap();
        assert_eq!(std::fs::read(&input).unwrap(), b"{}");
    }

    /// Issue 25 item 6: the lock followed a symbolic link and wrote its process id into
    /// the file it pointed to. It is refused now, and the file is unchanged.
    #[test]
    fn item_6_the_lock_never_follows_a_symbolic_link() {
        let dir = tempfile::tempdir().unwrap();
        let victim = dir.path().join("victim.txt");
        std::fs::write(&victim, "precious").unwrap();
        let run = dir.path().join("run");
        std::fs::create_dir(&run).unwrap();
        std::os::unix::fs::symlink(&victim, run.join(LOCK_FILE)).unwrap();
        let e = lock_run_dir(&run).unwrap_err().to_string();
        assert!(e.contains("symbolic link"), "{e}");
        assert_eq!(std::fs::read(&victim).unwrap(), b"precious");
    }

    /// Issue 25 item 15: a file longer than the format allows is refused by its
    /// length, before it is read; a device without a length is read no further.
    #[test]
    fn item_15_files_are_refused_by_their_length_before_reading() {
        let dir = tempfile::tempdir().unwrap();
        let big = dir.path().join("big.blob");
        let f = File::create(&big).unwrap();
        f.set_len(MAX_BLOB_FILE_BYTES + 1).unwrap(); // sparse: no bytes written
        let e = read_limited(&big, MAX_BLOB_FILE_BYTES, "blob").unwrap_err();
        assert!(e.to_string().contains("more than the largest blob"), "{e}");
        let e = read_limited(Path::new("/dev/zero"), 1000, "blob").unwrap_err();
        assert!(e.to_string().contains("1001 bytes"), "{e}");
        let small = dir.path().join("small");
        std::fs::write(&small, b"abc").unwrap();
        assert_eq!(read_limited(&small, 3, "blob").unwrap(), b"abc");
        const { assert!(MAX_BLOB_FILE_BYTES > 64 << 20 && MAX_BLOB_FILE_BYTES < 66 << 20) };
    }

    #[test]
    fn a_second_lock_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let first = lock_run_dir(dir.path()).unwrap();
        let e = lock_run_dir(dir.path()).unwrap_err().to_string();
        assert!(e.contains("in use") && e.contains("process"), "{e}");
        drop(first);
        lock_run_dir(dir.path()).unwrap();
    }
}

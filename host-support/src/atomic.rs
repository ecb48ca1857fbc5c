//! Atomic file output: a file is either its old content or its complete new content.
//!
//! Every output of the trainer (metrics, summary, checkpoint, weights, figures, states)
//! goes through [`write_atomic`], so that a run interrupted at any instant (Ctrl-C, a
//! killed CI job, a full disk) never leaves a truncated file behind. In particular a
//! checkpoint that `--resume` reads is always a complete one.
//!
//! The recipe is the classic one: write a temporary file *in the same directory* (a rename
//! is atomic only within one file system), `fsync` it, rename it over the target, then
//! `fsync` the directory so that the rename itself survives a power cut. On any error the
//! temporary file is removed and the target is left as it was.

use std::fs::{self, File, OpenOptions};
use std::io::{self, Write};
use std::path::{Path, PathBuf};
use std::ptr::null_mut;
use std::sync::atomic::{AtomicPtr, AtomicU64, Ordering};

use serde::Serialize;

/// Why an output file could not be written. The target file is unchanged in every case.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// A file-system operation failed.
    #[error("could not write {}: {source}; check that the directory exists, is writable and that the disk is not full", path.display())]
    Io {
        /// The target file (not the temporary).
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The target exists and is not a regular file (a directory, a device, a FIFO, a
    /// socket, or a link to one): replacing it by a rename would destroy it (as root,
    /// `--out /dev/null` replaced the system's /dev/null with a file).
    #[error("{} is {what}, not a regular file; an output replaces its file, so give the path of a file to write", path.display())]
    NotAFile {
        /// The target.
        path: PathBuf,
        /// What it is ("a directory", "a device, FIFO or socket", …).
        what: &'static str,
    },
    /// The value could not be serialized (for example a path that is not valid UTF-8).
    #[error("could not serialize the content of {}: {msg}", path.display())]
    Serialize {
        /// The target file.
        path: PathBuf,
        /// What the serializer reported.
        msg: String,
    },
}

/// Distinguishes temporaries created by several threads of one process at the same time.
static TEMP_COUNTER: AtomicU64 = AtomicU64::new(0);

/// The temporary file name used for `path`: hidden, in the same directory, unique per
/// process and call, ending in `.tmp` (ignored by the repository's `.gitignore`).
fn temp_path_for(path: &Path) -> PathBuf {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| "output".to_owned());
    let unique = TEMP_COUNTER.fetch_add(1, Ordering::Relaxed);
    let temp_name = format!(".{name}.{}-{unique}.tmp", std::process::id());
    path.with_file_name(temp_name)
}

/// Refuses a target that exists and is not a regular file, nor a link to one (a link to
/// a regular file, or a dangling one, is replaced by the new file, as documented in
/// [`crate::guard::refuse_outputs_over_inputs`]).
pub fn refuse_non_file(path: &Path) -> Result<(), WriteError> {
    let Ok(meta) = fs::symlink_metadata(path) else {
        return Ok(()); // Nothing there yet (or not reachable: the write will say why).
    };
    let kind = if meta.file_type().is_symlink() {
        match fs::metadata(path) {
            Ok(target) if target.is_dir() => Some("a link to a directory"),
            Ok(target) if !target.is_file() => Some("a link to a device, FIFO or socket"),
            _ => None,
        }
    } else if meta.is_dir() {
        Some("a directory")
    } else if !meta.is_file() {
        Some("a device, FIFO or socket")
    } else {
        None
    };
    match kind {
        Some(what) => Err(WriteError::NotAFile {
            path: path.to_path_buf(),
            what,
        }),
        None => Ok(()),
    }
}

/// Checks, before any work, that [`write_atomic`] will be able to write `path`: that it is
/// not a directory or a special file ([`refuse_non_file`]), and that a temporary file can
/// be created beside it (its directory exists, is writable and takes a name this long).
/// The probe is created and removed at once; the target is not touched.
pub fn probe_writable(path: &Path) -> Result<(), WriteError> {
    refuse_non_file(path)?;
    probe_temp(&temp_path_for(path)).map_err(|source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    })
}

/// Checks that a file can be created in the directory `dir` (a probe, removed at once).
pub fn probe_dir_writable(dir: &Path) -> Result<(), WriteError> {
    // The temporary that a file named `probe` in `dir` would be written through.
    probe_temp(&temp_path_for(&dir.join("probe"))).map_err(|source| WriteError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

fn probe_temp(temp: &Path) -> io::Result<()> {
    let file = OpenOptions::new().write(true).create_new(true).open(temp)?;
    drop(file);
    let _ = fs::remove_file(temp);
    Ok(())
}

/// Writes `bytes` to `path` atomically: readers see either the old file or the complete
/// new one, never a prefix.
///
/// The parent directory must exist, and the target, if it exists, must be a regular file
/// ([`refuse_non_file`]). On error the temporary file is removed and the target is
/// untouched.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), WriteError> {
    let io_err = |source| WriteError::Io {
        path: path.to_path_buf(),
        source,
    };
    refuse_non_file(path)?;
    let temp = temp_path_for(path);
    // `create_new` refuses to follow or clobber anything that already has this name.
    let result = OpenOptions::new()
        .write(true)
        .create_new(true)
        .open(&temp)
        .and_then(|mut file| {
            file.write_all(bytes)?;
            file.sync_all()
        });
    if let Err(e) = result {
        // Best effort: the temporary may not even exist if `open` failed.
        let _ = fs::remove_file(&temp);
        return Err(io_err(e));
    }
    if let Err(e) = fs::rename(&temp, path) {
        let _ = fs::remove_file(&temp);
        return Err(io_err(e));
    }
    sync_parent_dir(path);
    Ok(())
}

/// Flushes the directory entry of `path` so that the rename is durable. Only meaningful
/// (and only possible) on Unix; failures are ignored because the data itself is already
/// safely in the renamed file and some file systems refuse to sync directories.
fn sync_parent_dir(path: &Path) {
    #[cfg(unix)]
    {
        let parent = match path.parent() {
            Some(p) if !p.as_os_str().is_empty() => p,
            _ => Path::new("."),
        };
        if let Ok(dir) = File::open(parent) {
            let _ = dir.sync_all();
        }
    }
    #[cfg(not(unix))]
    {
        let _ = path;
    }
}

/// Serializes `value` as pretty-printed JSON (with a final newline) and writes it
/// atomically. Serialization happens completely in memory first, so a value that fails to
/// serialize leaves the target untouched and creates no temporary file.
///
/// Floats are written in their shortest round-trip form; read them back with a
/// `serde_json` built with `float_roundtrip` (the workspace's setting) to get the exact
/// bits. Non-finite floats are written as `null` by `serde_json`: types that may hold them
/// use [`crate::float_serde`].
pub fn write_json_atomic<T: Serialize + ?Sized>(path: &Path, value: &T) -> Result<(), WriteError> {
    let mut bytes = serde_json::to_vec_pretty(value).map_err(|e| WriteError::Serialize {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// Like [`write_json_atomic`] but compact (one line): for large machine-read files such as
/// checkpoints, where pretty-printing only costs space.
pub fn write_json_compact_atomic<T: Serialize + ?Sized>(
    path: &Path,
    value: &T,
) -> Result<(), WriteError> {
    let mut bytes = serde_json::to_vec(value).map_err(|e| WriteError::Serialize {
        path: path.to_path_buf(),
        msg: e.to_string(),
    })?;
    bytes.push(b'\n');
    write_atomic(path, &bytes)
}

/// The temporaries of the [`AtomicWriter`]s alive now, as NUL-terminated paths, for the
/// signal handler of [`remove_temporaries_on_signal`] (which may only read atomics and
/// call `unlink`). A writer beyond the slots is simply not removed on a signal.
static LIVE_TEMPS: [AtomicPtr<libc::c_char>; 16] = [const { AtomicPtr::new(null_mut()) }; 16];

/// Registers `temp` in [`LIVE_TEMPS`]; the slot, if one was free.
fn register_temp(temp: &Path) -> Option<usize> {
    use std::os::unix::ffi::OsStrExt;
    let raw = std::ffi::CString::new(temp.as_os_str().as_bytes())
        .ok()?
        .into_raw();
    for (i, slot) in LIVE_TEMPS.iter().enumerate() {
        if slot
            .compare_exchange(null_mut(), raw, Ordering::SeqCst, Ordering::SeqCst)
            .is_ok()
        {
            return Some(i);
        }
    }
    // SAFETY: `raw` came from `into_raw` above and was published nowhere.
    drop(unsafe { std::ffi::CString::from_raw(raw) });
    None
}

/// Takes a slot of [`register_temp`] back. The path is leaked rather than freed: a
/// signal handler on another thread may be reading it (about 100 bytes per writer).
fn unregister_temp(slot: Option<usize>) {
    if let Some(i) = slot {
        LIVE_TEMPS[i].swap(null_mut(), Ordering::SeqCst);
    }
}

extern "C" fn remove_temporaries(signal: libc::c_int) {
    for slot in &LIVE_TEMPS {
        let path = slot.load(Ordering::SeqCst);
        if !path.is_null() {
            // SAFETY: a registered path is a valid C string that is never freed;
            // unlink is async-signal-safe.
            unsafe { libc::unlink(path) };
        }
    }
    // SAFETY: signal and raise are async-signal-safe; the default action then ends the
    // process with this signal, as it would have without the handler.
    unsafe {
        libc::signal(signal, libc::SIG_DFL);
        libc::raise(signal);
    }
}

/// On SIGINT and SIGTERM, removes the temporaries of the live [`AtomicWriter`]s, then
/// ends the process with the signal as before (issue 25 item 16: a killed `simulate`
/// left a `.trajectories.csv.PID-1.tmp` of gigabytes behind). The targets keep their old
/// content, as after any interruption.
pub fn remove_temporaries_on_signal() {
    let handler = remove_temporaries as extern "C" fn(libc::c_int) as libc::sighandler_t;
    // SAFETY: the handler only performs async-signal-safe operations.
    unsafe {
        libc::signal(libc::SIGINT, handler);
        libc::signal(libc::SIGTERM, handler);
    }
}

/// A file written in pieces and published atomically: the pieces go to a temporary file
/// in the target's directory, and [`commit`](Self::commit) syncs it and renames it over
/// the target (the recipe of [`write_atomic`]), so an output of any size can be streamed
/// without holding it in memory. Dropped without `commit` (an error, a panic), the
/// temporary is removed and the target is left as it was.
#[derive(Debug)]
pub struct AtomicWriter {
    path: PathBuf,
    temp: PathBuf,
    file: Option<io::BufWriter<File>>,
    /// Its slot in [`LIVE_TEMPS`].
    slot: Option<usize>,
}

impl AtomicWriter {
    /// Starts writing `path` (its directory must exist).
    pub fn create(path: &Path) -> Result<Self, WriteError> {
        refuse_non_file(path)?;
        let temp = temp_path_for(path);
        let slot = register_temp(&temp);
        let file = OpenOptions::new()
            .write(true)
            .create_new(true)
            .open(&temp)
            .inspect_err(|_| unregister_temp(slot))
            .map_err(|source| WriteError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        Ok(Self {
            path: path.to_path_buf(),
            temp,
            file: Some(io::BufWriter::with_capacity(1 << 16, file)),
            slot,
        })
    }

    /// The target path.
    pub fn path(&self) -> &Path {
        &self.path
    }

    fn io_err(&self, source: io::Error) -> WriteError {
        WriteError::Io {
            path: self.path.clone(),
            source,
        }
    }

    /// Appends `bytes`.
    pub fn write_all(&mut self, bytes: &[u8]) -> Result<(), WriteError> {
        let result = match self.file.as_mut() {
            Some(f) => f.write_all(bytes),
            None => Err(io::Error::other("the file was already committed")),
        };
        result.map_err(|e| self.io_err(e))
    }

    /// Flushes and syncs the temporary, renames it over the target and syncs the
    /// directory. On error the temporary is removed and the target is unchanged.
    pub fn commit(mut self) -> Result<(), WriteError> {
        let Some(file) = self.file.take() else {
            return Err(self.io_err(io::Error::other("the file was already committed")));
        };
        let synced = file
            .into_inner()
            .map_err(|e| e.into_error())
            .and_then(|f| f.sync_all());
        let renamed = synced.and_then(|()| fs::rename(&self.temp, &self.path));
        if let Err(e) = renamed {
            let _ = fs::remove_file(&self.temp);
            unregister_temp(self.slot.take());
            return Err(self.io_err(e));
        }
        unregister_temp(self.slot.take());
        sync_parent_dir(&self.path);
        Ok(())
    }
}

impl Drop for AtomicWriter {
    fn drop(&mut self) {
        if self.file.take().is_some() {
            // Not committed: the target keeps its old content, the temporary goes.
            let _ = fs::remove_file(&self.temp);
        }
        unregister_temp(self.slot.take());
    }
}

/// Creates `dir` and its parents if needed, with an error that names the directory.
pub fn ensure_dir(dir: &Path) -> Result<(), WriteError> {
    fs::create_dir_all(dir).map_err(|source| WriteError::Io {
        path: dir.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A value whose serialization always fails, to simulate a serializer error halfway.
    struct Unserializable;

    impl Serialize for Unserializable {
        fn serialize<S: serde::Serializer>(&self, _s: S) -> Result<S::Ok, S::Error> {
            Err(serde::ser::Error::custom("deliberate failure"))
        }
    }

    fn dir_entries(dir: &Path) -> Vec<String> {
        let mut names: Vec<String> = fs::read_dir(dir)
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        names.sort();
        names
    }

    #[test]
    fn writes_and_replaces_content_without_leftovers() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("out.txt");
        write_atomic(&target, b"first").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"first");
        write_atomic(&target, b"second, longer").unwrap();
        assert_eq!(fs::read(&target).unwrap(), b"second, longer");
        assert_eq!(dir_entries(dir.path()), vec!["out.txt".to_owned()]);
    }

    #[test]
    fn failed_serialization_leaves_existing_file_untouched() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("summary.json");
        fs::write(&target, b"{\"old\": true}\n").unwrap();
        let err = write_json_atomic(&target, &Unserializable).unwrap_err();
        assert!(matches!(err, WriteError::Serialize { .. }), "{err}");
        assert!(err.to_string().contains("deliberate failure"));
        assert_eq!(fs::read(&target).unwrap(), b"{\"old\": true}\n");
        assert_eq!(dir_entries(dir.path()), vec!["summary.json".to_owned()]);
    }

    #[test]
    fn failed_rename_removes_the_temporary_and_keeps_the_target() {
        let dir = tempfile::tempdir().unwrap();
        // A non-empty directory as the target: refused before the temporary is made
        // (`refuse_non_file`), and were it not, the rename over it would fail.
        let target = dir.path().join("blocked");
        fs::create_dir(&target).unwrap();
        fs::write(target.join("keep"), b"x").unwrap();
        let err = write_atomic(&target, b"data").unwrap_err();
        assert!(matches!(err, WriteError::NotAFile { .. }), "{err}");
        assert!(err.to_string().contains("blocked"));
        assert_eq!(dir_entries(dir.path()), vec!["blocked".to_owned()]);
        assert_eq!(fs::read(target.join("keep")).unwrap(), b"x");
    }

    #[test]
    fn missing_directory_is_a_clear_error() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("no/such/dir/file.json");
        let err = write_json_atomic(&target, &[1.0f64, 2.0]).unwrap_err();
        let msg = err.to_string();
        assert!(
            msg.contains("file.json") && msg.contains("directory exists"),
            "{msg}"
        );
    }

    #[test]
    fn a_special_file_is_never_replaced() {
        use std::os::unix::fs::FileTypeExt;
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("fifo");
        assert!(std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap()
            .success());
        let link = dir.path().join("null-link");
        std::os::unix::fs::symlink("/dev/null", &link).unwrap();
        for target in [&fifo, &link, &dir.path().to_path_buf()] {
            let e = write_atomic(target, b"x").unwrap_err();
            assert!(matches!(e, WriteError::NotAFile { .. }), "{e}");
            assert!(AtomicWriter::create(target).is_err());
        }
        assert!(std::fs::metadata(&fifo).unwrap().file_type().is_fifo());
        assert!(std::fs::symlink_metadata(&link)
            .unwrap()
            .file_type()
            .is_symlink());
        // A link to a regular file is still replaced by the new file (the documented rule).
        let real = dir.path().join("real");
        std::fs::write(&real, "old").unwrap();
        let to_real = dir.path().join("to-real");
        std::os::unix::fs::symlink(&real, &to_real).unwrap();
        write_atomic(&to_real, b"new").unwrap();
        assert_eq!(std::fs::read_to_string(&real).unwrap(), "old");
        assert_eq!(std::fs::read_to_string(&to_real).unwrap(), "new");
    }

    #[test]
    fn json_round_trips_floats_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("x.json");
        let values = vec![
            0.1f64,
            1.0 / 3.0,
            1e-300,
            6.02214076e23,
            -2.5e-8,
            f64::MIN_POSITIVE,
        ];
        write_json_atomic(&target, &values).unwrap();
        let back: Vec<f64> = serde_json::from_slice(&fs::read(&target).unwrap()).unwrap();
        assert_eq!(
            values.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
            back.iter().map(|v| v.to_bits()).collect::<Vec<_>>()
        );
    }

    #[test]
    fn a_streamed_file_appears_whole_on_commit_and_not_at_all_on_drop() {
        let dir = tempfile::tempdir().unwrap();
        let target = dir.path().join("rows.csv");
        fs::write(&target, b"old\n").unwrap();
        let mut w = AtomicWriter::create(&target).unwrap();
        for i in 0..10_000 {
            w.write_all(format!("{i}\n").as_bytes()).unwrap();
        }
        // Before the commit, readers see the old content.
        assert_eq!(fs::read(&target).unwrap(), b"old\n");
        w.commit().unwrap();
        let text = fs::read_to_string(&target).unwrap();
        assert_eq!(text.lines().count(), 10_000);
        assert!(text.ends_with("9999\n"));
        assert_eq!(dir_entries(dir.path()), vec!["rows.csv".to_owned()]);
        let mut w = AtomicWriter::create(&target).unwrap();
        w.write_all(b"half a file").unwrap();
        drop(w);
        assert_eq!(fs::read_to_string(&target).unwrap(), text);
        assert_eq!(dir_entries(dir.path()), vec!["rows.csv".to_owned()]);
    }

    #[test]
    fn ensure_dir_creates_nested_directories() {
        let dir = tempfile::tempdir().unwrap();
        let nested = dir.path().join("a/b/figures");
        ensure_dir(&nested).unwrap();
        assert!(nested.is_dir());
        ensure_dir(&nested).unwrap();
    }
}

//! The partial results of `optimal`, so that an interrupted run loses nothing.
//!
//! One state's open-loop solve can take minutes (20 bicycles: about 2 minutes for 24
//! starts; 1000 bicycles: tens of minutes), and a run over many states hours. When its
//! first state is done, `optimal` writes `OUT.partial` (atomically: the key, the header
//! and every row it has), then appends each further row as it finishes, one whole line
//! per write, so the file grows with the rows and not with their square; on success it
//! writes `OUT` and removes `OUT.partial`. A kill during an append leaves at most an
//! unterminated last line, which reading drops. `optimal --resume` reads the rows
//! back and solves only the other states. Each state's solve depends only on the state,
//! its row index and the flags (its perturbed starts and hops are seeded by the row), so a
//! resumed run writes the same bytes as an uninterrupted one.
//!
//! The file's first line is a key: the SHA-256 of the program's version, every flag that
//! changes a row and the bytes of the states (and weights and constants) files. A partial
//! file of other flags or other states is refused, not mixed in.
//!
//! ```text
//! # host-trainer optimal partial results, key 3f1c…
//! index,cost,projected_gradient_norm,…
//! 0,233.1,…
//! 2,231.6,…
//! ```

use std::collections::BTreeMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};

use host_support::atomic::{write_atomic, WriteError};

/// The first line's text before the key.
const KEY_PREFIX: &str = "# host-trainer optimal partial results, key ";

/// `OUT.partial` for the output `OUT`.
pub fn partial_path(out: &Path) -> PathBuf {
    let mut name = out.as_os_str().to_owned();
    name.push(".partial");
    PathBuf::from(name)
}

/// The key of a run: SHA-256 of `description` (the flags that change a row, in a fixed
/// form) and of each input file's bytes, in order.
pub fn run_key(description: &str, inputs: &[&[u8]]) -> String {
    let mut text = format!(
        "{} {}\n{description}\n",
        env!("CARGO_PKG_NAME"),
        env!("CARGO_PKG_VERSION")
    );
    for bytes in inputs {
        text.push_str(&host_support::hash::sha256_hex(bytes));
        text.push('\n');
    }
    host_support::hash::sha256_hex(text.as_bytes())
}

/// Why a partial file cannot be resumed.
#[derive(Debug, PartialEq, Eq)]
pub enum PartialError {
    /// The first line is not a key line.
    NotPartial,
    /// The key is another run's.
    OtherRun,
    /// A row is malformed, repeated or names a state the states file does not have.
    BadRow {
        /// 1-based line number.
        line: usize,
    },
}

impl std::fmt::Display for PartialError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Self::NotPartial => write!(f, "is not a partial results file of `optimal`"),
            Self::OtherRun => write!(
                f,
                "holds the partial results of another run (other flags, states, weights or program version)"
            ),
            Self::BadRow { line } => write!(f, "line {line} is not a finished state's row"),
        }
    }
}

/// The rows finished so far, by state index (each row as it will appear in `OUT`,
/// without its newline).
#[derive(Debug, Default, Clone, PartialEq)]
pub struct Partial {
    /// Row text by state index.
    pub rows: BTreeMap<usize, String>,
}

impl Partial {
    /// The file's text: the key line, the CSV header, the rows in index order.
    pub fn to_text(&self, key: &str, header: &str) -> String {
        let mut text = format!("{KEY_PREFIX}{key}\n{header}\n");
        for row in self.rows.values() {
            text.push_str(row);
            text.push('\n');
        }
        text
    }

    /// Reads a partial file's text written by [`PartialFile`] for `key`, with `states`
    /// states and rows of the header's fields. An unterminated last line (an append cut
    /// by a kill) is dropped; every other row must start with a distinct index below
    /// `states` and have a number (finite or not) as its cost: rows are written whole, so
    /// anything else is damage.
    pub fn parse(text: &str, key: &str, header: &str, states: usize) -> Result<Self, PartialError> {
        // Only whole lines: a row is written with its newline last.
        let whole = match text.rfind('\n') {
            Some(end) => &text[..=end],
            None => "",
        };
        let mut lines = whole.lines();
        let found = lines
            .next()
            .and_then(|l| l.strip_prefix(KEY_PREFIX))
            .ok_or(PartialError::NotPartial)?;
        if found != key {
            return Err(PartialError::OtherRun);
        }
        if lines.next() != Some(header) {
            return Err(PartialError::BadRow { line: 2 });
        }
        let columns = header.split(',').count();
        let mut rows = BTreeMap::new();
        for (k, line) in lines.enumerate() {
            // A row is whole when it has the header's columns, an index in range and a
            // number for the cost, and its index is not already taken.
            let fields: Vec<&str> = line.split(',').collect();
            let index = (fields.len() == columns)
                .then_some(())
                .and_then(|()| fields.first()?.parse::<usize>().ok())
                .filter(|&i| i < states)
                .filter(|_| fields.get(1).is_some_and(|c| c.parse::<f64>().is_ok()));
            match index {
                Some(i) if rows.insert(i, line.to_owned()).is_none() => {}
                _ => return Err(PartialError::BadRow { line: k + 3 }),
            }
        }
        Ok(Self { rows })
    }
}

/// A partial file being written: the rows so far, and the file once it exists.
#[derive(Debug)]
pub struct PartialFile {
    path: PathBuf,
    key: String,
    header: String,
    partial: Partial,
    file: Option<File>,
}

impl PartialFile {
    /// A partial file at `path` that starts with the rows of `partial` (a resumed run's);
    /// nothing is written before the first [`record`](Self::record).
    pub fn new(path: PathBuf, key: &str, header: &str, partial: Partial) -> Self {
        Self {
            path,
            key: key.to_owned(),
            header: header.to_owned(),
            partial,
            file: None,
        }
    }

    /// Keeps state `index`'s `row` and puts it in the file: the first one writes the
    /// whole file atomically (dropping whatever a killed run left unterminated), the
    /// later ones append their line.
    pub fn record(&mut self, index: usize, row: String) -> Result<(), WriteError> {
        let io = |source| WriteError::Io {
            path: self.path.clone(),
            source,
        };
        let line = format!("{row}\n");
        self.partial.rows.insert(index, row);
        match &mut self.file {
            Some(file) => file.write_all(line.as_bytes()).map_err(io),
            None => {
                write_atomic(
                    &self.path,
                    self.partial.to_text(&self.key, &self.header).as_bytes(),
                )?;
                let file = std::fs::OpenOptions::new()
                    .append(true)
                    .open(&self.path)
                    .map_err(io)?;
                self.file = Some(file);
                Ok(())
            }
        }
    }

    /// The rows: the resumed ones and every one recorded.
    pub fn into_partial(self) -> Partial {
        self.partial
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const HEADER: &str = "index,cost,x";

    #[test]
    fn a_partial_file_reads_back_what_was_written() {
        let mut p = Partial::default();
        p.rows.insert(2, "2,1.5,a".into());
        p.rows.insert(0, "0,NaN,b".into());
        let text = p.to_text("k1", HEADER);
        assert!(text.starts_with(KEY_PREFIX));
        assert_eq!(text.lines().nth(2), Some("0,NaN,b"), "rows in index order");
        assert_eq!(Partial::parse(&text, "k1", HEADER, 3), Ok(p));
    }

    #[test]
    fn other_runs_and_damaged_files_are_refused() {
        let mut p = Partial::default();
        p.rows.insert(1, "1,2.0,a".into());
        let text = p.to_text("k1", HEADER);
        assert_eq!(
            Partial::parse(&text, "k2", HEADER, 3),
            Err(PartialError::OtherRun)
        );
        assert_eq!(
            Partial::parse("index,cost\n", "k1", HEADER, 3),
            Err(PartialError::NotPartial)
        );
        assert_eq!(
            Partial::parse("", "k1", HEADER, 3),
            Err(PartialError::NotPartial)
        );
        // The index beyond the states file, a repeated row, a truncated row, a bad cost.
        assert_eq!(
            Partial::parse(&text, "k1", HEADER, 1),
            Err(PartialError::BadRow { line: 3 })
        );
        let twice = format!("{text}1,3.0,b\n");
        assert_eq!(
            Partial::parse(&twice, "k1", HEADER, 3),
            Err(PartialError::BadRow { line: 4 })
        );
        let cut = format!("{text}2,3.0\n");
        assert!(Partial::parse(&cut, "k1", HEADER, 3).is_err());
        let cost = format!("{text}2,x,b\n");
        assert!(Partial::parse(&cost, "k1", HEADER, 3).is_err());
        let other_header = text.replace(HEADER, "index,y,x");
        assert!(Partial::parse(&other_header, "k1", HEADER, 3).is_err());
    }

    #[test]
    fn an_append_cut_by_a_kill_is_dropped() {
        let mut p = Partial::default();
        p.rows.insert(0, "0,1.0,a".into());
        let text = p.to_text("k", HEADER);
        let cut = format!("{text}1,2.0,b");
        assert_eq!(Partial::parse(&cut, "k", HEADER, 3), Ok(p.clone()));
        let cut_in_key = &text[..10];
        assert_eq!(
            Partial::parse(cut_in_key, "k", HEADER, 3),
            Err(PartialError::NotPartial)
        );
    }

    #[test]
    fn a_partial_file_appends_its_rows_and_reads_back() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("o.csv.partial");
        let mut resumed = Partial::default();
        resumed.rows.insert(2, "2,3.0,c".into());
        let mut file = PartialFile::new(path.clone(), "k", HEADER, resumed);
        assert!(!path.exists(), "nothing before the first row");
        file.record(0, "0,1.0,a".into()).unwrap();
        file.record(1, "1,2.0,b".into()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        let read = Partial::parse(&text, "k", HEADER, 3).unwrap();
        assert_eq!(read, file.into_partial());
        assert_eq!(read.rows.len(), 3);
        // A killed run's unterminated line is gone once the next run writes.
        std::fs::write(&path, format!("{text}9,")).unwrap();
        let mut again = PartialFile::new(path.clone(), "k", HEADER, read.clone());
        assert!(!again.partial.rows.contains_key(&9));
        again.record(1, "1,2.0,b".into()).unwrap();
        let text = std::fs::read_to_string(&path).unwrap();
        assert!(!text.contains("9,"), "{text}");
        assert_eq!(Partial::parse(&text, "k", HEADER, 3), Ok(read));
    }

    #[test]
    fn the_key_changes_with_the_flags_and_with_every_input_byte() {
        let a = run_key("tol 1e-8", &[b"z0\n1\n"]);
        assert_eq!(a, run_key("tol 1e-8", &[b"z0\n1\n"]));
        assert_ne!(a, run_key("tol 1e-7", &[b"z0\n1\n"]));
        assert_ne!(a, run_key("tol 1e-8", &[b"z0\n2\n"]));
        assert_ne!(a, run_key("tol 1e-8", &[b"z0\n1\n", b""]));
    }

    #[test]
    fn the_partial_file_sits_beside_the_output() {
        assert_eq!(
            partial_path(Path::new("runs/opt.csv")),
            PathBuf::from("runs/opt.csv.partial")
        );
    }
}

//! The partial results of `optimal`, so that an interrupted run loses nothing.
//!
//! One state's open-loop solve can take minutes (20 bicycles: about 2 minutes for 24
//! starts; 1000 bicycles: tens of minutes), and a run over many states hours. After each
//! state, `optimal` rewrites `OUT.partial` atomically with every row finished so far; on
//! success it writes `OUT` and removes `OUT.partial`. `optimal --resume` reads the rows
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
use std::path::{Path, PathBuf};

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

    /// Reads a partial file's text written by [`to_text`](Self::to_text) for `key`, with
    /// `states` states and rows of `columns` fields. Every row must start with a distinct
    /// index below `states`, and have finite-or-not numbers where the header has them (a
    /// row is only ever written whole, by an atomic rename, so anything else is damage).
    pub fn parse(text: &str, key: &str, header: &str, states: usize) -> Result<Self, PartialError> {
        let mut lines = text.lines();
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
            let bad = PartialError::BadRow { line: k + 3 };
            let fields: Vec<&str> = line.split(',').collect();
            if fields.len() != columns {
                return Err(bad);
            }
            let index: usize = fields[0]
                .parse()
                .map_err(|_| PartialError::BadRow { line: k + 3 })?;
            if index >= states || fields[1].parse::<f64>().is_err() {
                return Err(bad);
            }
            if rows.insert(index, line.to_owned()).is_some() {
                return Err(bad);
            }
        }
        Ok(Self { rows })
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

//! Sets of initial states: the CSV file format and reproducible sampling.
//!
//! **File format** (docs/problems.md, "Files of states"): a header `z0,z1,…,z{n−1}` and one
//! state per row, in the problem's state order. Every cell must be a finite number.
//! Readers check the header names, the column count against the problem's n and every
//! value, and report errors with the file, the line, the column and what to do. Per-state
//! results of the tools keep the row order.
//!
//! **Sampling**: [`sample_states`] draws from independent normals with a
//! [`rand_chacha::ChaCha8Rng`] seeded from a `u64`, so a set is reproducible from its
//! seed (with these crate versions: `rand_chacha` 0.9, `rand_distr` 0.5). The training set
//! and the validation set of a run are drawn with different seeds: the training set with
//! the run's `--seed`, the validation set with `--val-seed`, which defaults to
//! [`validation_seed`]`(seed)` = `seed ^ VALIDATION_SEED_SALT`.
//!
//! **Layout in memory**: a [`StateSet`] stores its states row-major, one state after the
//! other. Read as a column-major n × count matrix, that is exactly the batch layout of the
//! trainer (one sample per column), so no transposition is needed.

use std::fmt;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;

use controller_core::limits::STATE_COUNT;

use crate::atomic::{write_atomic, WriteError};

/// The longest line a states file may have: 1 MiB, ten times a state of the largest
/// accepted dimension (4,000 coordinates of 25 characters). Without a bound a file with
/// no line break (/dev/zero, a pipe) grew the csv reader's buffer until memory ran out.
pub const LINE_LIMIT_BYTES: usize = 1 << 20;

/// A reader that fails once a line (the bytes since the last `\n`) exceeds
/// [`LINE_LIMIT_BYTES`]; it records the line, so that the error names it.
struct LineLimited<R> {
    inner: R,
    /// Bytes since the last line break.
    run: usize,
    /// 1-based number of the line being read.
    line: u64,
    /// The line that went over the limit, once one has.
    overlong: Option<u64>,
}

impl<R: io::Read> io::Read for LineLimited<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if self.overlong.is_some() {
            return Err(io::Error::new(io::ErrorKind::InvalidData, "line too long"));
        }
        let got = self.inner.read(buf)?;
        for &b in &buf[..got] {
            if b == b'\n' {
                self.run = 0;
                self.line += 1;
            } else {
                self.run += 1;
                if self.run > LINE_LIMIT_BYTES {
                    self.overlong = Some(self.line);
                    return Err(io::Error::new(io::ErrorKind::InvalidData, "line too long"));
                }
            }
        }
        Ok(got)
    }
}

/// XOR-ed into the training seed to get the default validation seed, so that the two sets
/// are independent draws while both follow from the one `--seed` ("5EED" for seed, "7A11DA7E"
/// for validate).
pub const VALIDATION_SEED_SALT: u64 = 0x5EED_0000_7A11_DA7E;

/// The default validation-set seed for a run with training seed `seed`.
pub fn validation_seed(seed: u64) -> u64 {
    seed ^ VALIDATION_SEED_SALT
}

/// The seed of the fresh training set of `epoch` (1-based) in a run with `--resample`:
/// two rounds of SplitMix64 over the run's seed and the epoch, so that the sets of
/// different epochs, and of different runs, are independent draws, none of them the
/// validation set's.
pub fn epoch_seed(seed: u64, epoch: u64) -> u64 {
    fn mix(mut x: u64) -> u64 {
        x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
        x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        x ^ (x >> 31)
    }
    mix(seed ^ mix(epoch ^ 0xE90C_0000_0000_0000))
}

/// A set of states of dimension `dim`, stored row-major (state after state).
#[derive(Clone, Debug, PartialEq)]
pub struct StateSet {
    dim: usize,
    data: Vec<f64>,
}

impl StateSet {
    /// An empty set of `dim`-dimensional states.
    pub fn new(dim: usize) -> Self {
        Self {
            dim,
            data: Vec::new(),
        }
    }

    /// A set from row-major data; `None` if `data.len()` is not a multiple of `dim` (or
    /// `dim` is zero).
    pub fn from_flat(dim: usize, data: Vec<f64>) -> Option<Self> {
        (dim > 0 && data.len().is_multiple_of(dim)).then_some(Self { dim, data })
    }

    /// A set from individual states; `None` if they do not all have length `dim`.
    pub fn from_rows(dim: usize, rows: &[Vec<f64>]) -> Option<Self> {
        if dim == 0 || rows.iter().any(|r| r.len() != dim) {
            return None;
        }
        Some(Self {
            dim,
            data: rows.concat(),
        })
    }

    /// Appends a state.
    ///
    /// # Panics
    /// If `state.len() != self.dim()` (a programming error).
    pub fn push(&mut self, state: &[f64]) {
        assert_eq!(state.len(), self.dim, "state has the wrong dimension");
        self.data.extend_from_slice(state);
    }

    /// State dimension n.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// Number of states.
    pub fn len(&self) -> usize {
        self.data.len().checked_div(self.dim).unwrap_or(0)
    }

    /// True when the set holds no state.
    pub fn is_empty(&self) -> bool {
        self.data.is_empty()
    }

    /// State `i`, or `None` past the end.
    pub fn get(&self, i: usize) -> Option<&[f64]> {
        // Checked: `pil --index 2⁶⁴−1` overflowed i · dim (found by the command-line
        // fuzz test, issue 25).
        let start = i.checked_mul(self.dim)?;
        self.data.get(start..start.checked_add(self.dim)?)
    }

    /// Iterates over the states in order.
    pub fn iter(&self) -> impl ExactSizeIterator<Item = &[f64]> + '_ {
        self.data.chunks_exact(self.dim.max(1))
    }

    /// The row-major data (= the column-major n × len batch matrix).
    pub fn as_flat(&self) -> &[f64] {
        &self.data
    }

    /// Consumes the set, returning the row-major data.
    pub fn into_flat(self) -> Vec<f64> {
        self.data
    }

    /// The states as separate vectors.
    pub fn to_rows(&self) -> Vec<Vec<f64>> {
        self.iter().map(<[f64]>::to_vec).collect()
    }
}

/// The header cells of a states file of dimension `n`: `z0 … z{n−1}`.
pub fn header(n: usize) -> Vec<String> {
    (0..n).map(|i| format!("z{i}")).collect()
}

/// What is wrong with a states file.
#[derive(Debug)]
pub enum StatesErrorKind {
    /// The file could not be opened or read.
    Io(io::Error),
    /// The file has no header line.
    Empty,
    /// The header is not `z0,…,z{n−1}`.
    BadHeader {
        /// The header cells found.
        found: Vec<String>,
        /// The expected dimension, if known.
        expected_dim: Option<usize>,
    },
    /// A row does not have one cell per state coordinate.
    ColumnCount {
        /// 1-based line number in the file.
        line: u64,
        /// 1-based index of the state (data row).
        row: usize,
        /// Number of cells found.
        found: usize,
        /// Number expected (n).
        expected: usize,
    },
    /// A cell is not a number, or not a finite one.
    BadValue {
        /// 1-based line number in the file.
        line: u64,
        /// 1-based index of the state (data row).
        row: usize,
        /// 0-based coordinate index (the column `z{column}`).
        column: usize,
        /// The cell text.
        value: String,
    },
    /// The header is there but no state follows.
    NoStates,
    /// A line is longer than [`LINE_LIMIT_BYTES`] (a file that is not a states file, or a
    /// stream without line breaks such as /dev/zero).
    LineTooLong {
        /// 1-based line number in the file.
        line: u64,
    },
    /// The file has more lines than a states file may have ([`STATE_COUNT`]'s maximum).
    TooManyStates,
    /// The CSV structure itself is broken (for example invalid UTF-8 or unbalanced
    /// quotes).
    Csv(String),
}

/// A states file could not be read or written; [`fmt::Display`] gives a complete message.
#[derive(Debug)]
pub struct StatesError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong.
    pub kind: StatesErrorKind,
}

impl fmt::Display for StatesErrorKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        const FORMAT: &str = "a states file has a header z0,z1,…,z{n-1} and one state per row";
        match self {
            StatesErrorKind::Io(e) => write!(
                f,
                "cannot read the states file: {e}; check the path (create one with `{} sample`)",
                program_name()
            ),
            StatesErrorKind::Empty => write!(f, "the file is empty; {FORMAT}"),
            StatesErrorKind::BadHeader { found, expected_dim } => {
                // Quoted: at most 100 characters, control characters escaped.
                let shown = crate::guard::quote(&found.join(","));
                match expected_dim {
                    Some(n) if found.len() != *n => write!(
                        f,
                        "the header has {} columns ({shown}) but this problem has n = {n} state coordinates; expected `{}`. Was the file made for another problem or number of bicycles?",
                        found.len(),
                        header(*n).join(",")
                    ),
                    Some(n) => write!(
                        f,
                        "the header {shown} should be `{}`; {FORMAT}",
                        header(*n).join(",")
                    ),
                    None => write!(f, "the header {shown} is not z0,z1,…; {FORMAT}"),
                }
            }
            StatesErrorKind::ColumnCount {
                line,
                row,
                found,
                expected,
            } => write!(
                f,
                "line {line} (state {row}) has {found} values but the header has {expected} columns; every row needs one value per state coordinate"
            ),
            StatesErrorKind::BadValue {
                line,
                row,
                column,
                value,
            } => write!(
                f,
                "line {line} (state {row}), column {} (z{column}): {} is not a finite number; every cell must be a decimal number such as 0.25 or -1e-3",
                column + 1,
                crate::guard::quote(value)
            ),
            StatesErrorKind::NoStates => {
                write!(f, "the file has a header but no states; add at least one row")
            }
            StatesErrorKind::LineTooLong { line } => write!(
                f,
                "line {line} is longer than {} MiB, which no state of an accepted dimension needs; is it a states file? {FORMAT}",
                LINE_LIMIT_BYTES >> 20
            ),
            StatesErrorKind::TooManyStates => write!(
                f,
                "the file has more than {:e} lines; {} are accepted at most ({}); split it into smaller files",
                STATE_COUNT.max, STATE_COUNT.what, STATE_COUNT.reason
            ),
            StatesErrorKind::Csv(msg) => {
                write!(f, "not a valid CSV file: {}", crate::guard::quote(msg))
            }
        }
    }
}

impl fmt::Display for StatesError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}: {}", self.path.display(), self.kind)
    }
}

impl std::error::Error for StatesError {
    fn source(&self) -> Option<&(dyn std::error::Error + 'static)> {
        match &self.kind {
            StatesErrorKind::Io(e) => Some(e),
            _ => None,
        }
    }
}

/// Reads a states file whose states must have dimension `n` (the problem's).
pub fn read_states(path: &Path, n: usize) -> Result<StateSet, StatesError> {
    read_impl(path, Some(n))
}

/// Reads a states file, taking the dimension from its header (for tools that learn n from
/// another input, e.g. a weights file, and check it afterwards).
pub fn read_states_any_dim(path: &Path) -> Result<StateSet, StatesError> {
    read_impl(path, None)
}

/// Parses states from CSV text (`path` only names the source in errors).
pub fn parse_states(path: &Path, text: &[u8], n: Option<usize>) -> Result<StateSet, StatesError> {
    let mut rows = StateRows::from_reader(path, text, n)?;
    let mut set = StateSet::new(rows.dim());
    let mut state = vec![0.0; rows.dim()];
    while rows.next_into(&mut state)? {
        set.push(&state);
    }
    if set.is_empty() {
        return Err(rows.error(StatesErrorKind::NoStates));
    }
    Ok(set)
}

/// The states of a states file read one at a time, in constant memory (the csv reader's
/// buffer and one row), with the checks and messages of [`read_states`]: for tools that
/// stream over a file too large to hold (`firmware-sim simulate`).
pub struct StateRows<R: io::Read> {
    path: PathBuf,
    records: csv::StringRecordsIntoIter<LineLimited<R>>,
    dim: usize,
    rows: usize,
    index: u64,
}

impl StateRows<fs::File> {
    /// Opens `path` and checks its header (against `n` when given, else it gives n).
    pub fn open(path: &Path, n: Option<usize>) -> Result<Self, StatesError> {
        let file = fs::File::open(path).map_err(|e| StatesError {
            path: path.to_path_buf(),
            kind: StatesErrorKind::Io(e),
        })?;
        // The csv reader buffers its input itself.
        Self::from_reader(path, file, n)
    }
}

impl<R: io::Read> StateRows<R> {
    /// Reads the header from `reader` (`path` only names the source in errors).
    pub fn from_reader(path: &Path, reader: R, n: Option<usize>) -> Result<Self, StatesError> {
        let err = |kind| StatesError {
            path: path.to_path_buf(),
            kind,
        };
        let mut records = csv::ReaderBuilder::new()
            .has_headers(false)
            // Row lengths are checked here, with a better message than the csv crate's.
            .flexible(true)
            .trim(csv::Trim::All)
            .from_reader(LineLimited {
                inner: reader,
                run: 0,
                line: 1,
                overlong: None,
            })
            .into_records();
        let header_record = match records.next() {
            None => return Err(err(StatesErrorKind::Empty)),
            Some(r) => r.map_err(|e| err(csv_error_kind(&records, e)))?,
        };
        let found: Vec<String> = header_record
            .iter()
            // A UTF-8 byte-order mark (spreadsheet exports) is not part of the name.
            .map(|s| s.trim_start_matches('\u{feff}').to_owned())
            .collect();
        let dim = n.unwrap_or(found.len());
        if dim == 0 || found != header(dim) {
            return Err(err(StatesErrorKind::BadHeader {
                found,
                expected_dim: n,
            }));
        }
        Ok(Self {
            path: path.to_path_buf(),
            records,
            dim,
            rows: 0,
            index: 0,
        })
    }

    /// The state dimension n.
    pub fn dim(&self) -> usize {
        self.dim
    }

    /// States read so far.
    pub fn rows(&self) -> usize {
        self.rows
    }

    fn error(&self, kind: StatesErrorKind) -> StatesError {
        StatesError {
            path: self.path.clone(),
            kind,
        }
    }

    /// Reads the next state into `state` (length [`dim`](Self::dim)); `Ok(false)` at the
    /// end of the file. Blank lines are skipped.
    pub fn next_into(&mut self, state: &mut [f64]) -> Result<bool, StatesError> {
        if state.len() != self.dim {
            return Err(self.error(StatesErrorKind::Csv(format!(
                "internal: a buffer of {} values for states of dimension {}",
                state.len(),
                self.dim
            ))));
        }
        loop {
            let Some(record) = self.records.next() else {
                return Ok(false);
            };
            self.index += 1;
            // Blank lines count: an endless stream of them must end too.
            if self.index as f64 > STATE_COUNT.max {
                return Err(self.error(StatesErrorKind::TooManyStates));
            }
            let record = record.map_err(|e| self.error(csv_error_kind(&self.records, e)))?;
            let line = record.position().map_or(self.index + 1, |p| p.line());
            // A blank line (for example a trailing one) is skipped, not a short row.
            if record.len() == 1 && record.get(0) == Some("") {
                continue;
            }
            let row = self.rows + 1;
            if record.len() != self.dim {
                return Err(self.error(StatesErrorKind::ColumnCount {
                    line,
                    row,
                    found: record.len(),
                    expected: self.dim,
                }));
            }
            for (column, (cell, slot)) in record.iter().zip(state.iter_mut()).enumerate() {
                match cell.parse::<f64>() {
                    Ok(v) if v.is_finite() => *slot = v,
                    _ => {
                        return Err(self.error(StatesErrorKind::BadValue {
                            line,
                            row,
                            column,
                            value: cell.to_owned(),
                        }))
                    }
                }
            }
            self.rows = row;
            return Ok(true);
        }
    }
}

/// The program whose `sample` command makes a states file for this process: a user's
/// problem program (such as `quadrotor-swarm`) has its own, which `host-trainer sample`
/// cannot replace (it does not know the registered problem); for `host-trainer`,
/// `firmware-sim` (which has no `sample`) and cargo's test harnesses it is
/// `host-trainer`.
fn program_name() -> String {
    let invoked = std::env::args_os().next().and_then(|a| {
        Path::new(&a)
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
    });
    // A test harness is named `crate-<16 hex digits>`.
    let harness = |n: &str| {
        n.rsplit_once('-')
            .is_some_and(|(_, h)| h.len() == 16 && h.bytes().all(|b| b.is_ascii_hexdigit()))
    };
    match invoked {
        Some(n) if !n.is_empty() && n != "firmware-sim" && !harness(&n) => n,
        _ => "host-trainer".to_owned(),
    }
}

/// The kind of a csv reader's error: [`StatesErrorKind::LineTooLong`] when the line
/// limit stopped it, else the csv crate's message.
fn csv_error_kind<R: io::Read>(
    records: &csv::StringRecordsIntoIter<LineLimited<R>>,
    e: csv::Error,
) -> StatesErrorKind {
    match records.reader().get_ref().overlong {
        Some(line) => StatesErrorKind::LineTooLong { line },
        None => StatesErrorKind::Csv(e.to_string()),
    }
}

/// Checks every row of the states file `path` (of dimension `n`) in constant memory and
/// returns the number of states; the errors of [`read_states`], [`StatesErrorKind::NoStates`]
/// for a file with no state.
pub fn count_states(path: &Path, n: usize) -> Result<usize, StatesError> {
    let mut rows = StateRows::open(path, Some(n))?;
    let mut state = vec![0.0; n];
    while rows.next_into(&mut state)? {}
    if rows.rows() == 0 {
        return Err(rows.error(StatesErrorKind::NoStates));
    }
    Ok(rows.rows())
}

/// Streams the file: its header is checked before any row is read, and only the
/// parsed states are held (issue 25 item 15: `eval` held a whole 200 MB file, 1.2 GB
/// of RSS, before refusing it at its header).
fn read_impl(path: &Path, n: Option<usize>) -> Result<StateSet, StatesError> {
    let mut rows = StateRows::open(path, n)?;
    let mut set = StateSet::new(rows.dim());
    let mut state = vec![0.0; rows.dim()];
    while rows.next_into(&mut state)? {
        set.push(&state);
    }
    if set.is_empty() {
        return Err(rows.error(StatesErrorKind::NoStates));
    }
    Ok(set)
}

/// The CSV text of a states file for `states` (header and one line per state, numbers in
/// shortest round-trip form).
pub fn states_csv(states: &StateSet) -> Vec<u8> {
    let mut out = header(states.dim()).join(",");
    out.push('\n');
    for state in states.iter() {
        let cells: Vec<String> = state.iter().map(|v| format!("{v:?}")).collect();
        out.push_str(&cells.join(","));
        out.push('\n');
    }
    out.into_bytes()
}

/// Writes a states file atomically. Reading it back gives the exact same values.
pub fn write_states(path: &Path, states: &StateSet) -> Result<(), WriteError> {
    write_atomic(path, &states_csv(states))
}

/// The normal distribution given to [`sample_states`] is not valid.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("invalid initial-state distribution: {0}")]
pub struct InvalidDistribution(pub String);

/// Draws `count` states with independent coordinates zᵢ ~ N(`mean[i]`, `std[i]`²).
///
/// Draw order: state after state, coordinate after coordinate, one standard-normal draw
/// each (also for coordinates with std 0, so that the stream does not depend on which
/// coordinates are random). The same arguments give the same states on every machine.
/// [`StateSampler`] draws the same states one at a time.
pub fn sample_states(
    mean: &[f64],
    std: &[f64],
    count: usize,
    seed: u64,
) -> Result<StateSet, InvalidDistribution> {
    sample_states_on_stream(mean, std, count, seed, 0)
}

/// [`sample_states`] on ChaCha8 stream `stream` ([`StateSampler::on_stream`]).
pub fn sample_states_on_stream(
    mean: &[f64],
    std: &[f64],
    count: usize,
    seed: u64,
    stream: u64,
) -> Result<StateSet, InvalidDistribution> {
    let mut sampler = StateSampler::on_stream(mean, std, count, seed, stream)?;
    let dim = mean.len();
    crate::guard::check_memory(
        &format!("{count} states of dimension {dim}"),
        crate::guard::f64_bytes(&[dim, count]),
        "draw fewer states",
    )
    .map_err(|e| InvalidDistribution(e.to_string()))?;
    let mut data = vec![0.0; dim.saturating_mul(count)];
    for state in data.chunks_exact_mut(dim) {
        sampler.next_into(state);
    }
    Ok(StateSet { dim, data })
}

/// The states of [`sample_states`], drawn one at a time (constant memory).
#[derive(Clone, Debug)]
pub struct StateSampler {
    mean: Vec<f64>,
    std: Vec<f64>,
    rng: ChaCha8Rng,
    remaining: usize,
}

impl StateSampler {
    /// `count` states of N(`mean`, diag(`std`)²) from `seed`; the distribution is checked.
    pub fn new(
        mean: &[f64],
        std: &[f64],
        count: usize,
        seed: u64,
    ) -> Result<Self, InvalidDistribution> {
        if mean.is_empty() {
            return Err(InvalidDistribution("the state dimension is 0".to_owned()));
        }
        if mean.len() != std.len() {
            return Err(InvalidDistribution(format!(
                "{} means but {} standard deviations",
                mean.len(),
                std.len()
            )));
        }
        if let Some(i) = mean.iter().position(|m| !m.is_finite()) {
            return Err(InvalidDistribution(format!("mean of z{i} is {}", mean[i])));
        }
        if let Some(i) = std.iter().position(|s| !(s.is_finite() && *s >= 0.0)) {
            return Err(InvalidDistribution(format!(
                "standard deviation of z{i} is {} (must be finite and ≥ 0)",
                std[i]
            )));
        }
        Ok(Self {
            mean: mean.to_vec(),
            std: std.to_vec(),
            rng: ChaCha8Rng::seed_from_u64(seed),
            remaining: count,
        })
    }

    /// [`StateSampler::new`] on ChaCha8 stream `stream` of the seed's key instead of
    /// stream 0, which every other draw of both binaries uses (training, validation and
    /// resampled sets, `sample`, `simulate --samples`). ChaCha's block input is (key,
    /// stream, counter), so a draw on a stream ≠ 0 never feeds the generator an input that
    /// any of those draws feeds it, whatever their seeds: its states coincide with
    /// theirs only through a collision of the ChaCha8 block function.
    pub fn on_stream(
        mean: &[f64],
        std: &[f64],
        count: usize,
        seed: u64,
        stream: u64,
    ) -> Result<Self, InvalidDistribution> {
        let mut sampler = Self::new(mean, std, count, seed)?;
        sampler.rng.set_stream(stream);
        Ok(sampler)
    }

    /// The state dimension.
    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// States still to draw.
    pub fn remaining(&self) -> usize {
        self.remaining
    }

    /// Draws the next state into `out` (its first [`dim`](Self::dim) entries); `false`
    /// once `count` states have been drawn.
    pub fn next_into(&mut self, out: &mut [f64]) -> bool {
        if self.remaining == 0 {
            return false;
        }
        self.remaining -= 1;
        for ((o, m), s) in out.iter_mut().zip(&self.mean).zip(&self.std) {
            let z: f64 = self.rng.sample(StandardNormal);
            *o = m + s * z;
        }
        true
    }
}

#[cfg(test)]
mod tests {

    #[test]
    fn epoch_seeds_differ_across_epochs_runs_and_from_validation() {
        let mut seen = std::collections::HashSet::new();
        for seed in 0..4u64 {
            assert!(seen.insert(validation_seed(seed)));
            for epoch in 1..=200 {
                assert!(
                    seen.insert(epoch_seed(seed, epoch)),
                    "seed {seed} epoch {epoch}"
                );
            }
        }
        assert_eq!(epoch_seed(3, 17), epoch_seed(3, 17));
    }
    use super::*;

    fn write_tmp(text: &str) -> (tempfile::TempDir, PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("states.csv");
        fs::write(&path, text).unwrap();
        (dir, path)
    }

    #[test]
    fn another_stream_draws_other_states_and_a_prefix_is_a_prefix() {
        let (mean, std) = ([0.5, -1.0], [1.0, 2.0]);
        let main = sample_states(&mean, &std, 50, 9).unwrap();
        let other = sample_states_on_stream(&mean, &std, 50, 9, 7).unwrap();
        assert_eq!(other.len(), 50);
        // No coordinate of one set appears in the other.
        for a in main.as_flat() {
            assert!(!other.as_flat().contains(a), "{a}");
        }
        // Stream 0 is the ordinary draw (StateSampler::new, one state at a time); fewer
        // states are the first states.
        let mut one_by_one = StateSampler::new(&mean, &std, 50, 9).unwrap();
        let mut z = [0.0; 2];
        for row in main.iter() {
            assert!(one_by_one.next_into(&mut z));
            assert_eq!(z, row);
        }
        let short = sample_states_on_stream(&mean, &std, 20, 9, 7).unwrap();
        assert_eq!(short.as_flat(), &other.as_flat()[..40]);
    }

    #[test]
    fn write_then_read_is_exact() {
        let set = sample_states(&[1.0, -2.0, 0.0], &[0.1, 0.5, 0.0], 20, 42).unwrap();
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.csv");
        write_states(&path, &set).unwrap();
        let text = fs::read_to_string(&path).unwrap();
        assert!(text.starts_with("z0,z1,z2\n"));
        let back = read_states(&path, 3).unwrap();
        assert_eq!(back, set);
        assert_eq!(read_states_any_dim(&path).unwrap(), set);
    }

    #[test]
    fn sampling_is_reproducible_and_seed_dependent() {
        let a = sample_states(&[0.0; 4], &[1.0; 4], 100, 7).unwrap();
        let b = sample_states(&[0.0; 4], &[1.0; 4], 100, 7).unwrap();
        let c = sample_states(&[0.0; 4], &[1.0; 4], 100, validation_seed(7)).unwrap();
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_ne!(validation_seed(7), 7);
        assert_eq!(a.len(), 100);
        assert_eq!(a.dim(), 4);
    }

    #[test]
    fn sampling_has_the_requested_moments() {
        let mean = [2.0, -1.0, 0.5];
        let std = [0.1, 2.0, 0.0];
        let set = sample_states(&mean, &std, 20_000, 1).unwrap();
        for i in 0..3 {
            let xs: Vec<f64> = set.iter().map(|s| s[i]).collect();
            let m = xs.iter().sum::<f64>() / xs.len() as f64;
            let var = xs.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (xs.len() - 1) as f64;
            // Standard error of the mean is std/√20000 < 0.015·std.
            assert!(
                (m - mean[i]).abs() <= 0.05 * std[i] + 1e-12,
                "mean z{i} = {m}"
            );
            assert!(
                (var.sqrt() - std[i]).abs() <= 0.03 * std[i] + 1e-12,
                "std z{i}"
            );
        }
        // A zero std gives exactly the mean.
        assert!(set.iter().all(|s| s[2] == 0.5));
    }

    #[test]
    fn invalid_distributions_are_rejected() {
        assert!(sample_states(&[0.0, 0.0], &[1.0], 1, 0).is_err());
        assert!(sample_states(&[0.0], &[-1.0], 1, 0).is_err());
        assert!(sample_states(&[f64::NAN], &[1.0], 1, 0).is_err());
        assert!(sample_states(&[], &[], 1, 0).is_err());
    }

    #[test]
    fn wrong_column_count_in_header_names_the_dimension() {
        let (_d, path) = write_tmp("z0,z1,z2\n1,2,3\n");
        let msg = read_states(&path, 12).unwrap_err().to_string();
        assert!(msg.contains("states.csv"), "{msg}");
        assert!(msg.contains("3 columns") && msg.contains("n = 12"), "{msg}");
    }

    #[test]
    fn wrong_header_names_are_reported() {
        let (_d, path) = write_tmp("x,y\n1,2\n");
        let msg = read_states(&path, 2).unwrap_err().to_string();
        assert!(msg.contains("`x,y` should be `z0,z1`"), "{msg}");
    }

    #[test]
    fn short_row_names_line_and_state() {
        let (_d, path) = write_tmp("z0,z1\n1,2\n3\n");
        let err = read_states(&path, 2).unwrap_err();
        match err.kind {
            StatesErrorKind::ColumnCount {
                line,
                row,
                found,
                expected,
            } => assert_eq!((line, row, found, expected), (3, 2, 1, 2)),
            ref other => panic!("unexpected {other}"),
        }
        assert!(err.to_string().contains("line 3 (state 2) has 1 values"));
    }

    #[test]
    fn a_line_without_end_is_refused_in_bounded_memory() {
        use std::io::Read;
        // /dev/zero as a states file: no line break ever. The reader must stop after
        // the limit, not grow its buffer until memory runs out.
        let endless = std::io::repeat(0);
        let e = StateRows::from_reader(Path::new("/dev/zero"), endless, Some(2))
            .err()
            .expect("an endless line is not a header");
        assert!(
            matches!(e.kind, StatesErrorKind::LineTooLong { line: 1 }),
            "{e}"
        );
        assert!(e.to_string().contains("longer than 1 MiB"), "{e}");
        // The same after a good header and one good row: the error names line 3.
        let text = b"z0,z1\n1,2\n".chain(std::io::repeat(b'7'));
        let mut rows = StateRows::from_reader(Path::new("s.csv"), text, Some(2)).unwrap();
        let mut state = [0.0; 2];
        assert!(rows.next_into(&mut state).unwrap());
        assert_eq!(state, [1.0, 2.0]);
        let e = rows.next_into(&mut state).unwrap_err();
        assert!(
            matches!(e.kind, StatesErrorKind::LineTooLong { line: 3 }),
            "{e}"
        );
        // A long line within the limit is still read (a wide state).
        let n = 30_000;
        let mut csv = header(n).join(",");
        csv.push('\n');
        csv.push_str(&vec!["-1.2345678901234567e-3"; n].join(","));
        csv.push('\n');
        let set = parse_states(Path::new("w.csv"), csv.as_bytes(), Some(n)).unwrap();
        assert_eq!(set.len(), 1);
    }

    #[test]
    fn non_finite_and_non_numeric_cells_name_the_column() {
        for (cell, shown) in [
            ("nan", "`nan`"),
            ("inf", "`inf`"),
            ("abc", "`abc`"),
            ("", "``"),
        ] {
            let (_d, path) = write_tmp(&format!("z0,z1\n1,2\n3,{cell}\n"));
            let msg = read_states(&path, 2).unwrap_err().to_string();
            assert!(msg.contains("line 3 (state 2), column 2 (z1)"), "{msg}");
            assert!(msg.contains(shown), "{msg}");
        }
    }

    #[test]
    fn empty_and_header_only_files_are_errors() {
        let (_d, path) = write_tmp("");
        assert!(matches!(
            read_states(&path, 2).unwrap_err().kind,
            StatesErrorKind::Empty
        ));
        let (_d, path) = write_tmp("z0,z1\n");
        assert!(matches!(
            read_states(&path, 2).unwrap_err().kind,
            StatesErrorKind::NoStates
        ));
    }

    #[test]
    fn missing_file_says_how_to_make_one() {
        let msg = read_states(Path::new("/no/such/states.csv"), 2)
            .unwrap_err()
            .to_string();
        assert!(
            msg.contains("/no/such/states.csv") && msg.contains("sample"),
            "{msg}"
        );
    }

    #[test]
    fn tolerates_spaces_bom_and_trailing_blank_line() {
        let (_d, path) = write_tmp("\u{feff}z0, z1\n 1.5 , -2e-3\n\n");
        let set = read_states(&path, 2).unwrap();
        assert_eq!(set.to_rows(), vec![vec![1.5, -2e-3]]);
    }

    #[test]
    fn streamed_states_are_the_read_and_sampled_ones() {
        let set = sample_states(&[1.0, -2.0, 0.0], &[0.1, 0.5, 0.0], 50, 9).unwrap();
        let mut sampler = StateSampler::new(&[1.0, -2.0, 0.0], &[0.1, 0.5, 0.0], 50, 9).unwrap();
        let mut z = [0.0; 3];
        for expected in set.iter() {
            assert!(sampler.next_into(&mut z));
            assert_eq!(&z[..], expected);
        }
        assert!(!sampler.next_into(&mut z), "exactly `count` states");
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("s.csv");
        write_states(&path, &set).unwrap();
        assert_eq!(count_states(&path, 3).unwrap(), 50);
        let mut rows = StateRows::open(&path, Some(3)).unwrap();
        for expected in set.iter() {
            assert!(rows.next_into(&mut z).unwrap());
            assert_eq!(&z[..], expected);
        }
        assert!(!rows.next_into(&mut z).unwrap());
        // The errors are read_states's, with the line.
        let (_d, bad) = write_tmp("z0,z1\n1,2\n3,x\n");
        let msg = count_states(&bad, 2).unwrap_err().to_string();
        assert!(msg.contains("line 3 (state 2), column 2 (z1)"), "{msg}");
        let (_d, empty) = write_tmp("z0,z1\n\n");
        assert!(matches!(
            count_states(&empty, 2).unwrap_err().kind,
            StatesErrorKind::NoStates
        ));
    }

    /// The bytes this process has read so far (`rchar` of /proc/self/io).
    fn bytes_read() -> u64 {
        std::fs::read_to_string("/proc/self/io")
            .unwrap()
            .lines()
            .find_map(|l| l.strip_prefix("rchar: "))
            .unwrap()
            .parse()
            .unwrap()
    }

    /// Issue 25 item 15: a states file was read whole before its header was checked
    /// (`eval` held 1.2 GB for a 200 MB file it refused at its header). The header is
    /// checked first now: of a 32 MB file with a wrong header, almost nothing is read.
    #[test]
    fn item_15_a_states_header_is_checked_before_its_rows() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("wide.csv");
        let mut text = String::from("z0,z1,z2\n");
        let row = "0.125,0.25,0.5\n";
        while text.len() < 32 << 20 {
            text.push_str(row);
        }
        std::fs::write(&path, &text).unwrap();
        drop(text);
        let before = bytes_read();
        let e = read_states(&path, 12).unwrap_err();
        let read = bytes_read() - before;
        assert!(e.to_string().contains("z"), "{e}");
        assert!(read < 4 << 20, "{read} bytes read to refuse the header");
    }

    #[test]
    fn state_set_accessors() {
        let set = StateSet::from_rows(2, &[vec![1.0, 2.0], vec![3.0, 4.0]]).unwrap();
        assert_eq!(set.len(), 2);
        assert_eq!(set.get(1), Some(&[3.0, 4.0][..]));
        assert_eq!(set.get(2), None);
        // Issue 25 (found by the command-line fuzz test): `pil --index 2⁶⁴−1` panicked.
        assert_eq!(set.get(usize::MAX), None);
        assert_eq!(set.get(usize::MAX / 2), None);
        assert_eq!(set.as_flat(), &[1.0, 2.0, 3.0, 4.0]);
        assert!(StateSet::from_rows(2, &[vec![1.0]]).is_none());
        assert!(StateSet::from_flat(3, vec![0.0; 4]).is_none());
    }
}

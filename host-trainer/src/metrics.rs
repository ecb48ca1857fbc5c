//! Per-epoch metrics (`DIR/metrics.csv`), the run summary (`DIR/summary.json`) and the
//! layout of a run directory.
//!
//! The trainer keeps every [`EpochMetrics`] row in memory (they are also part of the
//! checkpoint) and rewrites `metrics.csv` in full, atomically, after each epoch: the file
//! on disk is therefore always a complete, parseable CSV, even after a crash, and after a
//! resume it continues seamlessly from the checkpointed rows.
//!
//! Numbers are written in Rust's shortest round-trip form (`{:?}`: `0.001`, `1e-8`,
//! `NaN`, `inf`), so reading the CSV back gives the exact f64 values. An optional value
//! that was not measured is an empty cell.

use std::fs;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};

use host_support::atomic::{write_atomic, write_json_atomic, WriteError};
use host_support::float_serde;

/// File name of the checkpoint inside a run directory.
pub const CHECKPOINT_FILE: &str = "checkpoint.json";

/// A `metrics.csv` that cannot be read back: where, and what is wrong.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{}: {msg}", path.display())]
pub struct MetricsFileError {
    /// The file.
    pub path: PathBuf,
    /// What is wrong with it (line, column) and what to do.
    pub msg: String,
}

/// File name of the per-epoch metrics inside a run directory.
pub const METRICS_FILE: &str = "metrics.csv";
/// File name of the run summary inside a run directory.
pub const SUMMARY_FILE: &str = "summary.json";
/// File name of the trained weights (host-side JSON) inside a run directory.
pub const WEIGHTS_FILE: &str = "weights.json";
/// File name of the exported controller blob inside a run directory.
pub const BLOB_FILE: &str = "controller.blob";
/// Sub-directory of a run directory that holds the figures.
pub const FIGURES_DIR: &str = "figures";
/// File name of the four-panel loss figure inside [`FIGURES_DIR`].
pub const LOSS_FIGURE_FILE: &str = "loss.png";

/// Version of the summary layout.
pub const SUMMARY_FORMAT_VERSION: u32 = 1;

/// The columns of `metrics.csv`, in order. They are the field names of [`EpochMetrics`].
pub const METRICS_COLUMNS: [&str; 12] = [
    "epoch",
    "train_loss",
    "val_loss",
    "lr",
    "wall_time_s",
    "work_units",
    "network_passes",
    "peak_heap_bytes",
    "fp_iters_mean",
    "fp_iters_max",
    "max_iter_hits",
    "cosine_jfb_implicit",
];

/// What one epoch of training measured. Counters marked cumulative include all earlier
/// epochs (also those before a resume).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// Epoch number, starting at 1.
    pub epoch: u64,
    /// Training loss (mean trajectory cost over the training set) of this epoch.
    #[serde(with = "float_serde")]
    pub train_loss: f64,
    /// Mean trajectory cost over the validation set, with the parameters after this epoch.
    #[serde(with = "float_serde")]
    pub val_loss: f64,
    /// Learning rate used in this epoch's update.
    #[serde(with = "float_serde")]
    pub lr: f64,
    /// Cumulative training wall time at the end of this epoch, in seconds.
    #[serde(with = "float_serde")]
    pub wall_time_s: f64,
    /// Cumulative work units (vector-Jacobian products through one application of T).
    pub work_units: u64,
    /// Cumulative network passes.
    pub network_passes: u64,
    /// Peak heap in use during this epoch, in bytes (0 when the counting allocator is not
    /// installed).
    pub peak_heap_bytes: u64,
    /// Mean number of fixed-point iterations per (sample, step) in this epoch.
    #[serde(with = "float_serde")]
    pub fp_iters_mean: f64,
    /// Largest number of fixed-point iterations of any (sample, step) in this epoch.
    pub fp_iters_max: u64,
    /// Number of (sample, step) solves that stopped at `max_iter` without converging.
    pub max_iter_hits: u64,
    /// Cosine between the JFB and the implicit gradient, on epochs where it was measured
    /// (`--cosine-every`); empty otherwise.
    #[serde(with = "float_serde::option")]
    pub cosine_jfb_implicit: Option<f64>,
}

/// Shortest exact text for an f64 (`0.001`, `1e-8`, `NaN`, `inf`): Rust's `Debug` form,
/// which switches to exponent notation for very small and very large magnitudes where
/// `Display` would print hundreds of digits.
pub fn format_f64(v: f64) -> String {
    format!("{v:?}")
}

impl EpochMetrics {
    /// The row as CSV cells, in [`METRICS_COLUMNS`] order.
    pub fn to_record(&self) -> [String; 12] {
        [
            self.epoch.to_string(),
            format_f64(self.train_loss),
            format_f64(self.val_loss),
            format_f64(self.lr),
            format_f64(self.wall_time_s),
            self.work_units.to_string(),
            self.network_passes.to_string(),
            self.peak_heap_bytes.to_string(),
            format_f64(self.fp_iters_mean),
            self.fp_iters_max.to_string(),
            self.max_iter_hits.to_string(),
            self.cosine_jfb_implicit.map(format_f64).unwrap_or_default(),
        ]
    }
}

/// The complete `metrics.csv` content for `rows`: the header line, then one line per row.
pub fn metrics_csv(rows: &[EpochMetrics]) -> Vec<u8> {
    let mut out = METRICS_COLUMNS.join(",");
    out.push('\n');
    let mut out = out.into_bytes();
    for row in rows {
        push_line(&mut out, row);
    }
    out
}

/// Appends `row`'s CSV line. No cell can contain a comma, quote or newline (numbers
/// only), so joining is a valid CSV encoding.
fn push_line(out: &mut Vec<u8>, row: &EpochMetrics) {
    out.extend_from_slice(row.to_record().join(",").as_bytes());
    out.push(b'\n');
}

/// `dir/metrics.csv` kept encoded in memory while a run appends to it: each epoch adds
/// its line to the buffer and rewrites the file atomically from it. Encoding every row
/// again each epoch, as [`write_metrics_csv`] does, made the per-epoch write grow with the
/// run (about 1 ms per epoch by epoch 800, 1 % of a 5-bicycle run).
pub struct MetricsCsv {
    path: PathBuf,
    text: Vec<u8>,
}

impl MetricsCsv {
    /// The file of `dir`, starting with `rows` (a resumed run's).
    pub fn new(dir: &Path, rows: &[EpochMetrics]) -> Self {
        Self {
            path: dir.join(METRICS_FILE),
            text: metrics_csv(rows),
        }
    }

    /// Appends `row` and rewrites the file; the same bytes as [`metrics_csv`] of all rows.
    pub fn push(&mut self, row: &EpochMetrics) -> Result<&Path, WriteError> {
        push_line(&mut self.text, row);
        write_atomic(&self.path, &self.text)?;
        Ok(&self.path)
    }
}

/// Rewrites `dir/metrics.csv` atomically from all rows so far and returns its path.
pub fn write_metrics_csv(dir: &Path, rows: &[EpochMetrics]) -> Result<PathBuf, WriteError> {
    let path = dir.join(METRICS_FILE);
    write_atomic(&path, &metrics_csv(rows))?;
    Ok(path)
}

/// Reads a `metrics.csv` written by [`write_metrics_csv`] (for example to compare runs in
/// a figure). Errors name the file, line and column.
pub fn read_metrics_csv(path: &Path) -> Result<Vec<EpochMetrics>, MetricsFileError> {
    let bad = |msg: String| MetricsFileError {
        path: path.to_path_buf(),
        msg,
    };
    let text = fs::read_to_string(path).map_err(|e| {
        bad(format!(
            "cannot read the metrics file: {e}; pass the metrics.csv of a training run"
        ))
    })?;
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .from_reader(text.as_bytes());
    let header = reader
        .headers()
        .map_err(|e| bad(format!("cannot parse the header: {e}")))?
        .clone();
    if header.iter().collect::<Vec<_>>() != METRICS_COLUMNS {
        return Err(bad(format!(
            "the header is not that of a metrics file; expected `{}`",
            METRICS_COLUMNS.join(",")
        )));
    }
    let mut rows = Vec::new();
    for record in reader.records() {
        let record = record.map_err(|e| bad(format!("cannot parse: {e}")))?;
        let line = record.position().map_or(0, |p| p.line());
        if record.len() != METRICS_COLUMNS.len() {
            return Err(bad(format!(
                "line {line} has {} cells, expected {}",
                record.len(),
                METRICS_COLUMNS.len()
            )));
        }
        let cell = |i: usize| record.get(i).unwrap_or("").trim();
        let float = |i: usize| {
            cell(i).parse::<f64>().map_err(|_| {
                bad(format!(
                    "line {line}, column {} ({}): `{}` is not a number",
                    i + 1,
                    METRICS_COLUMNS[i],
                    cell(i)
                ))
            })
        };
        let int = |i: usize| {
            cell(i).parse::<u64>().map_err(|_| {
                bad(format!(
                    "line {line}, column {} ({}): `{}` is not a non-negative integer",
                    i + 1,
                    METRICS_COLUMNS[i],
                    cell(i)
                ))
            })
        };
        rows.push(EpochMetrics {
            epoch: int(0)?,
            train_loss: float(1)?,
            val_loss: float(2)?,
            lr: float(3)?,
            wall_time_s: float(4)?,
            work_units: int(5)?,
            network_passes: int(6)?,
            peak_heap_bytes: int(7)?,
            fp_iters_mean: float(8)?,
            fp_iters_max: int(9)?,
            max_iter_hits: int(10)?,
            cosine_jfb_implicit: if cell(11).is_empty() {
                None
            } else {
                Some(float(11)?)
            },
        });
    }
    Ok(rows)
}

/// Where a run put its outputs (recorded in the summary so that scripts need not guess).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct OutputPaths {
    /// The run directory (`--out`).
    pub dir: PathBuf,
    /// Per-epoch metrics.
    pub metrics_csv: PathBuf,
    /// This summary.
    pub summary_json: PathBuf,
    /// The trained weights (host JSON), if written.
    pub weights_json: Option<PathBuf>,
    /// The exported controller blob, if written.
    pub controller_blob: Option<PathBuf>,
    /// The four-panel loss figure, if drawn.
    pub loss_figure: Option<PathBuf>,
    /// The last checkpoint, if checkpoints were enabled.
    pub checkpoint: Option<PathBuf>,
}

impl OutputPaths {
    /// The standard layout of a run directory, with every optional output present:
    /// `DIR/metrics.csv`, `DIR/summary.json`, `DIR/weights.json`, `DIR/controller.blob`,
    /// `DIR/figures/loss.png`, `DIR/checkpoint.json`. Set an entry to `None` for an
    /// output that was not written.
    pub fn in_dir(dir: &Path) -> Self {
        Self {
            dir: dir.to_path_buf(),
            metrics_csv: dir.join(METRICS_FILE),
            summary_json: dir.join(SUMMARY_FILE),
            weights_json: Some(dir.join(WEIGHTS_FILE)),
            controller_blob: Some(dir.join(BLOB_FILE)),
            loss_figure: Some(dir.join(FIGURES_DIR).join(LOSS_FIGURE_FILE)),
            checkpoint: Some(dir.join(CHECKPOINT_FILE)),
        }
    }
}

/// The end-of-run summary written to `DIR/summary.json`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "C: Serialize", deserialize = "C: DeserializeOwned"))]
pub struct Summary<C> {
    /// Layout version, [`SUMMARY_FORMAT_VERSION`].
    pub format_version: u32,
    /// The fully resolved run configuration.
    pub config: C,
    /// Number of epochs completed.
    pub epochs_completed: u64,
    /// Epoch the run was resumed from, if it was resumed (the last one resumed from).
    pub resumed_from_epoch: Option<u64>,
    /// Training loss of the last epoch.
    #[serde(with = "float_serde::option")]
    pub final_train_loss: Option<f64>,
    /// Validation loss of the last epoch.
    #[serde(with = "float_serde::option")]
    pub final_val_loss: Option<f64>,
    /// Learning rate of the last epoch.
    #[serde(with = "float_serde::option")]
    pub final_lr: Option<f64>,
    /// Smallest (non-NaN) training loss and its epoch.
    #[serde(with = "float_serde::option")]
    pub best_train_loss: Option<f64>,
    /// Epoch of [`Summary::best_train_loss`].
    pub best_train_epoch: Option<u64>,
    /// Smallest (non-NaN) validation loss.
    #[serde(with = "float_serde::option")]
    pub best_val_loss: Option<f64>,
    /// Epoch of [`Summary::best_val_loss`].
    pub best_val_epoch: Option<u64>,
    /// Total training wall time, in seconds.
    #[serde(with = "float_serde")]
    pub total_wall_time_s: f64,
    /// Total work units.
    pub total_work_units: u64,
    /// Total network passes.
    pub total_network_passes: u64,
    /// Largest per-epoch peak heap, in bytes.
    pub peak_heap_bytes: u64,
    /// Largest fixed-point iteration count of any solve in the run.
    pub fp_iters_max: u64,
    /// Total number of solves that stopped at `max_iter`.
    pub max_iter_hits: u64,
    /// Where the outputs are.
    pub outputs: OutputPaths,
}

/// The smallest non-NaN value of `f` over `rows`, with its epoch; the earliest on ties.
fn best_of(rows: &[EpochMetrics], f: impl Fn(&EpochMetrics) -> f64) -> (Option<f64>, Option<u64>) {
    let mut best: Option<(f64, u64)> = None;
    for row in rows {
        let v = f(row);
        if v.is_nan() {
            continue;
        }
        if best.is_none_or(|(b, _)| v < b) {
            best = Some((v, row.epoch));
        }
    }
    (best.map(|b| b.0), best.map(|b| b.1))
}

impl<C: Serialize + DeserializeOwned> Summary<C> {
    /// Summarizes the metrics rows of a run (cumulative counters from the last row, peaks
    /// and bests over all rows).
    pub fn from_rows(
        config: C,
        rows: &[EpochMetrics],
        resumed_from_epoch: Option<u64>,
        outputs: OutputPaths,
    ) -> Self {
        let last = rows.last();
        let (best_train_loss, best_train_epoch) = best_of(rows, |r| r.train_loss);
        let (best_val_loss, best_val_epoch) = best_of(rows, |r| r.val_loss);
        Self {
            format_version: SUMMARY_FORMAT_VERSION,
            config,
            epochs_completed: last.map_or(0, |r| r.epoch),
            resumed_from_epoch,
            final_train_loss: last.map(|r| r.train_loss),
            final_val_loss: last.map(|r| r.val_loss),
            final_lr: last.map(|r| r.lr),
            best_train_loss,
            best_train_epoch,
            best_val_loss,
            best_val_epoch,
            total_wall_time_s: last.map_or(0.0, |r| r.wall_time_s),
            total_work_units: last.map_or(0, |r| r.work_units),
            total_network_passes: last.map_or(0, |r| r.network_passes),
            peak_heap_bytes: rows.iter().map(|r| r.peak_heap_bytes).max().unwrap_or(0),
            fp_iters_max: rows.iter().map(|r| r.fp_iters_max).max().unwrap_or(0),
            max_iter_hits: rows.iter().map(|r| r.max_iter_hits).sum(),
            outputs,
        }
    }

    /// Writes the summary atomically to `dir/summary.json` (pretty JSON) and returns the
    /// path.
    pub fn write(&self, dir: &Path) -> Result<PathBuf, WriteError> {
        let path = dir.join(SUMMARY_FILE);
        write_json_atomic(&path, self)?;
        Ok(path)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u64, train: f64, val: f64) -> EpochMetrics {
        EpochMetrics {
            epoch,
            train_loss: train,
            val_loss: val,
            lr: 1e-3,
            wall_time_s: 0.25 * epoch as f64,
            work_units: 12_500 * epoch,
            network_passes: 750 * epoch,
            peak_heap_bytes: 1_000_000 + 10 * epoch,
            fp_iters_mean: 7.5,
            fp_iters_max: 20 + epoch,
            max_iter_hits: epoch % 2,
            cosine_jfb_implicit: (epoch == 2).then_some(0.875),
        }
    }

    #[test]
    fn csv_has_the_documented_header_and_empty_optional_cells() {
        let text = String::from_utf8(metrics_csv(&[row(1, 3.0, 3.5), row(2, 2.0, 1e-8)])).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(
            lines[0],
            "epoch,train_loss,val_loss,lr,wall_time_s,work_units,network_passes,peak_heap_bytes,fp_iters_mean,fp_iters_max,max_iter_hits,cosine_jfb_implicit"
        );
        assert_eq!(lines[1], "1,3.0,3.5,0.001,0.25,12500,750,1000010,7.5,21,1,");
        assert_eq!(
            lines[2],
            "2,2.0,1e-8,0.001,0.5,25000,1500,1000020,7.5,22,0,0.875"
        );
        assert_eq!(lines.len(), 3);
    }

    #[test]
    fn csv_round_trips_through_the_reader() {
        let dir = tempfile::tempdir().unwrap();
        let rows = vec![
            row(1, 1.0 / 3.0, f64::NAN),
            row(2, 0.1, 2.0e300),
            row(3, 1e-320, 0.5),
        ];
        let path = write_metrics_csv(dir.path(), &rows).unwrap();
        assert_eq!(path, dir.path().join("metrics.csv"));
        let back = read_metrics_csv(&path).unwrap();
        assert_eq!(back.len(), 3);
        assert_eq!(back[0].train_loss.to_bits(), (1.0f64 / 3.0).to_bits());
        assert!(back[0].val_loss.is_nan());
        assert_eq!(back[1], rows[1]);
        assert_eq!(back[2], rows[2]);
    }

    #[test]
    fn rewriting_keeps_a_complete_file() {
        let dir = tempfile::tempdir().unwrap();
        let mut rows = Vec::new();
        for e in 1..=5 {
            rows.push(row(e, 1.0 / e as f64, 1.0));
            let path = write_metrics_csv(dir.path(), &rows).unwrap();
            assert_eq!(read_metrics_csv(&path).unwrap().len(), e as usize);
        }
    }

    /// The appended file against literal bytes (written out by hand from the rows), not
    /// against [`metrics_csv`]: both share `push_line`, so comparing them with each other
    /// could not see an encoding fault they share.
    #[test]
    fn appending_writes_the_expected_bytes_and_those_of_rewriting() {
        let dir = tempfile::tempdir().unwrap();
        let mut rows = vec![row(1, 2.0, f64::NAN)];
        let mut csv = MetricsCsv::new(dir.path(), &rows);
        let mut want = String::from(
            "epoch,train_loss,val_loss,lr,wall_time_s,work_units,network_passes,peak_heap_bytes,fp_iters_mean,fp_iters_max,max_iter_hits,cosine_jfb_implicit\n\
             1,2.0,NaN,0.001,0.25,12500,750,1000010,7.5,21,1,\n",
        );
        let lines = [
            "2,0.5,1.0,0.001,0.5,25000,1500,1000020,7.5,22,0,0.875\n",
            "3,0.3333333333333333,1.0,0.001,0.75,37500,2250,1000030,7.5,23,1,\n",
            "4,0.25,1.0,0.001,1.0,50000,3000,1000040,7.5,24,0,\n",
        ];
        for (e, line) in (2..=4).zip(lines) {
            let r = row(e, 1.0 / e as f64, 1.0);
            rows.push(r.clone());
            let path = csv.push(&r).unwrap().to_path_buf();
            want.push_str(line);
            let got = std::fs::read(&path).unwrap();
            assert_eq!(String::from_utf8_lossy(&got), want, "after epoch {e}");
            assert_eq!(got, metrics_csv(&rows), "rewriting after epoch {e}");
        }
        // And the reader gets the rows back.
        let back = read_metrics_csv(&dir.path().join(METRICS_FILE)).unwrap();
        assert_eq!(back[1..], rows[1..]);
        assert!(back[0].val_loss.is_nan());
    }

    #[test]
    fn reader_reports_line_and_column() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("metrics.csv");
        let mut text = String::from_utf8(metrics_csv(&[row(1, 1.0, 1.0)])).unwrap();
        text.push_str("2,abc,1,1,1,1,1,1,1,1,1,\n");
        fs::write(&path, text).unwrap();
        let msg = read_metrics_csv(&path).unwrap_err().to_string();
        assert!(msg.contains("line 3, column 2 (train_loss)"), "{msg}");
    }

    #[test]
    fn summary_takes_totals_from_the_last_row_and_bests_over_all() {
        let rows = vec![row(1, 3.0, 4.0), row(2, f64::NAN, 1.5), row(3, 2.0, 2.5)];
        let dir = tempfile::tempdir().unwrap();
        let s = Summary::from_rows(
            serde_json::json!({"lr": 0.001}),
            &rows,
            Some(1),
            OutputPaths::in_dir(dir.path()),
        );
        assert_eq!(s.epochs_completed, 3);
        assert_eq!(s.final_train_loss, Some(2.0));
        assert_eq!(
            (s.best_train_loss, s.best_train_epoch),
            (Some(2.0), Some(3))
        );
        assert_eq!((s.best_val_loss, s.best_val_epoch), (Some(1.5), Some(2)));
        assert_eq!(s.total_work_units, 37_500);
        assert_eq!(s.peak_heap_bytes, 1_000_030);
        assert_eq!(s.max_iter_hits, 2);
        assert_eq!(s.fp_iters_max, 23);
        let path = s.write(dir.path()).unwrap();
        let back: Summary<serde_json::Value> =
            serde_json::from_slice(&fs::read(&path).unwrap()).unwrap();
        assert_eq!(back, s);
        assert_eq!(
            back.outputs.loss_figure,
            Some(dir.path().join("figures/loss.png"))
        );
    }

    #[test]
    fn empty_run_summary_has_no_losses() {
        let s = Summary::from_rows(
            serde_json::Value::Null,
            &[],
            None,
            OutputPaths::in_dir(Path::new("run")),
        );
        assert_eq!(s.epochs_completed, 0);
        assert_eq!(s.final_train_loss, None);
        assert_eq!(s.best_val_loss, None);
    }
}

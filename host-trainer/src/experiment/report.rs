//! What the studies report: spreads over seeds and the bands of the figures, the
//! per-run numbers of the tables, and the records and writers of `results.json` and
//! `results.md`.
//!
//! # Key order of `results.json`
//!
//! The result files were first written with `serde_json::json!`, which (serde_json
//! without its `preserve_order` feature) sorts the keys of every object. The typed
//! records that replaced it declare their fields in alphabetical order, and
//! [`RunStatus`](super::runs::RunStatus) writes its tag among its fields in the same
//! order, so that the files keep their key order and old and new results diff cleanly.

use std::path::Path;

use serde::Serialize;

use super::ExperimentArgs;
use crate::config::TrainConfig;
use crate::error::Error;
use crate::metrics::EpochMetrics;
use host_support::atomic::{write_atomic, write_json_atomic};
use host_support::figure::BandSeries;

// ---------------------------------------------------------------------------------------
// Aggregation
// ---------------------------------------------------------------------------------------

/// Mean, minimum and maximum of some values (NaN-free input); the fields in
/// alphabetical order, as `results.json` has them (module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Spread {
    /// Maximum.
    pub max: f64,
    /// Mean.
    pub mean: f64,
    /// Minimum.
    pub min: f64,
}

impl Spread {
    /// Of the finite values in `v`; `None` when there are none.
    pub fn of(v: impl IntoIterator<Item = f64>) -> Option<Self> {
        let v: Vec<f64> = v.into_iter().filter(|x| x.is_finite()).collect();
        if v.is_empty() {
            return None;
        }
        Some(Self {
            mean: v.iter().sum::<f64>() / v.len() as f64,
            min: v.iter().copied().fold(f64::INFINITY, f64::min),
            max: v.iter().copied().fold(f64::NEG_INFINITY, f64::max),
        })
    }

    /// Half the range, (max − min)/2.
    pub fn half_range(&self) -> f64 {
        (self.max - self.min) / 2.0
    }

    /// `mean ± half range` with `digits` significant-ish decimals.
    pub(super) fn show(&self, digits: usize) -> String {
        format!(
            "{:.*} ± {:.*}",
            digits,
            self.mean,
            digits,
            self.half_range()
        )
    }
}

pub(super) fn show_opt(s: Option<Spread>, digits: usize) -> String {
    s.map_or("–".to_owned(), |s| s.show(digits))
}

/// Mean curve with min–max band over runs, aligned by epoch (row index); points where any
/// run's y is not finite are left out, x is the mean over runs.
pub fn band_over_runs(
    name: &str,
    runs: &[&[EpochMetrics]],
    x: impl Fn(&EpochMetrics) -> f64,
    y: impl Fn(&EpochMetrics) -> f64,
) -> BandSeries {
    let len = runs.iter().map(|r| r.len()).min().unwrap_or(0);
    let mut s = BandSeries {
        name: name.to_owned(),
        x: Vec::new(),
        mean: Vec::new(),
        min: Vec::new(),
        max: Vec::new(),
    };
    if runs.is_empty() {
        return s;
    }
    for i in 0..len {
        let ys: Vec<f64> = runs.iter().map(|r| y(&r[i])).collect();
        if !ys.iter().all(|v| v.is_finite()) {
            continue;
        }
        let xs = runs.iter().map(|r| x(&r[i])).sum::<f64>() / runs.len() as f64;
        if let Some(sp) = Spread::of(ys) {
            s.x.push(xs);
            s.mean.push(sp.mean);
            s.min.push(sp.min);
            s.max.push(sp.max);
        }
    }
    s
}

/// Median of the per-epoch wall-time increments (seconds per epoch without the
/// validation epochs' extra cost dominating).
pub fn seconds_per_epoch(rows: &[EpochMetrics]) -> f64 {
    let mut d: Vec<f64> = rows
        .windows(2)
        .map(|w| w[1].wall_time_s - w[0].wall_time_s)
        .collect();
    if let Some(first) = rows.first() {
        d.push(first.wall_time_s);
    }
    if d.is_empty() {
        return f64::NAN;
    }
    d.sort_by(|a, b| a.total_cmp(b));
    d[d.len() / 2]
}

pub(super) fn final_val(rows: &[EpochMetrics]) -> f64 {
    rows.iter()
        .rev()
        .find(|r| r.val_loss.is_finite())
        .map_or(f64::NAN, |r| r.val_loss)
}

pub(super) fn mean_fp_iters(rows: &[EpochMetrics]) -> f64 {
    if rows.is_empty() {
        return f64::NAN;
    }
    rows.iter().map(|r| r.fp_iters_mean).sum::<f64>() / rows.len() as f64
}

/// The machine, for the results: logical CPUs and the CPU model.
pub fn machine_description() -> Machine {
    let cpus = std::thread::available_parallelism().map_or(0, |n| n.get());
    let model = std::fs::read_to_string("/proc/cpuinfo")
        .ok()
        .and_then(|t| {
            t.lines()
                .find(|l| l.starts_with("model name"))
                .and_then(|l| l.split(':').nth(1))
                .map(|s| s.trim().to_owned())
        })
        .unwrap_or_else(|| "unknown".to_owned());
    Machine {
        cpu_model: model,
        logical_cpus: cpus,
    }
}

// ---------------------------------------------------------------------------------------
// Records and writers of the results
// ---------------------------------------------------------------------------------------

/// The training budget of a study's runs, as `results.json` records it (fields in
/// alphabetical order: see the module documentation).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Budget {
    /// Training-set size.
    pub batch: usize,
    /// Epochs per run.
    pub epochs: u64,
    /// Time steps of the horizon.
    pub nt: usize,
    /// Whether this is the `--smoke` budget (not a result).
    pub smoke: bool,
    /// Worker threads (0 = one per CPU core).
    pub threads: usize,
    /// The validation set is scored every this many epochs.
    pub val_every: u64,
    /// Validation-set size.
    pub val_size: usize,
    /// Hidden width of the value network.
    pub width: usize,
}

impl Budget {
    /// The budget of the runs configured like `example`.
    pub fn of(args: &ExperimentArgs, example: &TrainConfig) -> Self {
        Self {
            batch: example.training.batch,
            epochs: example.training.epochs,
            nt: example.problem.nt(),
            smoke: args.smoke,
            threads: args.threads,
            val_every: example.training.val_every,
            val_size: example.training.val_size,
            width: example.network.width,
        }
    }

    /// The budget sentence of `results.md`.
    pub fn markdown(&self) -> String {
        format!(
            "Budget: {} epochs, batch {}, validation set {} (scored every {} epochs), width {}, nt {}{}.",
            self.epochs, self.batch, self.val_size, self.val_every, self.width, self.nt,
            if self.smoke {
                " — **smoke budget** (not a result)"
            } else {
                ""
            }
        )
    }
}

/// The machine the results were measured on (fields in alphabetical order).
#[derive(Clone, Debug, PartialEq, Eq, Serialize)]
pub struct Machine {
    /// The CPU model of `/proc/cpuinfo`, or `unknown`.
    pub cpu_model: String,
    /// Logical CPUs available to the process (0 if unknown).
    pub logical_cpus: usize,
}

/// Writes a study's `results.json` and `results.md` into `out`.
pub(super) fn write_results<T: Serialize>(out: &Path, results: &T, md: &str) -> Result<(), Error> {
    write_json_atomic(&out.join("results.json"), results)?;
    write_atomic(&out.join("results.md"), md.as_bytes())?;
    Ok(())
}

#[cfg(test)]
pub(super) mod tests {
    use super::*;
    use crate::config::GradMode;
    use crate::experiment::runs::{run_config, ExperimentProblem};
    use crate::experiment::tests::default_args;
    use crate::experiment::ExperimentKind;

    fn row(epoch: u64, val: f64, wall: f64) -> EpochMetrics {
        EpochMetrics {
            epoch,
            train_loss: val,
            val_loss: val,
            lr: 1e-3,
            wall_time_s: wall,
            work_units: 10 * epoch,
            network_passes: 0,
            peak_heap_bytes: 1 << 20,
            fp_iters_mean: 3.0,
            fp_iters_max: 5,
            max_iter_hits: 0,
            cosine_jfb_implicit: None,
        }
    }

    #[test]
    fn bands_align_by_epoch_and_skip_missing_values() {
        let a = vec![row(1, 2.0, 1.0), row(2, f64::NAN, 2.0), row(3, 1.0, 3.0)];
        let b = vec![row(1, 4.0, 3.0), row(2, 3.0, 4.0), row(3, 3.0, 5.0)];
        let s = band_over_runs("x", &[&a, &b], |r| r.wall_time_s, |r| r.val_loss);
        assert_eq!(s.x, vec![2.0, 4.0]);
        assert_eq!(s.mean, vec![3.0, 2.0]);
        assert_eq!(s.min, vec![2.0, 1.0]);
        assert_eq!(s.max, vec![4.0, 3.0]);
    }

    #[test]
    fn seconds_per_epoch_is_the_median_increment() {
        let r = vec![row(1, 1.0, 1.0), row(2, 1.0, 2.0), row(3, 1.0, 7.0)];
        assert_eq!(seconds_per_epoch(&r), 1.0);
    }

    /// `to_value` goes through serde_json's sorted map: equal text means sorted keys.
    pub(crate) fn assert_sorted_keys<T: Serialize>(record: &T) {
        let direct = serde_json::to_string(record).unwrap();
        let sorted = serde_json::to_string(&serde_json::to_value(record).unwrap()).unwrap();
        assert_eq!(direct, sorted);
    }

    /// A budget for the studies' record tests.
    pub(crate) fn sample_budget() -> Budget {
        Budget {
            batch: 4,
            epochs: 3,
            nt: 10,
            smoke: true,
            threads: 0,
            val_every: 1,
            val_size: 4,
            width: 8,
        }
    }

    #[test]
    fn records_serialise_with_sorted_keys() {
        let args = default_args(ExperimentKind::Bicycles5);
        let config = run_config(
            ExperimentProblem::Bicycles(5),
            GradMode::Jfb,
            0,
            &args,
            None,
            None,
        )
        .unwrap();
        assert_sorted_keys(&Budget::of(&args, &config));
        assert_sorted_keys(&machine_description());
        assert_sorted_keys(&Spread::of([1.0, 2.0]));
    }
}

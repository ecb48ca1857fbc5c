//! Simulation outputs: the aggregate `report.json`, `per_state.csv` and
//! `trajectories.csv`, all written atomically.

use std::path::Path;

use controller_core::blob::BlobHeader;
use controller_core::fixed_point::Method;
use host_trainer::atomic::{write_atomic, write_json_atomic, WriteError};
use serde::Serialize;

use crate::scenario::Scenario;
use crate::sim::{StateResult, Trajectory};

/// Mean, median, min and max of a set of values (non-finite values counted apart).
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct Stats {
    /// Mean of the finite values.
    pub mean: f64,
    /// Median of the finite values.
    pub median: f64,
    /// Smallest finite value.
    pub min: f64,
    /// Largest finite value.
    pub max: f64,
    /// How many values were not finite.
    pub non_finite: usize,
}

impl Stats {
    /// Statistics of `values` (NaN fields when none is finite).
    pub fn of(values: impl IntoIterator<Item = f64>) -> Self {
        let mut v: Vec<f64> = Vec::new();
        let mut non_finite = 0;
        for x in values {
            if x.is_finite() {
                v.push(x);
            } else {
                non_finite += 1;
            }
        }
        v.sort_by(f64::total_cmp);
        let n = v.len();
        let median = match n {
            0 => f64::NAN,
            _ if n % 2 == 1 => v[n / 2],
            _ => 0.5 * (v[n / 2 - 1] + v[n / 2]),
        };
        Self {
            mean: if n == 0 {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / n as f64
            },
            median,
            min: v.first().copied().unwrap_or(f64::NAN),
            max: v.last().copied().unwrap_or(f64::NAN),
            non_finite,
        }
    }
}

/// The aggregate of one simulation run (`report.json`).
#[derive(Clone, Debug, Serialize)]
pub struct Report {
    /// The blob simulated.
    pub blob: String,
    /// Its header.
    pub header: BlobHeader,
    /// The scenario.
    pub scenario: Scenario,
    /// The iteration of the controller's fixed-point solve.
    pub solver: Method,
    /// Number of initial states.
    pub states: usize,
    /// Closed-loop cost J.
    pub cost: Stats,
    /// Final distance to the target.
    pub target_error: Stats,
    /// Bicycles: smallest pairwise distance per trajectory.
    pub min_pairwise_distance: Option<Stats>,
    /// Mean fixed-point iterations per step, over states.
    pub iterations_mean: f64,
    /// Largest fixed-point iteration count of any step.
    pub iterations_max: u32,
    /// Steps that hit max_iter, over all states.
    pub max_iter_steps: u64,
    /// Steps with a non-finite solve, over all states.
    pub non_finite_steps: u64,
    /// Mean share of steps with a control on an actuator limit.
    pub active_bound_share: f64,
    /// Controller latency per step on this host, nanoseconds.
    pub latency_ns: LatencyStats,
    /// Trajectories that stayed finite.
    pub finite_trajectories: usize,
}

/// Per-step controller latency.
#[derive(Clone, Copy, Debug, PartialEq, Serialize)]
pub struct LatencyStats {
    /// Median.
    pub median: u64,
    /// 99th percentile.
    pub p99: u64,
    /// Maximum.
    pub max: u64,
}

impl LatencyStats {
    /// From all steps' latencies.
    pub fn of(mut ns: Vec<u64>) -> Self {
        ns.sort_unstable();
        let at = |q: f64| {
            ns.get(((ns.len() as f64 - 1.0) * q).round() as usize)
                .copied()
                .unwrap_or(0)
        };
        Self {
            median: at(0.5),
            p99: at(0.99),
            max: ns.last().copied().unwrap_or(0),
        }
    }
}

impl Report {
    /// Aggregates per-state results.
    pub fn new(
        blob: &Path,
        header: BlobHeader,
        scenario: Scenario,
        solver: Method,
        results: &[StateResult],
        trajectories: &[Trajectory],
    ) -> Self {
        let bicycles = results.iter().any(|r| r.min_pairwise_distance.is_some());
        Self {
            blob: blob.display().to_string(),
            header,
            scenario,
            solver,
            states: results.len(),
            cost: Stats::of(results.iter().map(|r| r.cost)),
            target_error: Stats::of(results.iter().map(|r| r.target_error)),
            min_pairwise_distance: bicycles
                .then(|| Stats::of(results.iter().filter_map(|r| r.min_pairwise_distance))),
            iterations_mean: results.iter().map(|r| r.iterations_mean).sum::<f64>()
                / results.len().max(1) as f64,
            iterations_max: results.iter().map(|r| r.iterations_max).max().unwrap_or(0),
            max_iter_steps: results.iter().map(|r| r.max_iter_steps as u64).sum(),
            non_finite_steps: results.iter().map(|r| r.non_finite_steps as u64).sum(),
            active_bound_share: results.iter().map(|r| r.active_bound_share).sum::<f64>()
                / results.len().max(1) as f64,
            latency_ns: LatencyStats::of(
                trajectories
                    .iter()
                    .flat_map(|t| t.latency_ns.iter().copied())
                    .collect(),
            ),
            finite_trajectories: results.iter().filter(|r| r.finite).count(),
        }
    }

    /// Writes `report.json` into `dir`.
    pub fn write(&self, dir: &Path) -> Result<(), WriteError> {
        write_json_atomic(&dir.join("report.json"), self)
    }
}

fn opt(x: Option<f64>) -> String {
    x.map(|v| format!("{v:?}")).unwrap_or_default()
}

/// `per_state.csv`: one row per initial state, in input order.
pub fn write_per_state(dir: &Path, results: &[StateResult]) -> Result<(), WriteError> {
    let mut s = String::from(
        "index,cost,target_error,min_pairwise_distance,iterations_mean,iterations_max,max_iter_steps,non_finite_steps,active_bound_share,finite\n",
    );
    for r in results {
        s.push_str(&format!(
            "{},{:?},{:?},{},{:?},{},{},{},{:?},{}\n",
            r.index,
            r.cost,
            r.target_error,
            opt(r.min_pairwise_distance),
            r.iterations_mean,
            r.iterations_max,
            r.max_iter_steps,
            r.non_finite_steps,
            r.active_bound_share,
            r.finite
        ));
    }
    write_atomic(&dir.join("per_state.csv"), s.as_bytes())
}

/// `trajectories.csv`: one row per (state, step) with t, z, the applied u (empty on
/// the final row) and the controller's iterations and status.
pub fn write_trajectories(dir: &Path, trajectories: &[Trajectory]) -> Result<(), WriteError> {
    let Some(first) = trajectories.first() else {
        return write_atomic(&dir.join("trajectories.csv"), b"state,step,t\n");
    };
    let n = first.states.first().map_or(0, Vec::len);
    let m = first.controls.first().map_or(0, Vec::len);
    let mut s = String::from("state,step,t");
    for i in 0..n {
        s.push_str(&format!(",z{i}"));
    }
    for j in 0..m {
        s.push_str(&format!(",u{j}"));
    }
    s.push_str(",iterations,termination,residual\n");
    for (idx, tr) in trajectories.iter().enumerate() {
        for (k, (t, z)) in tr.times.iter().zip(&tr.states).enumerate() {
            s.push_str(&format!("{idx},{k},{t:?}"));
            for x in z {
                s.push_str(&format!(",{x:?}"));
            }
            match (tr.controls.get(k), tr.info.get(k)) {
                (Some(u), Some(info)) => {
                    for x in u {
                        s.push_str(&format!(",{x:?}"));
                    }
                    s.push_str(&format!(
                        ",{},{:?},{:?}\n",
                        info.iterations, info.termination, info.residual
                    ));
                }
                _ => {
                    s.push_str(&",".repeat(m));
                    s.push_str(",,,\n");
                }
            }
        }
    }
    write_atomic(&dir.join("trajectories.csv"), s.as_bytes())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stats_handle_even_odd_and_non_finite() {
        let s = Stats::of([3.0, 1.0, f64::NAN, 2.0]);
        assert_eq!(
            (s.mean, s.median, s.min, s.max, s.non_finite),
            (2.0, 2.0, 1.0, 3.0, 1)
        );
        let s = Stats::of([4.0, 1.0, 2.0, 3.0]);
        assert_eq!(s.median, 2.5);
        assert!(Stats::of([f64::INFINITY]).mean.is_nan());
        let l = LatencyStats::of(vec![5, 1, 3, 2, 4]);
        assert_eq!((l.median, l.max), (3, 5));
    }
}

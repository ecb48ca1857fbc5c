//! Simulation outputs: the aggregate `report.json`, `per_state.csv` and
//! `trajectories.csv`, all written atomically.
//!
//! The outputs are streamed: [`Outputs`] writes each state's rows as soon as it is
//! simulated (into temporary files, renamed at the end), and [`Summary`] keeps of each
//! state only the values whose medians the report gives (16 or 24 bytes), so a
//! simulation's memory does not grow with its trajectories
//! ([`Summary::BYTES_PER_STATE`]).

use std::fmt::Write as _;
use std::path::Path;

use controller_core::blob::BlobHeader;
use controller_core::fixed_point::Method;
use host_support::atomic::{write_json_atomic, AtomicWriter, WriteError};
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
    /// From all steps' latencies (exact).
    pub fn of(ns: Vec<u64>) -> Self {
        let mut h = LatencyHistogram::new();
        ns.iter().for_each(|&x| h.record(x));
        h.stats()
    }
}

/// Per-step latencies in constant memory: exact below 2¹¹ ns, above that in 1024
/// logarithmic sub-buckets per power of two (a quantile is off by less than 0.1 %); the
/// maximum is exact.
#[derive(Clone, Debug)]
pub struct LatencyHistogram {
    counts: Vec<u64>,
    total: u64,
    max: u64,
}

impl LatencyHistogram {
    const EXACT_BITS: u32 = 11;
    const SUB_BITS: u32 = 10;

    /// An empty histogram (about 440 KB, whatever the number of steps).
    pub fn new() -> Self {
        let buckets = (1usize << Self::EXACT_BITS)
            + (64 - Self::EXACT_BITS as usize) * (1usize << Self::SUB_BITS);
        Self {
            counts: vec![0; buckets],
            total: 0,
            max: 0,
        }
    }

    fn bucket(ns: u64) -> usize {
        if ns < 1 << Self::EXACT_BITS {
            return ns as usize;
        }
        let octave = 63 - ns.leading_zeros(); // ≥ EXACT_BITS
        let sub = (ns >> (octave - Self::SUB_BITS)) & ((1 << Self::SUB_BITS) - 1);
        (1usize << Self::EXACT_BITS)
            + ((octave - Self::EXACT_BITS) as usize) * (1usize << Self::SUB_BITS)
            + sub as usize
    }

    /// The smallest latency of bucket `b`.
    fn lower(b: usize) -> u64 {
        let exact = 1usize << Self::EXACT_BITS;
        if b < exact {
            return b as u64;
        }
        let per = 1usize << Self::SUB_BITS;
        let octave = (b - exact) / per + Self::EXACT_BITS as usize;
        let sub = ((b - exact) % per) as u64;
        (1u64 << octave) | (sub << (octave - Self::SUB_BITS as usize))
    }

    /// Counts one step's latency.
    pub fn record(&mut self, ns: u64) {
        if let Some(c) = self.counts.get_mut(Self::bucket(ns)) {
            *c += 1;
        }
        self.total += 1;
        self.max = self.max.max(ns);
    }

    /// Median, 99th percentile (the nearest-rank value at (count − 1)·q, rounded, to
    /// within a bucket) and the exact maximum; zeros when empty.
    pub fn stats(&self) -> LatencyStats {
        let at = |q: f64| -> u64 {
            if self.total == 0 {
                return 0;
            }
            let rank = ((self.total as f64 - 1.0) * q).round() as u64;
            let mut seen = 0u64;
            for (b, &c) in self.counts.iter().enumerate() {
                seen += c;
                if seen > rank {
                    return Self::lower(b).min(self.max);
                }
            }
            self.max
        };
        LatencyStats {
            median: at(0.5),
            p99: at(0.99),
            max: self.max,
        }
    }
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        Self::new()
    }
}

/// What a streamed simulation keeps to build its [`Report`]: per state the cost, the
/// target error and (bicycles) the closest approach, whose medians the report gives;
/// everything else as sums and extremes.
#[derive(Clone, Debug, Default)]
pub struct Summary {
    costs: Vec<f64>,
    target_errors: Vec<f64>,
    min_distances: Vec<f64>,
    iterations_mean_sum: f64,
    iterations_max: u32,
    max_iter_steps: u64,
    non_finite_steps: u64,
    active_share_sum: f64,
    finite: usize,
    latency: LatencyHistogram,
}

impl Summary {
    /// Bytes a summary holds per state at most (three f64; the vectors may have up to
    /// twice the capacity they use).
    pub const BYTES_PER_STATE: u64 = 2 * 3 * 8;
    /// Bytes it holds whatever the number of states (the latency histogram).
    pub const FIXED_BYTES: u64 = 500_000;

    /// An empty summary.
    pub fn new() -> Self {
        Self::default()
    }

    /// Adds one simulated state.
    pub fn add(&mut self, trajectory: &Trajectory, r: &StateResult) {
        self.costs.push(r.cost);
        self.target_errors.push(r.target_error);
        if let Some(d) = r.min_pairwise_distance {
            self.min_distances.push(d);
        }
        self.iterations_mean_sum += r.iterations_mean;
        self.iterations_max = self.iterations_max.max(r.iterations_max);
        self.max_iter_steps += u64::from(r.max_iter_steps);
        self.non_finite_steps += u64::from(r.non_finite_steps);
        self.active_share_sum += r.active_bound_share;
        self.finite += usize::from(r.finite);
        trajectory
            .latency_ns
            .iter()
            .for_each(|&ns| self.latency.record(ns));
    }

    /// States added.
    pub fn states(&self) -> usize {
        self.costs.len()
    }
}

impl Report {
    /// Aggregates the per-state results of a summary.
    pub fn new(
        blob: &Path,
        header: BlobHeader,
        scenario: Scenario,
        solver: Method,
        summary: &Summary,
    ) -> Self {
        let states = summary.states();
        let count = states.max(1) as f64;
        let bicycles = !summary.min_distances.is_empty();
        Self {
            blob: blob.display().to_string(),
            header,
            scenario,
            solver,
            states,
            cost: Stats::of(summary.costs.iter().copied()),
            target_error: Stats::of(summary.target_errors.iter().copied()),
            min_pairwise_distance: bicycles
                .then(|| Stats::of(summary.min_distances.iter().copied())),
            iterations_mean: summary.iterations_mean_sum / count,
            iterations_max: summary.iterations_max,
            max_iter_steps: summary.max_iter_steps,
            non_finite_steps: summary.non_finite_steps,
            active_bound_share: summary.active_share_sum / count,
            latency_ns: summary.latency.stats(),
            finite_trajectories: summary.finite,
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

/// The header of `per_state.csv`.
pub const PER_STATE_HEADER: &str = "index,cost,target_error,min_pairwise_distance,iterations_mean,iterations_max,max_iter_steps,non_finite_steps,active_bound_share,finite\n";

/// One row of `per_state.csv`.
pub fn per_state_row(r: &StateResult) -> String {
    format!(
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
    )
}

/// The header of `trajectories.csv` for n states and m controls.
pub fn trajectories_header(n: usize, m: usize) -> String {
    let mut s = String::from("state,step,t");
    for i in 0..n {
        let _ = write!(s, ",z{i}");
    }
    for j in 0..m {
        let _ = write!(s, ",u{j}");
    }
    s.push_str(",iterations,termination,residual\n");
    s
}

/// The rows of one trajectory in `trajectories.csv` (m controls), appended to `s`: one
/// per step with t, z, the applied u and the controller's report, and a final row with
/// z_nt and empty control cells.
pub fn trajectory_rows(s: &mut String, state: usize, tr: &Trajectory, m: usize) {
    for (k, (t, z)) in tr.times.iter().zip(&tr.states).enumerate() {
        let _ = write!(s, "{state},{k},{t:?}");
        for x in z {
            let _ = write!(s, ",{x:?}");
        }
        match (tr.controls.get(k), tr.info.get(k)) {
            (Some(u), Some(info)) => {
                for x in u {
                    let _ = write!(s, ",{x:?}");
                }
                let _ = writeln!(
                    s,
                    ",{},{:?},{:?}",
                    info.iterations, info.termination, info.residual
                );
            }
            _ => {
                s.push_str(&",".repeat(m));
                s.push_str(",,,\n");
            }
        }
    }
}

/// `per_state.csv` and `trajectories.csv` of a simulation, written state by state as it
/// runs (into temporary files in the output directory) and published by
/// [`finish`](Self::finish); dropped unfinished, they leave the directory as it was.
#[derive(Debug)]
pub struct Outputs {
    per_state: AtomicWriter,
    trajectories: AtomicWriter,
    control_dim: usize,
    rows: String,
}

impl Outputs {
    /// Starts both files in `dir` for states of dimension n and controls of dimension m.
    pub fn create(dir: &Path, n: usize, m: usize) -> Result<Self, WriteError> {
        let mut per_state = AtomicWriter::create(&dir.join("per_state.csv"))?;
        per_state.write_all(PER_STATE_HEADER.as_bytes())?;
        let mut trajectories = AtomicWriter::create(&dir.join("trajectories.csv"))?;
        trajectories.write_all(trajectories_header(n, m).as_bytes())?;
        Ok(Self {
            per_state,
            trajectories,
            control_dim: m,
            rows: String::new(),
        })
    }

    /// Writes state `state`'s row and its trajectory's rows.
    pub fn add(
        &mut self,
        state: usize,
        tr: &Trajectory,
        r: &StateResult,
    ) -> Result<(), WriteError> {
        self.per_state.write_all(per_state_row(r).as_bytes())?;
        self.rows.clear();
        trajectory_rows(&mut self.rows, state, tr, self.control_dim);
        self.trajectories.write_all(self.rows.as_bytes())
    }

    /// Publishes both files.
    pub fn finish(self) -> Result<(), WriteError> {
        self.per_state.commit()?;
        self.trajectories.commit()
    }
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

    /// The histogram's quantiles are the exact ones below 2¹¹ ns and within 0.1 %
    /// above, and its maximum is exact.
    #[test]
    fn latency_histogram_is_exact_to_a_tenth_of_a_percent() {
        let exact = |mut v: Vec<u64>| {
            v.sort_unstable();
            let at = |q: f64| v[((v.len() as f64 - 1.0) * q).round() as usize];
            (at(0.5), at(0.99), *v.last().unwrap())
        };
        // Small values: exact.
        let small: Vec<u64> = (0..1000u64).map(|i| (i * 7919) % 2000).collect();
        let l = LatencyStats::of(small.clone());
        assert_eq!((l.median, l.p99, l.max), exact(small));
        // Microseconds to seconds, spread over many octaves.
        let mut x = 12_345u64;
        let wide: Vec<u64> = (0..5000)
            .map(|_| {
                x = x
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                3000 + (x >> 34)
            })
            .collect();
        let l = LatencyStats::of(wide.clone());
        let (median, p99, max) = exact(wide);
        assert_eq!(l.max, max);
        for (got, want) in [(l.median, median), (l.p99, p99)] {
            assert!(got <= want && want - got <= want / 1000, "{got} vs {want}");
        }
        assert_eq!(
            LatencyStats::of(Vec::new()),
            LatencyStats {
                median: 0,
                p99: 0,
                max: 0
            }
        );
        assert_eq!(LatencyStats::of(vec![u64::MAX]).max, u64::MAX);
    }
}

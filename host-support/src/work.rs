//! The work a process has done, counted in the units of controller-core's `limits`
//! (one scalar multiply-add or comparison; a transcendental counts `TRANSCENDENTAL_UNITS`).
//!
//! Why count: the command-line fuzz test (issue 25) bounds every run's *work*, not its
//! seconds, so that its bound holds on a loaded machine, under a coverage or sanitizer
//! build and on a slow CI runner alike, and still catches a flag that lets a tiny-budget
//! run do a day's work (`optimal --perturbed 100000` once ran for 22 minutes).
//!
//! What is charged: the loops whose length the user's flags and files set, each where
//! its length is known, with the cost model of `limits::work_bound`:
//!
//! | loop | charged |
//! |---|---|
//! | a network gradient column (∇_zφ of one state) | `network_units(shape)` |
//! | a second-order column (the reverse sweep's pass) | `network_units(shape)` |
//! | an evaluation of ∇_u𝓗 or its diagonal | `hamiltonian_evaluation_units(m)` |
//! | a solve's preparation and first evaluation | `n + 1` evaluations' worth |
//! | one step of an open-loop sweep (forward or adjoint) | an evaluation over n + m coordinates |
//!
//! The counter is one process-wide relaxed atomic, charged once per chunk of work (a
//! batch chunk's rollout, one open-loop sweep, one simulated state), so it costs nothing
//! measurable and changes no result. [`report`] writes the total to the file named by
//! [`REPORT_VAR`] when the harness sets it; the binaries call it on every exit.
//!
//! ```
//! use host_support::work;
//! let before = work::units();
//! work::charge(1_000);
//! assert!(work::units() >= before + 1_000);
//! ```

use std::sync::atomic::{AtomicU64, Ordering};

/// Work units charged so far by this process.
static UNITS: AtomicU64 = AtomicU64::new(0);

/// The environment variable that names the file [`report`] writes the total to (the
/// fuzz harness sets it; nobody else needs it).
pub const REPORT_VAR: &str = "CONTROLLER_WORK_REPORT";

/// Adds `units` to the process's count (saturating: a count that reaches `u64::MAX`
/// stays there, which any bound reads as "too much").
pub fn charge(units: u64) {
    let _ = UNITS.fetch_update(Ordering::Relaxed, Ordering::Relaxed, |u| {
        Some(u.saturating_add(units))
    });
}

/// The work units charged so far.
pub fn units() -> u64 {
    UNITS.load(Ordering::Relaxed)
}

/// The work of `solves` fixed-point solves that took `iterations` iterations and
/// `halvings` step halvings in all, for n states and m controls (the solve term of
/// `limits::work_bound`, with the counts that happened instead of the caps): every solve
/// prepares and evaluates ∇_u𝓗 once to start (n + 1 evaluations' worth), every
/// iteration at most twice, every halving once.
pub fn solves(n: usize, m: usize, solves: u64, iterations: u64, halvings: u64) -> u64 {
    let count = solves
        .saturating_mul(n as u64 + 1)
        .saturating_add(iterations.saturating_mul(2))
        .saturating_add(halvings);
    evaluations(m, count)
}

/// The work of `count` evaluations of ∇_u𝓗 (or of one VJP through it) for m controls.
pub fn evaluations(m: usize, count: u64) -> u64 {
    evaluation(m).saturating_mul(count)
}

/// The work of `columns` network passes (forward and backward, one state each) through
/// a network of `shape` (`u64::MAX` for a shape with no parameter count).
pub fn network(shape: &controller_core::NetworkShape, columns: u64) -> u64 {
    controller_core::limits::network_units(shape)
        .unwrap_or(u64::MAX)
        .saturating_mul(columns)
}

/// The work of `steps` steps of an open-loop sweep (one forward or adjoint step of the
/// dynamics and running cost each) for n states and m controls.
pub fn sweep(n: usize, m: usize, steps: u64) -> u64 {
    evaluation(n.saturating_add(m)).saturating_mul(steps)
}

fn evaluation(coordinates: usize) -> u64 {
    let c = u32::try_from(coordinates).unwrap_or(u32::MAX);
    controller_core::limits::hamiltonian_evaluation_units(c).unwrap_or(u64::MAX)
}

/// Appends the units charged so far, as one decimal line, to the file named by
/// [`REPORT_VAR`], if it is set. Appending, because a command may run another binary
/// (`firmware-sim quickstart` runs `host-trainer`) that inherits the variable: each
/// process adds its own line and the reader sums them. A failure to write is reported
/// on stderr and otherwise ignored: the report is for the test harness, never a reason
/// to change an exit code.
pub fn report() {
    use std::io::Write;
    let Some(path) = std::env::var_os(REPORT_VAR) else {
        return;
    };
    let written = std::fs::OpenOptions::new()
        .create(true)
        .append(true)
        .open(&path)
        .and_then(|mut f| f.write_all(format!("{}\n", units()).as_bytes()));
    if let Err(e) = written {
        eprintln!(
            "warning: could not write the work report {}: {e}",
            std::path::Path::new(&path).display()
        );
    }
}

/// The total of a report file's lines (what [`report`] appended, one line per
/// process); `None` when there is no line or a line is not a count.
pub fn read_report(text: &str) -> Option<u64> {
    let mut total: Option<u64> = None;
    for line in text.lines() {
        let n: u64 = line.trim().parse().ok()?;
        total = Some(total.unwrap_or(0).saturating_add(n));
    }
    total
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_charge_is_added_and_saturates() {
        let before = units();
        charge(7);
        assert!(units() >= before + 7);
        charge(u64::MAX);
        assert_eq!(units(), u64::MAX);
        charge(1);
        assert_eq!(units(), u64::MAX);
    }

    #[test]
    fn the_solve_charge_is_the_work_bound_at_the_caps() {
        // At max_iter iterations and max_halvings halvings, one solve's charge is the
        // solve term of limits::work_bound (n + 1 + 2·max_iter + halvings evaluations).
        let shape = controller_core::NetworkShape::paper(12);
        let step = controller_core::limits::StepDimensions {
            network: shape,
            state_dim: 12,
            control_dim: 4,
            max_iter: 50,
            max_halvings: 30,
        };
        let bound = controller_core::limits::work_bound(step).unwrap();
        assert_eq!(solves(12, 4, 1, 50, 30), bound.solver_units);
        assert_eq!(network(&shape, 3), 3 * bound.network_units);
        assert_eq!(sweep(12, 4, 10), 10 * (64 * 16 + 64));
    }

    #[test]
    fn a_report_sums_the_lines_of_every_process() {
        assert_eq!(read_report("12\n30\n"), Some(42));
        assert_eq!(read_report(""), None);
        assert_eq!(read_report("12\nx\n"), None);
        assert_eq!(read_report(&format!("{}\n1\n", u64::MAX)), Some(u64::MAX));
    }
}

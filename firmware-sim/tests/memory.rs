//! Issue 11, defect 7: `simulate` kept every trajectory in memory (about 150 KB per
//! quadrotor state, with its formatted rows), so a large states file exhausted memory.
//! It now streams its per-state output: the peak heap must not grow with the number of
//! states beyond the few bytes per state that the report's medians need.
//!
//! This test binary counts every allocation (host-trainer's counting allocator) and
//! holds one test, so nothing else allocates while it measures.

use firmware_sim::cli::{ScenarioArgs, SimulateArgs};
use firmware_sim::commands::simulate;
use host_support::alloc_counter::{self, CountingAlloc};
use host_support::args::SolverMethod;

#[global_allocator]
static ALLOC: CountingAlloc = CountingAlloc;

fn fixture(name: &str) -> std::path::PathBuf {
    format!("{}/../tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR")).into()
}

/// Peak heap above the heap in use before the call, while simulating `samples` states.
fn peak_while_simulating(samples: usize, out: &std::path::Path) -> usize {
    let args = SimulateArgs {
        blob: fixture("quadrotor_w8.blob"),
        states: None,
        samples: Some(samples),
        seed: 3,
        scenario: ScenarioArgs::default(),
        solver: SolverMethod::Gradient,
        out: out.to_path_buf(),
        quiet: true,
    };
    let before = alloc_counter::current_bytes();
    alloc_counter::reset_peak();
    let report = simulate(&args).expect("the simulation runs");
    assert_eq!(report.states, samples);
    alloc_counter::peak_bytes().saturating_sub(before)
}

#[test]
fn simulate_memory_does_not_grow_with_the_trajectories() {
    let probe = String::from("a heap allocation");
    assert!(
        alloc_counter::is_active() && probe.capacity() > 0,
        "the counting allocator is registered"
    );
    let dir = tempfile::tempdir().unwrap();
    let (few, many) = (30, 150);
    let peak_few = peak_while_simulating(few, &dir.path().join("few"));
    let peak_many = peak_while_simulating(many, &dir.path().join("many"));
    let growth = peak_many.saturating_sub(peak_few) as f64 / (many - few) as f64;
    eprintln!(
        "peak heap: {peak_few} B for {few} states, {peak_many} B for {many}: {growth:.0} B per state"
    );
    // Before the streaming: about 150,000 bytes per state (the trajectory, 251 rows of
    // 12 + 4 values, and its CSV text). Now: the three f64 of the medians, with the
    // vectors' slack, far below 2 KB.
    assert!(
        growth < 2048.0,
        "peak heap grows by {growth:.0} bytes per simulated state ({peak_few} B for {few} states, {peak_many} B for {many})"
    );
    // The outputs are complete: one per_state row per state, nt + 1 trajectory rows.
    let per_state = std::fs::read_to_string(dir.path().join("many/per_state.csv")).unwrap();
    assert_eq!(per_state.lines().count(), many + 1);
    let rows = std::fs::read_to_string(dir.path().join("many/trajectories.csv")).unwrap();
    assert_eq!(rows.lines().count(), many * 251 + 1);
    let names: Vec<String> = std::fs::read_dir(dir.path().join("many"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        names.iter().all(|n| !n.ends_with(".tmp")),
        "no temporary left: {names:?}"
    );
}

//! The bodies of the `firmware-sim` commands: `simulate` (software in the loop),
//! `inspect`, `pil` (processor in the loop under QEMU) and `quickstart` (which runs
//! `host-trainer quickstart`).

use std::path::Path;
use std::time::Duration;

use controller_core::blob::{Blob, ElementType};
use controller_core::fixed_point::Method;
use controller_core::models::ProblemModel;
use controller_core::Problem;
use host_support::atomic::{ensure_dir, write_json_atomic};
use host_support::problems::HostProblem;
use host_support::states::{count_states, read_states, StateRows, StateSampler};
use serde::Serialize;

use crate::cli::{InspectArgs, PilArgs, QuickstartArgs, SimulateArgs};
use crate::error::Error;
use crate::figures;
use crate::pil::{self, PilStep};
use crate::policy::LoadedBlob;
use crate::report::{self, Report, Stats};
use crate::scenario::Scenario;
use crate::sim::{ClosedLoop, StateResult, Trajectory};

/// Reads a blob file and checks that it decodes into a controller.
pub fn load_blob(path: &Path) -> Result<LoadedBlob, Error> {
    let bytes = host_support::guard::read_limited(
        path,
        host_support::guard::MAX_BLOB_FILE_BYTES,
        "blob the format allows",
    )
    .map_err(|source| Error::BlobRead {
        path: path.to_path_buf(),
        source,
    })?;
    LoadedBlob::new(bytes).map_err(|source| Error::Blob {
        path: path.to_path_buf(),
        context: "not a usable controller blob: ",
        source,
    })
}

/// Reads a blob file and builds its controller once, for the header and the problem
/// (in f64, the plant's) that the commands need.
fn load_controller(
    path: &Path,
) -> Result<(LoadedBlob, controller_core::BlobHeader, HostProblem<f64>), Error> {
    let blob = load_blob(path)?;
    let blob_error = |source| Error::Blob {
        path: path.to_path_buf(),
        context: "",
        source,
    };
    let header = blob.controller().map_err(blob_error)?.header().clone();
    // The controller read the record in f32 already; in f64 it passes the same checks.
    let model = HostProblem::from_record(&header.problem)
        .map_err(|e| blob_error(controller_core::BlobError::from(e)))?;
    Ok((blob, header, model))
}

/// Where the initial states come from: a states file read row by row (checked whole
/// first, so that a bad row is reported before any simulation), or states drawn one at a
/// time. Neither holds the states in memory.
pub enum StateSource {
    /// A states file.
    File(StateRows<std::fs::File>),
    /// Drawn from the problem's initial distribution.
    Sampled(StateSampler),
}

impl StateSource {
    /// The next state into `z`; `Ok(false)` after the last.
    pub fn next_into(&mut self, z: &mut [f64]) -> Result<bool, Error> {
        match self {
            StateSource::File(rows) => Ok(rows.next_into(z)?),
            StateSource::Sampled(s) => Ok(s.next_into(z)),
        }
    }
}

/// The initial states of `simulate` and how many there are.
fn initial_states(
    model: &HostProblem<f64>,
    args: &SimulateArgs,
) -> Result<(StateSource, usize), Error> {
    let n = model.state_dim();
    match (&args.states, args.samples) {
        (Some(path), _) => {
            let count = count_states(path, n)?;
            Ok((StateSource::File(StateRows::open(path, Some(n))?), count))
        }
        (None, Some(0)) => Err(Error::usage("--samples must be at least 1")),
        (None, Some(count)) => {
            let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
            model.initial_mean(&mut mean)?;
            model.initial_std(&mut std)?;
            let sampler = StateSampler::new(&mean, &std, count, args.seed)?;
            Ok((StateSource::Sampled(sampler), count))
        }
        (None, None) => Err(Error::usage(
            "give the initial states: --states FILE.csv, or --samples N [--seed S]",
        )),
    }
}

/// Memory a simulation of `count` states holds at most (`None` when the size
/// overflows). The outputs are streamed, so this is: per state what the report's
/// medians need ([`report::Summary::BYTES_PER_STATE`]); and whatever the count, the
/// trajectories the figure draws (at most [`figures::MAX_DRAWN`], each nt + 1 states,
/// nt controls and the step reports), the one being simulated and its formatted rows
/// (about 25 bytes per number), the latency histogram and the writers' buffers.
pub fn simulation_memory_estimate(model: &HostProblem<f64>, count: usize) -> Option<u64> {
    let (n, m) = (model.state_dim(), model.control_dim());
    let steps = model.steps().checked_add(1)?;
    // A state or control row is a Vec (24 bytes) and its values; a step's report, time
    // and latency about 40 bytes.
    let per_step = n.checked_add(m)?.checked_add(3 + 3 + 5)?;
    let trajectory = host_support::guard::f64_bytes(&[steps, per_step])?;
    let rows = u64::try_from(steps.checked_mul(n.checked_add(m)?.checked_add(6)?)?)
        .ok()?
        .checked_mul(25)?;
    let held = u64::try_from(figures::MAX_DRAWN + 1)
        .ok()?
        .checked_mul(trajectory)?
        .checked_add(rows)?
        .checked_add(report::Summary::FIXED_BYTES)?
        .checked_add(1 << 20)?;
    u64::try_from(count)
        .ok()?
        .checked_mul(report::Summary::BYTES_PER_STATE)?
        .checked_add(held)
}

/// Bytes `simulate` writes for `count` states (`None` when the size overflows): per
/// state its `trajectories.csv` rows (nt + 1 of them, n + m + 6 numbers of about 20
/// bytes each) and its `per_state.csv` row (about 500 bytes), and 1 MiB for report.json
/// and the figures.
pub fn simulation_disk_estimate(model: &HostProblem<f64>, count: usize) -> Option<u64> {
    let (n, m) = (model.state_dim(), model.control_dim());
    let steps = model.steps().checked_add(1)?;
    let per_state = u64::try_from(steps.checked_mul(n.checked_add(m)?.checked_add(6)?)?)
        .ok()?
        .checked_mul(20)?
        .checked_add(500)?;
    u64::try_from(count)
        .ok()?
        .checked_mul(per_state)?
        .checked_add(1 << 20)
}

/// Simulates every state of `source` through the closed loop, one at a time, handing
/// each trajectory and its figures to `sink` as soon as it is done; nothing of a
/// trajectory is kept here after its call.
pub fn run_states(
    blob: &LoadedBlob,
    model: HostProblem<f64>,
    scenario: Scenario,
    source: &mut StateSource,
    method: Method,
    mut sink: impl FnMut(usize, Trajectory, StateResult) -> Result<(), Error>,
) -> Result<usize, Error> {
    let lp = ClosedLoop::new(model.clone(), scenario)?;
    let mut policy = blob.policy()?;
    policy.set_method(method);
    let mut z0 = vec![0.0; model.state_dim()];
    let mut i = 0usize;
    while source.next_into(&mut z0)? {
        let (t, r) = lp.run(&mut policy, i, &z0)?;
        sink(i, t, r)?;
        i += 1;
    }
    Ok(i)
}

/// The figure `simulate` draws for `model`, relative to `--out`: the built-in problems'
/// own drawings, or the generic one named after a registered problem.
pub fn simulation_figure(model: &HostProblem<f64>) -> String {
    let name = match model.built_in() {
        Some(ProblemModel::Quadrotor(_)) => "quadrotor",
        Some(ProblemModel::Bicycles(_)) => "bicycles",
        None => model.name(),
    };
    format!("figures/{name}.png")
}

/// Every file `simulate` writes into `--out` for `model`, relative to it (checked before
/// the simulation, here and by `quickstart`).
pub fn simulation_files(model: &HostProblem<f64>) -> [String; 4] {
    [
        "report.json".to_owned(),
        "per_state.csv".to_owned(),
        "trajectories.csv".to_owned(),
        simulation_figure(model),
    ]
}

/// `simulate`: returns the report it wrote.
///
/// The outputs are streamed: each state's rows of `per_state.csv` and
/// `trajectories.csv` are written (to temporary files, renamed at the end) as soon as it
/// is simulated, and only the values whose medians the report gives and the
/// trajectories the figure draws are kept (see [`simulation_memory_estimate`]).
pub fn simulate(args: &SimulateArgs) -> Result<Report, Error> {
    let (blob, header, model) = load_controller(&args.blob)?;
    let scenario = args.scenario.resolve(&model)?;
    if args.out.exists() && !args.out.is_dir() {
        return Err(Error::usage(format!(
            "--out {} is a file, not a directory; simulate writes report.json, per_state.csv, trajectories.csv and figures/ into a directory, so choose a directory path",
            args.out.display()
        )));
    }
    // Every file it writes, before the simulation (a directory named report.json failed
    // it after the last state, leaving the new CSVs beside the old report), and against
    // every file it reads (issue 25 item 5).
    let files = simulation_files(&model);
    let names: Vec<&str> = files.iter().map(String::as_str).collect();
    host_support::guard::check_output_dir("out", &args.out, &names)?;
    let outputs: Vec<std::path::PathBuf> = files.iter().map(|f| args.out.join(f)).collect();
    let mut inputs: Vec<(&str, &Path)> = vec![("blob", &args.blob)];
    if let Some(states) = &args.states {
        inputs.push(("states", states));
    }
    let outputs: Vec<(&str, &Path)> = outputs.iter().map(|p| ("out", p.as_path())).collect();
    host_support::guard::refuse_outputs_over_inputs(&outputs, &inputs)?;
    let (mut source, count) = initial_states(&model, args)?;
    let what = match &args.states {
        Some(path) => format!("simulating the {count} states of {}", path.display()),
        None => format!("--samples {count}"),
    };
    host_support::guard::check_memory(
        &what,
        simulation_memory_estimate(&model, count),
        "simulate fewer states (several smaller runs give the same per-state results)",
    )?;
    if let Some(samples) = args.samples {
        crate::cli::count_flag("samples", &controller_core::limits::STATE_COUNT, samples)?;
    }
    host_support::guard::check_disk(
        &args.out,
        &what,
        simulation_disk_estimate(&model, count),
        "simulate fewer states, or choose an --out on a file system with more room",
    )?;
    ensure_dir(&args.out)?;
    let method = Method::from(args.solver);
    // A SIGINT or SIGTERM removes the streamed outputs' temporaries (issue 25 item 16).
    host_support::atomic::remove_temporaries_on_signal();
    let mut outputs = report::Outputs::create(&args.out, model.state_dim(), model.control_dim())?;
    let mut summary = report::Summary::new();
    let mut drawn: Vec<Trajectory> = Vec::with_capacity(figures::MAX_DRAWN);
    run_states(
        &blob,
        model.clone(),
        scenario,
        &mut source,
        method,
        |i, traj, r| {
            outputs.add(i, &traj, &r)?;
            summary.add(&traj, &r);
            if drawn.len() < figures::MAX_DRAWN {
                drawn.push(traj);
            }
            Ok(())
        },
    )?;
    let report = Report::new(&args.blob, header, scenario, method, &summary);
    outputs.finish()?;
    report.write(&args.out)?;
    let fig = args.out.join(simulation_figure(&model));
    if let Some(fig_dir) = fig.parent() {
        ensure_dir(fig_dir)?;
    }
    match model.built_in() {
        Some(ProblemModel::Quadrotor(q)) => figures::quadrotor_figure(&drawn, &q.target, &fig)?,
        Some(b @ ProblemModel::Bicycles(_)) => figures::bicycles_figure(&drawn, b, &fig)?,
        None => figures::generic_figure(&drawn, &fig)?,
    }
    if !args.quiet {
        print_summary(&report, &args.out, &fig);
    }
    Ok(report)
}

/// The summary's fixed-point line, non-finite steps included (issue 25 item 7: "0.0
/// iterations per step, 0 steps at max_iter" hid 500 non-finite steps).
fn fixed_point_line(r: &Report) -> String {
    format!(
        "  fixed point: {:.1} iterations per step (max {}), {} steps at max_iter, {} non-finite steps, bounds active in {:.1}% of steps",
        r.iterations_mean,
        r.iterations_max,
        r.max_iter_steps,
        r.non_finite_steps,
        100.0 * r.active_bound_share
    )
}

fn print_summary(r: &Report, out: &Path, fig: &Path) {
    println!(
        "{} ({} states, scenario {}): cost {:.4} mean, {:.4} median; target error {:.4} mean",
        r.header.problem.name,
        r.states,
        r.scenario.name(),
        r.cost.mean,
        r.cost.median,
        r.target_error.mean
    );
    if let Some(d) = &r.min_pairwise_distance {
        println!(
            "  closest approach of two bicycles: {:.4} (min over states), {:.4} mean",
            d.min, d.mean
        );
    }
    println!("{}", fixed_point_line(r));
    if r.non_finite_steps > 0 {
        println!(
            "  warning: {} control steps were not finite (non-finite state, weights or map): the controller returned its fallback control there, and their iterations are not counted",
            r.non_finite_steps
        );
    }
    println!(
        "  controller latency on this host: median {:.1} µs, max {:.1} µs",
        r.latency_ns.median as f64 / 1e3,
        r.latency_ns.max as f64 / 1e3
    );
    println!(
        "  wrote {}/report.json, per_state.csv, trajectories.csv and {}",
        out.display(),
        fig.display()
    );
}

/// `inspect`.
pub fn inspect(args: &InspectArgs) -> Result<(), Error> {
    let bytes = host_support::guard::read_limited(
        &args.blob,
        host_support::guard::MAX_BLOB_FILE_BYTES,
        "blob the format allows",
    )
    .map_err(|source| Error::BlobRead {
        path: args.blob.clone(),
        source,
    })?;
    let blob = Blob::decode(&bytes).map_err(|source| Error::Blob {
        path: args.blob.clone(),
        context: "not a valid controller blob: ",
        source,
    })?;
    let h = blob.header();
    // What the other tools load: the record read into a built-in problem and checked
    // against the header (an unknown problem is refused with its id and name).
    let model = blob
        .problem::<HostProblem<f64>>()
        .map_err(|source| Error::Blob {
            path: args.blob.clone(),
            context: "not a usable controller blob: ",
            source,
        })?;
    if args.json {
        let s = serde_json::to_string_pretty(h)?;
        println!("{s}");
        return Ok(());
    }
    println!(
        "blob          {} ({} bytes, format version {})",
        args.blob.display(),
        bytes.len(),
        blob.version()
    );
    println!(
        "problem       {} (id {}, n = {}, m = {})",
        h.problem.name, h.problem.id, h.state_dim, h.control_dim
    );
    let constants: Vec<String> = h
        .problem
        .constants
        .iter()
        .map(|c| format!("{} {}", c.name, c.value))
        .collect();
    println!("  constants   {}", constants.join(", "));
    println!(
        "  horizon     T = {}, nt = {} (h = {})",
        model.horizon(),
        model.steps(),
        model.horizon() / model.steps() as f64
    );
    println!(
        "network       width {}, depth {}, rank {}, input {} ({:?}), {} parameters",
        h.network.width,
        h.network.depth,
        h.network.rank,
        h.network.input_dim,
        h.activation,
        h.payload.len,
    );
    let n = model.state_dim();
    if let Some(k) = controller_core::value_net::shared::network_blocks(
        n,
        model.value_blocks(),
        h.network.input_dim,
    )
    .filter(|&k| k > 1)
    {
        println!(
            "  shared      one network over each of the problem's {k} blocks of {} states (input n/K + 1; φ = Σ_k ψ(t, z_k − o_k))",
            n / k
        );
    }
    println!(
        "payload       element {}, {} bytes at offset {} ({})",
        blob.element(),
        blob.payload_bytes().len(),
        blob.payload_offset(),
        match blob.element() {
            ElementType::F32Le => "IEEE binary32, 4 bytes per weight",
            ElementType::F16Le => "IEEE binary16, 2 bytes per weight",
            ElementType::I8RowScaled => "int8 matrices with an f32 scale per row, f32 vectors",
        }
    );
    println!(
        "solver        α = {}, tol = {}, max_iter = {}, max halvings = {}",
        h.solver.step_size, h.solver.tol, h.solver.max_iter, h.solver.max_halvings
    );
    println!(
        "provenance    seed {}, {} epochs, mode {}, final loss {}",
        h.provenance.seed, h.provenance.epochs, h.provenance.mode, h.provenance.final_loss
    );
    match controller_core::limits::work_bound(h) {
        Some(w) => {
            println!(
                "work bound    {} units per control step (network {}, solve {}: at most {} iterations, {} halvings, {} evaluations of ∇_u𝓗)",
                w.units,
                w.network_units,
                w.solver_units,
                w.max_iterations,
                w.max_halvings,
                w.max_hamiltonian_evaluations
            );
            println!(
                "run bound     {} units per closed-loop run (nt = {} steps at the step bound; at most {:e})",
                w.units.saturating_mul(model.steps() as u64),
                model.steps(),
                controller_core::limits::RUN_UNITS.max
            );
        }
        None => println!("work bound    none (the shape has no parameter count)"),
    }
    Ok(())
}

/// What `pil` reports (`pil.json`).
#[derive(Debug, Serialize)]
pub struct PilReport {
    /// The blob.
    pub blob: String,
    /// Problem name.
    pub problem: String,
    /// The blob's weight element type (`f32`, `f16` or `int8`).
    pub element: String,
    /// n, m.
    pub dims: (usize, usize),
    /// Network (width, depth, rank).
    pub network: (usize, usize, usize),
    /// The fixed-point method of the image.
    pub solver: Method,
    /// Control steps run.
    pub steps: usize,
    /// Instructions per control step.
    pub instructions_per_step: Stats,
    /// Instructions of the first step (cold start).
    pub first_step_instructions: u64,
    /// Instructions to load the blob (decode, CRC, finiteness).
    pub load_instructions: u64,
    /// The blob's worst-case work per control step, `limits::work_bound` (what `inspect`
    /// prints as "work bound"), in work units; 0 for a shape with no parameter count.
    pub work_bound_units: u64,
    /// Fixed-point iterations per step.
    pub iterations_per_step: Stats,
    /// Flash and static RAM.
    pub footprint: pil::Footprint,
    /// Stack high-water mark of the control calls, bytes.
    pub stack_bytes: u64,
    /// Stack high-water mark of the whole image (with its semihosting output), bytes.
    pub stack_total_bytes: u64,
    /// max over steps of ‖z_pil − z_sil‖∞ / max(1, ‖z_sil‖∞), both with the solver
    /// converged to `reference_solver` (the check).
    pub max_relative_state_difference: f64,
    /// The reference pass's solver tolerance and iteration cap.
    pub reference_solver: (f64, u32),
    /// The same difference with the blob's own settings (for information: the stopping
    /// point of a loose tolerance depends on the last bit of the arithmetic).
    pub deployed_state_difference: f64,
    /// The tolerance it was checked against.
    pub tolerance: f64,
    /// Cost on the target and on the host.
    pub cost_target: f64,
    /// Cost of the host SIL run.
    pub cost_host: f64,
    /// The minimal deployment image for the same blob (`firmware-sim/lean`).
    pub lean: LeanReport,
}

/// The minimal deployment image's figures (`lean` in `pil.json`): one controller, no
/// formatting, release profile for size; its closed loop steps the controller's own
/// f32 problem model from the same initial state.
#[derive(Debug, Serialize)]
pub struct LeanReport {
    /// Flash and static RAM (ELF section sizes).
    pub footprint: pil::Footprint,
    /// Stack of the first control call, bytes.
    pub stack_bytes: u64,
    /// Control steps run.
    pub steps: usize,
    /// Instructions per control step.
    pub instructions_per_step: Stats,
    /// The image's Cargo opt-level (`pil --lean-opt-level`).
    pub opt_level: String,
}

/// `pil`: returns the report it wrote; fails when the target and the host disagree.
pub fn run_pil(args: &PilArgs) -> Result<PilReport, Error> {
    crate::cli::count_flag(
        "timeout",
        &controller_core::limits::PIL_TIMEOUT_S,
        args.timeout,
    )?;
    let mut inputs: Vec<(&str, &Path)> = vec![("blob", &args.blob)];
    if let Some(states) = &args.states {
        inputs.push(("states", states));
    }
    let (json, log) = (args.out.join("pil.json"), args.out.join("pil.log"));
    host_support::guard::refuse_outputs_over_inputs(&[("out", &json), ("out", &log)], &inputs)?;
    // The whole blob is checked (any element type) before anything is built. A blob of
    // a user's problem type (`--problem-type`) is read by the images' build scripts,
    // which also give the initial mean and nt.
    let user = args.problem.resolve()?;
    let (header, model) = match &user {
        None => load_controller(&args.blob).map(|(_, h, m)| (h, Some(m)))?,
        Some(_) => (pil::read_header(&args.blob)?, None),
    };
    let n = header.state_dim as usize;
    let z0 = match &args.states {
        Some(path) => Some({
            let set = read_states(path, n)?;
            set.get(args.index)
                .ok_or_else(|| {
                    Error::usage(format!(
                        "--index {} but {} has {} states",
                        args.index,
                        path.display(),
                        set.len()
                    ))
                })?
                .to_vec()
        }),
        None => match &model {
            Some(model) => {
                let mut mean = vec![0.0; n];
                model.initial_mean(&mut mean)?;
                Some(mean)
            }
            None => None,
        },
    };
    let steps = match &model {
        Some(model) => {
            let steps = args.steps.unwrap_or(model.steps());
            if steps == 0 || steps > model.steps() {
                return Err(Error::usage(format!(
                    "--steps must be between 1 and the problem's nt = {}",
                    model.steps()
                )));
            }
            Some(steps)
        }
        None => args.steps,
    };
    if args.tolerance.is_nan() || args.tolerance <= 0.0 {
        return Err(Error::usage("--tolerance must be a positive number"));
    }
    host_support::guard::check_output_dir(
        "out",
        &args.out,
        &["pil.log", "host.log", "lean.log", "pil.json"],
    )?;
    ensure_dir(&args.out)?;

    // The target under QEMU, and its host twin: the same closed-loop code and the same
    // compiled controller type, built for this machine.
    let target_dir = args
        .build_dir
        .clone()
        .unwrap_or_else(|| args.out.join("build"));
    let method = Method::from(args.solver);
    let build = |which| {
        let z0 = z0.as_deref();
        pil::build(
            which,
            &args.blob,
            z0,
            steps,
            method,
            &target_dir,
            user.as_ref(),
            Some(args.lean_opt_level.as_str()),
        )
    };
    let elf = build(pil::Build::Firmware)?;
    let twin = build(pil::Build::HostTwin)?;
    let lean_elf = build(pil::Build::Lean)?;
    let text = pil::run_qemu(&elf, Duration::from_secs(args.timeout))?;
    host_support::atomic::write_atomic(&args.out.join("pil.log"), text.as_bytes())?;
    let run = pil::parse_output(&text)?;
    // A user image ran its problem's nt unless --steps was given.
    let steps = steps.unwrap_or(run.steps.len());
    let host_text = pil::run_host_twin(&twin)?;
    host_support::atomic::write_atomic(&args.out.join("host.log"), host_text.as_bytes())?;
    let host = pil::parse_output(&host_text)?;
    let blob_len = std::fs::metadata(&args.blob).map(|m| m.len()).unwrap_or(0);
    let footprint = pil::footprint(&elf, blob_len)?;
    let lean_text = pil::run_qemu(&lean_elf, Duration::from_secs(args.timeout))?;
    host_support::atomic::write_atomic(&args.out.join("lean.log"), lean_text.as_bytes())?;
    let lean_run = pil::parse_lean_output(&lean_text)?;
    if lean_run.step_instructions.len() != steps || lean_run.element != run.element {
        return Err(Error::Disagreement(format!(
            "the minimal image ran {} steps with {} weights, expected {steps} with {}",
            lean_run.step_instructions.len(),
            lean_run.element,
            run.element
        )));
    }
    let lean = LeanReport {
        footprint: pil::footprint(&lean_elf, blob_len)?,
        stack_bytes: lean_run.stack_bytes,
        steps: lean_run.step_instructions.len(),
        instructions_per_step: Stats::of(lean_run.step_instructions.iter().map(|&i| i as f64)),
        opt_level: args.lean_opt_level.clone(),
    };
    let (tol, _) = run.reference_settings;
    for (who, r) in [("firmware", &run), ("host twin", &host)] {
        if r.steps.len() != steps || r.reference_steps.len() != steps || r.n != n {
            return Err(Error::Disagreement(format!(
                "the {who} ran {} and {} steps of a problem with n = {}, expected {steps} and {n}",
                r.steps.len(),
                r.reference_steps.len(),
                r.n
            )));
        }
    }
    let states =
        |steps: &[PilStep]| -> Vec<Vec<f64>> { steps.iter().map(|s| s.state.clone()).collect() };
    let mut host_ref = states(&host.reference_steps);
    host_ref.push(host.reference_final_state.clone());
    let mut host_dep = states(&host.steps);
    host_dep.push(host.final_state.clone());
    // max over steps of ‖z_target − z_host‖∞ / max(1, ‖z_host‖∞).
    let difference = |target: &[PilStep], target_final: &[f64], host: &[Vec<f64>]| {
        let mut worst: f64 = 0.0;
        let mut compare = |a: &[f64], b: &[f64]| {
            worst = worst.max(relative_difference(a, b));
        };
        for (step, z_host) in target.iter().zip(host) {
            compare(&step.state, z_host);
        }
        if let Some(z_host) = host.get(target.len()) {
            compare(target_final, z_host);
        }
        worst
    };
    let worst = difference(&run.reference_steps, &run.reference_final_state, &host_ref);
    let deployed_difference = difference(&run.steps, &run.final_state, &host_dep);
    let report = PilReport {
        blob: args.blob.display().to_string(),
        problem: run.problem.clone(),
        element: run.element.clone(),
        dims: (run.n, run.m),
        network: (
            header.network.width,
            header.network.depth,
            header.network.rank,
        ),
        solver: method,
        steps,
        instructions_per_step: Stats::of(run.steps.iter().map(|s| s.instructions as f64)),
        first_step_instructions: run.steps.first().map_or(0, |s| s.instructions),
        load_instructions: run.load_instructions,
        work_bound_units: controller_core::limits::work_bound(&header).map_or(0, |w| w.units),
        iterations_per_step: Stats::of(run.steps.iter().map(|s| s.iterations as f64)),
        footprint,
        stack_bytes: run.stack_bytes,
        stack_total_bytes: run.stack_total_bytes,
        max_relative_state_difference: worst,
        reference_solver: run.reference_settings,
        deployed_state_difference: deployed_difference,
        tolerance: args.tolerance,
        cost_target: run.cost,
        cost_host: host.cost,
        lean,
    };
    write_json_atomic(&args.out.join("pil.json"), &report)?;
    println!(
        "PIL {} (n = {}, m = {}, network {}×{} rank {}, {} weights), {} steps on a Cortex-M4F (QEMU mps2-an386):",
        report.problem, n, run.m, report.network.1, report.network.0, report.network.2, report.element, steps
    );
    println!(
        "  instructions per control step: median {:.0}, mean {:.0}, max {:.0} (first step {})",
        report.instructions_per_step.median,
        report.instructions_per_step.mean,
        report.instructions_per_step.max,
        report.first_step_instructions
    );
    println!(
        "  flash {} B (blob {} B), static RAM {} B, stack high-water {} B for the controller ({} B for the whole image with its output)",
        footprint.flash_bytes, footprint.blob_bytes, footprint.static_ram_bytes, run.stack_bytes, run.stack_total_bytes
    );
    let lean = &report.lean;
    println!(
        "  minimal image (one controller, no formatting, opt-level s): flash {} B, static RAM {} B, stack {} B, instructions per control step median {:.0}, max {:.0}",
        lean.footprint.flash_bytes,
        lean.footprint.static_ram_bytes,
        lean.stack_bytes,
        lean.instructions_per_step.median,
        lean.instructions_per_step.max
    );
    println!(
        "  target vs host states, solver converged to tol {:.0e}: max relative difference {:.2e} (tolerance {:.0e})",
        tol, worst, args.tolerance
    );
    println!(
        "  with the blob's own solver settings: max relative difference {:.2e}; cost {:.6} on the target, {:.6} on the host",
        deployed_difference, run.cost, report.cost_host
    );
    println!("  {}", pil_non_finite_line(&run, &host));
    if let Some(problem) = pil_non_finite_problem(&run, &host) {
        return Err(Error::Disagreement(format!(
            "{problem}: a closed loop that is not finite cannot pass the check (see {}/pil.log); check the blob with `firmware-sim simulate` and the initial state",
            args.out.display()
        )));
    }
    if worst.is_nan() || worst > args.tolerance {
        return Err(Error::Disagreement(format!(
            "the target and the host disagree: relative state difference {worst:.3e} > {:.1e} (see {}/pil.log)",
            args.tolerance,
            args.out.display()
        )));
    }
    Ok(report)
}

/// ‖a − b‖∞ / max(1, ‖b‖∞), ∞ where a coordinate differs by a NaN or an infinity
/// (issue 25 item 9: the NaN differences of inf − inf were dropped by `f64::max`, and
/// a run of non-finite states reported a difference of 0).
fn relative_difference(a: &[f64], b: &[f64]) -> f64 {
    let mut d = 0.0f64;
    for (x, y) in a.iter().zip(b) {
        if x == y {
            continue;
        }
        let e = (x - y).abs();
        if !e.is_finite() {
            return f64::INFINITY;
        }
        d = d.max(e);
    }
    let scale = b.iter().fold(1.0f64, |m, x| m.max(x.abs()));
    if scale.is_finite() {
        d / scale
    } else {
        f64::INFINITY
    }
}

/// Non-finite steps (status `nonfinite`), states and costs of a PIL run.
fn pil_non_finite_counts(run: &crate::pil::PilRun) -> (usize, usize, bool) {
    let steps = run
        .steps
        .iter()
        .chain(&run.reference_steps)
        .filter(|s| s.termination == "nonfinite")
        .count();
    let states = run
        .steps
        .iter()
        .chain(&run.reference_steps)
        .map(|s| &s.state)
        .chain([&run.final_state, &run.reference_final_state])
        .filter(|z| z.iter().any(|x| !x.is_finite()))
        .count();
    (
        steps,
        states,
        run.cost.is_finite() && run.reference_cost.is_finite(),
    )
}

/// The summary line of a PIL run's non-finite steps, target and host.
fn pil_non_finite_line(target: &crate::pil::PilRun, host: &crate::pil::PilRun) -> String {
    let (ts, tz, _) = pil_non_finite_counts(target);
    let (hs, hz, _) = pil_non_finite_counts(host);
    format!(
        "non-finite control steps: {ts} on the target, {hs} on the host; non-finite states: {tz} and {hz}"
    )
}

/// Why a PIL run cannot pass: any non-finite control step, state or cost on the
/// target or the host (issue 25 item 9: a run whose every step was non-finite
/// passed with "max relative difference 0.00e0" and a cost of inf on both sides).
fn pil_non_finite_problem(
    target: &crate::pil::PilRun,
    host: &crate::pil::PilRun,
) -> Option<String> {
    for (who, run) in [("the target", target), ("the host twin", host)] {
        let (steps, states, costs_finite) = pil_non_finite_counts(run);
        let total = run.steps.len() + run.reference_steps.len();
        if steps > 0 || states > 0 || !costs_finite {
            return Some(format!(
                "on {who}, {steps} of {total} control steps were not finite, {states} states were not finite and the cost is {}",
                run.cost
            ));
        }
    }
    None
}

/// `quickstart`: the one-command pipeline lives in `host-trainer quickstart`, where
/// training and simulation are both available; this command runs that binary (found
/// beside this one) with the same flags, so the simulator does not depend on the trainer.
pub fn quickstart(args: &QuickstartArgs) -> Result<(), Error> {
    crate::cli::count_flag("epochs", &controller_core::limits::EPOCHS, args.epochs)?;
    crate::cli::count_flag(
        "samples",
        &controller_core::limits::STATE_COUNT,
        args.samples,
    )?;
    if args.certify_count > 0 {
        crate::cli::count_flag(
            "certify-count",
            &controller_core::limits::STATE_COUNT,
            args.certify_count,
        )?;
    }
    let exe = std::env::current_exe()
        .ok()
        .and_then(|p| p.parent().map(|d| d.join("host-trainer")))
        .filter(|p| p.is_file())
        .ok_or_else(|| {
            Error::Trainer(
                "quickstart trains with the `host-trainer` binary, which is not built beside firmware-sim; run `cargo run --release -p host-trainer -- quickstart` (same flags) or build it first with `cargo build --release -p host-trainer`".to_owned(),
            )
        })?;
    let mut command = std::process::Command::new(&exe);
    command
        .arg("quickstart")
        .arg("--out")
        .arg(&args.out)
        .arg("--epochs")
        .arg(args.epochs.to_string())
        .arg("--samples")
        .arg(args.samples.to_string())
        .arg("--seed")
        .arg(args.seed.to_string())
        .arg("--certify-count")
        .arg(args.certify_count.to_string());
    if args.quiet {
        command.arg("--quiet");
    }
    let status = command
        .status()
        .map_err(|e| Error::Trainer(format!("cannot run {}: {e}", exe.display())))?;
    if status.success() {
        Ok(())
    } else {
        // host-trainer printed its own error; keep its exit code's meaning.
        Err(match status.code() {
            Some(2) => Error::Usage(format!(
                "{} quickstart refused its arguments (see above)",
                exe.display()
            )),
            _ => Error::Trainer(format!("{} quickstart failed (see above)", exe.display())),
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::pil::{PilRun, PilStep};

    fn run(termination: &str, value: f64, cost: f64) -> PilRun {
        let step = |k| PilStep {
            k,
            instructions: 100,
            iterations: 0,
            termination: termination.to_owned(),
            state: vec![value; 2],
            control: vec![0.0],
        };
        PilRun {
            problem: "quadrotor".into(),
            element: "f32".into(),
            n: 2,
            m: 1,
            load_instructions: 0,
            steps: (0..3).map(step).collect(),
            final_state: vec![value; 2],
            cost,
            stack_bytes: 0,
            stack_total_bytes: 0,
            reference_settings: (1e-6, 100),
            reference_steps: (0..3).map(step).collect(),
            reference_final_state: vec![value; 2],
            reference_cost: cost,
        }
    }

    /// Issue 25 item 9: `pil` passed when every step was non-finite ("max relative
    /// difference 0.00e0", cost inf on the target and on the host). Such a run is a
    /// failure now, and a NaN or infinite difference is an infinite one.
    #[test]
    fn item_9_pil_fails_on_non_finite_steps() {
        let bad = run("nonfinite", f64::INFINITY, f64::INFINITY);
        let good = run("converged", 0.5, 1.0);
        let why = pil_non_finite_problem(&bad, &bad).expect("a non-finite run fails");
        assert!(why.contains("6 of 6 control steps"), "{why}");
        assert!(pil_non_finite_problem(&good, &bad).is_some());
        assert!(pil_non_finite_problem(&run("nonfinite", 0.5, 1.0), &good).is_some());
        assert!(pil_non_finite_problem(&good, &good).is_none());
        assert!(pil_non_finite_line(&bad, &good).contains("6 on the target, 0 on the host"));
        assert_eq!(relative_difference(&[f64::NAN], &[1.0]), f64::INFINITY);
        assert_eq!(relative_difference(&[f64::INFINITY], &[1.0]), f64::INFINITY);
        assert_eq!(relative_difference(&[1.0, 2.0], &[1.0, 2.5]), 0.5 / 2.5);
    }
}

//! `host-trainer certify`: a statement about a controller that a user can quote,
//!
//! > with confidence 1 − β, at least a fraction 1 − ε of the initial states drawn from
//! > the problem's initial distribution have closed-loop cost ≤ R × the optimum,
//!
//! from N fresh i.i.d. initial states (docs/certify.md has the assumptions and what the
//! statement does not claim). Per state it computes
//!
//! - the **closed-loop cost** of the controller: the f64 control law of `eval` for
//!   `--weights`, or the blob's deployed f32 arithmetic in the simulator's nominal
//!   closed loop (the training discretization) for `--blob`;
//! - the **optimum**: the best of several open-loop solves ([`best_of_starts`]): from the
//!   closed-loop controls (a warm start that is never worse than the controller, so the
//!   ratio is at least 1 up to rounding), from u = 0, and from `--perturbed` random
//!   controls; with its projected-gradient norm and the spread between the starts.
//!
//! A state **fails** when its ratio exceeds R, when its optimum did not converge
//! (projected-gradient norm above `--tol`: the best start is then further above the true
//! optimum, which would flatter the ratio), or when a cost is not finite or the optimum
//! not positive. With k failures among N, ε is the Clopper–Pearson bound
//! ([`bound::clopper_pearson_upper`]).
//!
//! The states are drawn on the ChaCha8 stream [`CERTIFICATE_STREAM`] of `--seed`'s key;
//! every training, validation, `sample` and `simulate --samples` draw uses stream 0, so
//! the generator is never fed an input that produced a training or validation state
//! ([`host_support::states::StateSampler::on_stream`]).
//!
//! The work is done in chunks of states; after each chunk `per_state.csv` is rewritten
//! atomically, so `--resume` continues where a stopped run left off.

pub mod bound;
mod figure;

use std::path::{Path, PathBuf};
use std::time::Instant;

use controller_core::fixed_point::Method;
use controller_core::Problem;
use firmware_sim::policy::LoadedBlob;
use firmware_sim::scenario::Scenario;
use firmware_sim::sim::ClosedLoop;
use host_support::problems::HostProblem;
use host_support::states::{write_states, StateSet};
use rayon::prelude::*;
use serde::{Deserialize, Serialize};

use crate::cli::CertifyArgs;
use crate::commands::{configure_threads, MAX_OPTIMAL_TOL, MAX_PERTURB_SCALE};
use crate::engine::optimal::{best_of_starts, OpenLoopSettings, Start};
use crate::engine::{Engine, EngineConfig, GradientMode, WarmStart};
use crate::error::Error;

/// The certificate: statement, counts, bound, ratios and provenance.
pub const CERTIFICATE_FILE: &str = "certificate.json";
/// One row per state.
pub const PER_STATE_FILE: &str = "per_state.csv";
/// The certificate's initial states (a states file: `simulate --states`, `optimal`).
pub const STATES_FILE: &str = "states.csv";
/// What the per-state results depend on, checked by `--resume`.
pub const INPUTS_FILE: &str = "inputs.json";
/// The ratio's empirical distribution.
pub const FIGURE_FILE: &str = "figures/ratio.png";
/// Every file `certify` writes into its `--out` directory.
pub const OUTPUT_FILES: [&str; 5] = [
    CERTIFICATE_FILE,
    PER_STATE_FILE,
    STATES_FILE,
    INPUTS_FILE,
    FIGURE_FILE,
];
/// The ChaCha8 stream of the certificate's states ("CE27" for certify, issue 27): any
/// value but 0, the stream of every other draw.
pub const CERTIFICATE_STREAM: u64 = 0xCE27;
/// The per-state CSV header.
pub const PER_STATE_HEADER: &str = "index,closed_loop_cost,optimal_cost,ratio,projected_gradient_norm,iterations,converged,best_start,starts,start_spread,closed_loop_finite";
/// States per chunk of work between two writes of `per_state.csv`.
const CHUNK: usize = 32;
/// How many of the worst states the certificate and the figure name.
pub const WORST_SHOWN: usize = 5;

/// The per-state results of a certificate.
#[derive(Clone, Debug, PartialEq)]
pub struct StateRecord {
    /// Row of the state in `states.csv` (0-based).
    pub index: usize,
    /// J of the controller's closed loop.
    pub closed_loop_cost: f64,
    /// The best of the starts' open-loop costs.
    pub optimal_cost: f64,
    /// ‖u − Π_U(u − q)‖_∞ of the best start.
    pub projected_gradient_norm: f64,
    /// L-BFGS iterations of the best start.
    pub iterations: usize,
    /// The best start's projected-gradient norm is within the tolerance.
    pub converged: bool,
    /// Which start gave the optimum (`controller`, `zero`, `perturbed`).
    pub best_start: String,
    /// Number of starts.
    pub starts: usize,
    /// max − min of the starts' final costs.
    pub start_spread: f64,
    /// The closed loop stayed finite (every control step too).
    pub closed_loop_finite: bool,
}

impl StateRecord {
    /// closed-loop cost / optimum (NaN unless both are finite and the optimum positive).
    pub fn ratio(&self) -> f64 {
        if self.closed_loop_cost.is_finite()
            && self.optimal_cost.is_finite()
            && self.optimal_cost > 0.0
        {
            self.closed_loop_cost / self.optimal_cost
        } else {
            f64::NAN
        }
    }

    /// Whether the state counts for the certificate at ratio `r`: finite, converged,
    /// and closed-loop cost ≤ r × optimum.
    pub fn passes(&self, r: f64) -> bool {
        let ratio = self.ratio();
        self.closed_loop_finite && self.converged && ratio.is_finite() && ratio <= r
    }

    fn csv_row(&self) -> String {
        format!(
            "{},{:?},{:?},{:?},{:?},{},{},{},{},{:?},{}\n",
            self.index,
            self.closed_loop_cost,
            self.optimal_cost,
            self.ratio(),
            self.projected_gradient_norm,
            self.iterations,
            self.converged,
            self.best_start,
            self.starts,
            self.start_spread,
            self.closed_loop_finite
        )
    }

    fn parse_row(line: &str) -> Option<Self> {
        let c: Vec<&str> = line.split(',').collect();
        if c.len() != 11 {
            return None;
        }
        Some(Self {
            index: c[0].parse().ok()?,
            closed_loop_cost: c[1].parse().ok()?,
            optimal_cost: c[2].parse().ok()?,
            projected_gradient_norm: c[4].parse().ok()?,
            iterations: c[5].parse().ok()?,
            converged: c[6].parse().ok()?,
            best_start: c[7].to_owned(),
            starts: c[8].parse().ok()?,
            start_spread: c[9].parse().ok()?,
            closed_loop_finite: c[10].parse().ok()?,
        })
    }
}

/// Everything the per-state results depend on (`inputs.json`); a resumed run must match.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CertifyInputs {
    /// `weights` (f64 control law) or `blob` (deployed arithmetic).
    pub controller: String,
    /// SHA-256 of the weights or blob file.
    pub controller_sha256: String,
    /// Element type of the arithmetic (`f64`, or the blob's `f32`, `f16`, `int8`).
    pub arithmetic: String,
    /// The blob's fixed-point iteration (`gradient`/`newton`); the weights' own method
    /// for `--weights`.
    pub solver: String,
    /// The certificate's seed.
    pub seed: u64,
    /// Its ChaCha8 stream.
    pub stream: u64,
    /// Optimizer tolerance.
    pub tol: f64,
    /// Optimizer iteration cap.
    pub max_iters: usize,
    /// Perturbed starts.
    pub perturbed: usize,
    /// Their spread.
    pub perturb_scale: f64,
}

/// The certificate as written to `certificate.json`.
#[derive(Clone, Debug, Serialize)]
pub struct Certificate {
    /// `jfb-certificate`.
    pub format: &'static str,
    /// 1.
    pub version: u32,
    /// The statement in one sentence.
    pub statement: String,
    /// The problem (its description).
    pub problem: String,
    /// The controller file.
    pub controller_path: String,
    /// N.
    pub count: usize,
    /// k: states that failed (ratio above R, optimum not converged, or not finite).
    pub failures: usize,
    /// Of which: optimum not converged.
    pub unconverged: usize,
    /// Of which: a non-finite cost or a non-positive optimum.
    pub non_finite: usize,
    /// ε: with confidence 1 − β, the failure probability is at most ε.
    pub epsilon: f64,
    /// β.
    pub beta: f64,
    /// 1 − β.
    pub confidence: f64,
    /// R.
    pub ratio_bound: f64,
    /// Mean of the per-state ratios (finite ones).
    pub mean_ratio: f64,
    /// Mean closed-loop cost / mean optimum.
    pub ratio_of_means: f64,
    /// The largest per-state ratio (finite ones).
    pub worst_ratio: f64,
    /// The worst states: (index, ratio), worst first.
    pub worst_states: Vec<(usize, f64)>,
    /// Largest spread between the starts' final costs.
    pub largest_start_spread: f64,
    /// Largest projected-gradient norm of a best start.
    pub largest_projected_gradient_norm: f64,
    /// `--max-epsilon`, when given.
    pub max_epsilon: Option<f64>,
    /// ε ≤ `max_epsilon` (None without it).
    pub passed: Option<bool>,
    /// The source tree's commit (`git rev-parse HEAD`, `-dirty` with local changes;
    /// `unknown` without git).
    pub commit: String,
    /// host-trainer's version.
    pub version_of_host_trainer: &'static str,
    /// Wall-clock seconds of this process's part of the work.
    pub wall_seconds: f64,
    /// Worker threads.
    pub threads: usize,
    /// The inputs (seed, stream, controller hash, optimizer).
    pub inputs: CertifyInputs,
}

/// A controller whose closed loop is certified.
enum Subject<'a> {
    /// The f64 control law of `eval`.
    Weights(Engine<'a, HostProblem<f64>>),
    /// A blob in the simulator's nominal closed loop.
    Blob {
        blob: &'a LoadedBlob,
        closed_loop: ClosedLoop,
        method: Method,
    },
}

/// The closed-loop cost, the controls (nt × m) and whether it stayed finite.
type ClosedLoopRun = (f64, Vec<f64>, bool);

impl Subject<'_> {
    fn run(
        &self,
        policy: &mut Option<firmware_sim::policy::BlobPolicy<'_>>,
        index: usize,
        z0: &[f64],
    ) -> Result<ClosedLoopRun, Error> {
        match self {
            Subject::Weights(engine) => {
                let t = engine.trajectory(z0)?;
                let finite = t.cost.is_finite() && t.controls.iter().all(|u| u.is_finite());
                Ok((t.cost, t.controls, finite))
            }
            Subject::Blob { closed_loop, .. } => {
                let policy = policy
                    .as_mut()
                    .ok_or_else(|| Error::runtime("the blob's policy was not built"))?;
                let (t, r) = closed_loop
                    .run(policy, index, z0)
                    .map_err(|e| Error::runtime(format!("closed loop of state {index}: {e}")))?;
                Ok((r.cost, t.controls.concat(), r.finite))
            }
        }
    }

    fn policy(&self) -> Result<Option<firmware_sim::policy::BlobPolicy<'_>>, Error> {
        match self {
            Subject::Weights(_) => Ok(None),
            Subject::Blob { blob, method, .. } => {
                let mut p = blob
                    .policy()
                    .map_err(|e| Error::runtime(format!("the blob's controller: {e}")))?;
                p.set_method(*method);
                Ok(Some(p))
            }
        }
    }
}

/// The optimizer's side of a certificate.
#[derive(Clone, Copy, Debug)]
pub struct OptimumSettings {
    /// L-BFGS settings (tolerance, iteration cap).
    pub open_loop: OpenLoopSettings,
    /// Random starts besides the closed loop and u = 0.
    pub perturbed: usize,
    /// Their spread.
    pub perturb_scale: f64,
    /// The seed of the random starts (with the state's index).
    pub seed: u64,
}

/// One state: the closed loop, then the optimum from its controls, u = 0 and the
/// perturbed starts.
fn certify_state(
    subject: &Subject<'_>,
    policy: &mut Option<firmware_sim::policy::BlobPolicy<'_>>,
    model: &HostProblem<f64>,
    index: usize,
    z0: &[f64],
    settings: &OptimumSettings,
) -> Result<StateRecord, Error> {
    let (cost, controls, finite) = subject.run(policy, index, z0)?;
    let mut starts = Vec::with_capacity(2 + settings.perturbed);
    if controls.iter().all(|u| u.is_finite()) {
        starts.push(Start::Controls(controls));
    }
    starts.push(Start::Zero);
    starts.extend((0..settings.perturbed).map(|k| Start::Perturbed {
        scale: settings.perturb_scale,
        seed: host_support::states::epoch_seed(settings.seed ^ index as u64, k as u64 + 1),
    }));
    let names: Vec<&'static str> = starts.iter().map(Start::name).collect();
    let best = best_of_starts(model, z0, &starts, &settings.open_loop)?;
    let b = &best.best;
    Ok(StateRecord {
        index,
        closed_loop_cost: cost,
        optimal_cost: b.cost,
        projected_gradient_norm: b.projected_gradient_norm,
        iterations: b.iterations,
        converged: b.projected_gradient_norm <= settings.open_loop.tolerance,
        best_start: names
            .get(best.best_start)
            .copied()
            .unwrap_or("?")
            .to_owned(),
        starts: best.costs.len(),
        start_spread: best.spread(),
        closed_loop_finite: finite,
    })
}

/// The counts and the bound of a set of records at ratio `r` and confidence 1 − β.
#[derive(Clone, Debug, PartialEq)]
pub struct Tally {
    /// N.
    pub count: usize,
    /// k.
    pub failures: usize,
    /// Failures whose optimum did not converge.
    pub unconverged: usize,
    /// Failures with a non-finite cost or a non-positive optimum.
    pub non_finite: usize,
    /// ε.
    pub epsilon: f64,
    /// Mean of the finite ratios.
    pub mean_ratio: f64,
    /// Mean closed-loop cost / mean optimum over the states where both are finite.
    pub ratio_of_means: f64,
    /// The worst states (index, ratio), worst first, at most [`WORST_SHOWN`].
    pub worst: Vec<(usize, f64)>,
}

/// Counts the failures of `records` at ratio `r` and bounds their probability at
/// confidence 1 − `beta`.
pub fn tally(records: &[StateRecord], r: f64, beta: f64) -> Result<Tally, Error> {
    let failures = records.iter().filter(|s| !s.passes(r)).count();
    let unconverged = records.iter().filter(|s| !s.converged).count();
    let non_finite = records
        .iter()
        .filter(|s| !(s.closed_loop_finite && s.ratio().is_finite()))
        .count();
    let epsilon = bound::clopper_pearson_upper(records.len() as u64, failures as u64, beta)
        .map_err(|e| Error::runtime(format!("the binomial bound: {e}")))?;
    let finite: Vec<&StateRecord> = records.iter().filter(|s| s.ratio().is_finite()).collect();
    let denom = finite.len().max(1) as f64;
    let mean_ratio = finite.iter().map(|s| s.ratio()).sum::<f64>() / denom;
    let ratio_of_means = finite.iter().map(|s| s.closed_loop_cost).sum::<f64>()
        / finite.iter().map(|s| s.optimal_cost).sum::<f64>();
    let mut worst: Vec<(usize, f64)> = finite.iter().map(|s| (s.index, s.ratio())).collect();
    worst.sort_by(|a, b| b.1.total_cmp(&a.1).then(a.0.cmp(&b.0)));
    worst.truncate(WORST_SHOWN);
    Ok(Tally {
        count: records.len(),
        failures,
        unconverged,
        non_finite,
        epsilon,
        mean_ratio,
        ratio_of_means,
        worst,
    })
}

/// A fraction as a percentage with enough digits to tell it from its neighbours.
fn percent(x: f64) -> String {
    let p = 100.0 * x;
    if p == 0.0 {
        "0%".to_owned()
    } else if p >= 0.1 {
        format!("{p:.2}%")
    } else {
        format!("{p:.2e}%")
    }
}

/// β in the statement: `1e-6` rather than `9.99999999999e-7` when the confidence was
/// given as 0.999999.
fn format_beta(beta: f64) -> String {
    let short = format!("{beta:.6e}");
    let (mantissa, exp) = short.split_once('e').unwrap_or((&short, "0"));
    let mantissa = mantissa.trim_end_matches('0').trim_end_matches('.');
    if exp == "0" {
        mantissa.to_owned()
    } else {
        format!("{mantissa}e{exp}")
    }
}

/// The one-sentence statement.
pub fn statement(problem: &str, t: &Tally, r: f64, beta: f64) -> String {
    format!(
        "with confidence 1 − {}, at least {} of the initial states drawn from the initial distribution of the {} have closed-loop cost ≤ {r} × the optimum (N = {}, k = {} failed, ε = {})",
        format_beta(beta),
        percent(1.0 - t.epsilon),
        problem,
        t.count,
        t.failures,
        percent(t.epsilon)
    )
}

/// The commit of the source tree this binary was built from, read at run time (`git
/// rev-parse HEAD` in the crate's directory, `-dirty` when `git status` shows changes
/// to tracked files); `unknown` without git or outside a checkout.
pub fn source_commit() -> String {
    let dir = env!("CARGO_MANIFEST_DIR");
    let git = |args: &[&str]| {
        std::process::Command::new("git")
            .arg("-C")
            .arg(dir)
            .args(args)
            .output()
            .ok()
            .filter(|o| o.status.success())
            .map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned())
    };
    match git(&["rev-parse", "HEAD"]) {
        Some(head) if !head.is_empty() => {
            let dirty = git(&["status", "--porcelain", "--untracked-files=no"])
                .is_some_and(|s| !s.is_empty());
            if dirty {
                format!("{head}-dirty")
            } else {
                head
            }
        }
        _ => "unknown".to_owned(),
    }
}

/// The checks of `certify`'s flags that need no file.
fn check_flags(args: &CertifyArgs) -> Result<f64, Error> {
    if args.count == 0 {
        return Err(Error::usage(
            "--count 0 is not valid: a certificate needs at least 1 state (1,375 certify ε = 1% at confidence 1 − 1e-6 when none fails)",
        ));
    }
    crate::cli::count_limit("count", &controller_core::limits::STATE_COUNT, args.count)?;
    if !(args.ratio.is_finite() && args.ratio >= 1.0) {
        return Err(Error::Usage(format!(
            "--ratio {} is not valid: R bounds closed-loop cost / optimum, which is at least 1 (the closed loop's controls are a start of the optimum); give a finite R ≥ 1, e.g. 1.05",
            args.ratio
        )));
    }
    if !(args.confidence > 0.0 && args.confidence < 1.0) {
        return Err(Error::Usage(format!(
            "--confidence {} is not valid: it is 1 − β, strictly between 0 and 1 (e.g. 0.999999 for β = 1e-6)",
            args.confidence
        )));
    }
    let beta = 1.0 - args.confidence;
    if let Some(e) = args.max_epsilon {
        if !(e > 0.0 && e <= 1.0) {
            return Err(Error::Usage(format!(
                "--max-epsilon {e} is not valid: it is the largest acceptable fraction of failing states, in (0, 1]"
            )));
        }
    }
    if !(args.tol.is_finite() && args.tol > 0.0 && args.tol <= MAX_OPTIMAL_TOL) {
        return Err(Error::Usage(format!(
            "--tol {:e} is not valid: the optimizer tolerance must be greater than 0 and at most {MAX_OPTIMAL_TOL}; omit --tol to use the default",
            args.tol
        )));
    }
    if args.max_iters == 0 {
        return Err(Error::usage(
            "--max-iters 0 is not valid: the optimizer needs at least 1 iteration; omit --max-iters to use the default",
        ));
    }
    crate::cli::count_limit(
        "max-iters",
        &controller_core::limits::OPTIMIZER_ITERATIONS,
        args.max_iters,
    )?;
    crate::cli::count_limit(
        "perturbed",
        &controller_core::limits::PERTURBED_STARTS,
        args.perturbed,
    )?;
    if !(args.perturb_scale.is_finite()
        && args.perturb_scale > 0.0
        && args.perturb_scale <= MAX_PERTURB_SCALE)
    {
        return Err(Error::Usage(format!(
            "--perturb-scale {:e} is not valid: the spread must be greater than 0 and at most {MAX_PERTURB_SCALE} half-widths of the bounds; omit it to use 0.3",
            args.perturb_scale
        )));
    }
    if args.out.exists() && !args.out.is_dir() {
        return Err(Error::Usage(format!(
            "--out {} is a file, not a directory; certify writes certificate.json, per_state.csv, states.csv and figures/ into a directory, so choose a directory path",
            args.out.display()
        )));
    }
    host_support::guard::check_output_dir("out", &args.out, &OUTPUT_FILES)?;
    Ok(beta)
}

/// What `certify` returns to a library caller (the quickstart).
#[derive(Clone, Debug)]
pub struct Outcome {
    /// The certificate written.
    pub certificate: Certificate,
    /// The per-state results, in state order.
    pub records: Vec<StateRecord>,
}

/// `certify`: checks the flags and the controller, draws the states, certifies each
/// (resuming from `per_state.csv` with `--resume`), writes the outputs, prints the
/// statement; exit code 1 when `--max-epsilon` is given and ε exceeds it.
pub fn run_certify(args: &CertifyArgs) -> Result<Outcome, Error> {
    let outcome = certify(args)?;
    if outcome.certificate.passed == Some(false) {
        return Err(Error::Runtime(format!(
            "the certificate fails: ε = {} exceeds --max-epsilon {} ({} of {} states failed at R = {})",
            percent(outcome.certificate.epsilon),
            percent(outcome.certificate.max_epsilon.unwrap_or(1.0)),
            outcome.certificate.failures,
            outcome.certificate.count,
            outcome.certificate.ratio_bound
        )));
    }
    Ok(outcome)
}

/// The work of [`run_certify`] without the exit status of `--max-epsilon`.
pub fn certify(args: &CertifyArgs) -> Result<Outcome, Error> {
    let beta = check_flags(args)?;
    let (path, kind) = match (&args.weights, &args.blob) {
        (Some(p), None) => (p.clone(), "weights"),
        (None, Some(p)) => (p.clone(), "blob"),
        _ => {
            return Err(Error::usage(
                "give exactly one of --weights FILE (a run's weights.json) and --blob FILE (a controller blob)",
            ))
        }
    };
    let bytes = host_support::guard::read_limited(
        &path,
        host_support::guard::MAX_BLOB_FILE_BYTES.max(1 << 30),
        "controller file",
    )
    .map_err(|e| Error::input(&path, format!("cannot read the {kind} file: {e}")))?;
    let sha256 = host_support::hash::sha256_hex(&bytes);
    configure_threads(args.threads)?;

    // The controller and its problem.
    let (header, model, blob, weights) = if kind == "blob" {
        let blob = LoadedBlob::new(bytes).map_err(|e| {
            Error::input(&path, format!("not a usable controller blob: {e}; pass a blob written by `train` or `export` (or --weights for a run's weights.json)"))
        })?;
        let header = blob
            .controller()
            .map_err(|e| Error::input(&path, format!("not a usable controller blob: {e}")))?
            .header()
            .clone();
        let model = HostProblem::from_record(&header.problem)
            .map_err(|e| Error::input(&path, format!("the blob's problem: {e}")))?;
        (header, model, Some(blob), None)
    } else {
        let text = String::from_utf8(bytes).map_err(|_| {
            Error::input(
                &path,
                "is not UTF-8 text; pass a run's weights.json (or --blob for a controller blob)",
            )
        })?;
        let (header, params) = crate::export::weights_from_json(&text).map_err(|e| {
            Error::input(
                &path,
                format!("{e}; pass a run's weights.json (or --blob for a controller blob)"),
            )
        })?;
        let model = crate::export::header_problem(&header)
            .map_err(|e| Error::input(&path, e.to_string()))?;
        (header, model, None, Some(params))
    };
    let problem_name = crate::config::ProblemConfig::from_host(&model).describe();
    let inputs = CertifyInputs {
        controller: kind.to_owned(),
        controller_sha256: sha256,
        arithmetic: if kind == "blob" {
            header.payload.element.name().to_owned()
        } else {
            "f64".to_owned()
        },
        solver: if kind == "blob" {
            format!("{:?}", args.solver).to_lowercase()
        } else {
            "gradient".to_owned()
        },
        seed: args.seed,
        stream: CERTIFICATE_STREAM,
        tol: args.tol,
        max_iters: args.max_iters,
        perturbed: args.perturbed,
        perturb_scale: args.perturb_scale,
    };

    // The output directory, its lock, and what a previous run left.
    let out = &args.out;
    let existing = [CERTIFICATE_FILE, PER_STATE_FILE, INPUTS_FILE]
        .iter()
        .any(|f| out.join(f).exists());
    if existing && !args.resume {
        return Err(Error::Usage(format!(
            "--out {} already holds a certificate; add --resume to continue or re-evaluate it (a new --ratio or --confidence needs no new work), or choose another --out directory",
            out.display()
        )));
    }
    host_support::atomic::ensure_dir(out)?;
    host_support::atomic::ensure_dir(&out.join("figures"))?;
    let _lock = host_support::guard::lock_run_dir(out)?;
    if args.resume && !out.join(INPUTS_FILE).exists() && out.join(PER_STATE_FILE).exists() {
        // Without inputs.json nothing says which controller and states the rows are of;
        // starting again would overwrite them without a word.
        return Err(Error::Usage(format!(
            "--resume: {} holds {PER_STATE_FILE} but no {INPUTS_FILE}, so it cannot tell which controller, states and optimizer the rows are of; remove {PER_STATE_FILE} and {CERTIFICATE_FILE} to start again, or choose another --out directory",
            out.display()
        )));
    }
    let mut records = if args.resume && out.join(INPUTS_FILE).exists() {
        load_previous(out, &inputs)?
    } else {
        Vec::new()
    };
    if records.len() > args.count {
        // Cutting per_state.csv to a smaller --count would throw solved states away.
        return Err(Error::Usage(format!(
            "--resume with --count {}: {} already holds {} solved states; pass --count {} or more (a larger --count continues the same stream of states), or choose another --out directory for a smaller certificate",
            args.count,
            out.display(),
            records.len(),
            records.len()
        )));
    }
    host_support::atomic::write_json_atomic(&out.join(INPUTS_FILE), &inputs)?;

    // The states: stream CERTIFICATE_STREAM of --seed; the first N of a larger N are the
    // same, so --count may grow on --resume.
    let n = model.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    model.initial_mean(&mut mean)?;
    model.initial_std(&mut std)?;
    let states = host_support::states::sample_states_on_stream(
        &mean,
        &std,
        args.count,
        args.seed,
        CERTIFICATE_STREAM,
    )?;
    write_states(&out.join(STATES_FILE), &states)?;

    let subject = match (&weights, &blob) {
        (Some(params), _) => {
            let mut config = EngineConfig::new(GradientMode::Implicit, header.solver);
            config.warm_start = WarmStart::PreviousStep;
            config.method = Method::default();
            Subject::Weights(Engine::new(&model, header.network, params, config)?)
        }
        (None, Some(blob)) => Subject::Blob {
            blob,
            closed_loop: ClosedLoop::new(model.clone(), Scenario::Nominal)
                .map_err(|e| Error::runtime(format!("the nominal closed loop: {e}")))?,
            method: args.solver.into(),
        },
        (None, None) => return Err(Error::runtime("no controller was loaded")),
    };
    let settings = OptimumSettings {
        open_loop: OpenLoopSettings {
            tolerance: args.tol,
            max_iter: args.max_iters,
            ..OpenLoopSettings::default()
        },
        perturbed: args.perturbed,
        perturb_scale: args.perturb_scale,
        seed: args.seed,
    };

    let started = Instant::now();
    let bar = progress_bar(args.count, records.len(), args.quiet);
    while records.len() < args.count {
        let from = records.len();
        let to = (from + CHUNK).min(args.count);
        let chunk: Vec<StateRecord> = (from..to)
            .into_par_iter()
            .map_init(
                || subject.policy(),
                |policy, i| {
                    let policy = policy.as_mut().map_err(|e| Error::runtime(e.to_string()))?;
                    let z0 = states
                        .get(i)
                        .ok_or_else(|| Error::runtime(format!("state {i} was not drawn")))?;
                    let r = certify_state(&subject, policy, &model, i, z0, &settings);
                    bar.inc(1);
                    r
                },
            )
            .collect::<Result<_, _>>()?;
        records.extend(chunk);
        write_per_state(out, &records)?;
    }
    bar.finish_and_clear();
    let wall = started.elapsed().as_secs_f64();

    let t = tally(&records, args.ratio, beta)?;
    let stmt = statement(&problem_name, &t, args.ratio, beta);
    let certificate = Certificate {
        format: "jfb-certificate",
        version: 1,
        statement: stmt.clone(),
        problem: problem_name,
        controller_path: path.display().to_string(),
        count: t.count,
        failures: t.failures,
        unconverged: t.unconverged,
        non_finite: t.non_finite,
        epsilon: t.epsilon,
        beta,
        confidence: args.confidence,
        ratio_bound: args.ratio,
        mean_ratio: t.mean_ratio,
        ratio_of_means: t.ratio_of_means,
        worst_ratio: t.worst.first().map_or(f64::NAN, |w| w.1),
        worst_states: t.worst.clone(),
        largest_start_spread: records.iter().map(|s| s.start_spread).fold(0.0, f64::max),
        largest_projected_gradient_norm: records
            .iter()
            .map(|s| s.projected_gradient_norm)
            .fold(0.0, f64::max),
        max_epsilon: args.max_epsilon,
        passed: args.max_epsilon.map(|e| t.epsilon <= e),
        commit: source_commit(),
        version_of_host_trainer: env!("CARGO_PKG_VERSION"),
        wall_seconds: wall,
        threads: rayon::current_num_threads(),
        inputs,
    };
    figure::ratio_figure(&records, &certificate, &out.join(FIGURE_FILE))?;
    host_support::atomic::write_json_atomic(&out.join(CERTIFICATE_FILE), &certificate)?;
    if !args.quiet {
        eprintln!(
            "mean ratio {:.4}, worst {:.4} (state {}); {} unconverged optima; largest spread between starts {:.2e}; {:.1} s; wrote {}/{{{CERTIFICATE_FILE}, {PER_STATE_FILE}, {STATES_FILE}, {FIGURE_FILE}}}",
            t.mean_ratio,
            certificate.worst_ratio,
            t.worst.first().map_or_else(|| "-".to_owned(), |w| w.0.to_string()),
            t.unconverged,
            certificate.largest_start_spread,
            wall,
            out.display()
        );
    }
    println!("certificate: {stmt}");
    Ok(Outcome {
        certificate,
        records,
    })
}

fn progress_bar(total: usize, done: usize, quiet: bool) -> indicatif::ProgressBar {
    use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};
    let target = if quiet {
        ProgressDrawTarget::hidden()
    } else {
        ProgressDrawTarget::stderr()
    };
    let bar = ProgressBar::with_draw_target(Some(total as u64), target);
    if let Ok(style) = ProgressStyle::with_template(
        "[{elapsed_precise}] {bar:30.cyan/blue} state {pos}/{len} ETA {eta_precise}",
    ) {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_position(done as u64);
    bar.reset_eta();
    bar
}

/// Writes `per_state.csv` atomically (rows in state order).
fn write_per_state(out: &Path, records: &[StateRecord]) -> Result<(), Error> {
    let mut csv = String::with_capacity(200 * (records.len() + 1));
    csv.push_str(PER_STATE_HEADER);
    csv.push('\n');
    for r in records {
        csv.push_str(&r.csv_row());
    }
    host_support::atomic::write_atomic(&out.join(PER_STATE_FILE), csv.as_bytes())?;
    Ok(())
}

/// The records of a previous run in `out`, after checking that it certified the same
/// controller with the same states and optimizer.
fn load_previous(out: &Path, inputs: &CertifyInputs) -> Result<Vec<StateRecord>, Error> {
    let path = out.join(INPUTS_FILE);
    let text = std::fs::read_to_string(&path)
        .map_err(|e| Error::input(&path, format!("cannot read it: {e}")))?;
    let previous: CertifyInputs = serde_json::from_str(&text).map_err(|e| {
        Error::input(
            &path,
            format!("is not a certificate's inputs ({e}); choose another --out directory"),
        )
    })?;
    if &previous != inputs {
        return Err(Error::Usage(format!(
            "--resume: {} was started with other inputs ({}); the per-state results would not be comparable. Use the same controller, --seed, --tol, --max-iters, --perturbed, --perturb-scale and --solver, or choose another --out directory",
            out.display(),
            differences(&previous, inputs)
        )));
    }
    let csv_path = out.join(PER_STATE_FILE);
    if !csv_path.exists() {
        return Ok(Vec::new());
    }
    let text = std::fs::read_to_string(&csv_path)
        .map_err(|e| Error::input(&csv_path, format!("cannot read it: {e}")))?;
    let mut lines = text.lines();
    if lines.next() != Some(PER_STATE_HEADER) {
        return Err(Error::input(
            &csv_path,
            "does not start with certify's header; remove it to start the certificate again",
        ));
    }
    let mut records = Vec::new();
    for (i, line) in lines.enumerate() {
        let r = StateRecord::parse_row(line).filter(|r| r.index == i).ok_or_else(|| {
            Error::input(
                &csv_path,
                format!(
                    "line {} is not a row of state {i}; remove the file to start the certificate again",
                    i + 2
                ),
            )
        })?;
        records.push(r);
    }
    Ok(records)
}

/// The fields in which two inputs differ, named as their flags.
fn differences(a: &CertifyInputs, b: &CertifyInputs) -> String {
    let mut d = Vec::new();
    if a.controller != b.controller || a.controller_sha256 != b.controller_sha256 {
        d.push(format!(
            "controller {} sha256 {}… now {} {}…",
            a.controller,
            &a.controller_sha256.get(..12).unwrap_or(""),
            b.controller,
            &b.controller_sha256.get(..12).unwrap_or("")
        ));
    }
    for (name, x, y) in [
        ("--seed", a.seed.to_string(), b.seed.to_string()),
        ("--tol", format!("{:e}", a.tol), format!("{:e}", b.tol)),
        (
            "--max-iters",
            a.max_iters.to_string(),
            b.max_iters.to_string(),
        ),
        (
            "--perturbed",
            a.perturbed.to_string(),
            b.perturbed.to_string(),
        ),
        (
            "--perturb-scale",
            a.perturb_scale.to_string(),
            b.perturb_scale.to_string(),
        ),
        ("--solver", a.solver.clone(), b.solver.clone()),
        ("stream", a.stream.to_string(), b.stream.to_string()),
    ] {
        if x != y {
            d.push(format!("{name} {x}, now {y}"));
        }
    }
    d.join("; ")
}

/// The records of states given by the caller (not a certificate's fresh draws): the
/// quickstart's gap on its own states. `blob` is the controller in its deployed
/// arithmetic.
pub fn gap_on_states(
    blob_path: &Path,
    states: &StateSet,
    settings: &OptimumSettings,
) -> Result<Vec<StateRecord>, Error> {
    let blob = firmware_sim::commands::load_blob(blob_path)?;
    let header = blob
        .controller()
        .map_err(|e| Error::input(blob_path, format!("not a usable controller blob: {e}")))?
        .header()
        .clone();
    let model = HostProblem::from_record(&header.problem)
        .map_err(|e| Error::input(blob_path, format!("the blob's problem: {e}")))?;
    let subject = Subject::Blob {
        blob: &blob,
        closed_loop: ClosedLoop::new(model.clone(), Scenario::Nominal)
            .map_err(|e| Error::runtime(format!("the nominal closed loop: {e}")))?,
        method: Method::Gradient,
    };
    (0..states.len())
        .into_par_iter()
        .map_init(
            || subject.policy(),
            |policy, i| {
                let policy = policy.as_mut().map_err(|e| Error::runtime(e.to_string()))?;
                let z0 = states
                    .get(i)
                    .ok_or_else(|| Error::runtime(format!("state {i} is missing")))?;
                certify_state(&subject, policy, &model, i, z0, settings)
            },
        )
        .collect()
}

/// The paths `certify` writes in `out`.
pub fn outputs(out: &Path) -> Vec<PathBuf> {
    [
        CERTIFICATE_FILE,
        PER_STATE_FILE,
        STATES_FILE,
        INPUTS_FILE,
        FIGURE_FILE,
    ]
    .iter()
    .map(|f| out.join(f))
    .collect()
}

#[cfg(test)]
mod tests;

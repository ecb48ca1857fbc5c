//! Fuzzing the decoder and the controller with blobs that carry a *valid* CRC but
//! hostile headers and payloads (issue 11).
//!
//! Every blob is built from a random small header whose fields are replaced, with some
//! probability each, by extreme values (0, −1, 1e-30, 1e30, 1e300, ∞, NaN, 2³²−1, …),
//! and in a quarter of the cases its encoded bytes are overwritten at random; the payload
//! mixes ordinary weights with huge, tiny and non-finite ones; the CRC is then made
//! valid. For every blob that [`Blob::decode`] accepts the test asserts:
//!
//! * the header has a work bound (`limits::work_bound`, what `firmware-sim inspect`
//!   prints);
//! * one control step (gradient or Newton solve, at an ordinary, a large or a
//!   non-finite state) returns a finite control or an error, never a panic;
//! * for an f16 or int8 payload (a fifth of the blobs each, written to the layout of
//!   their element type), the dequantized weights (`Blob::weight_iter`, what the host
//!   tools load) build the same controller;
//! * its iterations and halvings are within the bound, and so is its counted work: the
//!   problem's derivatives are called through a counting wrapper, and the evaluations of
//!   ∇_u𝓗 and its diagonal Hessian are at most the bound's `max_hamiltonian_evaluations`
//!   (1 + 2·max_iter), one prepared cache at most, nothing of the plant (no CPU-time
//!   limit: it failed under coverage and sanitizer builds, and measured the machine).
//!
//! `FUZZ_BLOBS=N FUZZ_SEED=S cargo test --release -p controller-core --test fuzz_blobs`
//! runs a longer campaign (the README's reliability section has the figures).

use controller_core::blob::v1::{BoundPatternV1, HeaderV1};
use controller_core::blob::{
    AlignedBytes, Blob, BlobHeader, ControlBound, ElementType, FORMAT_VERSION,
};
use controller_core::controller::RuntimeController;
use controller_core::fixed_point::Method;
use controller_core::limits::work_bound;
use controller_core::record::{Constants, Name, ProblemRecord};
use controller_core::record::{FromRecord, RecordError};
use controller_core::value_net::{f16, is_matrix};
use controller_core::Problem;
use controller_core::{
    Bicycles, DimensionError, FixedPointSettings, NetworkShape, ProblemModel, Quadrotor,
};
use std::cell::Cell;

mod common;
use common::{header_for, recrc, SplitMix};

const HOSTILE_F64: [f64; 16] = [
    0.0,
    -0.0,
    -1.0,
    1e-300,
    1e-30,
    1e-7,
    1e-6,
    1.0,
    1.5,
    1e3,
    1e6,
    1e30,
    1e300,
    f64::INFINITY,
    f64::NEG_INFINITY,
    f64::NAN,
];
const HOSTILE_U32: [u32; 10] = [0, 1, 2, 30, 31, 1000, 100_000, 100_001, 1 << 31, u32::MAX];
const HOSTILE_USIZE: [usize; 10] = [0, 1, 2, 3, 64, 1000, 1001, 4097, 1 << 31, usize::MAX];

/// The built-in problem with every call the controller makes to it counted: the
/// counted work of one control step, against the bound the decoder's header gives
/// (`limits::work_bound`), where a CPU-time limit used to stand (which coverage and
/// sanitizer builds, or a loaded machine, break).
struct Counting {
    problem: ProblemModel<f32>,
    /// Evaluations of ∇_u𝓗 (cached or not) and of its diagonal Hessian.
    evaluations: Cell<u64>,
    /// Calls of `prepare_hamiltonian` (once per solve at most).
    prepares: Cell<u64>,
    /// Calls of anything else that costs more than a field read (the dynamics, costs,
    /// projections, …): the controller's solve makes none but projections.
    projections: Cell<u64>,
    others: Cell<u64>,
}

impl Counting {
    fn reset(&self) {
        for c in [
            &self.evaluations,
            &self.prepares,
            &self.projections,
            &self.others,
        ] {
            c.set(0);
        }
    }
    fn count(c: &Cell<u64>) {
        c.set(c.get() + 1);
    }
}

impl FromRecord<f32> for Counting {
    fn from_record(record: &ProblemRecord) -> Result<Self, RecordError> {
        Ok(Counting {
            problem: ProblemModel::<f32>::from_record(record)?,
            evaluations: Cell::new(0),
            prepares: Cell::new(0),
            projections: Cell::new(0),
            others: Cell::new(0),
        })
    }
}

impl Problem<f32> for Counting {
    fn state_dim(&self) -> usize {
        self.problem.state_dim()
    }
    fn control_dim(&self) -> usize {
        self.problem.control_dim()
    }
    fn horizon(&self) -> f32 {
        self.problem.horizon()
    }
    fn steps(&self) -> usize {
        self.problem.steps()
    }
    fn dynamics(
        &self,
        t: f32,
        z: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        Self::count(&self.others);
        self.problem.dynamics(t, z, u, out)
    }
    fn running_cost(&self, t: f32, z: &[f32], u: &[f32]) -> Result<f32, DimensionError> {
        Self::count(&self.others);
        self.problem.running_cost(t, z, u)
    }
    fn terminal_cost(&self, z: &[f32]) -> Result<f32, DimensionError> {
        Self::count(&self.others);
        self.problem.terminal_cost(z)
    }
    fn control_bounds(&self, j: usize) -> Option<(f32, f32)> {
        self.problem.control_bounds(j)
    }
    fn project(&self, u: &mut [f32]) -> Result<(), DimensionError> {
        Self::count(&self.projections);
        self.problem.project(u)
    }
    fn hamiltonian_grad_u(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        Self::count(&self.evaluations);
        self.problem.hamiltonian_grad_u(t, z, p, u, out)
    }
    fn hamiltonian_cache_len(&self) -> usize {
        self.problem.hamiltonian_cache_len()
    }
    fn prepare_hamiltonian(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        cache: &mut [f32],
    ) -> Result<(), DimensionError> {
        Self::count(&self.prepares);
        self.problem.prepare_hamiltonian(t, z, p, cache)
    }
    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        Self::count(&self.evaluations);
        self.problem.hamiltonian_grad_u_cached(cache, u, out)
    }
    fn hessian_is_diagonal(&self) -> bool {
        self.problem.hessian_is_diagonal()
    }
    fn hamiltonian_hess_uu_diag(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        Self::count(&self.evaluations);
        self.problem.hamiltonian_hess_uu_diag(t, z, p, u, out)
    }
    fn initial_mean(&self, out: &mut [f32]) -> Result<(), DimensionError> {
        Self::count(&self.others);
        self.problem.initial_mean(out)
    }
    fn initial_std(&self, out: &mut [f32]) -> Result<(), DimensionError> {
        Self::count(&self.others);
        self.problem.initial_std(out)
    }
    fn target_error(&self, z: &[f32]) -> Result<f32, DimensionError> {
        Self::count(&self.others);
        self.problem.target_error(z)
    }
}

struct Fuzz {
    rng: SplitMix,
}

impl Fuzz {
    fn below(&mut self, n: u64) -> u64 {
        self.rng.next_u64() % n.max(1)
    }
    fn chance(&mut self, p: f64) -> bool {
        (self.rng.uniform() + 1.0) * 0.5 < p
    }
    fn f(&mut self, v: &mut f64, p: f64) {
        if self.chance(p) {
            *v = HOSTILE_F64[self.below(16) as usize];
        }
    }
    fn u(&mut self, v: &mut u32, p: f64) {
        if self.chance(p) {
            *v = HOSTILE_U32[self.below(10) as usize];
        }
    }
    fn z(&mut self, v: &mut usize, p: f64) {
        if self.chance(p) {
            *v = HOSTILE_USIZE[self.below(10) as usize];
        }
    }

    /// A valid small header, then hostile fields: in format version 2 (the problem
    /// record's constants, id, name and entries) or, a third of the time, version 1
    /// (the built-in model's fields). Returns the encoded header, its version, and the
    /// network and payload fields the payload is written for.
    fn header(&mut self) -> (Vec<u8>, u16, BlobHeader) {
        let bikes = self.chance(0.5);
        let mut problem = if bikes {
            ProblemModel::Bicycles(Bicycles::new(1 + self.below(3) as usize))
        } else {
            ProblemModel::Quadrotor(Quadrotor::default())
        };
        let solver = if bikes {
            FixedPointSettings::bicycles()
        } else {
            FixedPointSettings::quadrotor()
        };
        let n = problem.state_dim();
        let width = 1 + self.below(8) as usize;
        let depth = 1 + self.below(3) as usize;
        let rank = 1 + self.below(n as u64 + 1) as usize;
        let mut h = header_for(problem, width, depth, rank, solver);
        let p = 0.08;
        self.f(&mut h.solver.step_size, p);
        self.f(&mut h.solver.tol, p);
        self.u(&mut h.solver.max_iter, p);
        self.u(&mut h.solver.max_halvings, p);
        let v1 = self.chance(1.0 / 3.0);
        if v1 {
            match &mut problem {
                ProblemModel::Quadrotor(q) => {
                    self.f(&mut q.mass, p);
                    self.f(&mut q.gravity, p);
                    self.f(&mut q.beta, p);
                    self.f(&mut q.terminal_weight, p);
                    let i = self.below(12) as usize;
                    self.f(&mut q.target[i], p);
                    self.f(&mut q.initial_std, p);
                    self.f(&mut q.horizon, p);
                    self.z(&mut q.steps, p);
                }
                ProblemModel::Bicycles(b) => {
                    self.z(&mut b.count, p / 2.0);
                    self.f(&mut b.wheelbase, p);
                    self.f(&mut b.steer_max, p);
                    self.f(&mut b.accel_max, p);
                    self.f(&mut b.radius, p);
                    self.f(&mut b.tracking_weight, p);
                    self.f(&mut b.interaction_weight, p);
                    self.f(&mut b.interaction_radius, p);
                    self.f(&mut b.terminal_weight, p);
                    self.f(&mut b.initial_std, p);
                    self.f(&mut b.horizon, p);
                    self.z(&mut b.steps, p);
                }
            }
        } else {
            self.record(&mut h.problem, p);
        }
        // Keep the derived fields consistent most of the time, so that the hostile
        // values reach the checks behind them.
        if self.chance(0.1) {
            let mut s: NetworkShape = h.network;
            self.z(&mut s.width, 0.5);
            self.z(&mut s.depth, 0.5);
            self.z(&mut s.rank, 0.5);
            self.z(&mut s.input_dim, 0.3);
            h.network = s;
            if let Some(len) = s.param_count().and_then(|c| u32::try_from(c).ok()) {
                if self.chance(0.7) {
                    h.payload.len = len;
                }
            }
        }
        if self.chance(0.05) {
            self.u(&mut h.payload.len, 1.0);
        }
        if self.chance(0.05) {
            self.u(&mut h.state_dim, 1.0);
        }
        if self.chance(0.05) {
            self.u(&mut h.control_dim, 1.0);
        }
        if self.chance(0.03) {
            h.bounds.clear();
        }
        if let Some(b) = h.bounds.first_mut().filter(|_| self.chance(0.03)) {
            b.lower = Some(HOSTILE_F64[self.below(16) as usize]);
        }
        h.payload.element = match self.below(5) {
            0 => ElementType::F16Le,
            1 => ElementType::I8RowScaled,
            _ => ElementType::F32Le,
        };
        let bytes = if v1 {
            let mut bounds = BoundPatternV1::new();
            for j in 0..if bikes { 2 } else { 4 } {
                let (lo, hi) = problem.control_bounds(j).unwrap_or((0.0, 0.0));
                let _ = bounds.push(ControlBound::from_pair(lo, hi));
            }
            let old = HeaderV1 {
                problem,
                state_dim: h.state_dim,
                control_dim: h.control_dim,
                network: h.network,
                activation: h.activation,
                solver: h.solver,
                bounds,
                provenance: h.provenance,
                payload: h.payload,
            };
            postcard::to_allocvec(&old).unwrap()
        } else {
            postcard::to_allocvec(&h).unwrap()
        };
        (bytes, if v1 { 1 } else { FORMAT_VERSION }, h)
    }

    /// Hostile constants (counts among them), ids, names and entries of a record.
    fn record(&mut self, r: &mut ProblemRecord, p: f64) {
        let names: Vec<Name> = r.constants.iter().map(|c| c.name).collect();
        for name in names {
            let mut v = r.get(name.as_str()).unwrap_or(0.0);
            if self.chance(p / 2.0) {
                let mut c = v as usize;
                self.z(&mut c, 1.0);
                v = c as f64;
            } else {
                self.f(&mut v, p);
            }
            r.constants.set(name.as_str(), v);
        }
        if self.chance(0.03) {
            r.id = HOSTILE_U32[self.below(10) as usize];
        }
        if self.chance(0.02) {
            r.name = Name::new(["quadrotor", "bicycles", "x", "unicycle"][self.below(4) as usize])
                .unwrap();
        }
        if self.chance(0.03) {
            // Drop one constant (the record then lacks it) or add an unknown one.
            let mut kept = Constants::new();
            let skip = self.below(r.constants.len() as u64 + 1) as usize;
            for (i, c) in r.constants.iter().enumerate() {
                if i != skip {
                    kept.push(c.name, c.value).unwrap();
                }
            }
            if self.chance(0.5) {
                let _ = kept.push(Name::new("extra").unwrap(), 1.0);
            }
            r.constants = kept;
        }
    }

    fn weight(&mut self) -> f32 {
        if self.chance(0.02) {
            [
                1e30f32,
                -1e38,
                1e-40,
                f32::MAX,
                0.0,
                f32::NAN,
                f32::INFINITY,
            ][self.below(7) as usize]
        } else {
            (self.rng.uniform() * 0.5) as f32
        }
    }

    /// The payload of `weights` in the header's element type (f32 as given; f16 rounded,
    /// so hostile values become ±∞; int8 with hostile values as row scales and random
    /// int8 entries, and a little non-zero padding now and then).
    fn payload(&mut self, body: &mut Vec<u8>, h: &BlobHeader, weights: &[f32]) {
        match h.payload.element {
            ElementType::F32Le => weights
                .iter()
                .for_each(|w| body.extend_from_slice(&w.to_le_bytes())),
            ElementType::F16Le => {
                weights
                    .iter()
                    .for_each(|&w| body.extend_from_slice(&f16::from_f32(w).to_le_bytes()));
                while !body.len().is_multiple_of(4) {
                    body.push(if self.chance(0.05) { 1 } else { 0 });
                }
            }
            ElementType::I8RowScaled => {
                let Ok(tensors) = h.network.tensors() else {
                    return;
                };
                // At most 64 KiB, like the f32 payload's 4096 weights: a hostile shape
                // gives a truncated payload, which the decoder must refuse.
                const CAP: usize = 1 << 16;
                let mut next = weights.iter().copied().cycle();
                for t in tensors {
                    if body.len() > CAP {
                        break;
                    }
                    if is_matrix(&t) {
                        for _ in 0..t.rows.min(CAP) {
                            let s = next.next().unwrap_or(0.0).abs() / 64.0;
                            body.extend_from_slice(&s.to_le_bytes());
                        }
                        for _ in 0..t.len().min(CAP) {
                            body.push(self.rng.next_u64() as u8);
                        }
                        while !body.len().is_multiple_of(4) {
                            body.push(if self.chance(0.05) { 1 } else { 0 });
                        }
                    } else {
                        for _ in 0..t.len().min(CAP) {
                            body.extend_from_slice(&next.next().unwrap_or(0.0).to_le_bytes());
                        }
                    }
                }
            }
        }
    }

    /// A blob with a valid CRC.
    fn blob(&mut self) -> Vec<u8> {
        let (header, version, h) = self.header();
        let len = (h.payload.len as usize).min(4096);
        let weights: Vec<f32> = (0..len).map(|_| self.weight()).collect();
        let mut body = b"JFBC".to_vec();
        body.extend_from_slice(&version.to_le_bytes());
        body.extend_from_slice(&header);
        let header_end = body.len();
        while !body.len().is_multiple_of(4) {
            body.push(0);
        }
        self.payload(&mut body, &h, &weights);
        if self.chance(0.25) {
            // Overwrite a few bytes of the header or the payload.
            for _ in 0..1 + self.below(4) {
                let end = if self.chance(0.8) {
                    header_end
                } else {
                    body.len()
                };
                let i = 6 + self.below(end.saturating_sub(6) as u64) as usize;
                if let Some(b) = body.get_mut(i) {
                    *b = self.rng.next_u64() as u8;
                }
            }
        }
        if self.chance(0.03) {
            let cut = self.below(body.len() as u64) as usize;
            body.truncate(cut.max(6));
        }
        recrc(body)
    }
}

#[derive(Default, Debug)]
struct Tally {
    blobs: u64,
    accepted: u64,
    /// Accepted blobs of format version 1 and 2.
    versions: [u64; 2],
    /// Accepted blobs with an f16 or int8 payload.
    compact: u64,
    controlled: u64,
    control_errors: u64,
    /// Converged, IterationLimit, NonFinite.
    terminations: [u64; 3],
    max_units: u64,
    /// The most evaluations of ∇_u𝓗 or its diagonal in one control step.
    max_evaluations: u64,
    /// The largest ratio of those evaluations to the bound's.
    max_ratio: f64,
}

fn campaign(count: u64, seed: u64) -> Tally {
    let mut fz = Fuzz {
        rng: SplitMix(seed),
    };
    let mut tally = Tally::default();
    for k in 0..count {
        let bytes = AlignedBytes::from(fz.blob());
        tally.blobs += 1;
        let Ok(blob) = Blob::decode(&bytes) else {
            continue;
        };
        tally.accepted += 1;
        tally.versions[usize::from(blob.version() == 2)] += 1;
        let bound = work_bound(blob.header()).expect("every accepted header has a work bound");
        let weights_buf: Vec<f32>;
        let loaded = if blob.element() == ElementType::F32Le {
            RuntimeController::<f32, Counting>::from_blob(&bytes)
        } else {
            tally.compact += 1;
            weights_buf = blob.weight_iter().collect();
            RuntimeController::from_parts(blob.header().clone(), &weights_buf)
        };
        let Ok(mut c) = loaded else {
            continue;
        };
        let newton = fz.chance(0.5);
        if newton {
            c.set_method(Method::Newton);
        }
        // Evaluations per iteration: ∇_u𝓗 at the candidate, and for Newton (which runs
        // where the Hessian is diagonal) its diagonal too.
        let per_iteration = if newton && c.problem().hessian_is_diagonal() {
            2
        } else {
            1
        };
        let n = c.state_dim();
        let scale = [1.0f32, 1e3, 1e30][fz.below(3) as usize];
        let mut z: Vec<f32> = (0..n).map(|_| scale * fz.rng.uniform() as f32).collect();
        if fz.chance(0.02) {
            z[0] = f32::NAN;
        }
        let mut u = vec![0.0f32; c.control_dim()];
        let mut scratch = vec![0.0f32; c.scratch_len()];
        c.problem().reset();
        let out = c.control(0.5, &z, &mut u, &mut scratch);
        match out {
            Ok(r) => {
                tally.controlled += 1;
                tally.terminations[r.termination as usize] += 1;
                assert!(
                    u.iter().all(|x| x.is_finite()),
                    "blob {k}: non-finite control {u:?} ({r:?})"
                );
                assert!(r.iterations <= bound.max_iterations, "blob {k}: {r:?}");
                assert!(r.halvings <= bound.max_halvings, "blob {k}: {r:?}");
                // The reported iterations account for the work: one evaluation at the
                // start, then `per_iteration` per iteration (accepted or rejected).
                let evaluations = c.problem().evaluations.get();
                assert!(
                    evaluations <= 1 + per_iteration * u64::from(r.iterations),
                    "blob {k}: {evaluations} evaluations of the Hamiltonian's derivatives in {} iterations ({r:?})",
                    r.iterations
                );
            }
            Err(_) => tally.control_errors += 1,
        }
        // The counted work, error or not: the solve's evaluations of ∇_u𝓗 and its
        // diagonal within the bound's, one prepared cache at most, one projection per
        // evaluation (and per halving) at most besides the warm start's (projected
        // before the first evaluation), and nothing else of the problem called.
        let p = c.problem();
        let evaluations = p.evaluations.get();
        assert!(
            evaluations <= bound.max_hamiltonian_evaluations,
            "blob {k}: {evaluations} evaluations of the Hamiltonian's derivatives for a bound of {}",
            bound.max_hamiltonian_evaluations
        );
        assert!(
            p.prepares.get() <= 1,
            "blob {k}: {} prepared caches",
            p.prepares.get()
        );
        assert!(
            p.projections.get()
                <= 1 + bound.max_hamiltonian_evaluations + u64::from(bound.max_halvings),
            "blob {k}: {} projections",
            p.projections.get()
        );
        assert_eq!(
            p.others.get(),
            0,
            "blob {k}: the solve called the model's plant functions"
        );
        tally.max_evaluations = tally.max_evaluations.max(evaluations);
        tally.max_ratio = tally
            .max_ratio
            .max(evaluations as f64 / bound.max_hamiltonian_evaluations as f64);
        tally.max_units = tally.max_units.max(bound.units);
    }
    tally
}

/// The CI campaign: 10⁵ blobs (about 2 s), or `FUZZ_BLOBS` of them from `FUZZ_SEED`.
#[test]
fn hostile_checksummed_blobs_give_bounded_honest_controls() {
    let count = std::env::var("FUZZ_BLOBS")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(100_000);
    let seed = std::env::var("FUZZ_SEED")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(11);
    let start = std::time::Instant::now();
    let t = campaign(count, seed);
    eprintln!(
        "fuzz: {} blobs (seed {seed}), {} accepted ({} version 1, {} f16 or int8), {} controlled ({} converged, {} at the iteration limit, {} non-finite fallbacks), {} control errors; largest bound {} units; at most {} Hamiltonian evaluations in a step, {:.3} of the bound's at most; {:.1} s",
        t.blobs,
        t.accepted,
        t.versions[0],
        t.compact,
        t.controlled,
        t.terminations[0],
        t.terminations[1],
        t.terminations[2],
        t.control_errors,
        t.max_units,
        t.max_evaluations,
        t.max_ratio,
        start.elapsed().as_secs_f64()
    );
    // The campaign must reach the controller often enough to mean something, with the
    // compact element types among the accepted blobs.
    assert!(t.accepted * 20 >= t.blobs, "{t:?}");
    assert!(t.compact * 10 >= t.accepted, "{t:?}");
    // Both format versions reach the controller.
    assert!(t.versions.iter().all(|&v| v * 10 >= t.accepted), "{t:?}");
    assert!(t.controlled * 40 >= t.blobs, "{t:?}");
    if (count, seed) == (100_000, 11) {
        // The campaign is deterministic: the README quotes CI's counts, and this keeps
        // the quote true.
        let readme = std::fs::read_to_string(
            std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"),
        )
        .unwrap();
        let readme = readme.split_whitespace().collect::<Vec<_>>().join(" ");
        let quote = format!(
            "seed 11: {} accepted by the decoder, of which {} load into a controller and are controlled with a finite control; no panic, no control error; the largest work bound {:.1e} units; at most {} evaluations",
            thousands(t.accepted),
            thousands(t.controlled),
            t.max_units as f64,
            thousands(t.max_evaluations),
        );
        assert!(t.control_errors == 0, "{t:?}");
        assert!(readme.contains(&quote), "README.md should say `{quote}`");
    }
}

/// `n` with a comma every three digits, as the README writes counts.
fn thousands(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

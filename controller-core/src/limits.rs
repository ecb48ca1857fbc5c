//! The one set of limits that every input passes: the blob decoder (`BlobHeader::validate`),
//! the controller's solver settings (`FixedPointSettings::is_valid`), the trainer's
//! flags and files and the simulator all check against these constants, so a value one
//! tool accepts is accepted by all of them.
//!
//! This module sits below the blob and the solver: it takes plain numbers (and the
//! [`NetworkShape`] it checks), never a blob header or solver
//! settings, so that `blob` and `fixed_point` can both call it without an import
//! circle. `FixedPointSettings::check` and `BlobHeader::validate` pass their fields in;
//! [`work_bound`] takes a [`StepDimensions`], which a `&BlobHeader` converts into.
//!
//! The limits exist so that an accepted input gives *bounded* work and memory and an
//! *honest* control: a blob with a valid CRC but hostile values (tol = 0 with
//! max_iter = 2³²−1, nt = 10⁹, 20,000 bicycles, α = 10⁻³⁰, a mass of 10³⁰⁰) must be
//! rejected by the decoder, not discovered by a control loop that never ends. Each limit
//! is a [`Limit`] whose `reason` says why it is where it is; the ranges are far wider
//! than any preset (α = 0.1, tol = 10⁻³ or 10⁻⁴, max_iter 500 or 1000, 20 halvings,
//! nt 60 to 250, width 128, depth 4).
//!
//! Every accepted blob has a worst-case work per control step, [`work_bound`], a
//! number `firmware-sim inspect` prints. Firmware can lower `max_iter` further at run
//! time (`Controller::set_settings`).

use core::fmt;

use crate::scalar::Real;
use crate::value_net::NetworkShape;

/// A closed range `[min, max]` for one quantity, with the reason for its ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Limit {
    /// What is limited (used in messages: "the fixed-point step size α").
    pub what: &'static str,
    /// The smallest accepted value.
    pub min: f64,
    /// The largest accepted value.
    pub max: f64,
    /// Why.
    pub reason: &'static str,
}

impl Limit {
    /// `Ok(v)` when `v` is finite and in `[min, max]`.
    pub fn check(&self, v: f64) -> Result<f64, LimitError> {
        if v.is_finite() && v >= self.min && v <= self.max {
            Ok(v)
        } else {
            Err(LimitError {
                limit: *self,
                value: v,
            })
        }
    }

    /// [`check`](Self::check) for a count (`usize` values beyond 2⁵³ round, which only
    /// matters far above every limit).
    pub fn check_count(&self, v: usize) -> Result<usize, LimitError> {
        self.check(v as f64).map(|_| v)
    }

    /// [`check`](Self::check) in a scalar type: the value as converted (a constant that
    /// overflows f32 becomes ∞ and is refused).
    /// The ends are converted to `S` too, so that `S::from_f64(min)` itself passes.
    pub fn check_real<S: Real>(&self, v: S) -> Result<S, LimitError> {
        let (lo, hi) = (S::from_f64(self.min), S::from_f64(self.max));
        if v.is_finite() && v >= lo && v <= hi {
            Ok(v)
        } else {
            Err(LimitError {
                limit: *self,
                value: v.to_f64(),
            })
        }
    }

    /// `true` when [`check`](Self::check) accepts `v`.
    pub fn contains(&self, v: f64) -> bool {
        self.check(v).is_ok()
    }
}

/// A value outside its [`Limit`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LimitError {
    /// The limit that was violated.
    pub limit: Limit,
    /// The value found (as f64).
    pub value: f64,
}

impl fmt::Display for LimitError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let l = &self.limit;
        write!(
            f,
            "{} is {:e}, outside the accepted range [{:e}, {:e}] ({})",
            l.what, self.value, l.min, l.max, l.reason
        )
    }
}

impl core::error::Error for LimitError {}

// ---------------------------------------------------------------------------------------
// Solver
// ---------------------------------------------------------------------------------------

/// α, the initial step of the gradient-ascent map.
pub const STEP_SIZE: Limit = Limit {
    what: "the fixed-point step size α",
    min: 1e-6,
    max: 1e3,
    reason: "below 1e-6 a step u + α∇𝓗 rounds to u in f32 for |u| ≳ 10 and the solve makes no progress \
             within max_iter; above 1e3 every step overshoots and only the halvings act; with at most \
             30 halvings α stays above 1e-15, a normal f32",
};

/// tol, the convergence tolerance on the residual ‖Π_U(u + α∇𝓗) − u‖/α.
pub const TOL: Limit = Limit {
    what: "the fixed-point tolerance",
    min: 0.0,
    max: 1.0,
    reason: "the residual is the size of the projected ∇_u𝓗; a tolerance above 1 accepts a control whose \
             Hamiltonian gradient is as large as the controls themselves (tol = 0 is allowed: every \
             solve then runs max_iter iterations, which is bounded)",
};

/// max_iter, the iteration cap of one solve (accepted and rejected steps).
pub const MAX_ITER: Limit = Limit {
    what: "the iteration cap max_iter",
    min: 1.0,
    max: 100_000.0,
    reason:
        "it bounds the time of one control step; 1e5 is 100 times the bicycles' preset of 1000 and \
             keeps the worst step of a 100-bicycle controller under a second on a Cortex-M4F",
};

/// max_halvings, how often the safeguard may halve α in one solve.
pub const MAX_HALVINGS: Limit = Limit {
    what: "the number of step halvings",
    min: 0.0,
    max: 30.0,
    reason:
        "2^-30 ≈ 1e-9: with α ≥ 1e-6 the smallest step stays a normal f32; docs/problems.md uses 20",
};

// ---------------------------------------------------------------------------------------
// Problem
// ---------------------------------------------------------------------------------------

/// nt, the number of time steps of the discretization.
pub const STEPS: Limit = Limit {
    what: "the number of time steps nt",
    min: 1.0,
    max: 100_000.0,
    reason:
        "a trajectory stores nt + 1 states and training tapes nt steps per sample; the presets use \
             60 to 250, and 1e5 keeps one 100-bicycle trajectory under 400 MB",
};

/// T, the time horizon.
pub const HORIZON: Limit = Limit {
    what: "the time horizon T",
    min: 1e-3,
    max: 1e4,
    reason:
        "h = T/nt must be a normal f32 step and the costs integrate over [0, T]; the presets use \
             1 and 4",
};

/// N, the number of bicycles.
pub const BICYCLES: Limit = Limit {
    what: "the number of bicycles N",
    min: 1.0,
    max: 1000.0,
    reason: "the state has 4N entries and the interaction's cell list holds 1024 bicycles; the \
             paper uses 5 and 20, the scaling study 100 and 1000",
};

/// K, the number of circles the bicycles are shared out over.
pub const CIRCLES: Limit = Limit {
    what: "the number of circles K of the bicycle layout",
    min: 1.0,
    max: 1000.0,
    reason: "at most one circle per bicycle (N ≤ 1000); the presets use 1",
};

/// n, the state dimension of any problem.
pub const STATE_DIM: Limit = Limit {
    what: "the state dimension n",
    min: 1.0,
    max: 4000.0,
    reason: "the network's input has n + 1 entries; 4000 is the state of 1000 bicycles",
};

/// m, the control dimension of any problem.
pub const CONTROL_DIM: Limit = Limit {
    what: "the control dimension m",
    min: 1.0,
    max: 4000.0,
    reason: "the fixed-point solve keeps 5m scalars and evaluates ∇_u𝓗 per iteration; 4000 is \
             twice the controls of 1000 bicycles",
};

/// Magnitude of any problem constant (masses, gravity, weights, radii, targets, spreads).
pub const CONSTANT: Limit = Limit {
    what: "a problem constant's magnitude",
    min: 0.0,
    max: 1e6,
    reason:
        "products of two constants and a state must stay finite in f32 (1e6·1e6·1e6 < 3.4e38); \
             physical values are within 1e-3 to 1e3",
};

/// Any real problem constant (gravity, a target coordinate, a radius), as a range of
/// values: [`CONSTANT`]'s magnitude with either sign.
pub const REAL_CONSTANT: Limit = Limit {
    what: "a real problem constant",
    min: -1e6,
    max: 1e6,
    reason: CONSTANT.reason,
};

/// A non-negative problem constant (a weight, a standard deviation).
pub const NONNEGATIVE_CONSTANT: Limit = Limit {
    what: "a non-negative problem constant",
    min: 0.0,
    max: 1e6,
    reason: CONSTANT.reason,
};

/// The smallest positive value of a constant that is divided by or is a scale (mass,
/// wheelbase, β, the bounds, the interaction radius).
pub const POSITIVE_CONSTANT: Limit = Limit {
    what: "a positive problem constant",
    min: 1e-6,
    max: 1e6,
    reason:
        "its reciprocal must stay within 1e6 so that the dynamics and gradients stay finite in f32",
};

/// β, the quadrotor's control-cost exponent (L contains exp(β‖u‖²)).
pub const BETA: Limit = Limit {
    what: "the quadrotor cost exponent β",
    min: 1e-6,
    max: 1e3,
    reason:
        "exp(β‖u‖²) overflows f32 at β‖u‖² ≈ 88; β > 1e3 makes that happen already for ‖u‖ ≈ 0.3",
};

/// δ_max, the bicycles' steering bound (radians).
pub const STEER_MAX: Limit = Limit {
    what: "the bicycle steering bound δ_max",
    min: 1e-6,
    max: 1.5,
    reason:
        "tan δ has a pole at π/2 ≈ 1.5708; at 1.5 tan δ ≈ 14 and its derivative ≈ 200 stay finite \
             and well conditioned in f32",
};

// ---------------------------------------------------------------------------------------
// Network
// ---------------------------------------------------------------------------------------

/// W, the width of every hidden layer.
pub const WIDTH: Limit = Limit {
    what: "the network width W",
    min: 1.0,
    max: 4096.0,
    reason: "a layer has W² weights; 4096 is 32 times the paper's 128 (see also PARAMS)",
};

/// nTh, the number of layers.
pub const DEPTH: Limit = Limit {
    what: "the network depth nTh",
    min: 1.0,
    max: 64.0,
    reason: "each layer is a sequential step of the control's critical path; the paper uses 4",
};

/// r, the rank of A in the quadratic term (the shape also needs r ≤ d).
pub const RANK: Limit = Limit {
    what: "the rank r of A",
    min: 1.0,
    max: 4096.0,
    reason: "A is r × d and rows beyond d add nothing ½sᵀAᵀAs cannot express with d rows",
};

/// The number of network parameters.
pub const PARAMS: Limit = Limit {
    what: "the number of network parameters",
    min: 1.0,
    max: 16_777_216.0,
    reason:
        "2^24 f32 parameters are 64 MiB, more than any microcontroller's flash and 300 times the \
             paper's networks; it also keeps every size computed from the shape far from overflow",
};

/// The work of one closed-loop run: nt control steps at the per-step [`work_bound`].
pub const RUN_UNITS: Limit = Limit {
    what: "the work bound of one closed-loop run (nt control steps at the per-step bound)",
    min: 0.0,
    max: 1e11,
    reason: "a simulated state must end in about a minute on a host (0.1 to 1 ns per unit); \
             the presets' runs are at most 4e8 units (20 bicycles: 60 steps of 5.6e6) and 1000 \
             bicycles with the preset solver 5e10",
};

/// Checks solver settings (α, tol, max_iter, max_halvings, as in
/// `FixedPointSettings`, whose `check` calls this) against [`STEP_SIZE`], [`TOL`],
/// [`MAX_ITER`] and [`MAX_HALVINGS`].
pub fn check_settings<S: Real>(
    step_size: S,
    tol: S,
    max_iter: u32,
    max_halvings: u32,
) -> Result<(), LimitError> {
    STEP_SIZE.check_real(step_size)?;
    TOL.check_real(tol)?;
    MAX_ITER.check(f64::from(max_iter))?;
    MAX_HALVINGS.check(f64::from(max_halvings))?;
    Ok(())
}

/// Checks a network shape against [`WIDTH`], [`DEPTH`], [`RANK`] (and r ≤ d),
/// [`PARAMS`]; the input dimension is checked by the problem (d = n + 1 ≤ 4001).
pub fn check_shape(shape: &NetworkShape) -> Result<(), LimitError> {
    WIDTH.check_count(shape.width)?;
    DEPTH.check_count(shape.depth)?;
    RANK.check_count(shape.rank)?;
    if shape.rank > shape.input_dim {
        return Err(LimitError {
            limit: Limit {
                what: "the rank r of A",
                min: 1.0,
                max: shape.input_dim as f64,
                reason: "r must not exceed the input dimension d = n + 1",
            },
            value: shape.rank as f64,
        });
    }
    let input = Limit {
        what: "the network input dimension d",
        min: 2.0,
        max: 4.0 * BICYCLES.max + 1.0,
        reason: "d = n + 1 and the largest state is that of 1000 bicycles",
    };
    input.check_count(shape.input_dim)?;
    let params = shape.param_count().unwrap_or(usize::MAX);
    PARAMS.check_count(params)?;
    Ok(())
}

// ---------------------------------------------------------------------------------------
// Work bound
// ---------------------------------------------------------------------------------------

/// Work units charged per transcendental function (exp, log, tanh, sin, cos, tan).
pub const TRANSCENDENTAL_UNITS: u64 = 32;
/// Work units charged per control coordinate for one evaluation of ∇_u𝓗 (or of its
/// diagonal Hessian), its projection and its share of the residual: a few
/// multiply-adds and one transcendental.
pub const HAMILTONIAN_UNITS_PER_CONTROL: u64 = 64;

/// The worst-case work of one control step of an accepted blob (see [`work_bound`]).
///
/// One *work unit* is one scalar multiply-add or comparison; a transcendental function
/// counts [`TRANSCENDENTAL_UNITS`]. On the Cortex-M4F a unit is about one instruction
/// (the measured 4×128 quadrotor step: 155,040 instructions against a bound of
/// [`WorkBound::units`] = 466,840).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct WorkBound {
    /// Work of the one network gradient ∇_zφ (forward and backward pass; K passes for a
    /// network shared over K blocks).
    pub network_units: u64,
    /// The most fixed-point iterations (`max_iter`; the Newton solve counts every
    /// candidate as one).
    pub max_iterations: u32,
    /// The most step halvings (`max_halvings`).
    pub max_halvings: u32,
    /// The most evaluations of ∇_u𝓗 or its diagonal Hessian: 1 + 2·max_iter.
    pub max_hamiltonian_evaluations: u64,
    /// Work of the whole solve.
    pub solver_units: u64,
    /// Network plus solve: the bound on one control step.
    pub units: u64,
}

/// What the worst-case work of a control step depends on: the network shape, the state
/// and control dimensions n and m, and the solver's caps.
///
/// A blob header converts into it (`impl From<&BlobHeader>` in `blob`), so
/// `work_bound(blob.header())` reads as before.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct StepDimensions {
    /// The value network's shape.
    pub network: NetworkShape,
    /// n, the state dimension.
    pub state_dim: u32,
    /// m, the control dimension.
    pub control_dim: u32,
    /// The solver's iteration cap `max_iter`.
    pub max_iter: u32,
    /// The solver's halving cap `max_halvings`.
    pub max_halvings: u32,
}

/// The worst-case work of one control step for the dimensions of a header that
/// `BlobHeader::validate` accepts (`None` for a shape that has no parameter count).
/// Pass a `&BlobHeader` or a [`StepDimensions`].
///
/// ```text
/// network = K·(2·P + 2·r·d + 2·W·nTh·TRANSCENDENTAL_UNITS + 4·d)   (P parameters)
/// solve   = (n + 1 + 2·max_iter + max_halvings) · (HAMILTONIAN_UNITS_PER_CONTROL·m + 64)
/// ```
///
/// K = n/(d − 1) is 1 for a network over the whole state and the number of blocks of
/// a shared one (`value_net::shared`), which is evaluated once per block. The network
/// term is one forward pass (one multiply-add per weight, two
/// transcendentals per unit) and one backward pass of the same size, plus the
/// quadratic term's A s and Aᵀ(A s). The solve term charges every possible evaluation
/// of ∇_u𝓗 (one to start, at most two per iteration: the Newton candidate's Hessian
/// and gradient), every halving (one map application) and the once-per-solve
/// preparation (at most n + 1 evaluations' worth). With the limits of this module the
/// bound is at most about 2.6·10¹⁰ units (1000 bicycles with max_iter = 10⁵; the network
/// term is at most about 8·10⁷ per block, a 2²⁴-parameter network, K times that for a
/// network shared over K blocks, which [`RUN_UNITS`] caps over a run); every preset's
/// bound is below 10⁶.
pub fn work_bound(step: impl Into<StepDimensions>) -> Option<WorkBound> {
    let step = step.into();
    let n = u64::from(step.state_dim);
    // A network shared over K = n/(d − 1) blocks is evaluated K times.
    let blocks = match step.network.state_dim() as u64 {
        0 => 1,
        nb if n.is_multiple_of(nb) => (n / nb).max(1),
        _ => 1,
    };
    let network_units = network_units(&step.network)?.checked_mul(blocks)?;
    let evaluations = 1 + 2 * u64::from(step.max_iter);
    let per_evaluation = hamiltonian_evaluation_units(step.control_dim)?;
    let solver_units = n
        .checked_add(evaluations)?
        .checked_add(u64::from(step.max_halvings))?
        .checked_mul(per_evaluation)?;
    Some(WorkBound {
        network_units,
        max_iterations: step.max_iter,
        max_halvings: step.max_halvings,
        max_hamiltonian_evaluations: evaluations,
        solver_units,
        units: network_units.checked_add(solver_units)?,
    })
}

/// The work of one network gradient ∇_zφ, forward and backward pass, in the units of
/// [`work_bound`]: `2·P + 2·r·d + 2·W·nTh·TRANSCENDENTAL_UNITS + 4·d` (`None` for a shape
/// that has no parameter count). The hosts count their work in the same units (the
/// command-line fuzz test bounds a run by it).
pub fn network_units(shape: &NetworkShape) -> Option<u64> {
    let p = shape.param_count()? as u64;
    let (d, w, nth, r) = (
        shape.input_dim as u64,
        shape.width as u64,
        shape.depth as u64,
        shape.rank as u64,
    );
    p.checked_mul(2)?
        .checked_add(r.checked_mul(d)?.checked_mul(2)?)?
        .checked_add(w.checked_mul(nth)?.checked_mul(2 * TRANSCENDENTAL_UNITS)?)?
        .checked_add(d.checked_mul(4)?)
}

/// The work of one evaluation of ∇_u𝓗 (or its diagonal Hessian) for m controls, in the
/// units of [`work_bound`]: `HAMILTONIAN_UNITS_PER_CONTROL·m + 64`.
pub fn hamiltonian_evaluation_units(control_dim: u32) -> Option<u64> {
    HAMILTONIAN_UNITS_PER_CONTROL
        .checked_mul(u64::from(control_dim))?
        .checked_add(64)
}

// ---------------------------------------------------------------------------------------
// Command-line counts
// ---------------------------------------------------------------------------------------
//
// The upper limits of every count and size flag of `host-trainer` and `firmware-sim`
// (issue 25: `optimal --perturbed 2⁶⁴−1` panicked with "capacity overflow",
// `experiment --seeds 2³²` aborted on a 103 GB allocation). They live here, with the
// limits above, so that there is one table of what the tools accept; the binaries
// check each flag against its limit before any work, with a message that names the
// flag. Memory estimates still apply inside these ranges (a batch of 10⁸ states is
// refused by its estimate on a small machine). Flag → limit: `host-trainer`'s
// `cli::validate` and `firmware-sim`'s `cli` (README, "Reliability under hostile input").

/// Epochs of a run (`train`, `experiment`, `quickstart --epochs`).
pub const EPOCHS: Limit = Limit {
    what: "the number of epochs",
    min: 1.0,
    max: 1e6,
    reason: "the presets train 600 to 2000 epochs; 1e6 is days of training at the smallest sizes",
};

/// A number of states: training and validation sets, sampled, simulated and reference
/// states, the chunk size (`--batch`, `--val-size`, `--count`, `--samples`,
/// `--reference-states`, `--fp-states`, `--chunk-size`).
pub const STATE_COUNT: Limit = Limit {
    what: "the number of states",
    min: 1.0,
    max: 1e8,
    reason: "the presets use 200 to 500 states; 1e8 quadrotor states are 9.6 GB of initial \
             states alone, and every size below it is still checked against the memory",
};

/// An interval or a patience in epochs (`--checkpoint-every`, `--val-every`,
/// `--cosine-every`, `--plateau-patience`, `--restart-period`; 0 where the flag allows
/// it, as "never").
pub const EPOCH_INTERVAL: Limit = Limit {
    what: "an interval in epochs",
    min: 0.0,
    max: 1e6,
    reason: "an interval longer than the longest run (EPOCHS) never comes",
};

/// The growth factor of warm-restart cycles (`--restart-mult`).
pub const RESTART_MULT: Limit = Limit {
    what: "the growth of the cycle length",
    min: 1.0,
    max: 1000.0,
    reason: "three cycles of a 1000-fold growth already span 1e6 epochs (EPOCHS), and m² must not overflow",
};

/// Seeds per mode of an experiment (`experiment --seeds`).
pub const SEEDS: Limit = Limit {
    what: "the number of seeds",
    min: 1.0,
    max: 1000.0,
    reason: "every seed is one training run per mode; the experiments use 3",
};

/// Randomly perturbed starts per state of the open-loop reference (`optimal --perturbed`).
pub const PERTURBED_STARTS: Limit = Limit {
    what: "the number of perturbed starts",
    min: 0.0,
    max: 1000.0,
    reason: "every start is one trajectory optimisation per state (100,000 took 22 minutes for \
             one quadrotor state); the default is 2",
};

/// The number of basin hops of the open-loop reference (`optimal --hops`).
pub const HOPS: Limit = Limit {
    what: "the number of basin hops",
    min: 0.0,
    max: 1000.0,
    reason: "every hop is one more trajectory optimisation per state, from the best point so \
             far; the default is 0",
};

/// The iteration cap of the open-loop trajectory optimizer (`optimal --max-iters`).
pub const OPTIMIZER_ITERATIONS: Limit = Limit {
    what: "the optimizer's iteration cap",
    min: 1.0,
    max: 1e6,
    reason: "20 bicycles need about 2,500 to 4,500 iterations; the default is 20,000",
};

/// Worker threads (`--threads`; 0 = one per core).
pub const THREADS: Limit = Limit {
    what: "the number of worker threads",
    min: 0.0,
    max: 1024.0,
    reason: "each thread has its own stack and scratch, and beyond the core count they only \
             contend (100,000 threads made `train` hang); 0 uses one per core",
};

/// RK4 sub-steps per control step (`simulate --substeps`).
pub const SUBSTEPS: Limit = Limit {
    what: "the number of RK4 sub-steps",
    min: 1.0,
    max: 10_000.0,
    reason: "the default is 8; beyond 1e4 sub-steps per control step the RK4 error is below f64 rounding",
};

/// The wall-clock limit of a processor-in-the-loop run, in seconds (`pil --timeout`).
pub const PIL_TIMEOUT_S: Limit = Limit {
    what: "the QEMU run's time limit in seconds",
    min: 1.0,
    max: 86_400.0,
    reason: "a PIL run of a preset takes seconds; 0 would fail every run after the build, and a \
             day is longer than any",
};

/// The work bound of a closed-loop run of `steps` control steps (nt) at the per-step
/// bound `step`, checked against [`RUN_UNITS`]: a header that passes every per-field
/// limit can still ask for nt = 10⁵ steps of 10⁵ iterations each (minutes per state).
pub fn check_run(step: &WorkBound, steps: usize) -> Result<u64, LimitError> {
    let run = u64::try_from(steps)
        .ok()
        .and_then(|nt| nt.checked_mul(step.units))
        .unwrap_or(u64::MAX);
    RUN_UNITS.check(run as f64).map(|_| run)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn presets_are_inside_the_limits() {
        check_settings(0.1f32, 1e-3, 500, 20).unwrap();
        check_settings(0.1f32, 1e-4, 1000, 20).unwrap();
        check_shape(&NetworkShape::paper(12)).unwrap();
        check_shape(&NetworkShape::paper(80)).unwrap();
        crate::blob::validate_model(&crate::ProblemModel::Quadrotor(
            crate::Quadrotor::<f32>::default(),
        ))
        .unwrap();
        crate::blob::validate_model(&crate::ProblemModel::Bicycles(crate::Bicycles::<f32>::new(
            100,
        )))
        .unwrap();
    }

    #[test]
    fn hostile_values_are_refused() {
        assert!(check_settings(1e-30f64, 1e-3, 500, 20).is_err());
        assert!(check_settings(0.1f64, 1e30, 500, 20).is_err());
        assert!(check_settings(0.1f64, 1e-3, u32::MAX, 20).is_err());
        let q = crate::Quadrotor::<f64> {
            mass: 1e300,
            ..Default::default()
        };
        assert!(crate::blob::validate_model(&crate::ProblemModel::Quadrotor(q)).is_err());
        // 1e30 is a finite f64 but ∞ in f32.
        let q = crate::Quadrotor::<f64> {
            gravity: 1e30,
            ..Default::default()
        };
        assert!(
            crate::blob::validate_model(&crate::ProblemModel::Quadrotor(q.cast::<f32>())).is_err()
        );
        let q = crate::Quadrotor::<f64> {
            steps: 1_000_000_000,
            ..Default::default()
        };
        assert!(crate::blob::validate_model(&crate::ProblemModel::Quadrotor(q)).is_err());
        assert!(crate::blob::validate_model(&crate::ProblemModel::Bicycles(
            crate::Bicycles::<f64>::new(20_000)
        ))
        .is_err());
        let wide = NetworkShape {
            input_dim: 13,
            width: 100_000,
            depth: 4,
            rank: 10,
        };
        assert!(check_shape(&wide).is_err());
        let many = NetworkShape {
            input_dim: 13,
            width: 4096,
            depth: 64,
            rank: 10,
        };
        assert!(check_shape(&many).is_err(), "2^30 parameters");
    }

    /// The largest bound the limits allow (docs/blob-format.md and the rustdoc of
    /// [`work_bound`]: about 2.6e10 units), and the presets' (below 1e6).
    #[test]
    fn the_largest_work_bound_is_the_documented_one() {
        // 1000 bicycles (n = 4000, m = 2000, d = 4001), a network of 1.1e7 parameters,
        // the largest max_iter and max_halvings.
        let w = work_bound(StepDimensions {
            network: NetworkShape {
                input_dim: 4001,
                width: 1024,
                depth: 4,
                rank: 1000,
            },
            state_dim: 4000,
            control_dim: 2000,
            max_iter: MAX_ITER.max as u32,
            max_halvings: MAX_HALVINGS.max as u32,
        })
        .unwrap();
        assert!(w.units > 2.5e10 as u64 && w.units < 2.7e10 as u64, "{w:?}");
        assert!(w.network_units < 8.5e7 as u64, "{w:?}");
        // The quadrotor preset (n = 12, m = 4, max_iter 500, 20 halvings).
        let quad = work_bound(StepDimensions {
            network: NetworkShape::paper(12),
            state_dim: 12,
            control_dim: 4,
            max_iter: 500,
            max_halvings: 20,
        });
        assert!(quad.unwrap().units < 1_000_000);
    }

    #[test]
    fn messages_name_the_value_and_the_range() {
        let e = MAX_ITER.check(4294967295.0).unwrap_err();
        let msg = alloc_free_string(&e);
        assert!(msg.contains("max_iter") && msg.contains("1e5"), "{msg}");
    }

    fn alloc_free_string(e: &LimitError) -> heapless::String<1024> {
        use core::fmt::Write;
        let mut s = heapless::String::new();
        let _ = write!(s, "{e}");
        s
    }
}

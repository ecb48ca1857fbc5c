//! The processor-in-the-loop run itself, shared word for word by the firmware image
//! and its host twin (`firmware-sim/pil-host`, which `#[path]`-includes this file), so
//! that the host computes its side of the comparison with exactly the same code.
//!
//! The controller runs in f32 on the state rounded to f32; the plant is the problem
//! model in f64, stepped with the training rule `z ← z + h f(t, z, u)`.

use core::fmt::Write;

use controller_core::controller::WarmStart;
use controller_core::fixed_point::Termination;
use controller_core::{FromRecord, Problem};

use crate::shape::{Ctrl, Plant, INITIAL_STATE, M, N, STEPS};

/// Instruction counting on the target (nothing on the host).
pub trait Clock {
    /// A reading to measure from.
    fn start(&self) -> u32;
    /// Instructions retired since `start`.
    fn instructions_since(&self, start: u32) -> u32;
}

/// The record names of one pass.
pub struct Tags {
    /// One record per step.
    pub step: &'static str,
    /// The final state.
    pub last: &'static str,
    /// The cost.
    pub cost: &'static str,
}

/// The deployed pass (the blob's solver settings).
pub const DEPLOYED: Tags = Tags {
    step: "STEP",
    last: "FINAL",
    cost: "COST",
};
/// The reference pass (solver converged to f32 precision).
pub const REFERENCE: Tags = Tags {
    step: "REF",
    last: "REFFINAL",
    cost: "REFCOST",
};

/// Solver tolerance of the reference pass (f32 precision).
pub const REFERENCE_TOL: f32 = 1e-6;
/// Iteration cap of the reference pass.
pub const REFERENCE_MAX_ITER: u32 = 5_000;

fn row<W: Write>(out: &mut W, values: &[f64]) -> core::fmt::Result {
    for v in values {
        write!(out, " {:e}", v)?;
    }
    Ok(())
}

/// Runs the closed loop from [`INITIAL_STATE`] for [`STEPS`] steps, writing one record
/// per step, then the final state and the cost (see the output protocol in `main.rs`).
pub fn run<W: Write>(
    controller: &Ctrl,
    tags: &Tags,
    clock: &dyn Clock,
    out: &mut W,
) -> Result<(), &'static str> {
    // The plant in f64, from the blob's record (the controller read it in f32).
    let plant = Plant::from_record(&controller.header().problem)
        .map_err(|_| "the blob's problem record does not build the plant")?;
    let h = plant.horizon() / plant.steps() as f64;
    let mut z = INITIAL_STATE;
    let mut z32 = [0.0f32; N];
    let mut f = [0.0f64; N];
    let mut u = [0.0f64; M];
    let mut warm = WarmStart::<f32, M>::new();
    let mut cost = 0.0f64;
    let fmt = |_| "output failed";
    for k in 0..STEPS {
        let t = k as f64 * h;
        for (a, b) in z32.iter_mut().zip(&z) {
            *a = *b as f32;
        }
        let start = clock.start();
        let result = controller.control(t as f32, &z32, &mut warm);
        let instructions = clock.instructions_since(start);
        let ctl = result.map_err(|_| "control failed")?;
        for (a, b) in u.iter_mut().zip(&ctl.u) {
            *a = *b as f64;
        }
        let term = match ctl.termination {
            Termination::Converged => "converged",
            Termination::IterationLimit => "limit",
            Termination::NonFinite => "nonfinite",
        };
        write!(
            out,
            "{} {} {} {} {} {:e}",
            tags.step, k, instructions, ctl.iterations, term, ctl.residual as f64
        )
        .map_err(fmt)?;
        row(out, &z).map_err(fmt)?;
        row(out, &u).map_err(fmt)?;
        writeln!(out).map_err(fmt)?;
        cost += h * plant
            .running_cost(t, &z, &u)
            .map_err(|_| "plant dimension mismatch")?;
        plant
            .dynamics(t, &z, &u, &mut f)
            .map_err(|_| "plant dimension mismatch")?;
        for (zi, fi) in z.iter_mut().zip(&f) {
            *zi += h * fi;
        }
    }
    cost += plant
        .terminal_cost(&z)
        .map_err(|_| "plant dimension mismatch")?;
    write!(out, "{}", tags.last).map_err(fmt)?;
    row(out, &z).map_err(fmt)?;
    writeln!(out).map_err(fmt)?;
    writeln!(out, "{} {:e}", tags.cost, cost).map_err(fmt)?;
    Ok(())
}

/// Both passes: the deployed one, then the reference one with the solver converged to
/// [`REFERENCE_TOL`] (comparing those states tests the arithmetic, not where two
/// roundings happened to stop a loose iteration).
pub fn both_passes<W: Write>(
    controller: &Ctrl,
    clock: &dyn Clock,
    out: &mut W,
) -> Result<(), &'static str> {
    run(controller, &DEPLOYED, clock, out)?;
    let mut reference = controller.clone();
    let tight = controller_core::FixedPointSettings {
        tol: REFERENCE_TOL,
        max_iter: REFERENCE_MAX_ITER,
        ..*controller.settings()
    };
    reference
        .set_settings(tight)
        .map_err(|_| "the reference settings were refused")?;
    writeln!(out, "REFERENCE {:e} {}", REFERENCE_TOL, REFERENCE_MAX_ITER)
        .map_err(|_| "output failed")?;
    run(&reference, &REFERENCE, clock, out)
}

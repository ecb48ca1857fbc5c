//! A damped pendulum with a saturating actuator: a control problem brought by a user,
//! in a crate of its own, written against controller-core's public API only.
//!
//! State z = (θ, ω), one control u with |u| ≤ u_max:
//!
//! ```text
//! dθ/dt = ω,   dω/dt = −(g/l) sin θ − c ω + b tanh u
//! L = ½ r u² + ½ q (θ² + ω²),   G = ½ w (θ² + ω²)
//! ```
//!
//! The Hamiltonian's control gradient ∇_u𝓗 = −b p_ω sech²u − r u is transcendental in
//! u: the maximiser has no closed form, which is what the method is for. The model
//! writes only f, L, G, the bounds and the initial distribution (`PrimalProblem`), in
//! any scalar; every derivative the trainer and the controller need comes from
//! forward-mode automatic differentiation ([`PendulumProblem`], an `Autodiff` of the
//! model). Its identity in a blob is a record (id 1024, name `pendulum`, eleven named
//! constants: `RecordedProblem`), so blobs of this problem need no change to
//! the blob format or to controller-core.
#![no_std]

use controller_core::autodiff::{scratch_len, Autodiff, GenericModel, PrimalProblem};
use controller_core::limits;
use controller_core::problem::{check_len, DimensionError};
use controller_core::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use controller_core::Real;

/// The pendulum's constants (defaults in [`Pendulum::default`]).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Pendulum<S> {
    /// g/l, the gravity term's gain (1/s²).
    pub gravity_over_length: S,
    /// Viscous damping c (1/s).
    pub damping: S,
    /// Actuator gain b: the torque is b tanh u.
    pub gain: S,
    /// Control bound u_max.
    pub control_max: S,
    /// Control weight r of ½ r u².
    pub control_weight: S,
    /// State weight q of ½ q (θ² + ω²).
    pub state_weight: S,
    /// Terminal weight w of ½ w (θ² + ω²).
    pub terminal_weight: S,
    /// Mean initial angle θ₀ (rad); the initial rate is 0 on average.
    pub initial_angle: S,
    /// Standard deviation of the initial angle and rate.
    pub initial_std: S,
    /// Horizon T.
    pub horizon: S,
    /// Time steps nt.
    pub steps: usize,
}

impl<S: Real> Default for Pendulum<S> {
    fn default() -> Self {
        let c = S::from_f64;
        Self {
            gravity_over_length: c(1.0),
            damping: c(0.1),
            gain: c(1.5),
            control_max: c(1.0),
            control_weight: c(0.5),
            state_weight: c(1.0),
            terminal_weight: c(5.0),
            initial_angle: c(1.0),
            initial_std: c(0.2),
            horizon: c(3.0),
            steps: 60,
        }
    }
}

/// The problem with every derivative from automatic differentiation: what the trainer,
/// the blob and the controller take. Scratch for n = 2, m = 1; two seeds per pass.
pub type PendulumProblem<S> = Autodiff<Pendulum<S>, { scratch_len(2, 1) }, 2>;

/// The pendulum problem with the default constants, ready for the trainer (f64) or a
/// controller (f32).
pub fn problem<S: Real>() -> PendulumProblem<S> {
    Autodiff::new(Pendulum::default())
}

fn state<S: Real>(what: &'static str, z: &[S]) -> Result<(S, S), DimensionError> {
    check_len(what, z, 2)?;
    match z {
        [theta, omega] => Ok((*theta, *omega)),
        _ => Err(DimensionError {
            what,
            expected: 2,
            found: z.len(),
        }),
    }
}

fn control<S: Real>(u: &[S]) -> Result<S, DimensionError> {
    match u {
        [u] => Ok(*u),
        _ => Err(DimensionError {
            what: "u",
            expected: 1,
            found: u.len(),
        }),
    }
}

impl<S: Real> PrimalProblem<S> for Pendulum<S> {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn horizon(&self) -> S {
        self.horizon
    }
    fn steps(&self) -> usize {
        self.steps
    }
    fn dynamics(&self, _t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let (theta, omega) = state("z", z)?;
        let u = control(u)?;
        check_len("out", out, 2)?;
        let accel =
            -self.gravity_over_length * theta.sin() - self.damping * omega + self.gain * u.tanh();
        for (o, v) in out.iter_mut().zip([omega, accel]) {
            *o = v;
        }
        Ok(())
    }
    fn running_cost(&self, _t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        let (theta, omega) = state("z", z)?;
        let u = control(u)?;
        Ok(
            S::HALF
                * (self.control_weight * u.sq() + self.state_weight * (theta.sq() + omega.sq())),
        )
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        let (theta, omega) = state("z", z)?;
        Ok(S::HALF * self.terminal_weight * (theta.sq() + omega.sq()))
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        (j == 0).then_some((-self.control_max, self.control_max))
    }
    fn hessian_is_diagonal(&self) -> bool {
        // One control: ∇²_uu𝓗 is 1 × 1.
        true
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        check_len("out", out, 2)?;
        for (o, v) in out.iter_mut().zip([self.initial_angle, S::ZERO]) {
            *o = v;
        }
        Ok(())
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        check_len("out", out, 2)?;
        out.iter_mut().for_each(|o| *o = self.initial_std);
        Ok(())
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        let (theta, omega) = state("z", z)?;
        Ok((theta.sq() + omega.sq()).sqrt())
    }
}

impl<S: Real> GenericModel for Pendulum<S> {
    type Scalar = S;
    type Over<T: Real> = Pendulum<T>;
    fn cast_to<T: Real>(&self) -> Pendulum<T> {
        let c = |x: S| T::from_f64(x.to_f64());
        Pendulum {
            gravity_over_length: c(self.gravity_over_length),
            damping: c(self.damping),
            gain: c(self.gain),
            control_max: c(self.control_max),
            control_weight: c(self.control_weight),
            state_weight: c(self.state_weight),
            terminal_weight: c(self.terminal_weight),
            initial_angle: c(self.initial_angle),
            initial_std: c(self.initial_std),
            horizon: c(self.horizon),
            steps: self.steps,
        }
    }
}

/// Record id 1024 (the first id outside this workspace's), name `pendulum`.
impl<S: Real> RecordedProblem<S> for Pendulum<S> {
    const ID: u32 = controller_core::record::USER_ID_START;
    const NAME: &'static str = "pendulum";
    const CONSTANTS: &'static [ConstantSpec] = &[
        ConstantSpec::real(
            "gravity_over_length",
            "g/l (1/s²)",
            1.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "damping",
            "viscous damping c (1/s)",
            0.1,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "gain",
            "actuator gain b (torque b tanh u)",
            1.5,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "control_max",
            "control bound u_max",
            1.0,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "control_weight",
            "control weight r",
            0.5,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "state_weight",
            "state weight q",
            1.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "terminal_weight",
            "terminal weight w",
            5.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "initial_angle",
            "mean initial angle θ₀ (rad)",
            1.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "initial_std",
            "standard deviation of the initial angle and rate",
            0.2,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real("horizon", "horizon T (s)", 3.0, limits::HORIZON),
        ConstantSpec::count("steps", "time steps nt", 60.0, limits::STEPS),
    ];

    fn constant(&self, name: &str) -> Option<f64> {
        let v = match name {
            "gravity_over_length" => self.gravity_over_length,
            "damping" => self.damping,
            "gain" => self.gain,
            "control_max" => self.control_max,
            "control_weight" => self.control_weight,
            "state_weight" => self.state_weight,
            "terminal_weight" => self.terminal_weight,
            "initial_angle" => self.initial_angle,
            "initial_std" => self.initial_std,
            "horizon" => self.horizon,
            "steps" => return Some(self.steps as f64),
            _ => return None,
        };
        Some(v.to_f64())
    }

    fn from_constants(c: &ConstantValues<'_>) -> Result<Self, RecordError> {
        Ok(Self {
            gravity_over_length: c.real("gravity_over_length")?,
            damping: c.real("damping")?,
            gain: c.real("gain")?,
            control_max: c.real("control_max")?,
            control_weight: c.real("control_weight")?,
            state_weight: c.real("state_weight")?,
            terminal_weight: c.real("terminal_weight")?,
            initial_angle: c.real("initial_angle")?,
            initial_std: c.real("initial_std")?,
            horizon: c.real("horizon")?,
            steps: c.count("steps")?,
        })
    }
}

/// What the pendulum's program (`src/bin/pendulum.rs`, feature `tools`) trains with.
#[cfg(feature = "tools")]
pub mod tools {
    extern crate std;

    use host_trainer::config::{
        registered_default, GradMode, Method, Preset, SchedulerConfig, SolverConfig,
    };
    use host_trainer::engine::InitConfig;

    /// The pendulum's training preset (docs/extending.md, "8. Train it"): a network of
    /// width 32 and depth 3 (two states need no more); the control solved by Newton
    /// steps (one control: ∇²_uu𝓗 is its own diagonal) to 10⁻⁵, and JFB through the
    /// Newton-scaled map (`jfb-diag`, for m = 1 the exact gradient); Adam from 3·10⁻³
    /// on a cosine schedule to 10⁻⁴ over 800 epochs, 100 fixed states, the output weights w = 0
    /// and a tenth of A's draw at the start (the bicycles' choices). Measured: 1.001×
    /// the open-loop optimum on 200 held-out states, about a minute on two cores.
    pub fn preset() -> Preset {
        let epochs = 800;
        Preset {
            epochs,
            lr: 3e-3,
            scheduler: SchedulerConfig::Cosine {
                min_lr: 1e-4,
                period: epochs,
                restart_mult: None,
            },
            solver: SolverConfig {
                alpha: 0.1,
                tol: 1e-5,
                max_iter: 500,
                method: Method::Newton,
            },
            mode: GradMode::JfbDiag,
            init: InitConfig::SMALL_GRADIENT,
            width: 32,
            depth: 3,
            batch: 100,
            val_every: 50,
            ..registered_default()
        }
    }
}

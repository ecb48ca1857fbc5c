//! Quadrotor with exponential running cost (docs/problems.md), n = 12, m = 4.
//!
//! State `z = (x, y, z, ψ, θ, φ, vx, vy, vz, vψ, vθ, vφ)`, control
//! `u = (thrust, τψ, τθ, τφ)` (angular accelerations, unit inertia):
//!
//! ```text
//! d(x,y,z)/dt    = (vx, vy, vz)
//! d(ψ,θ,φ)/dt    = (vψ, vθ, vφ)
//! d(vx,vy,vz)/dt = (thrust/M)·(f7, f8, f9) − (0, 0, g)
//! d(vψ,vθ,vφ)/dt = (τψ, τθ, τφ)
//! f7 = sinψ sinφ + cosψ sinθ cosφ
//! f8 = −cosψ sinφ + sinψ sinθ cosφ
//! f9 = cosθ cosφ
//! L  = exp(β‖u‖²),   G = α_G ‖z − z_target‖²,   U = R⁴
//! ```
//!
//! With `b = (∂_u f)ᵀp = ((f7 p₆ + f8 p₇ + f9 p₈)/M, p₉, p₁₀, p₁₁)`:
//! `∇_u𝓗 = −b − 2β e^{β‖u‖²} u` and `∇²_uu𝓗 = −2β e^{β‖u‖²}(I + 2β u uᵀ)`, strongly
//! concave, with the maximiser `u* = −ρ b/‖b‖`, `ρ = sqrt(W₀(‖b‖²/(2β))/(2β))`.

use serde::{Deserialize, Serialize};

use crate::limits;
use crate::problem::{check_len, DimensionError, Problem, TrainingProblem};
use crate::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use crate::scalar::{norm_sq, Real};

/// State dimension of the quadrotor.
pub const QUADROTOR_STATE_DIM: usize = 12;
/// Control dimension of the quadrotor.
pub const QUADROTOR_CONTROL_DIM: usize = 4;

/// The quadrotor problem; every constant of docs/problems.md is a field with that default.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Quadrotor<S> {
    /// Mass M (default 0.5).
    pub mass: S,
    /// Gravity g (default 1.0).
    pub gravity: S,
    /// Exponent β of the running cost exp(β‖u‖²) (default 1).
    pub beta: S,
    /// Terminal weight α_G (default 1).
    pub terminal_weight: S,
    /// Target state z_target (default (2, 2, 2, 0, …, 0)).
    pub target: [S; QUADROTOR_STATE_DIM],
    /// Standard deviation of the initial position and angles (default 0.1); the initial
    /// velocities are 0.
    pub initial_std: S,
    /// Horizon T (default 5).
    pub horizon: S,
    /// Time steps nt (default 250, h = 0.02).
    pub steps: usize,
}

impl<S: Real> Default for Quadrotor<S> {
    fn default() -> Self {
        let two = S::TWO;
        let mut target = [S::ZERO; QUADROTOR_STATE_DIM];
        target[0] = two;
        target[1] = two;
        target[2] = two;
        Self {
            mass: S::from_f64(0.5),
            gravity: S::ONE,
            beta: S::ONE,
            terminal_weight: S::ONE,
            target,
            initial_std: S::from_f64(0.1),
            horizon: S::from_f64(5.0),
            steps: 250,
        }
    }
}

impl<S: Real> Quadrotor<S> {
    /// The same problem in another scalar type.
    pub fn cast<T: Real>(&self) -> Quadrotor<T> {
        let c = |x: S| T::from_f64(x.to_f64());
        Quadrotor {
            mass: c(self.mass),
            gravity: c(self.gravity),
            beta: c(self.beta),
            terminal_weight: c(self.terminal_weight),
            target: self.target.map(c),
            initial_std: c(self.initial_std),
            horizon: c(self.horizon),
            steps: self.steps,
        }
    }
}

fn state<S: Real>(z: &[S]) -> Result<&[S; QUADROTOR_STATE_DIM], DimensionError> {
    z.try_into().map_err(|_| DimensionError {
        what: "z",
        expected: QUADROTOR_STATE_DIM,
        found: z.len(),
    })
}

fn state_mut<'a, S: Real>(
    what: &'static str,
    z: &'a mut [S],
) -> Result<&'a mut [S; QUADROTOR_STATE_DIM], DimensionError> {
    let found = z.len();
    z.try_into().map_err(|_| DimensionError {
        what,
        expected: QUADROTOR_STATE_DIM,
        found,
    })
}

fn control<'a, S: Real>(
    what: &'static str,
    u: &'a [S],
) -> Result<&'a [S; QUADROTOR_CONTROL_DIM], DimensionError> {
    u.try_into().map_err(|_| DimensionError {
        what,
        expected: QUADROTOR_CONTROL_DIM,
        found: u.len(),
    })
}

fn control_mut<'a, S: Real>(
    what: &'static str,
    u: &'a mut [S],
) -> Result<&'a mut [S; QUADROTOR_CONTROL_DIM], DimensionError> {
    let found = u.len();
    u.try_into().map_err(|_| DimensionError {
        what,
        expected: QUADROTOR_CONTROL_DIM,
        found,
    })
}

/// The thrust direction (f7, f8, f9) and its Jacobian with respect to (ψ, θ, φ):
/// `jac[i][k] = ∂f_{7+i}/∂angle_k`.
fn thrust_direction<S: Real>(z: &[S; QUADROTOR_STATE_DIM]) -> ([S; 3], [[S; 3]; 3]) {
    let (sps, cps) = (z[3].sin(), z[3].cos());
    let (sth, cth) = (z[4].sin(), z[4].cos());
    let (sph, cph) = (z[5].sin(), z[5].cos());
    let f7 = sps * sph + cps * sth * cph;
    let f8 = -cps * sph + sps * sth * cph;
    let f9 = cth * cph;
    let jac = [
        [
            cps * sph - sps * sth * cph,
            cps * cth * cph,
            sps * cph - cps * sth * sph,
        ],
        [
            sps * sph + cps * sth * cph,
            sps * cth * cph,
            -cps * cph - sps * sth * sph,
        ],
        [S::ZERO, -sth * cph, -cth * sph],
    ];
    ([f7, f8, f9], jac)
}

/// `∇_(ψ,θ,φ) ⟨c, (f7, f8, f9)⟩` from the Jacobian of [`thrust_direction`].
fn angle_gradient<S: Real>(jac: &[[S; 3]; 3], c: [S; 3]) -> [S; 3] {
    let col = |k: usize| {
        jac.iter().zip(&c).fold(S::ZERO, |acc, (row, &ci)| {
            acc + row.get(k).copied().unwrap_or(S::ZERO) * ci
        })
    };
    [col(0), col(1), col(2)]
}

impl<S: Real> Quadrotor<S> {
    /// `b = (∂_u f)ᵀ p`: the control-dependent part of −∇_u𝓗 (see the module docs).
    pub fn control_gain(
        &self,
        z: &[S],
        p: &[S],
    ) -> Result<[S; QUADROTOR_CONTROL_DIM], DimensionError> {
        let z = state(z)?;
        let p = state(p).map_err(|e| DimensionError { what: "p", ..e })?;
        let (dir, _) = thrust_direction(z);
        Ok([
            (dir[0] * p[6] + dir[1] * p[7] + dir[2] * p[8]) / self.mass,
            p[9],
            p[10],
            p[11],
        ])
    }

    /// `e^{β‖u‖²}`, the running cost.
    fn cost_exp(&self, u: &[S; QUADROTOR_CONTROL_DIM]) -> S {
        (self.beta * norm_sq(u)).exp()
    }
}

impl<S: Real> Problem<S> for Quadrotor<S> {
    fn state_dim(&self) -> usize {
        QUADROTOR_STATE_DIM
    }
    fn control_dim(&self) -> usize {
        QUADROTOR_CONTROL_DIM
    }
    fn horizon(&self) -> S {
        self.horizon
    }
    fn steps(&self) -> usize {
        self.steps
    }

    fn dynamics(&self, _t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let z = state(z)?;
        let u = control("u", u)?;
        let out = state_mut("out", out)?;
        let (dir, _) = thrust_direction(z);
        let a = u[0] / self.mass;
        *out = [
            z[6],
            z[7],
            z[8],
            z[9],
            z[10],
            z[11],
            a * dir[0],
            a * dir[1],
            a * dir[2] - self.gravity,
            u[1],
            u[2],
            u[3],
        ];
        Ok(())
    }

    fn running_cost(&self, _t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        state(z)?;
        Ok(self.cost_exp(control("u", u)?))
    }

    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        let z = state(z)?;
        let d = z
            .iter()
            .zip(&self.target)
            .fold(S::ZERO, |acc, (&a, &b)| acc + (a - b).sq());
        Ok(self.terminal_weight * d)
    }

    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        let inf = S::from_f64(f64::INFINITY);
        (j < QUADROTOR_CONTROL_DIM).then_some((-inf, inf))
    }

    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        // U = R⁴: the projection is the identity.
        check_len("u", u, QUADROTOR_CONTROL_DIM)
    }

    fn hamiltonian_grad_u(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let b = self.control_gain(z, p)?;
        self.hamiltonian_grad_u_cached(&b, u, out)
    }

    fn hamiltonian_cache_len(&self) -> usize {
        QUADROTOR_CONTROL_DIM
    }

    fn prepare_hamiltonian(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        cache: &mut [S],
    ) -> Result<(), DimensionError> {
        // The cache is b = (∂_u f)ᵀp: ∇_u𝓗 = −b − 2β e^{β‖u‖²} u.
        let b = self.control_gain(z, p)?;
        *control_mut("cache", cache)? = b;
        Ok(())
    }

    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let b = control("cache", cache)?;
        let u = control("u", u)?;
        let out = control_mut("out", out)?;
        let k = S::TWO * self.beta * self.cost_exp(u);
        for ((o, &bj), &uj) in out.iter_mut().zip(b).zip(u) {
            *o = -bj - k * uj;
        }
        Ok(())
    }

    fn hamiltonian_hess_uu_diag(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        state(z)?;
        check_len("p", p, QUADROTOR_STATE_DIM)?;
        let u = control("u", u)?;
        let out = control_mut("out", out)?;
        let two_beta = S::TWO * self.beta;
        let k = -two_beta * self.cost_exp(u);
        *out = u.map(|uj| k * (S::ONE + two_beta * uj * uj));
        Ok(())
    }

    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        let out = state_mut("out", out)?;
        *out = [S::ZERO; QUADROTOR_STATE_DIM];
        Ok(())
    }

    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        let out = state_mut("out", out)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = if i < 6 { self.initial_std } else { S::ZERO };
        }
        Ok(())
    }

    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        let z = state(z)?;
        let d = (z[0] - self.target[0]).sq()
            + (z[1] - self.target[1]).sq()
            + (z[2] - self.target[2]).sq();
        Ok(d.sqrt())
    }
}

impl<S: Real> TrainingProblem<S> for Quadrotor<S> {
    fn dynamics_vjp_z(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let z = state(z)?;
        let u = control("u", u)?;
        let l = state(lambda).map_err(|e| DimensionError {
            what: "lambda",
            ..e
        })?;
        let out = state_mut("out", out)?;
        let (_, jac) = thrust_direction(z);
        let a = u[0] / self.mass;
        let d = angle_gradient(&jac, [l[6], l[7], l[8]]);
        *out = [
            S::ZERO,
            S::ZERO,
            S::ZERO,
            a * d[0],
            a * d[1],
            a * d[2],
            l[0],
            l[1],
            l[2],
            l[3],
            l[4],
            l[5],
        ];
        Ok(())
    }

    fn dynamics_vjp_u(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        control("u", u)?;
        let b = self.control_gain(z, lambda).map_err(|e| {
            if e.what == "p" {
                DimensionError {
                    what: "lambda",
                    ..e
                }
            } else {
                e
            }
        })?;
        let out = control_mut("out", out)?;
        *out = b;
        Ok(())
    }

    fn dynamics_jvp_u(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let z = state(z)?;
        control("u", u)?;
        let w = control("w", w)?;
        let out = state_mut("out", out)?;
        let (dir, _) = thrust_direction(z);
        let a = w[0] / self.mass;
        *out = [S::ZERO; QUADROTOR_STATE_DIM];
        out[6] = a * dir[0];
        out[7] = a * dir[1];
        out[8] = a * dir[2];
        out[9] = w[1];
        out[10] = w[2];
        out[11] = w[3];
        Ok(())
    }

    fn running_cost_grad_z(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        state(z)?;
        control("u", u)?;
        let out = state_mut("out", out)?;
        // L depends on u only.
        *out = [S::ZERO; QUADROTOR_STATE_DIM];
        Ok(())
    }

    fn running_cost_grad_u(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        state(z)?;
        let u = control("u", u)?;
        let out = control_mut("out", out)?;
        let k = S::TWO * self.beta * self.cost_exp(u);
        *out = u.map(|uj| k * uj);
        Ok(())
    }

    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let z = state(z)?;
        let out = state_mut("out", out)?;
        let k = S::TWO * self.terminal_weight;
        for ((o, &zi), &ti) in out.iter_mut().zip(z).zip(&self.target) {
            *o = k * (zi - ti);
        }
        Ok(())
    }

    fn hamiltonian_grad_u_vjp_z(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        // g = −b(z, p) − ∇_u L(u); only b's thrust entry depends on z, through the
        // angles: (∂_z g)ᵀ w = −w₀/M · ∇_angles (f7 p₆ + f8 p₇ + f9 p₈).
        let z = state(z)?;
        let p = state(p).map_err(|e| DimensionError { what: "p", ..e })?;
        control("u", u)?;
        let w = control("w", w)?;
        let out = state_mut("out", out)?;
        let (_, jac) = thrust_direction(z);
        let a = -w[0] / self.mass;
        let d = angle_gradient(&jac, [p[6], p[7], p[8]]);
        *out = [S::ZERO; QUADROTOR_STATE_DIM];
        out[3] = a * d[0];
        out[4] = a * d[1];
        out[5] = a * d[2];
        Ok(())
    }

    fn hamiltonian_hess_uu(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        state(z)?;
        check_len("p", p, QUADROTOR_STATE_DIM)?;
        let u = control("u", u)?;
        let out: &mut [S; QUADROTOR_CONTROL_DIM * QUADROTOR_CONTROL_DIM] = {
            let found = out.len();
            out.try_into().map_err(|_| DimensionError {
                what: "out",
                expected: QUADROTOR_CONTROL_DIM * QUADROTOR_CONTROL_DIM,
                found,
            })?
        };
        let two_beta = S::TWO * self.beta;
        let k = -two_beta * self.cost_exp(u);
        for (i, (row, &ui)) in out
            .chunks_exact_mut(QUADROTOR_CONTROL_DIM)
            .zip(u)
            .enumerate()
        {
            for (j, (o, &uj)) in row.iter_mut().zip(u).enumerate() {
                let eye = if i == j { S::ONE } else { S::ZERO };
                *o = k * (eye + two_beta * ui * uj);
            }
        }
        Ok(())
    }
}

/// The names of the target's entries in a record: `target_0` … `target_11`.
const TARGET_NAMES: [&str; QUADROTOR_STATE_DIM] = [
    "target_0",
    "target_1",
    "target_2",
    "target_3",
    "target_4",
    "target_5",
    "target_6",
    "target_7",
    "target_8",
    "target_9",
    "target_10",
    "target_11",
];

/// The target's default entry `i` (2 for the position, 0 elsewhere).
const fn default_target(i: usize) -> f64 {
    if i < 3 {
        2.0
    } else {
        0.0
    }
}

/// The quadrotor's constants in field order, the target entry by entry.
macro_rules! quadrotor_constants {
    ($($i:literal)*) => {
        [
            ConstantSpec::real("mass", "mass M", 0.5, limits::POSITIVE_CONSTANT),
            ConstantSpec::real(
                "gravity",
                "gravitational acceleration g",
                1.0,
                limits::REAL_CONSTANT,
            ),
            ConstantSpec::real(
                "beta",
                "exponent β of the running cost exp(β‖u‖²)",
                1.0,
                limits::BETA,
            ),
            ConstantSpec::real(
                "terminal_weight",
                "terminal weight α_G of G = α_G ‖z − z_target‖²",
                1.0,
                limits::NONNEGATIVE_CONSTANT,
            ),
            $(ConstantSpec::real(
                TARGET_NAMES[$i],
                "entry of the target state z_target of the terminal cost",
                default_target($i),
                limits::REAL_CONSTANT,
            ),)*
            ConstantSpec::real(
                "initial_std",
                "standard deviation of the initial position and angles (velocities start at 0)",
                0.1,
                limits::NONNEGATIVE_CONSTANT,
            ),
            ConstantSpec::real("horizon", "horizon T", 5.0, limits::HORIZON),
            ConstantSpec::count("steps", "time steps nt (h = T/nt)", 250.0, limits::STEPS),
        ]
    };
}

const QUADROTOR_CONSTANTS: [ConstantSpec; 7 + QUADROTOR_STATE_DIM] =
    quadrotor_constants!(0 1 2 3 4 5 6 7 8 9 10 11);

/// Record id 0 (the variant index of format version 1), name `quadrotor`; the
/// constants in field order, the target as `target_0` … `target_11`.
impl<S: Real> RecordedProblem<S> for Quadrotor<S> {
    const ID: u32 = 0;
    const NAME: &'static str = "quadrotor";
    const CONSTANTS: &'static [ConstantSpec] = &QUADROTOR_CONSTANTS;

    fn constant(&self, name: &str) -> Option<f64> {
        let value = match name {
            "mass" => self.mass,
            "gravity" => self.gravity,
            "beta" => self.beta,
            "terminal_weight" => self.terminal_weight,
            "initial_std" => self.initial_std,
            "horizon" => self.horizon,
            "steps" => return Some(self.steps as f64),
            _ => {
                let i = TARGET_NAMES.iter().position(|&t| t == name)?;
                *self.target.get(i)?
            }
        };
        Some(value.to_f64())
    }

    fn from_constants(c: &ConstantValues<'_>) -> Result<Self, RecordError> {
        let mut target = [S::ZERO; QUADROTOR_STATE_DIM];
        for (t, name) in target.iter_mut().zip(TARGET_NAMES) {
            *t = c.real(name)?;
        }
        Ok(Self {
            mass: c.real("mass")?,
            gravity: c.real("gravity")?,
            beta: c.real("beta")?,
            terminal_weight: c.real("terminal_weight")?,
            target,
            initial_std: c.real("initial_std")?,
            horizon: c.real("horizon")?,
            steps: c.count("steps")?,
        })
    }
}

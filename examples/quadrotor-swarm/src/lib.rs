//! The authors' quadrotor swarm (`MultiQuadcopterOC` in `Quadcopter.py` of their
//! released code), a problem brought by a user in a crate of its own, written against
//! controller-core's public API only.
//!
//! N quadrotors, each with this project's quadrotor dynamics and bounds
//! ([`controller_core::Quadrotor`]: 12 states, 4 unbounded controls), fly from near the
//! origin to the common target z* = (2, 2, 2, 0, …, 0). Agent i has the state block
//! z_i = z[12i .. 12i + 12] (position p_i = z_i[0..3], angles, velocities, angular
//! velocities) and the control block u_i = u[4i .. 4i + 4] (thrust, three angular
//! accelerations). With n = 12N, m = 4N:
//!
//! ```text
//! ż_i = f_quad(z_i, u_i)                                   (no coupling in f)
//! L(z, u) = exp(β‖u‖²/N) + (α_I/(2N)) Σ_{i<j} exp(−‖p_i − p_j‖²/(2r²))
//! G(z)    = (α_G/(4N)) Σ_i ‖z_i − z*‖²
//! U       = R^{4N}
//! ```
//!
//! with β = 1/2, α_I = 0.1, r = 1, α_G = 1000, horizon T = 4.5, nt = 160, and initial
//! states with every position and angle coordinate ~ N(0, 0.1²) and the velocities 0
//! ([`Swarm::default`], [`Swarm::with_count`]).
//!
//! # Against the released code
//!
//! Checked line by line against `MultiQuadcopterOC` (repository Rish0506/ImplicitSOC,
//! `jfb-for-implicit-oc-main.zip` at commit 19f3ebb) and `example_multi_quadcopter.py`:
//!
//! * `compute_lagrangian`: `exp(0.5 * ‖u‖² / N)` with ‖u‖ the norm of the whole control
//!   row of the batch (all N agents' 4N controls together), so one exponential couples
//!   every control: β = 1/2 and the sum over all agents, as here;
//! * `_compute_interaction_term`: `Σ_{i,j} exp(−d²_ij/(2r²)) · mask / 2` (each pair
//!   once) divided by `2N`, times `alpha_interaction = 0.1`, r = 1: as here, **except the
//!   mask**. The released code counts a pair only while d²_ij < (2r)² (and d² > 1e-9);
//!   that makes L jump by (α_I/(2N))·e⁻² where two quadrotors cross the distance 2r, so
//!   L is discontinuous and its gradient is not the derivative of the cost. This crate
//!   leaves the mask out: every pair counts, and L is smooth;
//! * `compute_G`: `0.5 ‖z − z*‖² / (2N)` over all 12N coordinates (`pen_pos` is off in
//!   the script), scaled by `alphaG = 1000` in `compute_loss`: α_G ‖z − z*‖²/(4N), with
//!   z* = (2, 2, 2) in position and 0 elsewhere for every agent (`_setup_targets` with
//!   `original=True`; the single quadrotor's `QuadcopterOC` uses (2, 2, 1), the swarm
//!   does not);
//! * the dynamics are `QuadcopterOC._compute_f_single` per agent with mass 0.5 and
//!   g = 1: this project's quadrotor;
//! * the initial states: `ic_var · randn + ic_mean` with `ic_var = 0.1` (a standard
//!   deviation, despite the name) and `ic_mean = 0` for positions and angles, velocities
//!   set to 0;
//! * the script: `t_final = 4.5`, `nt = 160`, `batch_size = 50`, `alphaG = 1000`,
//!   `lr = 1e-2` with ReduceLROnPlateau (factor 0.5, patience 10), `Phi(3, 96, n)` (the
//!   value network: depth 3, width 96, rank min(10, n + 1)), the fixed point with
//!   α = 1e-4, tol 0.1 and at most 499 iterations.
//!
//! One difference that does not change the problem but does change the released code's
//! numbers: its `compute_loss` adds `h · L(t_k, z_{k+1}, u_k)`, the running cost at the
//! state **after** the Euler step, where this project's discretization (docs/method.md)
//! uses the left rule `h · L(t_k, z_k, u_k)`. Both converge to the same ∫ L dt.
//!
//! # Derivatives
//!
//! All by hand, for speed: at N = 100 (n = 1200) forward-mode vector-Jacobian products
//! would cost O(n²) per step. Per agent the dynamics and their products are
//! [`controller_core::Quadrotor`]'s own (called on the agent's 12-blocks), so they are
//! the built-in model's hand-written derivatives. With e = exp(β‖u‖²/N) and k = 2βe/N:
//!
//! ```text
//! ∇_u L      = k u
//! ∇²_uu 𝓗    = −k (I + (2β/N) u uᵀ)              (dense: the exponential couples every control)
//! ∇_{p_i} L  = −(α_I/(2N r²)) Σ_{j≠i} exp(−‖p_i − p_j‖²/(2r²)) (p_i − p_j)
//! ∇G         = (α_G/(2N)) (z − z*)
//! g = ∇_u𝓗   = −b − k u,   b_i = (∂_{u_i} f_i)ᵀ p_i   (Quadrotor::control_gain per agent)
//! ```
//!
//! L's u-part depends on u only and its interaction part on z only, so (∂_z g)ᵀw is the
//! quadrotor's per agent. The Hessian is **not** diagonal
//! ([`Problem::hessian_is_diagonal`] is `false`, as for the built-in quadrotor): the
//! fixed-point map is gradient ascent and does not need it; `jfb-diag` uses its diagonal
//! and `implicit` solves with the full m × m matrix. `--solver newton` uses the swarm's
//! own candidate instead ([`Problem::newton_candidate`]): the maximiser in closed form,
//! through Lambert's W ([`lambert_w`]). Every derivative is checked against
//! central differences (`controller_core::check`) and against automatic
//! differentiation of the same primal methods (`controller_core::autodiff::Autodiff`)
//! in the crate's tests.
//!
//! # Record
//!
//! Id 1025, name `quadrotor_swarm`, thirteen constants of the problem
//! ([`RecordedProblem`]), the number of quadrotors `count` among them as a count, and two
//! of the controller's value priors, `value_prior_time` and `riccati_prior` ([`riccati`]),
//! which a record leaves out when they are 0 (so blobs without a prior keep their bytes).
#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic,
        clippy::unreachable,
        clippy::todo,
        clippy::unimplemented
    )
)]

#[cfg(feature = "train")]
extern crate std;

pub mod riccati;
#[cfg(feature = "train")]
pub mod train;

use controller_core::limits::{self, Limit};
use controller_core::problem::{check_len, DimensionError};
use controller_core::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use controller_core::{Problem, Quadrotor, Real, TrainingProblem};
use riccati::{RiccatiGain, RiccatiModel};

/// States per quadrotor.
pub const AGENT_STATE_DIM: usize = 12;
/// Controls per quadrotor.
pub const AGENT_CONTROL_DIM: usize = 4;

/// The record id of this problem (1024 is the pendulum example's).
pub const SWARM_ID: u32 = controller_core::record::USER_ID_START + 1;

/// The N = 6 preset's controller, as firmware compiles it: n = 72, m = 24, the preset's
/// network (depth 4, width 128, rank 10: the released script's 3 × 96 ends at 1.26× the
/// optimum against the preset's 1.16×, README "Results"), f32 weights.
pub type Swarm6Controller<'a> =
    controller_core::Controller<'a, f32, Swarm<f32>, 72, 24, 73, 128, 4, 10>;
/// [`Swarm6Controller`] reading binary16 weights (f32 arithmetic).
pub type Swarm6ControllerF16<'a> = controller_core::Controller<
    'a,
    f32,
    Swarm<f32>,
    72,
    24,
    73,
    128,
    4,
    10,
    &'a [controller_core::value_net::f16],
>;

/// The domain of the number of quadrotors N.
pub const COUNT: Limit = Limit {
    what: "the number of quadrotors N",
    min: 1.0,
    max: 333.0,
    reason: "n = 12N must stay within the state limit of 4000 (limits::STATE_DIM); the \
             presets use 6 and 100",
};

/// The domain of the Riccati prior's weight w.
pub const RICCATI_WEIGHT: Limit = Limit {
    what: "the weight w of the Riccati value prior",
    min: 0.0,
    max: 1.0,
    reason: "0 leaves the prior out, 1 is the linear-quadratic model's whole value",
};

/// The swarm problem; every constant is a field, with the released code's defaults
/// ([`Swarm::default`]: N = 6).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Swarm<S> {
    /// The number of quadrotors N (n = 12N, m = 4N).
    pub count: usize,
    /// Mass M of each quadrotor (0.5).
    pub mass: S,
    /// Gravity g (1).
    pub gravity: S,
    /// Exponent β of the control cost exp(β‖u‖²/N) (1/2).
    pub beta: S,
    /// Interaction weight α_I (0.1).
    pub interaction_weight: S,
    /// Interaction length r (1).
    pub interaction_radius: S,
    /// Terminal weight α_G of G = α_G Σ_i ‖z_i − z*‖²/(4N) (1000).
    pub terminal_weight: S,
    /// The target position of every quadrotor ((2, 2, 2)); the target of the other nine
    /// coordinates is 0.
    pub target: [S; 3],
    /// Standard deviation of the initial positions and angles (0.1); the initial
    /// velocities are 0.
    pub initial_std: S,
    /// Horizon T (4.5).
    pub horizon: S,
    /// Time steps nt (160).
    pub steps: usize,
    /// τ of the value prior b(t, z) = e^{−(T − t)/τ} G(z) that the controller adds to the
    /// network's value (0: none). Not part of the problem's cost or dynamics: it shapes
    /// the controller's value function, φ_θ + b, so that the network need not carry the
    /// stiff terminal cost's curvature near t = T (measured in the README, "Three ways to
    /// make the stiff terminal cost trainable, tried": it does not help).
    pub value_prior_time: S,
    /// Weight w of the Riccati value prior w Σ_i (½ e_iᵀ P(T − t) e_i + a(T − t)ᵀ e_i),
    /// e_i = z_i − z*, that the controller adds to the network's value (0: none;
    /// [`riccati`]). Like τ, not part of the problem's cost or dynamics; measured in the
    /// README: it does not help either.
    pub riccati_prior: S,
}

impl<S: Real> Default for Swarm<S> {
    /// The N = 6 preset.
    fn default() -> Self {
        let c = S::from_f64;
        Self {
            count: 6,
            mass: c(0.5),
            gravity: c(1.0),
            beta: c(0.5),
            interaction_weight: c(0.1),
            interaction_radius: c(1.0),
            terminal_weight: c(1000.0),
            target: [c(2.0); 3],
            initial_std: c(0.1),
            horizon: c(4.5),
            steps: 160,
            value_prior_time: S::ZERO,
            riccati_prior: S::ZERO,
        }
    }
}

impl<S: Real> Swarm<S> {
    /// The default constants with `count` quadrotors (the presets: 6 and 100).
    pub fn with_count(count: usize) -> Self {
        Self {
            count,
            ..Self::default()
        }
    }

    /// The same problem in another scalar type.
    pub fn cast<T: Real>(&self) -> Swarm<T> {
        let c = |x: S| T::from_f64(x.to_f64());
        Swarm {
            count: self.count,
            mass: c(self.mass),
            gravity: c(self.gravity),
            beta: c(self.beta),
            interaction_weight: c(self.interaction_weight),
            interaction_radius: c(self.interaction_radius),
            terminal_weight: c(self.terminal_weight),
            target: self.target.map(c),
            initial_std: c(self.initial_std),
            horizon: c(self.horizon),
            steps: self.steps,
            value_prior_time: c(self.value_prior_time),
            riccati_prior: c(self.riccati_prior),
        }
    }

    /// N as a scalar.
    fn n_agents(&self) -> S {
        S::from_usize(self.count)
    }

    /// One agent as controller-core's quadrotor: its mass and gravity (all that its
    /// dynamics and their derivatives use), and the cost constants that make the
    /// single quadrotor the whole problem at N = 1 (β/N, α_G/(4N), the target, T, nt).
    pub fn agent(&self) -> Quadrotor<S> {
        let mut target = [S::ZERO; AGENT_STATE_DIM];
        for (t, &v) in target.iter_mut().zip(&self.target) {
            *t = v;
        }
        let n = self.n_agents();
        Quadrotor {
            mass: self.mass,
            gravity: self.gravity,
            beta: self.beta / n,
            terminal_weight: self.terminal_weight / (S::from_f64(4.0) * n),
            target,
            initial_std: self.initial_std,
            horizon: self.horizon,
            steps: self.steps,
        }
    }

    /// c(t) = e^{−(T − t)/τ} α_G/(2N), the gain of the value prior's costate: the
    /// controller's costate is p + c(t)(z − z*), that is ∇_z(φ_θ + b) with
    /// b(t, z) = e^{−(T − t)/τ} G(z) (τ = [`Swarm::value_prior_time`]; 0 when τ = 0).
    pub fn prior_gain(&self, t: S) -> S {
        if self.value_prior_time <= S::ZERO {
            return S::ZERO;
        }
        let w = (-(self.horizon - t) / self.value_prior_time).exp();
        w * S::TWO * self.terminal_weight / (S::from_f64(4.0) * self.n_agents())
    }

    /// w P(T − t) and w a(T − t), the Riccati prior's gain and affine term at time t
    /// (zero when w = 0; [`riccati`]).
    pub fn riccati_gain(&self, t: S) -> RiccatiGain<S> {
        let w = self.riccati_prior.to_f64();
        if w == 0.0 {
            return RiccatiGain::zero();
        }
        let model = RiccatiModel {
            count: self.count as f64,
            mass: self.mass.to_f64(),
            gravity: self.gravity.to_f64(),
            beta: self.beta.to_f64(),
            terminal_weight: self.terminal_weight.to_f64(),
            step: self.horizon.to_f64() / self.steps.max(1) as f64,
        };
        model.gain(w, (self.horizon - t).to_f64())
    }

    /// Both priors at time t.
    fn value_prior(&self, t: S) -> ValuePrior<S> {
        let c = self.prior_gain(t);
        let riccati = self.riccati_gain(t);
        ValuePrior {
            active: c != S::ZERO || self.riccati_prior != S::ZERO,
            c,
            riccati,
        }
    }

    /// e = exp(β‖u‖²/N), the control cost.
    fn control_exp(&self, u: &[S]) -> S {
        let sq = u.iter().fold(S::ZERO, |a, &x| a + x * x);
        (self.beta * sq / self.n_agents()).exp()
    }

    /// The interaction term (α_I/(2N)) Σ_{i<j} exp(−‖p_i − p_j‖²/(2r²)), with its
    /// gradient written into `grad` (length n, overwritten) when given.
    fn interaction(&self, z: &[S], mut grad: Option<&mut [S]>) -> S {
        if let Some(g) = grad.as_deref_mut() {
            g.iter_mut().for_each(|x| *x = S::ZERO);
        }
        let r2 = self.interaction_radius * self.interaction_radius;
        let inv_two_r2 = S::ONE / (S::TWO * r2);
        let scale = self.interaction_weight / (S::TWO * self.n_agents());
        let mut total = S::ZERO;
        for (i, zi) in z.chunks_exact(AGENT_STATE_DIM).enumerate() {
            let pi = position(zi);
            for (j, zj) in z.chunks_exact(AGENT_STATE_DIM).enumerate().skip(i + 1) {
                let pj = position(zj);
                let d = [pi[0] - pj[0], pi[1] - pj[1], pi[2] - pj[2]];
                let d2 = d[0] * d[0] + d[1] * d[1] + d[2] * d[2];
                let e = (-d2 * inv_two_r2).exp();
                total += e;
                if let Some(g) = grad.as_deref_mut() {
                    // ∂/∂p_i exp(−‖d‖²/(2r²)) = −exp(…) d / r², and the opposite for p_j.
                    let c = scale * e / r2;
                    add_position(g, i, d, -c);
                    add_position(g, j, d, c);
                }
            }
        }
        scale * total
    }
}

/// W(x), the principal branch of Lambert's W (w e^w = x, w ≥ 0 for x ≥ 0), of
/// x = e^{log_x}: Newton's method on w e^w − x from ln(1 + x) where x < e (from above:
/// the function is convex and increasing), on w + ln w − ln x from ln x − ln ln x where
/// x ≥ e (from below: concave and increasing), so each converges monotonically; at most
/// 40 steps (quadratic convergence needs about 5), stopping when a step no longer
/// moves w. NaN for a NaN argument, +∞ for +∞, 0 for −∞ (x = 0).
pub fn lambert_w<S: Real>(log_x: S) -> S {
    // NaN and +∞ are not finite; neither is −∞, whose W is 0.
    if !log_x.is_finite() {
        return if log_x < S::ZERO { S::ZERO } else { log_x };
    }
    let tiny = S::from_f64(4.0) * S::EPSILON;
    if log_x < S::ONE {
        let x = log_x.exp();
        let mut w = x.ln_1p();
        for _ in 0..40 {
            let e = w.exp();
            let step = (w * e - x) / (e * (S::ONE + w));
            w -= step;
            if !step.is_finite() || step.abs() <= tiny * w.abs() {
                break;
            }
        }
        w
    } else {
        let mut w = log_x - log_x.ln();
        for _ in 0..40 {
            let step = (w + w.ln() - log_x) * w / (w + S::ONE);
            w -= step;
            if !step.is_finite() || step.abs() <= tiny * w {
                break;
            }
        }
        w
    }
}

/// The value priors at one time: the costate shift c(t)(z_i − z*) + w (P (z_i − z*) + a).
struct ValuePrior<S> {
    /// Whether either prior is on (the plain path is taken otherwise, bit for bit).
    active: bool,
    /// c(t) of the exponential prior ([`Swarm::prior_gain`]).
    c: S,
    /// w P(T − t) and w a(T − t) of the Riccati prior ([`Swarm::riccati_gain`]).
    riccati: RiccatiGain<S>,
}

impl<S: Real> ValuePrior<S> {
    /// Agent i's costate with the priors: p_i + c(t)(z_i − z*) + w (P (z_i − z*) + a).
    fn costate(&self, q: &Quadrotor<S>, zi: &[S], pi: &[S]) -> [S; AGENT_STATE_DIM] {
        let mut e = [S::ZERO; AGENT_STATE_DIM];
        for ((x, &z), &target) in e.iter_mut().zip(zi).zip(&q.target) {
            *x = z - target;
        }
        let mut out = [S::ZERO; AGENT_STATE_DIM];
        for ((o, &p), &x) in out.iter_mut().zip(pi).zip(&e) {
            *o = p + self.c * x;
        }
        self.riccati.add_product(&e, &mut out);
        self.riccati.add_affine(&mut out);
        out
    }

    /// `out −= (c I + w P) v`: the priors' part of (∂_z g)ᵀw with v = (∂_u f) w (P is
    /// symmetric).
    fn subtract_transpose(&self, v: &[S], out: &mut [S]) {
        let mut pv = [S::ZERO; AGENT_STATE_DIM];
        for (x, &vk) in pv.iter_mut().zip(v) {
            *x = self.c * vk;
        }
        self.riccati.add_product(v, &mut pv);
        for (o, &x) in out.iter_mut().zip(&pv) {
            *o -= x;
        }
    }
}

/// (x, y, z) of an agent's state block (zeros for a short block, which the callers'
/// length checks exclude).
fn position<S: Real>(zi: &[S]) -> [S; 3] {
    match zi {
        [x, y, z, ..] => [*x, *y, *z],
        _ => [S::ZERO; 3],
    }
}

/// `g[12i .. 12i + 3] += c d`.
fn add_position<S: Real>(g: &mut [S], i: usize, d: [S; 3], c: S) {
    if let Some(block) = g.get_mut(i * AGENT_STATE_DIM..i * AGENT_STATE_DIM + 3) {
        for (gk, dk) in block.iter_mut().zip(d) {
            *gk += c * dk;
        }
    }
}

impl<S: Real> Problem<S> for Swarm<S> {
    fn state_dim(&self) -> usize {
        AGENT_STATE_DIM * self.count
    }
    fn control_dim(&self) -> usize {
        AGENT_CONTROL_DIM * self.count
    }
    fn horizon(&self) -> S {
        self.horizon
    }
    fn steps(&self) -> usize {
        self.steps
    }

    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let (n, m) = (self.state_dim(), self.control_dim());
        check_len("z", z, n)?;
        check_len("u", u, m)?;
        check_len("out", out, n)?;
        let q = self.agent();
        for ((zi, ui), oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(u.chunks_exact(AGENT_CONTROL_DIM))
            .zip(out.chunks_exact_mut(AGENT_STATE_DIM))
        {
            Problem::dynamics(&q, t, zi, ui, oi)?;
        }
        Ok(())
    }

    fn running_cost(&self, _t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        check_len("z", z, self.state_dim())?;
        check_len("u", u, self.control_dim())?;
        Ok(self.control_exp(u) + self.interaction(z, None))
    }

    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        check_len("z", z, self.state_dim())?;
        let mut sum = S::ZERO;
        for zi in z.chunks_exact(AGENT_STATE_DIM) {
            for (k, &x) in zi.iter().enumerate() {
                let target = self.target.get(k).copied().unwrap_or(S::ZERO);
                sum += (x - target).sq();
            }
        }
        Ok(self.terminal_weight * sum / (S::from_f64(4.0) * self.n_agents()))
    }

    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        let inf = S::from_f64(f64::INFINITY);
        (j < self.control_dim()).then_some((-inf, inf))
    }

    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        // U = R^{4N}: the projection is the identity.
        check_len("u", u, self.control_dim())
    }

    fn hamiltonian_grad_u(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        // The cache is b itself, so the cached path writes b into `out` first and then
        // g = −b − k u in place: the same operations as the cached solve.
        self.prepare_hamiltonian(t, z, p, out)?;
        check_len("u", u, self.control_dim())?;
        let k = S::TWO * self.beta * self.control_exp(u) / self.n_agents();
        for (o, &uj) in out.iter_mut().zip(u) {
            *o = -*o - k * uj;
        }
        Ok(())
    }

    fn hamiltonian_cache_len(&self) -> usize {
        self.control_dim()
    }

    fn prepare_hamiltonian(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        cache: &mut [S],
    ) -> Result<(), DimensionError> {
        // b = (∂_u f)ᵀp, agent by agent: g = −b − k u.
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("p", p, n)?;
        check_len("cache", cache, self.control_dim())?;
        let q = self.agent();
        let prior = self.value_prior(t);
        for ((zi, pi), ci) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(p.chunks_exact(AGENT_STATE_DIM))
            .zip(cache.chunks_exact_mut(AGENT_CONTROL_DIM))
        {
            let b = if prior.active {
                q.control_gain(zi, &prior.costate(&q, zi, pi))?
            } else {
                q.control_gain(zi, pi)?
            };
            ci.copy_from_slice(&b);
        }
        Ok(())
    }

    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let m = self.control_dim();
        check_len("cache", cache, m)?;
        check_len("u", u, m)?;
        check_len("out", out, m)?;
        let k = S::TWO * self.beta * self.control_exp(u) / self.n_agents();
        for ((o, &bj), &uj) in out.iter_mut().zip(cache).zip(u) {
            *o = -bj - k * uj;
        }
        Ok(())
    }

    fn hessian_is_diagonal(&self) -> bool {
        // exp(β‖u‖²/N) couples every pair of controls.
        false
    }

    /// The agents: every quadrotor has the same dynamics and the same target, so
    /// `train --value-network shared` can give φ(t, z) = Σ_i ψ(t, z_i) with one ψ of
    /// 13 inputs (offsets 0: the agents share one frame). The sum is an ansatz: the
    /// control cost exp(β‖u‖²/N) and the pairwise term couple the agents.
    fn value_blocks(&self) -> usize {
        self.count
    }

    fn hamiltonian_hess_uu_diag(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let (n, m) = (self.state_dim(), self.control_dim());
        check_len("z", z, n)?;
        check_len("p", p, n)?;
        check_len("u", u, m)?;
        check_len("out", out, m)?;
        let c = S::TWO * self.beta / self.n_agents();
        let k = -c * self.control_exp(u);
        for (o, &uj) in out.iter_mut().zip(u) {
            *o = k * (S::ONE + c * uj * uj);
        }
        Ok(())
    }

    fn has_newton_candidate(&self) -> bool {
        true
    }

    /// The maximiser of 𝓗 itself (so `--solver newton` converges in one candidate):
    /// g = −b − k(u) u with b = (∂_u f)ᵀp independent of u (f is affine in u) and
    /// k(u) = (2β/N) e^{β‖u‖²/N}, so g = 0 at u* = −s b/‖b‖ where s ≥ 0 solves
    /// (2β/N) s e^{βs²/N} = ‖b‖, that is y e^y = x with y = 2βs²/N and
    /// x = N‖b‖²/(2β): y = W(x), the principal branch of Lambert's W ([`lambert_w`]).
    /// 𝓗 is strictly concave in u, so u* is its only maximiser.
    fn newton_candidate(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        v: &mut [S],
    ) -> Result<bool, DimensionError> {
        let m = self.control_dim();
        check_len("u", u, m)?;
        check_len("g", g, m)?;
        // v holds b first.
        self.prepare_hamiltonian(t, z, p, v)?;
        let scale = v.iter().fold(S::ZERO, |a, &b| a.max(b.abs()));
        if !scale.is_finite() {
            return Ok(false);
        }
        if scale == S::ZERO {
            v.iter_mut().for_each(|x| *x = S::ZERO);
            return Ok(true);
        }
        let norm = scale * v.iter().fold(S::ZERO, |a, &b| a + (b / scale).sq()).sqrt();
        let n = self.n_agents();
        // ln x without forming x (‖b‖² overflows f32 long before W(x) does).
        let log_x = n.ln() + S::TWO * norm.ln() - (S::TWO * self.beta).ln();
        let y = lambert_w(log_x);
        let s = (y * n / (S::TWO * self.beta)).sqrt();
        if !s.is_finite() {
            return Ok(false);
        }
        let c = -s / norm;
        v.iter_mut().for_each(|b| *b = c * *b);
        Ok(true)
    }

    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        check_len("out", out, self.state_dim())?;
        out.iter_mut().for_each(|o| *o = S::ZERO);
        Ok(())
    }

    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        check_len("out", out, self.state_dim())?;
        for oi in out.chunks_exact_mut(AGENT_STATE_DIM) {
            for (k, o) in oi.iter_mut().enumerate() {
                *o = if k < 6 { self.initial_std } else { S::ZERO };
            }
        }
        Ok(())
    }

    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        // The root mean square over quadrotors of the position error.
        check_len("z", z, self.state_dim())?;
        let mut sum = S::ZERO;
        for zi in z.chunks_exact(AGENT_STATE_DIM) {
            for (&x, &t) in position(zi).iter().zip(&self.target) {
                sum += (x - t).sq();
            }
        }
        Ok((sum / self.n_agents()).sqrt())
    }
}

impl<S: Real> TrainingProblem<S> for Swarm<S> {
    fn dynamics_vjp_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("u", u, self.control_dim())?;
        check_len("lambda", lambda, n)?;
        check_len("out", out, n)?;
        let q = self.agent();
        for (((zi, ui), li), oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(u.chunks_exact(AGENT_CONTROL_DIM))
            .zip(lambda.chunks_exact(AGENT_STATE_DIM))
            .zip(out.chunks_exact_mut(AGENT_STATE_DIM))
        {
            q.dynamics_vjp_z(t, zi, ui, li, oi)?;
        }
        Ok(())
    }

    fn dynamics_vjp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("u", u, self.control_dim())?;
        check_len("lambda", lambda, n)?;
        check_len("out", out, self.control_dim())?;
        let q = self.agent();
        for (((zi, ui), li), oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(u.chunks_exact(AGENT_CONTROL_DIM))
            .zip(lambda.chunks_exact(AGENT_STATE_DIM))
            .zip(out.chunks_exact_mut(AGENT_CONTROL_DIM))
        {
            q.dynamics_vjp_u(t, zi, ui, li, oi)?;
        }
        Ok(())
    }

    fn dynamics_jvp_u(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let (n, m) = (self.state_dim(), self.control_dim());
        check_len("z", z, n)?;
        check_len("u", u, m)?;
        check_len("w", w, m)?;
        check_len("out", out, n)?;
        let q = self.agent();
        for (((zi, ui), wi), oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(u.chunks_exact(AGENT_CONTROL_DIM))
            .zip(w.chunks_exact(AGENT_CONTROL_DIM))
            .zip(out.chunks_exact_mut(AGENT_STATE_DIM))
        {
            q.dynamics_jvp_u(t, zi, ui, wi, oi)?;
        }
        Ok(())
    }

    fn running_cost_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        self.running_cost_with_grad_z(t, z, u, out).map(|_| ())
    }

    fn running_cost_with_grad_z(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<S, DimensionError> {
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("u", u, self.control_dim())?;
        check_len("out", out, n)?;
        let interaction = self.interaction(z, Some(out));
        Ok(self.control_exp(u) + interaction)
    }

    fn running_cost_grad_u(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let m = self.control_dim();
        check_len("z", z, self.state_dim())?;
        check_len("u", u, m)?;
        check_len("out", out, m)?;
        let k = S::TWO * self.beta * self.control_exp(u) / self.n_agents();
        for (o, &uj) in out.iter_mut().zip(u) {
            *o = k * uj;
        }
        Ok(())
    }

    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("out", out, n)?;
        let k = self.terminal_weight / (S::TWO * self.n_agents());
        for (zi, oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(out.chunks_exact_mut(AGENT_STATE_DIM))
        {
            for (kk, (o, &x)) in oi.iter_mut().zip(zi).enumerate() {
                let target = self.target.get(kk).copied().unwrap_or(S::ZERO);
                *o = k * (x - target);
            }
        }
        Ok(())
    }

    fn hamiltonian_grad_u_vjp_z(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        w: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        // g = −b(z, p) − k(u) u: only b depends on z, agent by agent (the quadrotor's).
        let (n, m) = (self.state_dim(), self.control_dim());
        check_len("z", z, n)?;
        check_len("p", p, n)?;
        check_len("u", u, m)?;
        check_len("w", w, m)?;
        check_len("out", out, n)?;
        let q = self.agent();
        let prior = self.value_prior(t);
        for ((((zi, pi), ui), wi), oi) in z
            .chunks_exact(AGENT_STATE_DIM)
            .zip(p.chunks_exact(AGENT_STATE_DIM))
            .zip(u.chunks_exact(AGENT_CONTROL_DIM))
            .zip(w.chunks_exact(AGENT_CONTROL_DIM))
            .zip(out.chunks_exact_mut(AGENT_STATE_DIM))
        {
            if prior.active {
                // g = −(∂_u f)ᵀ(p + (cI + wP)(z − z*)) − …: the priors add
                // −(cI + wP)(∂_u f) w.
                let pp = prior.costate(&q, zi, pi);
                q.hamiltonian_grad_u_vjp_z(t, zi, &pp, ui, wi, oi)?;
                let mut fw = [S::ZERO; AGENT_STATE_DIM];
                q.dynamics_jvp_u(t, zi, ui, wi, &mut fw)?;
                prior.subtract_transpose(&fw, oi);
            } else {
                q.hamiltonian_grad_u_vjp_z(t, zi, pi, ui, wi, oi)?;
            }
        }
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
        let (n, m) = (self.state_dim(), self.control_dim());
        check_len("z", z, n)?;
        check_len("p", p, n)?;
        check_len("u", u, m)?;
        check_len("out", out, m.saturating_mul(m))?;
        let c = S::TWO * self.beta / self.n_agents();
        let k = -c * self.control_exp(u);
        for (i, (row, &ui)) in out.chunks_exact_mut(m).zip(u).enumerate() {
            for (j, (o, &uj)) in row.iter_mut().zip(u).enumerate() {
                let eye = if i == j { S::ONE } else { S::ZERO };
                *o = k * (eye + c * ui * uj);
            }
        }
        Ok(())
    }
}

/// Record id 1025 ([`SWARM_ID`]), name `quadrotor_swarm`; the target as `target_x`,
/// `target_y`, `target_z`.
impl<S: Real> RecordedProblem<S> for Swarm<S> {
    const ID: u32 = SWARM_ID;
    const NAME: &'static str = "quadrotor_swarm";
    const CONSTANTS: &'static [ConstantSpec] = &[
        ConstantSpec::count(
            "count",
            "number of quadrotors N (n = 12N, m = 4N)",
            6.0,
            COUNT,
        ),
        ConstantSpec::real(
            "mass",
            "mass M of each quadrotor",
            0.5,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "gravity",
            "gravitational acceleration g",
            1.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "beta",
            "exponent β of the control cost exp(β‖u‖²/N)",
            0.5,
            limits::BETA,
        ),
        ConstantSpec::real(
            "interaction_weight",
            "weight α_I of the interaction (α_I/(2N)) Σ_{i<j} exp(−‖p_i − p_j‖²/(2r²))",
            0.1,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "interaction_radius",
            "interaction length r",
            1.0,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "terminal_weight",
            "terminal weight α_G of G = α_G Σ_i ‖z_i − z*‖²/(4N)",
            1000.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "target_x",
            "target x of every quadrotor",
            2.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "target_y",
            "target y of every quadrotor",
            2.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "target_z",
            "target z of every quadrotor",
            2.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "initial_std",
            "standard deviation of the initial positions and angles (velocities start at 0)",
            0.1,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real("horizon", "horizon T", 4.5, limits::HORIZON),
        ConstantSpec::count("steps", "time steps nt (h = T/nt)", 160.0, limits::STEPS),
        ConstantSpec::real(
            "value_prior_time",
            "time τ of the controller's value prior e^{−(T − t)/τ} G(z) (0: none; not part of the problem's cost)",
            0.0,
            limits::NONNEGATIVE_CONSTANT,
        )
        .absent_means(0.0),
        ConstantSpec::real(
            "riccati_prior",
            "weight w of the controller's Riccati value prior w Σ_i (½ e_iᵀ P(T − t) e_i + a(T − t)ᵀ e_i), e_i = z_i − z*, the linear-quadratic value at hover (0: none; not part of the problem's cost)",
            0.0,
            RICCATI_WEIGHT,
        )
        .absent_means(0.0),
    ];

    fn constant(&self, name: &str) -> Option<f64> {
        let v = match name {
            "count" => return Some(self.count as f64),
            "steps" => return Some(self.steps as f64),
            "mass" => self.mass,
            "gravity" => self.gravity,
            "beta" => self.beta,
            "interaction_weight" => self.interaction_weight,
            "interaction_radius" => self.interaction_radius,
            "terminal_weight" => self.terminal_weight,
            "target_x" => *self.target.first()?,
            "target_y" => *self.target.get(1)?,
            "target_z" => *self.target.get(2)?,
            "initial_std" => self.initial_std,
            "horizon" => self.horizon,
            "value_prior_time" => self.value_prior_time,
            "riccati_prior" => self.riccati_prior,
            _ => return None,
        };
        Some(v.to_f64())
    }

    fn from_constants(c: &ConstantValues<'_>) -> Result<Self, RecordError> {
        Ok(Self {
            count: c.count("count")?,
            mass: c.real("mass")?,
            gravity: c.real("gravity")?,
            beta: c.real("beta")?,
            interaction_weight: c.real("interaction_weight")?,
            interaction_radius: c.real("interaction_radius")?,
            terminal_weight: c.real("terminal_weight")?,
            target: [
                c.real("target_x")?,
                c.real("target_y")?,
                c.real("target_z")?,
            ],
            initial_std: c.real("initial_std")?,
            horizon: c.real("horizon")?,
            steps: c.count("steps")?,
            value_prior_time: c.real("value_prior_time")?,
            riccati_prior: c.real("riccati_prior")?,
        })
    }
}

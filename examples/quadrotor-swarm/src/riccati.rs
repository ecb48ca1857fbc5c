//! The Riccati value prior: the value function of the swarm's linear-quadratic
//! approximation at hover over the target, which the controller can add to the network's.
//!
//! # Why
//!
//! The terminal cost G = (α_G/(4N)) Σ_i ‖z_i − z*‖² is stiff (α_G = 1000): the value's
//! curvature in z grows from about 10⁻² at t = 0 to α_G/(2N) at t = T, roughly as
//! (T − t)⁻³ over the last second. A network φ_θ(t, z) has to build that growth from its
//! time input. The prior carries it instead: with the prior of weight w the controller's
//! costate is
//!
//! ```text
//! p_i = ∇_{z_i} φ_θ(t, z) + w (P(T − t) (z_i − z*) + a(T − t))
//! ```
//!
//! that is the gradient of φ_θ + w Σ_i (½ (z_i − z*)ᵀ P (z_i − z*) + aᵀ(z_i − z*)), and
//! the network learns what the linear-quadratic model misses (the nonlinearity, the
//! coupling of the agents through exp(β‖u‖²/N) and the interaction). Measured at N = 6
//! (the crate's README, "Three ways to make the stiff terminal cost trainable"), it does
//! not help: its linear gains are wrong at the tilts the plan reaches, and the network
//! spends its training cancelling them.
//!
//! # The model
//!
//! One quadrotor linearised at the target z* with the hover thrust u₀ = M g (angles,
//! velocities and torques 0) decouples into four integrator chains; with s the chain's
//! state, ṡ_k = a_k s_{k+1} and ṡ_last = b v_j (v = u − u_h):
//!
//! ```text
//! z:   (z, v_z)              a = (1)        b = 1/M   control thrust
//! yaw: (ψ, ψ̇)                a = (1)        b = 1     control u₁
//! x:   (x, v_x, θ, θ̇)        a = (1, g, 1)  b = 1     control u₂
//! y:   (y, v_y, φ, φ̇)        a = (1, −g, 1) b = 1     control u₃
//! ```
//!
//! (∂(f₇, f₈)/∂(θ, φ) = (1, −1) at zero angles, times the thrust acceleration u₀/M = g;
//! the test `the_riccati_prior_solves_the_riccati_equation_of_the_hover_linearisation`
//! takes A and B from central differences of the quadrotor's dynamics instead). The
//! running cost is expanded at hover to second order, L ≈ L_h + ℓᵀv + ½ vᵀRv, with
//! R = diag(r_j), r_j = k_h (1 + (2β/N) u_{h,j}²), k_h = (2β/N) e^{β (M g)²}, and
//! ℓ = k_h u_h (the other agents' hover thrusts, which couple through the exponential,
//! are left out). G's curvature is q = α_G/(2N) in every coordinate.
//!
//! The value of that linear-quadratic problem is ½ eᵀPe + aᵀe + const, e = z_i − z*.
//! With v = w − R⁻¹ℓ the linear cost term becomes a constant drift d = −B R⁻¹ℓ (only the
//! thrust has one: without its hover value the quadrotor falls), and the value is the
//! cheapest way to move the free terminal state:
//!
//! ```text
//! x_free(τ) = E e + δ,   E = e^{Aτ},   δ = ∫₀^τ e^{Aσ} d dσ
//! ½ x_freeᵀ M x_free,    M = (Q_f⁻¹ + W(τ))⁻¹,   W(τ) = (b²/r) ∫₀^τ e^{Aσ} e_l e_lᵀ e^{Aᵀσ} dσ
//! P = Eᵀ M E,   a = Eᵀ M δ
//! ```
//!
//! with τ = T − t, Q_f = q I and e_l the chain's last unit vector. P solves the Riccati
//! equation dP/dτ = AᵀP + PA − P B R⁻¹ Bᵀ P with P(0) = qI, and a solves
//! da/dτ = Aᵀa − P B R⁻¹ (Bᵀa + ℓ) with a(0) = 0 (both checked by the tests). Because A
//! is nilpotent every entry is a polynomial in τ: E_ik = κ_ik τ^{k−i}/(k − i)!,
//! κ_ik = a_i ⋯ a_{k−1}; W_ij = (b²/r) κ_{i,l} κ_{j,l} τ^{d_i+d_j+1}/(d_i! d_j! (d_i+d_j+1))
//! and δ_i = κ_{i,l} d τ^{d_i+1}/(d_i+1)! with d_i = l − i. M comes from a Cholesky
//! factorisation of the Jacobi-scaled Q_f⁻¹ + W, in f64 whatever the controller's scalar
//! (W is a Gramian, ill-conditioned at large τ); a few hundred operations per call,
//! shared by the agents.
//!
//! # The lead
//!
//! The controller maximises 𝓗 with the costate at the current state, a continuous-time
//! law, and the plant steps by forward Euler with h = T/nt. Near t = T the
//! linear-quadratic gain of the driven coordinate reaches (b²/r) P_ll ≈ (b²/r) q, about
//! 440 per second for the angular rates at N = 6, while a step of h = 0.028 resolves at
//! most 1/h = 36: the closed loop of the prior alone overshoots and flips the
//! quadrotors. So each chain of `len` coordinates is evaluated at τ + len² h: as
//! q → ∞, P_ll(τ) → len² r/(b² τ) (the minimum-energy gain of an integrator chain), so
//! with the lead h (b²/r) P_ll ≤ 1 at every t, the rate of one Euler step (checked by
//! `the_riccati_prior_never_asks_for_more_than_one_euler_step`). The network supplies
//! the rest of the curvature near t = T.

use controller_core::Real;

/// The state index, the control index and the chain coefficients of one chain.
struct Chain {
    /// The chain's coordinates in an agent's 12-block, from the position to the
    /// coordinate the control drives.
    index: [usize; 4],
    /// How many of `index` are used (2 or 4).
    len: usize,
    /// The control that drives the last coordinate.
    control: usize,
}

/// The four chains of the hover linearisation (module docs).
const CHAINS: [Chain; 4] = [
    Chain {
        index: [2, 8, 0, 0],
        len: 2,
        control: 0,
    },
    Chain {
        index: [3, 9, 0, 0],
        len: 2,
        control: 1,
    },
    Chain {
        index: [0, 6, 4, 10],
        len: 4,
        control: 2,
    },
    Chain {
        index: [1, 7, 5, 11],
        len: 4,
        control: 3,
    },
];

/// The constants the prior depends on.
#[derive(Clone, Copy, Debug)]
pub struct RiccatiModel {
    /// The number of quadrotors N.
    pub count: f64,
    /// Mass M.
    pub mass: f64,
    /// Gravity g.
    pub gravity: f64,
    /// β of exp(β‖u‖²/N).
    pub beta: f64,
    /// α_G of G.
    pub terminal_weight: f64,
    /// The time step h of the controller's discretisation: a chain of `len` coordinates
    /// is evaluated `len² h` earlier than the time-to-go asks (module docs, "The lead");
    /// 0 gives the continuous P(τ) itself.
    pub step: f64,
}

/// P(τ) and a(τ) of one agent, chain by chain (module docs), times the prior's weight.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RiccatiGain<S> {
    blocks: [[[S; 4]; 4]; 4],
    affine: [[S; 4]; 4],
}

impl<S: Real> RiccatiGain<S> {
    /// No prior: P = 0.
    pub fn zero() -> Self {
        Self {
            blocks: [[[S::ZERO; 4]; 4]; 4],
            affine: [[S::ZERO; 4]; 4],
        }
    }

    /// `out += a`, the affine term of one agent's costate shift (12 entries).
    pub fn add_affine(&self, out: &mut [S]) {
        for (chain, a) in CHAINS.iter().zip(&self.affine) {
            let idx = chain.index.get(..chain.len).unwrap_or(&[]);
            for (&i, &ai) in idx.iter().zip(a) {
                if let Some(o) = out.get_mut(i) {
                    *o += ai;
                }
            }
        }
    }

    /// The affine term a as one agent's 12-vector, for tests.
    pub fn affine(&self) -> [S; 12] {
        let mut out = [S::ZERO; 12];
        self.add_affine(&mut out);
        out
    }

    /// `out += P e` for one agent's 12-blocks (`e` and `out` of length 12; shorter
    /// slices are left as they are past their end).
    pub fn add_product(&self, e: &[S], out: &mut [S]) {
        for (chain, block) in CHAINS.iter().zip(&self.blocks) {
            let idx = chain.index.get(..chain.len).unwrap_or(&[]);
            for (&i, row) in idx.iter().zip(block) {
                let mut acc = S::ZERO;
                for (&j, &pij) in idx.iter().zip(row) {
                    acc += pij * e.get(j).copied().unwrap_or(S::ZERO);
                }
                if let Some(o) = out.get_mut(i) {
                    *o += acc;
                }
            }
        }
    }

    /// The 12 × 12 matrix (row-major), for tests and documentation.
    pub fn dense(&self) -> [[S; 12]; 12] {
        let mut m = [[S::ZERO; 12]; 12];
        for k in 0..12 {
            let mut e = [S::ZERO; 12];
            if let Some(x) = e.get_mut(k) {
                *x = S::ONE;
            }
            let mut col = [S::ZERO; 12];
            self.add_product(&e, &mut col);
            for (row, &c) in m.iter_mut().zip(&col) {
                if let Some(x) = row.get_mut(k) {
                    *x = c;
                }
            }
        }
        m
    }
}

impl RiccatiModel {
    /// w P and w a at time-to-go τ = T − t (τ < 0 counts as 0), each chain of `len`
    /// coordinates at τ + len² h ([`step`](Self::step)). Zero when w = 0, when there is
    /// no terminal cost (q = 0: then P ≡ 0) or when a factorisation fails (it cannot for
    /// q > 0 and r > 0, which the record's domains ensure; the prior is then left out
    /// rather than made up).
    pub fn gain<S: Real>(&self, weight: f64, tau: f64) -> RiccatiGain<S> {
        let mut out = RiccatiGain::zero();
        let n = self.count;
        let q = self.terminal_weight / (2.0 * n);
        if weight == 0.0 || q.partial_cmp(&0.0) != Some(core::cmp::Ordering::Greater) {
            return out;
        }
        let tau = if tau > 0.0 { tau } else { 0.0 };
        let c = 2.0 * self.beta / n;
        let thrust = self.mass * self.gravity;
        let k_h = c * Real::exp(self.beta * thrust * thrust);
        let r_thrust = k_h * (1.0 + c * thrust * thrust);
        let g = self.gravity;
        // The chains' couplings a, in the order of CHAINS.
        let couplings = [
            [1.0, 0.0, 0.0],
            [1.0, 0.0, 0.0],
            [1.0, g, 1.0],
            [1.0, -g, 1.0],
        ];
        for (((chain, a), block), affine) in CHAINS
            .iter()
            .zip(couplings)
            .zip(out.blocks.iter_mut())
            .zip(out.affine.iter_mut())
        {
            // The thrust drives v_z through 1/M, and its hover value makes the drift
            // d = −b r⁻¹ ℓ (ℓ = ∂L/∂u₀ = k_h M g: with v = 0 the controller would not
            // hold the hover thrust); the torques drive the angular rates, without drift.
            let (b, r, drift) = if chain.control == 0 {
                let b = 1.0 / self.mass;
                (b, r_thrust, -b * k_h * thrust / r_thrust)
            } else {
                (1.0, k_h, 0.0)
            };
            let lead = (chain.len * chain.len) as f64 * self.step;
            match chain_gain(chain.len, a, b, r, q, drift, tau + lead) {
                Some((p, c)) => {
                    for (brow, prow) in block.iter_mut().zip(&p) {
                        for (x, &v) in brow.iter_mut().zip(prow) {
                            *x = S::from_f64(weight * v);
                        }
                    }
                    for (x, &v) in affine.iter_mut().zip(&c) {
                        *x = S::from_f64(weight * v);
                    }
                }
                None => return RiccatiGain::zero(),
            }
        }
        out
    }
}

/// 0!, 1!, …, 7!.
const FACTORIAL: [f64; 8] = [1.0, 1.0, 2.0, 6.0, 24.0, 120.0, 720.0, 5040.0];

/// x^k for small k.
fn power(x: f64, k: usize) -> f64 {
    (0..k).fold(1.0, |acc, _| acc * x)
}

/// P(τ) and the affine term a(τ) of one chain of `len` (≤ 4) coordinates (module docs),
/// with `drift` the free-fall drift d of its last coordinate. `None` when the matrix to
/// invert is not numerically positive definite or a value is not finite.
// Every index is below `len` ≤ 4, the arrays' length.
#[allow(clippy::indexing_slicing, clippy::needless_range_loop)]
fn chain_gain(
    len: usize,
    a: [f64; 3],
    b: f64,
    r: f64,
    q: f64,
    drift: f64,
    tau: f64,
) -> Option<([[f64; 4]; 4], [f64; 4])> {
    let len = len.min(4);
    let last = len.checked_sub(1)?;
    // κ_ik = a_i ⋯ a_{k−1}.
    let kappa =
        |i: usize, k: usize| -> f64 { (i..k).map(|l| a.get(l).copied().unwrap_or(0.0)).product() };
    // E = e^{Aτ}, E_ik = κ_ik τ^{k−i}/(k − i)! (k ≥ i).
    let mut e = [[0.0; 4]; 4];
    for i in 0..len {
        for k in i..len {
            e[i][k] = kappa(i, k) * power(tau, k - i) / FACTORIAL[k - i];
        }
    }
    // Q_f⁻¹ + W_T(τ), W_T = (b²/r) ∫₀^τ e^{Aσ} e eᵀ e^{Aᵀσ} dσ.
    let mut s = [[0.0; 4]; 4];
    for i in 0..len {
        for j in 0..len {
            let (di, dj) = (last - i, last - j);
            let d = di + dj;
            s[i][j] = b * b / r * kappa(i, last) * kappa(j, last) * power(tau, d + 1)
                / (FACTORIAL[di] * FACTORIAL[dj] * (d + 1) as f64);
        }
        s[i][i] += 1.0 / q;
    }
    let m = symmetric_inverse(&s, len)?;
    // P = Eᵀ M E and a = Eᵀ M δ, δ_i = κ_{i,last} d τ^{d_i + 1}/(d_i + 1)!.
    let mut me = [[0.0; 4]; 4];
    let mut md = [0.0; 4];
    for i in 0..len {
        for j in 0..len {
            me[i][j] = (0..len).map(|k| m[i][k] * e[k][j]).sum();
        }
        md[i] = (0..len)
            .map(|k| {
                let dk = last - k;
                m[i][k] * kappa(k, last) * drift * power(tau, dk + 1) / FACTORIAL[dk + 1]
            })
            .sum();
    }
    let mut p = [[0.0; 4]; 4];
    let mut affine = [0.0; 4];
    for i in 0..len {
        for j in 0..len {
            p[i][j] = (0..len).map(|k| e[k][i] * me[k][j]).sum();
        }
        affine[i] = (0..len).map(|k| e[k][i] * md[k]).sum();
    }
    // Symmetric by construction; make it so in the last bit too.
    for i in 0..len {
        for j in 0..i {
            let v = 0.5 * (p[i][j] + p[j][i]);
            p[i][j] = v;
            p[j][i] = v;
        }
    }
    let finite = p.iter().flatten().chain(&affine).all(|x| x.is_finite());
    finite.then_some((p, affine))
}

/// The inverse of the symmetric positive definite leading `len × len` block of `s`, by
/// Cholesky on its Jacobi scaling D S D (D = diag(S_ii^{−1/2})): S⁻¹ = D (DSD)⁻¹ D.
#[allow(clippy::indexing_slicing, clippy::needless_range_loop)]
fn symmetric_inverse(s: &[[f64; 4]; 4], len: usize) -> Option<[[f64; 4]; 4]> {
    let len = len.min(4);
    let mut d = [0.0; 4];
    for i in 0..len {
        // Positive and finite (NaN fails both).
        let positive = s[i][i].is_finite() && s[i][i] > 0.0;
        if !positive {
            return None;
        }
        d[i] = 1.0 / Real::sqrt(s[i][i]);
    }
    // L Lᵀ = D S D.
    let mut l = [[0.0; 4]; 4];
    for i in 0..len {
        for j in 0..=i {
            let mut x = d[i] * s[i][j] * d[j];
            for k in 0..j {
                x -= l[i][k] * l[j][k];
            }
            if i == j {
                let positive = x > 1e-300;
                if !positive {
                    return None;
                }
                l[i][i] = Real::sqrt(x);
            } else {
                l[i][j] = x / l[j][j];
            }
        }
    }
    // (L Lᵀ)⁻¹ column by column: solve L y = e_c, then Lᵀ x = y.
    let mut inv = [[0.0; 4]; 4];
    for c in 0..len {
        let mut y = [0.0; 4];
        for i in 0..len {
            let mut x = if i == c { 1.0 } else { 0.0 };
            for k in 0..i {
                x -= l[i][k] * y[k];
            }
            y[i] = x / l[i][i];
        }
        for i in (0..len).rev() {
            let mut x = y[i];
            for k in i + 1..len {
                x -= l[k][i] * inv[k][c];
            }
            inv[i][c] = x / l[i][i];
        }
    }
    let mut out = [[0.0; 4]; 4];
    for i in 0..len {
        for j in 0..len {
            out[i][j] = d[i] * inv[i][j] * d[j];
            if !out[i][j].is_finite() {
                return None;
            }
        }
    }
    Some(out)
}

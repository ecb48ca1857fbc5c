//! N kinematic bicycles swapping places on a circle (docs/problems.md), n = 4N, m = 2N.
//!
//! Per bicycle `i`, state `(x, y, ψ, v)` and control `(δ, a)`:
//!
//! ```text
//! dx/dt = v cosψ,   dy/dt = v sinψ,   dψ/dt = (v/K) tan δ,   dv/dt = a
//! L = ½‖u‖² + q Σ_i ‖z_i − z_i^ref(t)‖² + α_W Σ_{i<j} exp(−‖pos_i − pos_j‖²/(2r²))
//! G = α_G Σ_i ‖pos_i − g_i‖²,   |δ| ≤ δ_max,   |a| ≤ a_max
//! ```
//!
//! The full state is the bicycles' blocks in order, `z = (x₀, y₀, ψ₀, v₀, x₁, …)`, the
//! control likewise `u = (δ₀, a₀, δ₁, …)`. With `c_i = p_{ψ,i} v_i / K`:
//! `∂𝓗/∂δ_i = −δ_i − c_i sec²δ_i` and `∂𝓗/∂a_i = −a_i − p_{v,i}`; the Hessian in u is
//! diagonal, `diag(−1 − 2 c_i sec²δ_i tan δ_i, −1)`. The δ-equation is transcendental:
//! this is the paper's implicit Hamiltonian.
//!
//! Layout "circle swap": start `s_i = R(cos θ_i, sin θ_i)`, `θ_i = 2πi/N`, goal
//! `g_i = R(cos(θ_i + π + π/(4N)), sin(θ_i + π + π/(4N)))`; the reference moves on the
//! straight line from `s_i` to `g_i` at constant speed `‖g_i − s_i‖/T` with heading
//! `atan2(g_i − s_i)`. Beyond [`BICYCLES_PER_CIRCLE`] bicycles the swap is tiled: the
//! bicycles are shared out over `circles` circles of radius R on a square grid (pitch
//! 2R + 2r), each a circle swap of its own ([`Bicycles::lane`]).
//!
//! The interaction sum runs over all pairs up to [`ALL_PAIRS_MAX_COUNT`] bicycles and
//! over a cell list beyond ([`PairSum`]), so its cost is linear in N at a fixed density.
//!
//! The number of bicycles is a run-time field, so the trainer and the simulator take
//! any N; the layout is recomputed from `i` and `N` where it is needed (a few
//! trigonometric calls per bicycle), which keeps the model free of allocation.

use serde::{Deserialize, Serialize};

use crate::limits;
use crate::problem::{check_len, DimensionError, Problem, TrainingProblem};
use crate::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use crate::scalar::Real;

/// State entries per bicycle: (x, y, ψ, v).
pub const BICYCLE_STATE_DIM: usize = 4;
/// Control entries per bicycle: (δ, a).
pub const BICYCLE_CONTROL_DIM: usize = 2;

/// The most bicycles [`Bicycles::new`] puts on one circle: N ≤ 20 keep the single circle
/// of the paper's presets; beyond, `circles = ⌈N/20⌉`. At R = 2 a circle of 20 starts its
/// neighbours 2R sin(π/20) = 0.63 apart, above 2r = 0.5.
pub const BICYCLES_PER_CIRCLE: usize = 20;

/// Up to this many bicycles the interaction sum runs over all pairs in index order (the
/// bits of the 5- and 20-bicycle presets); beyond, over a cell list ([`PairSum`]).
pub const ALL_PAIRS_MAX_COUNT: usize = 32;

/// Pairs at a squared distance of at least `CUTOFF_EXPONENT · 2r²` are left out of the
/// cell-list sum: their kernel exp(−d²/(2r²)) is below e⁻⁴⁰ = 4.2e-18, and their
/// gradient factor e·d/r² below 3.8e-17/r, against 1 and e^(−1/2)/r = 0.61/r at the
/// closest pairs: below 1e-16 relative to the largest term in both.
pub const CUTOFF_EXPONENT: f64 = 40.0;

/// How [`Bicycles::interaction`] visits the pairs.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum PairSum {
    /// Every pair i < j in index order: O(N²).
    AllPairs,
    /// The pairs in neighbouring cells of side d_c = r √(2 · [`CUTOFF_EXPONENT`]),
    /// found by sorting the bicycles by cell (fixed storage of [`CELL_LIST_CAPACITY`]
    /// entries on the stack, no allocation): O(N log N) for the sort and O(N) pairs at a
    /// bounded density. Pairs at d ≥ d_c are left out; for a state with a position
    /// that is not finite or beyond 2¹⁹ d_c from the origin, or more bicycles than the
    /// capacity, the sum falls back to all pairs.
    Cells,
}

/// The most bicycles the cell list holds (its stack storage: 8 bytes each, 8 KiB).
pub const CELL_LIST_CAPACITY: usize = 1 << CELL_INDEX_BITS;
const CELL_INDEX_BITS: u32 = 10;
/// Bits per cell coordinate in a sort key (offset by 2^(bits − 1), so |cell| < 2¹⁹
/// never wraps when a neighbour's coordinate is formed).
const CELL_COORD_BITS: u32 = 21;
const CELL_COORD_MAX: f64 = (1u64 << (CELL_COORD_BITS - 2)) as f64;
// The trainer's limit on N must fit the cell list (else it would fall back to all pairs).
const _: () = assert!(limits::BICYCLES.max as usize <= CELL_LIST_CAPACITY);

/// The multi-bicycle problem; every constant of docs/problems.md is a field with that
/// default (N = 5).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bicycles<S> {
    /// Number of bicycles N (default 5).
    pub count: usize,
    /// Wheelbase K (default 0.5).
    pub wheelbase: S,
    /// Steering bound δ_max in rad (default 0.5).
    pub steer_max: S,
    /// Acceleration bound a_max (default 2.0).
    pub accel_max: S,
    /// Radius R of the circle of starts and goals (default 2).
    pub radius: S,
    /// Tracking weight q (default 1).
    pub tracking_weight: S,
    /// Interaction weight α_W (default 1).
    pub interaction_weight: S,
    /// Interaction length scale r (default 0.25).
    pub interaction_radius: S,
    /// Terminal weight α_G (default 10).
    pub terminal_weight: S,
    /// Standard deviation of every initial-state coordinate about the reference
    /// (default 0.05).
    pub initial_std: S,
    /// Horizon T (default 4).
    pub horizon: S,
    /// Time steps nt (default 60).
    pub steps: usize,
    /// Number of circles the bicycles are shared out over (1: the single circle swap of
    /// the paper's presets; [`Bicycles::new`] takes ⌈N/20⌉). Records omit it when it is
    /// 1, so blobs written before it existed decode to the single circle. The serde
    /// form (the problem of blob format version 1, which predates it) leaves it out and
    /// reads 1.
    #[serde(skip, default = "one_circle")]
    pub circles: usize,
}

fn one_circle() -> usize {
    1
}

impl<S: Real> Default for Bicycles<S> {
    fn default() -> Self {
        Self::new(5)
    }
}

/// Start, goal and reference of one bicycle.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Lane<S> {
    /// Start position s_i.
    pub start: [S; 2],
    /// Goal position g_i.
    pub goal: [S; 2],
    /// Reference heading atan2(g_i − s_i).
    pub heading: S,
    /// Reference speed ‖g_i − s_i‖ / T.
    pub speed: S,
}

impl<S: Real> Lane<S> {
    /// The reference state (x, y, ψ, v) at time t.
    pub fn reference(&self, t: S, horizon: S) -> [S; BICYCLE_STATE_DIM] {
        let s = t / horizon;
        [
            self.start[0] + s * (self.goal[0] - self.start[0]),
            self.start[1] + s * (self.goal[1] - self.start[1]),
            self.heading,
            self.speed,
        ]
    }
}

impl<S: Real> Bicycles<S> {
    /// The problem of docs/problems.md with `count` bicycles and every other constant at
    /// its default.
    pub fn new(count: usize) -> Self {
        Self {
            count,
            wheelbase: S::HALF,
            steer_max: S::HALF,
            accel_max: S::TWO,
            radius: S::TWO,
            tracking_weight: S::ONE,
            interaction_weight: S::ONE,
            interaction_radius: S::from_f64(0.25),
            terminal_weight: S::from_f64(10.0),
            initial_std: S::from_f64(0.05),
            horizon: S::from_f64(4.0),
            steps: 60,
            circles: count.div_ceil(BICYCLES_PER_CIRCLE).max(1),
        }
    }

    /// The same problem in another scalar type.
    pub fn cast<T: Real>(&self) -> Bicycles<T> {
        let c = |x: S| T::from_f64(x.to_f64());
        Bicycles {
            count: self.count,
            wheelbase: c(self.wheelbase),
            steer_max: c(self.steer_max),
            accel_max: c(self.accel_max),
            radius: c(self.radius),
            tracking_weight: c(self.tracking_weight),
            interaction_weight: c(self.interaction_weight),
            interaction_radius: c(self.interaction_radius),
            terminal_weight: c(self.terminal_weight),
            initial_std: c(self.initial_std),
            horizon: c(self.horizon),
            steps: self.steps,
            circles: self.circles,
        }
    }

    /// Start, goal and reference of bicycle `i` (any `i`; meaningful for `i < N`).
    ///
    /// With one circle, the circle swap about the origin. With K = `circles` > 1, the
    /// N bicycles are shared out in index order, the first N mod K circles taking
    /// ⌊N/K⌋ + 1 and the others ⌊N/K⌋; circle k, at column k mod c and row ⌊k/c⌋ of a
    /// grid of c = ⌈√K⌉ columns and pitch P = 2|R| + 2r centred on the origin, holds a
    /// circle swap of its n_k bicycles about its centre.
    pub fn lane(&self, i: usize) -> Lane<S> {
        if self.circles <= 1 {
            return self.swap_lane(i, self.count);
        }
        let (k, j, size) = self.seat(i);
        let [cx, cy] = self.circle_centre(k);
        let lane = self.swap_lane(j, size);
        Lane {
            start: [cx + lane.start[0], cy + lane.start[1]],
            goal: [cx + lane.goal[0], cy + lane.goal[1]],
            ..lane
        }
    }

    /// Which circle bicycle `i` is on, its index there and that circle's size.
    fn seat(&self, i: usize) -> (usize, usize, usize) {
        let circles = self.circles.max(1);
        let base = self.count / circles;
        let rem = self.count % circles;
        let big = rem * (base + 1);
        if i < big {
            (i / (base + 1), i % (base + 1), base + 1)
        } else {
            let rest = i - big;
            match (rest.checked_div(base), rest.checked_rem(base)) {
                (Some(k), Some(j)) => (rem + k, j, base),
                // No circle holds ⌊N/K⌋ = 0 bicycles beyond the first N mod K = N.
                _ => (rem, rest, 1),
            }
        }
    }

    /// The centre of circle `k` on the grid.
    fn circle_centre(&self, k: usize) -> [S; 2] {
        let circles = self.circles.max(1);
        let mut cols = 1;
        while cols * cols < circles {
            cols += 1;
        }
        let rows = circles.div_ceil(cols);
        let pitch = S::TWO * (self.radius.abs() + self.interaction_radius);
        let at = |index: usize, of: usize| {
            (S::from_usize(index) - S::from_usize(of - 1) * S::HALF) * pitch
        };
        [at(k % cols, cols), at(k / cols, rows)]
    }

    /// Bicycle `i` of a circle swap of `count` bicycles about the origin.
    fn swap_lane(&self, i: usize, count: usize) -> Lane<S> {
        let n = S::from_usize(count.max(1));
        let theta = S::TWO * S::PI * S::from_usize(i) / n;
        let turn = theta + S::PI + S::PI / (S::from_f64(4.0) * n);
        let start = [self.radius * theta.cos(), self.radius * theta.sin()];
        let goal = [self.radius * turn.cos(), self.radius * turn.sin()];
        let (dx, dy) = (goal[0] - start[0], goal[1] - start[1]);
        Lane {
            start,
            goal,
            heading: dy.atan2(dx),
            speed: (dx * dx + dy * dy).sqrt() / self.horizon,
        }
    }

    fn n(&self) -> usize {
        self.count.saturating_mul(BICYCLE_STATE_DIM)
    }
    fn m(&self) -> usize {
        self.count.saturating_mul(BICYCLE_CONTROL_DIM)
    }

    fn check_z(&self, what: &'static str, z: &[S]) -> Result<(), DimensionError> {
        check_len(what, z, self.n())
    }
    fn check_u(&self, what: &'static str, u: &[S]) -> Result<(), DimensionError> {
        check_len(what, u, self.m())
    }

    /// The running cost's only term in u, `½‖u‖²` (the tracking and interaction terms
    /// depend on (t, z) alone): the split that
    /// [`PrimalProblem::control_cost`](crate::autodiff::PrimalProblem::control_cost)
    /// describes.
    pub(crate) fn control_terms(&self, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        Ok(S::HALF * crate::scalar::norm_sq(u))
    }

    /// `1/(2r²)`, the interaction kernel's scale.
    fn kernel_scale(&self) -> S {
        S::ONE / (S::TWO * self.interaction_radius.sq())
    }

    /// `sec²δ`.
    fn sec2(delta: S) -> S {
        S::ONE / delta.cos().sq()
    }

    /// How the cost functions sum the interaction: all pairs up to
    /// [`ALL_PAIRS_MAX_COUNT`] bicycles, the cell list beyond.
    pub fn pair_sum(&self) -> PairSum {
        if self.count <= ALL_PAIRS_MAX_COUNT {
            PairSum::AllPairs
        } else {
            PairSum::Cells
        }
    }

    /// The interaction sum Σ_{i<j} exp(−‖pos_i − pos_j‖²/(2r²)) of state `z` (without
    /// the weight α_W), visiting the pairs as `sum` says; with `grad`, adds its
    /// gradient times α_W, −α_W e_ij (pos_i − pos_j)/r² at pos_i and the opposite at
    /// pos_j, to `grad` (n entries). The cost functions call it with
    /// [`pair_sum`](Self::pair_sum); both sums agree to rounding (docs/problems.md).
    pub fn interaction(
        &self,
        z: &[S],
        sum: PairSum,
        mut grad: Option<&mut [S]>,
    ) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        if let Some(g) = grad.as_deref() {
            self.check_z("grad", g)?;
        }
        let scale = self.kernel_scale();
        let k = S::TWO * scale * self.interaction_weight;
        let cutoff_sq = CUTOFF_EXPONENT / scale.to_f64();
        let mut total = S::ZERO;
        let mut visit = |i: usize, j: usize, cutoff: bool| {
            let (Some(zi), Some(zj)) = (block_at(z, i), block_at(z, j)) else {
                return;
            };
            let (dx, dy) = delta_pos(zi, zj);
            let d_sq = dx * dx + dy * dy;
            if cutoff && d_sq.to_f64() >= cutoff_sq {
                return;
            }
            let kernel = (-d_sq * scale).exp();
            total += kernel;
            if let Some(g) = grad.as_deref_mut() {
                let e = k * kernel;
                if let Some([gx, gy, ..]) = g.get_mut(i * BICYCLE_STATE_DIM..) {
                    *gx -= e * dx;
                    *gy -= e * dy;
                }
                if let Some([gx, gy, ..]) = g.get_mut(j * BICYCLE_STATE_DIM..) {
                    *gx += e * dx;
                    *gy += e * dy;
                }
            }
        };
        let cells =
            sum == PairSum::Cells && self.cell_pairs(z, cutoff_sq.sqrt(), |i, j| visit(i, j, true));
        if !cells {
            for i in 0..self.count {
                for j in i + 1..self.count {
                    visit(i, j, false);
                }
            }
        }
        Ok(total)
    }

    /// Calls `visit(i, j)` once for every pair of bicycles in the same or neighbouring
    /// cells of side `side`; `false` (nothing visited) when the cell list cannot hold
    /// the state (see [`PairSum::Cells`]).
    ///
    /// Each bicycle gets the key (cell x, cell y, index), packed into a u64 so that one
    /// `sort_unstable` of fixed stack storage orders the bicycles by cell, row-major.
    /// Then each bicycle meets the later ones in its own cell and the cell above it
    /// (one contiguous key range) and those in the three cells of the next column (a
    /// second one): every pair of neighbouring cells is covered once, from its lower
    /// cell.
    #[inline(never)]
    fn cell_pairs(&self, z: &[S], side: f64, mut visit: impl FnMut(usize, usize)) -> bool {
        let n = self.count;
        if n > CELL_LIST_CAPACITY || !(side.is_finite() && side > 0.0) {
            return false;
        }
        let mut storage = [0u64; CELL_LIST_CAPACITY];
        let Some(keys) = storage.get_mut(..n) else {
            return false;
        };
        let offset = 1i64 << (CELL_COORD_BITS - 1);
        for (i, (key, zb)) in keys
            .iter_mut()
            .zip(z.chunks_exact(BICYCLE_STATE_DIM))
            .enumerate()
        {
            let [x, y, _, _] = block(zb);
            let cx = libm::floor(x.to_f64() / side);
            let cy = libm::floor(y.to_f64() / side);
            // NaN fails both comparisons.
            if !(cx.abs() < CELL_COORD_MAX && cy.abs() < CELL_COORD_MAX) {
                return false;
            }
            // |c| < 2^19, so c + 2^20 is in [0, 2^21): whole and in range.
            let cell =
                (((cx as i64 + offset) as u64) << CELL_COORD_BITS) | (cy as i64 + offset) as u64;
            *key = (cell << CELL_INDEX_BITS) | i as u64;
        }
        keys.sort_unstable();
        let keys: &[u64] = keys;
        let cell_of = |e: u64| e >> CELL_INDEX_BITS;
        let index_of = |e: u64| (e & ((1 << CELL_INDEX_BITS) - 1)) as usize;
        let first_at = |cell: u64| keys.partition_point(|&e| cell_of(e) < cell);
        let column = 1u64 << CELL_COORD_BITS;
        for (p, &e) in keys.iter().enumerate() {
            let (c, i) = (cell_of(e), index_of(e));
            let own = keys.get(p + 1..first_at(c + 2)).unwrap_or(&[]);
            let next = keys
                .get(first_at(c + column - 1)..first_at(c + column + 2))
                .unwrap_or(&[]);
            for &f in own.iter().chain(next) {
                visit(i, index_of(f));
            }
        }
        true
    }

    /// The smallest distance between two bicycles' positions in state `z` (∞ for one
    /// bicycle), for reports.
    pub fn min_pairwise_distance(&self, z: &[S]) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        let mut best = S::from_f64(f64::INFINITY);
        for (i, zi) in z.chunks_exact(BICYCLE_STATE_DIM).enumerate() {
            for zj in z.chunks_exact(BICYCLE_STATE_DIM).skip(i + 1) {
                best = best.min(dist_sq(zi, zj).sqrt());
            }
        }
        Ok(best)
    }
}

/// `(xᵢ − xⱼ, yᵢ − yⱼ)` of two bicycle blocks.
#[inline]
fn delta_pos<S: Real>(zi: &[S], zj: &[S]) -> (S, S) {
    match (zi, zj) {
        ([xi, yi, ..], [xj, yj, ..]) => (*xi - *xj, *yi - *yj),
        _ => (S::ZERO, S::ZERO),
    }
}

/// The block of bicycle `i`, if `z` has it.
#[inline]
fn block_at<S: Real>(z: &[S], i: usize) -> Option<&[S]> {
    z.get(i * BICYCLE_STATE_DIM..(i + 1) * BICYCLE_STATE_DIM)
}

#[inline]
fn dist_sq<S: Real>(zi: &[S], zj: &[S]) -> S {
    let (dx, dy) = delta_pos(zi, zj);
    dx * dx + dy * dy
}

/// Splits one bicycle block into its four entries (the caller has checked lengths via
/// `chunks_exact`).
#[inline]
fn block<S: Real>(b: &[S]) -> [S; 4] {
    match b {
        [x, y, psi, v] => [*x, *y, *psi, *v],
        _ => [S::ZERO; 4],
    }
}

#[inline]
fn pair<S: Real>(b: &[S]) -> [S; 2] {
    match b {
        [a, c] => [*a, *c],
        _ => [S::ZERO; 2],
    }
}

impl<S: Real> Problem<S> for Bicycles<S> {
    fn state_dim(&self) -> usize {
        self.n()
    }
    fn control_dim(&self) -> usize {
        self.m()
    }
    fn horizon(&self) -> S {
        self.horizon
    }
    fn steps(&self) -> usize {
        self.steps
    }

    fn dynamics(&self, _t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_z("out", out)?;
        let k = self.wheelbase;
        for ((zb, ub), ob) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM))
        {
            let [_, _, psi, v] = block(zb);
            let [delta, a] = pair(ub);
            ob.copy_from_slice(&[v * psi.cos(), v * psi.sin(), v / k * delta.tan(), a]);
        }
        Ok(())
    }

    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        let control = S::HALF * crate::scalar::norm_sq(u);
        let mut tracking = S::ZERO;
        for (i, zb) in z.chunks_exact(BICYCLE_STATE_DIM).enumerate() {
            let r = self.lane(i).reference(t, self.horizon);
            tracking += zb
                .iter()
                .zip(&r)
                .fold(S::ZERO, |acc, (&a, &b)| acc + (a - b).sq());
        }
        let interaction = self.interaction(z, self.pair_sum(), None)?;
        Ok(control + self.tracking_weight * tracking + self.interaction_weight * interaction)
    }

    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        let mut d = S::ZERO;
        for (i, zb) in z.chunks_exact(BICYCLE_STATE_DIM).enumerate() {
            let g = self.lane(i).goal;
            let [x, y, _, _] = block(zb);
            d += (x - g[0]).sq() + (y - g[1]).sq();
        }
        Ok(self.terminal_weight * d)
    }

    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        if j >= self.m() {
            return None;
        }
        let b = if j.is_multiple_of(BICYCLE_CONTROL_DIM) {
            self.steer_max
        } else {
            self.accel_max
        };
        Some((-b, b))
    }

    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        self.check_u("u", u)?;
        for ub in u.chunks_exact_mut(BICYCLE_CONTROL_DIM) {
            if let [delta, a] = ub {
                *delta = delta.clamp_to(-self.steer_max, self.steer_max);
                *a = a.clamp_to(-self.accel_max, self.accel_max);
            }
        }
        Ok(())
    }

    fn hamiltonian_grad_u(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        // The cache has m entries, the size of `out`: compute it there, then evaluate
        // in place (each bicycle's pair is read before it is overwritten).
        self.check_u("out", out)?;
        self.prepare_hamiltonian(t, z, p, out)?;
        self.check_u("u", u)?;
        for (ub, ob) in u
            .chunks_exact(BICYCLE_CONTROL_DIM)
            .zip(out.chunks_exact_mut(BICYCLE_CONTROL_DIM))
        {
            let [delta, a] = pair(ub);
            let [c, p_v] = pair(ob);
            ob.copy_from_slice(&[-delta - c * Self::sec2(delta), -a - p_v]);
        }
        Ok(())
    }

    fn hamiltonian_cache_len(&self) -> usize {
        self.m()
    }

    fn prepare_hamiltonian(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        cache: &mut [S],
    ) -> Result<(), DimensionError> {
        // Per bicycle (c_i, p_v,i) with c_i = p_ψ,i v_i / K:
        // ∂𝓗/∂δ_i = −δ_i − c_i sec²δ_i, ∂𝓗/∂a_i = −a_i − p_v,i.
        self.check_z("z", z)?;
        self.check_z("p", p)?;
        self.check_u("cache", cache)?;
        for ((zb, pb), cb) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(p.chunks_exact(BICYCLE_STATE_DIM))
            .zip(cache.chunks_exact_mut(BICYCLE_CONTROL_DIM))
        {
            let [_, _, _, v] = block(zb);
            let [_, _, p_psi, p_v] = block(pb);
            cb.copy_from_slice(&[p_psi * v / self.wheelbase, p_v]);
        }
        Ok(())
    }

    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        self.check_u("cache", cache)?;
        self.check_u("u", u)?;
        self.check_u("out", out)?;
        for ((cb, ub), ob) in cache
            .chunks_exact(BICYCLE_CONTROL_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_CONTROL_DIM))
        {
            let [c, p_v] = pair(cb);
            let [delta, a] = pair(ub);
            ob.copy_from_slice(&[-delta - c * Self::sec2(delta), -a - p_v]);
        }
        Ok(())
    }

    fn hessian_is_diagonal(&self) -> bool {
        true
    }

    fn hamiltonian_hess_uu_diag(
        &self,
        _t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        self.check_z("z", z)?;
        self.check_z("p", p)?;
        self.check_u("u", u)?;
        self.check_u("out", out)?;
        for (((zb, pb), ub), ob) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(p.chunks_exact(BICYCLE_STATE_DIM))
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_CONTROL_DIM))
        {
            let [_, _, _, v] = block(zb);
            let [_, _, p_psi, _] = block(pb);
            let [delta, _] = pair(ub);
            let c = p_psi * v / self.wheelbase;
            ob.copy_from_slice(&[
                -S::ONE - S::TWO * c * Self::sec2(delta) * delta.tan(),
                -S::ONE,
            ]);
        }
        Ok(())
    }

    /// The circles, when they hold N/K bicycles each (N = 100 and 1000: 20 each): in
    /// its centre's frame every circle is then the same circle swap, so one value
    /// network can serve all of them. Uneven circles (and one circle) give 1.
    fn value_blocks(&self) -> usize {
        let k = self.circles;
        if k > 1 && k <= self.count && self.count.is_multiple_of(k) {
            k
        } else {
            1
        }
    }

    /// (c_x, c_y, 0, 0) for each bicycle of circle k, c its centre.
    fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
        let blocks = Problem::<S>::value_blocks(self);
        crate::problem::check_block(self.n(), blocks, k, out)?;
        let centre = if blocks > 1 {
            self.circle_centre(k)
        } else {
            [S::ZERO; 2]
        };
        for ob in out.chunks_exact_mut(BICYCLE_STATE_DIM) {
            ob.copy_from_slice(&[centre[0], centre[1], S::ZERO, S::ZERO]);
        }
        Ok(())
    }

    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        self.check_z("out", out)?;
        for (i, ob) in out.chunks_exact_mut(BICYCLE_STATE_DIM).enumerate() {
            let lane = self.lane(i);
            ob.copy_from_slice(&[lane.start[0], lane.start[1], lane.heading, lane.speed]);
        }
        Ok(())
    }

    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        self.check_z("out", out)?;
        out.fill(self.initial_std);
        Ok(())
    }

    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        let mut d = S::ZERO;
        for (i, zb) in z.chunks_exact(BICYCLE_STATE_DIM).enumerate() {
            let g = self.lane(i).goal;
            let [x, y, _, _] = block(zb);
            d += (x - g[0]).sq() + (y - g[1]).sq();
        }
        Ok((d / S::from_usize(self.count.max(1))).sqrt())
    }
}

impl<S: Real> TrainingProblem<S> for Bicycles<S> {
    fn dynamics_vjp_z(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        lambda: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_z("lambda", lambda)?;
        self.check_z("out", out)?;
        for (((zb, ub), lb), ob) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(lambda.chunks_exact(BICYCLE_STATE_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM))
        {
            let [_, _, psi, v] = block(zb);
            let [delta, _] = pair(ub);
            let [lx, ly, lpsi, _] = block(lb);
            let (s, c) = (psi.sin(), psi.cos());
            ob.copy_from_slice(&[
                S::ZERO,
                S::ZERO,
                v * (c * ly - s * lx),
                c * lx + s * ly + lpsi * delta.tan() / self.wheelbase,
            ]);
        }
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
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_z("lambda", lambda)?;
        self.check_u("out", out)?;
        for (((zb, ub), lb), ob) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(lambda.chunks_exact(BICYCLE_STATE_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_CONTROL_DIM))
        {
            let [_, _, _, v] = block(zb);
            let [delta, _] = pair(ub);
            let [_, _, lpsi, lv] = block(lb);
            ob.copy_from_slice(&[lpsi * v * Self::sec2(delta) / self.wheelbase, lv]);
        }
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
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_u("w", w)?;
        self.check_z("out", out)?;
        for (((zb, ub), wb), ob) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(w.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM))
        {
            let [_, _, _, v] = block(zb);
            let [delta, _] = pair(ub);
            let [w_delta, w_a] = pair(wb);
            ob.copy_from_slice(&[
                S::ZERO,
                S::ZERO,
                v * Self::sec2(delta) / self.wheelbase * w_delta,
                w_a,
            ]);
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
        // The pass that forms L too: its few extra additions are cheaper than a second
        // copy of the pair loop.
        self.running_cost_with_grad_z(t, z, u, out).map(|_| ())
    }

    /// One pass for L and ∇_z L: each lane's reference and each pair's kernel
    /// e_ij = exp(−‖pos_i − pos_j‖²/(2r²)) are evaluated once for both (the kernels are
    /// most of a 20-bicycle step's model work). L is formed by the operations of
    /// `running_cost`, in its order, so with the same bits.
    ///
    /// Tracking: ∂/∂z_i of q‖z_i − r_i‖² is 2q(z_i − r_i). Interaction: ∂/∂pos_i of
    /// α_W exp(−‖pos_i − pos_j‖²/(2r²)) is −α_W e_ij (pos_i − pos_j)/r², and the
    /// opposite for pos_j. Each pair is evaluated once ([`Bicycles::interaction`]).
    fn running_cost_with_grad_z(
        &self,
        t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<S, DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_z("out", out)?;
        let control = S::HALF * crate::scalar::norm_sq(u);
        let two_q = S::TWO * self.tracking_weight;
        let mut tracking = S::ZERO;
        for (i, (zb, ob)) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM))
            .enumerate()
        {
            let r = self.lane(i).reference(t, self.horizon);
            tracking += zb
                .iter()
                .zip(&r)
                .fold(S::ZERO, |acc, (&a, &b)| acc + (a - b).sq());
            for ((o, &zi), &ri) in ob.iter_mut().zip(zb).zip(&r) {
                *o = two_q * (zi - ri);
            }
        }
        let interaction = self.interaction(z, self.pair_sum(), Some(out))?;
        Ok(control + self.tracking_weight * tracking + self.interaction_weight * interaction)
    }

    fn running_cost_grad_u(
        &self,
        _t: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        self.check_z("z", z)?;
        self.check_u("u", u)?;
        self.check_u("out", out)?;
        out.copy_from_slice(u);
        Ok(())
    }

    fn terminal_cost_grad(&self, z: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        self.check_z("z", z)?;
        self.check_z("out", out)?;
        let k = S::TWO * self.terminal_weight;
        for (i, (zb, ob)) in z
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM))
            .enumerate()
        {
            let g = self.lane(i).goal;
            let [x, y, _, _] = block(zb);
            ob.copy_from_slice(&[k * (x - g[0]), k * (y - g[1]), S::ZERO, S::ZERO]);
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
        // g_δ = −δ − p_ψ v sec²δ / K depends on z through v only; g_a not at all.
        self.check_z("z", z)?;
        self.check_z("p", p)?;
        self.check_u("u", u)?;
        self.check_u("w", w)?;
        self.check_z("out", out)?;
        for ((pb, ub), (wb, ob)) in p
            .chunks_exact(BICYCLE_STATE_DIM)
            .zip(u.chunks_exact(BICYCLE_CONTROL_DIM))
            .zip(
                w.chunks_exact(BICYCLE_CONTROL_DIM)
                    .zip(out.chunks_exact_mut(BICYCLE_STATE_DIM)),
            )
        {
            let [_, _, p_psi, _] = block(pb);
            let [delta, _] = pair(ub);
            let [w_delta, _] = pair(wb);
            ob.copy_from_slice(&[
                S::ZERO,
                S::ZERO,
                S::ZERO,
                -p_psi * Self::sec2(delta) / self.wheelbase * w_delta,
            ]);
        }
        Ok(())
    }

    fn hamiltonian_hess_uu(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let m = self.m();
        check_len("out", out, m.saturating_mul(m))?;
        out.fill(S::ZERO);
        // The diagonal is written into the first m entries, then moved into place
        // from the back so that no entry is overwritten before it is read.
        self.hamiltonian_hess_uu_diag(t, z, p, u, out.get_mut(..m).unwrap_or(&mut []))?;
        for j in (0..m).rev() {
            let d = out.get(j).copied().unwrap_or(S::ZERO);
            if let Some(x) = out.get_mut(j) {
                *x = S::ZERO;
            }
            if let Some(x) = out.get_mut(j * m + j) {
                *x = d;
            }
        }
        Ok(())
    }
}

/// Record id 1 (the variant index of format version 1), name `bicycles`; the constants
/// in field order.
impl<S: Real> RecordedProblem<S> for Bicycles<S> {
    const ID: u32 = 1;
    const NAME: &'static str = "bicycles";
    const CONSTANTS: &'static [ConstantSpec] = &[
        ConstantSpec::count("count", "number of bicycles N", 5.0, limits::BICYCLES),
        ConstantSpec::real("wheelbase", "wheelbase K", 0.5, limits::POSITIVE_CONSTANT),
        ConstantSpec::real(
            "steer_max",
            "steering bound δ_max in rad (|δ| ≤ δ_max < π/2)",
            0.5,
            limits::STEER_MAX,
        ),
        ConstantSpec::real(
            "accel_max",
            "acceleration bound a_max (|a| ≤ a_max)",
            2.0,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "radius",
            "radius R of the circle of starts and goals",
            2.0,
            limits::REAL_CONSTANT,
        ),
        ConstantSpec::real(
            "tracking_weight",
            "tracking weight q",
            1.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "interaction_weight",
            "interaction weight α_W",
            1.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "interaction_radius",
            "interaction length scale r",
            0.25,
            limits::POSITIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "terminal_weight",
            "terminal weight α_G",
            10.0,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real(
            "initial_std",
            "standard deviation of every initial-state coordinate about the reference",
            0.05,
            limits::NONNEGATIVE_CONSTANT,
        ),
        ConstantSpec::real("horizon", "horizon T", 4.0, limits::HORIZON),
        ConstantSpec::count("steps", "time steps nt (h = T/nt)", 60.0, limits::STEPS),
        // Added after blobs of the single circle existed: those omit it.
        ConstantSpec::count(
            "circles",
            "number of circles K the bicycles are shared out over (1 = one circle swap; a \
             new problem takes ⌈N/20⌉)",
            1.0,
            limits::CIRCLES,
        )
        .absent_means(1.0),
    ];

    fn constant(&self, name: &str) -> Option<f64> {
        let value = match name {
            "count" => return Some(self.count as f64),
            "wheelbase" => self.wheelbase,
            "steer_max" => self.steer_max,
            "accel_max" => self.accel_max,
            "radius" => self.radius,
            "tracking_weight" => self.tracking_weight,
            "interaction_weight" => self.interaction_weight,
            "interaction_radius" => self.interaction_radius,
            "terminal_weight" => self.terminal_weight,
            "initial_std" => self.initial_std,
            "horizon" => self.horizon,
            "steps" => return Some(self.steps as f64),
            "circles" => return Some(self.circles as f64),
            _ => return None,
        };
        Some(value.to_f64())
    }

    fn from_constants(c: &ConstantValues<'_>) -> Result<Self, RecordError> {
        Ok(Self {
            count: c.count("count")?,
            wheelbase: c.real("wheelbase")?,
            steer_max: c.real("steer_max")?,
            accel_max: c.real("accel_max")?,
            radius: c.real("radius")?,
            tracking_weight: c.real("tracking_weight")?,
            interaction_weight: c.real("interaction_weight")?,
            interaction_radius: c.real("interaction_radius")?,
            terminal_weight: c.real("terminal_weight")?,
            initial_std: c.real("initial_std")?,
            horizon: c.real("horizon")?,
            steps: c.count("steps")?,
            circles: c.count("circles")?,
        })
    }
}

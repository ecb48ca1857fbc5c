//! The `optimal` open-loop reference: direct shooting for one initial state.
//!
//! The decision variables are the controls u_0 … u_{nt−1} of the **same** discrete
//! problem the trainer minimises (forward Euler, left rule, sampled-data control):
//!
//! ```text
//! z_{k+1} = z_k + h f(t_k, z_k, u_k),    J(u) = Σ_k h L(t_k, z_k, u_k) + G(z_nt),   u_k ∈ U
//! ```
//!
//! Its gradient comes from the same adjoint recursion as the trainer's reverse sweep:
//!
//! ```text
//! λ_nt = ∇G(z_nt),   λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} + ∇_z L],
//! ∂J/∂u_k = h[(∂_u f)ᵀλ_{k+1} + ∇_u L]
//! ```
//!
//! so at a solution the **discrete maximum condition** holds: with
//! q_k = ∇_u L + (∂_u f)ᵀλ_{k+1} = −∇_u𝓗(t_k, z_k, λ_{k+1}, u_k), q_k,j = 0 on free
//! coordinates, q_k,j ≥ 0 at a lower bound and ≤ 0 at an upper one. Its violation
//!
//! ```text
//! ‖u − Π_U(u − q)‖_∞         (the projected-gradient norm, in units of ∇_u𝓗)
//! ```
//!
//! is the stopping criterion and is reported.
//!
//! The minimiser is a projected L-BFGS of the two-metric kind: the coordinates that sit
//! on a bound with the gradient pushing outward are held there, the quasi-Newton
//! direction (two-loop recursion, memory [`OpenLoopSettings::memory`]) acts on the rest,
//! and the step is projected onto the box and accepted by Armijo backtracking along the
//! projection arc. If the direction is not a descent direction the memory is dropped
//! and the projected steepest-descent step is used, so every iteration decreases J.

use std::collections::VecDeque;

use controller_core::TrainingProblem;

use super::EngineError;

/// Settings of the open-loop solve.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct OpenLoopSettings {
    /// Stop when the projected-gradient norm (see the module documentation) is below
    /// this.
    pub tolerance: f64,
    /// At most this many L-BFGS iterations.
    pub max_iter: usize,
    /// L-BFGS memory (pairs kept).
    pub memory: usize,
    /// Armijo constant c₁ of the sufficient-decrease test.
    pub armijo: f64,
}

impl Default for OpenLoopSettings {
    fn default() -> Self {
        Self {
            tolerance: 1e-8,
            max_iter: 10_000,
            memory: 10,
            armijo: 1e-4,
        }
    }
}

/// Why the open-loop solve stopped.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum OpenLoopTermination {
    /// The projected-gradient norm fell below the tolerance.
    Converged,
    /// `max_iter` iterations.
    IterationLimit,
    /// No step along the projected steepest-descent arc decreased J (the solution is as
    /// accurate as floating point allows).
    Stalled,
}

/// The open-loop optimum for one initial state.
#[derive(Clone, Debug, PartialEq)]
pub struct OpenLoopSolution {
    /// J at the solution.
    pub cost: f64,
    /// u_0 … u_{nt−1}, nt × m.
    pub controls: Vec<f64>,
    /// z_0 … z_nt, (nt + 1) × n.
    pub states: Vec<f64>,
    /// λ_0 … λ_nt, (nt + 1) × n.
    pub costates: Vec<f64>,
    /// ‖u − Π_U(u − q)‖_∞ at the solution (see the module documentation).
    pub projected_gradient_norm: f64,
    /// Iterations taken.
    pub iterations: usize,
    /// Why it stopped.
    pub termination: OpenLoopTermination,
}

/// One forward and reverse sweep: J, ∂J/∂u, and the trajectory and costates.
struct Sweep {
    states: Vec<f64>,
    costates: Vec<f64>,
    f: Vec<f64>,
    tn: Vec<f64>,
    tm: Vec<f64>,
}

impl Sweep {
    fn new(nt: usize, n: usize, m: usize) -> Self {
        Self {
            states: vec![0.0; (nt + 1) * n],
            costates: vec![0.0; (nt + 1) * n],
            f: vec![0.0; n],
            tn: vec![0.0; n],
            tm: vec![0.0; m],
        }
    }

    /// J(u) only (the trajectory is left in `states`).
    fn cost<P: TrainingProblem<f64>>(
        &mut self,
        problem: &P,
        x0: &[f64],
        u: &[f64],
    ) -> Result<f64, EngineError> {
        let (n, m, nt) = (problem.state_dim(), problem.control_dim(), problem.steps());
        host_support::work::charge(host_support::work::sweep(n, m, nt as u64));
        let h = problem.horizon() / nt as f64;
        self.states[..n].copy_from_slice(x0);
        let mut j = 0.0;
        for k in 0..nt {
            let t = k as f64 * h;
            let (done, next) = self.states.split_at_mut((k + 1) * n);
            let z = &done[k * n..];
            let uk = &u[k * m..(k + 1) * m];
            problem.dynamics(t, z, uk, &mut self.f)?;
            j += h * problem.running_cost(t, z, uk)?;
            for ((zn, &zj), &fj) in next[..n].iter_mut().zip(z).zip(&self.f) {
                *zn = zj + h * fj;
            }
        }
        Ok(j + problem.terminal_cost(&self.states[nt * n..])?)
    }

    /// J(u) and ∂J/∂u into `grad`.
    fn cost_and_gradient<P: TrainingProblem<f64>>(
        &mut self,
        problem: &P,
        x0: &[f64],
        u: &[f64],
        grad: &mut [f64],
    ) -> Result<f64, EngineError> {
        let j = self.cost(problem, x0, u)?;
        let (n, m, nt) = (problem.state_dim(), problem.control_dim(), problem.steps());
        let h = problem.horizon() / nt as f64;
        // The adjoint sweep (`cost` charged the forward one).
        host_support::work::charge(host_support::work::sweep(n, m, nt as u64));
        let (zs, lam) = (&self.states, &mut self.costates);
        problem.terminal_cost_grad(&zs[nt * n..], &mut lam[nt * n..])?;
        for k in (0..nt).rev() {
            let t = k as f64 * h;
            let z = &zs[k * n..(k + 1) * n];
            let uk = &u[k * m..(k + 1) * m];
            let (before, after) = lam.split_at_mut((k + 1) * n);
            let lam_next = &after[..n];
            let lam_k = &mut before[k * n..];
            let gk = &mut grad[k * m..(k + 1) * m];
            problem.dynamics_vjp_u(t, z, uk, lam_next, gk)?;
            problem.running_cost_grad_u(t, z, uk, &mut self.tm)?;
            for (g, &l) in gk.iter_mut().zip(&self.tm) {
                *g = h * (*g + l);
            }
            problem.dynamics_vjp_z(t, z, uk, lam_next, &mut self.tn)?;
            problem.running_cost_grad_z(t, z, uk, &mut self.f)?;
            for (((lk, &ln), &a), &c) in lam_k.iter_mut().zip(lam_next).zip(&self.tn).zip(&self.f) {
                *lk = ln + h * (a + c);
            }
        }
        Ok(j)
    }
}

/// Bounds of every decision variable (step-major, nt × m).
fn bounds<P: TrainingProblem<f64>>(problem: &P) -> Vec<(f64, f64)> {
    let (m, nt) = (problem.control_dim(), problem.steps());
    (0..nt * m)
        .map(|i| {
            problem
                .control_bounds(i % m)
                .unwrap_or((f64::NEG_INFINITY, f64::INFINITY))
        })
        .collect()
}

/// ‖u − Π(u − g/h)‖_∞: the discrete maximum condition's violation.
fn projected_gradient_norm(u: &[f64], grad: &[f64], h: f64, bounds: &[(f64, f64)]) -> f64 {
    u.iter()
        .zip(grad)
        .zip(bounds)
        .map(|((&x, &g), &(lo, hi))| (x - (x - g / h).clamp(lo, hi)).abs())
        .fold(0.0, f64::max)
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// Minimises the discrete cost J over u_0 … u_{nt−1} ∈ U from `x0`.
///
/// `warm_start` (nt × m, e.g. the learned controller's closed-loop controls) is projected
/// onto U and used as the first iterate; without it the solve starts from Π_U(0).
pub fn open_loop_optimum<P: TrainingProblem<f64>>(
    problem: &P,
    x0: &[f64],
    warm_start: Option<&[f64]>,
    settings: &OpenLoopSettings,
) -> Result<OpenLoopSolution, EngineError> {
    let (n, m, nt) = (problem.state_dim(), problem.control_dim(), problem.steps());
    if x0.len() != n {
        return Err(EngineError::Batch { len: x0.len(), n });
    }
    if nt == 0 {
        return Err(EngineError::Settings("the problem has no time steps"));
    }
    let h = problem.horizon() / nt as f64;
    if !(h.is_finite() && h > 0.0) {
        return Err(EngineError::Settings(
            "the horizon must be positive and finite",
        ));
    }
    if !(settings.tolerance >= 0.0 && settings.armijo > 0.0 && settings.armijo < 1.0) {
        return Err(EngineError::Settings(
            "open-loop tolerance ≥ 0 and 0 < c₁ < 1 required",
        ));
    }
    let dim = nt * m;
    let bounds = bounds(problem);
    let mut u = match warm_start {
        Some(w) if w.len() == dim => w.to_vec(),
        Some(w) => {
            return Err(EngineError::Batch {
                len: w.len(),
                n: dim,
            })
        }
        None => vec![0.0; dim],
    };
    for (x, &(lo, hi)) in u.iter_mut().zip(&bounds) {
        *x = if x.is_finite() {
            x.clamp(lo, hi)
        } else {
            0.0f64.clamp(lo, hi)
        };
    }

    let mut sweep = Sweep::new(nt, n, m);
    let mut grad = vec![0.0; dim];
    let mut cost = sweep.cost_and_gradient(problem, x0, &u, &mut grad)?;
    let mut memory: VecDeque<(Vec<f64>, Vec<f64>, f64)> = VecDeque::with_capacity(settings.memory);
    let (mut dir, mut trial, mut trial_grad) = (vec![0.0; dim], vec![0.0; dim], vec![0.0; dim]);
    let mut alpha_hist = vec![0.0; settings.memory];
    let mut free = vec![true; dim];
    let mut iterations = 0;
    let mut pg = projected_gradient_norm(&u, &grad, h, &bounds);

    let termination = loop {
        if pg <= settings.tolerance {
            break OpenLoopTermination::Converged;
        }
        if iterations >= settings.max_iter {
            break OpenLoopTermination::IterationLimit;
        }
        iterations += 1;

        // Held coordinates: on (or within ε of) a bound with the gradient pushing out.
        let eps = pg.min(1e-3) * h;
        for (((fr, &x), &g), &(lo, hi)) in free.iter_mut().zip(&u).zip(&grad).zip(&bounds) {
            *fr = !((x <= lo + eps && g > 0.0) || (x >= hi - eps && g < 0.0));
        }

        let mut accepted: Option<f64> = None;
        for attempt in 0..2 {
            let use_memory = attempt == 0 && !memory.is_empty();
            // Direction: −H g on the free coordinates (two-loop recursion), −g elsewhere.
            for ((d, &g), &fr) in dir.iter_mut().zip(&grad).zip(&free) {
                *d = if fr { -g } else { 0.0 };
            }
            if use_memory {
                for (i, (s, y, rho)) in memory.iter().enumerate().rev() {
                    let a = rho * masked_dot(s, &dir, &free);
                    alpha_hist[i] = a;
                    for ((d, &yj), &fr) in dir.iter_mut().zip(y).zip(&free) {
                        if fr {
                            *d += a * yj;
                        }
                    }
                }
                if let Some((s, y, _)) = memory.back() {
                    let yy = masked_dot(y, y, &free);
                    let gamma = if yy > 0.0 {
                        masked_dot(s, y, &free) / yy
                    } else {
                        1.0
                    };
                    if gamma.is_finite() && gamma > 0.0 {
                        for d in &mut dir {
                            *d *= gamma;
                        }
                    }
                }
                for (i, (s, y, rho)) in memory.iter().enumerate() {
                    let b = rho * masked_dot(y, &dir, &free);
                    for ((d, &sj), &fr) in dir.iter_mut().zip(s).zip(&free) {
                        if fr {
                            *d += (alpha_hist[i] - b) * sj;
                        }
                    }
                }
                for ((d, &g), &fr) in dir.iter_mut().zip(&grad).zip(&free) {
                    if !fr {
                        *d = -g;
                    }
                }
            } else {
                for (d, &g) in dir.iter_mut().zip(&grad) {
                    *d = -g;
                }
            }
            if use_memory && dot(&dir, &grad) >= 0.0 {
                memory.clear();
                continue;
            }
            // First step of steepest descent: scale so that no control moves by more
            // than 1 (J's gradient carries the factor h and can be tiny or huge).
            let mut beta = if use_memory {
                1.0
            } else {
                let dmax = dir.iter().fold(0.0f64, |a, d| a.max(d.abs()));
                if dmax > 0.0 {
                    (1.0 / dmax).min(1.0 / h)
                } else {
                    1.0
                }
            };
            // The derivative form of the test is only for steps whose whole predicted
            // gain is below J's rounding, i.e. at convergence, never for a step that
            // backtracking has shrunk.
            let mut near_rounding = None;
            let halvings = if use_memory { 30 } else { 60 };
            for _ in 0..halvings {
                for (((t, &x), &d), &(lo, hi)) in trial.iter_mut().zip(&u).zip(&dir).zip(&bounds) {
                    *t = (x + beta * d).clamp(lo, hi);
                }
                let decrease: f64 = grad
                    .iter()
                    .zip(&trial)
                    .zip(&u)
                    .map(|((&g, &t), &x)| g * (t - x))
                    .sum();
                let c = sweep.cost_and_gradient(problem, x0, &trial, &mut trial_grad)?;
                if c.is_finite() && decrease < 0.0 {
                    // Armijo, or (once J's decrease drowns in its rounding) its
                    // derivative form, Hager–Zhang's approximate Armijo condition
                    // φ'(1) ≤ (2c₁ − 1) φ'(0) along the step taken.
                    let slope_end: f64 = trial_grad
                        .iter()
                        .zip(&trial)
                        .zip(&u)
                        .map(|((&g, &t), &x)| g * (t - x))
                        .sum();
                    let armijo = c <= cost + settings.armijo * decrease;
                    let rounding = 1e-12 * (1.0 + cost.abs());
                    let near = *near_rounding.get_or_insert(-decrease <= rounding);
                    let approximate = near
                        && c <= cost + rounding
                        && slope_end <= (2.0 * settings.armijo - 1.0) * decrease;
                    if armijo || approximate {
                        accepted = Some(c);
                        break;
                    }
                }
                beta *= 0.5;
            }
            if accepted.is_some() {
                break;
            }
            memory.clear();
            if !use_memory {
                break;
            }
        }
        let Some(new_cost) = accepted else {
            break OpenLoopTermination::Stalled;
        };
        let s: Vec<f64> = trial.iter().zip(&u).map(|(a, b)| a - b).collect();
        let y: Vec<f64> = trial_grad.iter().zip(&grad).map(|(a, b)| a - b).collect();
        let sy = dot(&s, &y);
        if sy > 1e-12 * dot(&s, &s).sqrt() * dot(&y, &y).sqrt() && sy > 0.0 {
            if memory.len() == settings.memory {
                memory.pop_front();
            }
            if settings.memory > 0 {
                memory.push_back((s, y, 1.0 / sy));
            }
        }
        std::mem::swap(&mut u, &mut trial);
        std::mem::swap(&mut grad, &mut trial_grad);
        cost = new_cost;
        pg = projected_gradient_norm(&u, &grad, h, &bounds);
    };

    // Leave the trajectory and costates of the final u in the sweep.
    let cost = sweep.cost_and_gradient(problem, x0, &u, &mut grad)?;
    let projected_gradient_norm = projected_gradient_norm(&u, &grad, h, &bounds);
    Ok(OpenLoopSolution {
        cost,
        controls: u,
        states: sweep.states,
        costates: sweep.costates,
        projected_gradient_norm,
        iterations,
        termination,
    })
}

/// ⟨a, b⟩ over the coordinates where `mask` is set.
/// Where a start of [`best_of_starts`] begins.
#[derive(Clone, Debug, PartialEq)]
pub enum Start {
    /// u = Π_U(0).
    Zero,
    /// Given controls (nt × m), e.g. the learned controller's closed-loop controls.
    Controls(Vec<f64>),
    /// Π_U(0) plus `scale` × N(0, 1) per coordinate, times the half-width of its bounds
    /// (1 where unbounded), drawn from `seed`.
    Perturbed {
        /// Spread in units of the half-width of the bounds.
        scale: f64,
        /// Seed of the draw.
        seed: u64,
    },
}

impl Start {
    /// A short name for reports: `zero`, `controller`, `perturbed`.
    pub fn name(&self) -> &'static str {
        match self {
            Start::Zero => "zero",
            Start::Controls(_) => "controller",
            Start::Perturbed { .. } => "perturbed",
        }
    }

    fn controls<P: TrainingProblem<f64>>(&self, problem: &P) -> Option<Vec<f64>> {
        match self {
            Start::Zero => None,
            Start::Controls(u) => Some(u.clone()),
            Start::Perturbed { scale, seed } => Some(perturbation(problem, *scale, *seed)),
        }
    }
}

/// `scale` × N(0, 1) per control coordinate, times the half-width of its bounds (1 where
/// unbounded), drawn from `seed`: a perturbed start, or a hop's step.
fn perturbation<P: TrainingProblem<f64>>(problem: &P, scale: f64, seed: u64) -> Vec<f64> {
    use rand::SeedableRng;
    use rand_distr::Distribution;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let normal = rand_distr::StandardNormal;
    let b = bounds(problem);
    let dim = problem.steps() * problem.control_dim();
    (0..dim)
        .map(|i| {
            let (lo, hi) = b[i % b.len().max(1)];
            let half = if lo.is_finite() && hi.is_finite() {
                0.5 * (hi - lo)
            } else {
                1.0
            };
            let xi: f64 = normal.sample(&mut rng);
            scale * half * xi
        })
        .collect()
}

/// How [`best_of_starts_searched`] spends its solves beyond one per start.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StartSearch {
    /// Iterations every start runs before the screen; 0 = no screen (every start is
    /// solved to the tolerance).
    pub screen_iters: usize,
    /// The starts with the lowest cost after the screen that are solved to the tolerance.
    pub keep: usize,
    /// Rounds of basin hopping: the best solution so far, perturbed by `hop_scale`, is
    /// solved again and replaces it where it ends lower.
    pub hops: usize,
    /// Spread of a hop's perturbation, in half-widths of the bounds (1 where unbounded).
    pub hop_scale: f64,
    /// Seed of the hops' perturbations (hop k draws from `epoch_seed(seed, k)`).
    pub seed: u64,
}

impl StartSearch {
    /// One solve per start to the tolerance, no hops: [`best_of_starts`].
    pub const NONE: Self = Self {
        screen_iters: 0,
        keep: usize::MAX,
        hops: 0,
        hop_scale: 0.1,
        seed: 0,
    };
}

/// The best of several open-loop solves from one initial state.
#[derive(Clone, Debug, PartialEq)]
pub struct MultiStartSolution {
    /// The solve with the lowest cost.
    pub best: OpenLoopSolution,
    /// Index of that solve's start.
    pub best_start: usize,
    /// Every start's final cost, in the order of the starts.
    pub costs: Vec<f64>,
}

impl MultiStartSolution {
    /// How far apart the starts ended: max − min of their final costs.
    pub fn spread(&self) -> f64 {
        let (lo, hi) = self
            .costs
            .iter()
            .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), &c| {
                (lo.min(c), hi.max(c))
            });
        hi - lo
    }
}

/// Solves from each of `starts` and keeps the lowest cost (ties: the earlier start), so
/// the reference is the best local optimum found, and the spread of the final costs
/// says how much the starting point mattered.
pub fn best_of_starts<P: TrainingProblem<f64>>(
    problem: &P,
    x0: &[f64],
    starts: &[Start],
    settings: &OpenLoopSettings,
) -> Result<MultiStartSolution, EngineError> {
    best_of_starts_searched(problem, x0, starts, settings, &StartSearch::NONE)
}

/// [`best_of_starts`] with a screen and basin hopping ([`StartSearch`]).
///
/// 1. **Screen** (where `screen_iters > 0` and there are more starts than `keep`): every
///    start runs `screen_iters` iterations; the `keep` lowest (ties: the earlier) are
///    solved on to the tolerance from where they stopped, the others are dropped with
///    their screened cost (an upper bound of where they would have ended).
/// 2. **Hops**: `hops` times, the best solution's controls plus a perturbation
///    ([`StartSearch::hop_scale`] half-widths, seeded by the hop) are solved to the
///    tolerance; a lower cost replaces the best.
///
/// `costs` lists every start's last cost in the order of `starts`, then each hop's, so
/// its length is `starts.len() + hops` and the best index may name a hop.
pub fn best_of_starts_searched<P: TrainingProblem<f64>>(
    problem: &P,
    x0: &[f64],
    starts: &[Start],
    settings: &OpenLoopSettings,
    search: &StartSearch,
) -> Result<MultiStartSolution, EngineError> {
    if starts.is_empty() {
        return Err(EngineError::Settings(
            "the open-loop reference needs at least one start",
        ));
    }
    let screened = search.screen_iters > 0 && starts.len() > search.keep.max(1);
    let mut costs = Vec::with_capacity(starts.len() + search.hops);
    let mut best: Option<(OpenLoopSolution, usize)> = None;
    let consider =
        |sol: OpenLoopSolution, i: usize, best: &mut Option<(OpenLoopSolution, usize)>| {
            if best.as_ref().is_none_or(|(b, _)| sol.cost < b.cost) {
                *best = Some((sol, i));
            }
        };
    if screened {
        let short = OpenLoopSettings {
            max_iter: search.screen_iters.min(settings.max_iter),
            ..*settings
        };
        let mut partial = Vec::with_capacity(starts.len());
        for start in starts {
            let warm = start.controls(problem);
            partial.push(open_loop_optimum(problem, x0, warm.as_deref(), &short)?);
        }
        costs.extend(partial.iter().map(|p| p.cost));
        let mut order: Vec<usize> = (0..partial.len()).collect();
        // A stable sort: ties keep the earlier start; a NaN cost sorts last.
        order.sort_by(|&a, &b| partial[a].cost.total_cmp(&partial[b].cost));
        for &i in order.iter().take(search.keep.max(1)) {
            let p = &partial[i];
            let sol = if p.termination == OpenLoopTermination::IterationLimit {
                open_loop_optimum(problem, x0, Some(&p.controls), settings)?
            } else {
                p.clone()
            };
            costs[i] = sol.cost;
            consider(sol, i, &mut best);
        }
    } else {
        for (i, start) in starts.iter().enumerate() {
            let warm = start.controls(problem);
            let sol = open_loop_optimum(problem, x0, warm.as_deref(), settings)?;
            costs.push(sol.cost);
            consider(sol, i, &mut best);
        }
    }
    for k in 0..search.hops {
        let Some((b, _)) = &best else { break };
        let step = perturbation(
            problem,
            search.hop_scale,
            host_support::states::epoch_seed(search.seed, k as u64 + 1),
        );
        let u: Vec<f64> = b.controls.iter().zip(&step).map(|(u, d)| u + d).collect();
        let sol = open_loop_optimum(problem, x0, Some(&u), settings)?;
        costs.push(sol.cost);
        consider(sol, starts.len() + k, &mut best);
    }
    let (best, best_start) = best.ok_or(EngineError::Settings(
        "the open-loop reference needs at least one start",
    ))?;
    Ok(MultiStartSolution {
        best,
        best_start,
        costs,
    })
}

fn masked_dot(a: &[f64], b: &[f64], mask: &[bool]) -> f64 {
    a.iter()
        .zip(b)
        .zip(mask)
        .map(|((x, y), &f)| if f { x * y } else { 0.0 })
        .sum()
}

#[cfg(test)]
mod tests;

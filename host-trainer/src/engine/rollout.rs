//! One chunk's forward rollout and discrete-adjoint reverse sweep (the mathematics is in
//! the module documentation of [`super`]).
//!
//! A chunk is a few consecutive samples. Its [`Tape`] holds what the reverse sweep
//! needs per (sample, step); its [`Scratch`] and the network workspace hold everything
//! else, so the loops over steps, samples and fixed-point iterations allocate nothing.

use controller_core::fixed_point::{
    fixed_point_observed, scratch_len, solve, FixedPointSettings, Iterate, StopRule, Termination,
};
use std::ops::Range;

use controller_core::Problem;

use super::linalg::solve_in_place;
use super::{Counters, Engine, EngineError, GradientMode, Trajectory, WarmStart};
use crate::network::{GradientOutput, NetworkWorkspace};

/// The fixed points u*_k and per-coordinate steps s_k of a jfb rollout, per (sample,
/// step), held fixed to define the jfb loss whose exact gradient jfb computes
/// (docs/method.md, "Verification that cannot be fooled"). For the paper's jfb every
/// s_k,j is the solver's final α_k; for the preconditioned jfb it is 1/|∂_u g_jj(u*_k)|.
#[derive(Clone, Debug, PartialEq)]
pub struct FrozenFixedPoints {
    batch: usize,
    steps: usize,
    control_dim: usize,
    /// u*: sample-major, `(b·nt + k)·m + j`.
    controls: Vec<f64>,
    /// s: sample-major like `controls`.
    scales: Vec<f64>,
}

impl FrozenFixedPoints {
    /// Number of samples.
    pub fn batch(&self) -> usize {
        self.batch
    }

    /// u*_k of sample b (length m), or `None` out of range.
    pub fn control(&self, b: usize, k: usize) -> Option<&[f64]> {
        if b >= self.batch || k >= self.steps {
            return None;
        }
        let i = (b * self.steps + k) * self.control_dim;
        self.controls.get(i..i + self.control_dim)
    }

    /// The per-coordinate steps s_k of sample b (length m), or `None` out of range.
    pub fn scales(&self, b: usize, k: usize) -> Option<&[f64]> {
        if b >= self.batch || k >= self.steps {
            return None;
        }
        let i = (b * self.steps + k) * self.control_dim;
        self.scales.get(i..i + self.control_dim)
    }

    pub(super) fn fits(&self, batch: usize, steps: usize, m: usize) -> bool {
        self.batch == batch && self.steps == steps && self.control_dim == m
    }

    pub(super) fn view(&self, first: usize, len: usize) -> FrozenView<'_> {
        let (nt, m) = (self.steps, self.control_dim);
        FrozenView {
            steps: nt,
            m,
            controls: &self.controls[first * nt * m..(first + len) * nt * m],
            scales: &self.scales[first * nt * m..(first + len) * nt * m],
        }
    }

    pub(super) fn concat(parts: Vec<FrozenFixedPoints>) -> Self {
        let mut out = FrozenFixedPoints {
            batch: 0,
            steps: parts.first().map_or(0, |p| p.steps),
            control_dim: parts.first().map_or(0, |p| p.control_dim),
            controls: Vec::new(),
            scales: Vec::new(),
        };
        for p in parts {
            out.batch += p.batch;
            out.controls.extend_from_slice(&p.controls);
            out.scales.extend_from_slice(&p.scales);
        }
        out
    }
}

/// A chunk's share of [`FrozenFixedPoints`].
#[derive(Clone, Copy, Debug)]
pub(super) struct FrozenView<'f> {
    steps: usize,
    m: usize,
    controls: &'f [f64],
    scales: &'f [f64],
}

/// How u_k is obtained in the forward pass.
#[derive(Clone, Copy, Debug)]
enum Rule<'f> {
    /// Solve for u*, then the JFB step Π(u* + α g(u*)).
    Jfb,
    /// Solve for u*, then the preconditioned step Π(u* + s ∘ g(u*)), s_j = 1/|∂_u g_jj|.
    JfbDiagonal,
    /// Solve for u*, use it.
    Implicit,
    /// Exactly K iterations from 0, recorded.
    Unrolled(usize),
    /// Solve for u*, then exactly K recorded iterations of T from u* (jfb with K
    /// attached steps).
    JfbSteps(usize),
    /// The JFB step from given u*, s.
    Frozen(FrozenView<'f>),
    /// K recorded iterations of T from given u*.
    FrozenSteps(FrozenView<'f>, usize),
}

impl<'f> Rule<'f> {
    fn new(mode: GradientMode, frozen: Option<FrozenView<'f>>) -> Self {
        match (frozen, mode) {
            (Some(f), GradientMode::JfbSteps { steps }) => Rule::FrozenSteps(f, steps as usize),
            (Some(f), _) => Rule::Frozen(f),
            (None, GradientMode::Jfb) => Rule::Jfb,
            (None, GradientMode::JfbDiagonal) => Rule::JfbDiagonal,
            (None, GradientMode::Implicit) => Rule::Implicit,
            (None, GradientMode::Unrolled { iterations }) => Rule::Unrolled(iterations as usize),
            (None, GradientMode::JfbSteps { steps }) => Rule::JfbSteps(steps as usize),
        }
    }

    /// Iterations recorded per (sample, step).
    fn unroll(&self) -> usize {
        match self {
            Rule::Unrolled(k) | Rule::JfbSteps(k) | Rule::FrozenSteps(_, k) => *k,
            _ => 0,
        }
    }
}

/// Per (sample, step) storage, step-major (step k's block holds the chunk's samples in
/// order, so z_k and p_k are n × bc matrices for the batched network passes). With
/// `record == false` (loss only) every quantity keeps one slot (z two: z_k and z_{k+1}),
/// so memory does not grow with nt.
struct Tape {
    record: bool,
    bc: usize,
    n: usize,
    m: usize,
    unroll: usize,
    z: Vec<f64>,
    p: Vec<f64>,
    ustar: Vec<f64>,
    u: Vec<f64>,
    alpha: Vec<f64>,
    /// Per-coordinate steps s of the jfb map (layout of `u`).
    scale: Vec<f64>,
    iterations: Vec<u32>,
    it_u: Vec<f64>,
    it_alpha: Vec<f64>,
    it_accepted: Vec<bool>,
    it_count: Vec<u32>,
}

impl Tape {
    fn new(record: bool, nt: usize, bc: usize, n: usize, m: usize, unroll: usize) -> Self {
        let slots = if record { nt } else { 1 };
        let zslots = if record { nt + 1 } else { 2 };
        Self {
            record,
            bc,
            n,
            m,
            unroll,
            z: vec![0.0; zslots * bc * n],
            p: vec![0.0; slots * bc * n],
            ustar: vec![0.0; slots * bc * m],
            u: vec![0.0; slots * bc * m],
            alpha: vec![0.0; slots * bc],
            scale: vec![0.0; slots * bc * m],
            iterations: vec![0; slots * bc],
            it_u: vec![0.0; slots * bc * unroll * m],
            it_alpha: vec![0.0; slots * bc * unroll],
            it_accepted: vec![false; slots * bc * unroll],
            it_count: vec![0; slots * bc],
        }
    }

    fn slot(&self, k: usize) -> usize {
        if self.record {
            k
        } else {
            0
        }
    }

    /// z_k of the chunk (n × bc).
    fn z_range(&self, k: usize) -> Range<usize> {
        let len = self.bc * self.n;
        let s = if self.record { k } else { k % 2 };
        s * len..(s + 1) * len
    }

    /// p_k of the chunk (n × bc).
    fn p_range(&self, k: usize) -> Range<usize> {
        let len = self.bc * self.n;
        let s = self.slot(k);
        s * len..(s + 1) * len
    }

    /// Index of (step k, sample b) among the per-(sample, step) scalars.
    fn idx(&self, k: usize, b: usize) -> usize {
        self.slot(k) * self.bc + b
    }

    /// Sample b's control (u*_k or u_k) at step k.
    fn ctl(&self, k: usize, b: usize) -> Range<usize> {
        let i = self.idx(k, b) * self.m;
        i..i + self.m
    }

    /// Sample b's K recorded iterations at step k (in iterations).
    fn iters(&self, k: usize, b: usize) -> Range<usize> {
        let i = self.idx(k, b) * self.unroll;
        i..i + self.unroll
    }
}

/// Per-chunk scratch vectors.
struct Scratch {
    times: Vec<f64>,
    td: Vec<f64>,
    lambda: Vec<f64>,
    pbar: Vec<f64>,
    hvp: Vec<f64>,
    f: Vec<f64>,
    tn: Vec<f64>,
    lam_new: Vec<f64>,
    g: Vec<f64>,
    x: Vec<f64>,
    ubar: Vec<f64>,
    tm: Vec<f64>,
    w: Vec<f64>,
    hv: Vec<f64>,
    mask: Vec<bool>,
    free: Vec<usize>,
    hess: Vec<f64>,
    lu: Vec<f64>,
    fp: Vec<f64>,
}

impl Scratch {
    fn new(bc: usize, n: usize, m: usize) -> Self {
        Self {
            times: vec![0.0; bc],
            td: vec![0.0; bc],
            lambda: vec![0.0; bc * n],
            pbar: vec![0.0; bc * n],
            hvp: vec![0.0; bc * n],
            f: vec![0.0; n],
            tn: vec![0.0; n],
            lam_new: vec![0.0; n],
            g: vec![0.0; m],
            x: vec![0.0; m],
            ubar: vec![0.0; m],
            tm: vec![0.0; m],
            w: vec![0.0; m],
            hv: vec![0.0; m],
            mask: vec![false; m],
            free: vec![0; m],
            hess: vec![0.0; m * m],
            lu: vec![0.0; m * m],
            fp: vec![0.0; scratch_len(m)],
        }
    }
}

/// `mask_j = lo_j < x_j < hi_j` (NaN counts as outside); returns how many coordinates
/// are outside.
fn free_mask<P: Problem<f64>>(problem: &P, x: &[f64], mask: &mut [bool]) -> u64 {
    let mut active = 0;
    for (j, (mj, &xj)) in mask.iter_mut().zip(x).enumerate() {
        let (lo, hi) = problem
            .control_bounds(j)
            .unwrap_or((f64::NEG_INFINITY, f64::INFINITY));
        *mj = lo < xj && xj < hi;
        active += u64::from(!*mj);
    }
    active
}

/// `x ← u + α g`, the unprojected step.
fn unprojected(u: &[f64], g: &[f64], alpha: f64, x: &mut [f64]) {
    for ((xj, &uj), &gj) in x.iter_mut().zip(u).zip(g) {
        *xj = uj + alpha * gj;
    }
}

/// `x ← u + s ∘ g`, the unprojected step with per-coordinate steps.
fn scaled_step(u: &[f64], g: &[f64], s: &[f64], x: &mut [f64]) {
    for (((xj, &uj), &gj), &sj) in x.iter_mut().zip(u).zip(g).zip(s) {
        *xj = uj + sj * gj;
    }
}

/// Curvatures below this are treated as this in the preconditioned jfb step 1/|∂_u g_jj|
/// (a zero curvature would make the step infinite; it does not occur at a strict maximum).
const MIN_CURVATURE: f64 = 1e-8;

/// `s_j = 1/max(|∂_u g_jj|, MIN_CURVATURE)` at u: the Newton-scaled steps of the
/// preconditioned jfb map (the diagonal of the full Hessian where it is not diagonal).
#[allow(clippy::too_many_arguments)]
fn newton_scales<P: Problem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    hess: &mut [f64],
    s: &mut [f64],
) -> Result<(), EngineError> {
    let m = s.len();
    if problem.hessian_is_diagonal() {
        problem.hamiltonian_hess_uu_diag(t, z, p, u, s)?;
    } else {
        problem.hamiltonian_hess_uu(t, z, p, u, hess)?;
        for (j, sj) in s.iter_mut().enumerate() {
            *sj = hess[j * m + j];
        }
    }
    for sj in s.iter_mut() {
        *sj = 1.0 / sj.abs().max(MIN_CURVATURE);
    }
    Ok(())
}

/// Two disjoint ranges of one slice, the first shared and the second mutable.
fn split_pair(v: &mut [f64], a: Range<usize>, b: Range<usize>) -> (&[f64], &mut [f64]) {
    if a.start < b.start {
        let (lo, hi) = v.split_at_mut(b.start);
        (&lo[a], &mut hi[..b.end - b.start])
    } else {
        let (lo, hi) = v.split_at_mut(a.start);
        (&hi[..a.end - a.start], &mut lo[b])
    }
}

#[derive(Clone, Copy)]
struct Dims {
    nt: usize,
    h: f64,
    bc: usize,
    n: usize,
    m: usize,
}

fn dims<P: Problem<f64>>(eng: &Engine<'_, P>, x0: &[f64]) -> Dims {
    let p = eng.problem;
    let nt = p.steps();
    let n = p.state_dim();
    Dims {
        nt,
        h: p.horizon() / nt as f64,
        bc: x0.len() / n,
        n,
        m: p.control_dim(),
    }
}

/// Records a finished solve in the counters.
fn count_solve(c: &mut Counters, termination: Termination, iterations: u32, halvings: u32) {
    c.fixed_point_solves += 1;
    c.fixed_point_iterations += u64::from(iterations);
    c.max_fixed_point_iterations = c.max_fixed_point_iterations.max(iterations);
    c.step_halvings += u64::from(halvings);
    match termination {
        Termination::Converged => {}
        Termination::IterationLimit => c.iteration_limit_hits += 1,
        Termination::NonFinite => c.non_finite_solves += 1,
    }
}

/// The forward rollout of one chunk: J per sample; the tape is filled (or, without
/// recording, holds z_nt in its last z slot).
fn forward<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    rule: Rule<'_>,
    tape: &mut Tape,
    ws: &mut NetworkWorkspace,
    sc: &mut Scratch,
    counters: &mut Counters,
) -> Result<Vec<f64>, EngineError> {
    let problem = eng.problem;
    let settings = eng.config.fixed_point;
    let warm = eng.config.warm_start;
    let method = eng.config.method;
    let Dims { nt, h, bc, n, m } = dims(eng, x0);
    let mut costs = vec![0.0; bc];
    let z0 = tape.z_range(0);
    tape.z[z0].copy_from_slice(x0);
    for k in 0..nt {
        let t = k as f64 * h;
        sc.times.fill(t);
        let (zr, zr1, pr) = (tape.z_range(k), tape.z_range(k + 1), tape.p_range(k));
        // p_k = ∇_zφ(t_k, z_k): once per (sample, step), batched over the chunk.
        eng.network.value_gradient(
            &sc.times,
            &tape.z[zr.clone()],
            ws,
            GradientOutput {
                grad_z: &mut tape.p[pr.clone()],
                time_derivative: &mut sc.td,
                value: None,
            },
        )?;
        counters.gradient_passes += bc as u64;

        for (b, cost) in costs.iter_mut().enumerate() {
            let (cr, i) = (tape.ctl(k, b), tape.idx(k, b));
            let z = &tape.z[zr.start + b * n..zr.start + (b + 1) * n];
            let p = &tape.p[pr.start + b * n..pr.start + (b + 1) * n];
            match rule {
                Rule::Jfb | Rule::JfbDiagonal | Rule::Implicit | Rule::JfbSteps(_) => {
                    // u⁰: zeros, or the previous step's u* (already in place when the
                    // tape does not record).
                    if warm == WarmStart::PreviousStep && k > 0 {
                        if tape.record {
                            let prev = tape.ctl(k - 1, b);
                            tape.ustar.copy_within(prev, cr.start);
                        }
                    } else {
                        tape.ustar[cr.clone()].fill(0.0);
                    }
                    let report = solve(
                        method,
                        problem,
                        t,
                        z,
                        p,
                        &mut tape.ustar[cr.clone()],
                        &settings,
                        &mut sc.fp,
                    )?;
                    tape.alpha[i] = report.step_size;
                    tape.iterations[i] = report.iterations;
                    count_solve(
                        counters,
                        report.termination,
                        report.iterations,
                        report.halvings,
                    );
                    match rule {
                        Rule::JfbDiagonal => newton_scales(
                            problem,
                            t,
                            z,
                            p,
                            &tape.ustar[cr.clone()],
                            &mut sc.hess,
                            &mut tape.scale[cr.clone()],
                        )?,
                        _ => tape.scale[cr.clone()].fill(report.step_size),
                    }
                }
                Rule::Frozen(view) | Rule::FrozenSteps(view, _) => {
                    let j = b * view.steps + k;
                    let frozen = j * view.m..(j + 1) * view.m;
                    tape.ustar[cr.clone()].copy_from_slice(&view.controls[frozen.clone()]);
                    tape.scale[cr.clone()].copy_from_slice(&view.scales[frozen.clone()]);
                    // The recorded α of the paper's jfb (its steps are all α).
                    tape.alpha[i] = view.scales[frozen.start];
                    tape.iterations[i] = 0;
                }
                Rule::Unrolled(_) => {}
            }
            let recorded = rule.unroll();
            if recorded > 0 {
                // Exactly K recorded iterations: from 0 (unrolled) or from u* (jfb-k).
                let kk = recorded;
                let from_zero = matches!(rule, Rule::Unrolled(_));
                let ir = tape.iters(k, b);
                let u = &mut tape.u[cr.clone()];
                if from_zero {
                    u.fill(0.0);
                } else {
                    u.copy_from_slice(&tape.ustar[cr.clone()]);
                }
                // jfb-k applies the plain map K times at the solve's α: no safeguard,
                // whose rejections at a converged point would only be rounding noise.
                let steps_settings = if from_zero {
                    settings
                } else {
                    FixedPointSettings {
                        step_size: tape.alpha[i],
                        max_halvings: 0,
                        ..settings
                    }
                };
                {
                    let settings = &steps_settings;
                    let it_u = &mut tape.it_u[ir.start * m..ir.end * m];
                    let it_alpha = &mut tape.it_alpha[ir.clone()];
                    let it_accepted = &mut tape.it_accepted[ir];
                    let mut count = 0usize;
                    let report = fixed_point_observed(
                        problem,
                        t,
                        z,
                        p,
                        u,
                        settings,
                        StopRule::Exactly(kk as u32),
                        &mut sc.fp,
                        &mut |it: Iterate<'_, f64>| {
                            let j = it.index as usize;
                            if j < kk {
                                it_u[j * m..(j + 1) * m].copy_from_slice(it.control);
                                it_alpha[j] = it.step_size;
                                it_accepted[j] = it.accepted;
                                count = count.max(j + 1);
                            }
                        },
                    )?;
                    tape.it_count[i] = count as u32;
                    if from_zero {
                        tape.alpha[i] = report.step_size;
                        tape.iterations[i] = report.iterations;
                        count_solve(
                            counters,
                            report.termination,
                            report.iterations,
                            report.halvings,
                        );
                        // The "fixed point" slot keeps u^K for the diagnostics below.
                        let (src, dst) = (&tape.u[cr.clone()], &mut tape.ustar[cr.clone()]);
                        dst.copy_from_slice(src);
                    } else {
                        counters.step_halvings += u64::from(report.halvings);
                    }
                }
            }

            // The control of the rollout, and the active-bound diagnostic at the point
            // that defines the gradient (u* + s ∘ g(u*) for the jfb maps; u* + α g(u*),
            // u^K + α g(u^K) for implicit and unrolled).
            let alpha = tape.alpha[i];
            let ustar = &tape.ustar[cr.clone()];
            problem.hamiltonian_grad_u(t, z, p, ustar, &mut sc.g)?;
            let jfb_map = matches!(rule, Rule::Jfb | Rule::JfbDiagonal | Rule::Frozen(_));
            if jfb_map {
                scaled_step(ustar, &sc.g, &tape.scale[cr.clone()], &mut sc.x);
            } else {
                unprojected(ustar, &sc.g, alpha, &mut sc.x);
            }
            counters.active_coordinates += free_mask(problem, &sc.x, &mut sc.mask);
            match rule {
                Rule::Jfb | Rule::JfbDiagonal | Rule::Frozen(_) => {
                    // Π(u* + s ∘ g): with s ≡ α this is exactly `apply_map`.
                    let u = &mut tape.u[cr.clone()];
                    u.copy_from_slice(&sc.x);
                    problem.project(u)?;
                }
                Rule::Implicit => {
                    let (src, dst) = (&tape.ustar[cr.clone()], &mut tape.u[cr.clone()]);
                    dst.copy_from_slice(src);
                }
                Rule::Unrolled(_) | Rule::JfbSteps(_) | Rule::FrozenSteps(..) => {}
            }

            // z_{k+1} = z_k + h f(t_k, z_k, u_k),  J += h L(t_k, z_k, u_k).
            let u = &tape.u[cr];
            let (zk_all, zk1_all) = split_pair(&mut tape.z, zr.clone(), zr1.clone());
            let z = &zk_all[b * n..(b + 1) * n];
            problem.dynamics(t, z, u, &mut sc.f)?;
            *cost += h * problem.running_cost(t, z, u)?;
            for ((zn, &zj), &fj) in zk1_all[b * n..(b + 1) * n].iter_mut().zip(z).zip(&sc.f) {
                *zn = zj + h * fj;
            }
        }
    }
    let zr = tape.z_range(nt);
    for (b, cost) in costs.iter_mut().enumerate() {
        *cost += problem.terminal_cost(&tape.z[zr.start + b * n..zr.start + (b + 1) * n])?;
    }
    Ok(costs)
}

/// `λ += s (∂_z g(u))ᵀ w` and `p̄ −= s (∂_u f(u)) w` at (t, z, p, u): the contribution of
/// one application of T whose g was evaluated at `u`.
#[allow(clippy::too_many_arguments)]
fn add_map_vjp<P: Problem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    w: &[f64],
    s: f64,
    tn: &mut [f64],
    lam: &mut [f64],
    pbar: &mut [f64],
) -> Result<(), EngineError> {
    problem.hamiltonian_grad_u_vjp_z(t, z, p, u, w, tn)?;
    for (l, &x) in lam.iter_mut().zip(tn.iter()) {
        *l += s * x;
    }
    problem.dynamics_jvp_u(t, z, u, w, tn)?;
    for (q, &x) in pbar.iter_mut().zip(tn.iter()) {
        *q -= s * x;
    }
    Ok(())
}

/// `out ← (∂_u g(u))ᵀ v` (diagonal fast path when the problem has one).
#[allow(clippy::too_many_arguments)]
fn hessian_t_times<P: Problem<f64>>(
    problem: &P,
    t: f64,
    z: &[f64],
    p: &[f64],
    u: &[f64],
    v: &[f64],
    hess: &mut [f64],
    out: &mut [f64],
) -> Result<(), EngineError> {
    let m = v.len();
    if problem.hessian_is_diagonal() {
        problem.hamiltonian_hess_uu_diag(t, z, p, u, out)?;
        for (o, &vj) in out.iter_mut().zip(v) {
            *o *= vj;
        }
    } else {
        problem.hamiltonian_hess_uu(t, z, p, u, hess)?;
        for (i, o) in out.iter_mut().enumerate() {
            *o = (0..m).map(|l| hess[l * m + i] * v[l]).sum();
        }
    }
    Ok(())
}

/// The reverse sweep of one chunk over a recorded tape; adds ∇_θ Σ_b J_b to `grad`.
fn reverse<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    dims: Dims,
    tape: &Tape,
    ws: &mut NetworkWorkspace,
    sc: &mut Scratch,
    grad: &mut [f64],
    counters: &mut Counters,
) -> Result<(), EngineError> {
    let problem = eng.problem;
    let mode = eng.config.mode;
    let Dims { nt, h, bc, n, m } = dims;
    let diagonal = problem.hessian_is_diagonal();
    let damping = eng.config.damping;

    // λ_nt = ∇G(z_nt).
    let zr = tape.z_range(nt);
    for (zb, lb) in tape.z[zr]
        .chunks_exact(n)
        .zip(sc.lambda.chunks_exact_mut(n))
    {
        problem.terminal_cost_grad(zb, lb)?;
    }

    for k in (0..nt).rev() {
        let t = k as f64 * h;
        sc.times.fill(t);
        let (zr, pr) = (tape.z_range(k), tape.p_range(k));
        for b in 0..bc {
            let z = &tape.z[zr.start + b * n..zr.start + (b + 1) * n];
            let p = &tape.p[pr.start + b * n..pr.start + (b + 1) * n];
            let (cr, i) = (tape.ctl(k, b), tape.idx(k, b));
            let u = &tape.u[cr.clone()];
            let ustar = &tape.ustar[cr];
            let alpha = tape.alpha[i];
            let lam = &mut sc.lambda[b * n..(b + 1) * n];
            let pbar = &mut sc.pbar[b * n..(b + 1) * n];

            // ū = h[(∂_u f)ᵀλ_{k+1} + ∇_u L],  λ_k = λ_{k+1} + h[(∂_z f)ᵀλ_{k+1} + ∇_z L].
            problem.dynamics_vjp_u(t, z, u, lam, &mut sc.ubar)?;
            problem.running_cost_grad_u(t, z, u, &mut sc.tm)?;
            for (ub, &lu) in sc.ubar.iter_mut().zip(&sc.tm) {
                *ub = h * (*ub + lu);
            }
            problem.dynamics_vjp_z(t, z, u, lam, &mut sc.tn)?;
            problem.running_cost_grad_z(t, z, u, &mut sc.f)?;
            for (((ln, &l), &a), &c) in sc.lam_new.iter_mut().zip(lam.iter()).zip(&sc.tn).zip(&sc.f)
            {
                *ln = l + h * (a + c);
            }
            pbar.fill(0.0);

            match mode {
                GradientMode::Jfb | GradientMode::JfbDiagonal => {
                    // w = s ∘ D ū, D from u* + s ∘ g(u*) (s ≡ α for the paper's jfb).
                    let s = &tape.scale[tape.ctl(k, b)];
                    problem.hamiltonian_grad_u(t, z, p, ustar, &mut sc.g)?;
                    scaled_step(ustar, &sc.g, s, &mut sc.x);
                    free_mask(problem, &sc.x, &mut sc.mask);
                    for (((w, &ub), &free), &sj) in
                        sc.w.iter_mut().zip(&sc.ubar).zip(&sc.mask).zip(s)
                    {
                        *w = if free { sj * ub } else { 0.0 };
                    }
                    add_map_vjp(
                        problem,
                        t,
                        z,
                        p,
                        ustar,
                        &sc.w,
                        1.0,
                        &mut sc.tn,
                        &mut sc.lam_new,
                        pbar,
                    )?;
                    counters.work_units += 1;
                }
                GradientMode::Implicit => {
                    // (∂_u g)_FFᵀ w_F = −ū_F, w = 0 on the active coordinates.
                    problem.hamiltonian_grad_u(t, z, p, ustar, &mut sc.g)?;
                    unprojected(ustar, &sc.g, alpha, &mut sc.x);
                    free_mask(problem, &sc.x, &mut sc.mask);
                    sc.w.fill(0.0);
                    if diagonal {
                        problem.hamiltonian_hess_uu_diag(t, z, p, ustar, &mut sc.hv)?;
                        for (((w, &ub), &free), &d) in
                            sc.w.iter_mut().zip(&sc.ubar).zip(&sc.mask).zip(&sc.hv)
                        {
                            if free {
                                let x = -ub / (d - damping);
                                if x.is_finite() {
                                    *w = x;
                                } else {
                                    counters.singular_systems += 1;
                                }
                            }
                        }
                    } else {
                        problem.hamiltonian_hess_uu(t, z, p, ustar, &mut sc.hess)?;
                        let mut nf = 0;
                        for (j, &free) in sc.mask.iter().enumerate() {
                            if free {
                                sc.free[nf] = j;
                                nf += 1;
                            }
                        }
                        let free = &sc.free[..nf];
                        for (a, &fa) in free.iter().enumerate() {
                            for (c, &fc) in free.iter().enumerate() {
                                // Row a of (∂_u g)ᵀ restricted to F.
                                sc.lu[a * nf + c] = sc.hess[fc * m + fa];
                            }
                            sc.lu[a * nf + a] -= damping;
                            sc.tm[a] = -sc.ubar[fa];
                        }
                        match solve_in_place(&mut sc.lu[..nf * nf], nf, &mut sc.tm[..nf]) {
                            Ok(()) => {
                                for (a, &fa) in free.iter().enumerate() {
                                    sc.w[fa] = sc.tm[a];
                                }
                            }
                            Err(_) => counters.singular_systems += 1,
                        }
                    }
                    add_map_vjp(
                        problem,
                        t,
                        z,
                        p,
                        ustar,
                        &sc.w,
                        1.0,
                        &mut sc.tn,
                        &mut sc.lam_new,
                        pbar,
                    )?;
                    counters.work_units += 1;
                }
                GradientMode::Unrolled { .. } | GradientMode::JfbSteps { .. } => {
                    // Back through the recorded iterations; sc.tm carries ū^{j+1}.
                    sc.tm.copy_from_slice(&sc.ubar);
                    let ir = tape.iters(k, b);
                    let count = tape.it_count[i] as usize;
                    for j in (0..count).rev() {
                        if !tape.it_accepted[ir.start + j] {
                            continue; // u^{j+1} = u^j: the identity.
                        }
                        let uj = &tape.it_u[(ir.start + j) * m..(ir.start + j + 1) * m];
                        let aj = tape.it_alpha[ir.start + j];
                        problem.hamiltonian_grad_u(t, z, p, uj, &mut sc.g)?;
                        unprojected(uj, &sc.g, aj, &mut sc.x);
                        free_mask(problem, &sc.x, &mut sc.mask);
                        let mut any = false;
                        for ((w, &ub), &free) in sc.w.iter_mut().zip(&sc.tm).zip(&sc.mask) {
                            *w = if free { ub } else { 0.0 };
                            any |= *w != 0.0;
                        }
                        if !any {
                            // ū^j = 0, and so is every earlier cotangent.
                            break;
                        }
                        add_map_vjp(
                            problem,
                            t,
                            z,
                            p,
                            uj,
                            &sc.w,
                            aj,
                            &mut sc.tn,
                            &mut sc.lam_new,
                            pbar,
                        )?;
                        hessian_t_times(problem, t, z, p, uj, &sc.w, &mut sc.hess, &mut sc.hv)?;
                        for ((ub, &v), &hv) in sc.tm.iter_mut().zip(&sc.w).zip(&sc.hv) {
                            *ub = v + aj * hv;
                        }
                    }
                    counters.work_units += count as u64;
                }
            }
            lam.copy_from_slice(&sc.lam_new);
        }
        // θ̄ += ∇_θ Σ_b ⟨p̄_b, ∇_zφ(t_k, z_k,b)⟩,  λ_k += ∇²_zzφ p̄.
        eng.network
            .second_order(&sc.times, &tape.z[zr], &sc.pbar, ws, grad, &mut sc.hvp)?;
        counters.second_order_passes += bc as u64;
        for (l, &x) in sc.lambda.iter_mut().zip(&sc.hvp) {
            *l += x;
        }
    }
    Ok(())
}

/// A chunk's share of a gradient evaluation.
pub(super) struct ChunkGradient {
    pub costs: Vec<f64>,
    /// Σ_b of the penalties (0 without).
    pub penalty: f64,
    pub gradient: Vec<f64>,
    pub counters: Counters,
}

/// A chunk's share of a loss evaluation.
pub(super) struct ChunkLoss {
    pub costs: Vec<f64>,
    pub final_states: Vec<f64>,
    pub counters: Counters,
}

fn buffers<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    record: bool,
    unroll: usize,
) -> Result<(Dims, Tape, NetworkWorkspace, Scratch), EngineError> {
    let d = dims(eng, x0);
    let tape = Tape::new(record, d.nt, d.bc, d.n, d.m, unroll);
    let ws = NetworkWorkspace::new(eng.network.shape(), d.bc)?;
    Ok((d, tape, ws, Scratch::new(d.bc, d.n, d.m)))
}

pub(super) fn chunk_gradient<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<ChunkGradient, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    let (d, mut tape, mut ws, mut sc) = buffers(eng, x0, true, rule.unroll())?;
    let mut counters = Counters::default();
    let costs = forward(eng, x0, rule, &mut tape, &mut ws, &mut sc, &mut counters)?;
    let mut gradient = vec![0.0; eng.network.layout().param_count()];
    reverse(
        eng,
        d,
        &tape,
        &mut ws,
        &mut sc,
        &mut gradient,
        &mut counters,
    )?;
    let penalty = if eng.config.penalties.active() {
        super::penalty::add_penalties(eng, d.bc, &tape.z, &tape.u, &mut ws, &mut gradient)?
    } else {
        0.0
    };
    Ok(ChunkGradient {
        costs,
        penalty,
        gradient,
        counters,
    })
}

pub(super) fn chunk_loss<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
    frozen: Option<FrozenView<'_>>,
) -> Result<ChunkLoss, EngineError> {
    let rule = Rule::new(eng.config.mode, frozen);
    let (d, mut tape, mut ws, mut sc) = buffers(eng, x0, false, rule.unroll())?;
    let mut counters = Counters::default();
    let costs = forward(eng, x0, rule, &mut tape, &mut ws, &mut sc, &mut counters)?;
    let final_states = tape.z[tape.z_range(d.nt)].to_vec();
    Ok(ChunkLoss {
        costs,
        final_states,
        counters,
    })
}

/// The states and controls of one chunk's rollout with the configured mode.
pub(super) fn chunk_rollout<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<super::RolloutRecord, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    let (d, mut tape, mut ws, mut sc) = buffers(eng, x0, true, rule.unroll())?;
    let mut counters = Counters::default();
    forward(eng, x0, rule, &mut tape, &mut ws, &mut sc, &mut counters)?;
    Ok(super::RolloutRecord {
        batch: d.bc,
        states: tape.z,
        controls: tape.u,
    })
}

pub(super) fn chunk_record<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<FrozenFixedPoints, EngineError> {
    // The rollout of the configured jfb variant (its states, hence its u*_k).
    let rule = match eng.config.mode {
        GradientMode::JfbDiagonal => Rule::JfbDiagonal,
        GradientMode::JfbSteps { steps } => Rule::JfbSteps(steps as usize),
        _ => Rule::Jfb,
    };
    let (d, mut tape, mut ws, mut sc) = buffers(eng, x0, true, rule.unroll())?;
    let mut counters = Counters::default();
    forward(eng, x0, rule, &mut tape, &mut ws, &mut sc, &mut counters)?;
    let Dims { nt, bc, m, .. } = d;
    let mut controls = Vec::with_capacity(bc * nt * m);
    let mut scales = Vec::with_capacity(bc * nt * m);
    for b in 0..bc {
        for k in 0..nt {
            controls.extend_from_slice(&tape.ustar[tape.ctl(k, b)]);
            scales.extend_from_slice(&tape.scale[tape.ctl(k, b)]);
        }
    }
    Ok(FrozenFixedPoints {
        batch: bc,
        steps: nt,
        control_dim: m,
        controls,
        scales,
    })
}

pub(super) fn single_trajectory<P: Problem<f64>>(
    eng: &Engine<'_, P>,
    x0: &[f64],
) -> Result<Trajectory, EngineError> {
    let rule = Rule::new(eng.config.mode, None);
    let (d, mut tape, mut ws, mut sc) = buffers(eng, x0, true, rule.unroll())?;
    let mut counters = Counters::default();
    let costs = forward(eng, x0, rule, &mut tape, &mut ws, &mut sc, &mut counters)?;
    // One sample: the step-major tape is the trajectory.
    Ok(Trajectory {
        states: tape.z[..(d.nt + 1) * d.n].to_vec(),
        controls: tape.u[..d.nt * d.m].to_vec(),
        cost: costs.first().copied().unwrap_or(f64::NAN),
        iterations: tape.iterations[..d.nt].to_vec(),
    })
}

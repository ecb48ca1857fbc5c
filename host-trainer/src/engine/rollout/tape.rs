//! A chunk's sizes ([`Dims`]), what its rollout keeps for the reverse sweep, and its
//! scratch.
//!
//! Per (sample, step) the [`Tape`] keeps z_k, p_k = ∇_zφ(t_k, z_k), u*_k, u_k, α_k and
//! the jfb steps s_k; unrolled and jfb-k also keep their K iterates u^j, step sizes α_j
//! and whether each step was accepted. jfb and implicit keep nothing per fixed-point
//! iteration. [`Scratch`] holds the rest: the chunk's batched columns (t, ∂_tφ, λ, p̄,
//! ∇²_zzφ·p̄) and one sample's vectors ([`Work`]), so the loops over steps, samples and
//! fixed-point iterations allocate nothing.

use controller_core::fixed_point::scratch_len;
use controller_core::TrainingProblem;
use std::ops::Range;

use super::super::Engine;

/// The sizes of one chunk: nt steps of h, bc samples, state dimension n, control m.
#[derive(Clone, Copy)]
pub(super) struct Dims {
    pub(super) nt: usize,
    pub(super) h: f64,
    pub(super) bc: usize,
    pub(super) n: usize,
    pub(super) m: usize,
}

/// The sizes of the chunk whose initial states are `x0` (n × bc).
pub(super) fn dims<P: TrainingProblem<f64>>(eng: &Engine<'_, P>, x0: &[f64]) -> Dims {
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

/// Per (sample, step) storage, step-major (step k's block holds the chunk's samples in
/// order, so z_k and p_k are n × bc matrices for the batched network passes). With
/// `record == false` (loss only) every quantity keeps one slot (z two: z_k and z_{k+1}),
/// so memory does not grow with nt.
pub(super) struct Tape {
    pub(super) record: bool,
    pub(super) bc: usize,
    pub(super) n: usize,
    pub(super) m: usize,
    pub(super) unroll: usize,
    pub(super) z: Vec<f64>,
    pub(super) p: Vec<f64>,
    pub(super) ustar: Vec<f64>,
    pub(super) u: Vec<f64>,
    pub(super) alpha: Vec<f64>,
    /// Per-coordinate steps s of the jfb map (layout of `u`).
    pub(super) scale: Vec<f64>,
    pub(super) iterations: Vec<u32>,
    pub(super) it_u: Vec<f64>,
    pub(super) it_alpha: Vec<f64>,
    pub(super) it_accepted: Vec<bool>,
    pub(super) it_count: Vec<u32>,
}

impl Tape {
    pub(super) fn new(
        record: bool,
        nt: usize,
        bc: usize,
        n: usize,
        m: usize,
        unroll: usize,
    ) -> Self {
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

    pub(super) fn slot(&self, k: usize) -> usize {
        if self.record {
            k
        } else {
            0
        }
    }

    /// z_k of the chunk (n × bc).
    pub(super) fn z_range(&self, k: usize) -> Range<usize> {
        let len = self.bc * self.n;
        let s = if self.record { k } else { k % 2 };
        s * len..(s + 1) * len
    }

    /// p_k of the chunk (n × bc).
    pub(super) fn p_range(&self, k: usize) -> Range<usize> {
        let len = self.bc * self.n;
        let s = self.slot(k);
        s * len..(s + 1) * len
    }

    /// Index of (step k, sample b) among the per-(sample, step) scalars.
    pub(super) fn idx(&self, k: usize, b: usize) -> usize {
        self.slot(k) * self.bc + b
    }

    /// Sample b's control (u*_k or u_k) at step k.
    pub(super) fn ctl(&self, k: usize, b: usize) -> Range<usize> {
        let i = self.idx(k, b) * self.m;
        i..i + self.m
    }

    /// Sample b's K recorded iterations at step k (in iterations).
    pub(super) fn iters(&self, k: usize, b: usize) -> Range<usize> {
        let i = self.idx(k, b) * self.unroll;
        i..i + self.unroll
    }
}

/// Per-chunk scratch: the chunk's columns, and one sample's vectors in [`Work`] (apart,
/// so that a sample's λ and p̄ columns can be borrowed while its work vectors are used).
pub(super) struct Scratch {
    /// t_k per column.
    pub(super) times: Vec<f64>,
    /// ∂_tφ per column (unused by the rollout).
    pub(super) td: Vec<f64>,
    /// λ, n × bc.
    pub(super) lambda: Vec<f64>,
    /// p̄, n × bc: the cotangent of p_k.
    pub(super) pbar: Vec<f64>,
    /// ∇²_zzφ·p̄, n × bc.
    pub(super) hvp: Vec<f64>,
    /// One sample's vectors.
    pub(super) work: Work,
}

/// One sample's vectors (n: f, tn, lam_new; m: the rest; m × m: hess, lu).
pub(super) struct Work {
    pub(super) f: Vec<f64>,
    pub(super) tn: Vec<f64>,
    pub(super) lam_new: Vec<f64>,
    pub(super) g: Vec<f64>,
    pub(super) x: Vec<f64>,
    pub(super) ubar: Vec<f64>,
    pub(super) tm: Vec<f64>,
    pub(super) w: Vec<f64>,
    pub(super) hv: Vec<f64>,
    pub(super) mask: Vec<bool>,
    pub(super) free: Vec<usize>,
    pub(super) hess: Vec<f64>,
    pub(super) lu: Vec<f64>,
    pub(super) fp: Vec<f64>,
}

impl Scratch {
    pub(super) fn new(bc: usize, n: usize, m: usize) -> Self {
        Self {
            times: vec![0.0; bc],
            td: vec![0.0; bc],
            lambda: vec![0.0; bc * n],
            pbar: vec![0.0; bc * n],
            hvp: vec![0.0; bc * n],
            work: Work {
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
            },
        }
    }
}

/// Two disjoint ranges of one slice, the first shared and the second mutable.
pub(super) fn split_pair(v: &mut [f64], a: Range<usize>, b: Range<usize>) -> (&[f64], &mut [f64]) {
    if a.start < b.start {
        let (lo, hi) = v.split_at_mut(b.start);
        (&lo[a], &mut hi[..b.end - b.start])
    } else {
        let (lo, hi) = v.split_at_mut(a.start);
        (&hi[..a.end - a.start], &mut lo[b])
    }
}

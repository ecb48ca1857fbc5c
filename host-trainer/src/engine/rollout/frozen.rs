//! The fixed points held fixed, and how each gradient mode obtains u_k.
//!
//! jfb's gradient is the exact gradient of the *jfb loss*: the loss of the rollout whose
//! control is one application of the map at given points,
//!
//! ```text
//! u_k = Π_U(u*_k + s_k ∘ g(t_k, z_k, p_k, u*_k)),   g = ∇_u𝓗,   u*_k, s_k held fixed
//! ```
//!
//! (s_k ≡ α_k for the paper's jfb, s_k,j = 1/|∂_u g_jj(u*_k)| for jfb-diag).
//! [`FrozenFixedPoints`] records u*_k and s_k of a rollout so that this loss can be
//! evaluated (and finite-differenced) with the fixed points frozen: docs/method.md,
//! "Verification that cannot be fooled". [`Rule`] is the per-mode choice of u_k in the
//! forward rollout.

use super::super::GradientMode;

/// The fixed points u*_k and per-coordinate steps s_k of a jfb rollout, per (sample,
/// step), held fixed to define the jfb loss whose exact gradient jfb computes
/// (docs/method.md, "Verification that cannot be fooled"). For the paper's jfb every
/// s_k,j is the solver's final α_k; for the preconditioned jfb it is 1/|∂_u g_jj(u*_k)|.
#[derive(Clone, Debug, PartialEq)]
pub struct FrozenFixedPoints {
    pub(super) batch: usize,
    pub(super) steps: usize,
    pub(super) control_dim: usize,
    /// u*: sample-major, `(b·nt + k)·m + j`.
    pub(super) controls: Vec<f64>,
    /// s: sample-major like `controls`.
    pub(super) scales: Vec<f64>,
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

    pub(in crate::engine) fn fits(&self, batch: usize, steps: usize, m: usize) -> bool {
        self.batch == batch && self.steps == steps && self.control_dim == m
    }

    pub(in crate::engine) fn view(&self, first: usize, len: usize) -> FrozenView<'_> {
        let (nt, m) = (self.steps, self.control_dim);
        FrozenView {
            steps: nt,
            m,
            controls: &self.controls[first * nt * m..(first + len) * nt * m],
            scales: &self.scales[first * nt * m..(first + len) * nt * m],
        }
    }

    pub(in crate::engine) fn concat(parts: Vec<FrozenFixedPoints>) -> Self {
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
pub(in crate::engine) struct FrozenView<'f> {
    pub(super) steps: usize,
    pub(super) m: usize,
    pub(super) controls: &'f [f64],
    pub(super) scales: &'f [f64],
}

/// How u_k is obtained in the forward pass.
#[derive(Clone, Copy, Debug)]
pub(super) enum Rule<'f> {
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
    pub(super) fn new(mode: GradientMode, frozen: Option<FrozenView<'f>>) -> Self {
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
    pub(super) fn unroll(&self) -> usize {
        match self {
            Rule::Unrolled(k) | Rule::JfbSteps(k) | Rule::FrozenSteps(_, k) => *k,
            _ => 0,
        }
    }
}

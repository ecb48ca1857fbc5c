//! Batched f64 passes of the value network, for training.
//!
//! # The function
//!
//! The network is the one of `controller_core::value_net` (same parameter order, same
//! activation functions), evaluated for a batch of B points at once. With s = (z, t) ∈ R^d,
//! d = n + 1 (time last), width W, depth nTh, L = nTh − 1 residual layers and
//! γ = 1/L:
//!
//! ```text
//! a₀ = K₀ s + b₀,              h₀ = σ(a₀)
//! a_i = K_i h_{i−1} + b_i,     h_i = h_{i−1} + γ σ(a_i),      i = 1 … L
//! φ(s) = wᵀ h_L + ½ sᵀ(AᵀA)s + cᵀs + b
//! σ(x) = |x| + ln(1 + e^{−2|x|}),   σ' = tanh,   σ'' = 1 − tanh²
//! ```
//!
//! # Batching
//!
//! A batch is stored **column-major, one sample per column**: a d × B input holds
//! sample b's s_b at `b·d .. (b+1)·d`, so that each sample's z and p are contiguous for
//! the per-sample fixed-point work of the rollout. Every layer is then a few GEMMs of a
//! row-major weight matrix with a W × B activation matrix ([`gemm::gemm`](fn@gemm::gemm)).
//!
//! # The two passes
//!
//! * [`BatchNetwork::value_gradient`] — ∇_zφ, ∂_tφ and φ for every column (the
//!   rollout's p_k = ∇_zφ(t_k, z_k)); by hand-written reverse mode:
//!
//!   ```text
//!   g_L = w;   g_{i−1} = g_i + γ K_iᵀ(tanh(a_i) ⊙ g_i)   (i = L … 1)
//!   ∇_sφ = K₀ᵀ(tanh(a₀) ⊙ g₀) + AᵀA s + c
//!   ```
//!
//! * [`BatchNetwork::second_order`] — for cotangents p̄_b, the gradient of
//!   ψ(θ, s) = Σ_b ⟨v_b, ∇_sφ_θ(s_b)⟩ with v_b = (p̄_b, 0): ∇_θψ is **added** to a
//!   parameter-gradient buffer and ∇_zψ = ∇²_zzφ·p̄_b is returned per column. ψ is the
//!   directional derivative of φ along v, computed by a forward tangent pass (primal
//!   a_i, h_i and tangents ȧ_i, ḣ_i):
//!
//!   ```text
//!   ȧ₀ = K₀ v,            ḣ₀ = tanh(a₀) ⊙ ȧ₀
//!   ȧ_i = K_i ḣ_{i−1},    ḣ_i = ḣ_{i−1} + γ tanh(a_i) ⊙ ȧ_i
//!   ψ = wᵀ ḣ_L + (A s)ᵀ(A v) + cᵀ v
//!   ```
//!
//!   and then reverse mode through that primal + tangent computation. With
//!   μ_i = ∂ψ/∂h_i and β_i = ∂ψ/∂ḣ_i (μ_L = 0, β_L = w):
//!
//!   ```text
//!   w̄ = Σ_b ḣ_L,   Ā = Σ_b A(v sᵀ + s vᵀ),   c̄ = Σ_b v,   s̄ = AᵀA v
//!   for i = L … 1:
//!       ǡ_i = γ tanh(a_i) ⊙ β_i                                   (cotangent of ȧ_i)
//!       ā_i = γ [tanh(a_i) ⊙ μ_i + σ''(a_i) ⊙ ȧ_i ⊙ β_i]          (cotangent of a_i)
//!       K̄_i += ā_i h_{i−1}ᵀ + ǡ_i ḣ_{i−1}ᵀ,   b̄_i += ā_i
//!       μ_{i−1} = μ_i + K_iᵀ ā_i,   β_{i−1} = β_i + K_iᵀ ǡ_i
//!   ǡ₀ = tanh(a₀) ⊙ β₀,   ā₀ = tanh(a₀) ⊙ μ₀ + σ''(a₀) ⊙ ȧ₀ ⊙ β₀
//!   K̄₀ += ā₀ sᵀ + ǡ₀ vᵀ,   b̄₀ += ā₀,   s̄ += K₀ᵀ ā₀
//!   ∇²_zzφ · p̄ = s̄[0 … n−1]
//!   ```
//!
//!   Storing the primal and the tangent side by side as one W × 2B matrix
//!   X_i = [h_i | ḣ_i] (and E_i = [ā_i | ǡ_i]) makes each of the three W × W products of a
//!   layer a single GEMM: Y = K_i X_{i−1}, K̄_i += E_i X_{i−1}ᵀ, [μ | β] += K_iᵀ E_i. The
//!   primal forward pass is recomputed rather than kept from the rollout (keeping it would
//!   cost nTh·W values per (sample, step)), which makes the pass about three times the
//!   cost of [`BatchNetwork::value_gradient`], as in docs/method.md's performance model.
//!
//! All buffers live in a [`NetworkWorkspace`] sized once for a maximal number of
//! columns; the passes allocate nothing.

pub mod activation;
pub mod gemm;
pub mod init;

use controller_core::value_net::{Tensor, TensorInfo};
use controller_core::{NetworkError, NetworkShape};
use thiserror::Error;

use activation::{log_cosh_and_tanh, tanh as tanh_only};
use gemm::{gemm, GemmError, MatMut, MatRef};

/// Why a batched network pass could not run.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Error)]
pub enum BatchNetworkError {
    /// The shape is invalid or the parameter vector does not match it.
    // NetworkError's own message starts with "value network:".
    #[error("{0}")]
    Network(NetworkError),
    /// A batch argument has the wrong length.
    #[error("batch argument `{what}` has length {found}, expected {expected}")]
    Dimension {
        /// Which argument.
        what: &'static str,
        /// The length required by the shape and the number of columns.
        expected: usize,
        /// The length passed.
        found: usize,
    },
    /// More columns than the workspace was built for.
    #[error("batch of {columns} columns exceeds the workspace capacity of {capacity}")]
    Capacity {
        /// Columns requested.
        columns: usize,
        /// Columns the workspace holds.
        capacity: usize,
    },
    /// The workspace was built for another shape.
    #[error("the workspace was built for another network shape")]
    WorkspaceShape,
    /// An internal matrix view did not fit (a bug: the sizes are derived from the shape).
    #[error("internal matrix product: {0}")]
    Gemm(#[from] GemmError),
}

impl From<NetworkError> for BatchNetworkError {
    fn from(e: NetworkError) -> Self {
        Self::Network(e)
    }
}

fn check_len(what: &'static str, x: &[f64], expected: usize) -> Result<(), BatchNetworkError> {
    if x.len() == expected {
        Ok(())
    } else {
        Err(BatchNetworkError::Dimension {
            what,
            expected,
            found: x.len(),
        })
    }
}

/// Offsets of every tensor in the flat parameter vector, taken from
/// [`NetworkShape::tensors`] (the one definition of the parameter order).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamLayout {
    shape: NetworkShape,
    count: usize,
    /// `TensorInfo` of K_l and b_l for l = 0 … nTh−1.
    layers: Vec<(TensorInfo, TensorInfo)>,
    w: TensorInfo,
    a: TensorInfo,
    c: TensorInfo,
    b: TensorInfo,
}

impl ParamLayout {
    /// The layout of `shape`; fails if the shape is invalid.
    pub fn new(shape: NetworkShape) -> Result<Self, BatchNetworkError> {
        let count = shape.param_count().ok_or(NetworkError::InvalidShape)?;
        let mut layers = Vec::with_capacity(shape.depth);
        let (mut w, mut a, mut c, mut b) = (None, None, None, None);
        let mut pending_k = None;
        for info in shape.tensors()? {
            match info.name {
                Tensor::K(_) => pending_k = Some(info),
                Tensor::Bias(_) => {
                    let k = pending_k.take().ok_or(NetworkError::InvalidShape)?;
                    layers.push((k, info));
                }
                Tensor::W => w = Some(info),
                Tensor::A => a = Some(info),
                Tensor::C => c = Some(info),
                Tensor::B => b = Some(info),
            }
        }
        let missing = || BatchNetworkError::Network(NetworkError::InvalidShape);
        if layers.len() != shape.depth {
            return Err(missing());
        }
        Ok(Self {
            shape,
            count,
            layers,
            w: w.ok_or_else(missing)?,
            a: a.ok_or_else(missing)?,
            c: c.ok_or_else(missing)?,
            b: b.ok_or_else(missing)?,
        })
    }

    /// The shape.
    pub fn shape(&self) -> NetworkShape {
        self.shape
    }

    /// Total number of parameters.
    pub fn param_count(&self) -> usize {
        self.count
    }

    /// Every tensor in parameter order (name, shape, offset).
    pub fn tensors(&self) -> Vec<TensorInfo> {
        let mut v: Vec<TensorInfo> = self.layers.iter().flat_map(|&(k, b)| [k, b]).collect();
        v.extend([self.w, self.a, self.c, self.b]);
        v
    }
}

/// Borrowed parameter slices of one residual layer.
#[derive(Clone, Copy, Debug)]
struct Layer<'a> {
    k: &'a [f64],
    bias: &'a [f64],
}

/// The value network over a borrowed flat parameter vector, evaluated on batches.
#[derive(Clone, Debug)]
pub struct BatchNetwork<'a> {
    layout: ParamLayout,
    layers: Vec<Layer<'a>>,
    w: &'a [f64],
    a: &'a [f64],
    c: &'a [f64],
    b: f64,
}

/// Scratch for the batched passes, sized once for a shape and a maximal number of
/// columns. One per worker (chunk); reused across calls.
#[derive(Clone, Debug)]
pub struct NetworkWorkspace {
    shape: NetworkShape,
    capacity: usize,
    // Gradient pass.
    s: Vec<f64>,
    pre: Vec<f64>,
    h: Vec<f64>,
    tanh: Vec<Vec<f64>>,
    g: Vec<f64>,
    u: Vec<f64>,
    as_: Vec<f64>,
    grad_s: Vec<f64>,
    // Second-order pass.
    sv: Vec<f64>,
    x: Vec<Vec<f64>>,
    sig2: Vec<Vec<f64>>,
    adot: Vec<Vec<f64>>,
    y: Vec<f64>,
    e: Vec<f64>,
    gbar: Vec<f64>,
    asv: Vec<f64>,
    sbar: Vec<f64>,
}

impl NetworkWorkspace {
    /// Buffers for up to `capacity` columns of a network of shape `shape`.
    pub fn new(shape: NetworkShape, capacity: usize) -> Result<Self, BatchNetworkError> {
        shape.validate()?;
        let (d, w, r, depth) = (shape.input_dim, shape.width, shape.rank, shape.depth);
        let b = capacity;
        let z = |len: usize| vec![0.0; len];
        Ok(Self {
            shape,
            capacity,
            s: z(d * b),
            pre: z(w * b),
            h: z(w * b),
            tanh: (0..depth).map(|_| z(w * b)).collect(),
            g: z(w * b),
            u: z(w * b),
            as_: z(r * b),
            grad_s: z(d * b),
            sv: z(2 * d * b),
            x: (0..depth).map(|_| z(2 * w * b)).collect(),
            sig2: (0..depth).map(|_| z(w * b)).collect(),
            adot: (0..depth).map(|_| z(w * b)).collect(),
            y: z(2 * w * b),
            e: z(2 * w * b),
            gbar: z(2 * w * b),
            asv: z(2 * r * b),
            sbar: z(d * b),
        })
    }

    /// The number of columns the workspace holds.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// Bytes held by the buffers (for memory reports).
    pub fn bytes(&self) -> usize {
        let flat = [
            &self.s,
            &self.pre,
            &self.h,
            &self.g,
            &self.u,
            &self.as_,
            &self.grad_s,
            &self.sv,
            &self.y,
            &self.e,
            &self.gbar,
            &self.asv,
            &self.sbar,
        ];
        let nested = [&self.tanh, &self.x, &self.sig2, &self.adot];
        let elements: usize = flat.iter().map(|v| v.len()).sum::<usize>()
            + nested
                .iter()
                .flat_map(|vs| vs.iter())
                .map(|v| v.len())
                .sum::<usize>();
        elements * std::mem::size_of::<f64>()
    }
}

/// Outputs of [`BatchNetwork::value_gradient`] for B columns.
#[derive(Debug)]
pub struct GradientOutput<'o> {
    /// ∇_zφ, n × B column-major (column b at `b·n .. (b+1)·n`).
    pub grad_z: &'o mut [f64],
    /// ∂_tφ, length B.
    pub time_derivative: &'o mut [f64],
    /// φ, length B, if wanted (the rollout does not need it; without it the last
    /// layer's σ is not evaluated).
    pub value: Option<&'o mut [f64]>,
}

impl<'a> BatchNetwork<'a> {
    /// Wraps `params` (in the order of [`NetworkShape`]) for batched evaluation.
    ///
    /// Errors: an invalid shape, a parameter vector of the wrong length, or a non-finite
    /// parameter (checked once here so that the passes need not).
    pub fn new(shape: NetworkShape, params: &'a [f64]) -> Result<Self, BatchNetworkError> {
        let layout = ParamLayout::new(shape)?;
        if params.len() != layout.count {
            return Err(NetworkError::ParameterCount {
                expected: layout.count,
                found: params.len(),
            }
            .into());
        }
        if !params.iter().all(|x| x.is_finite()) {
            return Err(NetworkError::NonFinite.into());
        }
        let slice = |info: &TensorInfo| params.get(info.range()).ok_or(NetworkError::InvalidShape);
        let layers = layout
            .layers
            .iter()
            .map(|(k, b)| {
                Ok(Layer {
                    k: slice(k)?,
                    bias: slice(b)?,
                })
            })
            .collect::<Result<Vec<_>, NetworkError>>()?;
        let w = slice(&layout.w)?;
        let a = slice(&layout.a)?;
        let c = slice(&layout.c)?;
        let b = *slice(&layout.b)?
            .first()
            .ok_or(NetworkError::InvalidShape)?;
        Ok(Self {
            layout,
            layers,
            w,
            a,
            c,
            b,
        })
    }

    /// The shape.
    pub fn shape(&self) -> NetworkShape {
        self.layout.shape
    }

    /// The parameter layout.
    pub fn layout(&self) -> &ParamLayout {
        &self.layout
    }

    fn dims(&self) -> (usize, usize, usize, usize) {
        let s = self.layout.shape;
        (s.state_dim(), s.input_dim, s.width, s.rank)
    }

    /// γ = 1/(nTh − 1), the weight of every residual branch.
    fn step(&self) -> f64 {
        1.0 / (self.layout.shape.depth.saturating_sub(1).max(1)) as f64
    }

    /// Checks the workspace and returns the number of columns B.
    fn columns(
        &self,
        times: &[f64],
        states: &[f64],
        ws: &NetworkWorkspace,
    ) -> Result<usize, BatchNetworkError> {
        if ws.shape != self.layout.shape {
            return Err(BatchNetworkError::WorkspaceShape);
        }
        let n = self.layout.shape.state_dim();
        let cols = times.len();
        check_len("states", states, n * cols)?;
        if cols > ws.capacity {
            return Err(BatchNetworkError::Capacity {
                columns: cols,
                capacity: ws.capacity,
            });
        }
        Ok(cols)
    }

    /// ∇_zφ, ∂_tφ and φ at the B points (t_b, z_b).
    ///
    /// `times` has length B, `states` is n × B column-major; the outputs are overwritten.
    /// Non-finite inputs give non-finite outputs (not checked, for speed).
    pub fn value_gradient(
        &self,
        times: &[f64],
        states: &[f64],
        ws: &mut NetworkWorkspace,
        out: GradientOutput<'_>,
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (n, d, w, r) = self.dims();
        check_len("grad_z", out.grad_z, n * cols)?;
        check_len("time_derivative", out.time_derivative, cols)?;
        if let Some(v) = &out.value {
            check_len("value", v, cols)?;
        }
        let depth = self.layers.len();
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);

        let s = &mut ws.s[..db];
        fill_inputs(s, times, states, n);
        let s = &ws.s[..db];
        let pre = &mut ws.pre[..wb];
        let h = &mut ws.h[..wb];

        // Forward, keeping tanh(a_i) for the reverse pass.
        for (l, (layer, tanh)) in self.layers.iter().zip(ws.tanh.iter_mut()).enumerate() {
            let tanh = &mut tanh[..wb];
            if l == 0 {
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, d)?,
                    MatRef::col_major(s, d, cols)?,
                    0.0,
                    MatMut::col_major(pre, w, cols)?,
                )?;
            } else {
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?,
                    MatRef::col_major(h, w, cols)?,
                    0.0,
                    MatMut::col_major(pre, w, cols)?,
                )?;
            }
            let pre_cols = pre.chunks_exact(w);
            let h_cols = h.chunks_exact_mut(w);
            let tanh_cols = tanh.chunks_exact_mut(w);
            if l == 0 && (depth > 1 || out.value.is_some()) {
                for ((pc, hc), tc) in pre_cols.zip(h_cols).zip(tanh_cols) {
                    for (((&p, hj), tj), &bj) in pc.iter().zip(hc).zip(tc).zip(layer.bias) {
                        (*hj, *tj) = log_cosh_and_tanh(p + bj);
                    }
                }
            } else if l + 1 < depth || out.value.is_some() {
                for ((pc, hc), tc) in pre_cols.zip(h_cols).zip(tanh_cols) {
                    for (((&p, hj), tj), &bj) in pc.iter().zip(hc).zip(tc).zip(layer.bias) {
                        let (sigma, tau) = log_cosh_and_tanh(p + bj);
                        *tj = tau;
                        *hj += gamma * sigma;
                    }
                }
            } else {
                // The last layer's σ only enters φ.
                for (pc, tc) in pre_cols.zip(tanh_cols) {
                    for ((&p, tj), &bj) in pc.iter().zip(tc).zip(layer.bias) {
                        *tj = tanh_only(p + bj);
                    }
                }
            }
        }

        // Head: φ = wᵀh + ½‖As‖² + cᵀs + b.
        let as_ = &mut ws.as_[..rb];
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?,
            MatRef::col_major(s, d, cols)?,
            0.0,
            MatMut::col_major(as_, r, cols)?,
        )?;
        if let Some(value) = out.value {
            for (((v, hc), ac), sc) in value
                .iter_mut()
                .zip(h.chunks_exact(w))
                .zip(as_.chunks_exact(r))
                .zip(s.chunks_exact(d))
            {
                *v = dot(self.w, hc) + 0.5 * dot(ac, ac) + dot(self.c, sc) + self.b;
            }
        }

        // Reverse: g_L = w, g_{i−1} = g_i + γ K_iᵀ(tanh(a_i) ⊙ g_i).
        let g = &mut ws.g[..wb];
        let u = &mut ws.u[..wb];
        for gc in g.chunks_exact_mut(w) {
            gc.copy_from_slice(self.w);
        }
        for (l, (layer, tanh)) in self.layers.iter().zip(&ws.tanh).enumerate().rev() {
            let scale = if l == 0 { 1.0 } else { gamma };
            for ((uj, &gj), &tj) in u.iter_mut().zip(g.iter()).zip(&tanh[..wb]) {
                *uj = scale * tj * gj;
            }
            if l > 0 {
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?.t(),
                    MatRef::col_major(u, w, cols)?,
                    1.0,
                    MatMut::col_major(g, w, cols)?,
                )?;
            }
        }
        // ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s).
        let grad_s = &mut ws.grad_s[..db];
        for gc in grad_s.chunks_exact_mut(d) {
            gc.copy_from_slice(self.c);
        }
        let k0 = self.layers.first().ok_or(NetworkError::InvalidShape)?.k;
        gemm(
            1.0,
            MatRef::row_major(k0, w, d)?.t(),
            MatRef::col_major(u, w, cols)?,
            1.0,
            MatMut::col_major(grad_s, d, cols)?,
        )?;
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?.t(),
            MatRef::col_major(as_, r, cols)?,
            1.0,
            MatMut::col_major(grad_s, d, cols)?,
        )?;
        for ((gs, gz), td) in grad_s
            .chunks_exact(d)
            .zip(out.grad_z.chunks_exact_mut(n))
            .zip(out.time_derivative.iter_mut())
        {
            let (z_part, t_part) = gs.split_at(n);
            gz.copy_from_slice(z_part);
            *td = t_part.first().copied().unwrap_or(0.0);
        }
        Ok(())
    }

    /// The second-order pass: for cotangents p̄_b (n × B column-major), adds
    /// ∇_θ Σ_b ⟨p̄_b, ∇_zφ(t_b, z_b)⟩ to `param_grad` (same layout as the parameters) and
    /// writes ∇_z⟨p̄_b, ∇_zφ(t_b, z_b)⟩ = ∇²_zzφ(t_b, z_b)·p̄_b into `hvp` (n × B,
    /// overwritten). See the module documentation for the derivation.
    pub fn second_order(
        &self,
        times: &[f64],
        states: &[f64],
        cotangents: &[f64],
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
        hvp: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        self.second_order_with_time(times, states, cotangents, None, ws, param_grad, hvp)
    }

    /// [`BatchNetwork::second_order`] with a cotangent on ∂_tφ too: with v_b = (p̄_b, τ_b),
    /// adds ∇_θ Σ_b ⟨v_b, ∇_sφ(t_b, z_b)⟩ = ∇_θ Σ_b (⟨p̄_b, ∇_zφ⟩ + τ_b ∂_tφ) to
    /// `param_grad` and writes its z-gradient ∇²_zzφ·p̄_b + τ_b ∇_z∂_tφ into `hvp`. The
    /// derivation in the module documentation holds for any v; `None` is τ = 0. The
    /// HJB-residual penalty uses it (`engine::penalty`).
    #[allow(clippy::too_many_arguments)]
    pub fn second_order_with_time(
        &self,
        times: &[f64],
        states: &[f64],
        cotangents: &[f64],
        time_cotangents: Option<&[f64]>,
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
        hvp: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (n, d, w, r) = self.dims();
        check_len("cotangents", cotangents, n * cols)?;
        if let Some(tc) = time_cotangents {
            check_len("time_cotangents", tc, cols)?;
        }
        check_len("hvp", hvp, n * cols)?;
        check_len("param_grad", param_grad, self.layout.count)?;
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);
        let depth = self.layers.len();

        // SV = [S | V], d × 2B: S = (z_b, t_b), V = (p̄_b, τ_b).
        let sv = &mut ws.sv[..2 * db];
        {
            let (s, v) = sv.split_at_mut(db);
            fill_inputs(s, times, states, n);
            for (b, (vc, pc)) in v
                .chunks_exact_mut(d)
                .zip(cotangents.chunks_exact(n))
                .enumerate()
            {
                let (vz, vt) = vc.split_at_mut(n);
                vz.copy_from_slice(pc);
                let tau = time_cotangents.and_then(|tc| tc.get(b)).copied();
                vt.fill(tau.unwrap_or(0.0));
            }
        }
        let sv = &ws.sv[..2 * db];

        // Forward, primal and tangent together: Y = K_i X_{i−1}.
        let y = &mut ws.y[..2 * wb];
        for l in 0..depth {
            let layer = self.layers[l];
            let (x_prev, x_rest) = ws.x.split_at_mut(l);
            let x = &mut x_rest[0][..2 * wb];
            if l == 0 {
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, d)?,
                    MatRef::col_major(sv, d, 2 * cols)?,
                    0.0,
                    MatMut::col_major(y, w, 2 * cols)?,
                )?;
            } else {
                let xp = &x_prev[l - 1][..2 * wb];
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?,
                    MatRef::col_major(xp, w, 2 * cols)?,
                    0.0,
                    MatMut::col_major(y, w, 2 * cols)?,
                )?;
                x.copy_from_slice(xp);
            }
            let (y_p, y_t) = y.split_at(wb);
            let (x_p, x_t) = x.split_at_mut(wb);
            let tanh = &mut ws.tanh[l][..wb];
            let sig2 = &mut ws.sig2[l][..wb];
            let adot = &mut ws.adot[l][..wb];
            adot.copy_from_slice(y_t);
            let scale = if l == 0 { 1.0 } else { gamma };
            let last = l + 1 == depth;
            for (((((yc, xpc), xtc), tc), s2c), adc) in y_p
                .chunks_exact(w)
                .zip(x_p.chunks_exact_mut(w))
                .zip(x_t.chunks_exact_mut(w))
                .zip(tanh.chunks_exact_mut(w))
                .zip(sig2.chunks_exact_mut(w))
                .zip(adot.chunks_exact(w))
            {
                for ((((((&yj, xpj), xtj), tj), s2j), &adj), &bj) in yc
                    .iter()
                    .zip(xpc)
                    .zip(xtc)
                    .zip(tc)
                    .zip(s2c)
                    .zip(adc)
                    .zip(layer.bias)
                {
                    let a = yj + bj;
                    // h_L (the last layer's primal) is never used: ψ needs only ḣ_L.
                    let (sigma, tau) = if last {
                        (0.0, tanh_only(a))
                    } else {
                        log_cosh_and_tanh(a)
                    };
                    *tj = tau;
                    // σ'' = 1 − tanh²: one transcendental fewer than
                    // `log_cosh_second_derivative`; the absolute error (≤ 2⁻⁵²) is all
                    // a gradient needs (the lost relative accuracy is where σ'' ≈ 0).
                    *s2j = 1.0 - tau * tau;
                    if l == 0 {
                        *xpj = sigma;
                        *xtj = tau * adj;
                    } else {
                        *xpj += scale * sigma;
                        *xtj += scale * tau * adj;
                    }
                }
            }
        }

        let lay = &self.layout;
        // Head: w̄ = Σ ḣ_L; Ā += (A v) sᵀ + (A s) vᵀ; c̄ += Σ v; s̄ = Aᵀ(A v).
        {
            let x_last = &ws.x[depth - 1][..2 * wb];
            let (_, hdot) = x_last.split_at(wb);
            let wbar = &mut param_grad[lay.w.range()];
            for hc in hdot.chunks_exact(w) {
                for (gw, &x) in wbar.iter_mut().zip(hc) {
                    *gw += x;
                }
            }
        }
        let asv = &mut ws.asv[..2 * rb];
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?,
            MatRef::col_major(sv, d, 2 * cols)?,
            0.0,
            MatMut::col_major(asv, r, 2 * cols)?,
        )?;
        let (as_, av) = asv.split_at(rb);
        let (s, v) = sv.split_at(db);
        {
            let abar = &mut param_grad[lay.a.range()];
            gemm(
                1.0,
                MatRef::col_major(av, r, cols)?,
                MatRef::col_major(s, d, cols)?.t(),
                1.0,
                MatMut::row_major(abar, r, d)?,
            )?;
            gemm(
                1.0,
                MatRef::col_major(as_, r, cols)?,
                MatRef::col_major(v, d, cols)?.t(),
                1.0,
                MatMut::row_major(abar, r, d)?,
            )?;
        }
        {
            let cbar = &mut param_grad[lay.c.range()];
            for vc in v.chunks_exact(d) {
                for (gc, &x) in cbar.iter_mut().zip(vc) {
                    *gc += x;
                }
            }
        }
        let sbar = &mut ws.sbar[..db];
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?.t(),
            MatRef::col_major(av, r, cols)?,
            0.0,
            MatMut::col_major(sbar, d, cols)?,
        )?;

        // Reverse through the layers. G = [μ | β], starting at μ_L = 0, β_L = w.
        let gbar = &mut ws.gbar[..2 * wb];
        {
            let (mu, beta) = gbar.split_at_mut(wb);
            mu.fill(0.0);
            for bc in beta.chunks_exact_mut(w) {
                bc.copy_from_slice(self.w);
            }
        }
        let e = &mut ws.e[..2 * wb];
        for l in (0..depth).rev() {
            let layer = self.layers[l];
            let scale = if l == 0 { 1.0 } else { gamma };
            {
                let (mu, beta) = gbar.split_at(wb);
                let (e_a, e_adot) = e.split_at_mut(wb);
                let tanh = &ws.tanh[l][..wb];
                let sig2 = &ws.sig2[l][..wb];
                let adot = &ws.adot[l][..wb];
                for ((((((ea, ead), &m), &b), &t), &s2), &ad) in e_a
                    .iter_mut()
                    .zip(e_adot.iter_mut())
                    .zip(mu)
                    .zip(beta)
                    .zip(tanh)
                    .zip(sig2)
                    .zip(adot)
                {
                    *ead = scale * t * b;
                    *ea = scale * (t * m + s2 * ad * b);
                }
            }
            let (kinfo, binfo) = lay.layers[l];
            // b̄_l += Σ_b ā_l.
            {
                let bbar = &mut param_grad[binfo.range()];
                for ec in e[..wb].chunks_exact(w) {
                    for (gb, &x) in bbar.iter_mut().zip(ec) {
                        *gb += x;
                    }
                }
            }
            if l == 0 {
                // K̄₀ += E₀ [S | V]ᵀ,  s̄ += K₀ᵀ ā₀.
                gemm(
                    1.0,
                    MatRef::col_major(e, w, 2 * cols)?,
                    MatRef::col_major(sv, d, 2 * cols)?.t(),
                    1.0,
                    MatMut::row_major(&mut param_grad[kinfo.range()], w, d)?,
                )?;
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, d)?.t(),
                    MatRef::col_major(&e[..wb], w, cols)?,
                    1.0,
                    MatMut::col_major(sbar, d, cols)?,
                )?;
            } else {
                // K̄_l += E_l X_{l−1}ᵀ,  [μ | β] += K_lᵀ E_l.
                let xp = &ws.x[l - 1][..2 * wb];
                gemm(
                    1.0,
                    MatRef::col_major(e, w, 2 * cols)?,
                    MatRef::col_major(xp, w, 2 * cols)?.t(),
                    1.0,
                    MatMut::row_major(&mut param_grad[kinfo.range()], w, w)?,
                )?;
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?.t(),
                    MatRef::col_major(e, w, 2 * cols)?,
                    1.0,
                    MatMut::col_major(gbar, w, 2 * cols)?,
                )?;
            }
        }
        for (sc, hc) in sbar.chunks_exact(d).zip(hvp.chunks_exact_mut(n)) {
            hc.copy_from_slice(&sc[..n]);
        }
        Ok(())
    }
}

impl BatchNetwork<'_> {
    /// The parameter gradient of the value itself: adds ∇_θ Σ_b c_b φ_θ(t_b, z_b) to
    /// `param_grad` for weights c_b (length B). The terminal-value penalty uses it
    /// (`engine::penalty`). Plain reverse mode, with g_i = ∂φ/∂h_i:
    ///
    /// ```text
    /// w̄ = Σ c h_L,   Ā = Σ c (A s) sᵀ,   c̄ = Σ c s,   b̄ = Σ c
    /// g_L = c w;  for i = L … 1:  ā_i = γ tanh(a_i) ⊙ g_i,  K̄_i += ā_i h_{i−1}ᵀ,
    ///                             b̄_i += ā_i,  g_{i−1} = g_i + K_iᵀ ā_i
    /// ā₀ = tanh(a₀) ⊙ g₀,   K̄₀ += ā₀ sᵀ,   b̄₀ += ā₀
    /// ```
    pub fn value_parameter_gradient(
        &self,
        times: &[f64],
        states: &[f64],
        weights: &[f64],
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (n, d, w, r) = self.dims();
        check_len("weights", weights, cols)?;
        check_len("param_grad", param_grad, self.layout.count)?;
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);
        let depth = self.layers.len();
        let lay = &self.layout;

        let s = &mut ws.s[..db];
        fill_inputs(s, times, states, n);
        let s = &ws.s[..db];
        // Forward, keeping every layer's output h_l (in the first half of ws.x[l]) and
        // tanh(a_l).
        let pre = &mut ws.pre[..wb];
        for l in 0..depth {
            let layer = self.layers[l];
            let (x_prev, x_rest) = ws.x.split_at_mut(l);
            let h = &mut x_rest[0][..wb];
            if l == 0 {
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, d)?,
                    MatRef::col_major(s, d, cols)?,
                    0.0,
                    MatMut::col_major(pre, w, cols)?,
                )?;
            } else {
                let hp = &x_prev[l - 1][..wb];
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?,
                    MatRef::col_major(hp, w, cols)?,
                    0.0,
                    MatMut::col_major(pre, w, cols)?,
                )?;
                h.copy_from_slice(hp);
            }
            let tanh = &mut ws.tanh[l][..wb];
            for ((pc, hc), tc) in pre
                .chunks_exact(w)
                .zip(h.chunks_exact_mut(w))
                .zip(tanh.chunks_exact_mut(w))
            {
                for (((&p, hj), tj), &bj) in pc.iter().zip(hc).zip(tc).zip(layer.bias) {
                    let (sigma, tau) = log_cosh_and_tanh(p + bj);
                    *tj = tau;
                    if l == 0 {
                        *hj = sigma;
                    } else {
                        *hj += gamma * sigma;
                    }
                }
            }
        }

        // Head.
        let as_ = &mut ws.as_[..rb];
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?,
            MatRef::col_major(s, d, cols)?,
            0.0,
            MatMut::col_major(as_, r, cols)?,
        )?;
        {
            let h_last = &ws.x[depth - 1][..wb];
            let wbar = &mut param_grad[lay.w.range()];
            for (hc, &cb) in h_last.chunks_exact(w).zip(weights) {
                for (gw, &x) in wbar.iter_mut().zip(hc) {
                    *gw += cb * x;
                }
            }
        }
        {
            let abar = &mut param_grad[lay.a.range()];
            for ((ac, sc), &cb) in as_.chunks_exact(r).zip(s.chunks_exact(d)).zip(weights) {
                for (row, &ai) in abar.chunks_exact_mut(d).zip(ac) {
                    for (ga, &sj) in row.iter_mut().zip(sc) {
                        *ga += cb * ai * sj;
                    }
                }
            }
        }
        {
            let cbar = &mut param_grad[lay.c.range()];
            for (sc, &cb) in s.chunks_exact(d).zip(weights) {
                for (gc, &x) in cbar.iter_mut().zip(sc) {
                    *gc += cb * x;
                }
            }
        }
        if let Some(bbar) = param_grad
            .get_mut(lay.b.range())
            .and_then(|b| b.first_mut())
        {
            *bbar += weights.iter().sum::<f64>();
        }

        // Reverse: g_L = c w.
        let g = &mut ws.g[..wb];
        let u = &mut ws.u[..wb];
        for (gc, &cb) in g.chunks_exact_mut(w).zip(weights) {
            for (gj, &wj) in gc.iter_mut().zip(self.w) {
                *gj = cb * wj;
            }
        }
        for l in (0..depth).rev() {
            let layer = self.layers[l];
            let scale = if l == 0 { 1.0 } else { gamma };
            for ((uj, &gj), &tj) in u.iter_mut().zip(g.iter()).zip(&ws.tanh[l][..wb]) {
                *uj = scale * tj * gj;
            }
            let (kinfo, binfo) = lay.layers[l];
            {
                let bbar = &mut param_grad[binfo.range()];
                for uc in u.chunks_exact(w) {
                    for (gb, &x) in bbar.iter_mut().zip(uc) {
                        *gb += x;
                    }
                }
            }
            if l == 0 {
                gemm(
                    1.0,
                    MatRef::col_major(u, w, cols)?,
                    MatRef::col_major(s, d, cols)?.t(),
                    1.0,
                    MatMut::row_major(&mut param_grad[kinfo.range()], w, d)?,
                )?;
            } else {
                let hp = &ws.x[l - 1][..wb];
                gemm(
                    1.0,
                    MatRef::col_major(u, w, cols)?,
                    MatRef::col_major(hp, w, cols)?.t(),
                    1.0,
                    MatMut::row_major(&mut param_grad[kinfo.range()], w, w)?,
                )?;
                gemm(
                    1.0,
                    MatRef::row_major(layer.k, w, w)?.t(),
                    MatRef::col_major(u, w, cols)?,
                    1.0,
                    MatMut::col_major(g, w, cols)?,
                )?;
            }
        }
        Ok(())
    }
}

/// Writes s_b = (z_b, t_b) into the columns of `s` (d × B).
fn fill_inputs(s: &mut [f64], times: &[f64], states: &[f64], n: usize) {
    let d = n + 1;
    for ((sc, zc), &t) in s.chunks_exact_mut(d).zip(states.chunks_exact(n)).zip(times) {
        let (sz, st) = sc.split_at_mut(n);
        sz.copy_from_slice(zc);
        st.fill(t);
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod tests;

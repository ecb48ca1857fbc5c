//! Batched passes of the value network, for training: f64 throughout, or with the
//! W-sized products in f32 ([`precision`](mod@precision), the training presets' choice).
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
//! # The passes, one file each
//!
//! * [`BatchNetwork::value_gradient`] (`gradient.rs`) — ∇_zφ, ∂_tφ and φ for every column (the
//!   rollout's p_k = ∇_zφ(t_k, z_k)); by hand-written reverse mode:
//!
//!   ```text
//!   g_L = w;   g_{i−1} = g_i + γ K_iᵀ(tanh(a_i) ⊙ g_i)   (i = L … 1)
//!   ∇_sφ = K₀ᵀ(tanh(a₀) ⊙ g₀) + AᵀA s + c
//!   ```
//!
//! * [`BatchNetwork::second_order`] (`second_order.rs`) — for cotangents p̄_b, the gradient of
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
//! * [`BatchNetwork::value_parameter_gradient`] (`parameter_gradient.rs`) — ∇_θ Σ_b c_b φ
//!   for weights c_b, plain reverse mode (the terminal-value penalty).
//!
//! The three share the per-layer products, which live here so that each pass reads as
//! its equations: `layer_product` (K_l X_{l−1}),
//! `add_weight_gradient` (K̄_l += E X_{l−1}ᵀ),
//! `add_input_cotangent` (X̄_{l−1} += K_lᵀ E) and `add_column_sums`
//! (b̄_l += Σ_b ā_l), and `head_product` (A s of the quadratic term). X_{−1} is the
//! input s (d rows); every other X_l has W rows.
//!
//! With [`Precision::F32`] the three W-sized helpers (`layer_product`,
//! `add_weight_gradient`, `add_input_cotangent`) run their product in f32 on the
//! network's rounded copy of K_l (`precision.rs`); the passes themselves do not change.
//!
//! All buffers live in a [`NetworkWorkspace`] (`workspace.rs`) sized once for a maximal
//! number of columns; the passes allocate nothing. The parameter order is
//! [`ParamLayout`] (`layout.rs`).

pub mod activation;
mod error;
pub mod gemm;
mod gradient;
pub mod init;
mod layout;
mod parameter_gradient;
pub mod precision;
mod second_order;
pub mod time_scale;
mod workspace;

use controller_core::value_net::shared;
#[cfg(test)]
use controller_core::value_net::Tensor;
use controller_core::value_net::TensorInfo;
use controller_core::{NetworkError, NetworkShape, Problem};

use gemm::{gemm, MatMut, MatRef};

use error::check_len;
pub use error::BatchNetworkError;
pub use layout::ParamLayout;
pub use precision::Precision;
use precision::{product, Dense, Operand, SingleScratch, SingleWeights, Update};
pub use time_scale::TimeScale;
pub use workspace::NetworkWorkspace;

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
    /// The layer matrices in f32 for [`Precision::F32`] and [`Precision::F32Act`];
    /// `None` for f64 passes.
    single: Option<SingleWeights>,
    /// σ and tanh in f32 ([`Precision::F32Act`]).
    single_activations: bool,
    /// The blocks the network is shared over (`None`: one network over the whole
    /// state).
    blocks: Option<Blocks>,
}

/// The blocks of a problem that one network is shared over
/// (`controller_core::value_net::shared`): φ(t, z) = Σ_k ψ_θ(t, z_k − o_k).
///
/// Every pass then runs ψ on K block columns per state, column b·K + k holding
/// (z_k − o_k, t_b) of state b. Since the blocks are contiguous in z, the n × B
/// column-major states, gradients and cotangents are already the n_b × KB block columns;
/// only the inputs s (shifted), the per-state scalars ∂_tφ and φ (summed over the
/// blocks, in order k = 0, 1, …) and the per-state weights and time cotangents
/// (repeated for each block) differ from the network over the whole state.
#[derive(Clone, Debug, PartialEq)]
pub struct Blocks {
    count: usize,
    /// o_k for k = 0 … K − 1, n_b each.
    offsets: Vec<f64>,
}

impl Blocks {
    /// The blocks that a network of `shape` is shared over for `problem`: `None` for an
    /// input dimension of n + 1, the problem's K blocks and their offsets for n/K + 1.
    ///
    /// Errors: any other input dimension (the network does not fit the problem).
    pub fn of<P: Problem<f64> + ?Sized>(
        shape: NetworkShape,
        problem: &P,
    ) -> Result<Option<Self>, BatchNetworkError> {
        let count = shared::blocks_for(&shape, problem)?;
        if count == 1 {
            return Ok(None);
        }
        let nb = shape.state_dim();
        let mut offsets = vec![0.0; count * nb];
        for (k, o) in offsets.chunks_exact_mut(nb).enumerate() {
            problem
                .block_offset(k, o)
                .map_err(|_| NetworkError::InvalidShape)?;
        }
        Ok(Some(Self { count, offsets }))
    }

    /// K, the number of blocks.
    pub fn count(&self) -> usize {
        self.count
    }
}

impl<'a> BatchNetwork<'a> {
    /// Wraps `params` (in the order of [`NetworkShape`]) for batched evaluation in f64.
    ///
    /// Errors: an invalid shape, a parameter vector of the wrong length, or a non-finite
    /// parameter (checked once here so that the passes need not).
    pub fn new(shape: NetworkShape, params: &'a [f64]) -> Result<Self, BatchNetworkError> {
        Self::with_precision(shape, params, Precision::F64)
    }

    /// [`BatchNetwork::new`] with the products in the given precision
    /// ([`precision`](mod@precision)). Workspaces for it come from
    /// [`BatchNetwork::workspace`].
    pub fn with_precision(
        shape: NetworkShape,
        params: &'a [f64],
        precision: Precision,
    ) -> Result<Self, BatchNetworkError> {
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
        let single = match precision {
            Precision::F64 => None,
            Precision::F32 | Precision::F32Act => Some(SingleWeights::new(
                layers
                    .iter()
                    .zip(&layout.layers)
                    .map(|(l, (k, _))| (l.k, k.cols)),
            )),
        };
        Ok(Self {
            layout,
            layers,
            w,
            a,
            c,
            b,
            single,
            single_activations: precision.single_activations(),
            blocks: None,
        })
    }

    /// The network fitted to `problem`: unchanged when its input dimension is n + 1,
    /// shared over the problem's K blocks when it is n/K + 1 ([`Blocks`]); the passes
    /// then take and return whole states (n × B) as before.
    ///
    /// Errors: an input dimension that is neither.
    pub fn for_problem<P: Problem<f64> + ?Sized>(
        mut self,
        problem: &P,
    ) -> Result<Self, BatchNetworkError> {
        self.blocks = Blocks::of(self.layout.shape, problem)?;
        Ok(self)
    }

    /// The blocks the network is shared over (`None`: the whole state).
    pub fn blocks(&self) -> Option<&Blocks> {
        self.blocks.as_ref()
    }

    /// K: the network columns per state (1 for a network over the whole state, the
    /// number of blocks for a shared one): what a pass's work scales with.
    pub fn columns_per_state(&self) -> usize {
        self.blocks.as_ref().map_or(1, |b| b.count)
    }

    /// The state dimension n the passes take: n_b · K.
    pub fn state_dim(&self) -> usize {
        self.layout.shape.state_dim() * self.columns_per_state()
    }

    /// The precision of the passes' products and activations.
    pub fn precision(&self) -> Precision {
        match (self.single.is_some(), self.single_activations) {
            (false, _) => Precision::F64,
            (true, false) => Precision::F32,
            (true, true) => Precision::F32Act,
        }
    }

    /// A layer's activation ([`activation::activate`]), in f32 for [`Precision::F32Act`].
    fn activate(&self, pre: &mut [f64], bias: &[f64], tanh: &mut [f64]) {
        if self.single_activations {
            activation::single::activate(pre, bias, tanh);
        } else {
            activation::activate(pre, bias, tanh);
        }
    }

    /// tanh of a layer ([`activation::activate_tanh`]), in f32 for [`Precision::F32Act`].
    fn activate_tanh(&self, pre: &[f64], bias: &[f64], tanh: &mut [f64]) {
        if self.single_activations {
            activation::single::activate_tanh(pre, bias, tanh);
        } else {
            activation::activate_tanh(pre, bias, tanh);
        }
    }

    /// A workspace for up to `capacity` columns of this network, with the f32 scratch
    /// when the network's products are f32.
    pub fn workspace(&self, capacity: usize) -> Result<NetworkWorkspace, BatchNetworkError> {
        let (shape, precision) = (self.layout.shape, self.precision());
        match self.columns_per_state() {
            1 => NetworkWorkspace::with_precision(shape, capacity, precision),
            k => NetworkWorkspace::for_blocks(shape, capacity.saturating_mul(k), precision),
        }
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

    /// Checks the workspace and returns the number of network columns: B, or K·B block
    /// columns for a network shared over K blocks.
    fn columns(
        &self,
        times: &[f64],
        states: &[f64],
        ws: &NetworkWorkspace,
    ) -> Result<usize, BatchNetworkError> {
        if ws.shape != self.layout.shape {
            return Err(BatchNetworkError::WorkspaceShape);
        }
        let k = self.columns_per_state();
        if k > 1 && ws.block_time.len() < ws.capacity {
            return Err(BatchNetworkError::WorkspaceShape);
        }
        let n = self.layout.shape.state_dim();
        let cols = times.len() * k;
        check_len("states", states, n * cols)?;
        if cols > ws.capacity {
            return Err(BatchNetworkError::Capacity {
                columns: cols,
                capacity: ws.capacity,
            });
        }
        Ok(cols)
    }

    /// The inner dimension of layer l's product: d for K₀ (its input is s), W after.
    fn input_rows(&self, l: usize) -> usize {
        let (_, d, w, _) = self.dims();
        if l == 0 {
            d
        } else {
            w
        }
    }

    /// K_l as a product operand (W × input_rows(l), row-major), with its f32 copy for
    /// f32 passes.
    fn weights(&self, l: usize) -> Operand<'_> {
        let single = self.single.as_ref().and_then(|s| s.layers.get(l));
        let (w, rows) = (self.layout.shape.width, self.input_rows(l));
        Operand::weights(self.layers[l].k, single, w, rows)
    }

    /// `out ← K_l X` for the layer's input X (input_rows(l) × `cols`), out W × `cols`:
    /// a_l without its bias.
    fn layer_product(
        &self,
        l: usize,
        input: &[f64],
        cols: usize,
        out: &mut [f64],
        scratch: &mut SingleScratch,
    ) -> Result<(), BatchNetworkError> {
        let (w, rows) = (self.layout.shape.width, self.input_rows(l));
        let x = Operand::new(input, Dense::col_major(rows, cols));
        let out_shape = Dense::col_major(w, cols);
        let (k, p) = (self.weights(l), self.precision());
        product(p, k, x, out, out_shape, Update::Overwrite, scratch)
    }

    /// `out ← A X` for inputs X (d × `cols`), out r × `cols`: the A s of the quadratic
    /// term ½‖A s‖² (and A v in the second-order pass).
    fn head_product(
        &self,
        input: &[f64],
        cols: usize,
        out: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        let s = self.layout.shape;
        let (d, r) = (s.input_dim, s.rank);
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?,
            MatRef::col_major(input, d, cols)?,
            0.0,
            MatMut::col_major(out, r, cols)?,
        )?;
        Ok(())
    }

    /// `K̄_l += E Xᵀ` for a cotangent E of a_l (W × `cols`) and the layer's input X
    /// (input_rows(l) × `cols`); `kbar` is K̄_l, row-major like K_l. In f32 the product
    /// is formed in f32 and added to the f64 K̄_l.
    fn add_weight_gradient(
        &self,
        l: usize,
        e: &[f64],
        input: &[f64],
        cols: usize,
        kbar: &mut [f64],
        scratch: &mut SingleScratch,
    ) -> Result<(), BatchNetworkError> {
        let (w, rows) = (self.layout.shape.width, self.input_rows(l));
        let e = Operand::new(e, Dense::col_major(w, cols));
        let x = Operand::new(input, Dense::col_major(rows, cols));
        let kbar_shape = Dense::row_major(w, rows);
        let p = self.precision();
        product(p, e, x.t(), kbar, kbar_shape, Update::Add, scratch)
    }

    /// `X̄ += K_lᵀ E` for a cotangent E of a_l (W × `cols`): the cotangent of the layer's
    /// input X (input_rows(l) × `cols`).
    fn add_input_cotangent(
        &self,
        l: usize,
        e: &[f64],
        cols: usize,
        xbar: &mut [f64],
        scratch: &mut SingleScratch,
    ) -> Result<(), BatchNetworkError> {
        let (w, rows) = (self.layout.shape.width, self.input_rows(l));
        let e = Operand::new(e, Dense::col_major(w, cols));
        let xbar_shape = Dense::col_major(rows, cols);
        let (k, p) = (self.weights(l), self.precision());
        product(p, k.t(), e, xbar, xbar_shape, Update::Add, scratch)
    }
}

/// `acc += Σ_b m_b` over the columns m_b of `m` (each of length `acc.len()`): b̄_l += Σ ā_l,
/// w̄ += Σ ḣ_L, c̄ += Σ v.
fn add_column_sums(acc: &mut [f64], m: &[f64]) {
    for col in m.chunks_exact(acc.len()) {
        for (a, &x) in acc.iter_mut().zip(col) {
            *a += x;
        }
    }
}

impl BatchNetwork<'_> {
    /// Writes the network's input columns into `s` (d × columns): s_b = (z_b, t_b), or
    /// for K blocks the block columns s_{bK+k} = (z_{b,k} − o_k, t_b).
    fn fill_inputs(&self, s: &mut [f64], times: &[f64], states: &[f64]) {
        let n = self.layout.shape.state_dim();
        let d = n + 1;
        let Some(blocks) = &self.blocks else {
            for ((sc, zc), &t) in s.chunks_exact_mut(d).zip(states.chunks_exact(n)).zip(times) {
                let (sz, st) = sc.split_at_mut(n);
                sz.copy_from_slice(zc);
                st.fill(t);
            }
            return;
        };
        let columns = s.chunks_exact_mut(d).zip(states.chunks_exact(n));
        let per_state = times
            .iter()
            .flat_map(|t| std::iter::repeat_n(t, blocks.count));
        let offsets = blocks.offsets.chunks_exact(n).cycle();
        for (((sc, zc), &t), o) in columns.zip(per_state).zip(offsets) {
            let (sz, st) = sc.split_at_mut(n);
            for ((x, &zj), &oj) in sz.iter_mut().zip(zc).zip(o) {
                *x = zj - oj;
            }
            st.fill(t);
        }
    }

    /// The per-state values of per-column scalars `x` (one per column): `x` itself for a
    /// network over the whole state; for K blocks each state's K values repeated
    /// (weights, time cotangents), into `buf`.
    fn per_column<'b>(&self, x: &'b [f64], buf: &'b mut [f64]) -> &'b [f64] {
        let Some(blocks) = &self.blocks else {
            return x;
        };
        let k = blocks.count;
        let buf = &mut buf[..x.len() * k];
        for (chunk, &v) in buf.chunks_exact_mut(k).zip(x) {
            chunk.fill(v);
        }
        buf
    }
}

/// out_b = Σ_k x_{bK+k} over the K block columns of each state, summed in order from
/// the first (so K = 1 copies bit for bit).
fn sum_blocks(x: &[f64], k: usize, out: &mut [f64]) {
    for (o, chunk) in out.iter_mut().zip(x.chunks_exact(k)) {
        let mut it = chunk.iter();
        let first = it.next().copied().unwrap_or(0.0);
        *o = it.fold(first, |acc, &v| acc + v);
    }
}

#[inline]
fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

#[cfg(test)]
mod shared_tests;
#[cfg(test)]
mod tests;

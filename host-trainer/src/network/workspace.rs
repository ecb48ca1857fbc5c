//! The scratch buffers of the batched passes.
//!
//! Per column the gradient pass needs s, a_i, h and the W-vectors tanh(a_i) of every
//! layer, g and u; the second-order pass the d × 2 inputs [s | v], X_i = [h_i | ḣ_i],
//! σ''(a_i), ȧ_i and the W × 2 products Y, E and [μ | β] (the module documentation of
//! [`super`] names them). Everything is allocated once, for a maximal number of columns.

use controller_core::NetworkShape;

use super::error::BatchNetworkError;
use super::precision::{Precision, SingleScratch};

/// Scratch for the batched passes, sized once for a shape and a maximal number of
/// columns. One per worker (chunk); reused across calls.
#[derive(Clone, Debug)]
pub struct NetworkWorkspace {
    pub(super) shape: NetworkShape,
    pub(super) capacity: usize,
    // Gradient pass.
    pub(super) s: Vec<f64>,
    pub(super) pre: Vec<f64>,
    pub(super) h: Vec<f64>,
    pub(super) tanh: Vec<Vec<f64>>,
    pub(super) g: Vec<f64>,
    pub(super) u: Vec<f64>,
    pub(super) as_: Vec<f64>,
    pub(super) grad_s: Vec<f64>,
    // Second-order pass.
    pub(super) sv: Vec<f64>,
    pub(super) x: Vec<Vec<f64>>,
    pub(super) sig2: Vec<Vec<f64>>,
    pub(super) adot: Vec<Vec<f64>>,
    pub(super) y: Vec<f64>,
    pub(super) e: Vec<f64>,
    pub(super) gbar: Vec<f64>,
    pub(super) asv: Vec<f64>,
    pub(super) sbar: Vec<f64>,
    // The f32 operands of `Precision::F32` (empty for f64).
    pub(super) single: SingleScratch,
    // A network shared over blocks: per-block scalars (∂_tψ, ψ, a weight per column)
    // before their sums over the blocks (empty for a network over the whole state).
    pub(super) block_time: Vec<f64>,
    pub(super) block_value: Vec<f64>,
}

impl NetworkWorkspace {
    /// Buffers for up to `capacity` columns of a network of shape `shape` with f64
    /// products.
    pub fn new(shape: NetworkShape, capacity: usize) -> Result<Self, BatchNetworkError> {
        Self::with_precision(shape, capacity, Precision::F64)
    }

    /// Buffers for up to `capacity` columns, with the f32 scratch of [`Precision::F32`]
    /// when asked for (`BatchNetwork::workspace` picks the network's).
    pub fn with_precision(
        shape: NetworkShape,
        capacity: usize,
        precision: Precision,
    ) -> Result<Self, BatchNetworkError> {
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
            single: match precision {
                Precision::F64 => SingleScratch::default(),
                Precision::F32 | Precision::F32Act => SingleScratch::new(d, w, b),
            },
            block_time: Vec::new(),
            block_value: Vec::new(),
        })
    }

    /// [`with_precision`](Self::with_precision) for a network shared over blocks:
    /// `capacity` counts block columns, and the per-block scalars get their buffers.
    pub(super) fn for_blocks(
        shape: NetworkShape,
        capacity: usize,
        precision: Precision,
    ) -> Result<Self, BatchNetworkError> {
        let mut ws = Self::with_precision(shape, capacity, precision)?;
        ws.block_time = vec![0.0; capacity];
        ws.block_value = vec![0.0; capacity];
        Ok(ws)
    }

    /// The number of columns the workspace holds (block columns for a network shared
    /// over blocks: K per state).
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
            &self.block_time,
            &self.block_value,
        ];
        let nested = [&self.tanh, &self.x, &self.sig2, &self.adot];
        let elements: usize = flat.iter().map(|v| v.len()).sum::<usize>()
            + nested
                .iter()
                .flat_map(|vs| vs.iter())
                .map(|v| v.len())
                .sum::<usize>();
        elements * std::mem::size_of::<f64>() + self.single.bytes()
    }
}

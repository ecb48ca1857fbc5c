//! Where every tensor of θ sits in the flat parameter vector.
//!
//! The order is controller-core's ([`NetworkShape::tensors`]): K₀, b₀, …, K_L, b_L, w, A,
//! c, b. [`ParamLayout`] keeps the offsets once so that the passes can address
//! K̄_l, b̄_l, w̄, Ā, c̄ and b̄ in a parameter-gradient buffer of the same layout.

use controller_core::value_net::{Tensor, TensorInfo};
use controller_core::{NetworkError, NetworkShape};

use super::error::BatchNetworkError;

/// Offsets of every tensor in the flat parameter vector, taken from
/// [`NetworkShape::tensors`] (the one definition of the parameter order).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ParamLayout {
    pub(super) shape: NetworkShape,
    pub(super) count: usize,
    /// `TensorInfo` of K_l and b_l for l = 0 … nTh−1.
    pub(super) layers: Vec<(TensorInfo, TensorInfo)>,
    pub(super) w: TensorInfo,
    pub(super) a: TensorInfo,
    pub(super) c: TensorInfo,
    pub(super) b: TensorInfo,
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

//! [`NetworkShape`]: the dimensions of a value network (d, W, nTh, r) and the layout of
//! its flat parameter vector, tensor by tensor ([`Tensor`], [`TensorInfo`],
//! [`Tensors`]).

use core::fmt;

use serde::{Deserialize, Serialize};

use super::error::NetworkError;

/// The dimensions of a value network, and the layout of its flat parameter vector.
///
/// # Parameter order
///
/// The parameters θ are one flat array (the blob's payload, `weights.json`'s `params`,
/// the trainer's θ), the tensors concatenated in this order **without padding**
/// (d = `input_dim`, W = `width`, nTh = `depth`, r = `rank`):
///
/// | position | name | shape (rows × cols) | length | offset |
/// |---|---|---|---|---|
/// | 0 | `K0` | W × d | W·d | 0 |
/// | 1 | `b0` | W | W | W·d |
/// | 2l (l = 1 … nTh−1) | `K{l}` | W × W | W² | W·d + W + (l−1)(W² + W) |
/// | 2l + 1 | `b{l}` | W | W | offset(`K{l}`) + W² |
/// | 2·nTh | `w` | W | W | P₀ := W·d + W + (nTh−1)(W² + W) |
/// | 2·nTh + 1 | `A` | r × d | r·d | P₀ + W |
/// | 2·nTh + 2 | `c` | d | d | P₀ + W + r·d |
/// | 2·nTh + 3 | `b` | 1 | 1 | P₀ + W + r·d + d |
///
/// Total ([`param_count`](Self::param_count)):
/// W·d + W + (nTh−1)(W² + W) + W + r·d + d + 1.
///
/// Matrices are **row-major**: element (i, j) of a matrix with `cols` columns is at
/// `offset + i·cols + j`. Row i of `K0` gives the pre-activation of hidden unit i; column
/// j of `K0` and of `A` multiplies s_j, where s_j = z_j for j < n and s_n = t (time
/// last). `K{l}` maps h_{l−1} to a_l, so it is exactly a PyTorch `nn.Linear(W, W).weight`
/// (out × in). In NumPy: `K0 = theta[0 : W*d].reshape(W, d)` (C order),
/// `b0 = theta[W*d : W*d + W]`, and so on; the names are those printed by
/// [`Tensor`]'s `Display`. [`tensors`](Self::tensors) yields every tensor's name, shape
/// and offset in this order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct NetworkShape {
    /// d = n + 1: the state dimension plus one for the time.
    pub input_dim: usize,
    /// W: the number of units of every hidden layer.
    pub width: usize,
    /// nTh ≥ 1: the number of layers of the residual network (1 opening layer plus
    /// nTh − 1 residual layers).
    pub depth: usize,
    /// r: the number of rows of A in the quadratic term ½ sᵀAᵀA s.
    pub rank: usize,
}

impl NetworkShape {
    /// The paper's architecture for a state of dimension `n`: d = n + 1, width 128,
    /// depth 4, rank min(10, n + 1).
    pub const fn paper(n: usize) -> Self {
        let d = n.saturating_add(1);
        NetworkShape {
            input_dim: d,
            width: 128,
            depth: 4,
            rank: if d < 10 { d } else { 10 },
        }
    }

    /// n = d − 1, the dimension of the state z (0 for an invalid `input_dim` of 0).
    pub const fn state_dim(&self) -> usize {
        self.input_dim.saturating_sub(1)
    }

    /// The number of tensors in the parameter order: 2·nTh + 4 (saturating).
    pub const fn tensor_count(&self) -> usize {
        self.depth.saturating_mul(2).saturating_add(4)
    }

    /// Total number of parameters, W·d + W + (nTh−1)(W² + W) + W + r·d + d + 1, or `None`
    /// when the depth is 0 or the count overflows `usize` (shapes can come from
    /// untrusted blobs).
    pub const fn param_count(&self) -> Option<usize> {
        // `?` is not allowed in const fn; this macro is its stand-in.
        macro_rules! tri {
            ($e:expr) => {
                match $e {
                    Some(v) => v,
                    None => return None,
                }
            };
        }
        let (d, w, r) = (self.input_dim, self.width, self.rank);
        let hidden = tri!(self.depth.checked_sub(1));
        let first = tri!(tri!(w.checked_mul(d)).checked_add(w));
        let layer = tri!(tri!(w.checked_mul(w)).checked_add(w));
        let residual = tri!(hidden.checked_mul(layer));
        let head =
            tri!(tri!(tri!(w.checked_add(tri!(r.checked_mul(d)))).checked_add(d)).checked_add(1));
        tri!(first.checked_add(residual)).checked_add(head)
    }

    /// Checks that the shape can be evaluated: width, depth and rank at least 1, input
    /// dimension at least 2 (n ≥ 1), and a parameter count that fits in `usize`.
    pub const fn validate(&self) -> Result<(), NetworkError> {
        if self.width == 0 || self.depth == 0 || self.rank == 0 || self.input_dim < 2 {
            return Err(NetworkError::InvalidShape);
        }
        match self.param_count() {
            Some(_) => Ok(()),
            None => Err(NetworkError::InvalidShape),
        }
    }

    /// The tensors of the parameter order, with their shapes and offsets, in order.
    ///
    /// Fails with [`NetworkError::InvalidShape`] when [`validate`](Self::validate) does,
    /// so every offset and length yielded fits in `usize`.
    pub fn tensors(&self) -> Result<Tensors, NetworkError> {
        self.validate()?;
        Ok(Tensors {
            shape: *self,
            index: 0,
            offset: 0,
        })
    }

    /// The position, shape and offset of one tensor, or `None` if the shape is invalid or
    /// has no such tensor (e.g. `K(l)` with l ≥ nTh).
    ///
    /// Computed from the shape in constant time, not by walking [`tensors`](Self::tensors):
    /// a shape from an untrusted blob may validate with billions of 1-wide layers, and
    /// a walk to `A` would then take minutes.
    pub fn tensor(&self, name: Tensor) -> Option<TensorInfo> {
        self.validate().ok()?;
        let (d, w, r, depth) = (self.input_dim, self.width, self.rank, self.depth);
        // The validated count fits in usize, so every partial sum below does; checked
        // arithmetic keeps that obviously panic-free.
        let layer = w.checked_mul(w)?.checked_add(w)?;
        let residual_start = w.checked_mul(d)?.checked_add(w)?;
        let layer_start = |l: usize| match l {
            0 => Some(0),
            _ => residual_start.checked_add((l - 1).checked_mul(layer)?),
        };
        let head = layer_start(depth)?;
        let info = |rows, cols, offset| TensorInfo {
            name,
            rows,
            cols,
            offset,
        };
        Some(match name {
            Tensor::K(l) if l < depth => info(w, if l == 0 { d } else { w }, layer_start(l)?),
            Tensor::Bias(l) if l < depth => {
                let cols = if l == 0 { d } else { w };
                info(w, 1, layer_start(l)?.checked_add(w.checked_mul(cols)?)?)
            }
            Tensor::K(_) | Tensor::Bias(_) => return None,
            Tensor::W => info(w, 1, head),
            Tensor::A => info(r, d, head.checked_add(w)?),
            Tensor::C => info(d, 1, head.checked_add(w)?.checked_add(r.checked_mul(d)?)?),
            Tensor::B => info(
                1,
                1,
                head.checked_add(w)?
                    .checked_add(r.checked_mul(d)?)?
                    .checked_add(d)?,
            ),
        })
    }
}

/// The name of one tensor of the parameter order (see [`NetworkShape`]).
///
/// `Display` writes the names used in `weights.json` and the documentation: `K0`, `b0`,
/// `K1`, `b1`, …, `w`, `A`, `c`, `b`.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum Tensor {
    /// K_l, the weight matrix of layer l (W × d for l = 0, W × W otherwise).
    K(usize),
    /// b_l, the bias of layer l (length W).
    Bias(usize),
    /// w, the output weights of the residual network (length W).
    W,
    /// A, the factor of the quadratic term (r × d).
    A,
    /// c, the linear term (length d).
    C,
    /// b, the constant term (a single scalar).
    B,
}

impl fmt::Display for Tensor {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match *self {
            Self::K(l) => write!(f, "K{l}"),
            Self::Bias(l) => write!(f, "b{l}"),
            Self::W => f.write_str("w"),
            Self::A => f.write_str("A"),
            Self::C => f.write_str("c"),
            Self::B => f.write_str("b"),
        }
    }
}

/// Where one tensor lives in the flat parameter vector.
///
/// Vectors are reported as `rows` = length, `cols` = 1; the scalar `b` as 1 × 1.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct TensorInfo {
    /// Which tensor.
    pub name: Tensor,
    /// Number of rows (the length, for a vector).
    pub rows: usize,
    /// Number of columns (1 for a vector).
    pub cols: usize,
    /// Index of the tensor's first element in the flat parameter vector.
    pub offset: usize,
}

impl TensorInfo {
    /// Number of elements, rows · cols.
    pub const fn len(&self) -> usize {
        self.rows.saturating_mul(self.cols)
    }

    /// `true` when the tensor has no elements (never, for a valid shape).
    pub const fn is_empty(&self) -> bool {
        self.len() == 0
    }

    /// The index range `offset .. offset + len` of the tensor in the flat vector.
    pub const fn range(&self) -> core::ops::Range<usize> {
        self.offset..self.offset.saturating_add(self.len())
    }
}

/// Iterator over the [`TensorInfo`]s of a valid shape, in parameter order
/// (from [`NetworkShape::tensors`]).
#[derive(Clone, Debug)]
pub struct Tensors {
    shape: NetworkShape,
    index: usize,
    offset: usize,
}

impl Iterator for Tensors {
    type Item = TensorInfo;

    fn next(&mut self) -> Option<TensorInfo> {
        let NetworkShape {
            input_dim: d,
            width: w,
            depth,
            rank,
        } = self.shape;
        let i = self.index;
        let two_depth = depth.saturating_mul(2);
        let (name, rows, cols) = if i < two_depth {
            let layer = i / 2;
            match (i % 2, layer) {
                (0, 0) => (Tensor::K(0), w, d),
                (0, _) => (Tensor::K(layer), w, w),
                _ => (Tensor::Bias(layer), w, 1),
            }
        } else {
            match i - two_depth {
                0 => (Tensor::W, w, 1),
                1 => (Tensor::A, rank, d),
                2 => (Tensor::C, d, 1),
                3 => (Tensor::B, 1, 1),
                _ => return None,
            }
        };
        let info = TensorInfo {
            name,
            rows,
            cols,
            offset: self.offset,
        };
        // The shape was validated, so the total (hence every partial sum) fits in usize;
        // saturating arithmetic only keeps this obviously panic-free.
        self.offset = self.offset.saturating_add(info.len());
        self.index = i.saturating_add(1);
        Some(info)
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.shape.tensor_count().saturating_sub(self.index);
        (left, Some(left))
    }
}

impl ExactSizeIterator for Tensors {}

impl core::iter::FusedIterator for Tensors {}

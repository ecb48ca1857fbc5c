//! [`ValueNetwork`]: φ_θ(t, z) and ∇φ_θ with compile-time dimensions, on fixed-size
//! stack storage, borrowing its parameters (see the [parent module](super) for the
//! mathematics).

use super::activation::{log_cosh_activation, log_cosh_derivative, log_cosh_with_derivative};
use super::error::NetworkError;
use core::marker::PhantomData;

use super::encoding::{Encoding, MatrixView, VectorView};
use super::kernels::dot_row;
use super::shape::NetworkShape;
use crate::scalar::Real;

/// φ_θ and ∂φ/∂t at one point, returned by [`ValueNetwork::value_gradient`] (which
/// writes ∇_zφ into the caller's buffer).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct ValueGradient<S> {
    /// φ_θ(t, z).
    pub value: S,
    /// ∂φ_θ/∂t (t, z).
    pub time_derivative: S,
}

/// The value network with compile-time dimensions, borrowing its parameters.
///
/// `D` = d = n + 1 (input dimension, time last), `W` = width, `NTH` = depth nTh ≥ 1,
/// `R` = rank r of A. `E` is the parameter storage ([`Encoding`]): by default a flat
/// `&[S]` in the order documented on [`NetworkShape`]; `&[f16]` or [`RowScaledI8`](super::RowScaledI8)
/// for compact blobs, whose elements the kernels convert as they load them. The
/// storage is borrowed, never copied (on the target it points into flash).
///
/// Evaluation allocates nothing: all scratch is fixed-size arrays on the stack, at most
/// [`SCRATCH_BYTES`](Self::SCRATCH_BYTES) bytes (about 3.7 KiB for the quadrotor in f32).
#[derive(Clone, Copy, Debug)]
pub struct ValueNetwork<
    'a,
    S: Real,
    const D: usize,
    const W: usize,
    const NTH: usize,
    const R: usize,
    E: Encoding<S> = &'a [S],
> {
    storage: E,
    /// (K_l, b_l) for l = 0 … nTh−1: K₀ is W × D, the others W × W.
    layers: [(E::Matrix, E::Vector); NTH],
    /// w (W).
    w: E::Vector,
    /// A (R × D).
    a: E::Matrix,
    /// c (D).
    c: E::Vector,
    /// b.
    b: S,
    lifetime: PhantomData<&'a [S]>,
}

impl<'a, S: Real, const D: usize, const W: usize, const NTH: usize, const R: usize>
    ValueNetwork<'a, S, D, W, NTH, R>
{
    /// Wraps a parameter slice in the order of [`NetworkShape`].
    ///
    /// Errors: [`NetworkError::InvalidShape`] if the const dimensions are unusable
    /// (see [`NetworkShape::validate`]), [`NetworkError::ParameterCount`] if
    /// `params.len()` is not [`NetworkShape::param_count`], [`NetworkError::NonFinite`]
    /// if any parameter is NaN or ±∞ (checked once here, so that evaluation does not
    /// have to).
    ///
    /// That check reads every parameter (measured: 0.23 M instructions for the
    /// quadrotor's 51 600 on a Cortex-M4): build the network once at start-up and keep
    /// it, not once per control step. It is `Copy` and only holds slices of `params`.
    pub fn new(params: &'a [S]) -> Result<Self, NetworkError> {
        Self::from_storage(params)
    }

    /// The parameter slice this network borrows.
    pub fn params(&self) -> &'a [S] {
        self.storage
    }
}

impl<
        'a,
        S: Real,
        const D: usize,
        const W: usize,
        const NTH: usize,
        const R: usize,
        E: Encoding<S>,
    > ValueNetwork<'a, S, D, W, NTH, R, E>
{
    /// The shape these const parameters describe.
    pub const SHAPE: NetworkShape = NetworkShape {
        input_dim: D,
        width: W,
        depth: NTH,
        rank: R,
    };

    /// n = D − 1, the length of z and of the ∇_zφ buffer.
    pub const STATE_DIM: usize = D.saturating_sub(1);

    /// Upper bound of the bytes of scratch arrays that
    /// [`value_gradient`](Self::value_gradient) keeps on the stack:
    /// (2·D + R + (3 + NTH)·W) scalars (s, ∇_sφ, A s, pre-activations, h, g, and the tanh
    /// of every layer). The compiler's own spills come on top (and, for row-scaled
    /// int8, the W or R scaled cotangents of one product).
    pub const SCRATCH_BYTES: usize = core::mem::size_of::<S>().saturating_mul(
        D.saturating_mul(2)
            .saturating_add(R)
            .saturating_add(W.saturating_mul(NTH.saturating_add(3))),
    );

    /// Wraps a parameter storage of any [`Encoding`], with the checks of
    /// [`new`](ValueNetwork::new) ([`NetworkError::ParameterCount`] counts in the
    /// storage's units: elements, or bytes for int8).
    pub fn from_storage(storage: E) -> Result<Self, NetworkError> {
        let shape = Self::SHAPE;
        shape.validate()?;
        let expected = E::expected_len(&shape).ok_or(NetworkError::InvalidShape)?;
        if storage.len() != expected {
            return Err(NetworkError::ParameterCount {
                expected,
                found: storage.len(),
            });
        }
        if storage.first_non_finite(&shape).is_some() {
            return Err(NetworkError::NonFinite);
        }
        // The lengths fit the storage (checked above), so every take succeeds; the
        // checked forms only make that visible to the compiler.
        let bad = NetworkError::InvalidShape;
        let mut rest = storage;
        let mut layers = [(E::Matrix::default(), E::Vector::default()); NTH];
        for (l, layer) in layers.iter_mut().enumerate() {
            let cols = if l == 0 { D } else { W };
            let k = rest.take_matrix(W, cols).ok_or(bad)?;
            let bias = rest.take_vector(W).ok_or(bad)?;
            *layer = (k, bias);
        }
        let w = rest.take_vector(W).ok_or(bad)?;
        let a = rest.take_matrix(R, D).ok_or(bad)?;
        let c = rest.take_vector(D).ok_or(bad)?;
        let mut b = rest.take_vector(1).ok_or(bad)?.values();
        let (Some(b), None) = (b.next(), b.next()) else {
            return Err(bad);
        };
        if !rest.is_empty() {
            return Err(bad);
        }
        Ok(Self {
            storage,
            layers,
            w,
            a,
            c,
            b,
            lifetime: PhantomData,
        })
    }

    /// The parameter storage this network borrows.
    pub fn storage(&self) -> E {
        self.storage
    }

    /// The shape, [`Self::SHAPE`].
    pub const fn shape(&self) -> NetworkShape {
        Self::SHAPE
    }

    /// φ_θ(t, z).
    ///
    /// Errors: [`NetworkError::StateDimension`] if `z.len() != D − 1`,
    /// [`NetworkError::NonFinite`] if t or z is not finite,
    /// [`NetworkError::NonFiniteResult`] if the value overflows.
    pub fn value(&self, t: S, z: &[S]) -> Result<S, NetworkError> {
        let s = Self::input(t, z)?;
        let mut pre = [S::ZERO; W];
        let mut h = [S::ZERO; W];

        let ((k0, b0), residual) = self.split_layers()?;
        // Opening layer.
        k0.matvec::<W, D>(&s, &mut pre);
        for ((hj, &aj), bj) in h.iter_mut().zip(&pre).zip(b0.values()) {
            *hj = log_cosh_activation(aj + bj);
        }
        // Residual layers.
        let step = Self::residual_step();
        for &(k, bias) in residual {
            k.matvec::<W, W>(&h, &mut pre);
            for ((hj, &aj), bj) in h.iter_mut().zip(&pre).zip(bias.values()) {
                *hj += step * log_cosh_activation(aj + bj);
            }
        }

        let mut as_ = [S::ZERO; R];
        self.a.matvec::<R, D>(&s, &mut as_);
        let value = self.head(&h, &s, &as_);
        if value.is_finite() {
            Ok(value)
        } else {
            Err(NetworkError::NonFiniteResult)
        }
    }

    /// φ_θ(t, z) and its gradient: ∇_zφ is written into `grad_z`, the value and ∂φ/∂t are
    /// returned.
    ///
    /// Errors: [`NetworkError::StateDimension`] if `z.len() != D − 1`,
    /// [`NetworkError::GradientDimension`] if `grad_z.len() != D − 1`,
    /// [`NetworkError::NonFinite`] if t or z is not finite (then `grad_z` is untouched),
    /// [`NetworkError::NonFiniteResult`] if the value or a derivative overflows (then
    /// `grad_z` holds the non-finite gradient).
    pub fn value_gradient(
        &self,
        t: S,
        z: &[S],
        grad_z: &mut [S],
    ) -> Result<ValueGradient<S>, NetworkError> {
        self.evaluate::<true>(t, z, grad_z)
    }

    /// ∇_zφ (written into `grad_z`) and ∂φ/∂t (returned), without φ itself.
    ///
    /// What the controller needs (p = ∇_zφ); a little cheaper than
    /// [`value_gradient`](Self::value_gradient) because the last layer's σ (only used
    /// by the value) is skipped. The gradient is bit-identical to `value_gradient`'s.
    /// Errors as for [`value_gradient`](Self::value_gradient).
    pub fn gradient(&self, t: S, z: &[S], grad_z: &mut [S]) -> Result<S, NetworkError> {
        self.evaluate::<false>(t, z, grad_z)
            .map(|r| r.time_derivative)
    }

    /// Forward pass storing tanh(a_i), then the reverse pass; φ only if `WITH_VALUE`
    /// (otherwise `value` is 0).
    #[inline(always)]
    fn evaluate<const WITH_VALUE: bool>(
        &self,
        t: S,
        z: &[S],
        grad_z: &mut [S],
    ) -> Result<ValueGradient<S>, NetworkError> {
        if grad_z.len() != Self::STATE_DIM {
            return Err(NetworkError::GradientDimension {
                expected: Self::STATE_DIM,
                found: grad_z.len(),
            });
        }
        let s = Self::input(t, z)?;
        let step = Self::residual_step();

        // Forward, keeping tanh(a_i) of every layer for the backward pass (a_i itself is
        // not needed again: σ' = tanh is all the reverse pass uses). Each layer's
        // matrix product writes K_i h into that layer's tanh row, and the activation
        // loop turns it into tanh(K_i h + b_i) in place. The last layer's h is only
        // needed for the value.
        let mut h = [S::ZERO; W];
        let mut tanh = [[S::ZERO; W]; NTH];
        let (tanh0, tanh_residual) = match tanh.split_first_mut() {
            Some(split) => split,
            None => return Err(NetworkError::InvalidShape),
        };
        let ((k0, b0), residual) = self.split_layers()?;
        k0.matvec::<W, D>(&s, tanh0);
        if WITH_VALUE || NTH > 1 {
            for ((hj, tj), bj) in h.iter_mut().zip(tanh0.iter_mut()).zip(b0.values()) {
                let (sigma, tau) = log_cosh_with_derivative(*tj + bj);
                *hj = sigma;
                *tj = tau;
            }
        } else {
            for (tj, bj) in tanh0.iter_mut().zip(b0.values()) {
                *tj = log_cosh_derivative(*tj + bj);
            }
        }
        for (layer, (&(k, bias), tanh_i)) in
            residual.iter().zip(tanh_residual.iter_mut()).enumerate()
        {
            k.matvec::<W, W>(&h, tanh_i);
            // `layer` counts from 0 for K₁, so the last residual layer is NTH − 2.
            if WITH_VALUE || layer + 2 < NTH {
                for ((hj, tj), bj) in h.iter_mut().zip(tanh_i.iter_mut()).zip(bias.values()) {
                    let (sigma, tau) = log_cosh_with_derivative(*tj + bj);
                    *hj += step * sigma;
                    *tj = tau;
                }
            } else {
                for (tj, bj) in tanh_i.iter_mut().zip(bias.values()) {
                    *tj = log_cosh_derivative(*tj + bj);
                }
            }
        }
        let mut as_ = [S::ZERO; R];
        self.a.matvec::<R, D>(&s, &mut as_);
        let value = if WITH_VALUE {
            self.head(&h, &s, &as_)
        } else {
            S::ZERO
        };

        // Backward. g = ∂φ/∂h_i, starting from ∂φ/∂h_{nTh−1} = w. h is free now and
        // holds the cotangent u of the pre-activations.
        let u = &mut h;
        let mut g = [S::ZERO; W];
        for (gj, wj) in g.iter_mut().zip(self.w.values()) {
            *gj = wj;
        }
        for (&(k, _bias), tanh_i) in residual.iter().rev().zip(tanh_residual.iter().rev()) {
            for ((uj, &gj), &tj) in u.iter_mut().zip(&g).zip(tanh_i) {
                *uj = step * (tj * gj);
            }
            k.matvec_t_acc::<W, W>(u, &mut g);
        }
        for ((uj, &gj), &tj) in u.iter_mut().zip(&g).zip(tanh0.iter()) {
            *uj = tj * gj;
        }
        // ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s).
        let mut grad_s = [S::ZERO; D];
        for (gs, cj) in grad_s.iter_mut().zip(self.c.values()) {
            *gs = cj;
        }
        k0.matvec_t_acc::<W, D>(u, &mut grad_s);
        self.a.matvec_t_acc::<R, D>(&as_, &mut grad_s);

        let (time_derivative, grad_state) = match grad_s.split_last() {
            Some(split) => (*split.0, split.1),
            None => return Err(NetworkError::InvalidShape),
        };
        let mut finite = value.is_finite() && time_derivative.is_finite();
        for (dst, &src) in grad_z.iter_mut().zip(grad_state) {
            *dst = src;
            finite &= src.is_finite();
        }
        if finite {
            Ok(ValueGradient {
                value,
                time_derivative,
            })
        } else {
            Err(NetworkError::NonFiniteResult)
        }
    }

    /// s = (z, t) after checking the length and finiteness of the inputs.
    #[inline]
    fn input(t: S, z: &[S]) -> Result<[S; D], NetworkError> {
        if z.len() != Self::STATE_DIM {
            return Err(NetworkError::StateDimension {
                expected: Self::STATE_DIM,
                found: z.len(),
            });
        }
        if !t.is_finite() || !z.iter().all(|x| x.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        let mut s = [S::ZERO; D];
        for (dst, &src) in s.iter_mut().zip(z) {
            *dst = src;
        }
        if let Some(last) = s.last_mut() {
            *last = t;
        }
        Ok(s)
    }

    /// (K₀, b₀) and the residual layers (K_i, b_i), i = 1 … nTh−1, in order.
    #[inline]
    #[allow(clippy::type_complexity)]
    fn split_layers(
        &self,
    ) -> Result<(&(E::Matrix, E::Vector), &[(E::Matrix, E::Vector)]), NetworkError> {
        // NTH ≥ 1 was validated when the network was built.
        self.layers.split_first().ok_or(NetworkError::InvalidShape)
    }

    /// 1/(nTh − 1), the weight of every residual branch (unused when nTh = 1).
    #[inline]
    fn residual_step() -> S {
        S::ONE / S::from_usize(NTH.saturating_sub(1).max(1))
    }

    /// wᵀh + ½‖A s‖² + cᵀs + b, given `as_` = A s.
    #[inline]
    fn head(&self, h: &[S; W], s: &[S; D], as_: &[S; R]) -> S {
        let quad = dot_row(as_, as_);
        self.w.dot(h) + S::HALF * quad + self.c.dot(s) + self.b
    }
}

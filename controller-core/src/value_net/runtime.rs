//! The same network with its shape chosen at run time.
//!
//! [`ValueNetwork`](super::ValueNetwork) fixes the shape at compile time, which is what
//! firmware wants (every buffer on the stack, trip counts known). Host tools that load
//! blobs of any shape — the simulator, the inspector, the trainer's cross-checks —
//! use [`RuntimeValueNetwork`] instead: the same mathematics and the same parameter
//! order, with the scratch memory passed in by the caller (still no allocation), and
//! written as plain loops because it runs on the host. Tests check that both agree.

use super::activation::{log_cosh_activation, log_cosh_with_derivative};
use super::error::NetworkError;
use super::network::ValueGradient;
use super::shape::NetworkShape;
use crate::scalar::Real;

/// A value network of run-time shape borrowing its parameters (see the module docs).
#[derive(Clone, Copy, Debug)]
pub struct RuntimeValueNetwork<'a, S> {
    shape: NetworkShape,
    params: &'a [S],
}

impl<'a, S: Real> RuntimeValueNetwork<'a, S> {
    /// Wraps `params` (in the order of [`NetworkShape`]) for `shape`.
    ///
    /// Errors: [`NetworkError::InvalidShape`], [`NetworkError::ParameterCount`],
    /// [`NetworkError::NonFinite`] as for [`ValueNetwork::new`](super::ValueNetwork::new).
    pub fn new(shape: NetworkShape, params: &'a [S]) -> Result<Self, NetworkError> {
        shape.validate()?;
        let expected = shape.param_count().ok_or(NetworkError::InvalidShape)?;
        if params.len() != expected {
            return Err(NetworkError::ParameterCount {
                expected,
                found: params.len(),
            });
        }
        if !params.iter().all(|p| p.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        Ok(Self { shape, params })
    }

    /// The shape.
    pub fn shape(&self) -> NetworkShape {
        self.shape
    }

    /// The borrowed parameters.
    pub fn params(&self) -> &'a [S] {
        self.params
    }

    /// Scratch entries [`value_gradient`](Self::value_gradient) needs:
    /// `2d + r + (nTh + 2) W`.
    pub fn scratch_len(shape: &NetworkShape) -> usize {
        let w = shape.width;
        shape
            .input_dim
            .saturating_mul(2)
            .saturating_add(shape.rank)
            .saturating_add(w.saturating_mul(shape.depth.saturating_add(2)))
    }

    /// φ_θ(t, z) and ∇_zφ (into `grad_z`, length d − 1); ∂φ/∂t is returned with the
    /// value. `scratch` needs [`scratch_len`](Self::scratch_len) entries.
    ///
    /// Errors: [`NetworkError::StateDimension`] / [`NetworkError::GradientDimension`]
    /// for wrong lengths (also a too-short `scratch`, reported as `GradientDimension`
    /// would be misleading, so it is [`NetworkError::InvalidShape`]),
    /// [`NetworkError::NonFinite`] for non-finite t or z,
    /// [`NetworkError::NonFiniteResult`] on overflow.
    pub fn value_gradient(
        &self,
        t: S,
        z: &[S],
        grad_z: &mut [S],
        scratch: &mut [S],
    ) -> Result<ValueGradient<S>, NetworkError> {
        let NetworkShape {
            input_dim: d,
            width: w,
            depth: nth,
            rank: r,
        } = self.shape;
        let n = d - 1;
        if z.len() != n {
            return Err(NetworkError::StateDimension {
                expected: n,
                found: z.len(),
            });
        }
        if grad_z.len() != n {
            return Err(NetworkError::GradientDimension {
                expected: n,
                found: grad_z.len(),
            });
        }
        if !t.is_finite() || !z.iter().all(|x| x.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        if scratch.len() < Self::scratch_len(&self.shape) {
            return Err(NetworkError::InvalidShape);
        }
        let bad = NetworkError::InvalidShape;
        let (s, rest) = scratch.split_at_mut(d);
        let (grad_s, rest) = rest.split_at_mut(d);
        let (as_, rest) = rest.split_at_mut(r);
        let (h, rest) = rest.split_at_mut(w);
        let (g, rest) = rest.split_at_mut(w);
        let tanh = rest.get_mut(..nth * w).ok_or(bad)?;
        s.get_mut(..n).ok_or(bad)?.copy_from_slice(z);
        *s.last_mut().ok_or(bad)? = t;

        // Parameter views, in the documented order.
        let p = self.params;
        let take = |off: &mut usize, len: usize| -> Result<&'a [S], NetworkError> {
            let v = p.get(*off..*off + len).ok_or(bad)?;
            *off += len;
            Ok(v)
        };
        let mut off = 0usize;
        let k0 = take(&mut off, w * d)?;
        let b0 = take(&mut off, w)?;
        let res_off = off;
        off += (nth - 1) * (w * w + w);
        let wv = take(&mut off, w)?;
        let a = take(&mut off, r * d)?;
        let c = take(&mut off, d)?;
        let b = *take(&mut off, 1)?.first().ok_or(bad)?;
        let residual = |i: usize| -> Result<(&'a [S], &'a [S]), NetworkError> {
            let o = res_off + (i - 1) * (w * w + w);
            Ok((
                p.get(o..o + w * w).ok_or(bad)?,
                p.get(o + w * w..o + w * w + w).ok_or(bad)?,
            ))
        };
        let step = if nth > 1 {
            S::ONE / S::from_usize(nth - 1)
        } else {
            S::ZERO
        };

        // Forward: h₀ = σ(K₀ s + b₀), h_i = h_{i−1} + step σ(K_i h_{i−1} + b_i).
        let (tanh0, tanh_rest) = tanh.split_at_mut(w);
        for ((hj, (row, &bj)), tj) in h
            .iter_mut()
            .zip(k0.chunks_exact(d).zip(b0))
            .zip(tanh0.iter_mut())
        {
            let (sig, tau) = log_cosh_with_derivative(crate::scalar::dot(row, s) + bj);
            *hj = sig;
            *tj = tau;
        }
        for (i, tanh_i) in (1..nth).zip(tanh_rest.chunks_exact_mut(w)) {
            let (k, bias) = residual(i)?;
            // g is free until the backward pass: use it for the pre-activations.
            for ((gj, row), &bj) in g.iter_mut().zip(k.chunks_exact(w)).zip(bias) {
                *gj = crate::scalar::dot(row, h) + bj;
            }
            for ((hj, tj), &aj) in h.iter_mut().zip(tanh_i.iter_mut()).zip(g.iter()) {
                let (sig, tau) = log_cosh_with_derivative(aj);
                *hj += step * sig;
                *tj = tau;
            }
        }
        for (ai, row) in as_.iter_mut().zip(a.chunks_exact(d)) {
            *ai = crate::scalar::dot(row, s);
        }
        let value = crate::scalar::dot(wv, h)
            + S::HALF * crate::scalar::norm_sq(as_)
            + crate::scalar::dot(c, s)
            + b;

        // Backward: g = w; g ← g + step K_iᵀ(tanh_i ⊙ g); ∇_s = K₀ᵀ(tanh₀ ⊙ g) + AᵀA s + c.
        g.copy_from_slice(wv);
        for i in (1..nth).rev() {
            let (k, _) = residual(i)?;
            let tanh_i = tanh_rest.get((i - 1) * w..i * w).ok_or(bad)?;
            // h is free now: it holds step · tanh_i ⊙ g.
            for ((hj, &tj), &gj) in h.iter_mut().zip(tanh_i).zip(g.iter()) {
                *hj = step * tj * gj;
            }
            for (row, &vj) in k.chunks_exact(w).zip(h.iter()) {
                for (gk, &kjk) in g.iter_mut().zip(row) {
                    *gk += vj * kjk;
                }
            }
        }
        grad_s.copy_from_slice(c);
        for ((row, &tj), &gj) in k0.chunks_exact(d).zip(tanh0.iter()).zip(g.iter()) {
            let v = tj * gj;
            for (gs, &kk) in grad_s.iter_mut().zip(row) {
                *gs += v * kk;
            }
        }
        for (row, &ai) in a.chunks_exact(d).zip(as_.iter()) {
            for (gs, &aa) in grad_s.iter_mut().zip(row) {
                *gs += ai * aa;
            }
        }
        grad_z.copy_from_slice(grad_s.get(..n).ok_or(bad)?);
        let time_derivative = *grad_s.last().ok_or(bad)?;
        if !value.is_finite()
            || !time_derivative.is_finite()
            || !grad_z.iter().all(|x| x.is_finite())
        {
            return Err(NetworkError::NonFiniteResult);
        }
        Ok(ValueGradient {
            value,
            time_derivative,
        })
    }

    /// φ_θ(t, z) alone (forward pass only; same scratch as
    /// [`value_gradient`](Self::value_gradient)).
    pub fn value(&self, t: S, z: &[S], scratch: &mut [S]) -> Result<S, NetworkError> {
        if !t.is_finite() || !z.iter().all(|x| x.is_finite()) {
            return Err(NetworkError::NonFinite);
        }
        self.forward_value(t, z, scratch)
    }

    fn forward_value(&self, t: S, z: &[S], scratch: &mut [S]) -> Result<S, NetworkError> {
        let NetworkShape {
            input_dim: d,
            width: w,
            depth: nth,
            rank: r,
        } = self.shape;
        let n = d - 1;
        if z.len() != n {
            return Err(NetworkError::StateDimension {
                expected: n,
                found: z.len(),
            });
        }
        let bad = NetworkError::InvalidShape;
        if scratch.len() < Self::scratch_len(&self.shape) {
            return Err(bad);
        }
        let (s, rest) = scratch.split_at_mut(d);
        let (h, rest) = rest.split_at_mut(w);
        let (pre, _) = rest.split_at_mut(w);
        s.get_mut(..n).ok_or(bad)?.copy_from_slice(z);
        *s.last_mut().ok_or(bad)? = t;
        let p = self.params;
        let k0 = p.get(..w * d).ok_or(bad)?;
        let b0 = p.get(w * d..w * d + w).ok_or(bad)?;
        for ((hj, row), &bj) in h.iter_mut().zip(k0.chunks_exact(d)).zip(b0) {
            *hj = log_cosh_activation(crate::scalar::dot(row, s) + bj);
        }
        let step = if nth > 1 {
            S::ONE / S::from_usize(nth - 1)
        } else {
            S::ZERO
        };
        let mut off = w * d + w;
        for _ in 1..nth {
            let k = p.get(off..off + w * w).ok_or(bad)?;
            let bias = p.get(off + w * w..off + w * w + w).ok_or(bad)?;
            for ((pj, row), &bj) in pre.iter_mut().zip(k.chunks_exact(w)).zip(bias) {
                *pj = crate::scalar::dot(row, h) + bj;
            }
            for (hj, &aj) in h.iter_mut().zip(pre.iter()) {
                *hj += step * log_cosh_activation(aj);
            }
            off += w * w + w;
        }
        let wv = p.get(off..off + w).ok_or(bad)?;
        let a = p.get(off + w..off + w + r * d).ok_or(bad)?;
        let c = p.get(off + w + r * d..off + w + r * d + d).ok_or(bad)?;
        let b = *p.get(off + w + r * d + d).ok_or(bad)?;
        let quad = a
            .chunks_exact(d)
            .fold(S::ZERO, |acc, row| acc + crate::scalar::dot(row, s).sq());
        let value = crate::scalar::dot(wv, h) + S::HALF * quad + crate::scalar::dot(c, s) + b;
        if value.is_finite() {
            Ok(value)
        } else {
            Err(NetworkError::NonFiniteResult)
        }
    }
}

//! One value network shared over a problem's state blocks.
//!
//! A problem whose state is K equal, contiguous blocks z = (z₀, …, z_{K−1}) of
//! n_b = n/K coordinates, each of which is the same problem after a shift by an offset
//! o_k ([`Problem::value_blocks`], [`Problem::block_offset`]: the tiled bicycles, whose
//! circles are the same circle swap about different centres), can use one network ψ_θ of
//! input dimension n_b + 1 for all of them:
//!
//! ```text
//! φ(t, z)    = Σ_k ψ_θ(t, z_k − o_k)
//! ∇_{z_k}φ   = ∇_zψ_θ(t, z_k − o_k)
//! ∂_tφ       = Σ_k ∂_tψ_θ(t, z_k − o_k)
//! ```
//!
//! The weights do not grow with K, every block's samples train the same weights, and
//! the Hessian ∇²_zzφ is block diagonal (the blocks' coupling, the bicycles' interaction
//! between circles, is in the problem's costs, not in φ). Nothing in a blob says "shared"
//! but the network's input dimension: d = n + 1 is one network over the whole state,
//! d = n/K + 1 with K = [`Problem::value_blocks`] is this one ([`network_blocks`]).
//! The trainer's batched passes evaluate the same sum (host-trainer's `network`
//! module); docs/method.md, "A value network shared over blocks", says when it is exact.

use super::error::NetworkError;
use super::network::ValueGradient;
use super::runtime::RuntimeValueNetwork;
use super::shape::NetworkShape;
use crate::problem::Problem;
use crate::scalar::Real;

/// How many blocks a network of input dimension `input_dim` is shared over for a
/// problem of state dimension `n` that declares `problem_blocks` blocks: 1 for
/// d = n + 1, K = `problem_blocks` for d = n/K + 1 (K > 1 dividing n), `None` for any
/// other d.
pub fn network_blocks(n: usize, problem_blocks: usize, input_dim: usize) -> Option<usize> {
    if input_dim == n.checked_add(1)? {
        return Some(1);
    }
    let k = problem_blocks;
    (k > 1 && n.is_multiple_of(k) && input_dim == n / k + 1).then_some(k)
}

/// The blocks a network of `shape` is shared over for `problem` ([`network_blocks`]).
///
/// Errors: [`NetworkError::StateDimension`] (expected n, found d − 1) when d is neither
/// n + 1 nor n/K + 1.
pub fn blocks_for<S: Real, P: Problem<S> + ?Sized>(
    shape: &NetworkShape,
    problem: &P,
) -> Result<usize, NetworkError> {
    let n = problem.state_dim();
    network_blocks(n, problem.value_blocks(), shape.input_dim).ok_or(NetworkError::StateDimension {
        expected: n,
        found: shape.state_dim(),
    })
}

/// Scratch entries [`value_gradient`] needs for a network of `shape`: the network's own
/// ([`RuntimeValueNetwork::scratch_len`]) and 2·n_b for a block's offset and shifted
/// state.
pub fn scratch_len(shape: &NetworkShape) -> usize {
    RuntimeValueNetwork::<f64>::scratch_len(shape)
        .saturating_add(shape.state_dim().saturating_mul(2))
}

/// φ(t, z) = Σ_k ψ_θ(t, z_k − o_k) and ∇_zφ (into `grad_z`, length n) for a network
/// shared over `blocks` blocks of `problem` (the module docs); ∂_tφ is returned with
/// the value, both summed over the blocks in order k = 0, 1, ….
///
/// `blocks` = 1 is the network over the whole state (no offset). `scratch` needs
/// [`scratch_len`] entries.
///
/// Errors: those of [`RuntimeValueNetwork::value_gradient`] for each block (the first
/// one stops the sum; a non-finite t or z is [`NetworkError::NonFinite`]), and
/// [`NetworkError::StateDimension`] when z, `grad_z` or the network do not fit `blocks`
/// blocks of the problem.
pub fn value_gradient<S: Real, P: Problem<S> + ?Sized>(
    network: &RuntimeValueNetwork<'_, S>,
    problem: &P,
    blocks: usize,
    t: S,
    z: &[S],
    grad_z: &mut [S],
    scratch: &mut [S],
) -> Result<ValueGradient<S>, NetworkError> {
    let shape = network.shape();
    let nb = shape.state_dim();
    let n = problem.state_dim();
    if blocks == 0 || nb.checked_mul(blocks) != Some(n) || z.len() != n {
        return Err(NetworkError::StateDimension {
            expected: nb.saturating_mul(blocks),
            found: z.len(),
        });
    }
    if grad_z.len() != n {
        return Err(NetworkError::GradientDimension {
            expected: n,
            found: grad_z.len(),
        });
    }
    if blocks == 1 {
        let net_len = RuntimeValueNetwork::<S>::scratch_len(&shape);
        let net_scratch = scratch
            .get_mut(..net_len)
            .ok_or(NetworkError::InvalidShape)?;
        return network.value_gradient(t, z, grad_z, net_scratch);
    }
    if scratch.len() < scratch_len(&shape) {
        return Err(NetworkError::InvalidShape);
    }
    let (shifted, rest) = scratch.split_at_mut(nb);
    let (offset, net_scratch) = rest.split_at_mut(nb);
    sum_over_blocks(problem, z, grad_z, shifted, offset, |zk, gk| {
        network.value_gradient(t, zk, gk, net_scratch)
    })
}

/// Σ_k of `pass`(z_k − o_k, ∇ into grad_z's block k) over the blocks of `problem`, in
/// order k = 0, 1, …: the sum of [`value_gradient`], for any evaluation of ψ (the
/// run-time network's, or the compiled controller's `ValueNetwork`). The block length
/// n_b is `shifted.len()` (= `offset.len()`); z and `grad_z` are whole blocks of it.
/// The first error of `pass` stops the sum.
pub fn sum_over_blocks<S: Real, P: Problem<S> + ?Sized>(
    problem: &P,
    z: &[S],
    grad_z: &mut [S],
    shifted: &mut [S],
    offset: &mut [S],
    mut pass: impl FnMut(&[S], &mut [S]) -> Result<ValueGradient<S>, NetworkError>,
) -> Result<ValueGradient<S>, NetworkError> {
    let nb = shifted.len();
    if nb == 0 || offset.len() != nb || !z.len().is_multiple_of(nb) || grad_z.len() != z.len() {
        return Err(NetworkError::InvalidShape);
    }
    let mut sum = ValueGradient {
        value: S::ZERO,
        time_derivative: S::ZERO,
    };
    for (k, (zk, gk)) in z
        .chunks_exact(nb)
        .zip(grad_z.chunks_exact_mut(nb))
        .enumerate()
    {
        problem
            .block_offset(k, offset)
            .map_err(|_| NetworkError::InvalidShape)?;
        for ((s, &x), &o) in shifted.iter_mut().zip(zk).zip(offset.iter()) {
            *s = x - o;
        }
        let part = pass(shifted, gk)?;
        sum.value += part.value;
        sum.time_derivative += part.time_derivative;
    }
    if sum.value.is_finite() && sum.time_derivative.is_finite() {
        Ok(sum)
    } else {
        Err(NetworkError::NonFiniteResult)
    }
}

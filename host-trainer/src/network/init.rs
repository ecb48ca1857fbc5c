//! Parameter initialisation of docs/problems.md ("Value network").
//!
//! * K₀ (W × d), K₁ (W × W) and A (r × d): Xavier-uniform, U(−a, a) with
//!   a = √(6 / (fan_in + fan_out)), fan_in = columns, fan_out = rows;
//! * K₂ … K_{nTh−1}: copies of K₁;
//! * every bias b_i = 0, w = 1, c = 0, b = 0.
//!
//! The draws come from a `ChaCha8Rng` seeded with the run's seed, in the order K₀ (row
//! by row), K₁, A, so a seed fixes θ₀ on every platform.
//!
//! [`InitConfig`] departs from that recipe in two numbers, w and a factor on A, because
//! the recipe does not suit bounded controls. With w = 1 the 128 units of N(s) add up
//! to a value gradient p = ∇_zφ of order 1–10 at θ₀, and the bicycles' controls
//! (|δ| ≤ 0.5, |a| ≤ 2) then start on their bounds almost everywhere. The projection's
//! derivative is zero there, so every gradient mode receives almost no signal. Training
//! stalls near 100× the open-loop optimum, with controls that chatter between the
//! bounds. [`InitConfig::SMALL_GRADIENT`] (w = 0, A scaled by 0.1) starts from p ≈ 0,
//! that is from u ≈ 0 inside the box. A must not start at zero: the gradient of
//! ½sᵀ(AᵀA)s with respect to A vanishes at A = 0, so A would never move.

use serde::{Deserialize, Serialize};

use controller_core::value_net::{Tensor, TensorInfo};
use controller_core::NetworkShape;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{BatchNetworkError, ParamLayout};

/// The two numbers of θ₀ that a run may choose (see the module documentation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct InitConfig {
    /// Every entry of w, the output weights of N(s) in φ.
    pub w: f64,
    /// Factor applied to A's Xavier-uniform draw.
    pub a_scale: f64,
}

impl InitConfig {
    /// docs/problems.md's recipe: w = 1, A Xavier-uniform. The quadrotor's preset.
    pub const PAPER: Self = Self {
        w: 1.0,
        a_scale: 1.0,
    };
    /// w = 0 and A at a tenth of its Xavier draw: p = ∇_zφ ≈ 0 at θ₀, so the initial
    /// controls lie inside their bounds. The bicycles' preset.
    pub const SMALL_GRADIENT: Self = Self {
        w: 0.0,
        a_scale: 0.1,
    };
}

impl Default for InitConfig {
    /// [`InitConfig::PAPER`]; also what run files written before this setting mean.
    fn default() -> Self {
        Self::PAPER
    }
}

/// θ₀ for `shape`, reproducible from `seed`, with w and A's scale from `init`.
pub fn initial_parameters(
    shape: NetworkShape,
    seed: u64,
    init: InitConfig,
) -> Result<Vec<f64>, BatchNetworkError> {
    let layout = ParamLayout::new(shape)?;
    let mut theta = vec![0.0; layout.param_count()];
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let tensors = layout.tensors();
    let mut xavier = |info: &TensorInfo, theta: &mut [f64]| {
        let bound = (6.0 / (info.rows + info.cols) as f64).sqrt();
        for x in &mut theta[info.range()] {
            *x = rng.random_range(-bound..bound);
        }
    };
    let find = |name: Tensor| tensors.iter().find(|t| t.name == name).copied();
    if let Some(k0) = find(Tensor::K(0)) {
        xavier(&k0, &mut theta);
    }
    let k1 = find(Tensor::K(1));
    if let Some(k1) = k1 {
        xavier(&k1, &mut theta);
    }
    if let Some(a) = find(Tensor::A) {
        xavier(&a, &mut theta);
        for x in &mut theta[a.range()] {
            *x *= init.a_scale;
        }
    }
    if let Some(w) = find(Tensor::W) {
        theta[w.range()].fill(init.w);
    }
    if let Some(k1) = k1 {
        for l in 2..shape.depth {
            if let Some(kl) = find(Tensor::K(l)) {
                theta.copy_within(k1.range(), kl.offset);
            }
        }
    }
    Ok(theta)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn follows_the_recipe() {
        let shape = NetworkShape {
            input_dim: 5,
            width: 6,
            depth: 4,
            rank: 3,
        };
        let theta = initial_parameters(shape, 7, InitConfig::PAPER).unwrap();
        assert_eq!(
            theta,
            initial_parameters(shape, 7, InitConfig::PAPER).unwrap()
        );
        assert_ne!(
            theta,
            initial_parameters(shape, 8, InitConfig::PAPER).unwrap()
        );
        let get = |name| shape.tensor(name).unwrap();
        let k1 = &theta[get(Tensor::K(1)).range()];
        assert_eq!(k1, &theta[get(Tensor::K(2)).range()]);
        assert_eq!(k1, &theta[get(Tensor::K(3)).range()]);
        let bound = (6.0f64 / 12.0).sqrt();
        assert!(k1.iter().all(|x| x.abs() < bound) && k1.iter().any(|&x| x != 0.0));
        assert!(theta[get(Tensor::W).range()].iter().all(|&x| x == 1.0));
        for name in [Tensor::Bias(0), Tensor::Bias(3), Tensor::C, Tensor::B] {
            assert!(theta[get(name).range()].iter().all(|&x| x == 0.0));
        }
        let a = &theta[get(Tensor::A).range()];
        assert!(a.iter().all(|x| x.abs() < (6.0f64 / 8.0).sqrt()));
    }

    #[test]
    fn small_gradient_changes_only_w_and_the_scale_of_a() {
        let shape = NetworkShape {
            input_dim: 5,
            width: 6,
            depth: 4,
            rank: 3,
        };
        let paper = initial_parameters(shape, 7, InitConfig::PAPER).unwrap();
        let small = initial_parameters(shape, 7, InitConfig::SMALL_GRADIENT).unwrap();
        for info in shape.tensors().unwrap() {
            let (p, s) = (&paper[info.range()], &small[info.range()]);
            match info.name {
                Tensor::W => assert!(s.iter().all(|&x| x == 0.0)),
                Tensor::A => {
                    assert!(p.iter().any(|&x| x != 0.0));
                    for (&p, &s) in p.iter().zip(s) {
                        assert_eq!(s, p * 0.1);
                    }
                }
                _ => assert_eq!(p, s, "{:?}", info.name),
            }
        }
    }
}

//! Parameter initialisation of PROBLEMS.md ("Value network").
//!
//! * K₀ (W × d), K₁ (W × W) and A (r × d): Xavier-uniform, U(−a, a) with
//!   a = √(6 / (fan_in + fan_out)), fan_in = columns, fan_out = rows;
//! * K₂ … K_{nTh−1}: copies of K₁;
//! * every bias b_i = 0, w = 1, c = 0, b = 0.
//!
//! The draws come from a `ChaCha8Rng` seeded with the run's seed, in the order K₀ (row
//! by row), K₁, A, so a seed fixes θ₀ on every platform.

use controller_core::value_net::{Tensor, TensorInfo};
use controller_core::NetworkShape;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::{BatchNetworkError, ParamLayout};

/// θ₀ for `shape`, reproducible from `seed`.
pub fn initial_parameters(shape: NetworkShape, seed: u64) -> Result<Vec<f64>, BatchNetworkError> {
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
    }
    if let Some(w) = find(Tensor::W) {
        theta[w.range()].fill(1.0);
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
        let theta = initial_parameters(shape, 7).unwrap();
        assert_eq!(theta, initial_parameters(shape, 7).unwrap());
        assert_ne!(theta, initial_parameters(shape, 8).unwrap());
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
}

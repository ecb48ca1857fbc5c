//! How the time enters the network: a factor c on the time input, as a
//! reparametrisation of θ.
//!
//! With s = (z, c·t), every parameter that multiplies the time is a t-column entry:
//! column n of K₀ (one per unit), column n of A (one per row) and entry n of c. The
//! network on (z, c·t) with parameters θ is exactly the network on (z, t) with those
//! entries multiplied by c:
//!
//! ```text
//! φ_θ(z, c·t) = φ_{R_c θ}(z, t),     R_c = diag(c on the t-column entries, 1 elsewhere)
//! ∇_θ L(R_c θ) = R_c ∇L(R_c θ)        (R_c is diagonal, hence self-adjoint)
//! ```
//!
//! So training keeps θ (what Adam updates, and what the checkpoint stores), evaluates
//! the network at R_c θ, and pulls gradients back with R_c. The weights written out
//! (weights.json, the blob) are R_c θ, which take t as before: a controller never knows
//! c. What c changes is the optimisation: the t-columns start at c times the usual
//! initial scale and move at c times Adam's (scale-free) step.

use std::borrow::Cow;

use controller_core::value_net::Tensor;
use controller_core::NetworkShape;

/// R_c for one network shape (see the module documentation).
#[derive(Clone, Debug, PartialEq)]
pub struct TimeScale {
    factor: f64,
    /// Indices of the t-column entries in the flat parameter vector.
    indices: Vec<usize>,
}

impl TimeScale {
    /// R_c for `shape` (no indices when c = 1: then every method is the identity).
    pub fn new(shape: NetworkShape, factor: f64) -> Self {
        let n = shape.state_dim();
        let mut indices = Vec::new();
        if factor != 1.0 {
            for info in shape.tensors().into_iter().flatten() {
                match info.name {
                    Tensor::K(0) | Tensor::A => {
                        indices.extend((0..info.rows).map(|i| info.offset + i * info.cols + n))
                    }
                    Tensor::C => indices.push(info.offset + n),
                    _ => {}
                }
            }
        }
        Self { factor, indices }
    }

    /// c.
    pub fn factor(&self) -> f64 {
        self.factor
    }

    /// The t-column entries' indices.
    pub fn indices(&self) -> &[usize] {
        &self.indices
    }

    /// The network's parameters R_c θ (borrowed unchanged when c = 1).
    pub fn to_network<'a>(&self, theta: &'a [f64]) -> Cow<'a, [f64]> {
        if self.indices.is_empty() {
            return Cow::Borrowed(theta);
        }
        let mut out = theta.to_vec();
        self.scale(&mut out);
        Cow::Owned(out)
    }

    /// A gradient with respect to the network's parameters, pulled back to θ
    /// (in place: R_c g).
    pub fn pull_back(&self, gradient: &mut [f64]) {
        self.scale(gradient);
    }

    fn scale(&self, v: &mut [f64]) {
        for &i in &self.indices {
            if let Some(x) = v.get_mut(i) {
                *x *= self.factor;
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::network::{BatchNetwork, GradientOutput, NetworkWorkspace};

    fn shape() -> NetworkShape {
        NetworkShape {
            input_dim: 5,
            width: 6,
            depth: 3,
            rank: 2,
        }
    }

    fn params(seed: u64) -> Vec<f64> {
        let p = shape().param_count().unwrap();
        (0..p)
            .map(|i| ((i as u64 * 2_654_435_761 + seed) % 1000) as f64 / 2000.0 - 0.25)
            .collect()
    }

    fn value_and_dt(theta: &[f64], t: f64, z: &[f64]) -> (f64, f64) {
        let net = BatchNetwork::new(shape(), theta).unwrap();
        let mut ws = NetworkWorkspace::new(net.shape(), 1).unwrap();
        let (mut v, mut g, mut td) = (vec![0.0], vec![0.0; 4], vec![0.0]);
        net.value_gradient(
            &[t],
            z,
            &mut ws,
            GradientOutput {
                value: Some(&mut v),
                grad_z: &mut g,
                time_derivative: &mut td,
            },
        )
        .unwrap();
        (v[0], td[0])
    }

    #[test]
    fn the_reparametrised_network_is_the_network_on_scaled_time() {
        let theta = params(3);
        let c = 0.25;
        let rc = TimeScale::new(shape(), c);
        // K0: 6 rows, A: 2 rows, c: 1 entry.
        assert_eq!(rc.indices().len(), 6 + 2 + 1);
        let scaled = rc.to_network(&theta);
        let z = [0.3, -0.2, 0.5, 0.1];
        for t in [0.0, 0.7, 2.0, 3.9] {
            let (v_scaled, dt_scaled) = value_and_dt(&scaled, t, &z);
            let (v_direct, dt_direct) = value_and_dt(&theta, c * t, &z);
            assert!(
                (v_scaled - v_direct).abs() < 1e-12,
                "{v_scaled} vs {v_direct}"
            );
            // d/dt φ(z, c t) = c ∂φ/∂s_n.
            assert!((dt_scaled - c * dt_direct).abs() < 1e-12);
        }
    }

    #[test]
    fn the_pulled_back_gradient_matches_finite_differences() {
        let theta = params(4);
        let rc = TimeScale::new(shape(), 3.0);
        let z = [0.1, 0.4, -0.3, 0.2];
        let loss = |th: &[f64]| value_and_dt(&rc.to_network(th), 1.3, &z).0;
        // ∂/∂θ_i of φ_{R_c θ} for a t-column entry i is c ∂φ/∂(R_c θ)_i.
        let net_params = rc.to_network(&theta).into_owned();
        let h = 1e-6;
        for &i in rc.indices().iter().take(4) {
            let mut plus = net_params.clone();
            plus[i] += h;
            let mut minus = net_params.clone();
            minus[i] -= h;
            let d_net =
                (value_and_dt(&plus, 1.3, &z).0 - value_and_dt(&minus, 1.3, &z).0) / (2.0 * h);
            let mut g = vec![0.0; theta.len()];
            g[i] = d_net;
            rc.pull_back(&mut g);
            let mut tp = theta.clone();
            tp[i] += h;
            let mut tm = theta.clone();
            tm[i] -= h;
            let d_theta = (loss(&tp) - loss(&tm)) / (2.0 * h);
            assert!(
                (g[i] - d_theta).abs() < 1e-7 * d_theta.abs().max(1.0),
                "{} vs {d_theta}",
                g[i]
            );
        }
    }

    #[test]
    fn unit_scale_is_the_identity_without_a_copy() {
        let theta = params(5);
        let rc = TimeScale::new(shape(), 1.0);
        assert!(matches!(rc.to_network(&theta), Cow::Borrowed(_)));
        let mut g = theta.clone();
        rc.pull_back(&mut g);
        assert_eq!(g, theta);
    }
}

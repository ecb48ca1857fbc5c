//! The gradient pass: ∇_zφ, ∂_tφ and (optionally) φ for every column.
//!
//! The rollout's p_k = ∇_zφ(t_k, z_k), once per (sample, step). Forward through the
//! layers keeping tanh(a_i) = σ'(a_i), then reverse mode by hand:
//!
//! ```text
//! a₀ = K₀ s + b₀,   h₀ = σ(a₀);   a_i = K_i h_{i−1} + b_i,   h_i = h_{i−1} + γ σ(a_i)
//! φ  = wᵀ h_L + ½‖A s‖² + cᵀ s + b
//! g_L = w;   u_i = γ tanh(a_i) ⊙ g_i,   g_{i−1} = g_i + K_iᵀ u_i   (i = L … 1)
//! u₀ = tanh(a₀) ⊙ g₀,   ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s)
//! ```
//!
//! ∇_sφ = (∇_zφ, ∂_tφ) since s = (z, t). Neither h_L nor σ(a_L) is needed unless φ is
//! asked for, so without it the last layer evaluates tanh only.

use super::gemm::{gemm, MatMut, MatRef};
use super::{
    check_len, dot, sum_blocks, BatchNetwork, BatchNetworkError, GradientOutput, NetworkWorkspace,
};

impl BatchNetwork<'_> {
    /// ∇_zφ, ∂_tφ and φ at the B points (t_b, z_b).
    ///
    /// `times` has length B, `states` is n × B column-major; the outputs are overwritten.
    /// Non-finite inputs give non-finite outputs (not checked, for speed).
    pub fn value_gradient(
        &self,
        times: &[f64],
        states: &[f64],
        ws: &mut NetworkWorkspace,
        mut out: GradientOutput<'_>,
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (n, d, w, r) = self.dims();
        let blocks = self.columns_per_state();
        check_len("grad_z", out.grad_z, n * cols)?;
        check_len("time_derivative", out.time_derivative, times.len())?;
        if let Some(v) = &out.value {
            check_len("value", v, times.len())?;
        }
        // A shared network's per-block ∂_tψ and ψ, summed over the blocks at the end.
        let (time_derivative, value) = if blocks > 1 {
            let v = out.value.is_some().then(|| &mut ws.block_value[..cols]);
            (&mut ws.block_time[..cols], v)
        } else {
            (&mut *out.time_derivative, out.value.as_deref_mut())
        };
        let depth = self.layers.len();
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);

        let s = &mut ws.s[..db];
        self.fill_inputs(s, times, states);
        let s = &ws.s[..db];
        let pre = &mut ws.pre[..wb];
        let h = &mut ws.h[..wb];

        // Forward, keeping tanh(a_i) for the reverse pass.
        for (l, (layer, tanh)) in self.layers.iter().zip(ws.tanh.iter_mut()).enumerate() {
            let tanh = &mut tanh[..wb];
            if l == 0 && (depth > 1 || value.is_some()) {
                // h₀ = σ(K₀ s + b₀), evaluated in place.
                self.layer_product(0, s, cols, h, &mut ws.single)?;
                self.activate(h, layer.bias, tanh);
                continue;
            }
            // a_l − b_l = K_l s (l = 0) or K_l h_{l−1}.
            self.layer_product(l, if l == 0 { s } else { &*h }, cols, pre, &mut ws.single)?;
            if l + 1 < depth || value.is_some() {
                self.activate(pre, layer.bias, tanh);
                for (hj, &sigma) in h.iter_mut().zip(pre.iter()) {
                    *hj += gamma * sigma;
                }
            } else {
                // The last layer's σ only enters φ.
                self.activate_tanh(pre, layer.bias, tanh);
            }
        }

        // Head: φ = wᵀh + ½‖As‖² + cᵀs + b.
        let as_ = &mut ws.as_[..rb];
        self.head_product(s, cols, as_)?;
        if let Some(value) = value {
            for (((v, hc), ac), sc) in value
                .iter_mut()
                .zip(h.chunks_exact(w))
                .zip(as_.chunks_exact(r))
                .zip(s.chunks_exact(d))
            {
                *v = dot(self.w, hc) + 0.5 * dot(ac, ac) + dot(self.c, sc) + self.b;
            }
        }

        // Reverse: g_L = w, g_{i−1} = g_i + γ K_iᵀ(tanh(a_i) ⊙ g_i).
        let g = &mut ws.g[..wb];
        let u = &mut ws.u[..wb];
        for gc in g.chunks_exact_mut(w) {
            gc.copy_from_slice(self.w);
        }
        for (l, tanh) in ws.tanh.iter().enumerate().rev() {
            let scale = if l == 0 { 1.0 } else { gamma };
            for ((uj, &gj), &tj) in u.iter_mut().zip(g.iter()).zip(&tanh[..wb]) {
                *uj = scale * tj * gj;
            }
            if l > 0 {
                self.add_input_cotangent(l, u, cols, g, &mut ws.single)?;
            }
        }
        // ∇_sφ = c + K₀ᵀ u₀ + Aᵀ(A s).
        let grad_s = &mut ws.grad_s[..db];
        for gc in grad_s.chunks_exact_mut(d) {
            gc.copy_from_slice(self.c);
        }
        self.add_input_cotangent(0, u, cols, grad_s, &mut ws.single)?;
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?.t(),
            MatRef::col_major(as_, r, cols)?,
            1.0,
            MatMut::col_major(grad_s, d, cols)?,
        )?;
        for ((gs, gz), td) in grad_s
            .chunks_exact(d)
            .zip(out.grad_z.chunks_exact_mut(n))
            .zip(time_derivative.iter_mut())
        {
            let (z_part, t_part) = gs.split_at(n);
            gz.copy_from_slice(z_part);
            *td = t_part.first().copied().unwrap_or(0.0);
        }
        if blocks > 1 {
            sum_blocks(&ws.block_time[..cols], blocks, out.time_derivative);
            if let Some(v) = out.value {
                sum_blocks(&ws.block_value[..cols], blocks, v);
            }
        }
        Ok(())
    }
}

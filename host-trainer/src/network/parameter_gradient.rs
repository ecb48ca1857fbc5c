//! The value's parameter gradient ∇_θ Σ_b c_b φ_θ(t_b, z_b), for the terminal-value
//! penalty (`engine::penalty`).
//!
//! Plain reverse mode through the forward pass of the module documentation of
//! [`super`], with g_i = ∂φ/∂h_i:
//!
//! ```text
//! w̄ = Σ c h_L,   Ā = Σ c (A s) sᵀ,   c̄ = Σ c s,   b̄ = Σ c
//! g_L = c w;  for i = L … 1:  ā_i = γ tanh(a_i) ⊙ g_i,  K̄_i += ā_i h_{i−1}ᵀ,
//!                             b̄_i += ā_i,  g_{i−1} = g_i + K_iᵀ ā_i
//! ā₀ = tanh(a₀) ⊙ g₀,   K̄₀ += ā₀ sᵀ,   b̄₀ += ā₀
//! ```
//!
//! Every layer's output h_l is kept (in the first half of the workspace's X_l), since
//! K̄_l needs h_{l−1}.

use super::{add_column_sums, check_len, BatchNetwork, BatchNetworkError, NetworkWorkspace};

impl BatchNetwork<'_> {
    /// The parameter gradient of the value itself: adds ∇_θ Σ_b c_b φ_θ(t_b, z_b) to
    /// `param_grad` for weights c_b (length B). The terminal-value penalty uses it
    /// (`engine::penalty`). Plain reverse mode, with g_i = ∂φ/∂h_i:
    ///
    /// ```text
    /// w̄ = Σ c h_L,   Ā = Σ c (A s) sᵀ,   c̄ = Σ c s,   b̄ = Σ c
    /// g_L = c w;  for i = L … 1:  ā_i = γ tanh(a_i) ⊙ g_i,  K̄_i += ā_i h_{i−1}ᵀ,
    ///                             b̄_i += ā_i,  g_{i−1} = g_i + K_iᵀ ā_i
    /// ā₀ = tanh(a₀) ⊙ g₀,   K̄₀ += ā₀ sᵀ,   b̄₀ += ā₀
    /// ```
    pub fn value_parameter_gradient(
        &self,
        times: &[f64],
        states: &[f64],
        weights: &[f64],
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (_, d, w, r) = self.dims();
        check_len("weights", weights, times.len())?;
        // A shared network: every block column has its state's weight.
        let weights = self.per_column(weights, &mut ws.block_value);
        check_len("param_grad", param_grad, self.layout.count)?;
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);
        let depth = self.layers.len();
        let lay = &self.layout;

        let s = &mut ws.s[..db];
        self.fill_inputs(s, times, states);
        let s = &ws.s[..db];
        // Forward, keeping every layer's output h_l (in the first half of ws.x[l]) and
        // tanh(a_l).
        let pre = &mut ws.pre[..wb];
        for l in 0..depth {
            let layer = self.layers[l];
            let (x_prev, x_rest) = ws.x.split_at_mut(l);
            let h = &mut x_rest[0][..wb];
            let tanh = &mut ws.tanh[l][..wb];
            if l == 0 {
                // h₀ = σ(K₀ s + b₀), evaluated in place.
                self.layer_product(l, s, cols, h, &mut ws.single)?;
                self.activate(h, layer.bias, tanh);
            } else {
                let hp = &x_prev[l - 1][..wb];
                self.layer_product(l, hp, cols, pre, &mut ws.single)?;
                self.activate(pre, layer.bias, tanh);
                // h_l = h_{l−1} + γ σ(a_l).
                for ((hj, &hpj), &sigma) in h.iter_mut().zip(hp).zip(pre.iter()) {
                    *hj = hpj + gamma * sigma;
                }
            }
        }

        // Head.
        let as_ = &mut ws.as_[..rb];
        self.head_product(s, cols, as_)?;
        {
            let h_last = &ws.x[depth - 1][..wb];
            let wbar = &mut param_grad[lay.w.range()];
            for (hc, &cb) in h_last.chunks_exact(w).zip(weights) {
                for (gw, &x) in wbar.iter_mut().zip(hc) {
                    *gw += cb * x;
                }
            }
        }
        {
            let abar = &mut param_grad[lay.a.range()];
            for ((ac, sc), &cb) in as_.chunks_exact(r).zip(s.chunks_exact(d)).zip(weights) {
                for (row, &ai) in abar.chunks_exact_mut(d).zip(ac) {
                    for (ga, &sj) in row.iter_mut().zip(sc) {
                        *ga += cb * ai * sj;
                    }
                }
            }
        }
        {
            let cbar = &mut param_grad[lay.c.range()];
            for (sc, &cb) in s.chunks_exact(d).zip(weights) {
                for (gc, &x) in cbar.iter_mut().zip(sc) {
                    *gc += cb * x;
                }
            }
        }
        if let Some(bbar) = param_grad
            .get_mut(lay.b.range())
            .and_then(|b| b.first_mut())
        {
            *bbar += weights.iter().sum::<f64>();
        }

        // Reverse: g_L = c w.
        let g = &mut ws.g[..wb];
        let u = &mut ws.u[..wb];
        for (gc, &cb) in g.chunks_exact_mut(w).zip(weights) {
            for (gj, &wj) in gc.iter_mut().zip(self.w) {
                *gj = cb * wj;
            }
        }
        for l in (0..depth).rev() {
            let scale = if l == 0 { 1.0 } else { gamma };
            for ((uj, &gj), &tj) in u.iter_mut().zip(g.iter()).zip(&ws.tanh[l][..wb]) {
                *uj = scale * tj * gj;
            }
            let (kinfo, binfo) = lay.layers[l];
            add_column_sums(&mut param_grad[binfo.range()], u);
            if l == 0 {
                self.add_weight_gradient(
                    l,
                    u,
                    s,
                    cols,
                    &mut param_grad[kinfo.range()],
                    &mut ws.single,
                )?;
            } else {
                let hp = &ws.x[l - 1][..wb];
                self.add_weight_gradient(
                    l,
                    u,
                    hp,
                    cols,
                    &mut param_grad[kinfo.range()],
                    &mut ws.single,
                )?;
                self.add_input_cotangent(l, u, cols, g, &mut ws.single)?;
            }
        }
        Ok(())
    }
}

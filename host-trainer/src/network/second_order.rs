//! The second-order pass: ∇_θψ and ∇_zψ for ψ(θ, s) = Σ_b ⟨v_b, ∇_sφ_θ(s_b)⟩.
//!
//! The discrete adjoint needs, per step, θ̄ += ∇_θ⟨p̄, ∇_zφ_θ(t_k, z_k)⟩ and
//! λ_k += ∇²_zzφ·p̄. Both are the gradient of the directional derivative ψ of φ along
//! v = (p̄, τ) (τ = 0 except for the HJB-residual penalty). ψ is computed by a forward
//! tangent pass, primal a_i, h_i and tangents ȧ_i, ḣ_i side by side,
//!
//! ```text
//! ȧ₀ = K₀ v,            ḣ₀ = tanh(a₀) ⊙ ȧ₀
//! ȧ_i = K_i ḣ_{i−1},    ḣ_i = ḣ_{i−1} + γ tanh(a_i) ⊙ ȧ_i
//! ψ = wᵀ ḣ_L + (A s)ᵀ(A v) + cᵀ v
//! ```
//!
//! then reverse mode through it, with μ_i = ∂ψ/∂h_i and β_i = ∂ψ/∂ḣ_i (μ_L = 0,
//! β_L = w), ǡ_i the cotangent of ȧ_i and ā_i that of a_i:
//!
//! ```text
//! w̄ = Σ_b ḣ_L,   Ā = Σ_b A(v sᵀ + s vᵀ),   c̄ = Σ_b v,   s̄ = AᵀA v
//! for i = L … 1:
//!     ǡ_i = γ tanh(a_i) ⊙ β_i
//!     ā_i = γ [tanh(a_i) ⊙ μ_i + σ''(a_i) ⊙ ȧ_i ⊙ β_i]
//!     K̄_i += ā_i h_{i−1}ᵀ + ǡ_i ḣ_{i−1}ᵀ,   b̄_i += ā_i
//!     μ_{i−1} = μ_i + K_iᵀ ā_i,   β_{i−1} = β_i + K_iᵀ ǡ_i
//! ǡ₀ = tanh(a₀) ⊙ β₀,   ā₀ = tanh(a₀) ⊙ μ₀ + σ''(a₀) ⊙ ȧ₀ ⊙ β₀
//! K̄₀ += ā₀ sᵀ + ǡ₀ vᵀ,   b̄₀ += ā₀,   s̄ += K₀ᵀ ā₀
//! ∇²_zzφ · p̄ = s̄[0 … n−1]
//! ```
//!
//! With X_i = [h_i | ḣ_i] and E_i = [ā_i | ǡ_i] stored as W × 2B matrices, each of a
//! layer's three W × W products is one GEMM: Y = K_i X_{i−1} (`layer_product`),
//! K̄_i += E_i X_{i−1}ᵀ (`add_weight_gradient`), [μ | β] += K_iᵀ E_i
//! (`add_input_cotangent`).

use super::gemm::{gemm, MatMut, MatRef};
use super::{add_column_sums, check_len, BatchNetwork, BatchNetworkError, NetworkWorkspace};

impl BatchNetwork<'_> {
    /// The second-order pass: for cotangents p̄_b (n × B column-major), adds
    /// ∇_θ Σ_b ⟨p̄_b, ∇_zφ(t_b, z_b)⟩ to `param_grad` (same layout as the parameters) and
    /// writes ∇_z⟨p̄_b, ∇_zφ(t_b, z_b)⟩ = ∇²_zzφ(t_b, z_b)·p̄_b into `hvp` (n × B,
    /// overwritten). See the module documentation for the derivation.
    pub fn second_order(
        &self,
        times: &[f64],
        states: &[f64],
        cotangents: &[f64],
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
        hvp: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        self.second_order_with_time(times, states, cotangents, None, ws, param_grad, hvp)
    }

    /// [`BatchNetwork::second_order`] with a cotangent on ∂_tφ too: with v_b = (p̄_b, τ_b),
    /// adds ∇_θ Σ_b ⟨v_b, ∇_sφ(t_b, z_b)⟩ = ∇_θ Σ_b (⟨p̄_b, ∇_zφ⟩ + τ_b ∂_tφ) to
    /// `param_grad` and writes its z-gradient ∇²_zzφ·p̄_b + τ_b ∇_z∂_tφ into `hvp`. The
    /// derivation in the module documentation holds for any v; `None` is τ = 0. The
    /// HJB-residual penalty uses it (`engine::penalty`).
    #[allow(clippy::too_many_arguments)]
    pub fn second_order_with_time(
        &self,
        times: &[f64],
        states: &[f64],
        cotangents: &[f64],
        time_cotangents: Option<&[f64]>,
        ws: &mut NetworkWorkspace,
        param_grad: &mut [f64],
        hvp: &mut [f64],
    ) -> Result<(), BatchNetworkError> {
        let cols = self.columns(times, states, ws)?;
        let (n, d, w, r) = self.dims();
        check_len("cotangents", cotangents, n * cols)?;
        if let Some(tc) = time_cotangents {
            check_len("time_cotangents", tc, times.len())?;
        }
        let blocks = self.columns_per_state();
        check_len("hvp", hvp, n * cols)?;
        check_len("param_grad", param_grad, self.layout.count)?;
        let gamma = self.step();
        let (wb, db, rb) = (w * cols, d * cols, r * cols);
        let depth = self.layers.len();

        // SV = [S | V], d × 2B: S = (z_b, t_b), V = (p̄_b, τ_b).
        let sv = &mut ws.sv[..2 * db];
        {
            let (s, v) = sv.split_at_mut(db);
            self.fill_inputs(s, times, states);
            for (b, (vc, pc)) in v
                .chunks_exact_mut(d)
                .zip(cotangents.chunks_exact(n))
                .enumerate()
            {
                let (vz, vt) = vc.split_at_mut(n);
                vz.copy_from_slice(pc);
                // Each block column has its state's time cotangent.
                let tau = time_cotangents.and_then(|tc| tc.get(b / blocks)).copied();
                vt.fill(tau.unwrap_or(0.0));
            }
        }
        let sv = &ws.sv[..2 * db];

        // Forward, primal and tangent together: Y = K_i X_{i−1}.
        let y = &mut ws.y[..2 * wb];
        for l in 0..depth {
            let layer = self.layers[l];
            let (x_prev, x_rest) = ws.x.split_at_mut(l);
            let x = &mut x_rest[0][..2 * wb];
            // X_{l−1}: [S | V] for l = 0.
            let xp = if l == 0 {
                None
            } else {
                Some(&x_prev[l - 1][..2 * wb])
            };
            self.layer_product(l, xp.unwrap_or(sv), 2 * cols, y, &mut ws.single)?;
            let (y_p, y_t) = y.split_at_mut(wb);
            let (x_p, x_t) = x.split_at_mut(wb);
            let tanh = &mut ws.tanh[l][..wb];
            let sig2 = &mut ws.sig2[l][..wb];
            let adot = &mut ws.adot[l][..wb];
            // h_L (the last layer's primal) is never used: ψ needs only ḣ_L, so the last
            // layer evaluates tanh alone and σ stays unused in y_p (and x_p unwritten).
            let last = l + 1 == depth;
            if last {
                self.activate_tanh(y_p, layer.bias, tanh);
            } else {
                self.activate(y_p, layer.bias, tanh);
            }
            // σ'' = 1 − tanh²: one transcendental fewer than `log_cosh_second_derivative`;
            // the absolute error (≤ 2⁻⁵²) is all a gradient needs (the lost relative
            // accuracy is where σ'' ≈ 0). ȧ_l is kept from y_t for the reverse pass.
            let rows = y_p
                .iter()
                .zip(y_t.iter())
                .zip(tanh.iter())
                .zip(sig2.iter_mut())
                .zip(adot.iter_mut());
            match xp {
                // h₀ = σ(a₀), ḣ₀ = tanh(a₀) ⊙ ȧ₀.
                None => {
                    for (((((&sigma, &yt), &tau), s2j), adj), (xpj, xtj)) in
                        rows.zip(x_p.iter_mut().zip(x_t.iter_mut()))
                    {
                        *s2j = 1.0 - tau * tau;
                        *adj = yt;
                        *xpj = sigma;
                        *xtj = tau * yt;
                    }
                }
                // h_l = h_{l−1} + γ σ(a_l), ḣ_l = ḣ_{l−1} + γ tanh(a_l) ⊙ ȧ_l.
                Some(xp) => {
                    let (xp_p, xp_t) = xp.split_at(wb);
                    for ((((((&sigma, &yt), &tau), s2j), adj), (xpj, xtj)), (&hp, &hdp)) in rows
                        .zip(x_p.iter_mut().zip(x_t.iter_mut()))
                        .zip(xp_p.iter().zip(xp_t))
                    {
                        *s2j = 1.0 - tau * tau;
                        *adj = yt;
                        if !last {
                            *xpj = hp + gamma * sigma;
                        }
                        *xtj = hdp + gamma * tau * yt;
                    }
                }
            }
        }

        let lay = &self.layout;
        // Head: w̄ = Σ ḣ_L; Ā += (A v) sᵀ + (A s) vᵀ; c̄ += Σ v; s̄ = Aᵀ(A v).
        {
            let x_last = &ws.x[depth - 1][..2 * wb];
            let (_, hdot) = x_last.split_at(wb);
            add_column_sums(&mut param_grad[lay.w.range()], hdot);
        }
        let asv = &mut ws.asv[..2 * rb];
        self.head_product(sv, 2 * cols, asv)?;
        let (as_, av) = asv.split_at(rb);
        let (s, v) = sv.split_at(db);
        {
            let abar = &mut param_grad[lay.a.range()];
            gemm(
                1.0,
                MatRef::col_major(av, r, cols)?,
                MatRef::col_major(s, d, cols)?.t(),
                1.0,
                MatMut::row_major(abar, r, d)?,
            )?;
            gemm(
                1.0,
                MatRef::col_major(as_, r, cols)?,
                MatRef::col_major(v, d, cols)?.t(),
                1.0,
                MatMut::row_major(abar, r, d)?,
            )?;
        }
        add_column_sums(&mut param_grad[lay.c.range()], v);
        let sbar = &mut ws.sbar[..db];
        gemm(
            1.0,
            MatRef::row_major(self.a, r, d)?.t(),
            MatRef::col_major(av, r, cols)?,
            0.0,
            MatMut::col_major(sbar, d, cols)?,
        )?;

        // Reverse through the layers. G = [μ | β], starting at μ_L = 0, β_L = w.
        let gbar = &mut ws.gbar[..2 * wb];
        {
            let (mu, beta) = gbar.split_at_mut(wb);
            mu.fill(0.0);
            for bc in beta.chunks_exact_mut(w) {
                bc.copy_from_slice(self.w);
            }
        }
        let e = &mut ws.e[..2 * wb];
        for l in (0..depth).rev() {
            let scale = if l == 0 { 1.0 } else { gamma };
            {
                let (mu, beta) = gbar.split_at(wb);
                let (e_a, e_adot) = e.split_at_mut(wb);
                let tanh = &ws.tanh[l][..wb];
                let sig2 = &ws.sig2[l][..wb];
                let adot = &ws.adot[l][..wb];
                for ((((((ea, ead), &m), &b), &t), &s2), &ad) in e_a
                    .iter_mut()
                    .zip(e_adot.iter_mut())
                    .zip(mu)
                    .zip(beta)
                    .zip(tanh)
                    .zip(sig2)
                    .zip(adot)
                {
                    *ead = scale * t * b;
                    *ea = scale * (t * m + s2 * ad * b);
                }
            }
            let (kinfo, binfo) = lay.layers[l];
            // b̄_l += Σ_b ā_l.
            add_column_sums(&mut param_grad[binfo.range()], &e[..wb]);
            if l == 0 {
                // K̄₀ += E₀ [S | V]ᵀ,  s̄ += K₀ᵀ ā₀.
                self.add_weight_gradient(
                    l,
                    e,
                    sv,
                    2 * cols,
                    &mut param_grad[kinfo.range()],
                    &mut ws.single,
                )?;
                self.add_input_cotangent(l, &e[..wb], cols, sbar, &mut ws.single)?;
            } else {
                // K̄_l += E_l X_{l−1}ᵀ,  [μ | β] += K_lᵀ E_l.
                let xp = &ws.x[l - 1][..2 * wb];
                self.add_weight_gradient(
                    l,
                    e,
                    xp,
                    2 * cols,
                    &mut param_grad[kinfo.range()],
                    &mut ws.single,
                )?;
                self.add_input_cotangent(l, e, 2 * cols, gbar, &mut ws.single)?;
            }
        }
        for (sc, hc) in sbar.chunks_exact(d).zip(hvp.chunks_exact_mut(n)) {
            hc.copy_from_slice(&sc[..n]);
        }
        Ok(())
    }
}

//! Forward-mode automatic differentiation: every derivative of [`crate::Problem`] and
//! [`crate::TrainingProblem`] from a model's primal methods (`dynamics`, `running_cost`,
//! `terminal_cost`) alone.
//!
//! A model written generically over [`Real`](crate::Real) can be evaluated over dual
//! numbers, and that gives its derivatives. This module provides
//!
//! * [`Dual`]`<S>` (value + one tangent) and [`HyperDual`]`<S>` = `Dual<Dual<S>>` (two
//!   infinitesimals, for second derivatives), both implementing
//!   [`Real`](crate::Real);
//! * one function per derivative that [`crate::Problem`] and [`crate::TrainingProblem`]
//!   list ([`dynamics_vjp_z`],
//!   [`hamiltonian_grad_u`], [`hamiltonian_hess_uu`], …), with exactly that method's
//!   meaning, argument order and output convention (outputs overwritten; every slice
//!   length-checked, a wrong length gives [`DimensionError`](crate::DimensionError),
//!   never a panic), plus the model over the dual type as the first argument and an
//!   [`AutodiffScratch`] (the caller's buffers: no allocation) as the last;
//! * vector mode: [`DualN`]`<S, K>` (one value, `K` tangents) and [`lanes`], the same
//!   functions with `K` seeds per model pass (and the same numbers), plus
//!   [`lanes::hamiltonian_hess_uu_row_sums`], a diagonal Hessian in one pass;
//! * [`PrimalProblem`], the problem without its derivatives (the built-in models
//!   implement it, any other [`crate::Problem`] is one through [`PrimalOf`]),
//!   [`GenericModel`], a model that can be rebuilt over any scalar, and [`Autodiff`],
//!   which turns such a model into a whole [`crate::Problem`] and
//!   [`crate::TrainingProblem`] with stack scratch.
//!
//! **Why a dual type of our own.** `num-dual` is not `no_std`, and the orphan rule
//! forbids implementing this crate's [`Real`](crate::Real) for its types anywhere but
//! here (neither the trait nor the type would be local); the models only need the
//! operations of [`Real`](crate::Real), so a small type does.
//!
//! # The mathematics
//!
//! Over `Dual<S>`, every quantity `x` carries `x + ẋε` with ε² = 0, and each operation
//! applies the chain rule to the tangent (the rules: [`Dual`]).
//! Seeding the inputs with a direction `v` (z + vε) makes every output's tangent its
//! directional derivative along `v`. With 𝓗 = −⟨p, f⟩ − L and g = ∇_u𝓗:
//!
//! | function | seed (tangent of the inputs) | read | passes |
//! |---|---|---|---|
//! | [`dynamics_vjp_z`] (∂_z f)ᵀλ | z_i: e_i, for each i | out_i = ⟨λ, ḟ⟩ | n × f |
//! | [`dynamics_vjp_u`] (∂_u f)ᵀλ | u_j: e_j, for each j | out_j = ⟨λ, ḟ⟩ | m × f |
//! | [`dynamics_jvp_u`] (∂_u f)w | u: w | out = ḟ | 1 × f |
//! | [`running_cost_grad_z`], [`running_cost_with_grad_z`] | z_i: e_i | out_i = L̇ (and L's value) | n × L |
//! | [`running_cost_grad_u`] | u_j: e_j | out_j = L̇ | m × L |
//! | [`terminal_cost_grad`] | z_i: e_i | out_i = Ġ | n × G |
//! | [`hamiltonian_grad_u`] g | u_j: e_j | g_j = −⟨p, ḟ⟩ − L̇ | m × (f + L) |
//! | [`dynamics_vjp_z_and_running_cost_grad_z`] | z_i: e_i | ⟨λ, ḟ⟩ and L̇ | n × (f + L) |
//!
//! A forward pass gives one column of a Jacobian, so a vector-Jacobian product costs as
//! many passes as the Jacobian has columns (n for ∂_z, m for ∂_u); a Jacobian-vector
//! product costs one. One pass seeded on z_i gives ∂f/∂z_i and ∂L/∂z_i together; one
//! seeded on u_j gives ∂f/∂u_j and ∂L/∂u_j, which is why g costs m passes of (f + L)
//! and not 2m.
//!
//! Over `HyperDual<S>`, `x = a + bε₁ + cε₂ + dε₁ε₂` (ε₁² = ε₂² = 0, ε₁ε₂ ≠ 0): seeding
//! ε₁ along `v` and ε₂ along `w` gives, in the ε₁ε₂ part of a scalar output `F`, the
//! mixed second derivative `vᵀ ∇²F w`. Applied to 𝓗:
//!
//! | function | ε₁ | ε₂ | read | passes |
//! |---|---|---|---|---|
//! | [`hamiltonian_hess_uu`] ∇²_uu𝓗 | u_j | u_k (j ≤ k) | H_jk = H_kj | m(m+1)/2 × (f + L) |
//! | [`hamiltonian_hess_uu_diag`] | u_j | u_j | H_jj | m × (f + L) |
//! | [`hamiltonian_grad_u_vjp_z`] (∂_z g)ᵀw | u: w | z_i | Σ_j w_j ∂²𝓗/∂u_j∂z_i | n × (f + L) |
//!
//! (The ε₁ε₂ part of 𝓗 is read as −⟨p, f_{ε₁ε₂}⟩ − L_{ε₁ε₂}, p a constant.)
//!
//! # Cost
//!
//! A product of duals is 3 products and an addition, of hyper-duals 9 and 5, and each
//! elementary function also evaluates its derivative (sin evaluates cos). The scalar
//! functions above make one model pass per seed, and every pass recomputes every value:
//! against the hand-written derivatives, which exploit the models' structure, they took
//! 15–33× as long for the quadrotor's (∂_z f)ᵀλ, 60–80× for its (∂_z g)ᵀw, and 25–55×
//! and 930–1200× for 5 bicycles' (n = 20 hyper-dual passes through the whole running
//! cost, pair kernels and reference trajectories included, for a few products per
//! bicycle by hand).
//!
//! [`Autodiff`] therefore uses [`lanes`]: `K` seeds per pass over [`DualN`], so that a
//! pass computes the values (with their `sin`, `exp`, …) once for `K` columns, and
//! operations on constants only (most of a pass seeded on u: the bicycles' interaction
//! and tracking terms) skip the tangents. A model that claims a diagonal Hessian gets
//! it as `H 1` in ⌈m / K⌉ passes instead of m. With `K = m` (one pass for ∇_u𝓗, which
//! the control solve calls at every iteration), per call on 5 bicycles (`K = 10`,
//! x86-64, a loaded 2-core machine, roughly): ∇_u𝓗 1.2 µs (hand-written 45 ns; one
//! primal evaluation of L alone is 0.5–0.66 µs, 30 of its 40 libm calls the reference
//! lanes' constants), the diagonal Hessian 2.7 µs (70 ns), (∂_z g)ᵀw 6.4 µs (45–70 ns;
//! it was about 45 µs), (∂_z f)ᵀλ 1.0 µs (110 ns), ∇_z L 1.9 µs (0.5 µs). Tried and
//! dropped: `K = 5` (more instructions in every one of them), `K = 20` (the epoch 26 %
//! slower: every operation that depends on a seed pays for 20 lanes), the second-order
//! lanes' inner infinitesimal as a `DualN<S, 1>` with its own constant flag (the
//! diagonal Hessian 40 % slower), and leaving a constant argument's terms out of
//! `+ − · /` (the branches cost more instructions than they saved: the Hessian's pass
//! +38 %).
//!
//! **An epoch** (what matters: the network's products dominate it). `host-trainer bench
//! --autodiff` times each preset's epoch (its batch, solve, gradient mode and f32
//! products; 3 timed epochs of each, interleaved, fastest of each) with the hand-written
//! model and with it wrapped in `Autodiff` (quadrotor `K = 4`, 5 bicycles `K = 10`),
//! so that every training derivative and the solve's ∇_u𝓗 come from AD:
//!
//! ```text
//! cargo run --release -p host-trainer -- bench --autodiff --presets quadrotor,bicycles5
//! ```
//!
//! On this 2-core machine shared with other builds (load 2.6–4.6, so the seconds vary by
//! up to 2.7× between runs; the ratio, from interleaved epochs, much less), before
//! vector mode (scalar passes):
//!
//! ```text
//! autodiff quadrotor: 0.386 s per epoch hand-written, 0.513 s with automatic differentiation (1.33×)
//! autodiff 5 bicycles: 0.424 s per epoch hand-written, 2.883 s with automatic differentiation (6.80×)
//! ```
//!
//! and the same build against the vector-mode one, alternately at one load (2.6–3.5):
//! quadrotor 1.49× and 1.53× before, 1.37× and 1.32× after; 5 bicycles 7.98× and 8.90×
//! before, 2.04× and 1.84× after. At a lighter load (about 3):
//!
//! ```text
//! autodiff quadrotor: 0.141 s per epoch hand-written, 0.171 s with automatic differentiation (1.21×)
//! autodiff 5 bicycles: 0.141 s per epoch hand-written, 0.295 s with automatic differentiation (2.09×)
//! ```
//!
//! (each line goes on with the gradients' difference: within 8.6e-17 and 7.9e-17 of
//! the hand-written, relative to the largest entry; the losses within 0 and 1.3e-16).
//! The quadrotor is within the 1.5× of issue 23; 5 bicycles are not (about 2×). What is
//! left there is the number of passes per (sample, step), each at least one primal
//! evaluation of the running cost: about 4.6 of ∇_u𝓗 (Newton's 1.6 iterations, the
//! map's g after the solve, jfb's g again in the adjoint), 2.6 diagonal Hessians,
//! two (∂_z g)ᵀw and two ∇_z L passes and one each of ∇_u L, (∂_u f)ᵀλ and (∂_z f)ᵀλ.
//! The [`TrainingProblem`](crate::TrainingProblem) interface gives the wrapper one
//! derivative per call and no state, so a pass cannot serve two calls (Newton's g at a
//! candidate and its Hessian at the same point next iteration; the solve's g at u* and the adjoint's);
//! and forward mode computes every first-order tangent of the z-only terms in a pass
//! seeded on z, where the hand-written (∂_z g)ᵀw knows they do not depend on u.
//!
//! **A split running cost.** Where a model splits L = ℓ(t, z) + c(t, z, u)
//! ([`PrimalProblem::control_cost`]; the bicycles do: c = ½‖u‖², ℓ their tracking and
//! interaction terms), the passes seeded on u (∇_u𝓗, the Newton diagonal, ∇²_uu𝓗,
//! (∂_z g)ᵀw, ∇_u L) evaluate f and c only. Counted in instructions, which do not depend
//! on the machine's load (one rayon thread, `valgrind --tool=callgrind host-trainer bench
//! --autodiff --quick --presets bicycles5`: B = 5, one epoch of each, the instructions of
//! each `Engine::loss_and_gradient`): hand-written 74.7 M, AD 153.1 M (2.05×) before the
//! split, **123.7 M (1.66×)** with it. Still above 1.5×. Tried with the split and dropped:
//! `K = 20` (one pass for ∇_z L and (∂_z g)ᵀw instead of two, but 20 lanes in every
//! seeded operation): 151.3 M. The lever that is left is the one above: one pass for
//! Newton's g and diagonal at a candidate (the diagonal pass carries g in its
//! first-order part), which needs the solve to ask for both at once. Counted from the
//! same profile, it would save about nothing here: a solve makes 1.6 candidates on
//! average, so the fused pass would replace about 2.6 evaluations of g by 2.6 diagonals
//! where 1.6 are made today, one more diagonal per solve against the g's it saves.
//!
//! Instructions overstate the wrapper's cost: the zeroing of its stack scratch
//! (`with_second_lanes`, 8.8 KiB for 5 bicycles) is a `rep stosb`, which callgrind counts
//! byte by byte (about 30 M of the 407 M of that run). In time, on the idle machine
//! (2026-12-24, five runs of `bench --autodiff --presets bicycles5,quadrotor`, the
//! presets' batches, docs/perf/bench/2026-12-24-autodiff): 5 bicycles **1.50×** at the
//! median (1.46–1.54×), the quadrotor 1.18× (1.08–1.25×). So 5 bicycles sit at issue 23's
//! 1.5×, not clearly under it.
//!
//! # Conventions
//!
//! * Values are computed exactly as over `S`: a model's dual evaluation has, in its value
//!   parts, the bits of its evaluation over `S` (for f32, except
//!   [`Real::log_cosh_tanh`](crate::Real::log_cosh_tanh), which `f32` overrides with
//!   its own approximation and `Dual<f32>` keeps at the trait's libm default).
//! * Where a function has no derivative, the one of the branch taken (`max`, `min`,
//!   `clamp_to`: the chosen argument's, `self`'s at a tie or on a bound; `abs` at 0: 0),
//!   and constants stay constants (`sqrt(0)`, `atan2(0, 0)` of constants have tangent
//!   0). `PartialOrd` compares values only, so model code branches as over `S`.
//! * Non-finite inputs give non-finite outputs wherever the derivative depends on them.
//!   For the built-in models this is tested entry by entry: with a NaN or ±∞ in any
//!   coordinate of t, z, u, p, λ or w, every output entry that the hand-written
//!   derivative makes non-finite is non-finite by AD too. AD may make more entries
//!   non-finite than the hand-written code does: a NaN value times a structural zero
//!   tangent is NaN, where the hand-written formula skips the zero.
//!
//! # Example
//!
//! ```
//! use controller_core::autodiff::{self, scratch_len, AutodiffScratch, Dual, HyperDual};
//! use controller_core::{Bicycles, Problem, TrainingProblem};
//!
//! let b = Bicycles::<f64>::new(2); // n = 8, m = 4
//! let (bd, bh) = (b.cast::<Dual<f64>>(), b.cast::<HyperDual<f64>>());
//! let mut first = [Dual::default(); scratch_len(8, 4)];
//! let mut second = [HyperDual::default(); scratch_len(8, 4)];
//! let mut scratch = AutodiffScratch::new(&mut first, &mut second);
//!
//! let (t, z, p, u) = (0.5, [0.3; 8], [0.1; 8], [0.2; 4]);
//! let mut g = [0.0; 4];
//! autodiff::hamiltonian_grad_u(&bd, t, &z, &p, &u, &mut g, &mut scratch).unwrap();
//! let mut h = [0.0; 16];
//! autodiff::hamiltonian_hess_uu(&bh, t, &z, &p, &u, &mut h, &mut scratch).unwrap();
//!
//! let (mut g_hand, mut h_hand) = ([0.0; 4], [0.0; 16]);
//! b.hamiltonian_grad_u(t, &z, &p, &u, &mut g_hand).unwrap();
//! b.hamiltonian_hess_uu(t, &z, &p, &u, &mut h_hand).unwrap();
//! assert!(g.iter().zip(&g_hand).all(|(a, b)| (a - b).abs() < 1e-14));
//! assert!(h.iter().zip(&h_hand).all(|(a, b)| (a - b).abs() < 1e-14));
//! ```

mod derivatives;
mod dual;
mod dual_n;
pub mod lanes;
mod primal;
mod wrapper;

pub use derivatives::{
    dynamics_jvp_u, dynamics_vjp_u, dynamics_vjp_z, dynamics_vjp_z_and_running_cost_grad_z,
    hamiltonian_grad_u, hamiltonian_grad_u_vjp_z, hamiltonian_hess_uu, hamiltonian_hess_uu_diag,
    running_cost_grad_u, running_cost_grad_z, running_cost_with_grad_z, scratch_len,
    terminal_cost_grad, AutodiffScratch,
};
pub use dual::{Dual, HyperDual};
pub use dual_n::DualN;
pub use lanes::{HyperDualN, LaneScratch};
pub use primal::{GenericModel, PrimalOf, PrimalProblem};
pub use wrapper::{Autodiff, DEFAULT_LANES};

//! The value network φ_θ(t, z) of the paper and its gradient, on fixed-size storage.
//!
//! # The function
//!
//! With s = (z, t) ∈ R^d, d = n + 1 (the time is the **last** coordinate and is not
//! scaled),
//!
//! ```text
//! φ_θ(s) = wᵀ N(s) + ½ sᵀ(AᵀA) s + cᵀ s + b
//! ```
//!
//! where A ∈ R^{r×d}, c ∈ R^d, b ∈ R, w ∈ R^W and N: R^d → R^W is a residual network
//! of depth nTh ≥ 1 and width W:
//!
//! ```text
//! a₀ = K₀ s + b₀,                 h₀ = σ(a₀)                       (K₀ ∈ R^{W×d})
//! a_i = K_i h_{i−1} + b_i,        h_i = h_{i−1} + (1/(nTh−1)) σ(a_i)   (K_i ∈ R^{W×W}),
//!                                  i = 1 … nTh−1
//! N(s) = h_{nTh−1}
//! ```
//!
//! (with nTh = 1 there is no residual layer and N(s) = h₀). The activation is the
//! antiderivative of tanh, evaluated in a form that cannot overflow:
//!
//! ```text
//! σ(x) = log(eˣ + e⁻ˣ) = |x| + ln(1 + e^{−2|x|}),   σ'(x) = tanh x,   σ''(x) = 1 − tanh² x.
//! ```
//!
//! (σ(x) = ln cosh x + ln 2; the constant ln 2 is part of the paper's definition.)
//!
//! # The gradient
//!
//! ∇_sφ is computed by hand-written reverse mode, which costs one more pass over the
//! weights than the forward pass:
//!
//! ```text
//! g ← w
//! for i = nTh−1 down to 1:   g ← g + (1/(nTh−1)) K_iᵀ (tanh(a_i) ⊙ g)
//! ∇_s φ = K₀ᵀ (tanh(a₀) ⊙ g) + AᵀA s + c
//! ```
//!
//! The first n components are ∇_zφ (the adjoint p of the control problem), the last is
//! ∂φ/∂t.
//!
//! # Parameters
//!
//! All parameters live in one flat slice in the order documented on [`NetworkShape`]
//! (the same order is used by the weight blob, `weights.json` and the trainer).
//! [`ValueNetwork`] borrows that slice and never copies it, so on the target the weights
//! are read directly from flash. Its dimensions are const generics, so every scratch
//! buffer is a fixed-size array on the stack; see [`ValueNetwork::SCRATCH_BYTES`].
//!
//! # Performance
//!
//! For the quadrotor (d = 13, W = 128, nTh = 4) one [`ValueNetwork::value_gradient`] is
//! about 2·d·W + 2·(nTh−1)·W² ≈ 1.0·10⁵ multiply-adds, all in two private kernels (y = K x
//! and y += Kᵀ v) that load each weight exactly once, plus 4·W evaluations of σ and tanh
//! that share one exponential each. [`ValueNetwork::gradient`] skips the last layer's σ
//! when the value is not needed.
//!
//! For f32 on ARM hard-float targets (the Cortex-M4F firmware) the two kernels are
//! inline assembly: 8-row blocks, multi-register loads (VLDM) of 12 weights at a time
//! and VMLA.F32, 1.13 instructions per multiply-add; f32 σ and tanh are a short
//! rational evaluation instead of libm (about 59 instructions per unit for both). One
//! f32 quadrotor `gradient` costs 148 k instructions on a Cortex-M4 (was 441 k with
//! `-C target-cpu=cortex-m4`, 335 k without), 3.6 KiB of stack; see
//! `docs/perf/cortex-m4.md`. The assembly rounds exactly like the portable kernels, so
//! the host and the target give the same bits; [`check_f32_kernels`] checks that on
//! the device.
//!
//! # Files
//!
//! * [`activation`]: σ, σ', σ'' (and σ with σ' from one exponential).
//! * `encoding`: how the parameters are stored ([`Encoding`]: `&[S]`, `&[f16]`,
//!   [`RowScaledI8`]) and read ([`MatrixView`], [`VectorView`]).
//! * `error`: [`NetworkError`].
//! * `shape`: [`NetworkShape`], the parameter layout ([`Tensor`], [`TensorInfo`]).
//! * `kernels`: y = K x and y ← y + Kᵀ v: the dispatch, the portable Rust
//!   (`kernels/portable.rs`) and the ARM assembly (`kernels/arm.rs`).
//! * `self_check`: [`check_f32_kernels`], the kernels against a plain-loop reference.
//! * `network`: [`ValueNetwork`], the network on fixed-size storage.
//! * `runtime`: [`RuntimeValueNetwork`], the same network with a run-time shape.

pub mod activation;
mod element;
pub mod encoding;
mod error;
mod kernels;
mod network;
mod runtime;
mod self_check;
mod shape;
pub mod shared;

pub use activation::{
    log_cosh_activation, log_cosh_derivative, log_cosh_second_derivative, log_cosh_with_derivative,
};
pub use encoding::{
    is_matrix, Element, Encoding, Load, MatrixView, RowScaledI8, RowScaledMatrix, VectorView,
};
pub use error::NetworkError;
pub use half::f16;
pub use network::{ValueGradient, ValueNetwork};
pub use runtime::RuntimeValueNetwork;
pub use self_check::{check_f16_kernels, check_f32_kernels, check_i8_kernels, KernelMismatch};
pub use shape::{NetworkShape, Tensor, TensorInfo, Tensors};

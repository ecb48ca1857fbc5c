//! # controller-core
//!
//! The deployable half of the toolkit: `#![no_std]`, no allocation, never panics
//! (errors are values; the crate denies `unwrap`, `expect`, panicking indexing and
//! `panic!` outside tests).
//!
//! * [`scalar`]: the [`Real`] scalar trait (f32 on the target, f64 on the host).
//! * [`problem`]: the [`Problem`] trait every model implements: dynamics, costs,
//!   the Hamiltonian's control gradient, bounds, and the derivatives the trainer's
//!   discrete adjoint needs.
//! * [`models`]: the quadrotor and the multi-bicycle problems of docs/problems.md.
//! * [`record`]: a problem's identity in a blob (id, name, named constants) and
//!   [`RecordedProblem`], the trait that makes any problem type loadable from a blob.
//! * [`autodiff`]: forward-mode automatic differentiation (dual and hyper-dual
//!   numbers): every derivative of [`Problem`] from a model's primal methods, for
//!   models that bring only f, L, G and the bounds.
//! * [`value_net`]: the value network φ_θ(t, z) and its gradient ∇_zφ, on fixed-size
//!   storage ([`ValueNetwork`]) or with a run-time shape
//!   ([`value_net::RuntimeValueNetwork`]).
//! * [`mod@fixed_point`]: the safeguarded projected gradient-ascent solve of
//!   u* = Π_U(u + α∇_u𝓗).
//! * [`limits`]: the one set of limits (solver settings, sizes, constants) that the
//!   blob decoder, the trainer and the simulator apply, and the worst-case work of a
//!   control step.
//! * [`blob`]: the versioned, checksummed weight blob, decoded in place.
//! * `check` (feature `check`, host only): the finite-difference check of every
//!   derivative of a [`Problem`], for a user's crate to run on its own problem.
//! * [`controller`]: the [`Controller`] that ties them together: one ∇_zφ, then the
//!   bounded fixed-point loop, with a termination status on every control.
//!
//! See [`controller`] for a complete example from blob to control.
#![no_std]
#![deny(missing_docs)]
#![cfg_attr(
    not(test),
    deny(
        clippy::unwrap_used,
        clippy::expect_used,
        clippy::indexing_slicing,
        clippy::panic,
        clippy::unreachable,
        clippy::todo,
        clippy::unimplemented
    )
)]

#[cfg(any(feature = "encode", feature = "check"))]
extern crate alloc;

pub mod autodiff;
pub mod blob;
#[cfg(feature = "check")]
pub mod check;
pub mod controller;
pub mod fixed_point;
pub mod limits;
pub mod models;
pub mod problem;
pub mod record;
pub mod scalar;
pub mod value_net;

pub use blob::{Blob, BlobError, BlobHeader, GradientMode, Provenance};
pub use controller::{
    Bicycles20Controller, Bicycles20ControllerF16, Bicycles20ControllerI8, Bicycles5Controller,
    Bicycles5ControllerF16, Bicycles5ControllerI8, ControlError, ControlOutput, Controller,
    QuadrotorController, QuadrotorControllerF16, QuadrotorControllerI8, WarmStart,
};
pub use fixed_point::{fixed_point, FixedPointReport, FixedPointSettings, Method, Termination};
pub use models::{Bicycles, ProblemModel, Quadrotor};
pub use problem::{DimensionError, Problem, TrainingProblem};
pub use record::{FromRecord, ProblemRecord, RecordedProblem};
pub use scalar::Real;
pub use value_net::{NetworkError, NetworkShape, ValueGradient, ValueNetwork};

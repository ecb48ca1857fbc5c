//! Forward-mode automatic differentiation.
//!
//! [`Dual`]`<S>` (value + one tangent) and [`HyperDual`]`<S>` = `Dual<Dual<S>>` (two
//! infinitesimals, for second derivatives), both implementing [`Real`](crate::Real):
//! a model written generically over the scalar, evaluated over dual numbers, gives its
//! derivatives.
//!
//! **Why a dual type of our own.** `num-dual` is not `no_std`, and the orphan rule
//! forbids implementing this crate's [`Real`](crate::Real) for its types anywhere but
//! here (neither the trait nor the type would be local); the models only need the
//! operations of [`Real`](crate::Real), so a small type does.

mod dual;

pub use dual::{Dual, HyperDual};

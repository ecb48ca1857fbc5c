//! What a model must provide for automatic differentiation: [`PrimalProblem`] (the
//! problem without its derivatives) and [`GenericModel`] (the same model over another
//! scalar type).

use crate::models::{Bicycles, ProblemModel, Quadrotor};
use crate::problem::{check_len, DimensionError, Problem};
use crate::scalar::Real;

/// An optimal control problem without its derivatives: the part of [`Problem`] that a
/// model's author writes, with the same meaning, conventions and errors (see
/// [`Problem`]'s methods of the same names).
///
/// The derivative functions of [`crate::autodiff`] need only these methods. The
/// built-in models implement this trait (each method forwards to [`Problem`]'s), so
/// they take `Quadrotor<Dual<f64>>` etc. as they are; any other [`Problem`] is one
/// through [`PrimalOf`]. A new model implements this trait alone, generic over the
/// scalar, plus [`GenericModel`]; [`crate::autodiff::Autodiff`] then turns it into a
/// whole [`Problem`].
///
/// (There is no blanket impl for every [`Problem`]: it would forbid exactly that
/// generic impl in another crate, `impl<S: Real> PrimalProblem<S> for MyModel<S>`,
/// because a third crate could implement `Problem<ItsScalar>` for `MyModel<ItsScalar>`.)
///
/// Both traits have methods named `dynamics`, `running_cost`, …: where both are in
/// scope, call them as `Problem::dynamics(&model, …)` or
/// `PrimalProblem::dynamics(&model, …)`.
pub trait PrimalProblem<S: Real> {
    /// State dimension n.
    fn state_dim(&self) -> usize;
    /// Control dimension m.
    fn control_dim(&self) -> usize;
    /// Horizon T.
    fn horizon(&self) -> S;
    /// Number of time steps nt of the training discretization.
    fn steps(&self) -> usize;
    /// Dynamics `f(t, z, u)` into `out` (length n).
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError>;
    /// Running cost `L(t, z, u)`.
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError>;
    /// The terms of the running cost that depend on the control, where L splits as
    ///
    /// ```text
    /// L(t, z, u) = ℓ(t, z) + c(t, z, u),
    /// ```
    ///
    /// `Some(c(t, z, u))`; `None` (the default) when L is not split.
    ///
    /// Every derivative of L in u (∇_u L, ∇²_uu L, ∂_z ∇_u L) is the same derivative of c,
    /// so the derivatives that [`super::Autodiff`] seeds on u (∇_u𝓗 at every iteration of
    /// the control solve, the Newton diagonal, ∇²_uu𝓗, (∂_z ∇_u𝓗)ᵀw, ∇_u L) evaluate c
    /// instead of the whole L. Where ℓ is most of L's work (the bicycles' tracking and
    /// interaction terms: reference trajectories and a sum over pairs), that is most of
    /// those derivatives' work. The value of L and its z-derivatives still come from
    /// [`running_cost`](Self::running_cost).
    ///
    /// The claim that `L − c` does not depend on u is the model's: a c that leaves out a
    /// term of L in u gives wrong u-derivatives, which `check::check_derivatives` (the
    /// `check` feature) reports: it differentiates
    /// [`running_cost`](Self::running_cost) by finite differences.
    fn control_cost(&self, t: S, z: &[S], u: &[S]) -> Result<Option<S>, DimensionError> {
        let _ = (t, z, u);
        Ok(None)
    }
    /// Terminal cost `G(z)`.
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError>;
    /// Lower and upper bound of control coordinate `j` (±∞ where unbounded; `None` when
    /// `j ≥ m`).
    fn control_bounds(&self, j: usize) -> Option<(S, S)>;
    /// Projects `u` onto the box U in place (the default clamps each coordinate into
    /// its [`PrimalProblem::control_bounds`], as [`Problem::project`]'s).
    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        check_len("u", u, self.control_dim())?;
        for (j, uj) in u.iter_mut().enumerate() {
            if let Some((lo, hi)) = self.control_bounds(j) {
                *uj = uj.clamp_to(lo, hi);
            }
        }
        Ok(())
    }
    /// `true` when `∇²_uu𝓗` is diagonal for every argument (see
    /// [`Problem::hessian_is_diagonal`]): a claim about the model's structure, which
    /// the trainer relies on; `false` by default.
    fn hessian_is_diagonal(&self) -> bool {
        false
    }
    /// K, the state blocks one value network may be shared over
    /// ([`Problem::value_blocks`]); 1 by default.
    fn value_blocks(&self) -> usize {
        1
    }
    /// o_k, the offset of block k ([`Problem::block_offset`]); zero by default.
    fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
        crate::problem::check_block(self.state_dim(), self.value_blocks(), k, out)?;
        for o in out.iter_mut() {
            *o = S::ZERO;
        }
        Ok(())
    }
    /// Mean of the initial-state distribution into `out` (length n).
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError>;
    /// Per-coordinate standard deviation of the initial-state distribution into `out`.
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError>;
    /// Distance of a final state from the problem's goal, for reports.
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError>;
}

/// Implements [`PrimalProblem`] by forwarding every method to [`Problem`]'s.
macro_rules! forward_to_problem {
    ($(#[$doc:meta])* impl[$($gen:tt)*] for $ty:ty, $this:ident => $inner:expr
     $(, control_cost($t:ident, $z:ident, $u:ident) => $control:expr)?) => {
        $(#[$doc])*
        impl<$($gen)*> PrimalProblem<S> for $ty {
            #[inline]
            fn state_dim(&self) -> usize {
                let $this = self;
                Problem::state_dim($inner)
            }
            #[inline]
            fn control_dim(&self) -> usize {
                let $this = self;
                Problem::control_dim($inner)
            }
            #[inline]
            fn horizon(&self) -> S {
                let $this = self;
                Problem::horizon($inner)
            }
            #[inline]
            fn steps(&self) -> usize {
                let $this = self;
                Problem::steps($inner)
            }
            #[inline]
            fn dynamics(
                &self,
                t: S,
                z: &[S],
                u: &[S],
                out: &mut [S],
            ) -> Result<(), DimensionError> {
                let $this = self;
                Problem::dynamics($inner, t, z, u, out)
            }
            #[inline]
            fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
                let $this = self;
                Problem::running_cost($inner, t, z, u)
            }
            $(
            #[inline]
            fn control_cost(
                &self,
                $t: S,
                $z: &[S],
                $u: &[S],
            ) -> Result<Option<S>, DimensionError> {
                let $this = self;
                $control
            }
            )?
            #[inline]
            fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
                let $this = self;
                Problem::terminal_cost($inner, z)
            }
            #[inline]
            fn control_bounds(&self, j: usize) -> Option<(S, S)> {
                let $this = self;
                Problem::control_bounds($inner, j)
            }
            #[inline]
            fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
                let $this = self;
                Problem::project($inner, u)
            }
            #[inline]
            fn hessian_is_diagonal(&self) -> bool {
                let $this = self;
                Problem::hessian_is_diagonal($inner)
            }
            #[inline]
            fn value_blocks(&self) -> usize {
                let $this = self;
                Problem::value_blocks($inner)
            }
            #[inline]
            fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
                let $this = self;
                Problem::block_offset($inner, k, out)
            }
            #[inline]
            fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
                let $this = self;
                Problem::initial_mean($inner, out)
            }
            #[inline]
            fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
                let $this = self;
                Problem::initial_std($inner, out)
            }
            #[inline]
            fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
                let $this = self;
                Problem::target_error($inner, z)
            }
        }
    };
}

forward_to_problem!(impl[S: Real] for Quadrotor<S>, this => this);
// The bicycles' running cost splits (`Bicycles::control_terms`); the quadrotor's is all
// control (`L = exp(‖u‖²/…)`), so splitting it would save nothing.
forward_to_problem!(impl[S: Real] for Bicycles<S>, this => this,
    control_cost(_t, z, u) => this.control_terms(z, u).map(Some));
forward_to_problem!(impl[S: Real] for ProblemModel<S>, this => this,
control_cost(_t, z, u) => match this {
    ProblemModel::Quadrotor(_) => Ok(None),
    ProblemModel::Bicycles(b) => b.control_terms(z, u).map(Some),
});

/// Any [`Problem`] as a [`PrimalProblem`] (its derivative methods unused): for models
/// other than the built-in ones, and for `dyn Problem`.
///
/// ```
/// use controller_core::autodiff::{self, scratch_len, AutodiffScratch, Dual, PrimalOf};
/// use controller_core::{Problem, Quadrotor};
///
/// let q: &dyn Problem<Dual<f64>> = &Quadrotor::<f64>::default().cast::<Dual<f64>>();
/// let mut first = [Dual::default(); scratch_len(12, 4)];
/// let mut out = [0.0; 12];
/// autodiff::terminal_cost_grad(
///     &PrimalOf(q),
///     &[1.0; 12],
///     &mut out,
///     &mut AutodiffScratch::first_order(&mut first),
/// )?;
/// assert_eq!(out[0], -2.0); // 2 α_G (z − z_target), z_target = (2, 2, 2, 0, …)
/// # Ok::<(), controller_core::DimensionError>(())
/// ```
#[derive(Clone, Copy, Debug)]
pub struct PrimalOf<'a, P: ?Sized>(pub &'a P);

forward_to_problem!(impl['a, S: Real, P: Problem<S> + ?Sized] for PrimalOf<'a, P>, this => this.0);

/// A model written once over the scalar type, that can be rebuilt over any other
/// [`Real`] (its constants converted through f64, as the built-in models' `cast`):
/// what [`crate::autodiff::Autodiff`] needs to hold the model over `S`, `Dual<S>` and
/// `HyperDual<S>` at once.
///
/// ```
/// use controller_core::autodiff::{Dual, GenericModel};
/// use controller_core::Quadrotor;
///
/// let q = Quadrotor::<f64>::default();
/// let qd: Quadrotor<Dual<f64>> = q.cast_to();
/// assert_eq!(qd.mass, Dual::constant(q.mass));
/// ```
pub trait GenericModel {
    /// The scalar of this instance.
    type Scalar: Real;
    /// The same model over `T`.
    type Over<T: Real>: PrimalProblem<T>;
    /// This model over `T`.
    fn cast_to<T: Real>(&self) -> Self::Over<T>;
}

impl<S: Real> GenericModel for Quadrotor<S> {
    type Scalar = S;
    type Over<T: Real> = Quadrotor<T>;
    fn cast_to<T: Real>(&self) -> Quadrotor<T> {
        self.cast()
    }
}

impl<S: Real> GenericModel for Bicycles<S> {
    type Scalar = S;
    type Over<T: Real> = Bicycles<T>;
    fn cast_to<T: Real>(&self) -> Bicycles<T> {
        self.cast()
    }
}

impl<S: Real> GenericModel for ProblemModel<S> {
    type Scalar = S;
    type Over<T: Real> = ProblemModel<T>;
    fn cast_to<T: Real>(&self) -> ProblemModel<T> {
        self.cast()
    }
}

/// The terms of L that carry u: [`PrimalProblem::control_cost`] where the model splits L,
/// else the whole [`PrimalProblem::running_cost`]. What every u-derivative of L is taken
/// of.
#[inline]
pub(crate) fn control_part<S: Real, P: PrimalProblem<S> + ?Sized>(
    problem: &P,
    t: S,
    z: &[S],
    u: &[S],
) -> Result<S, DimensionError> {
    match problem.control_cost(t, z, u)? {
        Some(c) => Ok(c),
        None => problem.running_cost(t, z, u),
    }
}

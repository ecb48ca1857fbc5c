//! The optimal control problem interface shared by the trainer, the controller and the
//! simulator.
//!
//! A problem is `min_u ∫₀ᵀ L(t, z, u) dt + G(z(T))` subject to `ż = f(t, z, u)`,
//! `u ∈ U` (a box). With the paper's sign convention the Hamiltonian is
//!
//! ```text
//! 𝓗(t, z, p, u) = −⟨p, f(t, z, u)⟩ − L(t, z, u)
//! g(z, p, u)    := ∇_u𝓗 = −(∂_u f)ᵀ p − ∇_u L
//! ```
//!
//! and the optimal control maximises 𝓗 over `U` with `p = ∇_zφ(t, z)`.
//!
//! Every method works on length-checked slices so that one definition serves the
//! trainer (any number of bicycles, chosen at run time), the controller (sizes fixed at
//! compile time, see [`crate::Controller`]) and the simulator's plant. A slice of the
//! wrong length gives [`DimensionError`], never a panic. Output slices are overwritten,
//! not accumulated into.
//!
//! [`Problem`] is what the deployed controller and a plant need: the dimensions, the
//! bounds and the projection, ∇_u𝓗 and the diagonal of ∇²_uu𝓗 (the Newton step), and
//! f, L, G. The derivatives that the trainer's discrete adjoint needs (docs/method.md,
//! "The method, discretized") are [`TrainingProblem`]'s, a subtrait: see [`training`]
//! for why the two are apart.

use crate::scalar::Real;

pub mod training;

pub use training::TrainingProblem;

/// A slice had the wrong length.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct DimensionError {
    /// Which argument (`"z"`, `"u"`, `"p"`, …).
    pub what: &'static str,
    /// The length the problem requires.
    pub expected: usize,
    /// The length that was passed.
    pub found: usize,
}

impl core::fmt::Display for DimensionError {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        write!(
            f,
            "`{}` has length {}, the problem needs {}",
            self.what, self.found, self.expected
        )
    }
}

impl core::error::Error for DimensionError {}

/// Checks that `x` has length `expected`.
#[inline]
pub fn check_len<S>(what: &'static str, x: &[S], expected: usize) -> Result<(), DimensionError> {
    if x.len() == expected {
        Ok(())
    } else {
        Err(DimensionError {
            what,
            expected,
            found: x.len(),
        })
    }
}

/// Checks the arguments of [`Problem::block_offset`]: `k < blocks` and `out` of length
/// n / `blocks` (`blocks` must divide n).
pub fn check_block<S>(n: usize, blocks: usize, k: usize, out: &[S]) -> Result<(), DimensionError> {
    if blocks == 0 || !n.is_multiple_of(blocks) || k >= blocks {
        return Err(DimensionError {
            what: "block index k",
            expected: blocks,
            found: k,
        });
    }
    check_len("block offset", out, n / blocks)
}

/// An optimal control problem with a box-constrained control: what the deployed
/// controller and a plant need (the training derivatives are [`TrainingProblem`]'s).
///
/// Notation: `n = state_dim()`, `m = control_dim()`. Arguments named `z`, `lambda`
/// and `p` have length `n`; `u` and `w` have length `m`.
pub trait Problem<S: Real> {
    /// State dimension n.
    fn state_dim(&self) -> usize;
    /// Control dimension m.
    fn control_dim(&self) -> usize;
    /// Horizon T.
    fn horizon(&self) -> S;
    /// Number of time steps nt of the training discretization (h = T / nt).
    fn steps(&self) -> usize;

    /// Dynamics `f(t, z, u)` into `out` (length n).
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError>;
    /// Running cost `L(t, z, u)`.
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError>;
    /// Terminal cost `G(z)`.
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError>;

    /// Lower and upper bound of control coordinate `j` (±∞ where unbounded; `None`
    /// when `j ≥ m`).
    fn control_bounds(&self, j: usize) -> Option<(S, S)>;

    /// Projects `u` onto the box U in place.
    fn project(&self, u: &mut [S]) -> Result<(), DimensionError> {
        check_len("u", u, self.control_dim())?;
        for (j, uj) in u.iter_mut().enumerate() {
            if let Some((lo, hi)) = self.control_bounds(j) {
                *uj = uj.clamp_to(lo, hi);
            }
        }
        Ok(())
    }

    /// `g = ∇_u𝓗(t, z, p, u) = −(∂_u f)ᵀ p − ∇_u L` into `out` (length m).
    fn hamiltonian_grad_u(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;

    /// Entries of the cache that [`Problem::prepare_hamiltonian`] fills; at most m.
    /// The default, 0, means "no cache": the fixed-point loop then calls
    /// [`Problem::hamiltonian_grad_u`] at every iteration.
    fn hamiltonian_cache_len(&self) -> usize {
        0
    }

    /// Fills `cache` (length [`Problem::hamiltonian_cache_len`]) with what ∇_u𝓗 needs of
    /// (t, z, p): the fixed-point loop calls this once per solve and then only
    /// [`Problem::hamiltonian_grad_u_cached`] per iteration. For the quadrotor that is
    /// b = (∂_u f)ᵀp, whose trigonometric functions would otherwise be evaluated at every
    /// iteration (on a Cortex-M4F, libm's sinf and cosf run in soft double precision).
    fn prepare_hamiltonian(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        cache: &mut [S],
    ) -> Result<(), DimensionError> {
        let _ = (t, z, p);
        check_len("cache", cache, self.hamiltonian_cache_len())
    }

    /// `g = ∇_u𝓗(t, z, p, u)` into `out` (length m) from the cache filled by
    /// [`Problem::prepare_hamiltonian`] for the same (t, z, p): bit-identical to
    /// [`Problem::hamiltonian_grad_u`]. Only called when the cache is not empty; the
    /// default (for problems without a cache) reports an empty cache as an error.
    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError> {
        let _ = (u, out);
        Err(DimensionError {
            what: "cache",
            expected: 1,
            found: cache.len(),
        })
    }

    /// `true` when `∇²_uu𝓗` is diagonal for every argument (the controls decouple), so
    /// that [`Problem::hamiltonian_hess_uu_diag`] is the whole Hessian (a claim the
    /// trainer relies on).
    fn hessian_is_diagonal(&self) -> bool {
        false
    }
    /// The diagonal of `∇²_uu𝓗` into `out` (length m). For problems whose
    /// [`Problem::hessian_is_diagonal`] is `true` this is the whole Hessian
    /// ([`TrainingProblem::hamiltonian_hess_uu`]), and the exact implicit gradient needs
    /// only it (no m × m storage). The controller's Newton step uses it.
    fn hamiltonian_hess_uu_diag(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), DimensionError>;

    /// `true` when [`Problem::newton_candidate`] proposes candidates: then
    /// [`Method::Newton`](crate::fixed_point::Method::Newton) uses them for a problem
    /// whose Hessian is not diagonal (a dense Newton step, or a maximiser in closed
    /// form). `false` by default, and for every built-in problem.
    fn has_newton_candidate(&self) -> bool {
        false
    }
    /// A candidate control `v` (length m; projected afterwards) near the maximiser of
    /// `𝓗(t, z, p, ·)`, from the iterate `u` and `g = ∇_u𝓗(t, z, p, u)`: the problem's
    /// own Newton step, for problems whose `∇²_uu𝓗` is dense but cheap to invert. The
    /// solve ([`fixed_point::newton`](crate::fixed_point::newton)) accepts it only where
    /// it lowers the residual r(u), so a poor candidate costs one iteration and never
    /// changes which points are fixed points. `Ok(false)`: no candidate at this point.
    /// Used only when [`Problem::has_newton_candidate`] is `true`; the default has none.
    #[allow(clippy::too_many_arguments)]
    fn newton_candidate(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        g: &[S],
        v: &mut [S],
    ) -> Result<bool, DimensionError> {
        let _ = (t, z, p, u, g, v);
        Ok(false)
    }

    /// K, the number of state blocks that one value network may be shared over; 1 (the
    /// default) when the state has no such structure.
    ///
    /// A problem whose state is K equal, contiguous blocks z = (z₀, …, z_{K−1}) of n/K
    /// coordinates, each of which would see the same problem after a shift by an offset
    /// o_k ([`Problem::block_offset`]), may declare K > 1. A value network of input
    /// dimension n/K + 1 is then evaluated as
    ///
    /// ```text
    /// φ(t, z) = Σ_k ψ_θ(t, z_k − o_k),     ∇_{z_k}φ = ∇ψ_θ(t, z_k − o_k)
    /// ```
    ///
    /// ([`value_net::shared`](crate::value_net::shared), docs/method.md, "A value
    /// network shared over blocks"): one set of weights learns the blocks' common value
    /// function, the weights do not grow with K, and a blob says which by its input
    /// dimension alone (n + 1: one network over the whole state; n/K + 1: shared). The
    /// tiled bicycles declare their circles. K must divide n; a K that does not is
    /// treated as 1.
    fn value_blocks(&self) -> usize {
        1
    }

    /// o_k, the offset subtracted from block k before the shared network sees it, into
    /// `out` (length n/K with K = [`Problem::value_blocks`]). The default is zero.
    /// Errors: `k ≥ K`, or `out` of the wrong length.
    fn block_offset(&self, k: usize, out: &mut [S]) -> Result<(), DimensionError> {
        check_block(self.state_dim(), self.value_blocks(), k, out)?;
        for o in out.iter_mut() {
            *o = S::ZERO;
        }
        Ok(())
    }

    /// Mean of the initial-state distribution ρ into `out` (length n).
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError>;
    /// Per-coordinate standard deviation of ρ (independent normals) into `out`.
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError>;

    /// Distance of a final state from the problem's goal, for reports (quadrotor: the
    /// position error; bicycles: the root-mean-square position error over bicycles).
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError>;

    /// The Hamiltonian `𝓗(t, z, p, u) = −⟨p, f⟩ − L` (used by tests and diagnostics;
    /// needs n scratch, passed as `f_scratch`).
    fn hamiltonian(
        &self,
        t: S,
        z: &[S],
        p: &[S],
        u: &[S],
        f_scratch: &mut [S],
    ) -> Result<S, DimensionError> {
        check_len("p", p, self.state_dim())?;
        self.dynamics(t, z, u, f_scratch)?;
        let l = self.running_cost(t, z, u)?;
        Ok(-crate::scalar::dot(p, f_scratch) - l)
    }
}

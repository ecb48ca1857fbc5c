//! Finite-difference checks of a problem's derivatives (feature `check`, needs `alloc`):
//! the test the built-in problems pass, for a user's crate to run on its own problem.
//!
//! [`check_derivatives`] compares every derivative of the [`TrainingProblem`] trait at one
//! evaluation [`Point`] with central differences of the problem's own primal methods
//! (f, L, G and ∇_u𝓗):
//!
//! ```text
//! (∂_z f)ᵀλ ≈ ∇_z ⟨λ, f⟩     (∂_u f)ᵀλ ≈ ∇_u ⟨λ, f⟩      (∂_u f)w ≈ (f(u + hw) − f(u − hw))/2h
//! ∇_z L, ∇_u L, ∇G ≈ central differences      ∇_u𝓗 ≈ ∇_u (−⟨p, f⟩ − L)
//! (∂_z g)ᵀw ≈ ∇_z ⟨w, g⟩     ∂_u g ≈ columns (g(u + h e_j) − g(u − h e_j))/2h,  g = ∇_u𝓗
//! ```
//!
//! with the step h scaled by max(|x_i|, 1). Each is accepted when
//! ‖analytic − fd‖ ≤ tol · max(‖fd‖, 1e-8); the diagonal Hessian must equal the full
//! Hessian's diagonal, and a problem that declares its Hessian diagonal must have no
//! off-diagonal mass. A derivative from automatic differentiation
//! ([`crate::autodiff`]) is checked the same way.
//!
//! ```
//! use controller_core::check::{check_derivatives, Point, Tolerance};
//! use controller_core::Quadrotor;
//!
//! let point = Point {
//!     t: 0.5,
//!     z: vec![0.1, -0.2, 0.3, 0.05, -0.1, 0.2, 0.0, 0.1, 0.0, 0.0, 0.2, 0.0],
//!     u: vec![0.3, -0.1, 0.2, 0.05],
//!     p: vec![0.2; 12],
//!     lambda: vec![-0.3; 12],
//!     w: vec![1.0, 0.5, -0.5, 0.25],
//! };
//! let report = check_derivatives(&Quadrotor::<f64>::default(), &point, &Tolerance::default())?;
//! assert!(report.worst().1 < 1e-6);
//! # Ok::<(), controller_core::check::CheckError>(())
//! ```

use alloc::vec;
use alloc::vec::Vec;
use core::fmt;

use crate::problem::{DimensionError, TrainingProblem};

/// Where the derivatives are evaluated: a time, a state, a control, a costate and the
/// two vectors the products take (λ of length n, w of length m).
#[derive(Clone, Debug, PartialEq)]
pub struct Point {
    /// t.
    pub t: f64,
    /// z (length n).
    pub z: Vec<f64>,
    /// u (length m).
    pub u: Vec<f64>,
    /// p = ∇_zφ (length n).
    pub p: Vec<f64>,
    /// λ of (∂f)ᵀλ (length n).
    pub lambda: Vec<f64>,
    /// w of (∂_u f)w and (∂_z g)ᵀw (length m).
    pub w: Vec<f64>,
}

/// The finite-difference step and the accepted relative error.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Tolerance {
    /// Relative error allowed (the built-in problems: 1e-6).
    pub relative: f64,
    /// Step h, scaled by max(|x_i|, 1) (the built-in problems: 1e-6).
    pub step: f64,
}

impl Default for Tolerance {
    fn default() -> Self {
        Self {
            relative: 1e-6,
            step: 1e-6,
        }
    }
}

/// The relative error of every derivative that passed.
#[derive(Clone, Debug, PartialEq)]
pub struct Report {
    /// (derivative, relative error), in the order they are checked.
    pub errors: Vec<(&'static str, f64)>,
}

impl Report {
    /// The derivative with the largest relative error, and that error.
    pub fn worst(&self) -> (&'static str, f64) {
        self.errors
            .iter()
            .copied()
            .fold(("none", 0.0), |w, e| if e.1 > w.1 { e } else { w })
    }
}

/// Why a check failed.
#[derive(Clone, Debug, PartialEq)]
pub enum CheckError {
    /// The problem refused a slice (the point's lengths do not fit it).
    Dimension(DimensionError),
    /// A derivative disagrees with its finite differences.
    Mismatch {
        /// Which derivative (`"(∂_z f)ᵀλ"`, `"∇_u L"`, …).
        derivative: &'static str,
        /// ‖analytic − fd‖ / max(‖fd‖, 1e-8).
        relative_error: f64,
        /// The problem's value.
        analytic: Vec<f64>,
        /// The finite differences.
        finite_difference: Vec<f64>,
    },
    /// The problem declares a diagonal Hessian, but its finite differences are not.
    NotDiagonal {
        /// Σ |off-diagonal entries| of the finite-difference Hessian.
        off_diagonal: f64,
    },
}

impl fmt::Display for CheckError {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Dimension(e) => write!(f, "derivative check: {e}"),
            Self::Mismatch {
                derivative,
                relative_error,
                analytic,
                finite_difference,
            } => write!(
                f,
                "{derivative}: relative error {relative_error:.3e} against central \
                 differences\n  analytic {analytic:?}\n  fd       {finite_difference:?}"
            ),
            Self::NotDiagonal { off_diagonal } => write!(
                f,
                "the problem declares a diagonal Hessian ∂²_uu𝓗, but its finite \
                 differences have off-diagonal mass {off_diagonal:.3e}"
            ),
        }
    }
}

impl core::error::Error for CheckError {}

impl From<DimensionError> for CheckError {
    fn from(e: DimensionError) -> Self {
        Self::Dimension(e)
    }
}

fn dot(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

fn norm(a: &[f64]) -> f64 {
    libm::sqrt(dot(a, a))
}

/// `x` with `h` added to entry `i`.
fn shifted(x: &[f64], i: usize, h: f64) -> Vec<f64> {
    let mut y = x.to_vec();
    if let Some(v) = y.get_mut(i) {
        *v += h;
    }
    y
}

/// Central-difference gradient of a scalar function of a vector.
fn fd_grad(
    x: &[f64],
    step: f64,
    f: impl Fn(&[f64]) -> Result<f64, DimensionError>,
) -> Result<Vec<f64>, DimensionError> {
    x.iter()
        .enumerate()
        .map(|(i, xi)| {
            let h = step * libm::fabs(*xi).max(1.0);
            Ok((f(&shifted(x, i, h))? - f(&shifted(x, i, -h))?) / (2.0 * h))
        })
        .collect()
}

/// Checks every derivative of `problem` at `point` against central differences of its
/// primal methods (see the [module documentation](self)); the report lists the
/// relative error of each.
pub fn check_derivatives<P: TrainingProblem<f64> + ?Sized>(
    problem: &P,
    point: &Point,
    tolerance: &Tolerance,
) -> Result<Report, CheckError> {
    let n = problem.state_dim();
    let m = problem.control_dim();
    let Point {
        t,
        z,
        u,
        p,
        lambda,
        w,
    } = point;
    let (t, h) = (*t, tolerance.step);
    let mut report = Report { errors: Vec::new() };
    let mut close = |derivative: &'static str, analytic: Vec<f64>, fd: Vec<f64>| {
        let diff: Vec<f64> = analytic.iter().zip(&fd).map(|(a, b)| a - b).collect();
        let relative_error = norm(&diff) / norm(&fd).max(1e-8);
        if relative_error <= tolerance.relative && analytic.len() == fd.len() {
            report.errors.push((derivative, relative_error));
            Ok(())
        } else {
            Err(CheckError::Mismatch {
                derivative,
                relative_error,
                analytic,
                finite_difference: fd,
            })
        }
    };
    let f_of = |z: &[f64], u: &[f64]| -> Result<Vec<f64>, DimensionError> {
        let mut f = vec![0.0; n];
        problem.dynamics(t, z, u, &mut f)?;
        Ok(f)
    };
    let g_of = |z: &[f64], u: &[f64]| -> Result<Vec<f64>, DimensionError> {
        let mut g = vec![0.0; m];
        problem.hamiltonian_grad_u(t, z, p, u, &mut g)?;
        Ok(g)
    };
    let (mut out_n, mut out_m) = (vec![0.0; n], vec![0.0; m]);

    problem.dynamics_vjp_z(t, z, u, lambda, &mut out_n)?;
    let fd = fd_grad(z, h, |z| Ok(dot(lambda, &f_of(z, u)?)))?;
    close("(∂_z f)ᵀλ", out_n.clone(), fd)?;

    problem.dynamics_vjp_u(t, z, u, lambda, &mut out_m)?;
    let fd = fd_grad(u, h, |u| Ok(dot(lambda, &f_of(z, u)?)))?;
    close("(∂_u f)ᵀλ", out_m.clone(), fd)?;

    problem.dynamics_jvp_u(t, z, u, w, &mut out_n)?;
    let along = |s: f64| -> Vec<f64> { u.iter().zip(w).map(|(a, b)| a + s * b).collect() };
    let fd: Vec<f64> = f_of(z, &along(h))?
        .iter()
        .zip(f_of(z, &along(-h))?)
        .map(|(a, b)| (a - b) / (2.0 * h))
        .collect();
    close("(∂_u f)w", out_n.clone(), fd)?;

    problem.running_cost_grad_z(t, z, u, &mut out_n)?;
    let fd = fd_grad(z, h, |z| problem.running_cost(t, z, u))?;
    close("∇_z L", out_n.clone(), fd)?;

    problem.running_cost_grad_u(t, z, u, &mut out_m)?;
    let fd = fd_grad(u, h, |u| problem.running_cost(t, z, u))?;
    close("∇_u L", out_m.clone(), fd)?;

    problem.terminal_cost_grad(z, &mut out_n)?;
    let fd = fd_grad(z, h, |z| problem.terminal_cost(z))?;
    close("∇G", out_n.clone(), fd)?;

    problem.hamiltonian_grad_u(t, z, p, u, &mut out_m)?;
    let fd = fd_grad(u, h, |u| {
        Ok(-dot(p, &f_of(z, u)?) - problem.running_cost(t, z, u)?)
    })?;
    close("∇_u𝓗", out_m.clone(), fd)?;

    problem.hamiltonian_grad_u_vjp_z(t, z, p, u, w, &mut out_n)?;
    let fd = fd_grad(z, h, |z| Ok(dot(w, &g_of(z, u)?)))?;
    close("(∂_z g)ᵀw", out_n.clone(), fd)?;

    let mut hess = vec![0.0; m * m];
    problem.hamiltonian_hess_uu(t, z, p, u, &mut hess)?;
    // Column j of the finite-difference Hessian, then transposed into row-major order.
    let mut fd_hess = vec![0.0; m * m];
    for j in 0..m {
        let step = h * libm::fabs(u.get(j).copied().unwrap_or(0.0)).max(1.0);
        let (gp, gm) = (
            g_of(z, &shifted(u, j, step))?,
            g_of(z, &shifted(u, j, -step))?,
        );
        for (i, (a, b)) in gp.iter().zip(&gm).enumerate() {
            if let Some(v) = fd_hess.get_mut(i * m + j) {
                *v = (a - b) / (2.0 * step);
            }
        }
    }
    close("∂²_uu𝓗", hess.clone(), fd_hess.clone())?;

    problem.hamiltonian_hess_uu_diag(t, z, p, u, &mut out_m)?;
    let diag: Vec<f64> = hess.iter().step_by(m + 1).copied().collect();
    close("diag ∂²_uu𝓗", out_m.clone(), diag)?;
    if problem.hessian_is_diagonal() {
        let off_diagonal: f64 = fd_hess
            .iter()
            .enumerate()
            .filter(|(k, _)| k / m != k % m)
            .map(|(_, v)| libm::fabs(*v))
            .sum();
        if off_diagonal > tolerance.relative.max(1e-6) {
            return Err(CheckError::NotDiagonal { off_diagonal });
        }
    }
    Ok(report)
}

//! The controller with its shapes chosen at run time, for host tools.
//!
//! [`Controller`](super::Controller) fixes n, m and the network shape at compile time,
//! as firmware does. The simulator, the inspector and the trainer's checks load blobs of
//! any shape, so they use [`RuntimeController`]: the same checks when it is built, the
//! same network mathematics ([`RuntimeValueNetwork`]) and the same fixed-point solve,
//! with the working memory passed in by the caller (still no allocation here).

use crate::blob::{Blob, BlobError, BlobHeader};
use crate::fixed_point::{
    fallback_control, scratch_len, solve, FixedPointSettings, Method, Termination,
};
use crate::problem::{check_len, Problem};
use crate::scalar::Real;
use crate::value_net::{shared, NetworkError, RuntimeValueNetwork};

use super::ControlError;
use crate::record::FromRecord;

/// What one [`RuntimeController::control`] call did (the control itself is written
/// into the caller's slice).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct RuntimeControlReport<S> {
    /// Why the solve stopped.
    pub termination: Termination,
    /// Fixed-point iterations (accepted and rejected steps).
    pub iterations: u32,
    /// Final residual (∞ for [`Termination::NonFinite`]).
    pub residual: S,
    /// φ_θ(t, z) (NaN for [`Termination::NonFinite`]).
    pub value: S,
    /// How often the safeguard halved α.
    pub halvings: u32,
}

/// A controller of run-time shape (see the module docs).
#[derive(Clone, Debug)]
pub struct RuntimeController<'a, S, P> {
    problem: P,
    network: RuntimeValueNetwork<'a, S>,
    /// The blocks the network is shared over (1: one network over the whole state;
    /// [`shared`]).
    blocks: usize,
    settings: FixedPointSettings<S>,
    method: Method,
    header: BlobHeader,
}

impl<'a, P: FromRecord<f32>> RuntimeController<'a, f32, P> {
    /// Decodes a blob and borrows its weights in place (`bytes` 4-byte aligned, as for
    /// [`Controller::from_blob`](super::Controller::from_blob)).
    pub fn from_blob(bytes: &'a [u8]) -> Result<Self, BlobError> {
        let blob = Blob::decode(bytes)?;
        let weights = blob.weights()?;
        Self::from_parts(blob.into_header(), weights)
    }
}

impl<'a, S: Real, P: FromRecord<S>> RuntimeController<'a, S, P> {
    /// A controller from a header and a parameter slice in [`crate::value_net::NetworkShape`]'s
    /// order, in any scalar type.
    pub fn from_parts(header: BlobHeader, params: &'a [S]) -> Result<Self, BlobError> {
        header.validate()?;
        // The record's constants, read in S: each in its domain after the conversion.
        let problem: P = header.read_problem()?;
        let n = problem.state_dim();
        let blocks = shared::network_blocks(n, problem.value_blocks(), header.network.input_dim)
            .ok_or(BlobError::DimensionMismatch {
                what: "network input dimension (n + 1, or n/K + 1 shared over the problem's K blocks)",
                expected: n.saturating_add(1),
                found: header.network.input_dim,
            })?;
        let settings = header.solver.cast::<S>();
        if !settings.is_valid() {
            return Err(BlobError::InvalidHeader {
                reason: "solver settings are not representable in the controller's scalar type",
            });
        }
        if let Some(index) = params.iter().position(|p| !p.is_finite()) {
            return Err(BlobError::NonFiniteWeight { index });
        }
        let network = RuntimeValueNetwork::new(header.network, params).map_err(|e| match e {
            NetworkError::ParameterCount { expected, found } => {
                BlobError::PayloadLength { expected, found }
            }
            NetworkError::NonFinite => BlobError::NonFiniteWeight { index: 0 },
            _ => BlobError::InvalidHeader {
                reason: "unusable network shape",
            },
        })?;
        Ok(Self {
            problem,
            network,
            blocks,
            settings,
            method: Method::Gradient,
            header,
        })
    }
}

impl<'a, S: Real, P: Problem<S>> RuntimeController<'a, S, P> {
    /// State dimension n.
    pub fn state_dim(&self) -> usize {
        self.problem.state_dim()
    }

    /// Control dimension m.
    pub fn control_dim(&self) -> usize {
        self.problem.control_dim()
    }

    /// Scratch entries [`control`](Self::control) needs: p (n), the network's scratch
    /// and the solver's.
    pub fn scratch_len(&self) -> usize {
        self.state_dim()
            .saturating_add(self.network_scratch_len())
            .saturating_add(scratch_len(self.control_dim()))
    }

    /// The network's part of the scratch (a shared network also shifts each block).
    fn network_scratch_len(&self) -> usize {
        let shape = self.network.shape();
        if self.blocks > 1 {
            shared::scratch_len(&shape)
        } else {
            RuntimeValueNetwork::<S>::scratch_len(&shape)
        }
    }

    /// The blocks the network is shared over: 1 for a network over the whole state
    /// (input dimension n + 1), K for one shared over the problem's K blocks
    /// ([`shared`]).
    pub fn blocks(&self) -> usize {
        self.blocks
    }

    /// The control at (t, z) into `u`, which holds the warm start on entry (zeros for
    /// u⁰ = 0). Non-finite t or z give the fallback (the projected warm start if finite,
    /// else Π_U(0)) with [`Termination::NonFinite`], never a panic.
    pub fn control(
        &self,
        t: S,
        z: &[S],
        u: &mut [S],
        scratch: &mut [S],
    ) -> Result<RuntimeControlReport<S>, ControlError> {
        let n = self.state_dim();
        check_len("z", z, n)?;
        check_len("u", u, self.control_dim())?;
        check_len("scratch", scratch, self.scratch_len())?;
        let (p, rest) = scratch.split_at_mut(n);
        let (net_scratch, solver_scratch) = rest.split_at_mut(self.network_scratch_len());
        // K = 1 is the network over the whole state (shared::value_gradient's own path).
        let gradient = shared::value_gradient(
            &self.network,
            &self.problem,
            self.blocks,
            t,
            z,
            p,
            net_scratch,
        );
        let value = match gradient {
            Ok(vg) => vg.value,
            Err(NetworkError::NonFinite | NetworkError::NonFiniteResult) => {
                fallback_control(&self.problem, u)?;
                return Ok(RuntimeControlReport {
                    termination: Termination::NonFinite,
                    iterations: 0,
                    residual: S::from_f64(f64::INFINITY),
                    value: S::from_f64(f64::NAN),
                    halvings: 0,
                });
            }
            Err(e) => return Err(ControlError::Network(e)),
        };
        let report = solve(
            self.method,
            &self.problem,
            t,
            z,
            p,
            u,
            &self.settings,
            solver_scratch,
        )?;
        let finite = report.termination != Termination::NonFinite;
        Ok(RuntimeControlReport {
            termination: report.termination,
            iterations: report.iterations,
            residual: report.residual,
            value: if finite { value } else { S::from_f64(f64::NAN) },
            halvings: report.halvings,
        })
    }

    /// The problem, with the blob's constants.
    pub fn problem(&self) -> &P {
        &self.problem
    }

    /// The value network.
    pub fn network(&self) -> &RuntimeValueNetwork<'a, S> {
        &self.network
    }

    /// The solver settings.
    pub fn settings(&self) -> &FixedPointSettings<S> {
        &self.settings
    }

    /// Replaces the blob's solver settings (for example a tighter tolerance for a
    /// reference run); invalid settings (α ≤ 0, tol < 0, non-finite) are refused with
    /// [`BlobError::InvalidHeader`] and leave the controller unchanged.
    pub fn set_settings(&mut self, settings: FixedPointSettings<S>) -> Result<(), BlobError> {
        if !settings.is_valid() {
            return Err(BlobError::InvalidHeader {
                reason:
                    "solver settings: the step size must be positive and the tolerance non-negative",
            });
        }
        self.settings = settings;
        Ok(())
    }

    /// The iteration that solves for the fixed point ([`Method::Gradient`] unless
    /// [`set_method`](Self::set_method) chose another).
    pub fn method(&self) -> Method {
        self.method
    }

    /// Chooses the iteration of the control solve. The blob does not record it: both
    /// methods stop by the same residual of the blob's settings, so they reach fixed
    /// points of the same map ([`Method::Newton`] in a few iterations where the
    /// Hamiltonian's Hessian is diagonal, as for the bicycles).
    pub fn set_method(&mut self, method: Method) {
        self.method = method;
    }

    /// The blob header.
    pub fn header(&self) -> &BlobHeader {
        &self.header
    }
}

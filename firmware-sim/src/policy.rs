//! The exported controller as a simulator [`Policy`]: controller-core's controller in
//! f32, built from the blob, exactly as firmware runs it (the shapes are read from the
//! blob, so any exported blob can be simulated).
//!
//! Blobs of every element type load here, and only here, for the host tools (`simulate`,
//! `pil`'s host twin, `quickstart`, the tests): an f32 blob is borrowed in place, an f16
//! or int8 blob is dequantized once into an f32 buffer ([`Blob::weight_iter`]: f16
//! widened exactly, int8 as s_i · q_ij) that the controller borrows. The target's kernels
//! convert each weight to f32 in the load path, so they compute with the same values.

use controller_core::blob::{AlignedBytes, Blob, BlobError, ElementType};
use controller_core::controller::RuntimeController;
use controller_core::Termination;
use host_support::problems::HostProblem;

use crate::sim::{Policy, StepInfo};

/// A blob loaded into aligned memory, from which [`BlobPolicy`]s borrow their weights.
pub struct LoadedBlob {
    bytes: AlignedBytes,
    /// The weights in f32 for a blob whose element type is not f32 (`None` for an f32
    /// blob, whose payload is read in place).
    dequantized: Option<Vec<f32>>,
    element: ElementType,
}

impl LoadedBlob {
    /// Copies `bytes` into aligned memory, dequantizes compact weights (f16, int8) into
    /// f32, and checks that the blob decodes into a controller.
    pub fn new(bytes: Vec<u8>) -> Result<Self, BlobError> {
        let bytes = AlignedBytes::from(bytes);
        let blob = Blob::decode(bytes.as_bytes())?;
        let element = blob.element();
        let dequantized = match element {
            ElementType::F32Le => None,
            ElementType::F16Le | ElementType::I8RowScaled => {
                Some(blob.weight_iter().collect::<Vec<f32>>())
            }
        };
        let loaded = Self {
            bytes,
            dequantized,
            element,
        };
        loaded.controller()?;
        Ok(loaded)
    }

    /// The raw bytes.
    pub fn as_bytes(&self) -> &[u8] {
        self.bytes.as_bytes()
    }

    /// The element type of the blob's payload.
    pub fn element(&self) -> ElementType {
        self.element
    }

    /// A controller borrowing the weights: in place for an f32 blob, from the
    /// dequantized f32 buffer otherwise.
    pub fn controller(&self) -> Result<RuntimeController<'_, f32, HostProblem<f32>>, BlobError> {
        match &self.dequantized {
            None => RuntimeController::from_blob(self.bytes.as_bytes()),
            Some(weights) => {
                let blob = Blob::decode(self.bytes.as_bytes())?;
                RuntimeController::from_parts(blob.into_header(), weights)
            }
        }
    }

    /// A fresh policy (its own warm start and scratch memory).
    pub fn policy(&self) -> Result<BlobPolicy<'_>, BlobError> {
        BlobPolicy::new(self.controller()?)
    }
}

/// The f32 controller with its warm start, converting the f64 plant state.
pub struct BlobPolicy<'a> {
    controller: RuntimeController<'a, f32, HostProblem<f32>>,
    z: Vec<f32>,
    u: Vec<f32>,
    warm: Vec<f32>,
    warm_valid: bool,
    scratch: Vec<f32>,
}

impl<'a> BlobPolicy<'a> {
    /// Wraps a controller.
    pub fn new(
        controller: RuntimeController<'a, f32, HostProblem<f32>>,
    ) -> Result<Self, BlobError> {
        let (n, m) = (controller.state_dim(), controller.control_dim());
        let scratch = vec![0.0; controller.scratch_len()];
        Ok(Self {
            controller,
            z: vec![0.0; n],
            u: vec![0.0; m],
            warm: vec![0.0; m],
            warm_valid: false,
            scratch,
        })
    }

    /// The controller.
    pub fn controller(&self) -> &RuntimeController<'a, f32, HostProblem<f32>> {
        &self.controller
    }

    /// Chooses the iteration of the controller's fixed-point solve.
    pub fn set_method(&mut self, method: controller_core::fixed_point::Method) {
        self.controller.set_method(method);
    }

    /// Replaces the solver's tolerance and iteration cap (the blob's α is kept).
    pub fn set_tolerance(&mut self, tol: f32, max_iter: u32) -> Result<(), BlobError> {
        let s = controller_core::FixedPointSettings {
            tol,
            max_iter,
            ..*self.controller.settings()
        };
        self.controller.set_settings(s)
    }
}

impl Policy for BlobPolicy<'_> {
    fn state_dim(&self) -> usize {
        self.z.len()
    }

    fn control_dim(&self) -> usize {
        self.u.len()
    }

    fn reset(&mut self) {
        self.warm.fill(0.0);
        self.warm_valid = false;
    }

    fn network_units(&self) -> u64 {
        controller_core::limits::network_units(&self.controller.header().network)
            .unwrap_or(u64::MAX)
    }

    fn control(&mut self, t: f64, z: &[f64], u: &mut [f64]) -> StepInfo {
        for (a, &b) in self.z.iter_mut().zip(z) {
            *a = b as f32;
        }
        // The warm start is the previous control, as in `Controller::control`; a
        // non-finite step does not replace it.
        if self.warm_valid {
            self.u.copy_from_slice(&self.warm);
        } else {
            self.u.fill(0.0);
        }
        let report = self
            .controller
            .control(t as f32, &self.z, &mut self.u, &mut self.scratch);
        let info = match report {
            Ok(r) => StepInfo {
                iterations: r.iterations,
                termination: r.termination,
                residual: r.residual as f64,
            },
            // Only a dimension error can get here, and the simulator checks dimensions
            // before it runs: report it as a non-finite step with the zero control.
            Err(_) => {
                self.u.fill(0.0);
                StepInfo {
                    iterations: 0,
                    termination: Termination::NonFinite,
                    residual: f64::INFINITY,
                }
            }
        };
        if info.termination != Termination::NonFinite {
            self.warm.copy_from_slice(&self.u);
            self.warm_valid = true;
        }
        for (a, &b) in u.iter_mut().zip(&self.u) {
            *a = b as f64;
        }
        info
    }
}

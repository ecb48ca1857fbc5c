//! Firmware needs no training derivatives: a problem type that implements only
//! [`Problem`] (and [`RecordedProblem`], its identity in the blob) loads a blob into
//! [`Controller`] and [`RuntimeController`] and computes controls, bit for bit those of
//! the built-in quadrotor. It has no [`controller_core::TrainingProblem`] impl: no
//! vector-Jacobian products, no ∇_z L, ∇G or (∂_z g)ᵀw, no dense Hessian.

use controller_core::blob::AlignedBytes;
use controller_core::controller::{Controller, RuntimeController, WarmStart};
use controller_core::record::{ConstantSpec, ConstantValues, RecordError, RecordedProblem};
use controller_core::{DimensionError, Problem, Quadrotor};

/// The quadrotor's controller-side methods, delegated: what a firmware image's own
/// problem type would write (f, L, G for a plant; the bounds and the projection; ∇_u𝓗,
/// its cache and its Newton diagonal).
struct ControllerOnly(Quadrotor<f32>);

impl Problem<f32> for ControllerOnly {
    fn state_dim(&self) -> usize {
        self.0.state_dim()
    }
    fn control_dim(&self) -> usize {
        self.0.control_dim()
    }
    fn horizon(&self) -> f32 {
        self.0.horizon()
    }
    fn steps(&self) -> usize {
        self.0.steps()
    }
    fn dynamics(
        &self,
        t: f32,
        z: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        self.0.dynamics(t, z, u, out)
    }
    fn running_cost(&self, t: f32, z: &[f32], u: &[f32]) -> Result<f32, DimensionError> {
        self.0.running_cost(t, z, u)
    }
    fn terminal_cost(&self, z: &[f32]) -> Result<f32, DimensionError> {
        self.0.terminal_cost(z)
    }
    fn control_bounds(&self, j: usize) -> Option<(f32, f32)> {
        self.0.control_bounds(j)
    }
    fn project(&self, u: &mut [f32]) -> Result<(), DimensionError> {
        self.0.project(u)
    }
    fn hamiltonian_grad_u(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        self.0.hamiltonian_grad_u(t, z, p, u, out)
    }
    fn hamiltonian_cache_len(&self) -> usize {
        self.0.hamiltonian_cache_len()
    }
    fn prepare_hamiltonian(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        cache: &mut [f32],
    ) -> Result<(), DimensionError> {
        self.0.prepare_hamiltonian(t, z, p, cache)
    }
    fn hamiltonian_grad_u_cached(
        &self,
        cache: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        self.0.hamiltonian_grad_u_cached(cache, u, out)
    }
    fn hessian_is_diagonal(&self) -> bool {
        self.0.hessian_is_diagonal()
    }
    fn hamiltonian_hess_uu_diag(
        &self,
        t: f32,
        z: &[f32],
        p: &[f32],
        u: &[f32],
        out: &mut [f32],
    ) -> Result<(), DimensionError> {
        self.0.hamiltonian_hess_uu_diag(t, z, p, u, out)
    }
    fn initial_mean(&self, out: &mut [f32]) -> Result<(), DimensionError> {
        self.0.initial_mean(out)
    }
    fn initial_std(&self, out: &mut [f32]) -> Result<(), DimensionError> {
        self.0.initial_std(out)
    }
    fn target_error(&self, z: &[f32]) -> Result<f32, DimensionError> {
        self.0.target_error(z)
    }
}

impl RecordedProblem<f32> for ControllerOnly {
    const ID: u32 = <Quadrotor<f32> as RecordedProblem<f32>>::ID;
    const NAME: &'static str = <Quadrotor<f32> as RecordedProblem<f32>>::NAME;
    const CONSTANTS: &'static [ConstantSpec] = <Quadrotor<f32> as RecordedProblem<f32>>::CONSTANTS;
    fn constant(&self, name: &str) -> Option<f64> {
        self.0.constant(name)
    }
    fn from_constants(constants: &ConstantValues<'_>) -> Result<Self, RecordError> {
        Quadrotor::from_constants(constants).map(Self)
    }
}

fn fixture() -> AlignedBytes {
    let path = format!(
        "{}/../tests/fixtures/quadrotor_w8.blob",
        env!("CARGO_MANIFEST_DIR")
    );
    AlignedBytes::from(std::fs::read(path).unwrap())
}

#[test]
fn a_problem_without_training_derivatives_runs_the_controller() {
    let blob = fixture();
    let bytes = blob.as_bytes();
    let ours = Controller::<f32, ControllerOnly, 12, 4, 13, 8, 3, 4>::from_blob(bytes).unwrap();
    let built_in = Controller::<f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>::from_blob(bytes).unwrap();
    let runtime = RuntimeController::<f32, ControllerOnly>::from_blob(bytes).unwrap();
    let mut scratch = vec![0.0f32; runtime.scratch_len()];
    let (mut warm_ours, mut warm_built_in) = (WarmStart::new(), WarmStart::new());
    let mut u = [0.0f32; 4];
    for k in 0..50 {
        let z: [f32; 12] = core::array::from_fn(|i| 0.05 * ((k * 7 + i * 3) % 11) as f32 - 0.25);
        let t = 0.1 * k as f32;
        let a = ours.control(t, &z, &mut warm_ours).unwrap();
        let b = built_in.control(t, &z, &mut warm_built_in).unwrap();
        assert_eq!(a.termination, b.termination);
        assert_eq!(a.iterations, b.iterations);
        assert_eq!(a.u.map(f32::to_bits), b.u.map(f32::to_bits));
        assert_eq!(a.value.to_bits(), b.value.to_bits());
        assert!(a.u.iter().all(|x| x.is_finite()));
        // The runtime-sized controller (cold start) computes a finite, bounded control.
        let r = runtime.control(t, &z, &mut u, &mut scratch).unwrap();
        assert_ne!(r.termination, controller_core::Termination::NonFinite);
        assert!(u.iter().all(|x| x.is_finite()));
    }
    // A plant steps with the same type: f is all it needs.
    let mut f = [0.0f32; 12];
    ours.problem()
        .dynamics(0.0, &[0.0; 12], &[0.0; 4], &mut f)
        .unwrap();
    assert!(f.iter().all(|x| x.is_finite()));
}

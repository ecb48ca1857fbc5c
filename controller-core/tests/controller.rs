//! The deployable controller: host encode → no_std decode → control for the deployed
//! shapes, f32 against f64, warm starts and non-finite inputs.

mod common;

use common::{header_for, random_params, to_f32, SplitMix};
use controller_core::blob::{encode, AlignedBytes, BlobHeader};
use controller_core::controller::{
    Bicycles20Controller, Bicycles5Controller, ControlError, Controller, QuadrotorController,
    WarmStart,
};
use controller_core::problem::DimensionError;
use controller_core::record::{FromRecord, ProblemRecord, RecordError};
use controller_core::{
    Bicycles, BlobError, FixedPointSettings, NetworkShape, Problem, ProblemModel, Quadrotor,
    Termination,
};

fn paper_header(problem: ProblemModel<f64>, solver: FixedPointSettings<f64>) -> BlobHeader {
    let shape = NetworkShape::paper(problem.state_dim());
    header_for(problem, shape.width, shape.depth, shape.rank, solver)
}

/// A state near the problem's initial distribution (spread × its standard deviation,
/// at least 0.1 per coordinate).
fn random_state<const N: usize>(
    problem: &ProblemModel<f64>,
    rng: &mut SplitMix,
    spread: f64,
) -> [f64; N] {
    let mut mean = [0.0; N];
    let mut std = [0.0; N];
    problem.initial_mean(&mut mean).unwrap();
    problem.initial_std(&mut std).unwrap();
    core::array::from_fn(|i| mean[i] + spread * std[i].max(0.1) * rng.normal())
}

fn cast<const N: usize>(z: &[f64; N]) -> [f32; N] {
    z.map(|x| x as f32)
}

/// Round trip for one deployed shape: encode on the host, decode in place, control.
fn round_trip<P, const N: usize, const M: usize, const D: usize>(
    problem: ProblemModel<f64>,
    solver: FixedPointSettings<f64>,
) where
    P: FromRecord<f32>,
{
    let header = paper_header(problem, solver);
    let params = random_params(&header.network, 11, 0.5);
    let bytes = AlignedBytes::from(encode(&header, &to_f32(&params)).unwrap());
    let controller = Controller::<f32, P, N, M, D, 128, 4, 10>::from_blob(&bytes).unwrap();
    assert_eq!(controller.header(), &header);
    // The weights are read in place.
    let start = bytes.as_ptr() as usize;
    let at = controller.params().as_ptr() as usize;
    assert!(at > start && at < start + bytes.len());
    let mut rng = SplitMix(3);
    let mut warm = WarmStart::new();
    for k in 0..20 {
        let z = random_state::<N>(&problem, &mut rng, 1.0);
        let t = 0.1 * k as f32;
        let out = controller.control(t, &cast(&z), &mut warm).unwrap();
        assert_ne!(out.termination, Termination::NonFinite);
        assert!(out.u.iter().all(|u| u.is_finite()) && out.value.is_finite());
        for (j, u) in out.u.iter().enumerate() {
            let (lo, hi) = Problem::<f32>::control_bounds(controller.problem(), j).unwrap();
            assert!(lo <= *u && *u <= hi);
        }
    }
}

#[test]
fn round_trip_quadrotor() {
    round_trip::<Quadrotor<f32>, 12, 4, 13>(
        ProblemModel::Quadrotor(Quadrotor::default()),
        FixedPointSettings::quadrotor(),
    );
    // The alias is this type.
    let _: Option<QuadrotorController<'static>> =
        None::<Controller<'static, f32, Quadrotor<f32>, 12, 4, 13, 128, 4, 10>>;
}

#[test]
fn round_trip_5_bicycles() {
    round_trip::<Bicycles<f32>, 20, 10, 21>(
        ProblemModel::Bicycles(Bicycles::new(5)),
        FixedPointSettings::bicycles(),
    );
    let _: Option<Bicycles5Controller<'static>> =
        None::<Controller<'static, f32, Bicycles<f32>, 20, 10, 21, 128, 4, 10>>;
}

#[test]
fn round_trip_20_bicycles() {
    round_trip::<Bicycles<f32>, 80, 40, 81>(
        ProblemModel::Bicycles(Bicycles::new(20)),
        FixedPointSettings::bicycles(),
    );
    let _: Option<Bicycles20Controller<'static>> =
        None::<Controller<'static, f32, Bicycles<f32>, 80, 40, 81, 128, 4, 10>>;
}

#[test]
fn a_5_bicycle_blob_does_not_load_into_the_20_bicycle_controller() {
    let header = paper_header(
        ProblemModel::Bicycles(Bicycles::new(5)),
        FixedPointSettings::bicycles(),
    );
    let params = random_params(&header.network, 1, 0.5);
    let bytes = AlignedBytes::from(encode(&header, &to_f32(&params)).unwrap());
    assert!(matches!(
        Bicycles20Controller::from_blob(&bytes).unwrap_err(),
        BlobError::ShapeMismatch { .. }
    ));
    assert!(Bicycles5Controller::from_blob(&bytes).is_ok());
}

/// f32 from a blob against f64 from the same (f32-exact) weights, at 1,000 random
/// states: relative difference of u below 1e-4.
fn f32_matches_f64<P32, P64, const N: usize, const M: usize, const D: usize>(
    problem: ProblemModel<f64>,
    solver: FixedPointSettings<f64>,
    seed: u64,
    weight_scale: f64,
) -> f64
where
    P32: FromRecord<f32>,
    P64: FromRecord<f64>,
{
    let header = paper_header(problem, solver);
    let weights = to_f32(&random_params(&header.network, seed, weight_scale));
    let bytes = AlignedBytes::from(encode(&header, &weights).unwrap());
    let c32 = Controller::<f32, P32, N, M, D, 128, 4, 10>::from_blob(&bytes).unwrap();
    let wide: Vec<f64> = weights.iter().map(|&w| f64::from(w)).collect();
    // The f64 reference solves to a much tighter tolerance.
    let mut tight = header.clone();
    tight.solver.tol = 1e-12;
    tight.solver.max_iter = 100_000;
    let c64 = Controller::<f64, P64, N, M, D, 128, 4, 10>::from_parts(tight, &wide).unwrap();
    let mut rng = SplitMix(seed ^ 0xABCD);
    let mut worst: f64 = 0.0;
    let (mut converged, mut at_bound, mut mean_scale) = (0, 0, 0.0);
    for k in 0..1000 {
        let z = random_state::<N>(&problem, &mut rng, 2.0);
        let t = (k % 50) as f64 * problem.horizon() / 50.0;
        let u64_ = c64.control_cold(t, &z).unwrap();
        let u32_ = c32.control_cold(t as f32, &cast(&z)).unwrap();
        assert_eq!(u64_.termination, Termination::Converged, "f64 at {k}");
        assert_ne!(u32_.termination, Termination::NonFinite);
        let scale = u64_.u.iter().fold(0.0f64, |a, x| a.max(x.abs())).max(1e-2);
        let diff = u64_
            .u
            .iter()
            .zip(&u32_.u)
            .fold(0.0f64, |a, (x, y)| a.max((x - f64::from(*y)).abs()));
        worst = worst.max(diff / scale);
        converged += usize::from(u32_.termination == Termination::Converged);
        mean_scale += scale / 1000.0;
        at_bound += (0..M)
            .filter(|&j| {
                Problem::<f64>::control_bounds(c64.problem(), j)
                    .is_some_and(|(lo, hi)| u64_.u[j] == lo || u64_.u[j] == hi)
            })
            .count();
        assert!(
            diff <= 1e-4 * scale,
            "state {k}: f64 {:?} vs f32 {:?} ({:?}, {} iterations)",
            u64_.u,
            u32_.u,
            u32_.termination,
            u32_.iterations
        );
    }
    eprintln!(
        "f32 converged at {converged}/1000 states, {at_bound} of {} coordinates at a bound, mean ‖u‖∞ {mean_scale:.3}",
        1000 * M
    );
    worst
}

/// The deployed settings but tol = 1e-6 (in f32 the residual can get there; with the
/// deployed 1e-3 the two solves would stop ~1e-3 apart by design).
fn f32_settings(mut s: FixedPointSettings<f64>) -> FixedPointSettings<f64> {
    s.tol = 1e-6;
    s.max_iter = 20_000;
    s
}

#[test]
fn f32_agrees_with_f64_quadrotor() {
    let worst = f32_matches_f64::<Quadrotor<f32>, Quadrotor<f64>, 12, 4, 13>(
        ProblemModel::Quadrotor(Quadrotor::default()),
        f32_settings(FixedPointSettings::quadrotor()),
        21,
        1.5,
    );
    eprintln!("quadrotor: worst relative difference {worst:.2e}");
}

#[test]
fn f32_agrees_with_f64_5_bicycles() {
    let worst = f32_matches_f64::<Bicycles<f32>, Bicycles<f64>, 20, 10, 21>(
        ProblemModel::Bicycles(Bicycles::new(5)),
        f32_settings(FixedPointSettings::bicycles()),
        22,
        0.5,
    );
    eprintln!("5 bicycles: worst relative difference {worst:.2e}");
}

type SmallQuad<'a> = Controller<'a, f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>;

fn small_quad_blob() -> AlignedBytes {
    let h = header_for(
        ProblemModel::Quadrotor(Quadrotor::default()),
        8,
        3,
        4,
        FixedPointSettings::quadrotor(),
    );
    AlignedBytes::from(encode(&h, &to_f32(&random_params(&h.network, 4, 1.0))).unwrap())
}

#[test]
fn warm_start_is_used_and_updated() {
    let bytes = small_quad_blob();
    let c = SmallQuad::from_blob(&bytes).unwrap();
    let z = [0.05f32; 12];
    let mut warm = WarmStart::new();
    assert_eq!(warm.get(), None);
    let cold = c.control(0.0, &z, &mut warm).unwrap();
    assert_eq!(cold.termination, Termination::Converged);
    assert_eq!(warm.get(), Some(&cold.u));
    // From the previous control at a nearby time, fewer iterations.
    let next = c.control(0.02, &z, &mut warm).unwrap();
    assert_eq!(next.termination, Termination::Converged);
    assert!(
        next.iterations < cold.iterations,
        "{} vs {}",
        next.iterations,
        cold.iterations
    );
    // Same answer as a cold start to the tolerance.
    let again = c.control_cold(0.02, &z).unwrap();
    for (a, b) in again.u.iter().zip(&next.u) {
        assert!((a - b).abs() < 2e-3);
    }
    warm.reset();
    assert_eq!(warm.get(), None);
    assert_eq!(c.control(0.0, &z, &mut warm).unwrap(), cold);
}

#[test]
fn non_finite_inputs_give_the_fallback() {
    let bytes = small_quad_blob();
    let c = SmallQuad::from_blob(&bytes).unwrap();
    let z = [0.05f32; 12];
    let mut warm = WarmStart::new();
    let good = c.control(0.0, &z, &mut warm).unwrap();
    for (t, bad_z) in [
        (f32::NAN, z),
        (f32::INFINITY, z),
        (0.0, {
            let mut b = z;
            b[4] = f32::NAN;
            b
        }),
        (0.0, {
            let mut b = z;
            b[0] = f32::NEG_INFINITY;
            b
        }),
    ] {
        let out = c.control(t, &bad_z, &mut warm).unwrap();
        assert_eq!(out.termination, Termination::NonFinite);
        assert_eq!(out.iterations, 0);
        assert!(out.residual.is_infinite() && out.value.is_nan());
        // The fallback is the (projected) warm start, which is kept.
        assert_eq!(out.u, good.u);
        assert_eq!(warm.get(), Some(&good.u));
    }
    // Without a warm start the fallback is Π_U(0).
    let out = c.control_cold(f32::NAN, &z).unwrap();
    assert_eq!(out.u, [0.0; 4]);
    // A non-finite warm start is ignored.
    let mut warm = WarmStart::from_control([f32::NAN; 4]);
    let out = c.control(0.0, &z, &mut warm).unwrap();
    assert_eq!(out.termination, Termination::Converged);
    // Huge but finite states: never a panic.
    for s in [1e30f32, -3e38, f32::MAX] {
        let out = c.control(0.0, &[s; 12], &mut WarmStart::new()).unwrap();
        assert!(out.u.iter().all(|u| u.is_finite()));
    }
}

#[test]
fn bicycles_fallback_is_projected() {
    let h = header_for(
        ProblemModel::Bicycles(Bicycles::new(3)),
        8,
        3,
        4,
        FixedPointSettings::bicycles(),
    );
    let bytes =
        AlignedBytes::from(encode(&h, &to_f32(&random_params(&h.network, 4, 0.5))).unwrap());
    let c = Controller::<f32, Bicycles<f32>, 12, 6, 13, 8, 3, 4>::from_blob(&bytes).unwrap();
    let mut warm = WarmStart::from_control([5.0; 6]);
    let out = c.control(f32::NAN, &[0.0; 12], &mut warm).unwrap();
    assert_eq!(out.u, [0.5, 2.0, 0.5, 2.0, 0.5, 2.0]);
}

#[test]
fn f64_from_parts_matches_the_header() {
    let h = header_for(
        ProblemModel::Quadrotor(Quadrotor::default()),
        8,
        3,
        4,
        FixedPointSettings::quadrotor(),
    );
    let p = random_params(&h.network, 4, 1.0);
    let c =
        Controller::<f64, Quadrotor<f64>, 12, 4, 13, 8, 3, 4>::from_parts(h.clone(), &p).unwrap();
    assert_eq!(c.settings(), &h.solver);
    assert_eq!(c.problem(), &Quadrotor::default());
    assert_eq!(c.params().as_ptr(), p.as_ptr());
    let out = c.control_cold(0.0, &[0.0; 12]).unwrap();
    assert_eq!(out.termination, Termination::Converged);
    let v = c.network().value(0.0, &[0.0; 12]).unwrap();
    assert_eq!(out.value, v);
}

/// A problem that rejects every call, to show that `control` passes problem errors on.
#[derive(Clone, Debug)]
struct Broken;

fn broken() -> DimensionError {
    DimensionError {
        what: "broken",
        expected: 0,
        found: 1,
    }
}

impl Problem<f32> for Broken {
    fn state_dim(&self) -> usize {
        12
    }
    fn control_dim(&self) -> usize {
        4
    }
    fn horizon(&self) -> f32 {
        1.0
    }
    fn steps(&self) -> usize {
        1
    }
    fn dynamics(&self, _: f32, _: &[f32], _: &[f32], _: &mut [f32]) -> Result<(), DimensionError> {
        Err(broken())
    }
    fn running_cost(&self, _: f32, _: &[f32], _: &[f32]) -> Result<f32, DimensionError> {
        Err(broken())
    }
    fn terminal_cost(&self, _: &[f32]) -> Result<f32, DimensionError> {
        Err(broken())
    }
    fn control_bounds(&self, j: usize) -> Option<(f32, f32)> {
        // The quadrotor's (unbounded), so that the quadrotor blob's bounds agree.
        (j < 4).then_some((f32::NEG_INFINITY, f32::INFINITY))
    }
    fn hamiltonian_grad_u(
        &self,
        _: f32,
        _: &[f32],
        _: &[f32],
        _: &[f32],
        _: &mut [f32],
    ) -> Result<(), DimensionError> {
        Err(broken())
    }
    fn hamiltonian_hess_uu_diag(
        &self,
        _: f32,
        _: &[f32],
        _: &[f32],
        _: &[f32],
        _: &mut [f32],
    ) -> Result<(), DimensionError> {
        Err(broken())
    }
    fn initial_mean(&self, _: &mut [f32]) -> Result<(), DimensionError> {
        Err(broken())
    }
    fn initial_std(&self, _: &mut [f32]) -> Result<(), DimensionError> {
        Err(broken())
    }
    fn target_error(&self, _: &[f32]) -> Result<f32, DimensionError> {
        Err(broken())
    }
}

impl FromRecord<f32> for Broken {
    fn from_record(_: &ProblemRecord) -> Result<Self, RecordError> {
        Ok(Broken)
    }
}

#[test]
fn problem_errors_are_passed_on() {
    let bytes = small_quad_blob();
    let c = Controller::<f32, Broken, 12, 4, 13, 8, 3, 4>::from_blob(&bytes).unwrap();
    assert_eq!(
        c.control_cold(0.0, &[0.0; 12]).unwrap_err(),
        ControlError::Dimension(broken())
    );
}

/// The run-time-shaped controller (host tools) against the compiled one (firmware),
/// on the committed fixtures: same controls to f32 rounding, same status.
#[test]
fn runtime_controller_matches_the_compiled_one() {
    use controller_core::blob::AlignedBytes;
    use controller_core::controller::{Controller, RuntimeController, WarmStart};
    use controller_core::models::ProblemModel;
    use controller_core::{Bicycles, Quadrotor};

    let load = |name: &str| {
        let path = format!("{}/../tests/fixtures/{name}", env!("CARGO_MANIFEST_DIR"));
        AlignedBytes::from(std::fs::read(path).unwrap())
    };
    let q = load("quadrotor_w8.blob");
    let fixed =
        Controller::<f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>::from_blob(q.as_bytes()).unwrap();
    let runtime = RuntimeController::<f32, ProblemModel<f32>>::from_blob(q.as_bytes()).unwrap();
    let mut scratch = vec![0.0f32; runtime.scratch_len()];
    let mut warm = WarmStart::new();
    let mut u = [0.0f32; 4];
    for k in 0..50 {
        let z: [f32; 12] = core::array::from_fn(|i| 0.05 * ((k * 7 + i * 3) % 11) as f32 - 0.25);
        let t = 0.1 * k as f32;
        let a = fixed.control(t, &z, &mut warm).unwrap();
        let b = runtime.control(t, &z, &mut u, &mut scratch).unwrap();
        assert_eq!(a.termination, b.termination);
        for (x, y) in a.u.iter().zip(&u) {
            assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2), "{x} vs {y}");
        }
    }
    let b3 = load("bicycles3_w8.blob");
    let fixed =
        Controller::<f32, Bicycles<f32>, 12, 6, 13, 8, 3, 4>::from_blob(b3.as_bytes()).unwrap();
    let runtime = RuntimeController::<f32, Bicycles<f32>>::from_blob(b3.as_bytes()).unwrap();
    let mut scratch = vec![0.0f32; runtime.scratch_len()];
    let mut mean = vec![0.0f32; 12];
    runtime.problem().initial_mean(&mut mean).unwrap();
    let z: [f32; 12] = mean.try_into().unwrap();
    let a = fixed.control_cold(0.0, &z).unwrap();
    let mut u = [0.0f32; 6];
    let b = runtime.control(0.0, &z, &mut u, &mut scratch).unwrap();
    assert_eq!(a.termination, b.termination);
    for (x, y) in a.u.iter().zip(&u) {
        assert!((x - y).abs() <= 1e-4 * x.abs().max(1e-2));
    }
    // Wrong lengths and non-finite states are values, not panics.
    assert!(runtime.control(0.0, &z[1..], &mut u, &mut scratch).is_err());
    assert!(runtime.control(0.0, &z, &mut u, &mut scratch[1..]).is_err());
    let mut bad = z;
    bad[3] = f32::NAN;
    let r = runtime.control(0.0, &bad, &mut u, &mut scratch).unwrap();
    assert_eq!(r.termination, controller_core::Termination::NonFinite);
    assert!(u.iter().all(|x| x.is_finite()));
    // A quadrotor blob is not a bicycles controller.
    assert!(RuntimeController::<f32, Bicycles<f32>>::from_blob(q.as_bytes()).is_err());
}

/// Replacing the solver settings takes effect and refuses invalid ones.
#[test]
fn solver_settings_can_be_tightened_but_not_broken() {
    use controller_core::blob::AlignedBytes;
    use controller_core::controller::{Controller, WarmStart};
    use controller_core::{FixedPointSettings, Quadrotor};
    let path = format!(
        "{}/../tests/fixtures/quadrotor_w8.blob",
        env!("CARGO_MANIFEST_DIR")
    );
    let bytes = AlignedBytes::from(std::fs::read(path).unwrap());
    let mut c =
        Controller::<f32, Quadrotor<f32>, 12, 4, 13, 8, 3, 4>::from_blob(bytes.as_bytes()).unwrap();
    let z = [0.1f32; 12];
    let loose = c.control(0.0, &z, &mut WarmStart::new()).unwrap();
    let tight = FixedPointSettings {
        tol: 1e-6,
        max_iter: 5000,
        ..*c.settings()
    };
    c.set_settings(tight).unwrap();
    let strict = c.control(0.0, &z, &mut WarmStart::new()).unwrap();
    assert!(strict.residual < 1e-5 && strict.iterations > loose.iterations);
    let bad = FixedPointSettings {
        step_size: 0.0,
        ..tight
    };
    assert!(c.set_settings(bad).is_err());
    assert_eq!(c.settings().tol, 1e-6);
}

/// `Method::Newton` in both controllers: converged controls that are fixed points of the
/// blob's map T (checked independently from p), in far fewer iterations than the
/// gradient iteration, and the same in the compiled and the run-time controller.
#[test]
fn newton_method_reaches_fixed_points_of_the_same_map() {
    use controller_core::controller::RuntimeController;
    use controller_core::fixed_point::{apply_map, Method};
    let problem = ProblemModel::Bicycles(Bicycles::new(5));
    let header = paper_header(problem, FixedPointSettings::bicycles());
    let params = random_params(&header.network, 5, 0.05);
    let bytes = AlignedBytes::from(encode(&header, &to_f32(&params)).unwrap());
    let gradient = Bicycles5Controller::from_blob(&bytes).unwrap();
    let mut newton = Bicycles5Controller::from_blob(&bytes).unwrap();
    assert_eq!(newton.method(), Method::Gradient);
    newton.set_method(Method::Newton);
    let mut runtime = RuntimeController::<f32, Bicycles<f32>>::from_blob(&bytes).unwrap();
    runtime.set_method(Method::Newton);
    let mut scratch = vec![0.0f32; runtime.scratch_len()];
    let settings = *newton.settings();
    let (mut iters_newton, mut iters_gradient) = (0u32, 0u32);
    let mut rng = SplitMix(17);
    for k in 0..40 {
        let z = cast(&random_state::<20>(&problem, &mut rng, 1.0));
        let t = 0.1 * k as f32;
        let a = newton.control_cold(t, &z).unwrap();
        let b = gradient.control_cold(t, &z).unwrap();
        assert_eq!(a.termination, Termination::Converged, "state {k}");
        assert_eq!(b.termination, Termination::Converged, "state {k}");
        iters_newton += a.iterations;
        iters_gradient += b.iterations;
        // A fixed point of T: its residual, recomputed from p, is below the tolerance.
        let mut p = [0.0f32; 20];
        newton.network().value_gradient(t, &z, &mut p).unwrap();
        let mut g = [0.0f32; 10];
        let mut image = [0.0f32; 10];
        newton
            .problem()
            .hamiltonian_grad_u(t, &z, &p, &a.u, &mut g)
            .unwrap();
        let r = apply_map(newton.problem(), &a.u, &g, settings.step_size, &mut image).unwrap();
        assert!(r < settings.tol, "state {k}: residual {r}");
        let mut u = [0.0f32; 10];
        let c = runtime.control(t, &z, &mut u, &mut scratch).unwrap();
        assert_eq!(c.termination, Termination::Converged);
        for (x, y) in a.u.iter().zip(&u) {
            assert!((x - y).abs() <= 1e-4, "state {k}: {x} vs {y}");
        }
    }
    assert!(
        iters_newton * 10 < iters_gradient,
        "{iters_newton} Newton vs {iters_gradient} gradient iterations"
    );
}

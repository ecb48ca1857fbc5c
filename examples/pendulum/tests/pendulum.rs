//! The pendulum, a problem brought by a user in a crate of its own, through the whole
//! library path: its derivatives from automatic differentiation pass the
//! finite-difference check; the trainer's engine learns a controller for it; the blob
//! carries its record; a compiled f32 controller loads the blob and controls the
//! pendulum as the trainer's f64 evaluation predicts; the built-in tools refuse the
//! blob by its id and name.

use controller_core::autodiff::PrimalProblem;
use controller_core::blob::{
    encode, AlignedBytes, Blob, BlobHeader, GradientMode as BlobMode, Provenance,
};
use controller_core::check::{check_derivatives, Point, Tolerance};
use controller_core::controller::{Controller, WarmStart};
use controller_core::record::{FromRecord, RecordError, RecordedProblem};
use controller_core::{FixedPointSettings, NetworkShape, Problem, ProblemModel, Termination};
use host_trainer::engine::{initial_parameters, Engine, EngineConfig, GradientMode, InitConfig};
use host_trainer::optim::Adam;
use pendulum_example::{problem, Pendulum, PendulumProblem};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A small network: d = n + 1 = 3, width 16, depth 2, rank 3.
const SHAPE: NetworkShape = NetworkShape {
    input_dim: 3,
    width: 16,
    depth: 2,
    rank: 3,
};
type PendulumController<'a> = Controller<'a, f32, PendulumProblem<f32>, 2, 1, 3, 16, 2, 3>;

fn solver() -> FixedPointSettings<f64> {
    FixedPointSettings {
        step_size: 0.2,
        tol: 1e-4,
        max_iter: 500,
        max_halvings: 20,
    }
}

/// Initial states from the problem's distribution (independent normals).
fn states(count: usize, seed: u64) -> Vec<f64> {
    let p = Pendulum::<f64>::default();
    let (mut mean, mut std) = ([0.0; 2], [0.0; 2]);
    PrimalProblem::initial_mean(&p, &mut mean).unwrap();
    PrimalProblem::initial_std(&p, &mut std).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .flat_map(|_| {
            (0..2)
                .map(|i| {
                    let (u1, u2): (f64, f64) = (rng.random_range(1e-12..1.0), rng.random());
                    let normal = (-2.0 * u1.ln()).sqrt() * (std::f64::consts::TAU * u2).cos();
                    mean[i] + std[i] * normal
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

#[test]
fn automatic_derivatives_pass_the_finite_difference_check() {
    let pendulum = problem::<f64>();
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    for _ in 0..50 {
        let mut v = |n: usize, s: f64| (0..n).map(|_| rng.random_range(-s..s)).collect();
        let point = Point {
            t: 1.0,
            z: v(2, 2.0),
            u: v(1, 0.99),
            p: v(2, 2.0),
            lambda: v(2, 1.0),
            w: v(1, 1.0),
        };
        let report = check_derivatives(&pendulum, &point, &Tolerance::default())
            .unwrap_or_else(|e| panic!("{e}"));
        assert!(report.worst().1 < 1e-6, "{report:?}");
    }
}

#[test]
fn the_record_round_trips_and_is_checked() {
    let p = Pendulum::<f64> {
        damping: 0.3,
        ..Pendulum::default()
    };
    let record = p.to_record().unwrap();
    assert_eq!((record.id, record.name.as_str()), (1024, "pendulum"));
    assert_eq!(record.get("damping"), Some(0.3));
    let back = PendulumProblem::<f32>::from_record(&record).unwrap();
    assert_eq!(back.model().damping, 0.3f32);
    // A constant outside its domain is named.
    let mut bad = record.clone();
    bad.constants.set("gain", -1.0);
    let e = PendulumProblem::<f64>::from_record(&bad).unwrap_err();
    assert!(matches!(e, RecordError::Constant(_)), "{e}");
    assert!(e.to_string().contains("`gain`"), "{e}");
    // The built-in problems' reader names this problem's id and name.
    let e = ProblemModel::<f64>::from_record(&record).unwrap_err();
    assert!(
        matches!(e, RecordError::UnknownProblem { id: 1024, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("pendulum (id 1024)"), "{e}");
}

/// Trains with JFB for 60 Adam steps on 32 states, exports, loads the blob into a
/// compiled f32 controller and runs the closed loop against the f64 plant.
#[test]
fn trains_exports_and_controls_from_its_own_crate() {
    let pendulum = problem::<f64>();
    let train = states(32, 2);
    let held_out = states(16, 3);
    let mut params = initial_parameters(SHAPE, 4, InitConfig::SMALL_GRADIENT).unwrap();
    let config = EngineConfig::new(GradientMode::Jfb, solver());
    let loss_of = |params: &[f64], states: &[f64]| {
        Engine::new(&pendulum, SHAPE, params, config)
            .unwrap()
            .loss_only(states)
            .unwrap()
    };
    let before = loss_of(&params, &held_out);
    let mut adam = Adam::new(params.len(), 1e-2);
    for _ in 0..60 {
        let g = Engine::new(&pendulum, SHAPE, &params, config)
            .unwrap()
            .loss_and_gradient(&train)
            .unwrap();
        assert!(g.loss.is_finite());
        adam.step(&mut params, &g.gradient);
    }
    let after = loss_of(&params, &held_out);
    eprintln!(
        "pendulum: held-out loss {:.6} before, {:.6} after 60 Adam steps",
        before.loss, after.loss
    );
    assert!(
        after.loss < 0.8 * before.loss,
        "held-out loss {} -> {}",
        before.loss,
        after.loss
    );

    // Export: the header takes the record of the problem's own type.
    let provenance = Provenance {
        seed: 4,
        epochs: 60,
        mode: BlobMode::Jfb,
        final_loss: after.loss,
    };
    let header = BlobHeader::new(pendulum.clone(), SHAPE, solver(), provenance).unwrap();
    assert_eq!(header.problem.name.as_str(), "pendulum");
    let weights: Vec<f32> = params.iter().map(|&x| x as f32).collect();
    let bytes = AlignedBytes::from(encode(&header, &weights).unwrap());
    assert!(Blob::decode(&bytes)
        .unwrap()
        .problem::<ProblemModel<f64>>()
        .is_err());

    // The compiled controller (as firmware would build it) from the blob.
    let controller = PendulumController::from_blob(&bytes).unwrap();
    let plant = Pendulum::<f64>::default();
    let h = plant.horizon / plant.steps as f64;
    for (i, z0) in held_out.chunks_exact(2).enumerate() {
        let mut z = [z0[0], z0[1]];
        let mut warm = WarmStart::new();
        let mut cost = 0.0;
        for k in 0..plant.steps {
            let t = k as f64 * h;
            let out = controller
                .control(t as f32, &[z[0] as f32, z[1] as f32], &mut warm)
                .unwrap();
            assert_eq!(
                out.termination,
                Termination::Converged,
                "state {i}, step {k}"
            );
            let u = [f64::from(out.u[0])];
            assert!(u[0].abs() <= plant.control_max);
            cost += h * PrimalProblem::running_cost(&plant, t, &z, &u).unwrap();
            let mut f = [0.0; 2];
            PrimalProblem::dynamics(&plant, t, &z, &u, &mut f).unwrap();
            z = [z[0] + h * f[0], z[1] + h * f[1]];
        }
        cost += PrimalProblem::terminal_cost(&plant, &z).unwrap();
        // The f32 controller's closed loop costs what the trainer's f64 evaluation of
        // the same weights says (the weights rounded to f32, the solve to its tol).
        let expected = after.costs[i];
        assert!(
            (cost - expected).abs() <= 1e-3 * expected.abs().max(1.0),
            "state {i}: controller {cost}, trainer {expected}"
        );
    }
    let _ = Problem::<f32>::state_dim(controller.problem());
}

//! The swarm through the whole library path, from its own crate: the record round trip
//! and its checks; a short training through host-trainer's engine whose loss falls; the
//! trained weights exported as f32 and f16 blobs and loaded into a compiled
//! `controller_core::Controller` and a `RuntimeController`, whose closed loop on the f64
//! plant costs what the trainer's f64 evaluation of the same weights says.

use controller_core::blob::{AlignedBytes, Blob, ElementType};
use controller_core::controller::{Controller, RuntimeController, WarmStart};
use controller_core::record::{FromRecord, RecordError, RecordedProblem};
use controller_core::value_net::f16;
use controller_core::{Problem, ProblemModel, Termination};
use quadrotor_swarm_example::train::{self, ScheduleKind, Settings};
use quadrotor_swarm_example::{Swarm, SWARM_ID};

#[test]
fn the_record_round_trips_and_is_checked() {
    let swarm = Swarm::<f64> {
        interaction_weight: 0.25,
        ..Swarm::with_count(100)
    };
    let record = swarm.to_record().unwrap();
    assert_eq!(
        (record.id, record.name.as_str()),
        (SWARM_ID, "quadrotor_swarm")
    );
    assert_eq!(record.id, 1025);
    assert_eq!(record.get("count"), Some(100.0));
    assert_eq!(record.get("interaction_weight"), Some(0.25));
    // Every constant but the value priors' τ and w, which a problem without them (0)
    // does not write, so that records from before they existed read as they did.
    assert_eq!(record.constants.len(), Swarm::<f64>::CONSTANTS.len() - 2);
    assert_eq!(record.get("value_prior_time"), None);
    assert_eq!(record.get("riccati_prior"), None);
    let back = Swarm::<f64>::from_record(&record).unwrap();
    assert_eq!(back, swarm);
    let with_prior = Swarm::<f64> {
        value_prior_time: 0.3,
        ..swarm
    };
    let prior_record = with_prior.to_record().unwrap();
    assert_eq!(prior_record.get("value_prior_time"), Some(0.3));
    assert_eq!(
        Swarm::<f64>::from_record(&prior_record).unwrap(),
        with_prior
    );
    let mut bad = prior_record.clone();
    assert!(bad.constants.set("value_prior_time", -0.1));
    let e = Swarm::<f64>::from_record(&bad).unwrap_err();
    assert!(e.to_string().contains("`value_prior_time`"), "{e}");
    let with_riccati = Swarm::<f64> {
        riccati_prior: 0.5,
        ..swarm
    };
    let riccati_record = with_riccati.to_record().unwrap();
    assert_eq!(riccati_record.get("riccati_prior"), Some(0.5));
    assert_eq!(
        Swarm::<f64>::from_record(&riccati_record).unwrap(),
        with_riccati
    );
    for outside in [-0.1, 1.5] {
        let mut bad = riccati_record.clone();
        assert!(bad.constants.set("riccati_prior", outside));
        let e = Swarm::<f64>::from_record(&bad).unwrap_err();
        assert!(e.to_string().contains("`riccati_prior`"), "{e}");
    }
    let back32 = Swarm::<f32>::from_record(&record).unwrap();
    assert_eq!(back32, swarm.cast::<f32>());
    assert_eq!(Problem::<f32>::state_dim(&back32), 1200);

    // A count that is not a whole number, or outside its domain, or a negative weight,
    // is refused with the constant's name.
    for (name, value) in [
        ("count", 2.5),
        ("count", 0.0),
        ("count", 334.0),
        ("steps", 0.0),
        ("terminal_weight", -1.0),
        ("interaction_radius", 0.0),
    ] {
        let mut bad = record.clone();
        assert!(bad.constants.set(name, value));
        let e = Swarm::<f64>::from_record(&bad).unwrap_err();
        assert!(
            matches!(e, RecordError::Constant(_)),
            "{name} = {value}: {e}"
        );
        assert!(e.to_string().contains(&format!("`{name}`")), "{e}");
    }
    // The built-in problems' reader names this problem's id and name.
    let e = ProblemModel::<f64>::from_record(&record).unwrap_err();
    assert!(
        matches!(e, RecordError::UnknownProblem { id: 1025, .. }),
        "{e}"
    );
    assert!(e.to_string().contains("quadrotor_swarm (id 1025)"), "{e}");
    // And the quadrotor's reader refuses it as another problem.
    let e = controller_core::Quadrotor::<f64>::from_record(&record).unwrap_err();
    assert!(matches!(e, RecordError::ProblemMismatch { .. }), "{e}");
}

/// Two quadrotors, 24 steps over the preset's horizon, a small network.
fn small() -> (Swarm<f64>, Settings) {
    let problem = Swarm::<f64> {
        steps: 24,
        ..Swarm::with_count(2)
    };
    let settings = Settings {
        batch: 8,
        seed: 3,
        lr: 1e-2,
        schedule: ScheduleKind::Constant,
        shape: train::shape(2, 16, 2),
        val_size: 8,
        val_every: 10,
        ..Settings::preset(2, 40)
    };
    (problem, settings)
}

type Small<'a> = Controller<'a, f32, Swarm<f32>, 24, 8, 25, 16, 2, 10>;
type SmallF16<'a> = Controller<'a, f32, Swarm<f32>, 24, 8, 25, 16, 2, 10, &'a [f16]>;

/// The closed loop of a controller's control law on the f64 plant (Euler, left rule):
/// its cost.
fn closed_loop(
    problem: &Swarm<f64>,
    x0: &[f64],
    mut law: impl FnMut(f64, &[f32]) -> Vec<f32>,
) -> f64 {
    let h = problem.horizon / problem.steps as f64;
    let mut z = x0.to_vec();
    let mut f = vec![0.0; z.len()];
    let mut cost = 0.0;
    for k in 0..problem.steps {
        let t = k as f64 * h;
        let z32: Vec<f32> = z.iter().map(|&x| x as f32).collect();
        let u: Vec<f64> = law(t, &z32).into_iter().map(f64::from).collect();
        cost += h * Problem::running_cost(problem, t, &z, &u).unwrap();
        Problem::dynamics(problem, t, &z, &u, &mut f).unwrap();
        for (zi, fi) in z.iter_mut().zip(&f) {
            *zi += h * fi;
        }
    }
    cost + Problem::terminal_cost(problem, &z).unwrap()
}

#[test]
fn trains_exports_and_controls_from_its_own_crate() {
    let (problem, settings) = small();
    let trained = train::train(&problem, &settings, |_| {}).unwrap();
    let first = trained.rows.first().unwrap();
    let last = trained.rows.last().unwrap();
    eprintln!(
        "swarm smoke: training loss {:.4} -> {:.4}, validation {:.4} -> {:.4}",
        first.loss, last.loss, trained.rows[9].val_loss, last.val_loss
    );
    assert!(first.loss.is_finite() && last.loss.is_finite());
    assert!(
        last.loss < 0.5 * first.loss,
        "training loss {} -> {}",
        first.loss,
        last.loss
    );
    assert!(last.val_loss < trained.rows[9].val_loss);

    // Export: the header carries the swarm's record.
    let header = train::header(&problem, &settings, last.loss).unwrap();
    assert_eq!(header.problem.id, SWARM_ID);
    let f32_blob =
        AlignedBytes::from(train::blob(&header, &trained.params, ElementType::F32Le).unwrap());
    let f16_blob =
        AlignedBytes::from(train::blob(&header, &trained.params, ElementType::F16Le).unwrap());
    let decoded = Blob::decode(&f32_blob).unwrap();
    assert_eq!(decoded.problem::<Swarm<f64>>().unwrap(), problem);
    assert!(decoded.problem::<ProblemModel<f64>>().is_err());

    // The trainer's f64 evaluation of the deployed law on held-out states.
    let states = train::sample(&problem, 4, 99).unwrap();
    let (expected, _) = train::closed_loop(
        &problem,
        settings.shape,
        &trained.params,
        settings.solver,
        &states,
    )
    .unwrap();

    let c32 = Small::from_blob(&f32_blob).unwrap();
    let c16 = SmallF16::from_blob(&f16_blob).unwrap();
    let runtime = RuntimeController::<f32, Swarm<f32>>::from_blob(&f32_blob).unwrap();
    assert!(Small::from_blob(&f16_blob).is_err());
    for (i, x0) in states.chunks_exact(24).enumerate() {
        let mut warm = WarmStart::new();
        let cost32 = closed_loop(&problem, x0, |t, z| {
            let z: [f32; 24] = z.try_into().unwrap();
            let out = c32.control(t as f32, &z, &mut warm).unwrap();
            assert_eq!(out.termination, Termination::Converged, "state {i}");
            out.u.to_vec()
        });
        let mut warm16 = WarmStart::new();
        let cost16 = closed_loop(&problem, x0, |t, z| {
            let z: [f32; 24] = z.try_into().unwrap();
            c16.control(t as f32, &z, &mut warm16).unwrap().u.to_vec()
        });
        let mut scratch = vec![0.0f32; runtime.scratch_len()];
        let mut u = vec![0.0f32; 8];
        let cost_rt = closed_loop(&problem, x0, |t, z| {
            runtime.control(t as f32, z, &mut u, &mut scratch).unwrap();
            u.clone()
        });
        let e = expected[i];
        eprintln!(
            "state {i}: trainer {e:.6}, f32 {cost32:.6}, runtime {cost_rt:.6}, f16 {cost16:.6}"
        );
        // f32 weights and arithmetic, the solve to its tolerance: within 1e-3.
        assert!((cost32 - e).abs() <= 1e-3 * e, "state {i}: {cost32} vs {e}");
        assert!(
            (cost_rt - e).abs() <= 1e-3 * e,
            "state {i}: {cost_rt} vs {e}"
        );
        // binary16 weights (measured: within 2.1e-4 relative): within 1e-3.
        assert!((cost16 - e).abs() <= 1e-3 * e, "state {i}: {cost16} vs {e}");
    }
}

/// The committed N = 6 blobs (README, "Results"): they load into the compiled preset
/// controllers, carry the preset problem, converge, and the f16 weights fly the swarm
/// as the f32 ones do.
#[test]
fn the_committed_six_quadrotor_blobs_load_and_fly() {
    use quadrotor_swarm_example::{Swarm6Controller, Swarm6ControllerF16};
    let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let read = |name: &str| AlignedBytes::from(std::fs::read(dir.join(name)).unwrap());
    let (b32, b16) = (read("controller_f32.blob"), read("controller_f16.blob"));
    let c32 = Swarm6Controller::from_blob(&b32).unwrap();
    let c16 = Swarm6ControllerF16::from_blob(&b16).unwrap();
    let problem = Swarm::<f64>::with_count(6);
    assert_eq!(
        Blob::decode(&b32).unwrap().problem::<Swarm<f64>>().unwrap(),
        problem
    );
    assert_eq!(c16.header().problem, c32.header().problem);
    let states = train::sample(&problem, 3, 7).unwrap();
    for x0 in states.chunks_exact(72) {
        let (mut w32, mut w16) = (WarmStart::new(), WarmStart::new());
        let cost32 = closed_loop(&problem, x0, |t, z| {
            let z: [f32; 72] = z.try_into().unwrap();
            let out = c32.control(t as f32, &z, &mut w32).unwrap();
            assert_ne!(out.termination, Termination::NonFinite);
            out.u.to_vec()
        });
        let cost16 = closed_loop(&problem, x0, |t, z| {
            let z: [f32; 72] = z.try_into().unwrap();
            c16.control(t as f32, &z, &mut w16).unwrap().u.to_vec()
        });
        eprintln!("committed blobs: f32 {cost32:.6}, f16 {cost16:.6}");
        // Measured: within 3e-4 relative.
        assert!(cost32.is_finite() && (cost16 - cost32).abs() <= 2e-3 * cost32);
    }
}

//! Every derivative a model provides, checked against central finite differences of
//! the model's own primal methods, by one generic test run for every model.

use controller_core::models::{Bicycles, ProblemModel, Quadrotor};
use controller_core::{Problem, TrainingProblem};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use controller_core::check::{check_derivatives as check, CheckError, Point, Tolerance};

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let diff: f64 = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let scale: f64 = b.iter().map(|y| y * y).sum::<f64>().sqrt().max(1e-8);
    diff / scale
}

/// Every derivative of `problem` at `point` against central differences of its primal
/// methods (`controller_core::check`, the checker a user's crate runs too), at the
/// built-in problems' tolerance (1e-6, step 1e-6); and 𝓗 against its definition.
fn check_derivatives<P: TrainingProblem<f64>>(model: &str, problem: &P, point: &Point) {
    if let Err(e) = check(problem, point, &Tolerance::default()) {
        panic!("{model}: {e}");
    }
    let n = problem.state_dim();
    let mut f = vec![0.0; n];
    problem
        .dynamics(point.t, &point.z, &point.u, &mut f)
        .unwrap();
    let h = problem
        .hamiltonian(point.t, &point.z, &point.p, &point.u, &mut vec![0.0; n])
        .unwrap();
    let h_def = -f.iter().zip(&point.p).map(|(a, b)| a * b).sum::<f64>()
        - problem.running_cost(point.t, &point.z, &point.u).unwrap();
    assert!((h - h_def).abs() <= 1e-12 * h_def.abs().max(1.0));
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn quadrotor_point(rng: &mut ChaCha8Rng) -> Point {
    Point {
        t: rng.random_range(0.0..5.0),
        z: uniform(rng, 12, -1.5, 1.5),
        u: uniform(rng, 4, -0.7, 0.7),
        p: uniform(rng, 12, -1.0, 1.0),
        lambda: uniform(rng, 12, -1.0, 1.0),
        w: uniform(rng, 4, -1.0, 1.0),
    }
}

fn bicycles_point(rng: &mut ChaCha8Rng, count: usize) -> Point {
    // Positions within a unit box, so that the interaction terms are not negligible.
    let mut z = Vec::new();
    let mut u = Vec::new();
    for _ in 0..count {
        z.extend([
            rng.random_range(-0.4..0.4),
            rng.random_range(-0.4..0.4),
            rng.random_range(-3.0..3.0),
            rng.random_range(0.3..2.0),
        ]);
        u.extend([rng.random_range(-0.45..0.45), rng.random_range(-1.8..1.8)]);
    }
    Point {
        t: rng.random_range(0.0..4.0),
        z,
        u,
        p: uniform(rng, 4 * count, -1.0, 1.0),
        lambda: uniform(rng, 4 * count, -1.0, 1.0),
        w: uniform(rng, 2 * count, -1.0, 1.0),
    }
}

#[test]
fn quadrotor_derivatives_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let q = Quadrotor::<f64>::default();
    for _ in 0..50 {
        check_derivatives("quadrotor", &q, &quadrotor_point(&mut rng));
    }
    // Non-default constants take part in every derivative.
    let q = Quadrotor {
        mass: 0.8,
        gravity: 9.81,
        beta: 0.3,
        terminal_weight: 2.5,
        ..Quadrotor::default()
    };
    for _ in 0..20 {
        check_derivatives("quadrotor (modified)", &q, &quadrotor_point(&mut rng));
    }
}

#[test]
fn bicycle_derivatives_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for count in [1, 2, 3, 5] {
        let b = Bicycles::<f64>::new(count);
        for _ in 0..20 {
            check_derivatives("bicycles", &b, &bicycles_point(&mut rng, count));
        }
    }
    let b = Bicycles {
        wheelbase: 0.7,
        tracking_weight: 0.5,
        interaction_weight: 3.0,
        interaction_radius: 0.4,
        terminal_weight: 4.0,
        ..Bicycles::new(4)
    };
    for _ in 0..20 {
        check_derivatives("bicycles (modified)", &b, &bicycles_point(&mut rng, 4));
    }
}

#[test]
fn problem_model_dispatch_matches_the_models() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let point = quadrotor_point(&mut rng);
    let any = ProblemModel::Quadrotor(Quadrotor::<f64>::default());
    check_derivatives("ProblemModel::Quadrotor", &any, &point);
    let point = bicycles_point(&mut rng, 3);
    let any = ProblemModel::Bicycles(Bicycles::<f64>::new(3));
    check_derivatives("ProblemModel::Bicycles", &any, &point);
}

#[test]
fn wrong_lengths_are_errors_not_panics() {
    let q = Quadrotor::<f64>::default();
    let mut out = [0.0; 12];
    let e = q
        .dynamics(0.0, &[0.0; 11], &[0.0; 4], &mut out)
        .unwrap_err();
    assert_eq!((e.what, e.expected, e.found), ("z", 12, 11));
    assert!(q.running_cost(0.0, &[0.0; 12], &[0.0; 5]).is_err());
    assert!(q.terminal_cost_grad(&[0.0; 12], &mut [0.0; 3]).is_err());
    let b = Bicycles::<f64>::new(3);
    assert!(b
        .dynamics(0.0, &[0.0; 12], &[0.0; 5], &mut [0.0; 12])
        .is_err());
    assert!(b
        .running_cost_grad_z(0.0, &[0.0; 11], &[0.0; 6], &mut [0.0; 12])
        .is_err());
    assert!(b
        .hamiltonian_hess_uu(0.0, &[0.0; 12], &[0.0; 12], &[0.0; 6], &mut [0.0; 35])
        .is_err());
    assert!(b.project(&mut [0.0; 7]).is_err());
}

#[test]
fn circle_swap_layout_matches_problems_md() {
    let n = 5;
    let b = Bicycles::<f64>::new(n);
    for i in 0..n {
        let lane = b.lane(i);
        let th = 2.0 * std::f64::consts::PI * i as f64 / n as f64;
        assert!((lane.start[0] - 2.0 * th.cos()).abs() < 1e-12);
        assert!((lane.start[1] - 2.0 * th.sin()).abs() < 1e-12);
        let tg = th + std::f64::consts::PI + std::f64::consts::PI / (4.0 * n as f64);
        assert!((lane.goal[0] - 2.0 * tg.cos()).abs() < 1e-12);
        assert!((lane.goal[1] - 2.0 * tg.sin()).abs() < 1e-12);
        // Every reference passes within R sin(π/(8N)) of the centre at t = T/2.
        let mid = lane.reference(2.0, 4.0);
        let d = (mid[0].powi(2) + mid[1].powi(2)).sqrt();
        assert!(d <= 2.0 * (std::f64::consts::PI / (8.0 * n as f64)).sin() + 1e-12);
        // The reference starts at the start and ends at the goal.
        let end = lane.reference(4.0, 4.0);
        assert!((end[0] - lane.goal[0]).abs() < 1e-12 && (end[1] - lane.goal[1]).abs() < 1e-12);
    }
    let mut mean = vec![0.0; 4 * n];
    b.initial_mean(&mut mean).unwrap();
    let mut f = vec![0.0; 4 * n];
    // At the mean initial state with zero control, each bicycle moves towards its goal.
    b.dynamics(0.0, &mean, &vec![0.0; 2 * n], &mut f).unwrap();
    for i in 0..n {
        let lane = b.lane(i);
        let dir = [lane.goal[0] - lane.start[0], lane.goal[1] - lane.start[1]];
        assert!(f[4 * i] * dir[0] + f[4 * i + 1] * dir[1] > 0.0);
    }
}

#[test]
fn f32_and_f64_models_agree() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    let q64 = Quadrotor::<f64>::default();
    let q32: Quadrotor<f32> = q64.cast();
    for _ in 0..100 {
        let pt = quadrotor_point(&mut rng);
        let mut g64 = [0.0f64; 4];
        let mut g32 = [0.0f32; 4];
        q64.hamiltonian_grad_u(pt.t, &pt.z, &pt.p, &pt.u, &mut g64)
            .unwrap();
        let c = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        q32.hamiltonian_grad_u(pt.t as f32, &c(&pt.z), &c(&pt.p), &c(&pt.u), &mut g32)
            .unwrap();
        let g32: Vec<f64> = g32.iter().map(|&x| x as f64).collect();
        assert!(rel_err(&g32, &g64) < 1e-5);
    }
}

/// The cached ∇_u𝓗 of the fixed-point loop is bit-identical to the direct one.
#[test]
fn cached_hamiltonian_gradient_is_identical() {
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let check = |problem: &dyn TrainingProblem<f64>, pt: &Point| {
        let m = problem.control_dim();
        let len = problem.hamiltonian_cache_len();
        assert!(len <= m, "the cache must fit in m entries");
        let mut cache = vec![0.0; len];
        problem
            .prepare_hamiltonian(pt.t, &pt.z, &pt.p, &mut cache)
            .unwrap();
        let mut a = vec![0.0; m];
        let mut b = vec![0.0; m];
        problem
            .hamiltonian_grad_u(pt.t, &pt.z, &pt.p, &pt.u, &mut a)
            .unwrap();
        problem
            .hamiltonian_grad_u_cached(&cache, &pt.u, &mut b)
            .unwrap();
        assert_eq!(a, b);
    };
    for _ in 0..50 {
        check(&Quadrotor::<f64>::default(), &quadrotor_point(&mut rng));
        check(&Bicycles::<f64>::new(4), &bicycles_point(&mut rng, 4));
        check(
            &ProblemModel::Bicycles(Bicycles::<f64>::new(2)),
            &bicycles_point(&mut rng, 2),
        );
    }
}

/// `running_cost_with_grad_z` (the adjoint's fused call) gives the bits of
/// `running_cost` and `running_cost_grad_z`: for the bicycles' one-pass version (also
/// through `ProblemModel`, and for 20 bicycles, whose 190 pair kernels it shares) the
/// cost is formed as `running_cost` forms it (the bicycles' `running_cost_grad_z` is the
/// same pass, checked against finite differences of `running_cost` above), and for the
/// quadrotor the trait's default; and it rejects wrong lengths as the two do.
#[test]
fn fused_running_cost_and_gradient_is_bit_identical() {
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let check = |problem: &dyn TrainingProblem<f64>, pt: &Point| {
        let n = problem.state_dim();
        let (mut separate, mut fused) = (vec![0.0; n], vec![f64::NAN; n]);
        problem
            .running_cost_grad_z(pt.t, &pt.z, &pt.u, &mut separate)
            .unwrap();
        let cost = problem.running_cost(pt.t, &pt.z, &pt.u).unwrap();
        let fused_cost = problem
            .running_cost_with_grad_z(pt.t, &pt.z, &pt.u, &mut fused)
            .unwrap();
        assert_eq!(fused_cost.to_bits(), cost.to_bits());
        assert_eq!(
            fused.iter().map(|x| x.to_bits()).collect::<Vec<_>>(),
            separate.iter().map(|x| x.to_bits()).collect::<Vec<_>>()
        );
    };
    for _ in 0..30 {
        check(&Quadrotor::<f64>::default(), &quadrotor_point(&mut rng));
        check(&Bicycles::<f64>::new(5), &bicycles_point(&mut rng, 5));
        check(&Bicycles::<f64>::new(20), &bicycles_point(&mut rng, 20));
        check(
            &ProblemModel::Bicycles(Bicycles::<f64>::new(3)),
            &bicycles_point(&mut rng, 3),
        );
    }
    let b = Bicycles::<f64>::new(3);
    assert!(b
        .running_cost_with_grad_z(0.0, &[0.0; 12], &[0.0; 6], &mut [0.0; 11])
        .is_err());
    assert!(b
        .running_cost_with_grad_z(0.0, &[0.0; 12], &[0.0; 5], &mut [0.0; 12])
        .is_err());
}

/// The checker can fail: a quadrotor whose (∂_z g)ᵀw is off by 1 % in one entry, and
/// one whose ∇_u L has the wrong sign, are caught and named; a wrong slice length is an
/// error, not a panic.
#[test]
fn the_derivative_checker_catches_a_wrong_derivative() {
    struct Off {
        q: Quadrotor<f64>,
        which: &'static str,
    }
    macro_rules! forward {
        ($($name:ident($($arg:ident: $ty:ty),*) -> $ret:ty;)*) => {$(
            fn $name(&self, $($arg: $ty),*) -> $ret {
                self.q.$name($($arg),*)
            }
        )*};
    }
    impl Problem<f64> for Off {
        forward! {
            state_dim() -> usize;
            control_dim() -> usize;
            horizon() -> f64;
            steps() -> usize;
            dynamics(t: f64, z: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            running_cost(t: f64, z: &[f64], u: &[f64]) -> Result<f64, controller_core::DimensionError>;
            terminal_cost(z: &[f64]) -> Result<f64, controller_core::DimensionError>;
            control_bounds(j: usize) -> Option<(f64, f64)>;
            hamiltonian_grad_u(t: f64, z: &[f64], p: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            hamiltonian_hess_uu_diag(t: f64, z: &[f64], p: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            initial_mean(out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            initial_std(out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            target_error(z: &[f64]) -> Result<f64, controller_core::DimensionError>;
        }
    }
    impl TrainingProblem<f64> for Off {
        forward! {
            dynamics_vjp_z(t: f64, z: &[f64], u: &[f64], l: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            dynamics_vjp_u(t: f64, z: &[f64], u: &[f64], l: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            dynamics_jvp_u(t: f64, z: &[f64], u: &[f64], w: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            running_cost_grad_z(t: f64, z: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            terminal_cost_grad(z: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
            hamiltonian_hess_uu(t: f64, z: &[f64], p: &[f64], u: &[f64], out: &mut [f64]) -> Result<(), controller_core::DimensionError>;
        }
        fn running_cost_grad_u(
            &self,
            t: f64,
            z: &[f64],
            u: &[f64],
            out: &mut [f64],
        ) -> Result<(), controller_core::DimensionError> {
            self.q.running_cost_grad_u(t, z, u, out)?;
            if self.which == "grad_u" {
                out.iter_mut().for_each(|x| *x = -*x);
            }
            Ok(())
        }
        fn hamiltonian_grad_u_vjp_z(
            &self,
            t: f64,
            z: &[f64],
            p: &[f64],
            u: &[f64],
            w: &[f64],
            out: &mut [f64],
        ) -> Result<(), controller_core::DimensionError> {
            self.q.hamiltonian_grad_u_vjp_z(t, z, p, u, w, out)?;
            if self.which == "vjp_z" {
                out[4] *= 1.01;
            }
            Ok(())
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let point = quadrotor_point(&mut rng);
    let q = Quadrotor::<f64>::default();
    let tol = Tolerance::default();
    assert!(check(&Off { q, which: "none" }, &point, &tol).is_ok());
    for (which, name) in [("grad_u", "∇_u L"), ("vjp_z", "(∂_z g)ᵀw")] {
        match check(&Off { q, which }, &point, &tol) {
            Err(CheckError::Mismatch {
                derivative,
                relative_error,
                ..
            }) => {
                assert_eq!(derivative, name);
                assert!(relative_error > tol.relative);
            }
            other => panic!("{which}: {other:?}"),
        }
    }
    let mut short = point.clone();
    short.z.pop();
    assert!(matches!(
        check(&q, &short, &tol),
        Err(CheckError::Dimension(_))
    ));
}

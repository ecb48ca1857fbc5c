//! Forward-mode AD (`controller_core::autodiff`) against the models' hand-written
//! derivatives, the elementary functions against finite differences and known
//! derivatives, dimension errors, non-finite inputs, and a model that brings only its
//! primal methods.
//!
//! Tensor comparisons use the norm-relative error ‖ad − hand‖₂ / max(‖hand‖₂, FLOOR)
//! with FLOOR = 1e-14: a tensor that is exactly zero by hand (the quadrotor's ∇_z L)
//! must be zero to 1e-26 by AD, i.e. AD must find the structural zero too.
//! Run with `--nocapture` to see the worst error measured per derivative.

use std::collections::BTreeMap;

use controller_core::autodiff::{
    self, scratch_len, Autodiff, AutodiffScratch, Dual, GenericModel, HyperDual, PrimalOf,
    PrimalProblem,
};
use controller_core::fixed_point::{self, FixedPointSettings, Termination};
use controller_core::models::{Bicycles, ProblemModel, Quadrotor};
use controller_core::{DimensionError, Problem, Real, TrainingProblem};
use proptest::prelude::*;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Largest norm-relative error allowed between AD and a hand-written derivative.
const TOL: f64 = 1e-12;
/// Absolute floor on the reference norm (see the module docs).
const FLOOR: f64 = 1e-14;

fn norm(a: &[f64]) -> f64 {
    a.iter().map(|x| x * x).sum::<f64>().sqrt()
}

fn rel_err(ad: &[f64], hand: &[f64]) -> f64 {
    assert_eq!(ad.len(), hand.len());
    let diff: Vec<f64> = ad.iter().zip(hand).map(|(a, b)| a - b).collect();
    norm(&diff) / norm(hand).max(FLOOR)
}

/// The worst error seen per derivative (printed with `--nocapture`).
#[derive(Default)]
struct Worst(BTreeMap<&'static str, f64>);

impl Worst {
    fn check(&mut self, what: &'static str, model: &str, ad: &[f64], hand: &[f64]) {
        let e = rel_err(ad, hand);
        // `!(e <= TOL)` also catches a NaN error (an entry AD did not write).
        assert!(
            e <= TOL,
            "{model}: {what} relative error {e:.3e} > {TOL:e}\n ad   {ad:?}\n hand {hand:?}"
        );
        let w = self.0.entry(what).or_insert(0.0);
        *w = w.max(e);
    }

    fn print(&self, label: &str) {
        eprintln!("worst norm-relative errors, {label}:");
        for (what, e) in &self.0 {
            eprintln!("  {what:40} {e:.3e}");
        }
    }
}

/// A random evaluation point.
#[derive(Clone, Debug)]
struct Point {
    t: f64,
    z: Vec<f64>,
    u: Vec<f64>,
    p: Vec<f64>,
    lambda: Vec<f64>,
    w: Vec<f64>,
}

fn uniform(rng: &mut ChaCha8Rng, n: usize, lo: f64, hi: f64) -> Vec<f64> {
    (0..n).map(|_| rng.random_range(lo..hi)).collect()
}

fn quadrotor_point(rng: &mut ChaCha8Rng) -> Point {
    let mut z = uniform(rng, 12, -1.5, 1.5);
    // Angles over the whole circle.
    for a in &mut z[3..6] {
        *a = rng.random_range(-3.2..3.2);
    }
    Point {
        t: rng.random_range(0.0..5.0),
        z,
        u: uniform(rng, 4, -1.0, 1.0),
        p: uniform(rng, 12, -1.0, 1.0),
        lambda: uniform(rng, 12, -1.0, 1.0),
        w: uniform(rng, 4, -1.0, 1.0),
    }
}

/// A control coordinate with bound `b`: inside, on either bound, within a few ulps
/// or 1e-9 of it (either side), or a little outside.
fn near_bound(rng: &mut ChaCha8Rng, b: f64) -> f64 {
    let s = if rng.random_bool(0.5) { 1.0 } else { -1.0 };
    match rng.random_range(0..6) {
        0 | 1 => rng.random_range(-b..b),
        2 => s * b,
        3 => s * b * (1.0 - 4.0 * f64::EPSILON),
        4 => s * (b + rng.random_range(-1e-9..1e-9)),
        _ => s * b * rng.random_range(1.0..1.1),
    }
}

fn bicycles_point(rng: &mut ChaCha8Rng, b: &Bicycles<f64>) -> Point {
    let count = b.count;
    let mut z = Vec::new();
    let mut u = Vec::new();
    for _ in 0..count {
        // Positions within a unit box, so that the interaction terms are not negligible.
        z.extend([
            rng.random_range(-0.5..0.5),
            rng.random_range(-0.5..0.5),
            rng.random_range(-3.2..3.2),
            rng.random_range(-0.5..2.0),
        ]);
        u.extend([near_bound(rng, b.steer_max), near_bound(rng, b.accel_max)]);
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

/// Every AD derivative against the hand-written one at `pt`.
fn compare<P0, P1, P2>(
    model: &str,
    hand: &P0,
    first: &P1,
    second: &P2,
    pt: &Point,
    worst: &mut Worst,
) where
    P0: TrainingProblem<f64>,
    P1: PrimalProblem<Dual<f64>> + ?Sized,
    P2: PrimalProblem<HyperDual<f64>> + ?Sized,
{
    let (n, m) = (hand.state_dim(), hand.control_dim());
    let Point {
        t,
        z,
        u,
        p,
        lambda,
        w,
    } = pt;
    let t = *t;
    let mut b1 = vec![Dual::new(f64::NAN, f64::NAN); scratch_len(n, m)];
    let mut b2 = vec![HyperDual::hyper(f64::NAN, f64::NAN, f64::NAN, f64::NAN); scratch_len(n, m)];
    let s = &mut AutodiffScratch::new(&mut b1, &mut b2);
    // Outputs start as NaN: an entry AD does not write fails the comparison.
    let nan = |k: usize| vec![f64::NAN; k];
    let (mut hn, mut an, mut hm, mut am) = (nan(n), nan(n), nan(m), nan(m));

    hand.dynamics_vjp_z(t, z, u, lambda, &mut hn).unwrap();
    autodiff::dynamics_vjp_z(first, t, z, u, lambda, &mut an, s).unwrap();
    worst.check("dynamics_vjp_z", model, &an, &hn);
    let vjp_z = an.clone();

    hand.dynamics_vjp_u(t, z, u, lambda, &mut hm).unwrap();
    autodiff::dynamics_vjp_u(first, t, z, u, lambda, &mut am, s).unwrap();
    worst.check("dynamics_vjp_u", model, &am, &hm);

    hand.dynamics_jvp_u(t, z, u, w, &mut hn).unwrap();
    autodiff::dynamics_jvp_u(first, t, z, u, w, &mut an, s).unwrap();
    worst.check("dynamics_jvp_u", model, &an, &hn);

    hand.running_cost_grad_z(t, z, u, &mut hn).unwrap();
    autodiff::running_cost_grad_z(first, t, z, u, &mut an, s).unwrap();
    worst.check("running_cost_grad_z", model, &an, &hn);
    let grad_z = an.clone();

    an.fill(f64::NAN);
    let l_hand = hand.running_cost_with_grad_z(t, z, u, &mut hn).unwrap();
    let l_ad = autodiff::running_cost_with_grad_z(first, t, z, u, &mut an, s).unwrap();
    worst.check("running_cost_with_grad_z", model, &an, &hn);
    // The value is the primal running cost, bit for bit.
    assert_eq!(
        l_ad.to_bits(),
        l_hand.to_bits(),
        "{model}: L {l_ad} vs {l_hand}"
    );

    hand.running_cost_grad_u(t, z, u, &mut hm).unwrap();
    autodiff::running_cost_grad_u(first, t, z, u, &mut am, s).unwrap();
    worst.check("running_cost_grad_u", model, &am, &hm);

    hand.terminal_cost_grad(z, &mut hn).unwrap();
    autodiff::terminal_cost_grad(first, z, &mut an, s).unwrap();
    worst.check("terminal_cost_grad", model, &an, &hn);

    hand.hamiltonian_grad_u(t, z, p, u, &mut hm).unwrap();
    autodiff::hamiltonian_grad_u(first, t, z, p, u, &mut am, s).unwrap();
    worst.check("hamiltonian_grad_u", model, &am, &hm);

    // The fused state terms: the two functions' outputs, bit for bit, and the cost.
    let (mut v, mut g) = (nan(n), nan(n));
    let l_fused =
        autodiff::dynamics_vjp_z_and_running_cost_grad_z(first, t, z, u, lambda, &mut v, &mut g, s)
            .unwrap();
    assert_eq!(bits(&v), bits(&vjp_z), "{model}: fused vjp");
    assert_eq!(bits(&g), bits(&grad_z), "{model}: fused grad");
    assert_eq!(l_fused.to_bits(), l_hand.to_bits());

    hand.hamiltonian_grad_u_vjp_z(t, z, p, u, w, &mut hn)
        .unwrap();
    autodiff::hamiltonian_grad_u_vjp_z(second, t, z, p, u, w, &mut an, s).unwrap();
    worst.check("hamiltonian_grad_u_vjp_z", model, &an, &hn);

    let (mut hh, mut ah) = (nan(m * m), nan(m * m));
    hand.hamiltonian_hess_uu(t, z, p, u, &mut hh).unwrap();
    autodiff::hamiltonian_hess_uu(second, t, z, p, u, &mut ah, s).unwrap();
    worst.check("hamiltonian_hess_uu", model, &ah, &hh);
    for j in 0..m {
        for k in 0..m {
            assert_eq!(ah[j * m + k].to_bits(), ah[k * m + j].to_bits());
        }
    }

    hand.hamiltonian_hess_uu_diag(t, z, p, u, &mut hm).unwrap();
    autodiff::hamiltonian_hess_uu_diag(second, t, z, p, u, &mut am, s).unwrap();
    worst.check("hamiltonian_hess_uu_diag", model, &am, &hm);

    // The dual models' values are the primal model's, bit for bit.
    let lift = |x: &[f64]| x.iter().map(|&v| Dual::constant(v)).collect::<Vec<_>>();
    let mut fd = vec![Dual::default(); n];
    PrimalProblem::dynamics(first, Dual::constant(t), &lift(z), &lift(u), &mut fd).unwrap();
    hand.dynamics(t, z, u, &mut hn).unwrap();
    assert_eq!(
        bits(&fd.iter().map(|d| d.value).collect::<Vec<_>>()),
        bits(&hn)
    );
    assert_eq!(
        PrimalProblem::terminal_cost(first, &lift(z))
            .unwrap()
            .value
            .to_bits(),
        hand.terminal_cost(z).unwrap().to_bits()
    );
}

fn bits(a: &[f64]) -> Vec<u64> {
    a.iter().map(|x| x.to_bits()).collect()
}

fn compare_quadrotor(label: &str, q: &Quadrotor<f64>, points: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (qd, qh) = (q.cast::<Dual<f64>>(), q.cast::<HyperDual<f64>>());
    let mut worst = Worst::default();
    for _ in 0..points {
        compare(label, q, &qd, &qh, &quadrotor_point(&mut rng), &mut worst);
    }
    worst.print(label);
}

fn compare_bicycles(label: &str, b: &Bicycles<f64>, points: usize, seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let (bd, bh) = (b.cast::<Dual<f64>>(), b.cast::<HyperDual<f64>>());
    let mut worst = Worst::default();
    for _ in 0..points {
        compare(label, b, &bd, &bh, &bicycles_point(&mut rng, b), &mut worst);
    }
    worst.print(label);
}

#[test]
fn quadrotor_ad_matches_hand_written_derivatives() {
    compare_quadrotor("quadrotor", &Quadrotor::default(), 300, 11);
    let modified = Quadrotor {
        mass: 0.8,
        gravity: 9.81,
        beta: 0.3,
        terminal_weight: 2.5,
        ..Quadrotor::default()
    };
    compare_quadrotor("quadrotor (modified)", &modified, 100, 12);
}

#[test]
fn one_bicycle_ad_matches_hand_written_derivatives() {
    compare_bicycles("1 bicycle", &Bicycles::new(1), 300, 21);
}

#[test]
fn three_bicycles_ad_matches_hand_written_derivatives() {
    compare_bicycles("3 bicycles", &Bicycles::new(3), 200, 22);
    let modified = Bicycles {
        wheelbase: 0.7,
        steer_max: 0.4,
        accel_max: 1.5,
        tracking_weight: 0.5,
        interaction_weight: 3.0,
        interaction_radius: 0.4,
        terminal_weight: 4.0,
        ..Bicycles::new(3)
    };
    compare_bicycles("3 bicycles (modified)", &modified, 100, 23);
}

#[test]
fn five_bicycles_ad_matches_hand_written_derivatives() {
    compare_bicycles("5 bicycles", &Bicycles::new(5), 150, 24);
}

#[test]
fn twenty_bicycles_ad_matches_hand_written_derivatives() {
    compare_bicycles("20 bicycles", &Bicycles::new(20), 20, 25);
}

/// The same through `ProblemModel`'s dispatch (its casts are `GenericModel`'s).
#[test]
fn problem_model_ad_matches_hand_written_derivatives() {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    let mut worst = Worst::default();
    for any in [
        ProblemModel::Quadrotor(Quadrotor::<f64>::default()),
        ProblemModel::Bicycles(Bicycles::new(2)),
    ] {
        let (d, h): (ProblemModel<Dual<f64>>, ProblemModel<HyperDual<f64>>) =
            (any.cast_to(), any.cast_to());
        for _ in 0..30 {
            let pt = match &any {
                ProblemModel::Quadrotor(_) => quadrotor_point(&mut rng),
                ProblemModel::Bicycles(b) => bicycles_point(&mut rng, b),
            };
            compare(any.name(), &any, &d, &h, &pt, &mut worst);
            // Any `Problem` through `PrimalOf`, also as a trait object.
            let (dd, hd): (&dyn Problem<Dual<f64>>, &dyn Problem<HyperDual<f64>>) = (&d, &h);
            compare(
                any.name(),
                &any,
                &PrimalOf(dd),
                &PrimalOf(hd),
                &pt,
                &mut worst,
            );
        }
    }
}

/// Every `Problem` method of an `Autodiff` model against the hand-written model's.
fn compare_wrapper<P: TrainingProblem<f64>, A: TrainingProblem<f64>>(
    model: &str,
    hand: &P,
    ad: &A,
    pt: &Point,
) {
    let (n, m) = (hand.state_dim(), hand.control_dim());
    assert_eq!((ad.state_dim(), ad.control_dim()), (n, m));
    assert_eq!(ad.horizon(), hand.horizon());
    assert_eq!(ad.steps(), hand.steps());
    assert_eq!(ad.hessian_is_diagonal(), hand.hessian_is_diagonal());
    assert_eq!(ad.hamiltonian_cache_len(), 0);
    for j in 0..=m {
        assert_eq!(ad.control_bounds(j), hand.control_bounds(j));
    }
    let Point {
        t,
        z,
        u,
        p,
        lambda,
        w,
    } = pt;
    let t = *t;
    let mut worst = Worst::default();
    let (mut hn, mut an, mut hm, mut am) = (vec![0.0; n], vec![0.0; n], vec![0.0; m], vec![0.0; m]);
    hand.dynamics(t, z, u, &mut hn).unwrap();
    ad.dynamics(t, z, u, &mut an).unwrap();
    assert_eq!(bits(&an), bits(&hn));
    assert_eq!(
        ad.running_cost(t, z, u).unwrap().to_bits(),
        hand.running_cost(t, z, u).unwrap().to_bits()
    );
    assert_eq!(ad.terminal_cost(z).unwrap(), hand.terminal_cost(z).unwrap());
    assert_eq!(ad.target_error(z).unwrap(), hand.target_error(z).unwrap());
    hand.initial_mean(&mut hn).unwrap();
    ad.initial_mean(&mut an).unwrap();
    assert_eq!(an, hn);
    hand.initial_std(&mut hn).unwrap();
    ad.initial_std(&mut an).unwrap();
    assert_eq!(an, hn);
    let (mut pu_h, mut pu_a) = (u.clone(), u.clone());
    hand.project(&mut pu_h).unwrap();
    ad.project(&mut pu_a).unwrap();
    assert_eq!(pu_a, pu_h);

    macro_rules! same {
        ($what:literal, $h:ident, $a:ident, $method:ident($($arg:expr),*)) => {
            hand.$method($($arg,)* &mut $h).unwrap();
            ad.$method($($arg,)* &mut $a).unwrap();
            worst.check($what, model, &$a, &$h);
        };
    }
    same!("dynamics_vjp_z", hn, an, dynamics_vjp_z(t, z, u, lambda));
    same!("dynamics_vjp_u", hm, am, dynamics_vjp_u(t, z, u, lambda));
    same!("dynamics_jvp_u", hn, an, dynamics_jvp_u(t, z, u, w));
    same!("running_cost_grad_z", hn, an, running_cost_grad_z(t, z, u));
    same!("running_cost_grad_u", hm, am, running_cost_grad_u(t, z, u));
    same!("terminal_cost_grad", hn, an, terminal_cost_grad(z));
    same!("hamiltonian_grad_u", hm, am, hamiltonian_grad_u(t, z, p, u));
    same!(
        "hamiltonian_grad_u_vjp_z",
        hn,
        an,
        hamiltonian_grad_u_vjp_z(t, z, p, u, w)
    );
    same!(
        "hamiltonian_hess_uu_diag",
        hm,
        am,
        hamiltonian_hess_uu_diag(t, z, p, u)
    );
    let (mut hh, mut ah) = (vec![0.0; m * m], vec![0.0; m * m]);
    same!(
        "hamiltonian_hess_uu",
        hh,
        ah,
        hamiltonian_hess_uu(t, z, p, u)
    );
    let l_h = hand.running_cost_with_grad_z(t, z, u, &mut hn).unwrap();
    let l_a = ad.running_cost_with_grad_z(t, z, u, &mut an).unwrap();
    assert_eq!(l_a.to_bits(), l_h.to_bits());
    worst.check("running_cost_with_grad_z", model, &an, &hn);
}

#[test]
fn autodiff_wrapper_matches_hand_written_models() {
    let mut rng = ChaCha8Rng::seed_from_u64(31);
    let q = Quadrotor::<f64>::default();
    let ad = Autodiff::<_, { scratch_len(12, 4) }>::new(q);
    assert_eq!(ad.model(), &q);
    for _ in 0..30 {
        compare_wrapper("Autodiff<Quadrotor>", &q, &ad, &quadrotor_point(&mut rng));
    }
    // A capacity larger than the problem needs (20 bicycles' for 5).
    let b = Bicycles::<f64>::new(5);
    let ad = Autodiff::<_, { scratch_len(80, 40) }>::new(b);
    for _ in 0..30 {
        compare_wrapper("Autodiff<Bicycles>", &b, &ad, &bicycles_point(&mut rng, &b));
    }
    let any = ProblemModel::Bicycles(Bicycles::<f64>::new(3));
    let ad = Autodiff::<_, { scratch_len(12, 6) }>::new(any);
    let ProblemModel::Bicycles(b) = any else {
        unreachable!()
    };
    for _ in 0..10 {
        compare_wrapper(
            "Autodiff<ProblemModel>",
            &any,
            &ad.clone(),
            &bicycles_point(&mut rng, &b),
        );
    }
}

/// AD over `Dual<f32>` (what the firmware would run) against the models' f32
/// hand-written derivatives, on fixed-size scratch: f32 rounding, so a looser bound
/// (1e-5, against f32's ε = 1.2e-7).
#[test]
fn f32_ad_matches_f32_hand_written_derivatives() {
    fn check<P0, P1, P2>(hand: &P0, first: &P1, second: &P2, pt: &Point, worst: &mut f64)
    where
        P0: TrainingProblem<f32>,
        P1: PrimalProblem<Dual<f32>>,
        P2: PrimalProblem<HyperDual<f32>>,
    {
        const LEN: usize = scratch_len(20, 10);
        let (n, m) = (hand.state_dim(), hand.control_dim());
        let c = |v: &[f64]| v.iter().map(|&x| x as f32).collect::<Vec<_>>();
        let (t, z, u, p, l, w) = (
            pt.t as f32,
            c(&pt.z),
            c(&pt.u),
            c(&pt.p),
            c(&pt.lambda),
            c(&pt.w),
        );
        let mut b1 = [Dual::<f32>::default(); LEN];
        let mut b2 = [HyperDual::<f32>::default(); LEN];
        let s = &mut AutodiffScratch::new(&mut b1, &mut b2);
        let mut err = |a: &[f32], b: &[f32]| {
            let a: Vec<f64> = a.iter().map(|&x| x as f64).collect();
            let b: Vec<f64> = b.iter().map(|&x| x as f64).collect();
            let e = norm(&a.iter().zip(&b).map(|(x, y)| x - y).collect::<Vec<_>>())
                / norm(&b).max(1e-6);
            assert!(
                e <= 1e-5,
                "f32: relative error {e:.3e}\n ad   {a:?}\n hand {b:?}"
            );
            *worst = worst.max(e);
        };
        let (mut hn, mut an, mut hm, mut am) =
            (vec![0.0; n], vec![0.0; n], vec![0.0; m], vec![0.0; m]);
        hand.dynamics_vjp_z(t, &z, &u, &l, &mut hn).unwrap();
        autodiff::dynamics_vjp_z(first, t, &z, &u, &l, &mut an, s).unwrap();
        err(&an, &hn);
        hand.hamiltonian_grad_u(t, &z, &p, &u, &mut hm).unwrap();
        autodiff::hamiltonian_grad_u(first, t, &z, &p, &u, &mut am, s).unwrap();
        err(&am, &hm);
        hand.running_cost_grad_z(t, &z, &u, &mut hn).unwrap();
        autodiff::running_cost_grad_z(first, t, &z, &u, &mut an, s).unwrap();
        err(&an, &hn);
        hand.hamiltonian_grad_u_vjp_z(t, &z, &p, &u, &w, &mut hn)
            .unwrap();
        autodiff::hamiltonian_grad_u_vjp_z(second, t, &z, &p, &u, &w, &mut an, s).unwrap();
        err(&an, &hn);
        hand.hamiltonian_hess_uu_diag(t, &z, &p, &u, &mut hm)
            .unwrap();
        autodiff::hamiltonian_hess_uu_diag(second, t, &z, &p, &u, &mut am, s).unwrap();
        err(&am, &hm);
    }
    let mut rng = ChaCha8Rng::seed_from_u64(32);
    let mut worst = 0.0f64;
    let q = Quadrotor::<f32>::default();
    let b = Bicycles::<f32>::new(5);
    let b64 = Bicycles::<f64>::new(5);
    for _ in 0..50 {
        check(
            &q,
            &q.cast::<Dual<f32>>(),
            &q.cast::<HyperDual<f32>>(),
            &quadrotor_point(&mut rng),
            &mut worst,
        );
        check(
            &b,
            &b.cast::<Dual<f32>>(),
            &b.cast::<HyperDual<f32>>(),
            &bicycles_point(&mut rng, &b64),
            &mut worst,
        );
    }
    eprintln!("worst norm-relative error, f32: {worst:.3e}");
}

// ---------------------------------------------------------------------------------------
// Elementary functions
// ---------------------------------------------------------------------------------------

type D = Dual<f64>;
type H = HyperDual<f64>;

/// An elementary function of one variable over both dual types, with its first and
/// second derivatives written with std's f64 functions.
struct Elementary {
    name: &'static str,
    f1: fn(D) -> D,
    f2: fn(H) -> H,
    value: fn(f64) -> f64,
    d1: fn(f64) -> f64,
    d2: fn(f64) -> f64,
    /// The points to check at (inside the domain).
    points: &'static [f64],
    /// Where a piecewise function has no derivative (finite differences skip them).
    kinks: &'static [f64],
}

const POINTS: &[f64] = &[-2.7, -1.1, -0.4, -1e-3, 1e-3, 0.3, 0.9, 1.6, 3.1];
const POSITIVE: &[f64] = &[1e-3, 0.05, 0.3, 0.9, 1.6, 3.1, 25.0];
/// Inside (−π/2, π/2), where tan is smooth.
const TAN_POINTS: &[f64] = &[-1.4, -0.7, -1e-3, 0.2, 0.5, 1.1, 1.5];
/// Above −1, the domain of ln(1 + x).
const LN1P_POINTS: &[f64] = &[-0.9, -0.3, -1e-3, 1e-3, 0.4, 2.0, 30.0];
/// Including large |x|, where 1 − tanh² would cancel.
const TANH_POINTS: &[f64] = &[-25.0, -8.0, -1.1, -1e-3, 0.0, 0.3, 1.6, 12.0, 30.0];

fn sech2(x: f64) -> f64 {
    1.0 / x.cosh().powi(2)
}

fn elementary() -> Vec<Elementary> {
    vec![
        Elementary {
            name: "exp",
            f1: |x| x.exp(),
            f2: |x| x.exp(),
            value: f64::exp,
            d1: f64::exp,
            d2: f64::exp,
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "ln",
            f1: |x| x.ln(),
            f2: |x| x.ln(),
            value: f64::ln,
            d1: |x| 1.0 / x,
            d2: |x| -1.0 / (x * x),
            points: POSITIVE,
            kinks: &[],
        },
        Elementary {
            name: "ln_1p",
            f1: |x| x.ln_1p(),
            f2: |x| x.ln_1p(),
            value: f64::ln_1p,
            d1: |x| 1.0 / (1.0 + x),
            d2: |x| -1.0 / (1.0 + x).powi(2),
            points: LN1P_POINTS,
            kinks: &[],
        },
        Elementary {
            name: "expm1",
            f1: |x| x.expm1(),
            f2: |x| x.expm1(),
            value: f64::exp_m1,
            d1: f64::exp,
            d2: f64::exp,
            points: &[-40.0, -2.7, -1e-3, 1e-3, 0.9, 3.1],
            kinks: &[],
        },
        Elementary {
            name: "tanh",
            f1: |x| x.tanh(),
            f2: |x| x.tanh(),
            value: f64::tanh,
            d1: sech2,
            d2: |x| -2.0 * x.tanh() * sech2(x),
            points: TANH_POINTS,
            kinks: &[],
        },
        Elementary {
            name: "sin",
            f1: |x| x.sin(),
            f2: |x| x.sin(),
            value: f64::sin,
            d1: f64::cos,
            d2: |x| -x.sin(),
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "cos",
            f1: |x| x.cos(),
            f2: |x| x.cos(),
            value: f64::cos,
            d1: |x| -x.sin(),
            d2: |x| -x.cos(),
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "tan",
            f1: |x| x.tan(),
            f2: |x| x.tan(),
            value: f64::tan,
            d1: |x| 1.0 / x.cos().powi(2),
            d2: |x| 2.0 * x.tan() / x.cos().powi(2),
            points: TAN_POINTS,
            kinks: &[],
        },
        Elementary {
            name: "sqrt",
            f1: |x| x.sqrt(),
            f2: |x| x.sqrt(),
            value: f64::sqrt,
            d1: |x| 0.5 / x.sqrt(),
            d2: |x| -0.25 / (x * x.sqrt()),
            points: POSITIVE,
            kinks: &[],
        },
        Elementary {
            name: "abs",
            f1: |x| x.abs(),
            f2: |x| x.abs(),
            value: f64::abs,
            d1: f64::signum,
            d2: |_| 0.0,
            points: POINTS,
            kinks: &[0.0],
        },
        Elementary {
            name: "sq",
            f1: |x| x.sq(),
            f2: |x| x.sq(),
            value: |x| x * x,
            d1: |x| 2.0 * x,
            d2: |_| 2.0,
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "exp(x)·x²",
            f1: |x| x.exp() * x * x,
            f2: |x| x.exp() * x * x,
            value: |x| x.exp() * x * x,
            d1: |x| x.exp() * (x * x + 2.0 * x),
            d2: |x| x.exp() * (x * x + 4.0 * x + 2.0),
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "1/(1 + x²)",
            f1: |x| D::ONE / (D::ONE + x * x),
            f2: |x| H::ONE / (H::ONE + x * x),
            value: |x| 1.0 / (1.0 + x * x),
            d1: |x| -2.0 * x / (1.0 + x * x).powi(2),
            d2: |x| (6.0 * x * x - 2.0) / (1.0 + x * x).powi(3),
            points: POINTS,
            kinks: &[],
        },
        Elementary {
            name: "max(x, 0.5)",
            f1: |x| x.max(D::from_f64(0.5)),
            f2: |x| x.max(H::from_f64(0.5)),
            value: |x| x.max(0.5),
            d1: |x| if x > 0.5 { 1.0 } else { 0.0 },
            d2: |_| 0.0,
            points: POINTS,
            kinks: &[0.5],
        },
        Elementary {
            name: "min(x², 1)",
            f1: |x| (x * x).min(D::ONE),
            f2: |x| (x * x).min(H::ONE),
            value: |x| (x * x).min(1.0),
            d1: |x| if x * x < 1.0 { 2.0 * x } else { 0.0 },
            d2: |x| if x * x < 1.0 { 2.0 } else { 0.0 },
            points: POINTS,
            kinks: &[-1.0, 1.0],
        },
        Elementary {
            name: "clamp_to(x³, −1, 2)",
            f1: |x| (x * x * x).clamp_to(D::from_f64(-1.0), D::TWO),
            f2: |x| (x * x * x).clamp_to(H::from_f64(-1.0), H::TWO),
            value: |x| (x * x * x).clamp(-1.0, 2.0),
            d1: |x| {
                if (-1.0..=2.0).contains(&(x * x * x)) {
                    3.0 * x * x
                } else {
                    0.0
                }
            },
            d2: |x| {
                if (-1.0..=2.0).contains(&(x * x * x)) {
                    6.0 * x
                } else {
                    0.0
                }
            },
            points: POINTS,
            kinks: &[-1.0, 1.259_921_049_894_873_2],
        },
    ]
}

fn close(a: f64, b: f64, tol: f64) -> bool {
    (a - b).abs() <= tol * b.abs().max(1e-300)
}

/// Values to a few ulps of std's (libm's are not std's bits), first derivatives to
/// 1e-14 and second derivatives (hyper-dual, ε₁ = ε₂ = 1) to 1e-12 of the known
/// formulas, relative.
#[test]
fn elementary_functions_have_known_derivatives() {
    for e in elementary() {
        for &x in e.points {
            let y = (e.f1)(D::variable(x));
            assert!(
                close(y.value, (e.value)(x), 4e-16),
                "{}({x}) = {}",
                e.name,
                y.value
            );
            let d1 = (e.d1)(x);
            assert!(
                close(y.tangent, d1, 1e-14) || (d1 == 0.0 && y.tangent == 0.0),
                "{}'({x}) = {}, expected {d1}",
                e.name,
                y.tangent
            );
            let h = (e.f2)(H::hyper(x, 1.0, 1.0, 0.0));
            let d2 = (e.d2)(x);
            assert!(
                close(h.tangent.tangent, d2, 1e-12) || (d2 == 0.0 && h.tangent.tangent == 0.0),
                "{}''({x}) = {}, expected {d2}",
                e.name,
                h.tangent.tangent
            );
            // Both first-order parts of the hyper-dual are the first derivative, and its
            // value the value.
            assert_eq!(h.value.value.to_bits(), y.value.to_bits());
            assert_eq!(h.value.tangent.to_bits(), y.tangent.to_bits());
            assert_eq!(h.tangent.value.to_bits(), y.tangent.to_bits());
        }
    }
}

/// The central difference of `f` at `x` with step `h` = 1e-4·max(|x|, 1e-3), and half
/// that, Richardson-extrapolated: truncation error O(h⁴).
fn richardson(f: impl Fn(f64) -> f64, x: f64) -> f64 {
    let h = 1e-4 * x.abs().max(1e-3);
    let c = |h: f64| (f(x + h) - f(x - h)) / (2.0 * h);
    (4.0 * c(h / 2.0) - c(h)) / 3.0
}

/// Central differences of the value (Richardson-extrapolated, so the truncation error
/// is O(h⁴)) against every tangent, away from kinks.
#[test]
fn elementary_tangents_match_finite_differences() {
    for e in elementary() {
        for &x in e.points {
            // A step relative to |x|, so that ln and sqrt near 0 and tan near π/2
            // keep their truncation error small.
            let h = 1e-4 * x.abs().max(1e-3);
            if e.kinks.iter().any(|k| (x - k).abs() < 2.0 * h) {
                continue;
            }
            let fd = richardson(|x| (e.f1)(D::constant(x)).value, x);
            let ad = (e.f1)(D::variable(x)).tangent;
            assert!(
                (ad - fd).abs() <= 1e-8 * fd.abs().max(1.0),
                "{}'({x}): ad {ad}, finite differences {fd}",
                e.name
            );
        }
    }
    // Two-variable operations: partial derivatives by differences in each argument.
    type Binary = fn(D, D) -> D;
    let ops: [(&str, Binary); 5] = [
        ("x·y", |x, y| x * y),
        ("x/y", |x, y| x / y),
        ("x − y", |x, y| x - y),
        ("atan2(x, y)", |x, y| x.atan2(y)),
        ("sqrt(x² + y²)", |x, y| (x * x + y * y).sqrt()),
    ];
    for (name, op) in ops {
        for &(x, y) in &[
            (0.3, 1.2),
            (-0.8, 0.4),
            (0.5, -2.0),
            (-1.5, -0.1),
            (2.0, 0.7),
        ] {
            let f = |x: f64, y: f64| op(D::constant(x), D::constant(y)).value;
            let fd_x = richardson(|x| f(x, y), x);
            let fd_y = richardson(|y| f(x, y), y);
            let ad_x = op(D::variable(x), D::constant(y)).tangent;
            let ad_y = op(D::constant(x), D::variable(y)).tangent;
            assert!(
                (ad_x - fd_x).abs() <= 1e-8 * fd_x.abs().max(1.0),
                "{name} ∂x: {ad_x} vs {fd_x}"
            );
            assert!(
                (ad_y - fd_y).abs() <= 1e-8 * fd_y.abs().max(1.0),
                "{name} ∂y: {ad_y} vs {fd_y}"
            );
        }
    }
}

/// Mixed second partials through the two infinitesimals: ε₁ on x, ε₂ on y.
#[test]
fn hyper_duals_give_mixed_partials() {
    for &(x, y) in &[(0.3, 1.2), (-0.8, 0.4), (0.5, -2.0), (-1.5, -0.1)] {
        let (hx, hy) = (H::hyper(x, 1.0, 0.0, 0.0), H::hyper(y, 0.0, 1.0, 0.0));
        let r2: f64 = x * x + y * y;
        let cases = [
            ("x·y", (hx * hy).tangent.tangent, 1.0),
            ("x/y", (hx / hy).tangent.tangent, -1.0 / (y * y)),
            (
                "atan2(x, y)",
                hx.atan2(hy).tangent.tangent,
                (x * x - y * y) / (r2 * r2),
            ),
            (
                "exp(x·y)",
                (hx * hy).exp().tangent.tangent,
                (1.0 + x * y) * (x * y).exp(),
            ),
            (
                "sin(x)·cos(y)",
                (hx.sin() * hy.cos()).tangent.tangent,
                -x.cos() * y.sin(),
            ),
            (
                "sqrt(x² + y²)",
                (hx * hx + hy * hy).sqrt().tangent.tangent,
                -x * y / r2.powf(1.5),
            ),
        ];
        for (name, ad, exact) in cases {
            assert!(
                close(ad, exact, 1e-12),
                "{name} at ({x}, {y}): {ad} vs {exact}"
            );
        }
    }
}

#[test]
fn non_finite_values_and_tangents_are_not_finite() {
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        assert!(!D::new(bad, 0.0).is_finite());
        assert!(!D::new(0.0, bad).is_finite());
        assert!(!H::hyper(0.0, 0.0, 0.0, bad).is_finite());
        for e in elementary() {
            // Where f64 gives a non-finite value (NaN in, or ln(∞), …) the dual is
            // non-finite; where f64 gives a finite one (exp(−∞) = 0, max(NaN, ½) = ½)
            // that is IEEE's answer, and the dual's value is it too.
            let y = (e.f1)(D::new(bad, 1.0));
            if (e.value)(bad).is_finite() {
                assert_eq!(y.value, (e.value)(bad), "{}({bad})", e.name);
            } else {
                assert!(!y.is_finite(), "{}({bad}) = {y:?}", e.name);
            }
            // A non-finite tangent at a point where the function is differentiable
            // stays non-finite.
            assert!(
                !(e.f1)(D::new(0.7, bad)).is_finite(),
                "{}: tangent {bad}",
                e.name
            );
        }
    }
}

// ---------------------------------------------------------------------------------------
// Dimension errors and non-finite inputs
// ---------------------------------------------------------------------------------------

/// Runs every AD function on `pt` with the given scratch lengths, returning the first
/// error.
fn run_all<P1: PrimalProblem<Dual<f64>>, P2: PrimalProblem<HyperDual<f64>>>(
    first: &P1,
    second: &P2,
    pt: &Point,
    out_n: usize,
    out_m: usize,
    scratch: (usize, usize),
) -> Vec<(&'static str, Result<(), DimensionError>)> {
    let Point {
        t,
        z,
        u,
        p,
        lambda,
        w,
    } = pt;
    let t = *t;
    let mut b1 = vec![D::default(); scratch.0];
    let mut b2 = vec![H::default(); scratch.1];
    let s = &mut AutodiffScratch::new(&mut b1, &mut b2);
    let (mut on, mut om, mut on2) = (vec![0.0; out_n], vec![0.0; out_m], vec![0.0; out_n]);
    let mut omm = vec![0.0; out_m * out_m];
    vec![
        (
            "dynamics_vjp_z",
            autodiff::dynamics_vjp_z(first, t, z, u, lambda, &mut on, s),
        ),
        (
            "dynamics_vjp_u",
            autodiff::dynamics_vjp_u(first, t, z, u, lambda, &mut om, s),
        ),
        (
            "dynamics_jvp_u",
            autodiff::dynamics_jvp_u(first, t, z, u, w, &mut on, s),
        ),
        (
            "running_cost_grad_z",
            autodiff::running_cost_grad_z(first, t, z, u, &mut on, s),
        ),
        (
            "running_cost_with_grad_z",
            autodiff::running_cost_with_grad_z(first, t, z, u, &mut on, s).map(|_| ()),
        ),
        (
            "running_cost_grad_u",
            autodiff::running_cost_grad_u(first, t, z, u, &mut om, s),
        ),
        (
            "terminal_cost_grad",
            autodiff::terminal_cost_grad(first, z, &mut on, s),
        ),
        (
            "hamiltonian_grad_u",
            autodiff::hamiltonian_grad_u(first, t, z, p, u, &mut om, s),
        ),
        (
            "dynamics_vjp_z_and_running_cost_grad_z",
            autodiff::dynamics_vjp_z_and_running_cost_grad_z(
                first, t, z, u, lambda, &mut on, &mut on2, s,
            )
            .map(|_| ()),
        ),
        (
            "hamiltonian_grad_u_vjp_z",
            autodiff::hamiltonian_grad_u_vjp_z(second, t, z, p, u, w, &mut on, s),
        ),
        (
            "hamiltonian_hess_uu",
            autodiff::hamiltonian_hess_uu(second, t, z, p, u, &mut omm, s),
        ),
        (
            "hamiltonian_hess_uu_diag",
            autodiff::hamiltonian_hess_uu_diag(second, t, z, p, u, &mut om, s),
        ),
    ]
}

/// `true` for the functions whose output has m entries (m² for the full Hessian).
fn control_sized(function: &str) -> bool {
    matches!(
        function,
        "dynamics_vjp_u"
            | "running_cost_grad_u"
            | "hamiltonian_grad_u"
            | "hamiltonian_hess_uu"
            | "hamiltonian_hess_uu_diag"
    )
}

/// Which arguments each function reads (so which wrong length it must reject).
fn reads(function: &str, arg: &str) -> bool {
    match arg {
        "z" => true,
        "u" => function != "terminal_cost_grad",
        "p" => function.starts_with("hamiltonian"),
        "lambda" => function.starts_with("dynamics_vjp"),
        "w" => matches!(function, "dynamics_jvp_u" | "hamiltonian_grad_u_vjp_z"),
        _ => unreachable!(),
    }
}

#[test]
fn wrong_lengths_are_dimension_errors() {
    let b = Bicycles::<f64>::new(3);
    let (bd, bh) = (b.cast::<D>(), b.cast::<H>());
    let (n, m) = (12, 6);
    let mut rng = ChaCha8Rng::seed_from_u64(41);
    let good = bicycles_point(&mut rng, &b);
    let len = scratch_len(n, m);
    // Everything right: every function succeeds (also with longer scratch).
    for (name, r) in run_all(&bd, &bh, &good, n, m, (len, len)) {
        assert_eq!(r, Ok(()), "{name}");
    }
    for (name, r) in run_all(&bd, &bh, &good, n, m, (len + 7, len + 3)) {
        assert_eq!(r, Ok(()), "{name}");
    }
    // One input too short or too long at a time.
    for arg in ["z", "u", "p", "lambda", "w"] {
        for delta in [-1i64, 1] {
            let mut pt = good.clone();
            let v = match arg {
                "z" => &mut pt.z,
                "u" => &mut pt.u,
                "p" => &mut pt.p,
                "lambda" => &mut pt.lambda,
                _ => &mut pt.w,
            };
            let expected = v.len();
            v.resize((expected as i64 + delta) as usize, 0.5);
            let found = v.len();
            for (name, r) in run_all(&bd, &bh, &pt, n, m, (len, len)) {
                if reads(name, arg) {
                    assert_eq!(
                        r,
                        Err(DimensionError {
                            what: arg,
                            expected,
                            found
                        }),
                        "{name} with `{arg}` of length {found}"
                    );
                } else {
                    assert_eq!(r, Ok(()), "{name} ignores `{arg}`");
                }
            }
        }
    }
    // Outputs of the wrong length (the fused function's first output is `vjp`).
    for (name, r) in run_all(&bd, &bh, &good, n + 1, m, (len, len)) {
        if control_sized(name) {
            assert_eq!(r, Ok(()), "{name}");
        } else {
            let what = if name.ends_with("grad_z") && name.starts_with("dynamics") {
                "vjp"
            } else {
                "out"
            };
            assert_eq!(
                r,
                Err(DimensionError {
                    what,
                    expected: n,
                    found: n + 1
                }),
                "{name}"
            );
        }
    }
    for (name, r) in run_all(&bd, &bh, &good, n, m - 1, (len, len)) {
        if !control_sized(name) {
            assert_eq!(r, Ok(()), "{name}");
        } else if name == "hamiltonian_hess_uu" {
            let (expected, found) = (m * m, (m - 1) * (m - 1));
            assert_eq!(
                r,
                Err(DimensionError {
                    what: "out",
                    expected,
                    found
                })
            );
        } else {
            assert_eq!(
                r,
                Err(DimensionError {
                    what: "out",
                    expected: m,
                    found: m - 1
                }),
                "{name}"
            );
        }
    }
    // Scratch too short (by one, or empty): the functions that use that buffer fail.
    for short in [len - 1, 0] {
        for (name, r) in run_all(&bd, &bh, &good, n, m, (short, len)) {
            let second = name.starts_with("hamiltonian") && name != "hamiltonian_grad_u";
            let expected = if second {
                Ok(())
            } else {
                Err(DimensionError {
                    what: "scratch",
                    expected: len,
                    found: short,
                })
            };
            assert_eq!(r, expected, "{name}");
        }
        for (name, r) in run_all(&bd, &bh, &good, n, m, (len, short)) {
            let second = name.starts_with("hamiltonian") && name != "hamiltonian_grad_u";
            let expected = if second {
                Err(DimensionError {
                    what: "second-order scratch",
                    expected: len,
                    found: short,
                })
            } else {
                Ok(())
            };
            assert_eq!(r, expected, "{name}");
        }
    }
    // The wrapper with too small a capacity reports it instead of overrunning.
    let ad = Autodiff::<_, 10>::new(b);
    let mut out = vec![0.0; n];
    let e = ad
        .dynamics_vjp_z(good.t, &good.z, &good.u, &good.lambda, &mut out)
        .unwrap_err();
    assert_eq!(
        e,
        DimensionError {
            what: "scratch",
            expected: len,
            found: 10
        }
    );
    let e = ad
        .hamiltonian_grad_u_vjp_z(good.t, &good.z, &good.p, &good.u, &good.w, &mut out)
        .unwrap_err();
    assert_eq!(e.what, "second-order scratch");
    assert!(ad.dynamics(good.t, &good.z, &good.u, &mut out).is_ok());
    assert_eq!(scratch_len(usize::MAX, 3), usize::MAX);
}

/// A NaN or ±∞ in any input coordinate: every output entry that the hand-written
/// derivative makes non-finite is non-finite by AD too, and NaNs in p, λ, w, u and t
/// reach the outputs that read them.
#[test]
fn non_finite_inputs_give_non_finite_outputs() {
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let q = Quadrotor::<f64>::default();
    let b = Bicycles::<f64>::new(3);
    check_non_finite(
        &q,
        &q.cast::<D>(),
        &q.cast::<H>(),
        &quadrotor_point(&mut rng),
    );
    check_non_finite(
        &b,
        &b.cast::<D>(),
        &b.cast::<H>(),
        &bicycles_point(&mut rng, &b),
    );
}

fn check_non_finite<P0, P1, P2>(hand: &P0, first: &P1, second: &P2, good: &Point)
where
    P0: TrainingProblem<f64>,
    P1: PrimalProblem<Dual<f64>> + ?Sized,
    P2: PrimalProblem<HyperDual<f64>> + ?Sized,
{
    let (n, m) = (hand.state_dim(), hand.control_dim());
    let outputs = |pt: &Point| -> Vec<(&'static str, Vec<f64>, Vec<f64>)> {
        let Point {
            t,
            z,
            u,
            p,
            lambda,
            w,
        } = pt;
        let t = *t;
        let mut b1 = vec![D::default(); scratch_len(n, m)];
        let mut b2 = vec![H::default(); scratch_len(n, m)];
        let s = &mut AutodiffScratch::new(&mut b1, &mut b2);
        let mut res = Vec::new();
        macro_rules! both {
            ($name:literal, $len:expr, $hand:ident($($h:expr),*), $ad:ident($model:expr; $($a:expr),*)) => {{
                let (mut h, mut a) = (vec![0.0; $len], vec![0.0; $len]);
                hand.$hand($($h,)* &mut h).unwrap();
                autodiff::$ad($model, $($a,)* &mut a, s).unwrap();
                res.push(($name, h, a));
            }};
        }
        both!("dynamics_vjp_z", n, dynamics_vjp_z(t, z, u, lambda), dynamics_vjp_z(first; t, z, u, lambda));
        both!("dynamics_vjp_u", m, dynamics_vjp_u(t, z, u, lambda), dynamics_vjp_u(first; t, z, u, lambda));
        both!("dynamics_jvp_u", n, dynamics_jvp_u(t, z, u, w), dynamics_jvp_u(first; t, z, u, w));
        both!("running_cost_grad_z", n, running_cost_grad_z(t, z, u), running_cost_grad_z(first; t, z, u));
        both!("running_cost_grad_u", m, running_cost_grad_u(t, z, u), running_cost_grad_u(first; t, z, u));
        both!("terminal_cost_grad", n, terminal_cost_grad(z), terminal_cost_grad(first; z));
        both!("hamiltonian_grad_u", m, hamiltonian_grad_u(t, z, p, u), hamiltonian_grad_u(first; t, z, p, u));
        both!(
            "hamiltonian_grad_u_vjp_z",
            n,
            hamiltonian_grad_u_vjp_z(t, z, p, u, w),
            hamiltonian_grad_u_vjp_z(second; t, z, p, u, w)
        );
        both!("hamiltonian_hess_uu", m * m, hamiltonian_hess_uu(t, z, p, u), hamiltonian_hess_uu(second; t, z, p, u));
        both!(
            "hamiltonian_hess_uu_diag",
            m,
            hamiltonian_hess_uu_diag(t, z, p, u),
            hamiltonian_hess_uu_diag(second; t, z, p, u)
        );
        res
    };
    // The clean point gives finite outputs everywhere.
    for (name, h, a) in outputs(good) {
        assert!(
            h.iter().chain(&a).all(|x| x.is_finite()),
            "{name} at a finite point"
        );
    }
    let mut poisoned_outputs = BTreeMap::<&str, usize>::new();
    for bad in [f64::NAN, f64::INFINITY, f64::NEG_INFINITY] {
        for arg in ["t", "z", "u", "p", "lambda", "w"] {
            let len = match arg {
                "t" => 1,
                "z" | "p" | "lambda" => n,
                _ => m,
            };
            for k in 0..len {
                let mut pt = good.clone();
                match arg {
                    "t" => pt.t = bad,
                    "z" => pt.z[k] = bad,
                    "u" => pt.u[k] = bad,
                    "p" => pt.p[k] = bad,
                    "lambda" => pt.lambda[k] = bad,
                    _ => pt.w[k] = bad,
                }
                for (name, h, a) in outputs(&pt) {
                    for (i, (hi, ai)) in h.iter().zip(&a).enumerate() {
                        assert!(
                            hi.is_finite() || !ai.is_finite(),
                            "{name}[{i}] with {arg}[{k}] = {bad}: hand {hi}, ad {ai}"
                        );
                    }
                    if a.iter().any(|x| !x.is_finite()) {
                        *poisoned_outputs.entry(name).or_default() += 1;
                    }
                }
            }
        }
    }
    // Every derivative reads some input, so some non-finite input reaches each.
    assert_eq!(poisoned_outputs.len(), 10, "{poisoned_outputs:?}");
}

// ---------------------------------------------------------------------------------------
// A model that brings only its primal methods
// ---------------------------------------------------------------------------------------

/// A torque-limited pendulum, written once over the scalar: z = (θ, ω), u = (τ),
/// f = (ω, −g sin θ − c ω + τ cos θ), L = ½τ² + k(1 − cos θ), G = θ² + ω², |τ| ≤ 2.
#[derive(Clone, Copy, Debug, PartialEq)]
struct Pendulum<S> {
    gravity: S,
    damping: S,
    weight: S,
}

impl<S: Real> autodiff::PrimalProblem<S> for Pendulum<S> {
    fn state_dim(&self) -> usize {
        2
    }
    fn control_dim(&self) -> usize {
        1
    }
    fn horizon(&self) -> S {
        S::from_f64(3.0)
    }
    fn steps(&self) -> usize {
        30
    }
    fn dynamics(&self, _t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        let ([th, om], [tau], [o0, o1]) = (z, u, out) else {
            return Err(DimensionError {
                what: "z, u or out",
                expected: 2,
                found: z.len(),
            });
        };
        *o0 = *om;
        *o1 = -self.gravity * th.sin() - self.damping * *om + *tau * th.cos();
        Ok(())
    }
    fn running_cost(&self, _t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        let ([th, _], [tau]) = (z, u) else {
            return Err(DimensionError {
                what: "z or u",
                expected: 2,
                found: z.len(),
            });
        };
        Ok(S::HALF * tau.sq() + self.weight * (S::ONE - th.cos()))
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        let [th, om] = z else {
            return Err(DimensionError {
                what: "z",
                expected: 2,
                found: z.len(),
            });
        };
        Ok(th.sq() + om.sq())
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        (j == 0).then_some((-S::TWO, S::TWO))
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        out.fill(S::ZERO);
        Ok(())
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        out.fill(S::HALF);
        Ok(())
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        Ok(z.first().copied().unwrap_or(S::ZERO).abs())
    }
}

impl<S: Real> GenericModel for Pendulum<S> {
    type Scalar = S;
    type Over<T: Real> = Pendulum<T>;
    fn cast_to<T: Real>(&self) -> Pendulum<T> {
        let c = |x: S| T::from_f64(x.to_f64());
        Pendulum {
            gravity: c(self.gravity),
            damping: c(self.damping),
            weight: c(self.weight),
        }
    }
}

/// The pendulum's derivatives by hand (in the test, not the model) against its
/// `Autodiff` wrapper, and a control solve through the wrapper.
#[test]
fn a_primal_only_model_gets_every_derivative() {
    let model = Pendulum {
        gravity: 9.81,
        damping: 0.3,
        weight: 2.0,
    };
    let ad = Autodiff::<_, { scratch_len(2, 1) }>::new(model);
    let (g, c, k) = (model.gravity, model.damping, model.weight);
    let mut rng = ChaCha8Rng::seed_from_u64(51);
    let mut worst = Worst::default();
    for _ in 0..200 {
        let (th, om, tau) = (
            rng.random_range(-3.2..3.2),
            rng.random_range(-2.0..2.0),
            near_bound(&mut rng, 2.0),
        );
        let (p, l, w) = (
            uniform(&mut rng, 2, -1.0, 1.0),
            uniform(&mut rng, 2, -1.0, 1.0),
            rng.random_range(-1.0..1.0),
        );
        let (z, u) = ([th, om], [tau]);
        let (s, co) = (th.sin(), th.cos());
        // ∂f/∂z = [[0, 1], [−g cos θ − τ sin θ, −c]], ∂f/∂u = [0, cos θ].
        let fz = [[0.0, 1.0], [-g * co - tau * s, -c]];
        let mut out2 = [0.0; 2];
        let mut out1 = [0.0; 1];
        ad.dynamics_vjp_z(0.0, &z, &u, &l, &mut out2).unwrap();
        worst.check(
            "dynamics_vjp_z",
            "pendulum",
            &out2,
            &[
                fz[0][0] * l[0] + fz[1][0] * l[1],
                fz[0][1] * l[0] + fz[1][1] * l[1],
            ],
        );
        ad.dynamics_vjp_u(0.0, &z, &u, &l, &mut out1).unwrap();
        worst.check("dynamics_vjp_u", "pendulum", &out1, &[co * l[1]]);
        ad.dynamics_jvp_u(0.0, &z, &u, &[w], &mut out2).unwrap();
        worst.check("dynamics_jvp_u", "pendulum", &out2, &[0.0, co * w]);
        ad.running_cost_grad_z(0.0, &z, &u, &mut out2).unwrap();
        worst.check("running_cost_grad_z", "pendulum", &out2, &[k * s, 0.0]);
        ad.running_cost_grad_u(0.0, &z, &u, &mut out1).unwrap();
        worst.check("running_cost_grad_u", "pendulum", &out1, &[tau]);
        ad.terminal_cost_grad(&z, &mut out2).unwrap();
        worst.check(
            "terminal_cost_grad",
            "pendulum",
            &out2,
            &[2.0 * th, 2.0 * om],
        );
        // g = −p₁ cos θ − τ; ∂_τ g = −1; ∂_θ g = p₁ sin θ.
        ad.hamiltonian_grad_u(0.0, &z, &p, &u, &mut out1).unwrap();
        worst.check("hamiltonian_grad_u", "pendulum", &out1, &[-p[1] * co - tau]);
        ad.hamiltonian_hess_uu(0.0, &z, &p, &u, &mut out1).unwrap();
        worst.check("hamiltonian_hess_uu", "pendulum", &out1, &[-1.0]);
        ad.hamiltonian_hess_uu_diag(0.0, &z, &p, &u, &mut out1)
            .unwrap();
        worst.check("hamiltonian_hess_uu_diag", "pendulum", &out1, &[-1.0]);
        ad.hamiltonian_grad_u_vjp_z(0.0, &z, &p, &u, &[w], &mut out2)
            .unwrap();
        worst.check(
            "hamiltonian_grad_u_vjp_z",
            "pendulum",
            &out2,
            &[p[1] * s * w, 0.0],
        );
    }
    worst.print("pendulum (Autodiff)");

    // The wrapper is a `Problem`: the control solve runs on it. The maximiser of
    // 𝓗 over |τ| ≤ 2 is clamp(−p₁ cos θ, −2, 2).
    let settings = FixedPointSettings {
        step_size: 0.5,
        tol: 1e-12,
        max_iter: 2000,
        max_halvings: 20,
    };
    let mut scratch = vec![0.0; fixed_point::scratch_len(1)];
    for (th, p1) in [(0.4, 1.3), (-1.0, -0.2), (0.1, -5.0)] {
        let mut u = [0.0];
        let r = fixed_point::fixed_point(
            &ad,
            0.0,
            &[th, 0.0],
            &[0.0, p1],
            &mut u,
            &settings,
            &mut scratch,
        )
        .unwrap();
        assert_eq!(r.termination, Termination::Converged);
        let exact = (-p1 * f64::cos(th)).clamp(-2.0, 2.0);
        assert!(
            (u[0] - exact).abs() < 1e-10,
            "τ* = {}, expected {exact}",
            u[0]
        );
    }
}

// ---------------------------------------------------------------------------------------
// Properties
// ---------------------------------------------------------------------------------------

fn inner_fn<T: Real>(x: T) -> T {
    x.sin() * x.exp() + (x * x + T::ONE).sqrt()
}

fn outer_fn<T: Real>(y: T) -> T {
    y.tanh() * y + y.cos()
}

fn vec_in(len: usize, lo: f64, hi: f64) -> impl Strategy<Value = Vec<f64>> {
    prop::collection::vec(lo..hi, len)
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 256, ..ProptestConfig::default() })]

    /// A dual's value is the f64 computation, bit for bit, for every elementary
    /// function and at both nesting levels, whatever the tangent.
    #[test]
    fn dual_values_are_the_primal_bits(x in -30.0f64..30.0, dx in -5.0f64..5.0, y in -3.0f64..3.0) {
        type Unary = (fn(D) -> D, fn(f64) -> f64);
        let checks: [Unary; 10] = [
            (|x| x.exp(), Real::exp),
            (|x| x.abs().ln(), |x| Real::ln(x.abs())),
            (|x| x.abs().ln_1p(), |x| Real::ln_1p(x.abs())),
            (|x| x.expm1(), Real::expm1),
            (|x| x.tanh(), Real::tanh),
            (|x| x.sin(), Real::sin),
            (|x| x.cos(), Real::cos),
            (|x| x.tan(), Real::tan),
            (|x| x.abs().sqrt(), |x| Real::sqrt(x.abs())),
            (|x| (x * x - x / (D::ONE + x * x)).max(D::HALF), |x| Real::max(x * x - x / (1.0 + x * x), 0.5)),
        ];
        for (f, g) in checks {
            prop_assert_eq!(f(D::new(x, dx)).value.to_bits(), g(x).to_bits());
        }
        prop_assert_eq!(D::new(x, dx).atan2(D::new(y, 1.0)).value.to_bits(), Real::atan2(x, y).to_bits());
        let h = H::hyper(x, dx, y, 0.5);
        prop_assert_eq!(h.sin().value.value.to_bits(), Real::sin(x).to_bits());
        prop_assert_eq!(h.log_cosh_tanh().0.value.value.to_bits(), Real::log_cosh_tanh(x).0.to_bits());
    }

    /// The tangent is linear in the seed and the chain rule composes: d/dx f(g(x)) by
    /// AD equals f'(g(x))·g'(x) from two separate AD evaluations.
    #[test]
    fn tangents_compose_by_the_chain_rule(x in -2.0f64..2.0, s in -3.0f64..3.0) {
        let whole = outer_fn(inner_fn(D::new(x, s))).tangent;
        let inner = inner_fn(D::variable(x));
        let outer = outer_fn(D::variable(inner.value)).tangent;
        prop_assert!((whole - s * outer * inner.tangent).abs() <= 1e-13 * whole.abs().max(1.0));
        // One nesting level deeper (ε₂ unseeded), the ε₁ part is the same number.
        let deep = outer_fn(inner_fn(H::hyper(x, s, 0.0, 0.0)));
        prop_assert_eq!(deep.value.tangent.to_bits(), whole.to_bits());
        prop_assert_eq!(deep.tangent, Dual::new(0.0, 0.0));
    }

    /// AD of two bicycles equals the hand-written derivatives at arbitrary points.
    #[test]
    fn bicycle_ad_matches_at_arbitrary_points(
        t in 0.0f64..4.0,
        z in vec_in(8, -2.0, 2.0),
        u in vec_in(4, -0.6, 0.6),
        p in vec_in(8, -2.0, 2.0),
        lambda in vec_in(8, -2.0, 2.0),
        w in vec_in(4, -2.0, 2.0),
    ) {
        let b = Bicycles::<f64>::new(2);
        let pt = Point { t, z, u, p, lambda, w };
        compare("2 bicycles (proptest)", &b, &b.cast::<D>(), &b.cast::<H>(), &pt, &mut Worst::default());
    }
}

// ---------------------------------------------------------------------------------------
// Vector mode (`autodiff::lanes`, `DualN`)

/// `a` and `b` agree entry by entry: equal as numbers (so +0 = −0, the one difference
/// `DualN`'s constants allow), or both NaN.
fn same_numbers(what: &str, a: &[f64], b: &[f64]) {
    assert_eq!(a.len(), b.len(), "{what}");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            x == y || (x.is_nan() && y.is_nan()),
            "{what}[{i}]: {x:e} vs {y:e}\n{a:?}\n{b:?}"
        );
    }
}

/// Every function of `lanes` with `K` lanes at `pt` against the scalar function of the
/// same name: the same numbers (each lane is the `Dual` of its seed), whatever K is
/// relative to n and m (one pass, several, a partial last one).
fn lanes_match_scalar<G, const K: usize>(model: &G, pt: &Point)
where
    G: GenericModel<Scalar = f64> + TrainingProblem<f64>,
{
    use autodiff::{lanes, DualN, HyperDualN, LaneScratch};
    let (n, m) = (Problem::state_dim(model), Problem::control_dim(model));
    let first: G::Over<Dual<f64>> = model.cast_to();
    let second: G::Over<HyperDual<f64>> = model.cast_to();
    let lf: G::Over<DualN<f64, K>> = model.cast_to();
    let ls: G::Over<HyperDualN<f64, K>> = model.cast_to();
    let len = scratch_len(n, m);
    let (mut b1, mut b2) = (vec![Dual::default(); len], vec![HyperDual::default(); len]);
    let mut s = AutodiffScratch::new(&mut b1, &mut b2);
    let (mut c1, mut c2) = (
        vec![DualN::<f64, K>::default(); len],
        vec![HyperDualN::<f64, K>::default(); len],
    );
    let mut ls_scratch = LaneScratch::new(&mut c1, &mut c2);
    let Point {
        t,
        z,
        u,
        p,
        lambda,
        w,
    } = pt;
    let t = *t;
    let (mut sn, mut ln, mut sm, mut lm) = (vec![0.0; n], vec![0.0; n], vec![0.0; m], vec![0.0; m]);
    let s = &mut s;
    let l = &mut ls_scratch;
    autodiff::dynamics_vjp_z(&first, t, z, u, lambda, &mut sn, s).unwrap();
    lanes::dynamics_vjp_z(&lf, t, z, u, lambda, &mut ln, l).unwrap();
    same_numbers("dynamics_vjp_z", &ln, &sn);
    autodiff::dynamics_vjp_u(&first, t, z, u, lambda, &mut sm, s).unwrap();
    lanes::dynamics_vjp_u(&lf, t, z, u, lambda, &mut lm, l).unwrap();
    same_numbers("dynamics_vjp_u", &lm, &sm);
    let v_s = autodiff::running_cost_with_grad_z(&first, t, z, u, &mut sn, s).unwrap();
    let v_l = lanes::running_cost_with_grad_z(&lf, t, z, u, &mut ln, l).unwrap();
    assert_eq!(v_l.to_bits(), v_s.to_bits());
    assert_eq!(
        v_l.to_bits(),
        Problem::running_cost(model, t, z, u).unwrap().to_bits()
    );
    same_numbers("running_cost_with_grad_z", &ln, &sn);
    ln.fill(f64::NAN);
    lanes::running_cost_grad_z(&lf, t, z, u, &mut ln, l).unwrap();
    same_numbers("running_cost_grad_z", &ln, &sn);
    autodiff::running_cost_grad_u(&first, t, z, u, &mut sm, s).unwrap();
    lanes::running_cost_grad_u(&lf, t, z, u, &mut lm, l).unwrap();
    same_numbers("running_cost_grad_u", &lm, &sm);
    autodiff::terminal_cost_grad(&first, z, &mut sn, s).unwrap();
    lanes::terminal_cost_grad(&lf, z, &mut ln, l).unwrap();
    same_numbers("terminal_cost_grad", &ln, &sn);
    autodiff::hamiltonian_grad_u(&first, t, z, p, u, &mut sm, s).unwrap();
    lanes::hamiltonian_grad_u(&lf, t, z, p, u, &mut lm, l).unwrap();
    same_numbers("hamiltonian_grad_u", &lm, &sm);
    autodiff::hamiltonian_grad_u_vjp_z(&second, t, z, p, u, w, &mut sn, s).unwrap();
    lanes::hamiltonian_grad_u_vjp_z(&ls, t, z, p, u, w, &mut ln, l).unwrap();
    same_numbers("hamiltonian_grad_u_vjp_z", &ln, &sn);
    let (mut sh, mut lh) = (vec![0.0; m * m], vec![f64::NAN; m * m]);
    autodiff::hamiltonian_hess_uu(&second, t, z, p, u, &mut sh, s).unwrap();
    lanes::hamiltonian_hess_uu(&ls, t, z, p, u, &mut lh, l).unwrap();
    same_numbers("hamiltonian_hess_uu", &lh, &sh);
    // H 1 against the full Hessian's row sums; for a diagonal Hessian, its diagonal
    // (the same numbers: the bicycles' controls never meet in one operation).
    lanes::hamiltonian_hess_uu_row_sums(&ls, t, z, p, u, &mut lm, l).unwrap();
    let sums: Vec<f64> = sh.chunks(m).map(|row| row.iter().sum()).collect();
    let scale = norm(&sums).max(1.0);
    for (a, b) in lm.iter().zip(&sums) {
        assert!(
            (a - b).abs() <= 1e-13 * scale,
            "row sums {lm:?} vs {sums:?}"
        );
    }
    if Problem::hessian_is_diagonal(model) {
        autodiff::hamiltonian_hess_uu_diag(&second, t, z, p, u, &mut sm, s).unwrap();
        same_numbers("hamiltonian_hess_uu_row_sums (diagonal H)", &lm, &sm);
    }
}

#[test]
fn lanes_give_the_scalar_functions_numbers() {
    let mut rng = ChaCha8Rng::seed_from_u64(61);
    let q = Quadrotor::<f64>::default();
    for _ in 0..20 {
        let pt = quadrotor_point(&mut rng);
        lanes_match_scalar::<_, 1>(&q, &pt);
        lanes_match_scalar::<_, 3>(&q, &pt);
        lanes_match_scalar::<_, 4>(&q, &pt);
        lanes_match_scalar::<_, 16>(&q, &pt);
    }
    for count in [1, 3, 5] {
        let b = Bicycles::<f64>::new(count);
        for _ in 0..10 {
            let pt = bicycles_point(&mut rng, &b);
            lanes_match_scalar::<_, 1>(&b, &pt);
            lanes_match_scalar::<_, 3>(&b, &pt);
            lanes_match_scalar::<_, 10>(&b, &pt);
            lanes_match_scalar::<_, 32>(&b, &pt);
        }
    }
}

/// `Autodiff` with lanes other than the default, including one lane and more lanes
/// than n + m, matches the hand-written models as the default does.
#[test]
fn autodiff_wrapper_with_any_lanes_matches_hand_written_models() {
    let mut rng = ChaCha8Rng::seed_from_u64(62);
    let q = Quadrotor::<f64>::default();
    let b = Bicycles::<f64>::new(5);
    let (q1, q5, q40) = (
        Autodiff::<_, { scratch_len(12, 4) }, 1>::new(q),
        Autodiff::<_, { scratch_len(12, 4) }, 5>::new(q),
        Autodiff::<_, { scratch_len(12, 4) }, 40>::new(q),
    );
    let (b1, b7, b20) = (
        Autodiff::<_, { scratch_len(20, 10) }, 1>::new(b),
        Autodiff::<_, { scratch_len(20, 10) }, 7>::new(b),
        Autodiff::<_, { scratch_len(20, 10) }, 20>::new(b),
    );
    for _ in 0..10 {
        let pt = quadrotor_point(&mut rng);
        compare_wrapper("Autodiff<Quadrotor, 1 lane>", &q, &q1, &pt);
        compare_wrapper("Autodiff<Quadrotor, 5 lanes>", &q, &q5, &pt);
        compare_wrapper("Autodiff<Quadrotor, 40 lanes>", &q, &q40, &pt);
        let pt = bicycles_point(&mut rng, &b);
        compare_wrapper("Autodiff<Bicycles, 1 lane>", &b, &b1, &pt);
        compare_wrapper("Autodiff<Bicycles, 7 lanes>", &b, &b7, &pt);
        compare_wrapper("Autodiff<Bicycles, 20 lanes>", &b, &b20, &pt);
    }
}

/// Zero lanes carry no tangent: a dimension error, not a loop that never ends.
#[test]
fn zero_lanes_are_an_error() {
    let q = Quadrotor::<f64>::default();
    let ad = Autodiff::<_, { scratch_len(12, 4) }, 0>::new(q);
    let mut out = [0.0; 12];
    let e = ad
        .dynamics_vjp_z(0.0, &[0.1; 12], &[0.2; 4], &[0.3; 12], &mut out)
        .unwrap_err();
    assert_eq!(e.what, "lanes (K)");
}

// ---------------------------------------------------------------------------------------
// A running cost split into its state and control terms (`PrimalProblem::control_cost`)
// ---------------------------------------------------------------------------------------

/// The pendulum with `L = ½τ² + k(1 − cos θ)` split as `ℓ = k(1 − cos θ)`, `c = ½τ²`
/// (`Right`), or with a `c` that leaves out L's term in u (`Wrong`: the claim that
/// `L − c` does not depend on u is false).
#[derive(Clone, Copy, Debug, PartialEq)]
struct SplitPendulum<S> {
    inner: Pendulum<S>,
    wrong: bool,
}

impl<S: Real> autodiff::PrimalProblem<S> for SplitPendulum<S> {
    fn state_dim(&self) -> usize {
        autodiff::PrimalProblem::state_dim(&self.inner)
    }
    fn control_dim(&self) -> usize {
        autodiff::PrimalProblem::control_dim(&self.inner)
    }
    fn horizon(&self) -> S {
        autodiff::PrimalProblem::horizon(&self.inner)
    }
    fn steps(&self) -> usize {
        autodiff::PrimalProblem::steps(&self.inner)
    }
    fn dynamics(&self, t: S, z: &[S], u: &[S], out: &mut [S]) -> Result<(), DimensionError> {
        autodiff::PrimalProblem::dynamics(&self.inner, t, z, u, out)
    }
    fn running_cost(&self, t: S, z: &[S], u: &[S]) -> Result<S, DimensionError> {
        autodiff::PrimalProblem::running_cost(&self.inner, t, z, u)
    }
    fn control_cost(&self, _t: S, _z: &[S], u: &[S]) -> Result<Option<S>, DimensionError> {
        let [tau] = u else {
            return Err(DimensionError {
                what: "u",
                expected: 1,
                found: u.len(),
            });
        };
        Ok(Some(if self.wrong {
            S::ZERO
        } else {
            S::HALF * tau.sq()
        }))
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, DimensionError> {
        autodiff::PrimalProblem::terminal_cost(&self.inner, z)
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        autodiff::PrimalProblem::control_bounds(&self.inner, j)
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), DimensionError> {
        autodiff::PrimalProblem::initial_mean(&self.inner, out)
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), DimensionError> {
        autodiff::PrimalProblem::initial_std(&self.inner, out)
    }
    fn target_error(&self, z: &[S]) -> Result<S, DimensionError> {
        autodiff::PrimalProblem::target_error(&self.inner, z)
    }
}

impl<S: Real> GenericModel for SplitPendulum<S> {
    type Scalar = S;
    type Over<T: Real> = SplitPendulum<T>;
    fn cast_to<T: Real>(&self) -> SplitPendulum<T> {
        SplitPendulum {
            inner: GenericModel::cast_to(&self.inner),
            wrong: self.wrong,
        }
    }
}

fn pendulum_points(count: usize, seed: u64) -> Vec<controller_core::check::Point> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..count)
        .map(|_| controller_core::check::Point {
            t: rng.random_range(0.0..3.0),
            z: uniform(&mut rng, 2, -3.0, 3.0),
            u: uniform(&mut rng, 1, -1.9, 1.9),
            p: uniform(&mut rng, 2, -1.0, 1.0),
            lambda: uniform(&mut rng, 2, -1.0, 1.0),
            w: uniform(&mut rng, 1, -1.0, 1.0),
        })
        .collect()
}

/// With the running cost split, every derivative of the `Autodiff` wrapper equals the
/// unsplit model's to rounding (the u-derivatives now come from c alone), and the
/// finite-difference check, which differentiates the whole L, passes.
#[test]
fn a_split_running_cost_gives_the_same_derivatives() {
    let inner = Pendulum {
        gravity: 9.81,
        damping: 0.3,
        weight: 2.0,
    };
    let whole = Autodiff::<_, { scratch_len(2, 1) }>::new(inner);
    let split = Autodiff::<_, { scratch_len(2, 1) }>::new(SplitPendulum {
        inner,
        wrong: false,
    });
    let mut worst = Worst::default();
    for pt in pendulum_points(100, 52) {
        let (t, z, u, p, w) = (pt.t, &pt.z, &pt.u, &pt.p, &pt.w);
        let (mut a, mut b) = ([0.0; 1], [0.0; 1]);
        whole.hamiltonian_grad_u(t, z, p, u, &mut a).unwrap();
        split.hamiltonian_grad_u(t, z, p, u, &mut b).unwrap();
        worst.check("hamiltonian_grad_u", "pendulum", &b, &a);
        whole.hamiltonian_hess_uu_diag(t, z, p, u, &mut a).unwrap();
        split.hamiltonian_hess_uu_diag(t, z, p, u, &mut b).unwrap();
        worst.check("hamiltonian_hess_uu_diag", "pendulum", &b, &a);
        whole.hamiltonian_hess_uu(t, z, p, u, &mut a).unwrap();
        split.hamiltonian_hess_uu(t, z, p, u, &mut b).unwrap();
        worst.check("hamiltonian_hess_uu", "pendulum", &b, &a);
        whole.running_cost_grad_u(t, z, u, &mut a).unwrap();
        split.running_cost_grad_u(t, z, u, &mut b).unwrap();
        worst.check("running_cost_grad_u", "pendulum", &b, &a);
        let (mut a2, mut b2) = ([0.0; 2], [0.0; 2]);
        whole
            .hamiltonian_grad_u_vjp_z(t, z, p, u, w, &mut a2)
            .unwrap();
        split
            .hamiltonian_grad_u_vjp_z(t, z, p, u, w, &mut b2)
            .unwrap();
        worst.check("hamiltonian_grad_u_vjp_z", "pendulum", &b2, &a2);
        assert_eq!(
            split.running_cost(t, z, u).unwrap().to_bits(),
            whole.running_cost(t, z, u).unwrap().to_bits(),
            "the value of L is the whole running cost's"
        );
        controller_core::check::check_derivatives(
            &split,
            &pt,
            &controller_core::check::Tolerance::default(),
        )
        .unwrap();
    }
    worst.print("split running cost");
}

/// A split whose c leaves out L's term in u gives wrong u-derivatives; the
/// finite-difference check names one.
#[test]
fn a_wrong_split_is_caught_by_the_derivative_check() {
    let wrong = Autodiff::<_, { scratch_len(2, 1) }>::new(SplitPendulum {
        inner: Pendulum {
            gravity: 9.81,
            damping: 0.3,
            weight: 2.0,
        },
        wrong: true,
    });
    for pt in pendulum_points(20, 53) {
        match controller_core::check::check_derivatives(
            &wrong,
            &pt,
            &controller_core::check::Tolerance::default(),
        ) {
            Err(controller_core::check::CheckError::Mismatch { derivative, .. }) => {
                assert!(derivative.contains('u'), "{derivative}")
            }
            other => panic!("a wrong split passed the check: {other:?}"),
        }
    }
}

//! Each gradient mode against central finite differences of its own loss (docs/method.md,
//! "Verification that cannot be fooled"), on the quadrotor and on three bicycles, for
//! every parameter tensor:
//!
//! * `implicit`: the loss with u_k = u*_k solved to tol 1e-12;
//! * `jfb`: the loss with u_k = Π(u*_k + α_k g(z_k, p_k, u*_k)), the u*_k and α_k frozen
//!   at the unperturbed θ;
//! * `jfb-diag`: the loss with u_k = Π(u*_k + s_k ∘ g(z_k, p_k, u*_k)), u*_k and the
//!   Newton-scaled steps s_k = 1/|diag ∂_u g| frozen at the unperturbed θ;
//! * `unrolled`: the loss with exactly K safeguarded iterations from u⁰ = 0.
//!
//! Also the cosine between the jfb and implicit gradients at initialisation (against
//! floors measured at fixed weights), and that jfb-diag is the implicit gradient where
//! ∂_u g is diagonal.

use controller_core::fixed_point::FixedPointSettings;
use controller_core::value_net::Tensor;
use controller_core::{Bicycles, NetworkShape, Problem, Quadrotor, TrainingProblem};
use host_trainer::engine::{
    cosine, Engine, EngineConfig, FrozenFixedPoints, GradientMode, LossGradient, Penalties,
};
use host_trainer::network::init::{initial_parameters, InitConfig};
use host_trainer::network::precision::{F32_GRADIENT_TOLERANCE, F32_LOSS_TOLERANCE};
use host_trainer::network::{ParamLayout, Precision, TimeScale};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// Relative FD step: h_i = FD_STEP · max(1, |θ_i|).
const FD_STEP: f64 = 1e-6;
/// Required ‖g − g_fd‖ / ‖g_fd‖ per tensor.
const TOLERANCE: f64 = 1e-5;

fn shape(n: usize) -> NetworkShape {
    NetworkShape {
        input_dim: n + 1,
        width: 7,
        depth: 3,
        rank: 4,
    }
}

/// θ₀ of docs/problems.md plus a small perturbation, so that biases, c and b are non-zero
/// and K₂ ≠ K₁ (every code path carries weight).
fn parameters(shape: NetworkShape, seed: u64, spread: f64) -> Vec<f64> {
    let mut theta = initial_parameters(shape, seed, InitConfig::PAPER).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1000);
    for x in &mut theta {
        *x += rng.random_range(-spread..spread);
    }
    theta
}

/// Initial states: the problem's mean plus `scale` × N(0, 1) on the coordinates that
/// ρ randomises.
fn states<P: TrainingProblem<f64>>(problem: &P, batch: usize, seed: u64, scale: f64) -> Vec<f64> {
    let n = problem.state_dim();
    let (mut mean, mut std) = (vec![0.0; n], vec![0.0; n]);
    problem.initial_mean(&mut mean).unwrap();
    problem.initial_std(&mut std).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut out = Vec::with_capacity(batch * n);
    for _ in 0..batch {
        for j in 0..n {
            let spread = if std[j] > 0.0 { scale } else { 0.0 };
            out.push(mean[j] + spread * normal.sample(&mut rng));
        }
    }
    out
}

fn quadrotor() -> Quadrotor<f64> {
    Quadrotor {
        steps: 8,
        horizon: 0.8,
        ..Quadrotor::default()
    }
}

fn bicycles() -> Bicycles<f64> {
    Bicycles {
        steps: 8,
        horizon: 0.8,
        ..Bicycles::new(3)
    }
}

fn rel_err(a: &[f64], b: &[f64]) -> f64 {
    let diff = a
        .iter()
        .zip(b)
        .map(|(x, y)| (x - y).powi(2))
        .sum::<f64>()
        .sqrt();
    let norm = b.iter().map(|y| y * y).sum::<f64>().sqrt();
    diff / norm
}

/// Central differences of `loss` at `theta`, entry by entry.
fn finite_differences(theta: &[f64], loss: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut th = theta.to_vec();
    (0..theta.len())
        .map(|i| {
            let h = FD_STEP * theta[i].abs().max(1.0);
            th[i] = theta[i] + h;
            let up = loss(&th);
            th[i] = theta[i] - h;
            let down = loss(&th);
            th[i] = theta[i];
            (up - down) / (2.0 * h)
        })
        .collect()
}

/// Compares `analytic` with `fd` tensor by tensor; prints and returns the worst error.
fn compare(label: &str, shape: NetworkShape, analytic: &[f64], fd: &[f64]) -> f64 {
    let layout = ParamLayout::new(shape).unwrap();
    let mut worst: f64 = 0.0;
    let mut line = format!("{label}:");
    for info in layout.tensors() {
        let (a, f) = (&analytic[info.range()], &fd[info.range()]);
        if info.name == Tensor::B {
            // φ's constant does not enter ∇_zφ: the exact gradient is 0.
            assert!(a.iter().all(|&x| x == 0.0), "{label}: ∂/∂b = {a:?}");
            assert!(f.iter().all(|x| x.abs() < 1e-9), "{label}: FD ∂/∂b = {f:?}");
            continue;
        }
        let e = rel_err(a, f);
        line.push_str(&format!(" {}={e:.1e}", info.name));
        worst = worst.max(e);
        assert!(
            e <= TOLERANCE,
            "{label}: tensor {} relative error {e:e}",
            info.name
        );
    }
    println!("{line}  (worst {worst:.2e})");
    worst
}

/// On a problem with bounds, some control coordinates must be active and some free, so
/// that the masks D matter (the quadrotor has U = R⁴: nothing to check).
fn assert_mixed_masks<P: TrainingProblem<f64>>(label: &str, problem: &P, x0: &[f64], active: u64) {
    let bounded = (0..problem.control_dim()).any(|j| {
        problem
            .control_bounds(j)
            .is_some_and(|(lo, hi)| lo.is_finite() || hi.is_finite())
    });
    let total = (x0.len() / problem.state_dim() * problem.steps() * problem.control_dim()) as u64;
    if bounded {
        assert!(
            0 < active && active < total,
            "{label}: {active} of {total} coordinates active"
        );
    } else {
        assert_eq!(active, 0);
    }
}

fn gradient<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    shape: NetworkShape,
    theta: &[f64],
    x0: &[f64],
    config: EngineConfig,
) -> LossGradient {
    Engine::new(problem, shape, theta, config)
        .unwrap()
        .loss_and_gradient(x0)
        .unwrap()
}

fn check_implicit<P: TrainingProblem<f64> + Sync>(
    label: &str,
    problem: &P,
    base: FixedPointSettings<f64>,
    x0: &[f64],
    seed: u64,
) {
    let n = problem.state_dim();
    let shape = shape(n);
    let theta = parameters(shape, seed, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-12,
        max_iter: 20_000,
        ..base
    };
    let config = EngineConfig::new(GradientMode::Implicit, settings);
    let g = gradient(problem, shape, &theta, x0, config);
    let c = g.counters;
    println!(
        "{label}: implicit, {} solves, mean {:.0} / max {} iterations, {} active coordinates",
        c.fixed_point_solves,
        c.mean_fixed_point_iterations(),
        c.max_fixed_point_iterations,
        c.active_coordinates
    );
    assert_eq!(
        c.iteration_limit_hits, 0,
        "fixed points not converged to 1e-12"
    );
    assert_eq!(c.non_finite_solves + c.singular_systems, 0);
    // Some controls on the bounds, some free: the masked solve is exercised.
    assert_mixed_masks(
        &format!("{label} implicit"),
        problem,
        x0,
        c.active_coordinates,
    );
    let fd = finite_differences(&theta, |th| {
        Engine::new(problem, shape, th, config)
            .unwrap()
            .loss_only(x0)
            .unwrap()
            .loss
    });
    compare(&format!("{label} implicit"), shape, &g.gradient, &fd);
}

/// Central differences of the jfb loss with the fixed points and steps `frozen` held.
fn frozen_finite_differences<P: TrainingProblem<f64> + Sync>(
    problem: &P,
    shape: NetworkShape,
    theta: &[f64],
    x0: &[f64],
    config: EngineConfig,
    frozen: &FrozenFixedPoints,
) -> Vec<f64> {
    finite_differences(theta, |th| {
        Engine::new(problem, shape, th, config)
            .unwrap()
            .loss_with_frozen_fixed_points(x0, frozen)
            .unwrap()
            .loss
    })
}

fn check_jfb<P: TrainingProblem<f64> + Sync>(
    label: &str,
    problem: &P,
    mode: GradientMode,
    settings: FixedPointSettings<f64>,
    x0: &[f64],
    seed: u64,
) -> u64 {
    let n = problem.state_dim();
    let shape = shape(n);
    let theta = parameters(shape, seed, 0.05);
    let config = EngineConfig::new(mode, settings);
    let engine = Engine::new(problem, shape, &theta, config).unwrap();
    let g = engine.loss_and_gradient(x0).unwrap();
    let frozen = engine.record_fixed_points(x0).unwrap();
    // The frozen loss at θ is the jfb loss itself.
    let at_theta = engine
        .loss_with_frozen_fixed_points(x0, &frozen)
        .unwrap()
        .loss;
    assert_eq!(at_theta.to_bits(), g.loss.to_bits());
    let fd = frozen_finite_differences(problem, shape, &theta, x0, config, &frozen);
    compare(&format!("{label} {}", mode.name()), shape, &g.gradient, &fd);
    g.counters.active_coordinates
}

fn check_unrolled<P: TrainingProblem<f64> + Sync>(
    label: &str,
    problem: &P,
    settings: FixedPointSettings<f64>,
    iterations: u32,
    x0: &[f64],
    seed: u64,
) {
    let n = problem.state_dim();
    let shape = shape(n);
    let theta = parameters(shape, seed, 0.05);
    let config = EngineConfig::new(GradientMode::Unrolled { iterations }, settings);
    let g = gradient(problem, shape, &theta, x0, config);
    let c = g.counters;
    let samples_steps = (x0.len() / n * problem.steps()) as u64;
    println!(
        "{label}: unrolled K = {iterations}, α = {}, {} halvings, {} active coordinates, {} work units",
        settings.step_size, c.step_halvings, c.active_coordinates, c.work_units
    );
    assert!(c.step_halvings > 0, "the safeguard never halved α");
    assert_mixed_masks(label, problem, x0, c.active_coordinates);
    assert_eq!(c.work_units, u64::from(iterations) * samples_steps);
    let fd = finite_differences(&theta, |th| {
        Engine::new(problem, shape, th, config)
            .unwrap()
            .loss_only(x0)
            .unwrap()
            .loss
    });
    compare(&format!("{label} unrolled"), shape, &g.gradient, &fd);
}

#[test]
fn implicit_gradient_matches_finite_differences() {
    let q = quadrotor();
    check_implicit(
        "quadrotor",
        &q,
        FixedPointSettings::quadrotor(),
        &states(&q, 3, 1, 0.5),
        11,
    );
    let b = bicycles();
    check_implicit(
        "3 bicycles",
        &b,
        FixedPointSettings::bicycles(),
        &states(&b, 3, 2, 0.1),
        12,
    );
}

#[test]
fn jfb_gradient_matches_finite_differences_of_the_frozen_loss() {
    for mode in [
        GradientMode::Jfb,
        GradientMode::JfbDiagonal,
        GradientMode::JfbSteps { steps: 3 },
    ] {
        let q = quadrotor();
        check_jfb(
            "quadrotor",
            &q,
            mode,
            FixedPointSettings::quadrotor(),
            &states(&q, 3, 3, 0.5),
            13,
        );
        let b = bicycles();
        let x0 = states(&b, 4, 4, 0.1);
        let active = check_jfb(
            "3 bicycles",
            &b,
            mode,
            FixedPointSettings::bicycles(),
            &x0,
            14,
        );
        // Some controls on the bounds, some free: the masks D are exercised.
        println!(
            "3 bicycles {}: {active} control coordinates active",
            mode.name()
        );
        assert_mixed_masks("3 bicycles jfb", &b, &x0, active);
    }
}

/// jfb with an α large enough that the safeguard halves it in the solves (issue 15,
/// item 2): the α_k that jfb freezes must be each solve's *final* step, α/2^h after h
/// halvings, and the gradient must still be the frozen loss's. The FD check alone cannot
/// see a jfb that ignored the halvings (the forward map and its VJP would use the same
/// wrong α), so the frozen steps are checked against the halving counter: Σ_k log₂(α/α_k)
/// over all solves is exactly the number of halvings.
#[test]
fn jfb_gradient_with_safeguard_halvings_matches_finite_differences() {
    fn check<P: TrainingProblem<f64> + Sync>(
        label: &str,
        problem: &P,
        settings: FixedPointSettings<f64>,
        x0: &[f64],
        seed: u64,
    ) {
        let shape = shape(problem.state_dim());
        let theta = parameters(shape, seed, 0.05);
        let config = EngineConfig::new(GradientMode::Jfb, settings);
        let engine = Engine::new(problem, shape, &theta, config).unwrap();
        let g = engine.loss_and_gradient(x0).unwrap();
        let c = g.counters;
        assert!(
            c.step_halvings > 0,
            "{label}: α = {} never halved",
            settings.step_size
        );
        // (A solve that ends at max_iter still reports its final α: the frozen loss
        // and the check below do not need converged solves.)
        assert_eq!(c.non_finite_solves, 0, "{label}: non-finite solves");
        let frozen = engine.record_fixed_points(x0).unwrap();
        let mut halvings = 0u64;
        let mut halved_steps = 0u64;
        for b in 0..frozen.batch() {
            for k in 0..problem.steps() {
                let s = frozen.scales(b, k).unwrap();
                let alpha = s[0];
                assert!(s.iter().all(|&x| x == alpha), "{label}: steps {s:?}");
                let h = (settings.step_size / alpha).log2();
                assert!(
                    h >= 0.0 && h == h.round(),
                    "{label}: sample {b} step {k}: α_k = {alpha} is not α/2^h"
                );
                halvings += h as u64;
                halved_steps += u64::from(h > 0.0);
            }
        }
        println!(
            "{label}: jfb at α = {}, {} halvings in {halved_steps} of {} solves ({} at max_iter)",
            settings.step_size, c.step_halvings, c.fixed_point_solves, c.iteration_limit_hits
        );
        assert_eq!(
            halvings, c.step_halvings,
            "{label}: the frozen α_k account for {halvings} halvings, the solves made {}",
            c.step_halvings
        );
        // The frozen rollout at θ is the jfb rollout: every sample's cost to the bit.
        let at_theta = engine.loss_with_frozen_fixed_points(x0, &frozen).unwrap();
        let bits = |c: &[f64]| c.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(
            bits(&at_theta.costs),
            bits(&g.costs),
            "{label}: frozen costs"
        );
        let fd = frozen_finite_differences(problem, shape, &theta, x0, config, &frozen);
        compare(&format!("{label} jfb, halved α"), shape, &g.gradient, &fd);
        assert_mixed_masks(label, problem, x0, c.active_coordinates);
    }
    let q = quadrotor();
    let settings = FixedPointSettings {
        step_size: 1.5,
        max_iter: 5000,
        ..FixedPointSettings::quadrotor()
    };
    check("quadrotor", &q, settings, &states(&q, 3, 7, 0.5), 17);
    let b = bicycles();
    let settings = FixedPointSettings {
        step_size: 2.5,
        ..FixedPointSettings::bicycles()
    };
    check("3 bicycles", &b, settings, &states(&b, 4, 8, 0.1), 18);
}

/// K attached steps from the fixed point sum the Neumann series of (I − ∂_u T)⁻¹, so the
/// jfb-k gradient approaches the implicit one as K grows, and K = 1 is the paper's jfb.
#[test]
fn jfb_with_attached_steps_approaches_the_implicit_gradient() {
    let b = bicycles();
    let x0 = states(&b, 4, 4, 0.1);
    let net = shape(b.state_dim());
    let theta = parameters(net, 14, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-12,
        max_iter: 20_000,
        ..FixedPointSettings::bicycles()
    };
    let grad = |mode| gradient(&b, net, &theta, &x0, EngineConfig::new(mode, settings));
    let imp = grad(GradientMode::Implicit);
    let jfb = grad(GradientMode::Jfb);
    let one = grad(GradientMode::JfbSteps { steps: 1 });
    assert_eq!(one.loss.to_bits(), jfb.loss.to_bits());
    let e1 = rel_err(&one.gradient, &jfb.gradient);
    assert!(e1 < 1e-12, "jfb-k with K = 1 differs from jfb by {e1:e}");
    let mut last = f64::INFINITY;
    for k in [2, 10, 50, 400] {
        let g = grad(GradientMode::JfbSteps { steps: k });
        let c = cosine(&g.gradient, &imp.gradient).unwrap();
        let e = rel_err(&g.gradient, &imp.gradient);
        println!("jfb-k K = {k}: cos with implicit {c:.6}, relative distance {e:.2e}");
        assert!(
            e < last,
            "K = {k}: the distance to implicit grew ({e:e} after {last:e})"
        );
        last = e;
    }
    assert!(last < 1e-3, "K = 400 is still {last:e} from implicit");
}

/// Where ∂_u g is diagonal (the bicycles), one application of the Newton-scaled map
/// gives w = ū_F / |∂_u g_FF| = −(∂_u g_FF)⁻¹ ū_F at a maximum: the implicit gradient.
/// With the fixed points solved tightly the two agree to the solve's accuracy, while the
/// paper's jfb does not.
#[test]
fn jfb_through_the_newton_scaled_map_is_the_implicit_gradient_on_the_bicycles() {
    let b = bicycles();
    let x0 = states(&b, 4, 4, 0.1);
    let net = shape(b.state_dim());
    let theta = parameters(net, 14, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-12,
        max_iter: 20_000,
        ..FixedPointSettings::bicycles()
    };
    let grad = |mode| gradient(&b, net, &theta, &x0, EngineConfig::new(mode, settings));
    let (diag, imp, jfb) = (
        grad(GradientMode::JfbDiagonal),
        grad(GradientMode::Implicit),
        grad(GradientMode::Jfb),
    );
    assert_eq!(imp.counters.iteration_limit_hits, 0);
    assert_mixed_masks("3 bicycles", &b, &x0, imp.counters.active_coordinates);
    let e_diag = rel_err(&diag.gradient, &imp.gradient);
    let e_jfb = rel_err(&jfb.gradient, &imp.gradient);
    let scaled: Vec<f64> = jfb.gradient.iter().map(|g| g / 0.1).collect();
    let e_scaled = rel_err(&scaled, &imp.gradient);
    println!("relative distance to implicit: jfb-diag {e_diag:.2e}, jfb {e_jfb:.2e}, jfb/α {e_scaled:.2e}");
    assert!(
        e_diag < 1e-8,
        "jfb-diag differs from implicit by {e_diag:e}"
    );
    // The paper's jfb is neither the implicit gradient nor a multiple α of it.
    assert!(e_jfb > 0.5 && e_scaled > 1e-3, "{e_jfb:e} {e_scaled:e}");
}

#[test]
fn unrolled_gradient_matches_finite_differences() {
    // α large enough that the first steps do not decrease the residual: the safeguard
    // halves it (asserted inside), and the backward pass goes through rejected steps.
    let q = quadrotor();
    let settings = FixedPointSettings {
        step_size: 1.5,
        ..FixedPointSettings::quadrotor()
    };
    check_unrolled("quadrotor", &q, settings, 12, &states(&q, 3, 5, 0.5), 15);
    let b = bicycles();
    let settings = FixedPointSettings {
        step_size: 2.5,
        ..FixedPointSettings::bicycles()
    };
    check_unrolled("3 bicycles", &b, settings, 10, &states(&b, 3, 6, 0.1), 16);
}

#[test]
fn jfb_and_implicit_gradients_align_at_initialisation() {
    // Floors a little under the cosines measured at these fixed weights and states
    // (0.846 and 0.761): flipping the sign of a part of either gradient falls below them.
    fn report<P: TrainingProblem<f64> + Sync>(
        label: &str,
        problem: &P,
        settings: FixedPointSettings<f64>,
        seed: u64,
        floor: f64,
    ) {
        let n = problem.state_dim();
        let shape = NetworkShape {
            input_dim: n + 1,
            width: 16,
            depth: 3,
            rank: (n + 1).min(10),
        };
        let theta = initial_parameters(shape, seed, InitConfig::PAPER).unwrap();
        let x0 = states(problem, 8, seed, 1.0);
        let jfb = gradient(
            problem,
            shape,
            &theta,
            &x0,
            EngineConfig::new(GradientMode::Jfb, settings),
        );
        let imp = gradient(
            problem,
            shape,
            &theta,
            &x0,
            EngineConfig::new(GradientMode::Implicit, settings),
        );
        let c = cosine(&jfb.gradient, &imp.gradient).unwrap();
        println!("{label}: cos(jfb, implicit) at initialisation = {c:.4}");
        assert!(c > floor, "{label}: cos(jfb, implicit) = {c} under {floor}");
    }
    report(
        "quadrotor",
        &Quadrotor::default(),
        FixedPointSettings::quadrotor(),
        21,
        0.8,
    );
    report(
        "3 bicycles",
        &Bicycles::new(3),
        FixedPointSettings::bicycles(),
        22,
        0.7,
    );
}

/// The Newton solve reaches the same fixed points as the gradient iteration, so jfb and
/// implicit give the same loss and gradient (to the solve tolerance) in a fraction of
/// the iterations; on the quadrotor (dense Hessian) it is the gradient iteration, bit
/// for bit.
#[test]
fn newton_solves_give_the_gradient_iterations_loss_and_gradient() {
    use controller_core::fixed_point::Method;
    let b = bicycles();
    let x0 = states(&b, 4, 21, 1.0);
    let net = shape(b.state_dim());
    let theta = parameters(net, 4, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-11,
        max_iter: 20_000,
        ..FixedPointSettings::bicycles()
    };
    for mode in [GradientMode::Jfb, GradientMode::Implicit] {
        let config = EngineConfig::new(mode, settings);
        let gradient = self::gradient(&b, net, &theta, &x0, config);
        let newton = self::gradient(
            &b,
            net,
            &theta,
            &x0,
            EngineConfig {
                method: Method::Newton,
                ..config
            },
        );
        let (cg, cn) = (gradient.counters, newton.counters);
        assert_eq!(cg.iteration_limit_hits + cn.iteration_limit_hits, 0);
        assert!(
            cn.fixed_point_iterations * 10 < cg.fixed_point_iterations,
            "{mode:?}: {} Newton vs {} gradient iterations",
            cn.fixed_point_iterations,
            cg.fixed_point_iterations
        );
        let rel_loss = (newton.loss - gradient.loss).abs() / gradient.loss.abs();
        assert!(rel_loss < 1e-9, "{mode:?}: loss differs by {rel_loss:e}");
        let rel_grad = rel_err(&newton.gradient, &gradient.gradient);
        assert!(
            rel_grad < 1e-6,
            "{mode:?}: gradient differs by {rel_grad:e}"
        );
    }

    let q = quadrotor();
    let x0 = states(&q, 3, 5, 1.0);
    let qnet = shape(q.state_dim());
    let theta = parameters(qnet, 2, 0.05);
    let config = EngineConfig::new(GradientMode::Jfb, FixedPointSettings::quadrotor());
    let a = self::gradient(&q, qnet, &theta, &x0, config);
    let b = self::gradient(
        &q,
        qnet,
        &theta,
        &x0,
        EngineConfig {
            method: Method::Newton,
            ..config
        },
    );
    assert_eq!(a.loss.to_bits(), b.loss.to_bits());
    assert_eq!(a.gradient, b.gradient);
}

/// The value-function penalties with the rollout held fixed (engine::penalty) against
/// central differences of the same penalties on the same recorded rollout; and the
/// training gradient is the loss's gradient plus exactly that.
fn check_penalties<P: TrainingProblem<f64> + Sync>(
    label: &str,
    problem: &P,
    base: FixedPointSettings<f64>,
    x0: &[f64],
    seed: u64,
) {
    let n = problem.state_dim();
    let shape = shape(n);
    let theta = parameters(shape, seed, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-10,
        max_iter: 20_000,
        ..base
    };
    let plain = EngineConfig::new(GradientMode::Implicit, settings);
    for penalties in [
        Penalties {
            hjb: 0.7,
            terminal: 0.0,
        },
        Penalties {
            hjb: 0.0,
            terminal: 0.3,
        },
        Penalties {
            hjb: 0.7,
            terminal: 0.3,
        },
    ] {
        let config = EngineConfig { penalties, ..plain };
        let engine = Engine::new(problem, shape, &theta, config).unwrap();
        let record = engine.record_rollout(x0).unwrap();
        let (value, analytic) = engine.penalty(&record).unwrap();
        assert!(value > 0.0 && value.is_finite(), "{label}: penalty {value}");
        let fd = finite_differences(&theta, |th| {
            Engine::new(problem, shape, th, config)
                .unwrap()
                .penalty(&record)
                .unwrap()
                .0
        });
        let layout = ParamLayout::new(shape).unwrap();
        let mut line = format!("{label} penalties {penalties:?}:");
        for info in layout.tensors() {
            let (a, f) = (&analytic[info.range()], &fd[info.range()]);
            let norm = f.iter().map(|x| x * x).sum::<f64>().sqrt();
            if norm < 1e-9 {
                assert!(
                    a.iter().all(|x| x.abs() < 1e-9),
                    "{label}: {} {a:?}",
                    info.name
                );
                continue;
            }
            let e = rel_err(a, f);
            line.push_str(&format!(" {}={e:.1e}", info.name));
            assert!(
                e <= TOLERANCE,
                "{label}: tensor {} relative error {e:e}",
                info.name
            );
        }
        println!("{line}");

        // Training adds exactly this gradient to the loss's.
        let with = gradient(problem, shape, &theta, x0, config);
        let without = gradient(problem, shape, &theta, x0, plain);
        assert_eq!(with.loss.to_bits(), without.loss.to_bits());
        assert!((with.penalty - value).abs() <= 1e-12 * value);
        let sum: Vec<f64> = without
            .gradient
            .iter()
            .zip(&analytic)
            .map(|(a, b)| a + b)
            .collect();
        let e = rel_err(&with.gradient, &sum);
        assert!(
            e <= 1e-12,
            "{label}: training gradient − (loss + penalty) = {e:e}"
        );
        assert!(
            rel_err(&with.gradient, &without.gradient) > 1e-6,
            "{label}: no effect"
        );
    }
}

#[test]
fn value_function_penalties_match_finite_differences_on_the_frozen_rollout() {
    let q = quadrotor();
    check_penalties(
        "quadrotor",
        &q,
        FixedPointSettings::quadrotor(),
        &states(&q, 3, 31, 1.0),
        32,
    );
    let b = bicycles();
    check_penalties(
        "bicycles",
        &b,
        FixedPointSettings::bicycles(),
        &states(&b, 3, 33, 1.0),
        34,
    );
}

/// The damped implicit gradient: λ = 0 is the exact gradient to the bit, small λ stays
/// close to it, and growing λ turns it away monotonically (toward jfb with α = 1/λ,
/// whose direction differs on the bicycles).
#[test]
fn damped_implicit_gradient_interpolates_away_from_the_exact_one() {
    let problem = bicycles();
    let x0 = states(&problem, 4, 41, 1.0);
    let shape = shape(problem.state_dim());
    let theta = parameters(shape, 42, 0.05);
    let settings = FixedPointSettings {
        tol: 1e-12,
        max_iter: 20_000,
        ..FixedPointSettings::bicycles()
    };
    let exact_config = EngineConfig::new(GradientMode::Implicit, settings);
    let exact = gradient(&problem, shape, &theta, &x0, exact_config);
    let damped = |damping: f64| {
        gradient(
            &problem,
            shape,
            &theta,
            &x0,
            EngineConfig {
                damping,
                ..exact_config
            },
        )
    };
    let zero = damped(0.0);
    assert_eq!(zero.gradient, exact.gradient);
    assert!(rel_err(&damped(1e-7).gradient, &exact.gradient) < 1e-5);
    let mut last = 1.0;
    for lambda in [0.1, 1.0, 10.0, 100.0] {
        let g = damped(lambda);
        assert_eq!(
            g.loss.to_bits(),
            exact.loss.to_bits(),
            "the rollout is implicit's"
        );
        let c = cosine(&g.gradient, &exact.gradient).unwrap();
        println!("damping {lambda}: cosine with the exact gradient {c:.6}");
        assert!(c < last, "λ = {lambda}: cosine {c} not below {last}");
        last = c;
    }
    assert!(last < 0.999, "λ = 100 should differ visibly: cosine {last}");
    let bad = Engine::new(
        &problem,
        shape,
        &theta,
        EngineConfig {
            damping: -1.0,
            ..exact_config
        },
    );
    assert!(bad.is_err());
}

// ---------------------------------------------------------------------------------------
// The f32 path (`--precision f32`, every preset's default), checked as the f64 path is
// (issue 24, item 1).

/// Every gradient mode of the trainer (jfb-k with K = 3, unrolled with K = 20).
const ALL_MODES: [GradientMode; 5] = [
    GradientMode::Jfb,
    GradientMode::JfbDiagonal,
    GradientMode::JfbSteps { steps: 3 },
    GradientMode::Implicit,
    GradientMode::Unrolled { iterations: 20 },
];

/// ‖a_t − r_t‖₂ / ‖r_t‖₂ for every parameter tensor t, but b where its gradient is 0
/// (then exactly 0 in both).
fn tensor_errors(
    label: &str,
    shape: NetworkShape,
    a: &[f64],
    reference: &[f64],
) -> Vec<(Tensor, f64)> {
    let layout = ParamLayout::new(shape).unwrap();
    layout
        .tensors()
        .iter()
        .filter_map(|info| {
            let (x, r) = (&a[info.range()], &reference[info.range()]);
            if r.iter().all(|&v| v == 0.0) {
                // b without the terminal penalty: φ's constant does not enter ∇_zφ.
                assert_eq!(info.name, Tensor::B, "{label}: a zero f64 gradient");
                assert!(x.iter().all(|&v| v == 0.0), "{label}: ∂/∂b ≠ 0");
                return None;
            }
            Some((info.name, rel_err(x, r)))
        })
        .collect()
}

fn mode_label(label: &str, mode: GradientMode, penalties: Penalties) -> String {
    let with = if penalties == Penalties::default() {
        ""
    } else {
        ", penalties"
    };
    format!("{label} {}{with}", mode.name())
}

/// `--precision f32` and `--precision f32-act` (the activations in f32 too) against f64,
/// tensor by tensor: in every gradient mode, on both
/// problems, without and with both penalties, the gradient of every parameter tensor
/// within [`F32_GRADIENT_TOLERANCE`] of the f64 one *relative to that tensor's own
/// norm* (so a tensor that carries a small part of ‖g‖, a bias or the t-column-carrying
/// c, is held to the same bound as K₁), the loss within [`F32_LOSS_TOLERANCE`], and the
/// gradient not equal to f64's (the f32 products are really taken). A realistic width
/// (64), so that the f32 dot products have the length they have in training.
#[test]
fn f32_products_give_the_f64_gradient_tensor_by_tensor() {
    fn compare_precisions<P: TrainingProblem<f64> + Sync>(
        label: &str,
        problem: &P,
        settings: FixedPointSettings<f64>,
        scale: f64,
    ) -> (f64, f64) {
        let net = NetworkShape {
            input_dim: problem.state_dim() + 1,
            width: 64,
            depth: 3,
            rank: 4,
        };
        let theta = parameters(net, 21, 0.05);
        let x0 = states(problem, 6, 22, scale);
        let (mut worst, mut worst_loss) = (0.0f64, 0.0f64);
        let both = Penalties {
            hjb: 0.3,
            terminal: 0.2,
        };
        for mode in ALL_MODES {
            for penalties in [Penalties::default(), both] {
                let run = |precision| {
                    let config = EngineConfig {
                        penalties,
                        precision,
                        ..EngineConfig::new(mode, settings)
                    };
                    gradient(problem, net, &theta, &x0, config)
                };
                let double = run(Precision::F64);
                for precision in [Precision::F32, Precision::F32Act] {
                    let single = run(precision);
                    let label = format!(
                        "{} {}",
                        mode_label(label, mode, penalties),
                        precision.name()
                    );
                    let errors = tensor_errors(&label, net, &single.gradient, &double.gradient);
                    let e_loss = (single.loss - double.loss).abs() / double.loss.abs();
                    let line: Vec<String> =
                        errors.iter().map(|(t, e)| format!("{t}={e:.1e}")).collect();
                    println!("{label}: loss {e_loss:.1e}, {}", line.join(" "));
                    for (t, e) in &errors {
                        assert!(
                        *e <= F32_GRADIENT_TOLERANCE,
                        "{label}: tensor {t} of the f32 gradient off by {e:e} (bound {F32_GRADIENT_TOLERANCE:e})"
                    );
                        worst = worst.max(*e);
                    }
                    assert!(
                        e_loss <= F32_LOSS_TOLERANCE,
                        "{label}: f32 loss off by {e_loss:e}"
                    );
                    worst_loss = worst_loss.max(e_loss);
                    let whole = rel_err(&single.gradient, &double.gradient);
                    assert!(
                        whole > 1e-12,
                        "{label}: f32 gradient equals f64's ({whole:e}): not in f32?"
                    );
                }
            }
        }
        (worst, worst_loss)
    }
    let (q, b) = (quadrotor(), bicycles());
    let (gq, lq) = compare_precisions("quadrotor", &q, FixedPointSettings::quadrotor(), 1.0);
    let (gb, lb) = compare_precisions("3 bicycles", &b, FixedPointSettings::bicycles(), 0.1);
    println!(
        "worst tensor {:.2e}, worst loss {:.2e} (bounds {F32_GRADIENT_TOLERANCE:e}, {F32_LOSS_TOLERANCE:e})",
        gq.max(gb),
        lq.max(lb)
    );
}

/// README.md quotes the bounds of [`f32_products_give_the_f64_gradient_tensor_by_tensor`]
/// from `network::precision`, where the test reads them.
#[test]
fn the_readme_quotes_the_f32_gradient_bounds() {
    let readme = std::fs::read_to_string(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../README.md"),
    )
    .unwrap();
    // Line breaks are spaces.
    let readme = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    let quote =
        format!("every parameter tensor's gradient within {F32_GRADIENT_TOLERANCE:e} of f64's");
    assert!(readme.contains(&quote), "README.md should say `{quote}`");
    let quote = format!("the loss within {F32_LOSS_TOLERANCE:e}");
    assert!(readme.contains(&quote), "README.md should say `{quote}`");
}

/// f32's machine epsilon, 2⁻²³.
const EPS32: f64 = f32::EPSILON as f64;

/// The relative FD step of the f32 checks: h_i = F32_FD_STEP · max(1, |θ_i|).
const F32_FD_STEP: f64 = 1e-2;

/// Five-point central differences of `loss` at `theta`, entry by entry:
/// (8 (L(θ + h) − L(θ − h)) − (L(θ + 2h) − L(θ − 2h))) / 12h. The truncation is
/// O(h⁴), and a loss known only to within ±E at every point adds at most
/// (8 + 8 + 1 + 1) / 12 · E / h = 1.5 E / h.
fn five_point_differences(theta: &[f64], loss: impl Fn(&[f64]) -> f64) -> Vec<f64> {
    let mut th = theta.to_vec();
    let mut at = |i: usize, x: f64| {
        th[i] = x;
        let v = loss(&th);
        th[i] = theta[i];
        v
    };
    (0..theta.len())
        .map(|i| {
            let h = F32_FD_STEP * theta[i].abs().max(1.0);
            let (p1, m1) = (at(i, theta[i] + h), at(i, theta[i] - h));
            let (p2, m2) = (at(i, theta[i] + 2.0 * h), at(i, theta[i] - 2.0 * h));
            (8.0 * (p1 - m1) - (p2 - m2)) / (12.0 * h)
        })
        .collect()
}

/// The f32 training gradient against finite differences of the f32 training loss (the
/// same function of θ, f32 products included), in every mode, on the quadrotor.
///
/// Not on the bicycles: f32 rounding needs steps ~1e-2 (below), and within such a step
/// the bicycles' box constraints change their active sets, so that the loss has kinks
/// there (measured: the same five-point difference of the *f64* bicycle loss at
/// h = 5e-3 is off the f64 gradient by up to 3 relative in implicit, 2.4e-4 in jfb).
/// The quadrotor's U = R⁴ gives a smooth loss. The bicycles' f32 gradient is checked
/// against the f64 one, tensor by tensor
/// ([`f32_products_give_the_f64_gradient_tensor_by_tensor`]), which is checked against
/// finite differences at h = 1e-6 with its masks mixed (the f64 checks above).
///
/// **The tolerance, from f32 rounding.** The f32 loss is L₃₂(θ) = L(θ) + e(θ), L the
/// exact loss and e the rounding of the f32 products. The loss's products are K_l X
/// and K_lᵀ E, dot products of length at most W (the width), whose rounding error is
/// within √W·u relative with high probability (u = f32::EPSILON / 2, the unit
/// roundoff; the probabilistic bound of Higham and Mary, 2019, the worst case being
/// W·u). The model: the loss is no more sensitive to its products' rounding than one
/// product is, |e| ≤ η |L| with η = √W·u. It is asserted where the differences look:
/// at θ and at the four points of one entry of every tensor, against the same loss with
/// f64 products (whose own rounding is 2⁻²⁹ times smaller); measured |e| / |L| ≤ 1.7e-9,
/// η = 1.7e-7.
/// The five-point difference of L₃₂ is the derivative of L to within 1.5 η |L| / h per
/// entry ([`five_point_differences`]) plus an O(h⁴) truncation, which
/// [`F32_FD_TRUNCATION`] allows for (measured on the f64 loss at the same step, width
/// 16: at most 1.5e-8 relative per tensor). The
/// analytic f32 gradient is the f64 one within [`F32_GRADIENT_TOLERANCE`] per tensor,
/// and the f64 one the derivative of L (the f64 checks above). So tensor t, n_t
/// entries, must satisfy
///
/// ‖g₃₂,t − fd₃₂,t‖ ≤ (F32_GRADIENT_TOLERANCE + F32_FD_TRUNCATION) ‖fd₃₂,t‖
///                    + √n_t · 1.5 η |L| / h.
///
/// The test also asserts that this bound is under a tenth of ‖fd₃₂,t‖ for every
/// tensor, so that it can fail: a tensor with its sign flipped is off by 2‖g_t‖, one
/// scaled by 1.1 by a tenth of it.
#[test]
fn f32_gradient_matches_finite_differences_of_the_f32_loss() {
    fn check<P: TrainingProblem<f64> + Sync>(
        label: &str,
        problem: &P,
        base: FixedPointSettings<f64>,
        x0: &[f64],
        seed: u64,
    ) -> (f64, f64, f64) {
        let net = NetworkShape {
            input_dim: problem.state_dim() + 1,
            width: 8,
            depth: 2,
            rank: 4,
        };
        let theta = parameters(net, seed, 0.05);
        let eta = (net.width as f64).sqrt() * EPS32 / 2.0;
        let layout = ParamLayout::new(net).unwrap();
        let (mut worst_ratio, mut worst_bound, mut worst_e) = (0.0f64, 0.0f64, 0.0f64);
        for mode in ALL_MODES {
            let settings = if mode == GradientMode::Implicit {
                FixedPointSettings {
                    tol: 1e-12,
                    max_iter: 20_000,
                    ..base
                }
            } else {
                base
            };
            let label = mode_label(label, mode, Penalties::default());
            let config = |precision| EngineConfig {
                precision,
                ..EngineConfig::new(mode, settings)
            };
            let engine = Engine::new(problem, net, &theta, config(Precision::F32)).unwrap();
            let g = engine.loss_and_gradient(x0).unwrap();
            // The training loss as a function of θ, with f32 or f64 products: jfb's with
            // the fixed points (and steps) frozen at θ, the others' as they are.
            let frozen = match mode {
                GradientMode::Implicit | GradientMode::Unrolled { .. } => None,
                _ => Some(engine.record_fixed_points(x0).unwrap()),
            };
            let loss_in = |precision, th: &[f64]| {
                let e = Engine::new(problem, net, th, config(precision)).unwrap();
                match &frozen {
                    Some(f) => e.loss_with_frozen_fixed_points(x0, f).unwrap().loss,
                    None => e.loss_only(x0).unwrap().loss,
                }
            };
            let loss = |th: &[f64]| loss_in(Precision::F32, th);
            let at_theta = loss(&theta);
            assert!((at_theta - g.loss).abs() <= 1e-12 * g.loss.abs());
            // The rounding model, at θ and at the points of each tensor's first entry.
            let mut rounding_at = |th: &[f64]| {
                let (l32, l64) = (loss(th), loss_in(Precision::F64, th));
                let e = (l32 - l64).abs() / l64.abs();
                assert!(e <= eta, "{label}: |L₃₂ − L₆₄| / |L| = {e:e} > η = {eta:e}");
                worst_e = worst_e.max(e);
            };
            rounding_at(&theta);
            for info in layout.tensors() {
                let i = info.offset;
                let h = F32_FD_STEP * theta[i].abs().max(1.0);
                for d in [-2.0, -1.0, 1.0, 2.0] {
                    let mut th = theta.clone();
                    th[i] += d * h;
                    rounding_at(&th);
                }
            }
            let fd = five_point_differences(&theta, loss);
            let noise = 1.5 * eta * g.loss.abs() / F32_FD_STEP;
            let mut line = format!("{label}: ");
            for info in layout.tensors() {
                let (a, f) = (&g.gradient[info.range()], &fd[info.range()]);
                if info.name == Tensor::B {
                    assert!(a.iter().all(|&x| x == 0.0));
                    assert!(
                        f.iter().all(|x| x.abs() <= noise),
                        "{label}: fd ∂/∂b = {f:?}"
                    );
                    continue;
                }
                let norm = f.iter().map(|x| x * x).sum::<f64>().sqrt();
                let diff = a
                    .iter()
                    .zip(f)
                    .map(|(x, y)| (x - y).powi(2))
                    .sum::<f64>()
                    .sqrt();
                let rounding = (info.len() as f64).sqrt() * noise;
                let bound = (F32_GRADIENT_TOLERANCE + F32_FD_TRUNCATION) * norm + rounding;
                line.push_str(&format!(
                    " {}={:.1e}/{:.1e}",
                    info.name,
                    diff / norm,
                    bound / norm
                ));
                assert!(
                    bound <= 0.1 * norm,
                    "{label}: tensor {}: the bound {bound:e} is not under ‖g‖/10 = {:e}: the check could not fail",
                    info.name,
                    0.1 * norm
                );
                assert!(
                    diff <= bound,
                    "{label}: tensor {}: ‖g₃₂ − fd₃₂‖ = {diff:e} > {bound:e} (‖fd‖ = {norm:e})",
                    info.name
                );
                worst_ratio = worst_ratio.max(diff / bound);
                worst_bound = worst_bound.max(bound / norm);
            }
            println!("{line}  (error / ‖fd‖, bound / ‖fd‖)");
        }
        (worst_ratio, worst_bound, worst_e)
    }
    let q = quadrotor();
    let (rq, bq, eq) = check(
        "quadrotor",
        &q,
        FixedPointSettings::quadrotor(),
        &states(&q, 3, 51, 0.5),
        52,
    );
    println!("largest error / bound {rq:.1e}, bound / ‖fd‖ {bq:.2e}, |L₃₂ − L₆₄| / |L| {eq:.1e}");
}

/// The truncation allowance of the five-point f32 differences, relative to ‖fd_t‖
/// (see [`f32_gradient_matches_finite_differences_of_the_f32_loss`]).
const F32_FD_TRUNCATION: f64 = 1e-6;

/// A model on the clock s = c·t: horizon c·T, dynamics dz/ds = f(s/c, z, u)/c and
/// running cost L(s/c, z, u)/c, so that its rollout (step c·h) visits the same states at
/// the same cost as the model's, while the network is evaluated at s = c·t. Its loss,
/// as a function of θ, is the `--time-scale c` training loss, computed without
/// [`TimeScale`].
#[derive(Clone, Debug)]
struct OnScaledClock<G> {
    model: G,
    c: f64,
}

impl<G: controller_core::autodiff::GenericModel> controller_core::autodiff::GenericModel
    for OnScaledClock<G>
{
    type Scalar = G::Scalar;
    type Over<T: controller_core::Real> = OnScaledClock<G::Over<T>>;
    fn cast_to<T: controller_core::Real>(&self) -> OnScaledClock<G::Over<T>> {
        OnScaledClock {
            model: self.model.cast_to(),
            c: self.c,
        }
    }
}

impl<S: controller_core::Real, P: controller_core::autodiff::PrimalProblem<S>>
    controller_core::autodiff::PrimalProblem<S> for OnScaledClock<P>
{
    fn state_dim(&self) -> usize {
        self.model.state_dim()
    }
    fn control_dim(&self) -> usize {
        self.model.control_dim()
    }
    fn horizon(&self) -> S {
        S::from_f64(self.c) * self.model.horizon()
    }
    fn steps(&self) -> usize {
        self.model.steps()
    }
    fn dynamics(
        &self,
        s: S,
        z: &[S],
        u: &[S],
        out: &mut [S],
    ) -> Result<(), controller_core::DimensionError> {
        let c = S::from_f64(self.c);
        self.model.dynamics(s / c, z, u, out)?;
        for x in out.iter_mut() {
            *x /= c;
        }
        Ok(())
    }
    fn running_cost(&self, s: S, z: &[S], u: &[S]) -> Result<S, controller_core::DimensionError> {
        let c = S::from_f64(self.c);
        Ok(self.model.running_cost(s / c, z, u)? / c)
    }
    fn terminal_cost(&self, z: &[S]) -> Result<S, controller_core::DimensionError> {
        self.model.terminal_cost(z)
    }
    fn control_bounds(&self, j: usize) -> Option<(S, S)> {
        self.model.control_bounds(j)
    }
    fn project(&self, u: &mut [S]) -> Result<(), controller_core::DimensionError> {
        self.model.project(u)
    }
    fn hessian_is_diagonal(&self) -> bool {
        self.model.hessian_is_diagonal()
    }
    fn initial_mean(&self, out: &mut [S]) -> Result<(), controller_core::DimensionError> {
        self.model.initial_mean(out)
    }
    fn initial_std(&self, out: &mut [S]) -> Result<(), controller_core::DimensionError> {
        self.model.initial_std(out)
    }
    fn target_error(&self, z: &[S]) -> Result<S, controller_core::DimensionError> {
        self.model.target_error(z)
    }
}

/// `--time-scale c`: the gradient training steps on (the engine at R_c θ, pulled back
/// by R_c, as `training::train` computes it) against central differences of the whole
/// loss as a function of θ, that loss computed independently of [`TimeScale`]: by the
/// engine on the same model run on the clock s = c·t ([`OnScaledClock`], its
/// derivatives by `autodiff`, its step α scaled by c so that its map T is the model's;
/// the bicycles solve by Newton, whose step is scale-free, for speed).
/// A wrong factor, a wrong t-column, or a pull-back that does not match the
/// reparametrisation all fail here, whether or not `to_network` and `pull_back` agree.
/// Implicit mode (the loss is then the whole loss, u*_k solved to 1e-12); c = 0.25 on the
/// quadrotor, c = 4 on three bicycles (controls on their bounds and free).
#[test]
fn time_scaled_training_gradient_matches_finite_differences_of_the_whole_loss() {
    fn check<P, G>(
        label: &str,
        problem: &P,
        clocked: &G,
        c: f64,
        base: EngineConfig,
        x0: &[f64],
        seed: u64,
    ) where
        P: TrainingProblem<f64> + Sync,
        G: TrainingProblem<f64> + Sync,
    {
        let net = shape(problem.state_dim());
        let theta = parameters(net, seed, 0.05);
        let settings = FixedPointSettings {
            tol: 1e-12,
            max_iter: 20_000,
            ..base.fixed_point
        };
        // What training computes: the network at R_c θ, the gradient pulled back to θ.
        let rc = TimeScale::new(net, c);
        let config = EngineConfig {
            method: base.method,
            ..EngineConfig::new(GradientMode::Implicit, settings)
        };
        let mut g = gradient(problem, net, &rc.to_network(&theta), x0, config);
        assert_eq!(g.counters.iteration_limit_hits, 0);
        rc.pull_back(&mut g.gradient);
        // The whole loss of θ, the network seeing c·t, without TimeScale.
        let clocked_config = EngineConfig {
            fixed_point: FixedPointSettings {
                step_size: c * settings.step_size,
                ..settings
            },
            ..config
        };
        let whole = |th: &[f64]| {
            Engine::new(clocked, net, th, clocked_config)
                .unwrap()
                .loss_only(x0)
                .unwrap()
                .loss
        };
        let at_theta = whole(&theta);
        assert!(
            (at_theta - g.loss).abs() <= 1e-10 * g.loss.abs(),
            "{label}: the clocked loss {at_theta} is not the time-scaled loss {}",
            g.loss
        );
        assert_mixed_masks(label, problem, x0, g.counters.active_coordinates);
        let fd = finite_differences(&theta, whole);
        compare(&format!("{label}, c = {c}"), net, &g.gradient, &fd);
        // c matters: the c = 1 gradient at the same θ is far from this one.
        let unscaled = gradient(problem, net, &theta, x0, config);
        let e = rel_err(&unscaled.gradient, &g.gradient);
        assert!(
            e > 1e-2,
            "{label}: c = {c} changes the gradient by only {e:e}"
        );
    }
    use controller_core::autodiff::{scratch_len, Autodiff};
    use controller_core::fixed_point::Method;
    let q = quadrotor();
    let c = 0.25;
    let clocked = Autodiff::<_, { scratch_len(12, 4) }>::new(OnScaledClock { model: q, c });
    let x0 = states(&q, 2, 61, 0.5);
    check(
        "quadrotor",
        &q,
        &clocked,
        c,
        EngineConfig::new(GradientMode::Implicit, FixedPointSettings::quadrotor()),
        &x0,
        62,
    );
    let b = bicycles();
    let c = 4.0;
    let clocked = Autodiff::<_, { scratch_len(12, 6) }>::new(OnScaledClock { model: b, c });
    let x0 = states(&b, 4, 63, 0.1);
    check(
        "3 bicycles",
        &b,
        &clocked,
        c,
        EngineConfig {
            method: Method::Newton,
            ..EngineConfig::new(GradientMode::Implicit, FixedPointSettings::bicycles())
        },
        &x0,
        64,
    );
}

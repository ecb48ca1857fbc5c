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
use controller_core::{Bicycles, NetworkShape, Problem, Quadrotor};
use host_trainer::engine::{
    cosine, Engine, EngineConfig, FrozenFixedPoints, GradientMode, LossGradient, Penalties,
};
use host_trainer::network::init::{initial_parameters, InitConfig};
use host_trainer::network::ParamLayout;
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
fn states<P: Problem<f64>>(problem: &P, batch: usize, seed: u64, scale: f64) -> Vec<f64> {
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
fn assert_mixed_masks<P: Problem<f64>>(label: &str, problem: &P, x0: &[f64], active: u64) {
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

fn gradient<P: Problem<f64> + Sync>(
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

fn check_implicit<P: Problem<f64> + Sync>(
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
fn frozen_finite_differences<P: Problem<f64> + Sync>(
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

fn check_jfb<P: Problem<f64> + Sync>(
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

fn check_unrolled<P: Problem<f64> + Sync>(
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
    fn check<P: Problem<f64> + Sync>(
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
    fn report<P: Problem<f64> + Sync>(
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
fn check_penalties<P: Problem<f64> + Sync>(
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

/// `--precision f32`: every gradient mode, with both penalties, on both problems, within
/// 1e-4 of the f64 gradient (issue 13's acceptance threshold), and not equal to it (the
/// f32 products are really used). A realistic width, so that the f32 dot products have
/// the length they have in training.
#[test]
fn f32_products_give_the_f64_gradient_to_within_1e_4() {
    fn compare_precisions<P: Problem<f64> + Sync>(
        label: &str,
        problem: &P,
        settings: FixedPointSettings<f64>,
        mode: GradientMode,
        penalties: Penalties,
        scale: f64,
    ) {
        use host_trainer::network::Precision;
        let net = NetworkShape {
            input_dim: problem.state_dim() + 1,
            width: 64,
            depth: 3,
            rank: 4,
        };
        let theta = parameters(net, 21, 0.05);
        let x0 = states(problem, 6, 22, scale);
        let run = |precision| {
            let config = EngineConfig {
                penalties,
                precision,
                ..EngineConfig::new(mode, settings)
            };
            gradient(problem, net, &theta, &x0, config)
        };
        let (double, single) = (run(Precision::F64), run(Precision::F32));
        let e = rel_err(&single.gradient, &double.gradient);
        let e_loss = (single.loss - double.loss).abs() / double.loss.abs();
        println!("{label}: f32 products, gradient {e:.2e}, loss {e_loss:.2e} relative to f64");
        assert!(e < 1e-4, "{label}: f32 gradient off by {e:e}");
        assert!(e_loss < 1e-5, "{label}: f32 loss off by {e_loss:e}");
        assert!(
            e > 1e-12,
            "{label}: f32 gradient equals f64's ({e:e}): not in f32?"
        );
    }
    let (q, b) = (quadrotor(), bicycles());
    let (none, both) = (
        Penalties::default(),
        Penalties {
            hjb: 0.3,
            terminal: 0.2,
        },
    );
    let (fq, fb) = (
        FixedPointSettings::quadrotor(),
        FixedPointSettings::bicycles(),
    );
    compare_precisions(
        "quadrotor jfb, penalties",
        &q,
        fq,
        GradientMode::Jfb,
        both,
        1.0,
    );
    compare_precisions(
        "quadrotor implicit",
        &q,
        fq,
        GradientMode::Implicit,
        none,
        1.0,
    );
    let diag = GradientMode::JfbDiagonal;
    compare_precisions("3 bicycles jfb-diag, penalties", &b, fb, diag, both, 0.1);
    compare_precisions(
        "3 bicycles implicit",
        &b,
        fb,
        GradientMode::Implicit,
        none,
        0.1,
    );
    let unrolled = GradientMode::Unrolled { iterations: 20 };
    compare_precisions("3 bicycles unrolled", &b, fb, unrolled, none, 0.1);
}

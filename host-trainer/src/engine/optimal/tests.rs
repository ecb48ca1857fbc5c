//! The open-loop reference: its gradient against finite differences, and the discrete
//! maximum condition at the solution, checked with the problem's own derivatives on the
//! returned trajectory and costates.

use controller_core::{Bicycles, Problem, Quadrotor, TrainingProblem};

use super::*;

fn initial_state<P: TrainingProblem<f64>>(problem: &P, offset: f64) -> Vec<f64> {
    let mut x0 = vec![0.0; problem.state_dim()];
    problem.initial_mean(&mut x0).unwrap();
    for (i, x) in x0.iter_mut().enumerate() {
        *x += offset * ((i as f64) * 1.7).sin();
    }
    x0
}

fn check_shooting_gradient<P: TrainingProblem<f64>>(problem: &P, x0: &[f64]) {
    let (m, nt) = (problem.control_dim(), problem.steps());
    let u: Vec<f64> = (0..nt * m)
        .map(|i| 0.3 * ((i as f64) * 0.9).cos())
        .collect();
    let mut sweep = Sweep::new(nt, problem.state_dim(), m);
    let mut grad = vec![0.0; nt * m];
    sweep.cost_and_gradient(problem, x0, &u, &mut grad).unwrap();
    let mut fd = vec![0.0; nt * m];
    let mut v = u.clone();
    for i in 0..nt * m {
        let h = 1e-6;
        v[i] = u[i] + h;
        let up = sweep.cost(problem, x0, &v).unwrap();
        v[i] = u[i] - h;
        let down = sweep.cost(problem, x0, &v).unwrap();
        v[i] = u[i];
        fd[i] = (up - down) / (2.0 * h);
    }
    let err = grad
        .iter()
        .zip(&fd)
        .map(|(a, b)| (a - b).powi(2))
        .sum::<f64>()
        .sqrt()
        / fd.iter().map(|b| b * b).sum::<f64>().sqrt();
    println!("shooting gradient vs FD: relative error {err:.2e}");
    assert!(err < 1e-7, "{err:e}");
}

#[test]
fn shooting_gradient_matches_finite_differences() {
    let q = Quadrotor {
        steps: 6,
        ..Quadrotor::default()
    };
    check_shooting_gradient(&q, &initial_state(&q, 0.2));
    let b = Bicycles {
        steps: 6,
        ..Bicycles::new(3)
    };
    check_shooting_gradient(&b, &initial_state(&b, 0.05));
}

/// Recomputes the trajectory, the costates and q_k = ∇_u L + (∂_u f)ᵀλ_{k+1} from the
/// problem's methods, checks that they agree with the solution, and returns the worst
/// violation of the maximum condition and the number of active coordinates.
fn maximum_condition<P: TrainingProblem<f64>>(
    problem: &P,
    x0: &[f64],
    sol: &OpenLoopSolution,
) -> (f64, usize) {
    let (n, m, nt) = (problem.state_dim(), problem.control_dim(), problem.steps());
    let h = problem.horizon() / nt as f64;
    let (mut z, mut f) = (x0.to_vec(), vec![0.0; n]);
    let mut cost = 0.0;
    for k in 0..nt {
        let t = k as f64 * h;
        let u = &sol.controls[k * m..(k + 1) * m];
        for (a, b) in z.iter().zip(&sol.states[k * n..(k + 1) * n]) {
            assert!((a - b).abs() <= 1e-12 * (1.0 + a.abs()));
        }
        problem.dynamics(t, &z, u, &mut f).unwrap();
        cost += h * problem.running_cost(t, &z, u).unwrap();
        for (zj, fj) in z.iter_mut().zip(&f) {
            *zj += h * fj;
        }
    }
    cost += problem.terminal_cost(&z).unwrap();
    assert!((cost - sol.cost).abs() <= 1e-12 * cost.abs());

    let mut lam = vec![0.0; n];
    problem.terminal_cost_grad(&z, &mut lam).unwrap();
    let (mut a, mut c, mut q, mut l) = (vec![0.0; n], vec![0.0; n], vec![0.0; m], vec![0.0; m]);
    let (mut worst, mut active) = (0.0f64, 0);
    for k in (0..nt).rev() {
        let t = k as f64 * h;
        let zk = &sol.states[k * n..(k + 1) * n];
        let u = &sol.controls[k * m..(k + 1) * m];
        for (x, y) in lam.iter().zip(&sol.costates[(k + 1) * n..(k + 2) * n]) {
            assert!((x - y).abs() <= 1e-10 * (1.0 + x.abs()));
        }
        problem.dynamics_vjp_u(t, zk, u, &lam, &mut q).unwrap();
        problem.running_cost_grad_u(t, zk, u, &mut l).unwrap();
        for (j, (qj, lj)) in q.iter().zip(&l).enumerate() {
            let qj = qj + lj;
            let (lo, hi) = problem.control_bounds(j).unwrap();
            let violation = if u[j] <= lo {
                active += 1;
                (-qj).max(0.0) // at the lower bound the cost must not decrease upward
            } else if u[j] >= hi {
                active += 1;
                qj.max(0.0)
            } else {
                qj.abs()
            };
            worst = worst.max(violation);
        }
        problem.dynamics_vjp_z(t, zk, u, &lam, &mut a).unwrap();
        problem.running_cost_grad_z(t, zk, u, &mut c).unwrap();
        for ((lj, aj), cj) in lam.iter_mut().zip(&a).zip(&c) {
            *lj += h * (aj + cj);
        }
    }
    (worst, active)
}

#[test]
fn open_loop_optimum_satisfies_the_discrete_maximum_condition() {
    let settings = OpenLoopSettings::default();
    let q = Quadrotor::default();
    let x0 = initial_state(&q, 0.1);
    let sol = open_loop_optimum(&q, &x0, None, &settings).unwrap();
    let (worst, _) = maximum_condition(&q, &x0, &sol);
    println!(
        "quadrotor: J = {:.10}, {} iterations, {:?}, projected gradient {:.1e}, max |∇_u L + (∂_u f)ᵀλ| = {worst:.1e}",
        sol.cost, sol.iterations, sol.termination, sol.projected_gradient_norm
    );
    assert_eq!(sol.termination, OpenLoopTermination::Converged);
    assert!(worst <= 1e-7);

    let b = Bicycles::new(3);
    let mut x0 = initial_state(&b, 0.05);
    // Bicycle 0 starts slow and turned away: it needs the full acceleration and steering.
    x0[2] += 1.0;
    x0[3] = 0.0;
    let sol = open_loop_optimum(&b, &x0, None, &settings).unwrap();
    let (worst, active) = maximum_condition(&b, &x0, &sol);
    println!(
        "3 bicycles: J = {:.10}, {} iterations, {:?}, projected gradient {:.1e}, worst violation {worst:.1e}, {active} active bounds",
        sol.cost, sol.iterations, sol.termination, sol.projected_gradient_norm
    );
    assert_eq!(sol.termination, OpenLoopTermination::Converged);
    assert!(worst <= 1e-7);
    assert!(
        active > 0,
        "no bound active: the sign condition is not exercised"
    );
}

#[test]
fn warm_start_is_projected_and_improved() {
    let b = Bicycles::new(3);
    let x0 = initial_state(&b, 0.05);
    let (m, nt) = (b.control_dim(), b.steps());
    // A warm start outside the box: it is projected first.
    let warm = vec![3.0; nt * m];
    let mut sweep = Sweep::new(nt, b.state_dim(), m);
    let mut projected = warm.clone();
    b.project(&mut projected[..m]).unwrap();
    let projected: Vec<f64> = (0..nt).flat_map(|_| projected[..m].to_vec()).collect();
    let start_cost = sweep.cost(&b, &x0, &projected).unwrap();
    let sol = open_loop_optimum(&b, &x0, Some(&warm), &OpenLoopSettings::default()).unwrap();
    assert!(sol.cost < start_cost);
    assert!(sol
        .controls
        .chunks_exact(m)
        .all(|u| u[0].abs() <= 0.5 && u[1].abs() <= 2.0));
    assert!(open_loop_optimum(&b, &x0, Some(&warm[1..]), &OpenLoopSettings::default()).is_err());
}

/// Three bicycles on a short grid and a state near their start: solves of a few
/// milliseconds whose starts end at different costs.
fn three_bicycles() -> (Bicycles<f64>, Vec<f64>) {
    let b = Bicycles {
        steps: 12,
        horizon: 1.0,
        ..Bicycles::new(3)
    };
    let x0 = initial_state(&b, 0.05);
    (b, x0)
}

/// The multi-start reference keeps the lowest of its starts' costs, names that start, and
/// its spread is the range of those costs; perturbed starts are reproducible from their
/// seed and lie in the box.
#[test]
fn best_of_starts_keeps_the_lowest_cost_and_reports_the_spread() {
    let (b, x0) = three_bicycles();
    let settings = OpenLoopSettings {
        max_iter: 300,
        ..OpenLoopSettings::default()
    };
    let dim = b.steps() * b.control_dim();
    // A deliberately poor start, stopped early, so that the costs differ.
    let poor = Start::Controls(vec![0.45; dim]);
    let short = OpenLoopSettings {
        max_iter: 2,
        ..settings
    };
    let starts = [
        Start::Zero,
        Start::Perturbed {
            scale: 0.3,
            seed: 7,
        },
        poor.clone(),
    ];
    let each: Vec<f64> = starts
        .iter()
        .map(|s| {
            let warm = s.controls(&b);
            open_loop_optimum(&b, &x0, warm.as_deref(), &settings)
                .unwrap()
                .cost
        })
        .collect();
    let multi = best_of_starts(&b, &x0, &starts, &settings).unwrap();
    assert_eq!(multi.costs, each);
    let min = each.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(multi.best.cost, min);
    assert_eq!(multi.costs[multi.best_start], min);
    let max = each.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    assert_eq!(multi.spread(), max - min);

    // A start stopped after 2 iterations loses to a converged one and shows in the spread.
    let early = best_of_starts(&b, &x0, &[poor], &short).unwrap();
    let both = best_of_starts(&b, &x0, &[Start::Zero], &settings).unwrap();
    assert!(early.best.cost > both.best.cost);

    // Perturbed starts: the same seed gives the same controls, another seed others, and
    // every coordinate is finite (the solve projects them onto the box).
    let p = |seed| Start::Perturbed { scale: 0.3, seed }.controls(&b).unwrap();
    assert_eq!(p(3), p(3));
    assert_ne!(p(3), p(4));
    assert!(p(3).iter().all(|x| x.is_finite()) && p(3).iter().any(|&x| x != 0.0));
    assert!(best_of_starts(&b, &x0, &[], &settings).is_err());
}

/// The screen runs every start `screen_iters` iterations and solves only the `keep`
/// lowest on, from where they stopped; the hops re-solve the best plus a perturbation
/// and keep a lower cost; with neither, it is `best_of_starts`. Each step is checked
/// against the same solves made one by one here.
#[test]
fn the_screen_keeps_the_lowest_and_the_hops_only_improve() {
    let (b, x0) = three_bicycles();
    let settings = OpenLoopSettings {
        max_iter: 400,
        ..OpenLoopSettings::default()
    };
    let starts: Vec<Start> = (0..5)
        .map(|k| Start::Perturbed {
            scale: 0.6,
            seed: 11 + k,
        })
        .collect();
    // Without a screen or hops (`best_of_starts`, checked against single solves above).
    let plain = best_of_starts(&b, &x0, &starts, &settings).unwrap();

    // The screen by hand: 3 iterations each, the 2 lowest solved on.
    let short = OpenLoopSettings {
        max_iter: 3,
        ..settings
    };
    let partial: Vec<OpenLoopSolution> = starts
        .iter()
        .map(|s| open_loop_optimum(&b, &x0, s.controls(&b).as_deref(), &short).unwrap())
        .collect();
    let mut order: Vec<usize> = (0..starts.len()).collect();
    order.sort_by(|&i, &j| partial[i].cost.total_cmp(&partial[j].cost));
    let mut expected: Vec<f64> = partial.iter().map(|p| p.cost).collect();
    for &i in &order[..2] {
        expected[i] = open_loop_optimum(&b, &x0, Some(&partial[i].controls), &settings)
            .unwrap()
            .cost;
    }
    let search = StartSearch {
        screen_iters: 3,
        keep: 2,
        hops: 0,
        ..StartSearch::NONE
    };
    let screened = best_of_starts_searched(&b, &x0, &starts, &settings, &search).unwrap();
    assert_eq!(screened.costs, expected);
    assert!(order[..2].contains(&screened.best_start));
    // The dropped starts are the ones that were higher at the screen.
    for &i in &order[2..] {
        assert_eq!(screened.costs[i], partial[i].cost);
        assert!(partial[i].cost >= partial[order[1]].cost);
    }

    // Hops: one more cost each, the best is the lowest of all, never above the
    // starts' best, reproducible from the seed and different with another.
    let hops = StartSearch {
        hops: 4,
        hop_scale: 0.5,
        seed: 5,
        ..StartSearch::NONE
    };
    let hopped = best_of_starts_searched(&b, &x0, &starts, &settings, &hops).unwrap();
    assert_eq!(hopped.costs.len(), starts.len() + 4);
    assert_eq!(hopped.costs[..starts.len()], plain.costs[..]);
    let min = hopped.costs.iter().copied().fold(f64::INFINITY, f64::min);
    assert_eq!(hopped.best.cost, min);
    assert_eq!(hopped.costs[hopped.best_start], min);
    assert!(hopped.best.cost <= plain.best.cost);
    // The first hop starts from the starts' best plus its perturbation.
    let step = perturbation(&b, 0.5, host_support::states::epoch_seed(5, 1));
    let u: Vec<f64> = plain
        .best
        .controls
        .iter()
        .zip(&step)
        .map(|(u, d)| u + d)
        .collect();
    let first = open_loop_optimum(&b, &x0, Some(&u), &settings).unwrap();
    assert_eq!(hopped.costs[starts.len()], first.cost);
    let again = best_of_starts_searched(&b, &x0, &starts, &settings, &hops).unwrap();
    assert_eq!(again, hopped);
    let other = StartSearch { seed: 6, ..hops };
    let moved = best_of_starts_searched(&b, &x0, &starts, &settings, &other).unwrap();
    assert_ne!(moved.costs[starts.len()..], hopped.costs[starts.len()..]);
    assert!(best_of_starts_searched(&b, &x0, &[], &settings, &hops).is_err());
}

use super::*;

fn record(index: usize, closed: f64, optimum: f64, converged: bool) -> StateRecord {
    StateRecord {
        index,
        closed_loop_cost: closed,
        optimal_cost: optimum,
        projected_gradient_norm: if converged { 1e-9 } else { 1e-3 },
        iterations: 10,
        converged,
        best_start: "controller".to_owned(),
        starts: 3,
        start_spread: 0.0,
        closed_loop_finite: closed.is_finite(),
    }
}

#[test]
fn failures_are_ratios_above_r_unconverged_and_non_finite_states() {
    let records = vec![
        record(0, 1.01, 1.0, true),          // passes at 1.02
        record(1, 1.03, 1.0, true),          // above R
        record(2, 1.0, 1.0, false),          // ratio 1 but the optimum did not converge
        record(3, f64::INFINITY, 1.0, true), // closed loop diverged
        record(4, 2.0, 0.0, true),           // optimum not positive
        record(5, 1.02, 1.0, true),          // exactly R passes
    ];
    let t = tally(&records, 1.02, 1e-3).unwrap();
    assert_eq!(
        (t.count, t.failures, t.unconverged, t.non_finite),
        (6, 4, 1, 2)
    );
    assert_eq!(t.epsilon, bound::clopper_pearson_upper(6, 4, 1e-3).unwrap());
    // The finite ratios: 1.01, 1.03, 1.0, 1.02.
    assert!(
        (t.mean_ratio - 4.06 / 4.0).abs() < 1e-15,
        "{}",
        t.mean_ratio
    );
    assert!((t.ratio_of_means - 4.06 / 4.0).abs() < 1e-15);
    assert_eq!(t.worst[0], (1, 1.03));
    assert_eq!(t.worst.len(), 4);
    // The same records at a looser R: only the three that cannot pass at any R fail.
    let loose = tally(&records, 10.0, 1e-3).unwrap();
    assert_eq!(loose.failures, 3);
}

#[test]
fn per_state_rows_read_back_exactly() {
    let r = StateRecord {
        index: 7,
        closed_loop_cost: 0.1 + 0.2,
        optimal_cost: std::f64::consts::PI,
        projected_gradient_norm: 9.87654321e-9,
        iterations: 1234,
        converged: true,
        best_start: "perturbed".to_owned(),
        starts: 3,
        start_spread: 1.1102230246251565e-16,
        closed_loop_finite: true,
    };
    let row = r.csv_row();
    assert_eq!(StateRecord::parse_row(row.trim_end()), Some(r));
    assert_eq!(PER_STATE_HEADER.split(',').count(), row.split(',').count());
    assert_eq!(StateRecord::parse_row("1,2,3"), None);
}

#[test]
fn the_statement_quotes_beta_epsilon_and_r() {
    let t = Tally {
        count: 1375,
        failures: 0,
        unconverged: 0,
        non_finite: 0,
        epsilon: bound::clopper_pearson_upper(1375, 0, 1e-6).unwrap(),
        mean_ratio: 1.005,
        ratio_of_means: 1.005,
        worst: vec![],
    };
    let s = statement("quadrotor", &t, 1.02, 1.0 - 0.999999);
    assert_eq!(
        s,
        "with confidence 1 − 1e-6, at least 99.00% of the initial states drawn from the initial distribution of the quadrotor have closed-loop cost ≤ 1.02 × the optimum (N = 1375, k = 0 failed, ε = 1.00%)"
    );
    assert_eq!(format_beta(0.05), "5e-2");
    assert_eq!(percent(1.0), "100.00%");
    assert_eq!(percent(0.0), "0%");
    assert_eq!(percent(0.00012), "1.20e-2%");
}

//! The bicycles at large N (docs/problems.md, "Multi-bicycle"): the tiled layout
//! (neighbours start at least 2r apart, reference speeds in the presets' range, the
//! presets' single circle unchanged, old records decode to one circle) and the
//! cell-list interaction sum (against the all-pairs sum, finite differences and
//! second-order autodiff).

use std::f64::consts::PI;

use controller_core::autodiff::{Dual, HyperDual};
use controller_core::check::{check_derivatives, Point, Tolerance};
use controller_core::models::{Bicycles, PairSum, ALL_PAIRS_MAX_COUNT};
use controller_core::record::{FromRecord, RecordedProblem};
use controller_core::{Problem, TrainingProblem};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Every pair of distinct bicycles' positions, by brute force.
fn min_distance(points: &[[f64; 2]]) -> f64 {
    let mut best = f64::INFINITY;
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            best = best.min(((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2)).sqrt());
        }
    }
    best
}

/// The counts the layout tests visit: every N up to 64 and the edges of the circle counts
/// beyond.
fn counts() -> Vec<usize> {
    let mut v: Vec<usize> = (1..=64).collect();
    v.extend([99, 100, 101, 199, 200, 201, 399, 400, 401, 500, 999, 1000]);
    v
}

#[test]
fn presets_keep_the_single_circle_swap() {
    for n in [1, 5, 20] {
        let b = Bicycles::<f64>::new(n);
        assert_eq!(b.circles, 1, "N = {n}");
        for i in 0..n {
            let lane = b.lane(i);
            let th = 2.0 * PI * i as f64 / n as f64;
            let tg = th + PI + PI / (4.0 * n as f64);
            // The formula of docs/problems.md (the model's libm and std's cos differ in
            // the last bit; the run outputs are compared bit for bit in the commit).
            for (a, e) in lane.start.iter().zip([2.0 * th.cos(), 2.0 * th.sin()]) {
                assert!((a - e).abs() < 1e-15, "N = {n}, {i}: {a} vs {e}");
            }
            for (a, e) in lane.goal.iter().zip([2.0 * tg.cos(), 2.0 * tg.sin()]) {
                assert!((a - e).abs() < 1e-15, "N = {n}, {i}: {a} vs {e}");
            }
        }
    }
    assert_eq!(Bicycles::<f64>::new(21).circles, 2);
    assert_eq!(Bicycles::<f64>::new(100).circles, 5);
    assert_eq!(Bicycles::<f64>::new(1000).circles, 50);
}

#[test]
fn neighbours_start_and_end_at_least_2r_apart_at_every_count() {
    let speed = |b: &Bicycles<f64>, i: usize| b.lane(i).speed;
    // The range of the reference speeds of the 5- and 20-bicycle presets.
    let presets: Vec<f64> = [5, 20]
        .iter()
        .flat_map(|&n| {
            let b = Bicycles::<f64>::new(n);
            (0..n).map(move |i| speed(&b, i))
        })
        .collect();
    let lo = presets.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = presets.iter().copied().fold(0.0, f64::max);
    assert!(lo > 0.99 && hi < 1.0, "preset speeds [{lo}, {hi}]");
    for n in counts() {
        let b = Bicycles::<f64>::new(n);
        let two_r = 2.0 * b.interaction_radius;
        let starts: Vec<[f64; 2]> = (0..n).map(|i| b.lane(i).start).collect();
        let goals: Vec<[f64; 2]> = (0..n).map(|i| b.lane(i).goal).collect();
        if n > 1 {
            assert!(min_distance(&starts) >= two_r, "N = {n}: starts");
            assert!(min_distance(&goals) >= two_r, "N = {n}: goals");
        }
        for i in 0..n {
            let v = speed(&b, i);
            // N = 1 … 4 keep their single circle and its slower chords (cos(π/(8N)) of
            // the 5-bicycle speed at most); every count from 5 on is in the presets'
            // range, to rounding.
            if n >= 5 {
                assert!(
                    v >= lo - 1e-12 && v <= hi + 1e-12,
                    "N = {n}, bicycle {i}: {v}"
                );
            }
        }
    }
}

#[test]
fn references_on_different_circles_never_come_within_2r() {
    for n in [21, 45, 100, 333] {
        let b = Bicycles::<f64>::new(n);
        // The circle of each bicycle: its reference stays in the disk of that circle.
        let centre = |i: usize| {
            let l = b.lane(i);
            [
                (l.start[0] + l.goal[0]) / 2.0,
                (l.start[1] + l.goal[1]) / 2.0,
            ]
        };
        for step in 0..=8 {
            let t = b.horizon * step as f64 / 8.0;
            let refs: Vec<[f64; 4]> = (0..n).map(|i| b.lane(i).reference(t, b.horizon)).collect();
            for i in 0..n {
                for j in i + 1..n {
                    let (ci, cj) = (centre(i), centre(j));
                    // Bicycles whose chords' midpoints are more than 2R apart are on
                    // different circles (a chord's midpoint is within R cos(π/(8n)) of
                    // its circle's centre).
                    if ((ci[0] - cj[0]).powi(2) + (ci[1] - cj[1]).powi(2)).sqrt() < 2.0 {
                        continue;
                    }
                    let d = ((refs[i][0] - refs[j][0]).powi(2) + (refs[i][1] - refs[j][1]).powi(2))
                        .sqrt();
                    assert!(
                        d >= 2.0 * b.interaction_radius - 1e-12,
                        "N = {n}, t = {t}: {i}, {j} at {d}"
                    );
                }
            }
        }
    }
}

#[test]
fn old_records_decode_to_one_circle_and_new_ones_keep_their_circles() {
    // A 5-bicycle record has the 12 constants it always had: blobs keep their bytes.
    let r5 = Bicycles::<f64>::new(5).to_record().unwrap();
    assert_eq!(r5.constants.len(), 12);
    assert_eq!(r5.get("circles"), None);
    // A record without `circles` (every blob written before it) is one circle, at any N.
    let mut old = Bicycles::<f64>::new(100);
    old.circles = 1;
    let r_old = old.to_record().unwrap();
    assert_eq!(r_old.get("circles"), None);
    let back = Bicycles::<f64>::from_record(&r_old).unwrap();
    assert_eq!(back.circles, 1);
    assert_eq!(back, old);
    // The tiled layout records its circles and reads them back.
    let new = Bicycles::<f64>::new(100);
    let r_new = new.to_record().unwrap();
    assert_eq!(r_new.get("circles"), Some(5.0));
    assert_eq!(Bicycles::<f64>::from_record(&r_new).unwrap(), new);
    // Out of the domain: refused with the constant's name.
    let mut bad = r_new.clone();
    assert!(bad.constants.set("circles", 0.0));
    let e = Bicycles::<f64>::from_record(&bad).unwrap_err();
    assert!(e.to_string().contains("circles"), "{e}");
}

/// A state of `n` bicycles at the layout's starts moved towards the centre of their circle
/// by a fraction `s` and jittered by `jitter`: clusters denser than the starts, pairs
/// across cell boundaries at every distance.
fn state(b: &Bicycles<f64>, rng: &mut ChaCha8Rng, s: f64, jitter: f64) -> Vec<f64> {
    let mut z = Vec::new();
    for i in 0..b.count {
        let r = b.lane(i).reference(s * b.horizon, b.horizon);
        z.extend([
            r[0] + jitter * rng.random_range(-1.0..1.0),
            r[1] + jitter * rng.random_range(-1.0..1.0),
            r[2] + rng.random_range(-0.5..0.5),
            r[3] + rng.random_range(-0.5..0.5),
        ]);
    }
    z
}

fn rel(a: f64, b: f64) -> f64 {
    (a - b).abs() / b.abs().max(1e-300)
}

/// Cells against all pairs: the sum to `tol` relative and the gradient to `tol` relative
/// to its largest entry.
fn cells_match_all_pairs(b: &Bicycles<f64>, z: &[f64], tol: f64) {
    let n = z.len();
    let (mut g_all, mut g_cells) = (vec![0.0; n], vec![0.0; n]);
    let all = b
        .interaction(z, PairSum::AllPairs, Some(&mut g_all))
        .unwrap();
    let cells = b
        .interaction(z, PairSum::Cells, Some(&mut g_cells))
        .unwrap();
    assert!(all > 0.0);
    assert!(rel(cells, all) <= tol, "N = {}: {cells} vs {all}", b.count);
    let scale = g_all.iter().fold(0.0f64, |m, x| m.max(x.abs()));
    for (c, a) in g_cells.iter().zip(&g_all) {
        assert!((c - a).abs() <= tol * scale, "N = {}: {c} vs {a}", b.count);
    }
}

#[test]
fn cell_list_matches_all_pairs_at_20_and_1000_bicycles() {
    let mut rng = ChaCha8Rng::seed_from_u64(26);
    for (n, s, jitter) in [
        (20, 0.0, 0.05),
        (20, 0.45, 0.3),
        (20, 0.5, 1.0),
        (20, 0.3, 3.0),
        (57, 0.5, 0.5),
        (1000, 0.0, 0.05),
        (1000, 0.4, 0.3),
        (1000, 0.5, 0.1),
    ] {
        let b = Bicycles::<f64>::new(n);
        let z = state(&b, &mut rng, s, jitter);
        cells_match_all_pairs(&b, &z, 1e-14);
    }
    // All bicycles in one small box: every pair within the cutoff, in one or four cells.
    let b = Bicycles::<f64>::new(20);
    let z: Vec<f64> = (0..80).map(|_| rng.random_range(-0.3..0.3)).collect();
    cells_match_all_pairs(&b, &z, 1e-14);
}

#[test]
fn cell_list_falls_back_to_all_pairs_outside_its_range() {
    let mut rng = ChaCha8Rng::seed_from_u64(27);
    let b = Bicycles::<f64>::new(40);
    let mut z = state(&b, &mut rng, 0.3, 0.5);
    // A bicycle far beyond the cell grid's range: the sum over all pairs, bit for bit.
    z[0] = 1e12;
    let all = b.interaction(&z, PairSum::AllPairs, None).unwrap();
    assert_eq!(b.interaction(&z, PairSum::Cells, None).unwrap(), all);
    // A NaN position: NaN, not a panic and not a silently dropped bicycle.
    z[0] = f64::NAN;
    assert!(b.interaction(&z, PairSum::Cells, None).unwrap().is_nan());
    // Wrong lengths are errors.
    assert!(b.interaction(&z[1..], PairSum::Cells, None).is_err());
    assert!(b
        .interaction(&z, PairSum::Cells, Some(&mut [0.0; 3]))
        .is_err());
}

#[test]
fn running_cost_uses_the_cell_list_beyond_the_all_pairs_count() {
    let mut rng = ChaCha8Rng::seed_from_u64(28);
    assert_eq!(
        Bicycles::<f64>::new(ALL_PAIRS_MAX_COUNT).pair_sum(),
        PairSum::AllPairs
    );
    let b = Bicycles::<f64>::new(ALL_PAIRS_MAX_COUNT + 1);
    assert_eq!(b.pair_sum(), PairSum::Cells);
    let z = state(&b, &mut rng, 0.5, 0.4);
    let u = vec![0.1; 2 * b.count];
    let t = 1.5;
    // L = ½‖u‖² + q Σ‖z_i − z_i^ref‖² + α_W Σ e_ij, the last from all pairs here.
    let mut tracking = 0.0;
    for i in 0..b.count {
        let r = b.lane(i).reference(t, b.horizon);
        tracking += (0..4).map(|k| (z[4 * i + k] - r[k]).powi(2)).sum::<f64>();
    }
    let all = b.interaction(&z, PairSum::AllPairs, None).unwrap();
    let expected = 0.5 * 0.01 * u.len() as f64 + tracking + all;
    let l = b.running_cost(t, &z, &u).unwrap();
    assert!(rel(l, expected) < 1e-14, "{l} vs {expected}");
    let mut g = vec![0.0; z.len()];
    let l2 = b.running_cost_with_grad_z(t, &z, &u, &mut g).unwrap();
    assert_eq!(l, l2);
}

#[test]
fn cell_list_derivatives_match_finite_differences() {
    let mut rng = ChaCha8Rng::seed_from_u64(29);
    for n in [40, 120] {
        let b = Bicycles::<f64>::new(n);
        assert_eq!(b.pair_sum(), PairSum::Cells);
        for s in [0.0, 0.5] {
            let z = state(&b, &mut rng, s, 0.2);
            let m = 2 * n;
            let unif = |rng: &mut ChaCha8Rng, k: usize| -> Vec<f64> {
                (0..k).map(|_| rng.random_range(-1.0..1.0)).collect()
            };
            let point = Point {
                t: 4.0 * s,
                u: (0..m)
                    .map(|j| if j % 2 == 0 { 0.3 } else { -1.0 } * rng.random_range(0.0..1.0))
                    .collect(),
                p: unif(&mut rng, 4 * n),
                lambda: unif(&mut rng, 4 * n),
                w: unif(&mut rng, m),
                z,
            };
            if let Err(e) = check_derivatives(&b, &point, &Tolerance::default()) {
                panic!("N = {n}: {e}");
            }
        }
    }
}

#[test]
fn cell_list_second_order_matches_all_pairs() {
    // The interaction over HyperDual numbers: value, two directional derivatives and the
    // mixed second derivative, cells against all pairs at N = 40.
    let mut rng = ChaCha8Rng::seed_from_u64(30);
    let b = Bicycles::<f64>::new(40);
    let z = state(&b, &mut rng, 0.5, 0.3);
    let v1: Vec<f64> = (0..z.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
    let v2: Vec<f64> = (0..z.len()).map(|_| rng.random_range(-1.0..1.0)).collect();
    let zh: Vec<HyperDual<f64>> = z
        .iter()
        .zip(v1.iter().zip(&v2))
        .map(|(&x, (&a, &c))| Dual {
            value: Dual {
                value: x,
                tangent: a,
            },
            tangent: Dual {
                value: c,
                tangent: 0.0,
            },
        })
        .collect();
    let bh = b.cast::<HyperDual<f64>>();
    let all = bh.interaction(&zh, PairSum::AllPairs, None).unwrap();
    let cells = bh.interaction(&zh, PairSum::Cells, None).unwrap();
    for (c, a) in [
        (cells.value.value, all.value.value),
        (cells.value.tangent, all.value.tangent),
        (cells.tangent.value, all.tangent.value),
        (cells.tangent.tangent, all.tangent.tangent),
    ] {
        assert!((c - a).abs() <= 1e-14 * a.abs().max(1.0), "{c} vs {a}");
    }
    // The second derivative is not zero: the test would see a missing pair's curvature.
    assert!(all.tangent.tangent.abs() > 1e-3);
}

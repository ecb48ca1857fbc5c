//! Compact weight blobs (f16, int8 with per-row scales) against the f32 blob they come
//! from: the closed-loop cost in the simulator (SIL) and the error of ∇_zφ.
//!
//! Every expected figure comes from the f32 blob's own run in this test; nothing here is
//! a number recorded from the code under test. The compact blobs are written from the f32
//! blob's weights by `host_trainer::export` (the code of `host-trainer export --blob`),
//! loaded by `firmware_sim::policy::LoadedBlob` (what `firmware-sim simulate` runs) and
//! simulated under the nominal scenario from the regression states.
//!
//! * [`compact_blobs_keep_the_f32_cost_on_the_regression_fixtures`] runs in every
//!   `cargo test` on the small committed fixtures (`tests/fixtures/regression/*_w16.blob`):
//!   f16 within [`F16_BOUND`] (the issue's 0.2 %) of the f32 cost on every state, int8
//!   within [`INT8_FIXTURE_BOUND`] (quadrotor) and [`INT8_BICYCLES_FIXTURE_BOUND`].
//! * [`sil_accuracy_table`] (a few seconds) prints the README's table for the trained
//!   4×128 blobs of `docs/perf/blobs/` and checks the issue's goals on them (f16 0.2 %,
//!   int8 1 %), the ∇_zφ errors the README quotes ([`F16_GRADIENT_BOUND`],
//!   [`INT8_GRADIENT_BOUND`], [`INT8_OVER_F16_GRADIENT`]) and the in-place controllers
//!   against the dequantized SIL runs ([`IN_PLACE_COST_BOUND`]);
//!   [`the_readme_quotes_the_compact_blob_bounds`] checks the README's quotes of them:
//!
//!   ```text
//!   cargo test --release -p e2e-tests --test compact_blobs -- --nocapture
//!   ```

use std::path::{Path, PathBuf};

use controller_core::blob::{Blob, ElementType};
use controller_core::Problem;
use firmware_sim::policy::LoadedBlob;
use firmware_sim::scenario::Scenario;
use firmware_sim::sim::{ClosedLoop, Policy, StepInfo};
use host_support::states::read_states;

/// Largest accepted |J_f16 / J_f32 − 1| on any state (the issue's goal).
const F16_BOUND: f64 = 2e-3;
/// Largest accepted |J_int8 / J_f32 − 1| on any state of the issue's trained 4×128
/// blobs (the issue's goal).
const INT8_BOUND: f64 = 1e-2;
/// The same for the small quadrotor w16 fixture (measured worst state: 1.83e-3), with
/// room for another libm, not for a change of the quantization: a wrong scale or a lost
/// row moves the cost by far more.
const INT8_FIXTURE_BOUND: f64 = 5e-3;
/// The same for the 5-bicycle w16 fixture: measured worst state 4.89e-2 (mean +1.48e-2)
/// since its retraining in issue 24 (1.16 times the optimum, where the fixture before it
/// was 4.6 times and lost 3.88e-3). The trained 16-wide bicycle networks lose 2-5 % on
/// their worst state in int8 at every budget tried (200-400 epochs, batch 16-32), against
/// 1 % for the trained 4×128 blob ([`INT8_BOUND`]); this bound is 1.5 times the
/// measured figure, a guard against a broken quantization, not a quality goal.
const INT8_BICYCLES_FIXTURE_BOUND: f64 = 7.5e-2;

/// Largest accepted |J_in-place / J_dequantized − 1| on any state: the compile-time
/// controllers that read f16 and int8 in place, in the target's arithmetic, against the
/// SIL run of the same blob with its weights dequantized at load (README: measured
/// 2.3e-8, the f32 pair's included). f16 is exact in both, so this is rounding, two
/// orders of magnitude under the quantization's own effect (f16 1.9e-5 on the
/// quadrotor). int8 has its own bound, [`INT8_IN_PLACE_COST_BOUND`].
const IN_PLACE_COST_BOUND: f64 = 1e-7;
/// The same for int8: its in-place products multiply int16 activations (each vector
/// quantized with one power of two, docs/embedding.md), so they differ from the
/// dequantized f32 run by that quantization, not only by rounding (README: measured
/// worst state 1e-2 before calibration).
const INT8_IN_PLACE_COST_BOUND: f64 = 1e-2;
/// Largest accepted ∇_zφ error ‖p_e − p_f32‖₂ / ‖p_f32‖₂ of f16 at any state, at t = 0
/// and along the f32 closed loop, on the trained 4×128 blobs (README: measured 3.8e-4 and
/// 6.7e-4; f16's relative rounding is 2⁻¹¹ ≈ 4.9e-4 per weight).
const F16_GRADIENT_BOUND: f64 = 1e-3;
/// The same for int8 (README: "about 1 %"; measured median 4.3e-3 and 1.4e-2, max
/// 9.2e-3 and 1.9e-2).
const INT8_GRADIENT_BOUND: f64 = 2.5e-2;
/// README: the int8 ∇_zφ error "is 10–30× that of f16" (medians along the loop:
/// measured 18× and 28×).
const INT8_OVER_F16_GRADIENT: (f64, f64) = (10.0, 30.0);

/// `n` with a comma every three digits, as the README writes byte counts.
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, c) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(c);
    }
    out
}

fn workspace() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// The blob with the same header and weights stored as `element` (`host-trainer export
/// --blob B --element E`).
fn convert(f32_blob: &[u8], element: ElementType) -> Vec<u8> {
    let (header, params) = host_trainer::export::read_blob(f32_blob).unwrap();
    host_trainer::export::write_blob(&header.with_element(element), &params).unwrap()
}

/// A controller of compile-time shape that reads its weights in place in their stored
/// element type, converting them in the kernels' load path as the target does
/// (`QuadrotorControllerF16`, `Bicycles5ControllerI8`, …), as a simulator policy. The
/// warm start is the previous control, as in `BlobPolicy`.
struct InPlace<'c, const N: usize, const M: usize> {
    #[allow(clippy::type_complexity)]
    control: Box<
        dyn Fn(
                f32,
                &[f32; N],
                &mut controller_core::WarmStart<f32, M>,
            )
                -> Result<controller_core::ControlOutput<f32, M>, controller_core::ControlError>
            + 'c,
    >,
    warm: controller_core::WarmStart<f32, M>,
}

impl<const N: usize, const M: usize> Policy for InPlace<'_, N, M> {
    fn state_dim(&self) -> usize {
        N
    }
    fn control_dim(&self) -> usize {
        M
    }
    fn reset(&mut self) {
        self.warm.reset();
    }
    fn control(&mut self, t: f64, z: &[f64], u: &mut [f64]) -> StepInfo {
        let z: [f32; N] = std::array::from_fn(|i| z[i] as f32);
        let out = (self.control)(t as f32, &z, &mut self.warm).unwrap();
        for (a, &b) in u.iter_mut().zip(&out.u) {
            *a = f64::from(b);
        }
        StepInfo {
            iterations: out.iterations,
            termination: out.termination,
            residual: f64::from(out.residual),
        }
    }
}

/// Closed-loop costs of `policy` from every state of `states`.
fn costs_of(
    policy: &mut dyn Policy,
    model: controller_core::ProblemModel<f64>,
    states: &Path,
) -> Vec<f64> {
    let set = read_states(states, model.state_dim()).unwrap();
    let lp = ClosedLoop::new(model, Scenario::Nominal).expect("the nominal scenario applies");
    set.iter()
        .enumerate()
        .map(|(i, z0)| lp.run(policy, i, z0).unwrap().1.cost)
        .collect()
}

/// The costs of the 4×128 blob `bytes` (aligned) under the in-place controller of its
/// element type.
fn in_place_costs(bytes: &[u8], states: &Path) -> Vec<f64> {
    use controller_core::controller::*;
    let blob = Blob::decode(bytes).unwrap();
    let model = controller_core::ProblemModel::<f64>::from_record(&blob.header().problem).unwrap();
    macro_rules! run {
        ($ty:ty, $n:literal, $m:literal) => {{
            let c = <$ty>::from_blob(bytes).unwrap();
            let mut p = InPlace::<$n, $m> {
                control: Box::new(move |t, z, w| c.control(t, z, w)),
                warm: controller_core::WarmStart::new(),
            };
            costs_of(&mut p, model, states)
        }};
    }
    let quad = matches!(model, controller_core::ProblemModel::Quadrotor(_));
    match (quad, model.state_dim(), blob.element()) {
        (true, _, ElementType::F32Le) => run!(QuadrotorController, 12, 4),
        (true, _, ElementType::F16Le) => run!(QuadrotorControllerF16, 12, 4),
        (true, _, ElementType::I8RowScaled) => run!(QuadrotorControllerI8, 12, 4),
        (false, 80, ElementType::F32Le) => run!(Bicycles20Controller, 80, 40),
        (false, 80, ElementType::F16Le) => run!(Bicycles20ControllerF16, 80, 40),
        (false, 80, ElementType::I8RowScaled) => run!(Bicycles20ControllerI8, 80, 40),
        (false, _, ElementType::F32Le) => run!(Bicycles5Controller, 20, 10),
        (false, _, ElementType::F16Le) => run!(Bicycles5ControllerF16, 20, 10),
        (false, _, ElementType::I8RowScaled) => run!(Bicycles5ControllerI8, 20, 10),
    }
}

/// One blob's closed loop from every state: the costs, and every (t, z) it visited.
struct Run {
    costs: Vec<f64>,
    points: Vec<(f64, Vec<f64>)>,
}

fn closed_loop(bytes: &[u8], states: &Path) -> Run {
    let blob = LoadedBlob::new(bytes.to_vec()).unwrap();
    let controller = blob.controller().unwrap();
    let model =
        controller_core::ProblemModel::<f64>::from_record(&controller.header().problem).unwrap();
    let set = read_states(states, model.state_dim()).unwrap();
    let lp = ClosedLoop::new(model, Scenario::Nominal).expect("the nominal scenario applies");
    let mut policy = blob.policy().unwrap();
    let mut run = Run {
        costs: Vec::new(),
        points: Vec::new(),
    };
    for (i, z0) in set.iter().enumerate() {
        let (traj, result) = lp.run(&mut policy, i, z0).unwrap();
        assert!(result.cost.is_finite(), "state {i}: cost {}", result.cost);
        run.costs.push(result.cost);
        // The states at which a control was computed (the last one has none).
        for (t, z) in traj
            .times
            .iter()
            .zip(&traj.states)
            .take(traj.controls.len())
        {
            run.points.push((*t, z.clone()));
        }
    }
    run
}

/// ‖p_e − p_f32‖₂ / ‖p_f32‖₂ of ∇_zφ at every point, the f32 blob's network against the
/// other's (both evaluated in f32, as the controller does).
fn gradient_errors(f32_blob: &[u8], other: &[u8], points: &[(f64, Vec<f64>)]) -> Vec<f64> {
    let (a, b) = (
        LoadedBlob::new(f32_blob.to_vec()).unwrap(),
        LoadedBlob::new(other.to_vec()).unwrap(),
    );
    let (ca, cb) = (a.controller().unwrap(), b.controller().unwrap());
    let (na, nb) = (ca.network(), cb.network());
    let shape = na.shape();
    let n = shape.input_dim - 1;
    let mut scratch =
        vec![0.0f32; controller_core::value_net::RuntimeValueNetwork::<f32>::scratch_len(&shape)];
    let (mut pa, mut pb) = (vec![0.0f32; n], vec![0.0f32; n]);
    points
        .iter()
        .map(|(t, z)| {
            let z: Vec<f32> = z.iter().map(|&x| x as f32).collect();
            na.value_gradient(*t as f32, &z, &mut pa, &mut scratch)
                .unwrap();
            nb.value_gradient(*t as f32, &z, &mut pb, &mut scratch)
                .unwrap();
            let diff: f64 = pa
                .iter()
                .zip(&pb)
                .map(|(&x, &y)| (f64::from(x) - f64::from(y)).powi(2))
                .sum();
            let norm: f64 = pa.iter().map(|&x| f64::from(x).powi(2)).sum();
            (diff / norm.max(f64::MIN_POSITIVE)).sqrt()
        })
        .collect()
}

/// One row of the table: cost and gradient error of `element` against f32.
struct Row {
    element: ElementType,
    blob_bytes: usize,
    mean_cost: f64,
    /// mean J_e / mean J_f32 − 1.
    mean_rel: f64,
    /// max over states of |J_e / J_f32 − 1|.
    max_state_rel: f64,
    /// ∇_zφ relative error at the initial states (t = 0): max.
    grad0_max: f64,
    /// Along the f32 closed-loop trajectories: median and max.
    grad_median: f64,
    grad_max: f64,
}

fn mean(v: &[f64]) -> f64 {
    v.iter().sum::<f64>() / v.len() as f64
}

fn median(v: &[f64]) -> f64 {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    let k = s.len() / 2;
    if s.len() % 2 == 1 {
        s[k]
    } else {
        0.5 * (s[k - 1] + s[k])
    }
}

fn max(v: &[f64]) -> f64 {
    v.iter().copied().fold(0.0, f64::max)
}

/// The largest |a_i / b_i − 1| over the states.
fn worst(a: &[f64], b: &[f64]) -> f64 {
    max(&a
        .iter()
        .zip(b)
        .map(|(x, y)| (x / y - 1.0).abs())
        .collect::<Vec<_>>())
}

/// The f32 blob at `blob` and its f16 and int8 conversions, on the states at `states`.
fn compare(blob: &Path, states: &Path) -> Vec<Row> {
    let f32_bytes = std::fs::read(blob).unwrap();
    assert_eq!(
        Blob::decode(&f32_bytes).unwrap().element(),
        ElementType::F32Le,
        "{}: the reference must be an f32 blob",
        blob.display()
    );
    let reference = closed_loop(&f32_bytes, states);
    let n_states = reference.costs.len();
    let initial: Vec<(f64, Vec<f64>)> = read_states(states, reference.points[0].1.len())
        .unwrap()
        .iter()
        .map(|z| (0.0, z.to_vec()))
        .collect();
    ElementType::ALL
        .iter()
        .map(|&element| {
            let bytes = convert(&f32_bytes, element);
            let decoded = Blob::decode(&bytes).unwrap();
            assert_eq!(decoded.element(), element);
            if element != ElementType::F32Le {
                // The comparison is with a blob whose weights really changed.
                let (a, b) = (Blob::decode(&f32_bytes).unwrap(), decoded);
                assert!(
                    a.weight_iter().zip(b.weight_iter()).any(|(x, y)| x != y),
                    "{element}: the weights did not change"
                );
            }
            let run = closed_loop(&bytes, states);
            assert_eq!(run.costs.len(), n_states);
            let rel: Vec<f64> = run
                .costs
                .iter()
                .zip(&reference.costs)
                .map(|(c, r)| (c / r - 1.0).abs())
                .collect();
            let grad = gradient_errors(&f32_bytes, &bytes, &reference.points);
            let grad0 = gradient_errors(&f32_bytes, &bytes, &initial);
            Row {
                element,
                blob_bytes: bytes.len(),
                mean_cost: mean(&run.costs),
                mean_rel: mean(&run.costs) / mean(&reference.costs) - 1.0,
                max_state_rel: max(&rel),
                grad0_max: max(&grad0),
                grad_median: median(&grad),
                grad_max: max(&grad),
            }
        })
        .collect()
}

fn check(name: &str, rows: &[Row], int8_bound: f64) {
    for r in rows {
        let bound = match r.element {
            ElementType::F32Le => 0.0,
            ElementType::F16Le => F16_BOUND,
            ElementType::I8RowScaled => int8_bound,
        };
        assert!(
            r.max_state_rel <= bound,
            "{name} {}: a state's cost is {:.3e} off the f32 blob's (bound {bound:e})",
            r.element,
            r.max_state_rel
        );
    }
}

fn print_table(name: &str, rows: &[Row]) {
    for r in rows {
        println!(
            "| {name} | {} | {} | {:.6} | {:+.2e} | {:.2e} | {:.2e} | {:.2e} | {:.2e} |",
            r.element,
            r.blob_bytes,
            r.mean_cost,
            r.mean_rel,
            r.max_state_rel,
            r.grad0_max,
            r.grad_median,
            r.grad_max
        );
    }
}

const HEADER: &str = "| problem | element | blob bytes | mean cost | mean cost / f32 − 1 | max state \\|J/J_f32 − 1\\| | ∇zφ error at t = 0, max | along the f32 loop, median | max |\n|---|---|---:|---:|---:|---:|---:|---:|---:|";

#[test]
fn compact_blobs_keep_the_f32_cost_on_the_regression_fixtures() {
    let dir = workspace().join("tests/fixtures/regression");
    for (name, blob, states, int8_bound) in [
        (
            "quadrotor_w16",
            "quadrotor_w16.blob",
            "quadrotor_states.csv",
            INT8_FIXTURE_BOUND,
        ),
        (
            "bicycles5_w16",
            "bicycles5_w16.blob",
            "bicycles5_states.csv",
            INT8_BICYCLES_FIXTURE_BOUND,
        ),
    ] {
        let rows = compare(&dir.join(blob), &dir.join(states));
        println!("{HEADER}");
        print_table(name, &rows);
        check(name, &rows, int8_bound);
    }
}

#[test]
fn sil_accuracy_table() {
    let blobs = workspace().join("docs/perf/blobs");
    let states = workspace().join("tests/fixtures/regression");
    println!("{HEADER}");
    let mut in_place = Vec::new();
    let readme = std::fs::read_to_string(workspace().join("README.md")).unwrap();
    for (name, readme_name, blob, states_file) in [
        (
            "quadrotor 4×128",
            "quadrotor",
            "quadrotor_4x128.blob",
            "quadrotor_states.csv",
        ),
        (
            "5 bicycles 4×128",
            "5 bicycles",
            "bicycles5_trained_4x128.blob",
            "bicycles5_states.csv",
        ),
    ] {
        let rows = compare(&blobs.join(blob), &states.join(states_file));
        print_table(name, &rows);
        // The README's table quotes the exported blobs' bytes (format version 2, what
        // `host-trainer export` writes) and the mean costs, both deterministic.
        for r in &rows {
            let element = match r.element {
                ElementType::F32Le => "f32",
                ElementType::F16Le => "f16",
                ElementType::I8RowScaled => "int8",
            };
            let quote = format!(
                "| {readme_name} | {element} | {} | {:.6} |",
                thousands(r.blob_bytes),
                r.mean_cost
            );
            assert!(
                readme.contains(&quote),
                "README.md's table should have `{quote}`"
            );
        }
        check(name, &rows, INT8_BOUND);
        check_gradient_errors(name, &rows);
        in_place.push((name, blob, states_file));
    }
    // The same blobs under the compile-time controllers that read f16 and int8 in place
    // (the target's arithmetic: int8 as s_i · Σ_j q_ij x_j, not Σ_j (s_i q_ij) x_j):
    // their cost against the f32 blob's, and against the dequantized SIL run above.
    println!("\n| problem | element | in-place mean cost vs f32 | worst state vs f32 | worst state vs dequantized SIL |\n|---|---|---:|---:|---:|");
    let (mut worst_in_place, mut worst_in_place_i8) = (0.0f64, 0.0f64);
    for (name, blob, states_file) in in_place {
        let f32_bytes = std::fs::read(blobs.join(blob)).unwrap();
        let states = states.join(states_file);
        let reference = closed_loop(&f32_bytes, &states).costs;
        for element in ElementType::ALL {
            let bytes = controller_core::blob::AlignedBytes::from(convert(&f32_bytes, element));
            let got = in_place_costs(&bytes, &states);
            let sil = closed_loop(&bytes, &states).costs;
            let (vs_f32, vs_sil) = (worst(&got, &reference), worst(&got, &sil));
            println!(
                "| {name} | {element} | {:+.2e} | {vs_f32:.2e} | {vs_sil:.2e} |",
                mean(&got) / mean(&reference) - 1.0
            );
            let bound = match element {
                ElementType::F32Le => 1e-6,
                ElementType::F16Le => F16_BOUND,
                ElementType::I8RowScaled => INT8_BOUND,
            };
            assert!(
                vs_f32 <= bound,
                "{name} {element} in place: {vs_f32:e} off f32"
            );
            let in_place_bound = match element {
                ElementType::I8RowScaled => INT8_IN_PLACE_COST_BOUND,
                _ => IN_PLACE_COST_BOUND,
            };
            assert!(
                vs_sil <= in_place_bound,
                "{name} {element} in place: {vs_sil:e} off the dequantized SIL run (bound {in_place_bound:e})"
            );
            match element {
                ElementType::I8RowScaled => worst_in_place_i8 = worst_in_place_i8.max(vs_sil),
                _ => worst_in_place = worst_in_place.max(vs_sil),
            }
        }
    }
    println!("in place against dequantized: worst state {worst_in_place:.2e} (bound {IN_PLACE_COST_BOUND:e}); int8 {worst_in_place_i8:.2e} (bound {INT8_IN_PLACE_COST_BOUND:e})");
}

/// Issue 28's accuracy measure for the 20-bicycle controller, in the arithmetic that
/// ships: the committed f32, f16 and int8 blobs of docs/perf/blobs (what the PIL and lean
/// images embed) under the compile-time controllers that read their weights in place, as
/// the target does (int8: int16 activations, exact i32 sums), from 30 held-out states
/// (`host-trainer sample --problem bicycles --bicycles 20 --count 30 --seed 515151`, a seed
/// no training run uses). f16 within [`F16_BOUND`] and int8 within [`INT8_BOUND`] of the
/// f32 controller's cost on every state; each within its bound of the dequantized SIL run
/// of the same blob. Their ∇_zφ errors along the f32 closed loop within the README's
/// bounds ([`check_gradient_errors`]), and as docs/embedding.md quotes them.
#[test]
fn twenty_bicycles_in_deployed_arithmetic_keep_the_f32_cost() {
    let blobs = workspace().join("docs/perf/blobs");
    let dir = tempfile::tempdir().unwrap();
    let states = dir.path().join("held_out.csv");
    let model =
        controller_core::ProblemModel::Bicycles(controller_core::models::Bicycles::<f64>::new(20));
    let n = model.state_dim();
    let (mut mean_z, mut std_z) = (vec![0.0; n], vec![0.0; n]);
    model.initial_mean(&mut mean_z).unwrap();
    model.initial_std(&mut std_z).unwrap();
    let set = host_support::states::sample_states(&mean_z, &std_z, 30, 515_151).unwrap();
    host_support::states::write_states(&states, &set).unwrap();
    let cost = |bytes: &[u8]| {
        let bytes = controller_core::blob::AlignedBytes::from(bytes.to_vec());
        (
            in_place_costs(&bytes, &states),
            closed_loop(&bytes, &states),
        )
    };
    let f32_bytes = std::fs::read(blobs.join("bicycles20_trained_4x128.blob")).unwrap();
    let (reference, reference_run) = cost(&f32_bytes);
    assert!(worst(&reference, &reference_run.costs) <= 1e-6);
    let initial: Vec<(f64, Vec<f64>)> = set.iter().map(|z| (0.0, z.to_vec())).collect();
    println!("| 20 bicycles | element | in-place mean cost | vs f32 (mean) | worst state vs f32 | worst state vs dequantized SIL | ∇zφ error at t = 0: max | along the loop: median | max |\n|---|---|---:|---:|---:|---:|---:|---:|---:|");
    let embedding = std::fs::read_to_string(workspace().join("docs/embedding.md")).unwrap();
    let mut rows = Vec::new();
    for (file, element, bound, sil_bound) in [
        (
            "bicycles20_trained_4x128_f16.blob",
            ElementType::F16Le,
            F16_BOUND,
            IN_PLACE_COST_BOUND,
        ),
        (
            "bicycles20_trained_4x128_i8.blob",
            ElementType::I8RowScaled,
            INT8_BOUND,
            INT8_IN_PLACE_COST_BOUND,
        ),
    ] {
        let bytes = std::fs::read(blobs.join(file)).unwrap();
        // The committed blob is the f32 blob converted, so the ∇zφ errors below are
        // those of the arithmetic the images ship.
        assert_eq!(
            bytes,
            convert(&f32_bytes, element),
            "{file} is not the conversion of the f32 blob"
        );
        let (got, sil) = cost(&bytes);
        let (vs_f32, vs_sil) = (worst(&got, &reference), worst(&got, &sil.costs));
        let grad = gradient_errors(&f32_bytes, &bytes, &reference_run.points);
        let grad0 = gradient_errors(&f32_bytes, &bytes, &initial);
        println!(
            "| 20 bicycles | {element} | {:.6} | {:+.2e} | {vs_f32:.2e} | {vs_sil:.2e} | {:.2e} | {:.2e} | {:.2e} |",
            mean(&got),
            mean(&got) / mean(&reference) - 1.0,
            max(&grad0),
            median(&grad),
            max(&grad),
        );
        assert!(
            vs_f32 <= bound,
            "{element}: {vs_f32:e} off f32 (bound {bound:e})"
        );
        assert!(
            vs_sil <= sil_bound,
            "{element}: {vs_sil:e} off its SIL run (bound {sil_bound:e})"
        );
        // docs/embedding.md's table quotes the largest error along the loop.
        let row_start = format!("| 20 bicycles | {element} | ");
        let row = embedding
            .lines()
            .find(|l| l.starts_with(&row_start))
            .unwrap_or_else(|| panic!("docs/embedding.md has no row `{row_start}…`"));
        let quote = format!("| {:.1e} |", max(&grad0).max(max(&grad)));
        assert!(
            row.contains(&quote),
            "docs/embedding.md's row `{row_start}…` should quote the ∇zφ error `{quote}`"
        );
        rows.push(Row {
            element,
            blob_bytes: bytes.len(),
            mean_cost: mean(&sil.costs),
            mean_rel: mean(&sil.costs) / mean(&reference_run.costs) - 1.0,
            max_state_rel: worst(&sil.costs, &reference_run.costs),
            grad0_max: max(&grad0),
            grad_median: median(&grad),
            grad_max: max(&grad),
        });
    }
    check_gradient_errors("20 bicycles 4×128", &rows);
    // And its prose the medians, maxima and their ratio.
    let prose = embedding.split_whitespace().collect::<Vec<_>>().join(" ");
    let (f16, int8) = (&rows[0], &rows[1]);
    let quote = format!(
        "f16 median {:.1e}, max {:.1e}; int8 median {:.1e}, max {:.1e} ({:.0}× f16's)",
        f16.grad_median,
        f16.grad_max,
        int8.grad_median,
        int8.grad_max,
        int8.grad_median / f16.grad_median
    );
    assert!(
        prose.contains(&quote),
        "docs/embedding.md should say `{quote}`"
    );
}

/// The trained blobs' ∇_zφ errors against the bounds README.md quotes: every point
/// (t = 0 and along the loop) within [`F16_GRADIENT_BOUND`] and [`INT8_GRADIENT_BOUND`],
/// and int8's median within [`INT8_OVER_F16_GRADIENT`] times f16's.
fn check_gradient_errors(name: &str, rows: &[Row]) {
    let row = |e| rows.iter().find(|r| r.element == e).unwrap();
    let (f16, int8) = (row(ElementType::F16Le), row(ElementType::I8RowScaled));
    for (r, bound) in [(f16, F16_GRADIENT_BOUND), (int8, INT8_GRADIENT_BOUND)] {
        let worst = r.grad0_max.max(r.grad_max);
        assert!(
            worst <= bound,
            "{name} {}: ∇zφ error {worst:e} over {bound:e}",
            r.element
        );
        // Not zero either: the weights were quantized.
        assert!(r.grad_median > 0.0, "{name} {}: no ∇zφ error", r.element);
    }
    let ratio = int8.grad_median / f16.grad_median;
    let (lo, hi) = INT8_OVER_F16_GRADIENT;
    assert!(
        (lo..=hi).contains(&ratio),
        "{name}: int8's ∇zφ error is {ratio:.1}× f16's, not {lo}–{hi}×"
    );
}

/// README.md quotes the bounds this file asserts.
#[test]
fn the_readme_quotes_the_compact_blob_bounds() {
    let readme = std::fs::read_to_string(workspace().join("README.md")).unwrap();
    // Line breaks are spaces.
    let readme = readme.split_whitespace().collect::<Vec<_>>().join(" ");
    for quote in [
        format!("within {IN_PLACE_COST_BOUND:e} relative on every state"),
        format!(
            "f16 ∇_zφ error at most {F16_GRADIENT_BOUND:e}, int8 at most {INT8_GRADIENT_BOUND:e}"
        ),
        format!(
            "is {}–{}× that of f16",
            INT8_OVER_F16_GRADIENT.0, INT8_OVER_F16_GRADIENT.1
        ),
        format!(
            "int8 within {} % on the quadrotor and {} % on the 5 bicycles",
            INT8_FIXTURE_BOUND * 100.0,
            INT8_BICYCLES_FIXTURE_BOUND * 100.0
        ),
    ] {
        assert!(readme.contains(&quote), "README.md should say `{quote}`");
    }
}

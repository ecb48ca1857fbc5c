//! End to end: train a small quadrotor controller, export it, load the blob into the
//! f32 controller, simulate it, and compare with the trainer's own evaluation.

use std::path::Path;

use controller_core::models::ProblemModel;
use controller_core::Problem;
use firmware_sim::cli::{ScenarioArgs, ScenarioKind, SimulateArgs};
use firmware_sim::commands::simulate;
use host_support::states::{read_states, write_states};
use host_trainer::commands::evaluate_costs;
use host_trainer::config::{ProblemConfig, SchedulerConfig, TrainConfig};
use host_trainer::export::{load_weights_json, save_blob};

/// Trains `config` into `out`, as `train` does (through the library, no argv).
fn train(out: &Path, config: &TrainConfig) {
    host_trainer::commands::train_into(config, out, false, true).unwrap();
}

fn scenario(kind: ScenarioKind) -> ScenarioArgs {
    ScenarioArgs {
        scenario: kind,
        ..ScenarioArgs::default()
    }
}

/// A small quadrotor run: 12 epochs of a 16-wide, 3-deep network.
fn small_quadrotor() -> TrainConfig {
    let mut c = TrainConfig::preset(ProblemConfig::default_quadrotor())
        .with_epochs(12)
        .with_seed(3);
    c.network.width = 16;
    c.network.depth = 3;
    c.training.batch = 16;
    c.training.val_size = 8;
    c.training.lr = 0.01;
    c.validate().unwrap()
}

#[test]
fn train_export_simulate_beats_the_untrained_controller_and_matches_eval() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    train(&run, &small_quadrotor());
    for f in [
        "metrics.csv",
        "summary.json",
        "weights.json",
        "controller.blob",
        "figures/loss.png",
    ] {
        assert!(run.join(f).is_file(), "{f} missing");
    }
    let (header, params) = load_weights_json(&run.join("weights.json")).unwrap();
    let Ok(ProblemModel::Quadrotor(_)) = ProblemModel::<f64>::from_record(&header.problem) else {
        panic!("not a quadrotor")
    };

    // The same states for everything: drawn from the problem's distribution.
    let states_path = dir.path().join("states.csv");
    let model = controller_core::ProblemModel::<f64>::from_record(&header.problem).unwrap();
    let (mut mean, mut std) = (vec![0.0; 12], vec![0.0; 12]);
    model.initial_mean(&mut mean).unwrap();
    model.initial_std(&mut std).unwrap();
    let states = host_support::states::sample_states(&mean, &std, 6, 99).unwrap();
    write_states(&states_path, &states).unwrap();
    let states = read_states(&states_path, 12).unwrap();

    let sim = |blob: &Path, out: &Path| {
        simulate(&SimulateArgs {
            blob: blob.to_path_buf(),
            states: Some(states_path.clone()),
            samples: None,
            seed: 0,
            scenario: scenario(ScenarioKind::Nominal),
            solver: host_support::args::SolverMethod::Gradient,
            out: out.to_path_buf(),
            quiet: true,
        })
        .unwrap()
    };
    let trained = sim(&run.join("controller.blob"), &dir.path().join("sim"));

    // The untrained controller: the initial parameters of the same seed, exported alike.
    let shape = header.network;
    let init =
        host_trainer::engine::initial_parameters(shape, 3, host_trainer::engine::InitConfig::PAPER)
            .unwrap();
    let untrained_blob = dir.path().join("untrained.blob");
    save_blob(&untrained_blob, &header, &init).unwrap();
    let untrained = sim(&untrained_blob, &dir.path().join("sim0"));
    assert!(
        trained.cost.mean < untrained.cost.mean,
        "training did not help: {} vs {}",
        trained.cost.mean,
        untrained.cost.mean
    );

    // SIL nominal (f32 controller) against the trainer's f64 evaluation, per state.
    let eval = evaluate_costs(
        &header,
        &params,
        &states,
        header.solver,
        controller_core::fixed_point::Method::Gradient,
    )
    .unwrap();
    let per_state = std::fs::read_to_string(dir.path().join("sim/per_state.csv")).unwrap();
    let sil: Vec<f64> = per_state
        .lines()
        .skip(1)
        .map(|l| l.split(',').nth(1).unwrap().parse().unwrap())
        .collect();
    assert_eq!(sil.len(), eval.len());
    for (i, (a, b)) in sil.iter().zip(&eval).enumerate() {
        let rel = (a - b).abs() / b.abs();
        assert!(
            rel <= 1e-3,
            "state {i}: SIL cost {a} vs eval {b} (relative {rel:.2e})"
        );
    }

    // A perturbed scenario runs on the same blob and reports finite figures.
    let rk4 = simulate(&SimulateArgs {
        blob: run.join("controller.blob"),
        states: Some(states_path.clone()),
        samples: None,
        seed: 0,
        scenario: scenario(ScenarioKind::Rk4),
        solver: host_support::args::SolverMethod::Gradient,
        out: dir.path().join("rk4"),
        quiet: true,
    })
    .unwrap();
    assert_eq!(rk4.finite_trajectories, 6);
    assert!(dir.path().join("sim/figures/quadrotor.png").is_file());
}

#[test]
fn resumed_training_ends_with_the_same_weights() {
    let dir = tempfile::tempdir().unwrap();
    let config = |epochs: u64| -> TrainConfig {
        let mut problem = ProblemConfig::default_bicycles(2);
        if let ProblemConfig::Bicycles(b) = &mut problem {
            b.nt = 12;
        }
        // A schedule that does not depend on the run's length, so that the run can be
        // extended; fresh states every epoch, so that their seeds must resume too.
        let mut c = TrainConfig::preset(problem)
            .with_epochs(epochs)
            .with_seed(11)
            .with_scheduler(SchedulerConfig::plateau_default())
            .with_validation(4, 1);
        c.network.width = 8;
        c.network.depth = 2;
        c.training.batch = 6;
        c.training.checkpoint_every = 2;
        c.training.resample = true;
        c.validate().unwrap()
    };
    let straight = dir.path().join("straight");
    train(&straight, &config(5));
    let resumed = dir.path().join("resumed");
    train(&resumed, &config(2));
    // Continue the 2-epoch run to 5 epochs from its checkpoint.
    host_trainer::commands::train_into(&config(5), &resumed, true, true).unwrap();
    let a = std::fs::read(straight.join("weights.json")).unwrap();
    let b = std::fs::read(resumed.join("weights.json")).unwrap();
    assert!(a == b, "resumed weights differ from the uninterrupted run");
    let ma = std::fs::read_to_string(straight.join("metrics.csv")).unwrap();
    let mb = std::fs::read_to_string(resumed.join("metrics.csv")).unwrap();
    // Same losses epoch by epoch (the wall-time column differs).
    let losses = |m: &str| -> Vec<String> {
        m.lines()
            .map(|l| l.split(',').take(4).collect::<Vec<_>>().join(","))
            .collect()
    };
    assert_eq!(losses(&ma), losses(&mb));
}

/// The bicycles' preset initialisation (w = 0, A scaled by 0.1) exists because the
/// paper's (w = 1) puts the initial controls on their bounds, where no gradient passes
/// the projection. Both untrained 128-unit networks are exported and simulated.
#[test]
fn bicycle_preset_initialisation_starts_inside_the_bounds() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = TrainConfig::preset(ProblemConfig::default_bicycles(5)).with_epochs(1);
    config.training.batch = 2;
    config.training.val_size = 2;
    train(&run, &config);
    let (header, _) = load_weights_json(&run.join("weights.json")).unwrap();
    let simulate_init = |init: host_trainer::engine::InitConfig, name: &str| {
        let params = host_trainer::engine::initial_parameters(header.network, 0, init).unwrap();
        let blob = dir.path().join(format!("{name}.blob"));
        save_blob(&blob, &header, &params).unwrap();
        simulate(&SimulateArgs {
            blob,
            states: None,
            samples: Some(4),
            seed: 0,
            scenario: scenario(ScenarioKind::Nominal),
            solver: host_support::args::SolverMethod::Gradient,
            out: dir.path().join(name),
            quiet: true,
        })
        .unwrap()
    };
    let paper = simulate_init(host_trainer::engine::InitConfig::PAPER, "paper");
    let small = simulate_init(host_trainer::engine::InitConfig::SMALL_GRADIENT, "small");
    assert!(
        paper.active_bound_share > 0.9,
        "paper init: bounds active in {} of the steps",
        paper.active_bound_share
    );
    assert!(
        small.active_bound_share < 0.1,
        "small-gradient init: bounds active in {} of the steps",
        small.active_bound_share
    );
    assert!(
        small.cost.mean * 10.0 < paper.cost.mean,
        "costs {} (small) vs {} (paper)",
        small.cost.mean,
        paper.cost.mean
    );
}

/// `train --element f16`: controller.blob holds f16 weights (the f64 weights of
/// weights.json rounded to f16), weights.json keeps the f64 weights, the element is
/// recorded in summary.json, and the blob simulates.
#[test]
fn train_with_element_f16_writes_an_f16_controller_blob() {
    use controller_core::blob::{Blob, ElementType};
    use host_trainer::config::BlobElement;

    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = small_quadrotor().with_element(BlobElement::F16);
    config.training.epochs = 2;
    train(&run, &config);
    let bytes = std::fs::read(run.join("controller.blob")).unwrap();
    let blob = Blob::decode(&bytes).unwrap();
    assert_eq!(blob.element(), ElementType::F16Le);
    let (header, params) = load_weights_json(&run.join("weights.json")).unwrap();
    assert_eq!(header.payload.element, ElementType::F32Le);
    assert_eq!(
        blob.header(),
        &header.clone().with_element(ElementType::F16Le)
    );
    let expected =
        host_trainer::export::write_blob(&header.with_element(ElementType::F16Le), &params)
            .unwrap();
    assert_eq!(bytes, expected, "the blob is weights.json exported as f16");
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).unwrap()).unwrap();
    assert_eq!(summary["config"]["training"]["element"], "f16");
    let out = dir.path().join("sil");
    let report = simulate(&SimulateArgs {
        blob: run.join("controller.blob"),
        states: None,
        samples: Some(2),
        seed: 0,
        scenario: scenario(ScenarioKind::Nominal),
        solver: host_support::args::SolverMethod::Gradient,
        out,
        quiet: true,
    })
    .unwrap();
    assert_eq!(report.cost.non_finite, 0);
}

/// Issue 26's smoke run: 1000 bicycles (n = 4000, m = 2000, 50 circles, the cell-list
/// interaction) train for one epoch of a small batch, the first training loss is finite
/// and of the size the layout gives, and the blob's record holds the layout.
#[test]
fn a_thousand_bicycles_train_for_one_epoch() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    let mut config = TrainConfig::preset(ProblemConfig::default_bicycles(1000)).with_epochs(1);
    config.training.batch = 2;
    config.training.val_size = 2;
    config.training.val_every = 1;
    train(&run, &config);
    let (header, _) = load_weights_json(&run.join("weights.json")).unwrap();
    assert_eq!(header.state_dim, 4000);
    assert_eq!(header.problem.get("circles"), Some(50.0));
    // The preset shares one network over the 50 circles of 20: one circle's 80 states
    // and the time.
    assert!(config.network.shared);
    assert_eq!(header.network.input_dim, 81);
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).unwrap();
    let row = metrics.lines().nth(1).expect("one epoch row");
    let train_loss: f64 = row.split(',').nth(1).unwrap().parse().unwrap();
    // About 6.3 per bicycle at the start on the tiled layout (a first loss of 6,262 at
    // batch 20, docs/RESULTS.md 4.1); a blown-up or empty interaction sum would be far
    // off.
    assert!(
        train_loss.is_finite() && train_loss > 1000.0 && train_loss < 10_000.0,
        "first training loss {train_loss}"
    );
}

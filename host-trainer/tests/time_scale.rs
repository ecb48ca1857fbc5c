//! `--time-scale`: training on (z, c·t) writes weights that take t as it is, resumes to
//! the same bits, and is a different optimisation than c = 1.

use host_trainer::config::problem::ProblemConfig;
use host_trainer::config::{SchedulerConfig, TrainConfig};
use host_trainer::engine::Engine;
use host_trainer::training::{train, Setup};

fn config(time_scale: f64) -> TrainConfig {
    let mut c = TrainConfig::preset(ProblemConfig::default_bicycles(2))
        .with_epochs(4)
        .with_seed(3)
        .with_validation(6, 1)
        .with_threads(1)
        .with_scheduler(SchedulerConfig::Constant);
    c.network.width = 8;
    c.network.depth = 2;
    c.training.batch = 6;
    c.network.time_scale = time_scale;
    if let ProblemConfig::Bicycles(b) = &mut c.problem {
        b.nt = 10;
    }
    c.validate().unwrap()
}

#[test]
fn the_written_weights_reproduce_the_validation_loss_on_unscaled_time() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(0.25);
    let out = train(&cfg, dir.path(), None, true).unwrap();
    // A run one epoch longer validates, at its last epoch, the network the 4-epoch run
    // wrote (validation comes before that epoch's update; the rate is constant).
    let mut cfg5 = cfg.clone();
    cfg5.training.epochs = 5;
    let dir5 = tempfile::tempdir().unwrap();
    let recorded = train(&cfg5, dir5.path(), None, true)
        .unwrap()
        .metrics
        .last()
        .unwrap()
        .val_loss;
    // The exported parameters, evaluated by an engine that knows nothing of c, give the
    // validation loss the run recorded with c inside.
    let setup = Setup::new(&cfg).unwrap();
    let engine = Engine::new(
        &setup.model,
        setup.shape,
        &out.params,
        setup.engine_config(setup.mode),
    )
    .unwrap();
    let loss = engine.loss_only(out.validation.as_flat()).unwrap().loss;
    assert!(
        (loss - recorded).abs() <= 1e-12 * recorded.abs(),
        "{loss} vs {recorded}"
    );
    // And c changes the training: not the same weights as c = 1.
    let dir1 = tempfile::tempdir().unwrap();
    let out1 = train(&config(1.0), dir1.path(), None, true).unwrap();
    assert_ne!(out.params, out1.params);
}

#[test]
fn a_resumed_time_scaled_run_ends_with_the_same_bits() {
    let full = tempfile::tempdir().unwrap();
    let cfg = config(4.0);
    let whole = train(&cfg, full.path(), None, true).unwrap();
    let part = tempfile::tempdir().unwrap();
    let mut short = cfg.clone();
    short.training.epochs = 2;
    short.training.checkpoint_every = 1;
    train(&short, part.path(), None, true).unwrap();
    let ckpt = host_trainer::checkpoint::Checkpoint::<TrainConfig>::load(part.path()).unwrap();
    let mut long = cfg.clone();
    long.training.checkpoint_every = 1;
    let resumed = train(&long, part.path(), Some(ckpt), true).unwrap();
    let bits = |p: &[f64]| p.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
    assert_eq!(bits(&resumed.params), bits(&whole.params));
}

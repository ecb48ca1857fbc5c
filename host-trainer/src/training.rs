//! The training run: epochs of Adam on the engine's loss and gradient, with metrics,
//! checkpoints, resume, and the exports at the end.
//!
//! One epoch is one pass over the training set (one batch, so one Adam step, as in the
//! paper): the paper's fixed set, or with `resample` a fresh draw seeded by the run's
//! seed and the epoch. In this order, which is PyTorch's:
//!
//! 1. loss and gradient at the current parameters (the configured gradient mode);
//! 2. every `val_every` epochs and at the last, the validation loss at the same
//!    parameters (reporting only; NaN in the other rows);
//! 3. every `cosine_every` epochs, the cosine between the jfb and implicit gradients;
//! 4. one Adam step, then one schedule step on the training loss;
//! 5. `metrics.csv` rewritten, and every `checkpoint_every` epochs a checkpoint.
//!
//! Everything that determines the numbers is in the checkpoint (parameters, Adam
//! moments and step, schedule state), and the training and validation sets are
//! regenerated from their seeds, so a resumed run ends with the same weights, bit for
//! bit, as an uninterrupted one.

use std::path::Path;
use std::time::Instant;

use controller_core::blob::{BlobHeader, GradientMode as BlobMode, Provenance};
use controller_core::fixed_point::{FixedPointSettings, Method};
use controller_core::{NetworkShape, Problem};
use host_support::problems::HostProblem;

use crate::checkpoint::{Checkpoint, Counters as RunCounters, CHECKPOINT_FORMAT_VERSION};
use crate::config::{GradMode, TrainConfig};

use crate::engine::{cosine, initial_parameters, Engine, EngineConfig, GradientMode};
use crate::error::Error;
use crate::export;
use crate::loss_figure;
use crate::metrics::{self, EpochMetrics, OutputPaths, Summary};
use crate::network::TimeScale;
use crate::progress::EpochProgress;
use host_support::alloc_counter;
use host_support::atomic::ensure_dir;
use host_support::states::{epoch_seed, StateSet};

/// Everything derived from a [`TrainConfig`] that the engine needs.
#[derive(Clone, Debug)]
pub struct Setup {
    /// The problem model (controller-core's for a built-in problem).
    pub model: HostProblem<f64>,
    /// The network shape.
    pub shape: NetworkShape,
    /// The fixed-point settings.
    pub fixed_point: FixedPointSettings<f64>,
    /// The gradient mode of the run.
    pub mode: GradientMode,
    /// The iteration of the control solves.
    pub method: Method,
    /// Samples per parallel chunk.
    pub chunk_size: usize,
    /// The value-function penalties of the run's gradient.
    pub penalties: crate::engine::Penalties,
    /// λ of the damped implicit gradient (0: exact).
    pub damping: f64,
    /// The arithmetic of the network passes' products.
    pub precision: crate::network::Precision,
}

impl Setup {
    /// Resolves `config` into the engine's types.
    pub fn new(config: &TrainConfig) -> Result<Self, Error> {
        let model = config.problem.to_model();
        let n = model.state_dim();
        let shape = NetworkShape {
            input_dim: n + 1,
            width: config.network.width,
            depth: config.network.depth,
            rank: config.network.rank,
        };
        shape
            .validate()
            .map_err(|e| Error::usage(format!("the network shape is not usable: {e}")))?;
        let fixed_point = FixedPointSettings {
            step_size: config.solver.alpha,
            tol: config.solver.tol,
            max_iter: u32::try_from(config.solver.max_iter)
                .map_err(|_| Error::usage("--max-iter is too large"))?,
            max_halvings: 20,
        };
        // The blob written at the end must load: refuse a run whose closed loop (nt
        // steps at the per-step work bound) is beyond the limit now, not after training.
        let step = controller_core::limits::StepDimensions {
            network: shape,
            state_dim: u32::try_from(n).map_err(|_| Error::usage("the state is too large"))?,
            control_dim: u32::try_from(model.control_dim())
                .map_err(|_| Error::usage("the control is too large"))?,
            max_iter: fixed_point.max_iter,
            max_halvings: fixed_point.max_halvings,
        };
        let bound = controller_core::limits::work_bound(step)
            .ok_or_else(|| Error::usage("the network shape has no work bound"))?;
        controller_core::limits::check_run(&bound, model.steps()).map_err(|e| {
            Error::usage(format!(
                "{e}: lower --max-iter or --nt (the controller's work per closed-loop run is \
                 nt × (network + max_iter solver iterations))"
            ))
        })?;
        Ok(Self {
            model,
            shape,
            fixed_point,
            mode: engine_mode(config.gradient.mode, config.gradient.unroll_k),
            method: config.solver.method,
            chunk_size: config.training.chunk_size,
            penalties: config.gradient.penalties(),
            damping: config.gradient.damping,
            precision: config.gradient.precision,
        })
    }

    /// The engine settings for `mode`.
    pub fn engine_config(&self, mode: GradientMode) -> EngineConfig {
        EngineConfig {
            chunk_size: self.chunk_size,
            method: self.method,
            penalties: self.penalties,
            damping: if mode == self.mode { self.damping } else { 0.0 },
            precision: self.precision,
            ..EngineConfig::new(mode, self.fixed_point)
        }
    }

    /// The blob header for trained `params`.
    pub fn header(&self, seed: u64, epochs: u64, final_loss: f64) -> Result<BlobHeader, Error> {
        let provenance = Provenance {
            seed,
            epochs: u32::try_from(epochs).unwrap_or(u32::MAX),
            mode: blob_mode(self.mode),
            final_loss: if final_loss.is_finite() {
                final_loss
            } else {
                f64::MAX
            },
        };
        BlobHeader::new(self.model.clone(), self.shape, self.fixed_point, provenance)
            .map_err(|e| Error::runtime(format!("cannot describe the trained controller: {e}")))
    }
}

/// The engine's mode for the command line's.
pub fn engine_mode(mode: GradMode, unroll_k: Option<usize>) -> GradientMode {
    match mode {
        GradMode::Jfb => GradientMode::Jfb,
        GradMode::JfbDiag => GradientMode::JfbDiagonal,
        GradMode::Implicit => GradientMode::Implicit,
        GradMode::Unrolled => GradientMode::Unrolled {
            iterations: unroll_k.map_or(crate::config::DEFAULT_UNROLL_K as u32, |k| k as u32),
        },
        GradMode::JfbK => GradientMode::JfbSteps {
            steps: unroll_k.map_or(crate::config::DEFAULT_JFB_STEPS as u32, |k| k as u32),
        },
    }
}

/// The blob's provenance mode for the engine's.
pub fn blob_mode(mode: GradientMode) -> BlobMode {
    match mode {
        GradientMode::Jfb => BlobMode::Jfb,
        GradientMode::JfbDiagonal => BlobMode::JfbDiagonal,
        GradientMode::Implicit => BlobMode::Implicit,
        GradientMode::Unrolled { iterations } => BlobMode::Unrolled { k: iterations },
        GradientMode::JfbSteps { steps } => BlobMode::JfbSteps { k: steps },
    }
}

/// What a finished run produced.
#[derive(Clone, Debug)]
pub struct TrainOutcome {
    /// The trained parameters.
    pub params: Vec<f64>,
    /// One row per epoch (including resumed ones).
    pub metrics: Vec<EpochMetrics>,
    /// Where the outputs are.
    pub outputs: OutputPaths,
    /// The validation set (for follow-up evaluations on the same states).
    pub validation: StateSet,
}

/// The last epoch done before this run starts (0 for a fresh run).
fn start_after(resume: &Option<Checkpoint<TrainConfig>>) -> u64 {
    resume.as_ref().map_or(0, |c| c.epoch)
}

fn engine_err(e: impl std::fmt::Display) -> Error {
    Error::runtime(format!("training failed: {e}"))
}

/// The supervised start's samples ([`crate::supervised`]): solves the open-loop problems
/// and reports on stderr (unless `quiet`).
fn supervised_samples(
    config: &TrainConfig,
    setup: &Setup,
    sup: &crate::supervised::SupervisedConfig,
    quiet: bool,
) -> Result<crate::supervised::CostateSamples, Error> {
    let clock = Instant::now();
    let initial = config
        .problem
        .sample(sup.states, epoch_seed(config.training.seed, 0))?;
    if !quiet {
        eprintln!(
            "supervised start: solving {} open-loop problems (tolerance {:e}) ...",
            sup.states, sup.tol
        );
    }
    let (samples, report) =
        crate::supervised::costate_samples(&setup.model, initial.as_flat(), sup)
            .map_err(engine_err)?;
    if !quiet {
        eprintln!(
            "supervised start: mean open-loop cost {:.6} ({} of {} at the iteration cap, largest projected gradient {:.1e}) in {:.1} s",
            report.mean_cost,
            report.unconverged,
            sup.states,
            report.worst_gradient,
            clock.elapsed().as_secs_f64()
        );
    }
    Ok(samples)
}

/// The supervised fit of a fresh run: θ fitted to the samples' costates, reported on
/// stderr (unless `quiet`).
fn supervised_fit(
    config: &TrainConfig,
    setup: &Setup,
    time_scale: &TimeScale,
    sup: &crate::supervised::SupervisedConfig,
    samples: &crate::supervised::CostateSamples,
    params: &mut [f64],
    quiet: bool,
) -> Result<(), Error> {
    let clock = Instant::now();
    let fit = crate::supervised::fit(
        setup.shape,
        setup.precision,
        time_scale,
        params,
        samples,
        sup,
        config.training.seed,
    )
    .map_err(engine_err)?;
    if !quiet {
        eprintln!(
            "supervised start: costate fit over {} samples: error {:.4e} -> {:.4e} (mean |lambda|^2 {:.4e}) in {} steps ({:.1} s)",
            samples.len(),
            fit.first_loss,
            fit.final_loss,
            fit.target_scale,
            sup.steps,
            clock.elapsed().as_secs_f64()
        );
    }
    Ok(())
}

/// Runs (or, with `resume`, continues) a training run into `out`.
pub fn train(
    config: &TrainConfig,
    out: &Path,
    resume: Option<Checkpoint<TrainConfig>>,
    quiet: bool,
) -> Result<TrainOutcome, Error> {
    let setup = Setup::new(config)?;
    let t = &config.training;
    ensure_dir(out)?;
    ensure_dir(&out.join(metrics::FIGURES_DIR))?;
    let train_set = config.problem.sample(t.batch, t.seed)?;
    let val_set = config.problem.sample(t.val_size, t.val_seed)?;

    let resumed_from = resume.as_ref().map(|c| c.epoch);
    // θ is what Adam updates and the checkpoint stores; the network runs at R_c θ.
    let time_scale = TimeScale::new(setup.shape, config.network.time_scale);
    let mut fitted = false;
    // The open-loop samples: for the fit of a fresh run, and for the guidance term of
    // any run whose guidance has epochs left (a resumed one solves them again: they are
    // a function of the seed).
    let guided = t
        .supervised
        .as_ref()
        .filter(|s| (start_after(&resume) + 1..=t.epochs).any(|e| s.guide_weight(e) != 0.0));
    let clock = Instant::now();
    let samples = match &t.supervised {
        Some(sup) if resume.is_none() || guided.is_some() => {
            Some(supervised_samples(config, &setup, sup, quiet)?)
        }
        _ => None,
    };
    let (mut params, mut adam, mut schedule, mut rows, mut totals) = match resume {
        Some(c) => (c.params, c.adam, c.schedule, c.metrics, c.counters),
        None => {
            let mut params =
                initial_parameters(setup.shape, t.seed, config.network.init).map_err(engine_err)?;
            let totals = RunCounters::default();
            if let (Some(sup), Some(samples)) =
                (t.supervised.as_ref().filter(|s| s.steps > 0), &samples)
            {
                supervised_fit(
                    config,
                    &setup,
                    &time_scale,
                    sup,
                    samples,
                    &mut params,
                    quiet,
                )?;
                fitted = true;
            }
            let n = params.len();
            (
                params,
                config.adam(n),
                config.schedule(),
                Vec::new(),
                totals,
            )
        }
    };
    // The solves and the fit count in the run's time (a resumed run's solves too).
    if samples.is_some() {
        totals.wall_time_s += clock.elapsed().as_secs_f64();
    }
    let start_epoch = resumed_from.unwrap_or(0);
    let progress = EpochProgress::new(t.epochs, start_epoch, quiet);
    let train_cfg = setup.engine_config(setup.mode);
    let val_cfg = train_cfg;
    let save_checkpoint =
        |epoch: u64, params: &[f64], adam, schedule, rows: &[EpochMetrics], totals: RunCounters| {
            let ckpt = Checkpoint {
                format_version: CHECKPOINT_FORMAT_VERSION,
                config: config.clone(),
                epoch,
                params: params.to_vec(),
                adam,
                schedule,
                metrics: rows.to_vec(),
                counters: totals,
                extra: serde_json::Value::Null,
            };
            ckpt.save(out).map_err(Error::from)
        };

    // The fitted start is a checkpoint of its own (epoch 0), so that an interrupted run
    // resumes without solving and fitting again.
    if fitted && t.checkpoint_every > 0 {
        save_checkpoint(
            0,
            &params,
            adam.clone(),
            schedule.clone(),
            &rows,
            totals.clone(),
        )?;
    }
    let mut metrics_file = metrics::MetricsCsv::new(out, &rows);
    for epoch in start_epoch + 1..=t.epochs {
        alloc_counter::reset_peak();
        let clock = Instant::now();
        let fresh;
        let train_states = if t.resample {
            fresh = config.problem.sample(t.batch, epoch_seed(t.seed, epoch))?;
            &fresh
        } else {
            &train_set
        };
        let net_params = time_scale.to_network(&params);
        let engine =
            Engine::new(&setup.model, setup.shape, &net_params, train_cfg).map_err(engine_err)?;
        let mut lg = engine
            .loss_and_gradient(train_states.as_flat())
            .map_err(engine_err)?;
        if !lg.loss.is_finite() || !lg.gradient.iter().all(|g| g.is_finite()) {
            return Err(Error::runtime(format!(
                "training diverged at epoch {epoch}: the training loss is {} (the last checkpoint, if any, is intact); try a smaller --lr or --alpha",
                lg.loss
            )));
        }
        let val_loss = if epoch % t.val_every.max(1) == 0 || epoch == t.epochs {
            let val_engine =
                Engine::new(&setup.model, setup.shape, &net_params, val_cfg).map_err(engine_err)?;
            val_engine
                .loss_only(val_set.as_flat())
                .map_err(engine_err)?
                .loss
        } else {
            f64::NAN
        };
        let cosine_jfb_implicit =
            if config.gradient.cosine_every > 0 && epoch % config.gradient.cosine_every == 0 {
                let other = |mode| -> Result<Vec<f64>, Error> {
                    if mode == setup.mode {
                        return Ok(lg.gradient.clone());
                    }
                    let e = Engine::new(
                        &setup.model,
                        setup.shape,
                        &net_params,
                        setup.engine_config(mode),
                    )
                    .map_err(engine_err)?;
                    Ok(e.loss_and_gradient(train_states.as_flat())
                        .map_err(engine_err)?
                        .gradient)
                };
                cosine(&other(GradientMode::Jfb)?, &other(GradientMode::Implicit)?)
            } else {
                None
            };
        if let (Some(sup), Some(samples)) = (guided, &samples) {
            crate::supervised::add_guidance(
                engine.network(),
                samples,
                sup,
                t.seed,
                epoch,
                &mut lg.gradient,
            )
            .map_err(engine_err)?;
        }
        let lr = adam.lr;
        time_scale.pull_back(&mut lg.gradient);
        adam.step(&mut params, &lg.gradient);
        schedule.step_adam(lg.loss, &mut adam);
        let c = &lg.counters;
        totals.wall_time_s += clock.elapsed().as_secs_f64();
        totals.work_units += c.work_units;
        totals.network_passes += c.network_passes();
        rows.push(EpochMetrics {
            epoch,
            train_loss: lg.loss,
            val_loss,
            lr,
            wall_time_s: totals.wall_time_s,
            work_units: totals.work_units,
            network_passes: totals.network_passes,
            peak_heap_bytes: alloc_counter::peak_bytes() as u64,
            fp_iters_mean: c.mean_fixed_point_iterations(),
            fp_iters_max: c.max_fixed_point_iterations as u64,
            max_iter_hits: c.iteration_limit_hits,
            cosine_jfb_implicit,
        });
        if let Some(row) = rows.last() {
            metrics_file.push(row)?;
        }
        progress.epoch_done(epoch, lg.loss, adam.lr);
        if t.checkpoint_every > 0 && (epoch % t.checkpoint_every == 0 || epoch == t.epochs) {
            save_checkpoint(
                epoch,
                &params,
                adam.clone(),
                schedule.clone(),
                &rows,
                totals.clone(),
            )?;
        }
    }
    progress.finish(match rows.last() {
        Some(r) => format!(
            "done: train loss {:.6}, validation loss {:.6}",
            r.train_loss, r.val_loss
        ),
        None => "done".to_owned(),
    });

    // Exports: the network's parameters R_c θ, which take t as it is.
    let params = time_scale.to_network(&params).into_owned();
    let final_loss = rows.last().map_or(f64::NAN, |r| r.train_loss);
    let header = setup.header(t.seed, t.epochs, final_loss)?;
    let mut outputs = OutputPaths::in_dir(out);
    export::save_weights_json(&out.join(metrics::WEIGHTS_FILE), &header, &params)
        .map_err(|e| Error::runtime(format!("cannot write weights.json: {e}")))?;
    let blob_header = header.clone().with_element(t.element.into());
    // Issue 25 item 14 (b): weights beyond the element type's range (f16's ±65504) are
    // reported after metrics.csv, summary.json and the figure are written, with the ways
    // to export the f64 weights that were kept.
    let mut unfit = None;
    match export::save_blob(&out.join(metrics::BLOB_FILE), &blob_header, &params) {
        Ok(()) => {}
        Err(
            e @ (export::ExportError::F16Overflow { .. }
            | export::ExportError::F32Overflow { .. }
            | export::ExportError::Blob(controller_core::blob::BlobError::NotRepresentable {
                ..
            })),
        ) => {
            outputs.controller_blob = None;
            unfit = Some(e);
        }
        Err(e) => return Err(Error::runtime(format!("cannot write controller.blob: {e}"))),
    }
    if let Some(path) = &outputs.loss_figure {
        loss_figure::loss_figure(&rows, path)?;
    }
    if t.checkpoint_every == 0 {
        outputs.checkpoint = None;
    }
    metrics::write_metrics_csv(out, &rows)?;
    Summary::from_rows(config.clone(), &rows, resumed_from, outputs.clone()).write(out)?;
    if let Some(e) = unfit {
        return Err(Error::Usage(format!(
            "the trained weights do not fit in the blob: {e}; controller.blob is not written, weights.json (f64), summary.json and metrics.csv are. Write the blob with another element type: `host-trainer train --resume --element f32 --out {dir}` (the same flags otherwise), or `host-trainer export --weights {dir}/weights.json --element f32 --out {dir}/controller.blob`",
            dir = out.display()
        )));
    }
    Ok(TrainOutcome {
        params,
        metrics: rows,
        outputs,
        validation: val_set,
    })
}

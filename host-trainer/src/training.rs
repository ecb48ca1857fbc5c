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
use crate::starts::{candidate_seed, RunState, StartsConfig, StartsProgress};
use host_support::alloc_counter;
use host_support::atomic::ensure_dir;
use host_support::states::{epoch_seed, StateSet};

/// The multi-start's report in the run directory ([`crate::starts::StartsReport`]).
pub const STARTS_FILE: &str = "starts.json";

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
        let input_dim = config
            .network
            .input_dim(&model)
            .ok_or_else(|| Error::usage(crate::config::SHARED_NEEDS_BLOCKS))?;
        let shape = NetworkShape {
            input_dim,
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
        &setup.model,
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

/// What the epochs of a run share: the problem, the validation set, where to write.
struct RunContext<'a> {
    config: &'a TrainConfig,
    setup: Setup,
    out: &'a Path,
    val_set: StateSet,
    time_scale: TimeScale,
}

impl RunContext<'_> {
    /// Writes `state` as the run's checkpoint, with `extra`.
    fn save_checkpoint(&self, state: &RunState, extra: &serde_json::Value) -> Result<(), Error> {
        let ckpt = Checkpoint {
            format_version: CHECKPOINT_FORMAT_VERSION,
            config: self.config.clone(),
            epoch: state.epoch,
            params: state.params.clone(),
            adam: state.adam.clone(),
            schedule: state.schedule.clone(),
            metrics: state.metrics.clone(),
            counters: state.counters.clone(),
            extra: extra.clone(),
        };
        ckpt.save(self.out).map(|_| ()).map_err(Error::from)
    }

    /// The validation loss at θ = `params`.
    fn validation_loss(&self, params: &[f64]) -> Result<f64, Error> {
        let net_params = self.time_scale.to_network(params);
        let cfg = self.setup.engine_config(self.setup.mode);
        let engine = Engine::new(&self.setup.model, self.setup.shape, &net_params, cfg)
            .map_err(engine_err)?;
        Ok(engine
            .loss_only(self.val_set.as_flat())
            .map_err(engine_err)?
            .loss)
    }

    /// Epochs `state.epoch + 1 ..= until` of the run of `seed` (training set,
    /// initialisation and fresh states are the seed's), checkpointing every
    /// `checkpoint_every` epochs and at `until`, each checkpoint with `extra`.
    fn epochs(
        &self,
        seed: u64,
        state: &mut RunState,
        until: u64,
        extra: &serde_json::Value,
        guidance: Option<(
            &crate::supervised::SupervisedConfig,
            &crate::supervised::CostateSamples,
        )>,
        progress: &EpochProgress,
    ) -> Result<(), Error> {
        let config = self.config;
        let setup = &self.setup;
        let t = &config.training;
        let train_set = if t.resample {
            None
        } else {
            Some(config.problem.sample(t.batch, seed)?)
        };
        let train_cfg = setup.engine_config(setup.mode);
        let val_cfg = train_cfg;
        let mut metrics_file = metrics::MetricsCsv::new(self.out, &state.metrics);
        for epoch in state.epoch + 1..=until {
            alloc_counter::reset_peak();
            let clock = Instant::now();
            let fresh;
            let train_states = match &train_set {
                Some(set) => set,
                None => {
                    fresh = config.problem.sample(t.batch, epoch_seed(seed, epoch))?;
                    &fresh
                }
            };
            let net_params = self.time_scale.to_network(&state.params);
            let engine = Engine::new(&setup.model, setup.shape, &net_params, train_cfg)
                .map_err(engine_err)?;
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
                let val_engine = Engine::new(&setup.model, setup.shape, &net_params, val_cfg)
                    .map_err(engine_err)?;
                val_engine
                    .loss_only(self.val_set.as_flat())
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
            if let Some((sup, samples)) = guidance {
                crate::supervised::add_guidance(
                    engine.network(),
                    samples,
                    sup,
                    seed,
                    epoch,
                    &mut lg.gradient,
                )
                .map_err(engine_err)?;
            }
            let lr = state.adam.lr;
            self.time_scale.pull_back(&mut lg.gradient);
            state.adam.step(&mut state.params, &lg.gradient);
            state.schedule.step_adam(lg.loss, &mut state.adam);
            let c = &lg.counters;
            let totals = &mut state.counters;
            totals.wall_time_s += clock.elapsed().as_secs_f64();
            totals.work_units += c.work_units;
            totals.network_passes += c.network_passes();
            state.metrics.push(EpochMetrics {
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
            state.epoch = epoch;
            if let Some(row) = state.metrics.last() {
                metrics_file.push(row)?;
            }
            progress.epoch_done(epoch, lg.loss, state.adam.lr);
            if t.checkpoint_every > 0 && (epoch % t.checkpoint_every == 0 || epoch == until) {
                self.save_checkpoint(state, extra)?;
            }
        }
        Ok(())
    }
}

/// The start of a run without a multi-start: its checkpoint's state, or the seed's
/// initialisation (with the supervised fit, if configured, saved as an epoch-0
/// checkpoint), and the supervised samples where the guidance term needs them.
fn single_start(
    ctx: &RunContext,
    resume: Option<Checkpoint<TrainConfig>>,
    quiet: bool,
) -> Result<(RunState, Option<crate::supervised::CostateSamples>), Error> {
    let (config, setup) = (ctx.config, &ctx.setup);
    let t = &config.training;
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
            Some(supervised_samples(config, setup, sup, quiet)?)
        }
        _ => None,
    };
    let mut fitted = false;
    let mut state = match resume {
        Some(c) => RunState::from_checkpoint(c),
        None => {
            let mut params =
                initial_parameters(setup.shape, t.seed, config.network.init).map_err(engine_err)?;
            if let (Some(sup), Some(samples)) =
                (t.supervised.as_ref().filter(|s| s.steps > 0), &samples)
            {
                supervised_fit(
                    config,
                    setup,
                    &ctx.time_scale,
                    sup,
                    samples,
                    &mut params,
                    quiet,
                )?;
                fitted = true;
            }
            fresh_state(config, params)
        }
    };
    // The solves and the fit count in the run's time (a resumed run's solves too).
    if samples.is_some() {
        state.counters.wall_time_s += clock.elapsed().as_secs_f64();
    }
    // The fitted start is a checkpoint of its own (epoch 0), so that an interrupted run
    // resumes without solving and fitting again.
    if fitted && t.checkpoint_every > 0 {
        ctx.save_checkpoint(&state, &serde_json::Value::Null)?;
    }
    Ok((state, samples))
}

/// θ at epoch 0 with a fresh optimiser and schedule.
fn fresh_state(config: &TrainConfig, params: Vec<f64>) -> RunState {
    let n = params.len();
    RunState {
        epoch: 0,
        params,
        adam: config.adam(n),
        schedule: config.schedule(),
        metrics: Vec::new(),
        counters: RunCounters::default(),
    }
}

/// The candidates of a multi-start ([`crate::starts`]), each resumed or started, scored
/// on the run's validation set; returns the best one's state (every candidate's time
/// and work in its counters), its seed and the checkpoint `extra` of the continuation,
/// and writes `starts.json`.
fn multi_start(
    ctx: &RunContext,
    starts: &StartsConfig,
    resume: Option<Checkpoint<TrainConfig>>,
    quiet: bool,
) -> Result<(RunState, u64, serde_json::Value), Error> {
    let (config, setup) = (ctx.config, &ctx.setup);
    let t = &config.training;
    let (mut progress, mut current) = match resume {
        None => (StartsProgress::new(), None),
        Some(c) => {
            let p = StartsProgress::from_extra(&c.extra)?;
            (p, Some(RunState::from_checkpoint(c)))
        }
    };
    if progress.chosen.is_none() {
        while progress.current < starts.count {
            let j = progress.current;
            let seed = candidate_seed(t.seed, j);
            let mut state = match current.take() {
                Some(s) => s,
                None => fresh_state(
                    config,
                    initial_parameters(setup.shape, seed, config.network.init)
                        .map_err(engine_err)?,
                ),
            };
            let bar = EpochProgress::new(starts.epochs, state.epoch, quiet);
            // A line per candidate, above the bar, or on stderr where no bar is drawn
            // (a log file), so that a long run says where it is.
            let say = |line: String| match (quiet, bar.is_hidden()) {
                (true, _) => {}
                (false, true) => eprintln!("{line}"),
                (false, false) => bar.println(line),
            };
            say(format!(
                "start {} of {} (seed {seed}): epochs {} to {} of {}",
                j + 1,
                starts.count,
                state.epoch + 1,
                starts.epochs,
                starts.epochs
            ));
            let extra = progress.to_extra()?;
            ctx.epochs(seed, &mut state, starts.epochs, &extra, None, &bar)?;
            // The score's rollout counts in the candidate's (and so the run's) time.
            let clock = Instant::now();
            let score = ctx.validation_loss(&state.params)?;
            state.counters.wall_time_s += clock.elapsed().as_secs_f64();
            bar.finish_and_clear();
            say(format!(
                "start {} of {} (seed {seed}): validation loss {score:.6}",
                j + 1,
                starts.count
            ));
            progress.finish(j, seed, score, state);
        }
        let (j, state) = progress.select()?;
        current = Some(state);
        if !quiet {
            eprintln!(
                "starts: continuing start {} of {} (seed {}), the lowest validation loss",
                j + 1,
                starts.count,
                candidate_seed(t.seed, j)
            );
        }
    }
    let chosen = progress
        .chosen
        .ok_or_else(|| Error::runtime("the multi-start has no chosen candidate"))?;
    let state = current.ok_or_else(|| Error::runtime("the multi-start has no state"))?;
    let seed = candidate_seed(t.seed, chosen);
    let report = crate::starts::StartsReport {
        config: *starts,
        candidates: &progress.finished,
        chosen,
        chosen_seed: seed,
    };
    host_support::atomic::write_json_atomic(&ctx.out.join(STARTS_FILE), &report)?;
    Ok((state, seed, progress.to_extra()?))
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
    let val_set = config.problem.sample(t.val_size, t.val_seed)?;
    let resumed_from = resume.as_ref().map(|c| c.epoch);
    // θ is what Adam updates and the checkpoint stores; the network runs at R_c θ.
    let time_scale = TimeScale::new(setup.shape, config.network.time_scale);
    let ctx = RunContext {
        config,
        setup,
        out,
        val_set,
        time_scale,
    };
    let (mut state, seed, extra, samples) = match t.starts.filter(|s| s.count > 1) {
        Some(starts) => {
            let (state, seed, extra) = multi_start(&ctx, &starts, resume, quiet)?;
            (state, seed, extra, None)
        }
        None => {
            let (state, samples) = single_start(&ctx, resume, quiet)?;
            (state, t.seed, serde_json::Value::Null, samples)
        }
    };
    // The guidance term, for a run whose guidance has epochs left (a resumed one solved
    // its samples again: they are a function of the seed).
    let guided = t
        .supervised
        .as_ref()
        .filter(|s| (state.epoch + 1..=t.epochs).any(|e| s.guide_weight(e) != 0.0));
    let guidance = guided.zip(samples.as_ref());
    let progress = EpochProgress::new(t.epochs, state.epoch, quiet);
    ctx.epochs(seed, &mut state, t.epochs, &extra, guidance, &progress)?;
    let rows = state.metrics;
    let params = state.params;
    let RunContext {
        setup,
        time_scale,
        val_set,
        ..
    } = ctx;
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
    // The seed whose plain run these weights are (the chosen candidate's under --starts).
    let header = setup.header(seed, t.epochs, final_loss)?;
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

//! Building a [`TrainConfig`] without a command line: the preset of a problem, one
//! override at a time, then [`TrainConfig::validate`].
//!
//! ```
//! use host_trainer::config::{GradMode, ProblemConfig, TrainConfig};
//!
//! let config = TrainConfig::preset(ProblemConfig::default_bicycles(5))
//!     .with_epochs(300)
//!     .with_mode(GradMode::Implicit)
//!     .with_seed(2)
//!     .validate()
//!     .expect("a valid configuration");
//! assert_eq!(config.training.epochs, 300);
//! // The preset's cosine schedule follows the run's length.
//! assert!(matches!(
//!     config.training.scheduler,
//!     host_trainer::config::SchedulerConfig::Cosine { period: 300, .. }
//! ));
//! ```
//!
//! `train` with no flag other than `--problem` resolves to exactly
//! `TrainConfig::preset(problem)` (a test checks this for every preset).

use controller_core::limits::{self, Limit, LimitError};
use host_support::states::validation_seed;

use crate::config::DEFAULT_TIME_SCALE;

use super::{
    preset_of, BlobElement, GradMode, GradientConfig, NetworkConfig, ProblemConfig,
    SchedulerConfig, SolverConfig, TrainConfig, TrainingConfig, DEFAULT_CHECKPOINT_EVERY,
    DEFAULT_JFB_STEPS, DEFAULT_RANK_CAP, DEFAULT_SEED, DEFAULT_UNROLL_K, DEFAULT_VAL_SIZE,
};

/// The largest learning rate a run accepts (a larger one diverges at the first step).
pub const LEARNING_RATE: Limit = Limit {
    what: "the learning rate",
    min: 0.0,
    max: 10.0,
    reason: "Adam moves every parameter by about lr per step; the presets use 1e-3 to 1e-2",
};

/// A field of a [`TrainConfig`] that is not valid. `field` is the field's path in the
/// configuration (as in `summary.json`, e.g. `training.lr`); the command line maps it
/// to its flag.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field} = {value} is not valid: {requirement}")]
pub struct ConfigError {
    /// The field's path, e.g. `solver.max_iter`.
    pub field: &'static str,
    /// The value found, as text.
    pub value: String,
    /// What the field must satisfy.
    pub requirement: String,
}

impl ConfigError {
    fn new(field: &'static str, value: impl ToString, requirement: impl Into<String>) -> Self {
        ConfigError {
            field,
            value: value.to_string(),
            requirement: requirement.into(),
        }
    }

    fn limit(field: &'static str, e: LimitError) -> Self {
        ConfigError::new(field, e.value, e.to_string())
    }
}

impl TrainConfig {
    /// What `train --problem …` does with no other flag: the problem's preset
    /// ([`preset_of`]) and the run defaults of this module.
    pub fn preset(problem: ProblemConfig) -> TrainConfig {
        let p = preset_of(&problem);
        let blocks = controller_core::Problem::<f64>::value_blocks(&problem.to_model());
        let shared = p.shared && blocks > 1;
        let block_dim = if shared {
            problem.state_dim() / blocks
        } else {
            problem.state_dim()
        };
        let rank = DEFAULT_RANK_CAP.min(block_dim + 1);
        let mut config = TrainConfig {
            problem,
            network: NetworkConfig {
                width: p.width,
                depth: p.depth,
                rank,
                init: p.init,
                time_scale: DEFAULT_TIME_SCALE,
                shared,
            },
            solver: p.solver,
            gradient: GradientConfig {
                mode: p.mode,
                unroll_k: None,
                cosine_every: 0,
                damping: 0.0,
                hjb_penalty: 0.0,
                terminal_penalty: 0.0,
                precision: p.precision,
            },
            training: TrainingConfig {
                epochs: p.epochs,
                batch: p.batch,
                lr: p.lr,
                seed: DEFAULT_SEED,
                val_size: DEFAULT_VAL_SIZE,
                val_seed: validation_seed(DEFAULT_SEED),
                scheduler: p.scheduler,
                checkpoint_every: DEFAULT_CHECKPOINT_EVERY,
                val_every: p.val_every,
                chunk_size: crate::engine::DEFAULT_CHUNK_SIZE,
                resample: p.resample,
                threads: 0,
                element: BlobElement::F32,
                supervised: None,
                starts: None,
            },
        };
        config.gradient.unroll_k = default_unroll_k(config.gradient.mode);
        config
    }

    /// With the exported controller.blob's weights stored as `element`.
    pub fn with_element(mut self, element: BlobElement) -> Self {
        self.training.element = element;
        self
    }

    /// With `epochs` epochs; a single-cycle cosine schedule follows the run's length.
    pub fn with_epochs(mut self, epochs: u64) -> Self {
        self.training.epochs = epochs;
        if let SchedulerConfig::Cosine {
            period,
            restart_mult: None,
            ..
        } = &mut self.training.scheduler
        {
            *period = epochs;
        }
        self
    }

    /// With gradient mode `mode` (and its default number of attached steps for
    /// `unrolled` and `jfb-k`).
    pub fn with_mode(mut self, mode: GradMode) -> Self {
        self.gradient.mode = mode;
        self.gradient.unroll_k = default_unroll_k(mode);
        self
    }

    /// With training seed `seed` and the validation seed that follows from it.
    pub fn with_seed(mut self, seed: u64) -> Self {
        self.training.seed = seed;
        self.training.val_seed = validation_seed(seed);
        self
    }

    /// With the fixed-point solver `solver`.
    pub fn with_solver(mut self, solver: SolverConfig) -> Self {
        self.solver = solver;
        self
    }

    /// With the learning-rate schedule `scheduler`.
    pub fn with_scheduler(mut self, scheduler: SchedulerConfig) -> Self {
        self.training.scheduler = scheduler;
        self
    }

    /// With validation on `size` states every `every` epochs.
    pub fn with_validation(mut self, size: usize, every: u64) -> Self {
        self.training.val_size = size;
        self.training.val_every = every;
        self
    }

    /// With `threads` worker threads (0: one per core); the results do not depend on it.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.training.threads = threads;
        self
    }

    /// Checks every field against what the engine, the blob and the optimizer accept,
    /// and returns the configuration unchanged if it is valid.
    ///
    /// # Errors
    /// The first invalid field, with its path and requirement.
    pub fn validate(self) -> Result<Self, ConfigError> {
        let model = self.problem.to_model();
        controller_core::blob::ToRecord::record(&model).map_err(|e| match e {
            controller_core::BlobError::Constant(c) => ConfigError::new(
                "problem",
                format!("{} = {}", c.constant, c.value),
                c.to_string(),
            ),
            e => ConfigError::new("problem", "", e.to_string()),
        })?;
        let net = &self.network;
        limits::WIDTH
            .check_count(net.width)
            .map_err(|e| ConfigError::limit("network.width", e))?;
        limits::DEPTH
            .check_count(net.depth)
            .map_err(|e| ConfigError::limit("network.depth", e))?;
        if net.depth < 2 {
            return Err(ConfigError::new(
                "network.depth",
                net.depth,
                "at least 2 (the residual layers are scaled by 1/(nTh − 1))",
            ));
        }
        let d = net
            .input_dim(&self.problem.to_model())
            .ok_or_else(|| ConfigError::new("network.shared", true, super::SHARED_NEEDS_BLOCKS))?;
        if !(1..=d).contains(&net.rank) {
            return Err(ConfigError::new(
                "network.rank",
                net.rank,
                format!("between 1 and the network's input dimension d = {d}"),
            ));
        }
        if !(net.init.w.is_finite() && net.init.a_scale.is_finite() && net.init.a_scale > 0.0) {
            return Err(ConfigError::new(
                "network.init",
                format!("w {}, a_scale {}", net.init.w, net.init.a_scale),
                "w finite and a_scale finite and positive",
            ));
        }
        if !(net.time_scale.is_finite() && (1e-3..=1e3).contains(&net.time_scale)) {
            return Err(ConfigError::new(
                "network.time_scale",
                net.time_scale,
                "between 1e-3 and 1e3",
            ));
        }
        let s = &self.solver;
        positive_within("solver.alpha", &limits::STEP_SIZE, s.alpha)?;
        positive_within("solver.tol", &limits::TOL, s.tol)?;
        limits::MAX_ITER
            .check_count(s.max_iter)
            .map_err(|e| ConfigError::limit("solver.max_iter", e))?;
        let g = &self.gradient;
        match (g.mode, g.unroll_k) {
            (GradMode::Unrolled | GradMode::JfbK, Some(k)) => {
                super::UNROLL_K_LIMIT
                    .check_count(k)
                    .map_err(|e| ConfigError::limit("gradient.unroll_k", e))?;
            }
            (GradMode::Unrolled | GradMode::JfbK, None) => {
                return Err(ConfigError::new(
                    "gradient.unroll_k",
                    "none",
                    "a number of steps for the unrolled and jfb-k modes",
                ))
            }
            (_, Some(k)) => {
                return Err(ConfigError::new(
                    "gradient.unroll_k",
                    k,
                    "none except for the unrolled and jfb-k modes",
                ))
            }
            (_, None) => {}
        }
        if !(g.damping.is_finite() && g.damping >= 0.0)
            || (g.damping != 0.0 && g.mode != GradMode::Implicit)
        {
            return Err(ConfigError::new(
                "gradient.damping",
                g.damping,
                "finite and non-negative, and 0 except for the implicit mode",
            ));
        }
        for (field, w) in [
            ("gradient.hjb_penalty", g.hjb_penalty),
            ("gradient.terminal_penalty", g.terminal_penalty),
        ] {
            if !(w.is_finite() && w >= 0.0) {
                return Err(ConfigError::new(field, w, "finite and non-negative"));
            }
        }
        let t = &self.training;
        for (field, v) in [
            ("training.epochs", t.epochs),
            ("training.val_every", t.val_every),
        ] {
            if v == 0 {
                return Err(ConfigError::new(field, v, "at least 1"));
            }
        }
        for (field, v) in [
            ("training.batch", t.batch),
            ("training.val_size", t.val_size),
            ("training.chunk_size", t.chunk_size),
        ] {
            if v == 0 {
                return Err(ConfigError::new(field, v, "at least 1"));
            }
        }
        positive_within("training.lr", &LEARNING_RATE, t.lr)?;
        match t.scheduler {
            SchedulerConfig::Constant => {}
            SchedulerConfig::Plateau { factor, min_lr, .. } => {
                if !(factor.is_finite() && factor > 0.0 && factor < 1.0) {
                    return Err(ConfigError::new(
                        "training.scheduler.factor",
                        factor,
                        "strictly between 0 and 1",
                    ));
                }
                non_negative("training.scheduler.min_lr", min_lr)?;
            }
            SchedulerConfig::Cosine {
                min_lr,
                period,
                restart_mult,
            } => {
                non_negative("training.scheduler.min_lr", min_lr)?;
                if period == 0 || restart_mult == Some(0) {
                    return Err(ConfigError::new(
                        "training.scheduler",
                        format!("period {period}, restart_mult {restart_mult:?}"),
                        "a period and a restart growth of at least 1",
                    ));
                }
            }
        }
        Ok(self)
    }
}

/// The attached steps a mode differentiates by default: `Some` exactly for `unrolled`
/// and `jfb-k`.
pub fn default_unroll_k(mode: GradMode) -> Option<usize> {
    match mode {
        GradMode::Unrolled => Some(DEFAULT_UNROLL_K),
        GradMode::JfbK => Some(DEFAULT_JFB_STEPS),
        _ => None,
    }
}

fn positive_within(field: &'static str, limit: &Limit, v: f64) -> Result<(), ConfigError> {
    if !(v.is_finite() && v > 0.0) {
        return Err(ConfigError::new(field, v, "a positive finite number"));
    }
    limit
        .check(v)
        .map(|_| ())
        .map_err(|e| ConfigError::limit(field, e))
}

fn non_negative(field: &'static str, v: f64) -> Result<(), ConfigError> {
    if v.is_finite() && v >= 0.0 {
        Ok(())
    } else {
        Err(ConfigError::new(field, v, "a finite non-negative number"))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ProblemKind;

    #[test]
    fn every_preset_is_valid() {
        for problem in [
            ProblemConfig::default_quadrotor(),
            ProblemConfig::default_bicycles(5),
            ProblemConfig::default_bicycles(20),
        ] {
            let kind = problem.kind();
            let c = TrainConfig::preset(problem).validate().unwrap();
            assert_eq!(c.problem.kind(), kind);
        }
    }

    #[test]
    fn invalid_fields_are_named() {
        let base = TrainConfig::preset(ProblemConfig::default_quadrotor());
        let mut c = base.clone();
        c.training.lr = f64::NAN;
        assert_eq!(c.validate().unwrap_err().field, "training.lr");
        let mut c = base.clone();
        c.solver.max_iter = 0;
        assert_eq!(c.validate().unwrap_err().field, "solver.max_iter");
        let mut c = base.clone();
        c.network.rank = 14;
        assert_eq!(c.validate().unwrap_err().field, "network.rank");
        let mut c = base.clone().with_mode(GradMode::Jfb);
        c.gradient.damping = 0.5;
        assert_eq!(c.validate().unwrap_err().field, "gradient.damping");
        let mut c = base.with_mode(GradMode::JfbK);
        assert_eq!(c.gradient.unroll_k, Some(DEFAULT_JFB_STEPS));
        c.gradient.unroll_k = None;
        assert_eq!(c.validate().unwrap_err().field, "gradient.unroll_k");
    }

    #[test]
    fn overrides_keep_the_schedule_and_seeds_consistent() {
        let c = TrainConfig::preset(ProblemConfig::default_bicycles(5))
            .with_epochs(123)
            .with_seed(7);
        assert!(matches!(
            c.training.scheduler,
            SchedulerConfig::Cosine { period: 123, .. }
        ));
        assert_eq!(c.training.val_seed, validation_seed(7));
        assert_eq!(c.problem.kind(), Some(ProblemKind::Bicycles));
    }
}

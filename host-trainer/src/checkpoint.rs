//! Training checkpoints: everything needed to continue a run bit for bit.
//!
//! A [`Checkpoint`] is written as JSON to `DIR/checkpoint.json` (atomically, see
//! [`host_support::atomic`]) every `--checkpoint-every` epochs. `train --resume` loads it, checks
//! that the run configuration is the same (naming the fields that differ when it is not),
//! and continues from the epoch after the one recorded. Because the checkpoint holds the
//! parameters, the complete Adam and scheduler state, the metrics rows and the cumulative
//! counters, and because every f64 round-trips exactly through JSON (`serde_json` with
//! `float_roundtrip`, and [`float_serde`] for non-finite values), a resumed run ends with
//! the same weights as an uninterrupted one — provided the engine keeps any other state it
//! needs (warm starts, RNG state) in [`Checkpoint::extra`].
//!
//! The run configuration is generic (`C`) so that this module does not depend on the
//! engine's configuration type; the trainer uses [`crate::config::TrainConfig`].

use std::fmt;
use std::fs;
use std::io;
use std::path::{Path, PathBuf};

use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize};
use serde_json::Value;

use crate::metrics::EpochMetrics;
use crate::optim::{Adam, Schedule};
use host_support::atomic::{write_json_compact_atomic, WriteError};
use host_support::float_serde;

/// Version of the checkpoint layout. Bump it when a field changes meaning or type; loading
/// a checkpoint of another version is refused with a clear message.
pub const CHECKPOINT_FORMAT_VERSION: u32 = 1;

pub use crate::metrics::CHECKPOINT_FILE;

/// Cumulative resource counters of a run, continued across a resume.
#[derive(Clone, Debug, Default, PartialEq, Serialize, Deserialize)]
pub struct Counters {
    /// Wall-clock training time so far, in seconds (excluding time spent while stopped).
    #[serde(with = "float_serde")]
    pub wall_time_s: f64,
    /// Work units so far (one unit = one vector-Jacobian product through one application of
    /// the fixed-point map T; see docs/method.md).
    pub work_units: u64,
    /// Network passes so far (forward gradient evaluations and second-order passes).
    pub network_passes: u64,
}

/// The complete state of a training run after `epoch` completed epochs.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(bound(serialize = "C: Serialize", deserialize = "C: DeserializeOwned"))]
pub struct Checkpoint<C> {
    /// Layout version, [`CHECKPOINT_FORMAT_VERSION`] when written by this code.
    pub format_version: u32,
    /// The fully resolved run configuration.
    pub config: C,
    /// Number of epochs completed; a resumed run starts with epoch `epoch + 1`.
    pub epoch: u64,
    /// The network parameters after that epoch, in the engine's flat order.
    #[serde(with = "float_serde::vec")]
    pub params: Vec<f64>,
    /// Optimizer state (moments, step count, current learning rate).
    pub adam: Adam,
    /// Learning-rate schedule state.
    pub schedule: Schedule,
    /// One row per completed epoch, so that `metrics.csv` can be rewritten in full.
    pub metrics: Vec<EpochMetrics>,
    /// Cumulative counters (wall time, work units, network passes).
    pub counters: Counters,
    /// Engine-specific state that must survive a resume (for example warm-start controls
    /// or an RNG state); `null` when the engine needs none.
    #[serde(default)]
    pub extra: Value,
}

/// One configuration field whose value differs between a checkpoint and the resumed run.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct ConfigDifference {
    /// Dotted path of the field, e.g. `training.lr` or `problem.target[2]`.
    pub field: String,
    /// The value in the checkpoint, as JSON.
    pub checkpoint: String,
    /// The value of the run being started, as JSON.
    pub current: String,
}

impl fmt::Display for ConfigDifference {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "`{}` is {} in the checkpoint but {} now",
            self.field, self.checkpoint, self.current
        )?;
        // Nobody sets the period: the cosine takes it from --epochs (the presets' and the
        // swarm's schedule), so say which flag changed it.
        if self.field.ends_with("scheduler.period") {
            write!(
                f,
                " (the cosine schedule's period is the run's --epochs, so a cosine run resumes with its own --epochs {})",
                self.checkpoint
            )?;
        }
        Ok(())
    }
}

/// Why a checkpoint could not be saved, loaded or used.
#[derive(Debug, thiserror::Error)]
pub enum CheckpointError {
    /// There is no checkpoint file.
    #[error("{}: no checkpoint found; --resume needs the --out directory of an earlier run that wrote checkpoints (--checkpoint-every > 0). Start without --resume to begin a new run", path.display())]
    Missing {
        /// The expected checkpoint path.
        path: PathBuf,
    },
    /// The file exists but could not be read.
    #[error("{}: cannot read the checkpoint: {source}", path.display())]
    Read {
        /// The checkpoint path.
        path: PathBuf,
        /// The underlying error.
        #[source]
        source: io::Error,
    },
    /// The file is not a valid checkpoint (truncated, edited, or another tool's file).
    #[error("{}: not a valid checkpoint ({msg}). It may be damaged or come from another tool; remove it and start the run again without --resume", path.display())]
    Corrupt {
        /// The checkpoint path.
        path: PathBuf,
        /// What the parser or the consistency check found.
        msg: String,
    },
    /// The checkpoint was written by another version of the layout.
    #[error("{}: checkpoint format version {found} is not supported (this build reads version {expected}); resume it with the build that wrote it, or start a new run", path.display())]
    Version {
        /// The checkpoint path.
        path: PathBuf,
        /// The version found in the file.
        found: u64,
        /// The version this build reads.
        expected: u32,
    },
    /// The run being resumed is configured differently from the checkpointed one.
    #[error("{}: the checkpoint was written with a different configuration: {}. Resume with the same flags as the original run, or choose a new --out directory", path.display(), differences.iter().map(|d| d.to_string()).collect::<Vec<_>>().join("; "))]
    ConfigMismatch {
        /// The checkpoint path.
        path: PathBuf,
        /// Every differing field, in a deterministic (sorted) order.
        differences: Vec<ConfigDifference>,
    },
    /// Writing the checkpoint failed.
    #[error(transparent)]
    Write(#[from] WriteError),
}

impl<C: Serialize + DeserializeOwned> Checkpoint<C> {
    /// The checkpoint path inside run directory `dir`.
    pub fn path_in(dir: &Path) -> PathBuf {
        dir.join(CHECKPOINT_FILE)
    }

    /// Writes the checkpoint atomically to `dir/checkpoint.json` (the directory must
    /// exist) and returns that path. A crash during the write leaves the previous
    /// checkpoint intact.
    pub fn save(&self, dir: &Path) -> Result<PathBuf, CheckpointError> {
        let path = Self::path_in(dir);
        write_json_compact_atomic(&path, self)?;
        Ok(path)
    }

    /// Reads `dir/checkpoint.json`, checking its format version and internal consistency
    /// (parameter and optimizer-state lengths, one metrics row per completed epoch).
    pub fn load(dir: &Path) -> Result<Self, CheckpointError> {
        let path = Self::path_in(dir);
        let bytes = match fs::read(&path) {
            Ok(b) => b,
            Err(e) if e.kind() == io::ErrorKind::NotFound => {
                return Err(CheckpointError::Missing { path })
            }
            Err(source) => return Err(CheckpointError::Read { path, source }),
        };
        let corrupt = |msg: String| CheckpointError::Corrupt {
            path: path.clone(),
            msg,
        };
        // Parse generically first so that a version mismatch is reported as such, not as
        // whatever field happens to be missing in another layout.
        let value: Value = serde_json::from_slice(&bytes).map_err(|e| corrupt(e.to_string()))?;
        match value.get("format_version").and_then(Value::as_u64) {
            None => return Err(corrupt("it has no `format_version` field".to_owned())),
            Some(v) if v != u64::from(CHECKPOINT_FORMAT_VERSION) => {
                return Err(CheckpointError::Version {
                    path,
                    found: v,
                    expected: CHECKPOINT_FORMAT_VERSION,
                })
            }
            Some(_) => {}
        }
        let ckpt: Self = serde_json::from_value(value).map_err(|e| corrupt(e.to_string()))?;
        ckpt.adam.check_len(ckpt.params.len()).map_err(&corrupt)?;
        ckpt.adam.check_state().map_err(&corrupt)?;
        let wall = ckpt.counters.wall_time_s;
        if !(wall.is_finite() && wall >= 0.0) {
            return Err(corrupt(format!(
                "its wall time is {wall} s, not a finite number ≥ 0"
            )));
        }
        // Issue 25 (minor): a parameter "NaN" was only found by the first epoch, which
        // failed with exit code 1 and did not name this file.
        if let Some((i, v)) = ckpt.params.iter().enumerate().find(|(_, v)| !v.is_finite()) {
            return Err(corrupt(format!(
                "parameter {i} is {v}, and a checkpoint holds finite parameters only"
            )));
        }
        if ckpt.metrics.len() as u64 != ckpt.epoch {
            return Err(corrupt(format!(
                "it records {} completed epochs but holds {} metrics rows",
                ckpt.epoch,
                ckpt.metrics.len()
            )));
        }
        if let Some((i, row)) = ckpt
            .metrics
            .iter()
            .enumerate()
            .find(|(i, row)| row.epoch != *i as u64 + 1)
        {
            return Err(corrupt(format!(
                "metrics row {} is for epoch {} (expected {})",
                i + 1,
                row.epoch,
                i + 1
            )));
        }
        Ok(ckpt)
    }

    /// Checks that `current` (the configuration of the run being started) equals the
    /// checkpoint's, except for the fields listed in `may_differ` (dotted paths, e.g.
    /// `training.epochs`; a prefix covers everything below it).
    pub fn check_config(
        &self,
        dir: &Path,
        current: &C,
        may_differ: &[&str],
    ) -> Result<(), CheckpointError> {
        let path = Self::path_in(dir);
        let to_value = |c: &C| {
            serde_json::to_value(c).map_err(|e| CheckpointError::Corrupt {
                path: path.clone(),
                msg: format!("the configuration cannot be compared: {e}"),
            })
        };
        let differences =
            config_differences(&to_value(&self.config)?, &to_value(current)?, may_differ);
        if differences.is_empty() {
            Ok(())
        } else {
            Err(CheckpointError::ConfigMismatch { path, differences })
        }
    }

    /// [`Checkpoint::load`] followed by [`Checkpoint::check_config`]: what `--resume` does.
    pub fn load_for_resume(
        dir: &Path,
        current: &C,
        may_differ: &[&str],
    ) -> Result<Self, CheckpointError> {
        let ckpt = Self::load(dir)?;
        ckpt.check_config(dir, current, may_differ)?;
        Ok(ckpt)
    }
}

/// Every leaf where `checkpoint` and `current` differ, as dotted paths in sorted order,
/// skipping paths equal to or below an entry of `ignore`.
///
/// Objects are compared key by key (serde_json's map is ordered, so the result is
/// deterministic), arrays element by element (a length change is reported once, on the
/// array), and anything else by value.
pub fn config_differences(
    checkpoint: &Value,
    current: &Value,
    ignore: &[&str],
) -> Vec<ConfigDifference> {
    let mut out = Vec::new();
    diff_values("", checkpoint, current, ignore, &mut out);
    out
}

fn is_ignored(path: &str, ignore: &[&str]) -> bool {
    ignore.iter().any(|p| {
        path == *p
            || (path.starts_with(p)
                && matches!(path.as_bytes().get(p.len()), Some(b'.') | Some(b'[')))
    })
}

fn diff_values(path: &str, a: &Value, b: &Value, ignore: &[&str], out: &mut Vec<ConfigDifference>) {
    if !path.is_empty() && is_ignored(path, ignore) {
        return;
    }
    match (a, b) {
        (Value::Object(ma), Value::Object(mb)) => {
            let mut keys: Vec<&String> = ma.keys().chain(mb.keys()).collect();
            keys.sort();
            keys.dedup();
            for key in keys {
                let child = if path.is_empty() {
                    key.clone()
                } else {
                    format!("{path}.{key}")
                };
                let va = ma.get(key).unwrap_or(&Value::Null);
                let vb = mb.get(key).unwrap_or(&Value::Null);
                diff_values(&child, va, vb, ignore, out);
            }
        }
        (Value::Array(va), Value::Array(vb)) if va.len() == vb.len() => {
            for (i, (x, y)) in va.iter().zip(vb).enumerate() {
                diff_values(&format!("{path}[{i}]"), x, y, ignore, out);
            }
        }
        _ if a == b => {}
        _ => out.push(ConfigDifference {
            field: if path.is_empty() {
                "(root)".to_owned()
            } else {
                path.to_owned()
            },
            checkpoint: a.to_string(),
            current: b.to_string(),
        }),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::optim::ReduceLrOnPlateau;
    use rand::{Rng, SeedableRng};

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct TestConfig {
        lr: f64,
        seed: u64,
        network: TestNet,
        target: Vec<f64>,
        epochs: u64,
    }

    #[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
    struct TestNet {
        width: usize,
        depth: usize,
    }

    fn config() -> TestConfig {
        TestConfig {
            lr: 1e-3,
            seed: 7,
            network: TestNet {
                width: 16,
                depth: 3,
            },
            target: vec![2.0, 2.0, 2.0],
            epochs: 10,
        }
    }

    fn row(epoch: u64, loss: f64) -> EpochMetrics {
        EpochMetrics {
            epoch,
            train_loss: loss,
            val_loss: loss * 1.1,
            lr: 1e-3,
            wall_time_s: epoch as f64 * 0.5,
            work_units: epoch * 100,
            network_passes: epoch * 3,
            peak_heap_bytes: 1 << 20,
            fp_iters_mean: 12.5,
            fp_iters_max: 40,
            max_iter_hits: 0,
            cosine_jfb_implicit: if epoch.is_multiple_of(2) {
                Some(0.97)
            } else {
                None
            },
        }
    }

    fn checkpoint() -> Checkpoint<TestConfig> {
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let params: Vec<f64> = (0..257).map(|_| rng.random::<f64>() * 2.0 - 1.0).collect();
        let mut adam = Adam::new(params.len(), 1e-3);
        let mut p = params.clone();
        let g: Vec<f64> = (0..257).map(|_| rng.random::<f64>() - 0.5).collect();
        adam.step(&mut p, &g);
        let mut schedule = Schedule::Plateau(ReduceLrOnPlateau::new(0.5, 10, 1e-8));
        schedule.step(3.25, 1e-3);
        Checkpoint {
            format_version: CHECKPOINT_FORMAT_VERSION,
            config: config(),
            epoch: 2,
            params: p,
            adam,
            schedule,
            metrics: vec![row(1, 4.0), row(2, f64::NAN)],
            counters: Counters {
                wall_time_s: 1.0 / 3.0,
                work_units: 200,
                network_passes: 6,
            },
            extra: serde_json::json!({"warm_start": [0.5, -0.25]}),
        }
    }

    #[test]
    fn save_and_load_round_trip_exactly() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = checkpoint();
        let path = ckpt.save(dir.path()).unwrap();
        assert_eq!(path, dir.path().join("checkpoint.json"));
        let back = Checkpoint::<TestConfig>::load(dir.path()).unwrap();
        let bits = |v: &[f64]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
        assert_eq!(bits(&back.params), bits(&ckpt.params));
        assert_eq!(bits(&back.adam.m), bits(&ckpt.adam.m));
        assert_eq!(bits(&back.adam.v), bits(&ckpt.adam.v));
        assert_eq!(back.schedule, ckpt.schedule);
        assert_eq!(back.counters, ckpt.counters);
        assert_eq!(back.extra, ckpt.extra);
        assert!(back.metrics[1].train_loss.is_nan());
        assert_eq!(back.metrics[0], ckpt.metrics[0]);
        assert_eq!(back.config, ckpt.config);
    }

    #[test]
    fn missing_checkpoint_says_what_to_do() {
        let dir = tempfile::tempdir().unwrap();
        let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
        assert!(matches!(err, CheckpointError::Missing { .. }));
        let msg = err.to_string();
        assert!(
            msg.contains("checkpoint.json") && msg.contains("without --resume"),
            "{msg}"
        );
    }

    #[test]
    fn truncated_checkpoint_is_reported_as_corrupt() {
        let dir = tempfile::tempdir().unwrap();
        let ckpt = checkpoint();
        let path = ckpt.save(dir.path()).unwrap();
        let bytes = fs::read(&path).unwrap();
        fs::write(&path, &bytes[..bytes.len() / 2]).unwrap();
        let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
        assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");
        assert!(err.to_string().contains("not a valid checkpoint"));
    }

    /// Issue 25 (minor): a checkpoint parameter "NaN" exited 1 at the first epoch
    /// without naming checkpoint.json; it is refused at load, naming the file.
    #[test]
    fn item_minor_a_non_finite_checkpoint_parameter_names_the_checkpoint() {
        for bad in [f64::NAN, f64::INFINITY] {
            let dir = tempfile::tempdir().unwrap();
            let mut ckpt = checkpoint();
            ckpt.params[17] = bad;
            let path = ckpt.save(dir.path()).unwrap();
            let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
            assert!(matches!(err, CheckpointError::Corrupt { .. }), "{err}");
            let msg = err.to_string();
            assert!(msg.contains(&path.display().to_string()), "{msg}");
            assert!(msg.contains("parameter 17"), "{msg}");
            let e: crate::Error = err.into();
            assert_eq!(e.exit_code(), 2, "{e}");
        }
    }

    #[test]
    fn inconsistent_checkpoint_is_rejected() {
        let dir = tempfile::tempdir().unwrap();
        let mut ckpt = checkpoint();
        ckpt.adam.m.pop();
        ckpt.save(dir.path()).unwrap();
        let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
        assert!(err.to_string().contains("first-moment"), "{err}");

        let mut ckpt = checkpoint();
        ckpt.epoch = 3;
        ckpt.save(dir.path()).unwrap();
        let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
        assert!(err.to_string().contains("3 completed epochs"), "{err}");
    }

    #[test]
    fn other_format_version_is_refused() {
        let dir = tempfile::tempdir().unwrap();
        let mut ckpt = checkpoint();
        ckpt.format_version = 99;
        ckpt.save(dir.path()).unwrap();
        let err = Checkpoint::<TestConfig>::load(dir.path()).unwrap_err();
        assert!(
            matches!(err, CheckpointError::Version { found: 99, .. }),
            "{err}"
        );
    }

    #[test]
    fn config_mismatch_names_the_fields() {
        let dir = tempfile::tempdir().unwrap();
        checkpoint().save(dir.path()).unwrap();
        let mut current = config();
        current.lr = 1e-2;
        current.network.width = 32;
        current.target[1] = 3.0;
        current.epochs = 20;
        let err = Checkpoint::<TestConfig>::load_for_resume(dir.path(), &current, &["epochs"])
            .unwrap_err();
        match &err {
            CheckpointError::ConfigMismatch { differences, .. } => {
                let fields: Vec<&str> = differences.iter().map(|d| d.field.as_str()).collect();
                assert_eq!(fields, vec!["lr", "network.width", "target[1]"]);
                assert_eq!(differences[0].checkpoint, "0.001");
                assert_eq!(differences[0].current, "0.01");
            }
            other => panic!("unexpected {other}"),
        }
        assert!(err
            .to_string()
            .contains("`network.width` is 16 in the checkpoint but 32 now"));
        // Only the ignored field differs: accepted.
        let mut current = config();
        current.epochs = 20;
        assert!(
            Checkpoint::<TestConfig>::load_for_resume(dir.path(), &current, &["epochs"]).is_ok()
        );
    }

    #[test]
    fn ignore_prefixes_cover_children_only() {
        let a = serde_json::json!({"net": {"width": 1}, "network": 2});
        let b = serde_json::json!({"net": {"width": 3}, "network": 4});
        let d = config_differences(&a, &b, &["net"]);
        assert_eq!(d.len(), 1);
        assert_eq!(d[0].field, "network");
    }

    #[test]
    fn float_serde_handles_non_finite_values() {
        #[derive(Serialize, Deserialize, Debug)]
        struct S {
            #[serde(with = "float_serde")]
            a: f64,
            #[serde(with = "float_serde::option")]
            b: Option<f64>,
            #[serde(with = "float_serde::option")]
            c: Option<f64>,
            #[serde(with = "float_serde::vec")]
            d: Vec<f64>,
        }
        let s = S {
            a: f64::NAN,
            b: Some(f64::NEG_INFINITY),
            c: None,
            d: vec![1.5, f64::INFINITY, 0.1],
        };
        let json = serde_json::to_string(&s).unwrap();
        assert_eq!(
            json,
            r#"{"a":"NaN","b":"-inf","c":null,"d":[1.5,"inf",0.1]}"#
        );
        let back: S = serde_json::from_str(&json).unwrap();
        assert!(back.a.is_nan());
        assert_eq!(back.b, Some(f64::NEG_INFINITY));
        assert_eq!(back.c, None);
        assert_eq!(back.d[1], f64::INFINITY);
        assert_eq!(back.d[2], 0.1);
        // Integers and plain serde_json's null are accepted too.
        let back: S = serde_json::from_str(r#"{"a":null,"b":3,"c":null,"d":[1,2]}"#).unwrap();
        assert!(back.a.is_nan());
        assert_eq!(back.b, Some(3.0));
        assert_eq!(back.d, vec![1.0, 2.0]);
        assert!(serde_json::from_str::<S>(r#"{"a":"x","b":null,"c":null,"d":[]}"#).is_err());
    }
}

//! Several short starts, the best one continued (`train --starts K --start-epochs E`).
//!
//! Where a problem's training converges to solutions of different quality depending on
//! the seed (the 20 bicycles: held-out ratios 1.021–1.039 over three seeds,
//! docs/RESULTS.md 8.3), a run can try several and keep one. Candidate j is the plain
//! run of seed s_j ([`candidate_seed`]; s_0 is the run's own seed), trained for E
//! epochs of the run's schedule (the cosine's period stays the whole run's). After all
//! K, each candidate's parameters θ_j are scored by the loss on **one shared validation
//! set** (the run's, so the scores compare), and the lowest (ties: the earlier) is
//! continued to the run's last epoch:
//!
//! ```text
//! j* = argmin_j  J_val(θ_j after E epochs),     then epochs E + 1 … N from θ_{j*}
//! ```
//!
//! The continuation is candidate j*'s own run going on, so the trained weights are,
//! bit for bit, those of `train --seed s_{j*}` with the same flags (validation is
//! reporting only and does not change them). The run's time and work counters include
//! every candidate's. `starts.json` in the run directory lists the candidates, their
//! seeds and scores, and the one continued.
//!
//! An interrupted run resumes where it stopped (`--resume`): the checkpoint holds the
//! candidate in training and, in [`Checkpoint::extra`], the scores so far and the best
//! finished candidate's complete state.

use serde::{Deserialize, Serialize};

use crate::checkpoint::{Checkpoint, Counters};
pub use crate::config::StartsConfig;
use crate::error::Error;
use crate::metrics::EpochMetrics;
use crate::optim::{Adam, Schedule};
use host_support::states::epoch_seed;

/// Salt of the candidates' seeds, so that they are not the seeds of the run's epochs.
const SEED_SALT: u64 = 0x5354_4152_5453_0001;

/// The seed of candidate `j`: the run's own for j = 0 (so the first candidate is the
/// run without a multi-start), a derived one for the others.
pub fn candidate_seed(seed: u64, j: usize) -> u64 {
    if j == 0 {
        seed
    } else {
        epoch_seed(seed ^ SEED_SALT, j as u64)
    }
}

/// The state of one candidate's run: what a checkpoint stores of it.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct RunState {
    /// Completed epochs.
    pub epoch: u64,
    /// θ (the optimiser's parameters).
    pub params: Vec<f64>,
    /// The optimiser.
    pub adam: Adam,
    /// The learning-rate schedule.
    pub schedule: Schedule,
    /// One row per completed epoch.
    pub metrics: Vec<EpochMetrics>,
    /// Time and work so far.
    pub counters: Counters,
}

impl RunState {
    /// The state a checkpoint holds.
    pub fn from_checkpoint<C>(c: Checkpoint<C>) -> Self {
        Self {
            epoch: c.epoch,
            params: c.params,
            adam: c.adam,
            schedule: c.schedule,
            metrics: c.metrics,
            counters: c.counters,
        }
    }
}

/// One finished candidate.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CandidateRecord {
    /// j.
    pub candidate: usize,
    /// s_j: `train --seed s_j` is this candidate's run.
    pub seed: u64,
    /// The loss on the run's validation set at θ_j after E epochs (what selects).
    #[serde(with = "host_support::float_serde")]
    pub validation_loss: f64,
    /// Its own time and work.
    pub counters: Counters,
}

/// Where a multi-start run is: kept in the checkpoint's `extra` under `"starts"`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct StartsProgress {
    /// The candidate whose state the checkpoint holds; `count` once the selection is
    /// made (the checkpoint then holds the continued run).
    pub current: usize,
    /// The candidates finished so far, in order.
    pub finished: Vec<CandidateRecord>,
    /// The best finished candidate so far and its state after E epochs (`None` before
    /// the first finishes, and after the selection).
    pub best: Option<(usize, RunState)>,
    /// j*, once chosen.
    pub chosen: Option<usize>,
}

impl StartsProgress {
    /// A run that has not started.
    pub fn new() -> Self {
        Self {
            current: 0,
            finished: Vec::new(),
            best: None,
            chosen: None,
        }
    }

    /// The progress recorded in a checkpoint's `extra`.
    pub fn from_extra(extra: &serde_json::Value) -> Result<Self, Error> {
        let value = extra.get("starts").ok_or_else(|| {
            Error::runtime(
                "the checkpoint of a run with --starts has no record of its starts; it was written by a run without --starts: resume it with the flags it was started with",
            )
        })?;
        serde_json::from_value(value.clone()).map_err(|e| {
            Error::runtime(format!(
                "the checkpoint's record of its starts cannot be read ({e}); start the run again in another --out directory"
            ))
        })
    }

    /// This progress as a checkpoint's `extra`.
    pub fn to_extra(&self) -> Result<serde_json::Value, Error> {
        let value = serde_json::to_value(self)
            .map_err(|e| Error::runtime(format!("the starts' record cannot be written: {e}")))?;
        Ok(serde_json::json!({ "starts": value }))
    }

    /// Records candidate `j`, finished with `state` and validation loss `score`, and
    /// keeps it if it is the best so far (strictly lower: ties keep the earlier).
    pub fn finish(&mut self, j: usize, seed: u64, score: f64, state: RunState) {
        self.finished.push(CandidateRecord {
            candidate: j,
            seed,
            validation_loss: score,
            counters: state.counters.clone(),
        });
        let better = match &self.best {
            None => true,
            Some((b, _)) => {
                let best_score = self
                    .finished
                    .iter()
                    .find(|r| r.candidate == *b)
                    .map_or(f64::INFINITY, |r| r.validation_loss);
                // A NaN score never wins; any finite one beats a NaN best.
                score < best_score || (best_score.is_nan() && !score.is_nan())
            }
        };
        if better {
            self.best = Some((j, state));
        }
        self.current = j + 1;
    }

    /// The selection: the best candidate's state, with every other candidate's time and
    /// work added to its counters, and j*.
    pub fn select(&mut self) -> Result<(usize, RunState), Error> {
        let (j, mut state) = self
            .best
            .take()
            .ok_or_else(|| Error::runtime("no candidate of --starts finished"))?;
        for r in self.finished.iter().filter(|r| r.candidate != j) {
            state.counters.wall_time_s += r.counters.wall_time_s;
            state.counters.work_units += r.counters.work_units;
            state.counters.network_passes += r.counters.network_passes;
        }
        self.chosen = Some(j);
        Ok((j, state))
    }
}

impl Default for StartsProgress {
    fn default() -> Self {
        Self::new()
    }
}

/// The report written to `starts.json`.
#[derive(Clone, Debug, Serialize)]
pub struct StartsReport<'a> {
    /// K and E.
    pub config: StartsConfig,
    /// Every candidate, in order.
    pub candidates: &'a [CandidateRecord],
    /// j*, the candidate continued.
    pub chosen: usize,
    /// Its seed: `train --seed` with it and the run's other flags gives the same weights.
    pub chosen_seed: u64,
}

#[cfg(test)]
mod tests {
    use super::*;

    fn state(epoch: u64, wall: f64) -> RunState {
        RunState {
            epoch,
            params: vec![epoch as f64],
            adam: Adam::new(1, 1e-3),
            schedule: Schedule::Constant,
            metrics: Vec::new(),
            counters: Counters {
                wall_time_s: wall,
                work_units: 10,
                network_passes: 2,
            },
        }
    }

    #[test]
    fn the_first_candidate_is_the_run_and_the_others_differ() {
        assert_eq!(candidate_seed(7, 0), 7);
        let seeds: Vec<u64> = (0..6).map(|j| candidate_seed(7, j)).collect();
        for (a, sa) in seeds.iter().enumerate() {
            for sb in &seeds[a + 1..] {
                assert_ne!(sa, sb);
            }
        }
        // Not the seeds of the run's own epochs either.
        assert_ne!(candidate_seed(7, 1), epoch_seed(7, 1));
    }

    #[test]
    fn the_lowest_score_wins_ties_keep_the_earlier_and_nan_never_wins() {
        let mut p = StartsProgress::new();
        p.finish(0, 10, f64::NAN, state(5, 1.0));
        p.finish(1, 11, 3.0, state(5, 2.0));
        p.finish(2, 12, 2.5, state(5, 4.0));
        p.finish(3, 13, 2.5, state(5, 8.0));
        p.finish(4, 14, f64::NAN, state(5, 16.0));
        assert_eq!(p.current, 5);
        let (j, s) = p.select().unwrap();
        assert_eq!(j, 2);
        assert_eq!(p.chosen, Some(2));
        // Every candidate's time and work is in the continued run's counters.
        assert_eq!(s.counters.wall_time_s, 31.0);
        assert_eq!(s.counters.work_units, 50);
        assert_eq!(s.counters.network_passes, 10);
        assert_eq!(p.finished.len(), 5);
    }

    #[test]
    fn the_progress_round_trips_through_a_checkpoint_extra() {
        let mut p = StartsProgress::new();
        p.finish(0, 10, 1.25, state(3, 0.5));
        let back = StartsProgress::from_extra(&p.to_extra().unwrap()).unwrap();
        assert_eq!(back, p);
        assert!(StartsProgress::from_extra(&serde_json::Value::Null).is_err());
        let mut none = StartsProgress::new();
        assert!(none.select().is_err());
    }
}

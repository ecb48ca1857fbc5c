//! The optimizer and the learning-rate schedules, bit-compatible with PyTorch.
//!
//! The paper trains with `torch.optim.Adam` and, for the bicycles,
//! `torch.optim.lr_scheduler.ReduceLROnPlateau`. Reproducing its training curves needs the
//! same update rules, including the details that change results: Adam's bias correction
//! and order of floating-point operations (PyTorch's single-tensor CPU path, the one used
//! for CPU tensors), and the plateau scheduler's relative threshold, its strict
//! `> patience` test and its `eps` that suppresses negligible reductions.
//!
//! All state is plain data with serde derives, so a checkpoint restores it exactly and a
//! resumed run continues bit for bit.

use serde::{Deserialize, Serialize};

use host_support::float_serde;

/// Adam (Kingma & Ba) exactly as `torch.optim.Adam` with `weight_decay = 0`,
/// `amsgrad = False`, `maximize = False`, on the single-tensor code path.
///
/// Per step t (starting at 1), per coordinate, in this order:
///
/// ```text
/// m ← m + (1 − β₁)(g − m)                  (torch's lerp_, weight 1 − β₁ < 0.5)
/// v ← β₂ v + ((1 − β₂) g) g                (mul_ then addcmul_)
/// step_size = lr / (1 − β₁ᵗ)
/// denom     = √v / √(1 − β₂ᵗ) + ε
/// θ ← θ + ((−step_size) m) / denom         (addcdiv_)
/// ```
///
/// The powers use `powf` (C `pow`, as Python's `**`), not repeated multiplication, so the
/// bias corrections match PyTorch to the last bit.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Adam {
    /// Learning rate. Schedules change it between steps.
    pub lr: f64,
    /// Decay rate of the first-moment estimate (PyTorch default 0.9).
    pub beta1: f64,
    /// Decay rate of the second-moment estimate (PyTorch default 0.999).
    pub beta2: f64,
    /// Added to the denominator for numerical stability (PyTorch default 1e-8).
    pub eps: f64,
    /// First-moment estimate, one per parameter.
    #[serde(with = "float_serde::vec")]
    pub m: Vec<f64>,
    /// Second-moment estimate, one per parameter.
    #[serde(with = "float_serde::vec")]
    pub v: Vec<f64>,
    /// Number of steps taken so far (PyTorch's `state['step']`).
    pub step: u64,
}

impl Adam {
    /// A fresh optimizer for `n_params` parameters with PyTorch's default betas and eps.
    pub fn new(n_params: usize, lr: f64) -> Self {
        Self {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            m: vec![0.0; n_params],
            v: vec![0.0; n_params],
            step: 0,
        }
    }

    /// Number of parameters this optimizer was created for.
    pub fn len(&self) -> usize {
        self.m.len()
    }

    /// True when the optimizer holds no parameters.
    pub fn is_empty(&self) -> bool {
        self.m.is_empty()
    }

    /// Checks that the state fits `n_params` parameters (used when restoring a checkpoint,
    /// whose content comes from a file).
    pub fn check_len(&self, n_params: usize) -> Result<(), String> {
        if self.m.len() != n_params || self.v.len() != n_params {
            return Err(format!(
                "Adam state has {} first-moment and {} second-moment entries but the model has {} parameters",
                self.m.len(),
                self.v.len(),
                n_params
            ));
        }
        Ok(())
    }

    /// Checks a state read from outside (a checkpoint) for values that no run of Adam
    /// produces: a rate that is negative or not finite, betas outside [0, 1), an eps that
    /// is not positive, moments that are not finite (or a negative second moment), a step
    /// count beyond 2⁵³ (where the bias correction's powers stop being exact). (A
    /// checkpoint edited to lr = −1 trained uphill and exited 0.)
    pub fn check_state(&self) -> Result<(), String> {
        if !(self.lr.is_finite() && self.lr >= 0.0) {
            return Err(format!(
                "the Adam learning rate is {}, not a finite number ≥ 0",
                self.lr
            ));
        }
        for (name, beta) in [("beta1", self.beta1), ("beta2", self.beta2)] {
            if !(0.0..1.0).contains(&beta) {
                return Err(format!("Adam's {name} is {beta}, not in [0, 1)"));
            }
        }
        if !(self.eps.is_finite() && self.eps > 0.0) {
            return Err(format!(
                "Adam's eps is {}, not a finite number > 0",
                self.eps
            ));
        }
        if let Some((i, m)) = self.m.iter().enumerate().find(|(_, m)| !m.is_finite()) {
            return Err(format!("Adam's first moment {i} is {m}, not finite"));
        }
        if let Some((i, v)) = self
            .v
            .iter()
            .enumerate()
            .find(|(_, v)| !(v.is_finite() && **v >= 0.0))
        {
            return Err(format!(
                "Adam's second moment {i} is {v}, not a finite number ≥ 0"
            ));
        }
        if self.step > 1 << 53 {
            return Err(format!("the Adam step count {} is beyond 2^53", self.step));
        }
        Ok(())
    }

    /// One Adam update of `params` along the loss gradient `grad` (descent).
    ///
    /// # Panics
    /// If `params` or `grad` do not have the length given to [`Adam::new`]: that is a
    /// programming error, not bad input.
    pub fn step(&mut self, params: &mut [f64], grad: &[f64]) {
        assert_eq!(params.len(), self.m.len(), "Adam: parameter count changed");
        assert_eq!(grad.len(), self.m.len(), "Adam: gradient length differs");
        self.step += 1;
        let t = self.step as f64;
        let one_minus_b1 = 1.0 - self.beta1;
        let one_minus_b2 = 1.0 - self.beta2;
        let bias_correction1 = 1.0 - self.beta1.powf(t);
        let bias_correction2 = 1.0 - self.beta2.powf(t);
        let step_size = self.lr / bias_correction1;
        let bias_correction2_sqrt = bias_correction2.sqrt();
        for (((p, &g), m), v) in params
            .iter_mut()
            .zip(grad)
            .zip(self.m.iter_mut())
            .zip(self.v.iter_mut())
        {
            // torch.lerp with weight < 0.5 evaluates self + weight * (end - self).
            *m += one_minus_b1 * (g - *m);
            *v = *v * self.beta2 + one_minus_b2 * g * g;
            let denom = v.sqrt() / bias_correction2_sqrt + self.eps;
            *p += (-step_size * *m) / denom;
        }
    }
}

/// `torch.optim.lr_scheduler.ReduceLROnPlateau` in `mode='min'`, `threshold_mode='rel'`.
///
/// Call [`ReduceLrOnPlateau::step`] once per epoch with that epoch's training loss. An
/// epoch is an improvement when `loss < best · (1 − threshold)`; otherwise it is a bad
/// epoch. When the number of consecutive bad epochs exceeds `patience` (strictly), the
/// learning rate becomes `max(lr · factor, min_lr)` — unless that changes it by no more
/// than `eps`, in which case it is left alone, as PyTorch does — and the bad-epoch count
/// restarts. A NaN loss is never an improvement.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ReduceLrOnPlateau {
    /// Multiplier applied to the learning rate on a plateau (0 < factor < 1).
    pub factor: f64,
    /// Number of bad epochs tolerated before reducing.
    pub patience: u64,
    /// Lower bound of the learning rate.
    pub min_lr: f64,
    /// Relative improvement that counts (PyTorch default 1e-4).
    pub threshold: f64,
    /// Epochs to wait after a reduction before counting bad epochs again (default 0).
    pub cooldown: u64,
    /// Reductions smaller than this are skipped (PyTorch default 1e-8).
    pub eps: f64,
    /// Best loss seen so far; `None` before the first epoch (PyTorch's `inf`, which JSON
    /// cannot hold).
    #[serde(with = "float_serde::option")]
    pub best: Option<f64>,
    /// Consecutive epochs without improvement.
    pub num_bad_epochs: u64,
    /// Remaining cooldown epochs.
    pub cooldown_counter: u64,
    /// Number of times `step` has been called.
    pub last_epoch: u64,
}

impl ReduceLrOnPlateau {
    /// A scheduler with the given factor, patience and floor, and PyTorch's defaults for
    /// the rest (`threshold = 1e-4` relative, `cooldown = 0`, `eps = 1e-8`).
    pub fn new(factor: f64, patience: u64, min_lr: f64) -> Self {
        Self {
            factor,
            patience,
            min_lr,
            threshold: 1e-4,
            cooldown: 0,
            eps: 1e-8,
            best: None,
            num_bad_epochs: 0,
            cooldown_counter: 0,
            last_epoch: 0,
        }
    }

    /// Whether `loss` improves on the best loss by the relative threshold.
    fn is_better(&self, loss: f64) -> bool {
        let best = self.best.unwrap_or(f64::INFINITY);
        loss < best * (1.0 - self.threshold)
    }

    /// Records one epoch's training loss and returns the learning rate for the next epoch,
    /// given the rate `lr` used in this one.
    pub fn step(&mut self, loss: f64, lr: f64) -> f64 {
        self.last_epoch += 1;
        if self.is_better(loss) {
            self.best = Some(loss);
            self.num_bad_epochs = 0;
        } else {
            self.num_bad_epochs += 1;
        }
        if self.cooldown_counter > 0 {
            self.cooldown_counter -= 1;
            // Bad epochs during the cooldown do not count.
            self.num_bad_epochs = 0;
        }
        let mut next = lr;
        if self.num_bad_epochs > self.patience {
            let reduced = (lr * self.factor).max(self.min_lr);
            if lr - reduced > self.eps {
                next = reduced;
            }
            self.cooldown_counter = self.cooldown;
            self.num_bad_epochs = 0;
        }
        next
    }
}

/// Cosine annealing, with optional warm restarts (SGDR, Loshchilov and Hutter 2017;
/// PyTorch's `CosineAnnealingLR` and `CosineAnnealingWarmRestarts`).
///
/// In epoch e (counted from 0) of a cycle of length T_i,
///
/// ```text
/// lr(e) = min_lr + ½ (base_lr − min_lr) (1 + cos(π e / T_i))
/// ```
///
/// Without restarts there is one cycle of `period` epochs and the rate stays at `min_lr`
/// after it. With restarts the cycles are `period`, `period · mult`, `period · mult²`, …
/// and each begins again at `base_lr`. The schedule depends only on the epoch count, not
/// on the loss, so it cannot stall the step size on a noisy loss as the plateau rule can.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CosineAnnealing {
    /// The rate at the start of every cycle.
    pub base_lr: f64,
    /// The rate at the end of a cycle.
    pub min_lr: f64,
    /// Length of the first cycle in epochs (≥ 1).
    pub period: u64,
    /// Growth of the cycle length at each restart (≥ 1); `None` = no restarts.
    pub restart_mult: Option<u64>,
    /// Number of times `step` has been called.
    pub last_epoch: u64,
}

impl CosineAnnealing {
    /// A schedule from `base_lr` to `min_lr` over `period` epochs (`period` 0 counts as 1).
    pub fn new(base_lr: f64, min_lr: f64, period: u64, restart_mult: Option<u64>) -> Self {
        Self {
            base_lr,
            min_lr,
            period: period.max(1),
            restart_mult: restart_mult.map(|m| m.max(1)),
            last_epoch: 0,
        }
    }

    /// The rate of epoch `e` (0-based).
    pub fn rate(&self, e: u64) -> f64 {
        let (mut e, mut len) = (e, self.period);
        match self.restart_mult {
            None => e = e.min(len),
            Some(mult) => {
                while e >= len {
                    e -= len;
                    len = len.saturating_mul(mult);
                }
            }
        }
        let phase = core::f64::consts::PI * e as f64 / len as f64;
        self.min_lr + 0.5 * (self.base_lr - self.min_lr) * (1.0 + phase.cos())
    }

    /// Records one epoch and returns the rate of the next.
    pub fn step(&mut self) -> f64 {
        self.last_epoch += 1;
        self.rate(self.last_epoch)
    }
}

/// The learning-rate schedule of a run.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Schedule {
    /// The learning rate never changes (the quadrotor preset).
    Constant,
    /// Reduce on plateaus of the training loss (the paper's bicycle schedule).
    Plateau(ReduceLrOnPlateau),
    /// Cosine annealing, optionally with warm restarts.
    Cosine(CosineAnnealing),
}

impl Schedule {
    /// Records one epoch's training loss and returns the learning rate for the next epoch.
    pub fn step(&mut self, train_loss: f64, lr: f64) -> f64 {
        match self {
            Schedule::Constant => lr,
            Schedule::Plateau(p) => p.step(train_loss, lr),
            Schedule::Cosine(c) => c.step(),
        }
    }

    /// Convenience: steps the schedule and writes the new rate into the optimizer.
    pub fn step_adam(&mut self, train_loss: f64, adam: &mut Adam) {
        adam.lr = self.step(train_loss, adam.lr);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn first_adam_step_matches_hand_computation() {
        // g = 0.5, lr = 0.1: m₁ = 0.05, v₁ = 0.00025, bias corrections 0.1 and 0.001,
        // step size 1, denom = 0.5 + 1e-8, so θ₁ = 1 − 0.05 / (0.5 + 1e-8).
        let mut adam = Adam::new(1, 0.1);
        let mut p = [1.0];
        adam.step(&mut p, &[0.5]);
        assert!((adam.m[0] - 0.05).abs() < 1e-16);
        assert!((adam.v[0] - 0.00025).abs() < 1e-18);
        let expected = 1.0 - 0.05 / (0.5 + 1e-8);
        assert!((p[0] - expected).abs() < 1e-15, "{} vs {expected}", p[0]);
        // The first step of Adam moves each coordinate by ≈ lr against the gradient sign.
        assert!((p[0] - 0.9).abs() < 1e-7);
    }

    #[test]
    fn second_adam_step_matches_hand_computation() {
        // Step 2 with g = −1: m₂ = 0.9·0.05 − 0.1 = −0.055,
        // v₂ = 0.999·0.00025 + 0.001 = 0.00124975, bias corrections 0.19 and 0.001999.
        let mut adam = Adam::new(1, 0.1);
        let mut p = [1.0];
        adam.step(&mut p, &[0.5]);
        let p1 = p[0];
        adam.step(&mut p, &[-1.0]);
        assert!((adam.m[0] + 0.055).abs() < 1e-16);
        assert!((adam.v[0] - 0.00124975).abs() < 1e-17);
        let denom = (0.00124975f64).sqrt() / (0.001999f64).sqrt() + 1e-8;
        let expected = p1 + (0.1 / 0.19) * 0.055 / denom;
        assert!((p[0] - expected).abs() < 1e-14, "{} vs {expected}", p[0]);
        assert_eq!(adam.step, 2);
    }

    #[test]
    fn adam_minimizes_a_quadratic() {
        // f(θ) = Σ cᵢ (θᵢ − tᵢ)², badly scaled on purpose.
        let c = [1.0, 10.0, 0.1];
        let target = [3.0, -2.0, 0.5];
        let mut theta = [0.0; 3];
        let mut adam = Adam::new(3, 0.05);
        for _ in 0..5000 {
            let g: Vec<f64> = (0..3)
                .map(|i| 2.0 * c[i] * (theta[i] - target[i]))
                .collect();
            adam.step(&mut theta, &g);
        }
        for i in 0..3 {
            assert!((theta[i] - target[i]).abs() < 1e-3, "θ{i} = {}", theta[i]);
        }
    }

    #[test]
    fn adam_state_length_is_checked() {
        let adam = Adam::new(4, 1e-3);
        assert!(adam.check_len(4).is_ok());
        assert!(adam.check_len(5).unwrap_err().contains("5 parameters"));
    }

    #[test]
    fn plateau_lr_sequence_follows_pytorch_rules() {
        // patience 2, factor 0.5, floor 0.2, threshold 1e-4 relative. By hand:
        //  e1 10      best=10 (anything beats inf)     lr 1
        //  e2 9       9 < 10·0.9999 → best=9            lr 1
        //  e3-e4 9    bad 1, 2 (2 > 2 is false)         lr 1
        //  e5 9       bad 3 > 2 → lr 0.5, bad 0         lr 0.5
        //  e6 8.9995  not < 9·0.9999 = 8.9991 → bad 1   lr 0.5
        //  e7 8.999   < 8.9991 → best, bad 0            lr 0.5
        //  e8-e10 9.5 bad 1, 2, 3 → lr 0.25             lr 0.25 after e10
        //  e11-e13 NaN (never better) → max(0.125, 0.2) = 0.2 after e13
        //  e14-e16 9.5 → max(0.1, 0.2) = 0.2, change 0 ≤ eps: unchanged
        let losses = [
            10.0,
            9.0,
            9.0,
            9.0,
            9.0,
            8.9995,
            8.999,
            9.5,
            9.5,
            9.5,
            f64::NAN,
            f64::NAN,
            f64::NAN,
            9.5,
            9.5,
            9.5,
        ];
        let expected = [
            1.0, 1.0, 1.0, 1.0, 0.5, 0.5, 0.5, 0.5, 0.5, 0.25, 0.25, 0.25, 0.2, 0.2, 0.2, 0.2,
        ];
        let mut sched = Schedule::Plateau(ReduceLrOnPlateau::new(0.5, 2, 0.2));
        let mut lr = 1.0;
        let mut got = Vec::new();
        for &loss in &losses {
            lr = sched.step(loss, lr);
            got.push(lr);
        }
        assert_eq!(got, expected);
        match sched {
            Schedule::Plateau(p) => {
                assert_eq!(p.best, Some(8.999));
                assert_eq!(p.last_epoch, 16);
            }
            other => panic!("expected plateau, got {other:?}"),
        }
    }

    #[test]
    fn plateau_skips_reductions_below_eps() {
        // 1.5e-8 → max(0.75e-8, 1e-8) = 1e-8 is a change of 5e-9 ≤ eps = 1e-8: skipped.
        let mut p = ReduceLrOnPlateau::new(0.5, 0, 1e-8);
        assert_eq!(p.step(1.0, 1.5e-8), 1.5e-8);
        assert_eq!(p.step(1.0, 1.5e-8), 1.5e-8);
        // 4e-8 → 2e-8 is a change of 2e-8 > eps: applied.
        assert_eq!(p.step(1.0, 4e-8), 2e-8);
    }

    #[test]
    fn plateau_cooldown_suspends_counting() {
        // patience 0, cooldown 2: reduce, then two epochs in which bad epochs do not count.
        let mut p = ReduceLrOnPlateau::new(0.5, 0, 0.0);
        p.cooldown = 2;
        let lrs: Vec<f64> = {
            let mut lr = 1.0;
            [5.0, 5.0, 5.0, 5.0, 5.0]
                .iter()
                .map(|&l| {
                    lr = p.step(l, lr);
                    lr
                })
                .collect()
        };
        // e1 best; e2 bad 1 > 0 → 0.5, cooldown 2; e3, e4 in cooldown; e5 bad → 0.25.
        assert_eq!(lrs, vec![1.0, 0.5, 0.5, 0.5, 0.25]);
    }

    #[test]
    fn cosine_follows_the_closed_form_and_ends_at_the_floor() {
        let mut c = CosineAnnealing::new(1e-2, 1e-4, 10, None);
        assert_eq!(c.rate(0), 1e-2);
        // Half way the rate is the mean of the two ends.
        assert!((c.rate(5) - 0.5 * (1e-2 + 1e-4)).abs() < 1e-15);
        let rates: Vec<f64> = (0..12).map(|_| c.step()).collect();
        for w in rates.windows(2) {
            assert!(w[1] <= w[0], "not monotone: {rates:?}");
        }
        // After the period the floor is held.
        assert_eq!(rates[9], 1e-4);
        assert_eq!(rates[11], 1e-4);
    }

    #[test]
    fn warm_restarts_start_again_with_growing_cycles() {
        let c = CosineAnnealing::new(1.0, 0.0, 4, Some(2));
        // Cycles of 4, 8, 16 epochs start at epochs 0, 4, 12.
        for start in [0, 4, 12] {
            assert_eq!(c.rate(start), 1.0, "epoch {start}");
        }
        assert!((c.rate(2) - 0.5).abs() < 1e-15);
        assert!((c.rate(8) - 0.5).abs() < 1e-15); // the middle of the 8-epoch cycle
        assert!(c.rate(11) < 0.05 && c.rate(11) > 0.0);
    }

    #[test]
    fn constant_schedule_never_changes() {
        let mut s = Schedule::Constant;
        let mut adam = Adam::new(1, 1e-3);
        for loss in [1.0, 2.0, 3.0, f64::NAN] {
            s.step_adam(loss, &mut adam);
        }
        assert_eq!(adam.lr, 1e-3);
    }

    #[test]
    fn state_survives_a_json_round_trip() {
        let mut adam = Adam::new(3, 1e-2);
        let mut p = [0.3, -0.2, 0.1];
        adam.step(&mut p, &[0.1, 1.0 / 3.0, -7.0]);
        let json = serde_json::to_string(&adam).unwrap();
        let back: Adam = serde_json::from_str(&json).unwrap();
        assert_eq!(back, adam);

        let mut sched = Schedule::Plateau(ReduceLrOnPlateau::new(0.5, 10, 1e-8));
        sched.step(0.123456789, 1e-2);
        let json = serde_json::to_string(&sched).unwrap();
        assert!(json.contains("\"kind\":\"plateau\""), "{json}");
        let back: Schedule = serde_json::from_str(&json).unwrap();
        assert_eq!(back, sched);
    }
}

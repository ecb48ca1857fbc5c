//! The epoch progress bar of `train`.
//!
//! Shows `epoch/total`, elapsed time, ETA and a message with the latest training loss and
//! learning rate. It draws to stderr with indicatif's default behaviour, which hides the
//! bar when stderr is not a terminal (a pipe, a CI log), so logs are not flooded with
//! redraws; `--quiet` hides it unconditionally, for scripts.

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

/// The bar layout: elapsed time, bar, `epoch/total`, ETA, then the loss message.
pub const TEMPLATE: &str =
    "[{elapsed_precise}] {bar:30.cyan/blue} epoch {pos}/{len} ETA {eta_precise} {msg}";

/// A progress bar over the epochs of a training run.
#[derive(Debug)]
pub struct EpochProgress {
    bar: ProgressBar,
}

/// The bar's message for a training loss and learning rate, e.g.
/// `loss 1.234568e-2 lr 1.0e-3`.
pub fn format_message(train_loss: f64, lr: f64) -> String {
    format!("loss {train_loss:.6e} lr {lr:.1e}")
}

impl EpochProgress {
    /// A bar for a run of `total_epochs`, of which `completed_epochs` are already done (a
    /// resumed run). With `quiet` nothing is ever drawn.
    pub fn new(total_epochs: u64, completed_epochs: u64, quiet: bool) -> Self {
        let target = if quiet {
            ProgressDrawTarget::hidden()
        } else {
            ProgressDrawTarget::stderr()
        };
        let bar = ProgressBar::with_draw_target(Some(total_epochs), target);
        // The template is a constant checked by a unit test; fall back to the default
        // style rather than fail a training run over a cosmetic problem.
        if let Ok(style) = ProgressStyle::with_template(TEMPLATE) {
            bar.set_style(style.progress_chars("=> "));
        }
        bar.set_position(completed_epochs.min(total_epochs));
        // Epochs completed before a resume took no time in this process: without a reset
        // the ETA would assume they did.
        bar.reset_eta();
        Self { bar }
    }

    /// Records that epoch `epoch` (1-based) has completed with this loss and learning
    /// rate.
    pub fn epoch_done(&self, epoch: u64, train_loss: f64, lr: f64) {
        self.bar.set_message(format_message(train_loss, lr));
        self.bar.set_position(epoch);
    }

    /// Prints a line above the bar without garbling it (nothing when hidden).
    pub fn println(&self, line: impl AsRef<str>) {
        self.bar.println(line);
    }

    /// Whether the bar draws nothing (quiet, or stderr is not a terminal).
    pub fn is_hidden(&self) -> bool {
        self.bar.is_hidden()
    }

    /// Current position (epochs completed).
    pub fn position(&self) -> u64 {
        self.bar.position()
    }

    /// The current message.
    pub fn message(&self) -> String {
        self.bar.message()
    }

    /// Removes the bar (a stage of the run is over and another bar follows).
    pub fn finish_and_clear(&self) {
        self.bar.finish_and_clear();
    }

    /// Leaves the bar at its final state with a closing message.
    pub fn finish(&self, msg: impl Into<String>) {
        self.bar.finish_with_message(msg.into());
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn template_is_valid() {
        assert!(ProgressStyle::with_template(TEMPLATE).is_ok());
    }

    #[test]
    fn quiet_bar_is_hidden_and_still_tracks_state() {
        let p = EpochProgress::new(10, 3, true);
        assert!(p.is_hidden());
        assert_eq!(p.position(), 3);
        p.epoch_done(4, 0.012345678, 1e-3);
        assert_eq!(p.position(), 4);
        assert_eq!(p.message(), "loss 1.234568e-2 lr 1.0e-3");
        p.finish("done");
    }

    #[test]
    fn resumed_position_is_capped_at_the_total() {
        let p = EpochProgress::new(5, 9, true);
        assert_eq!(p.position(), 5);
    }

    #[test]
    fn message_shows_non_finite_losses() {
        assert_eq!(format_message(f64::NAN, 0.5), "loss NaN lr 5.0e-1");
    }
}

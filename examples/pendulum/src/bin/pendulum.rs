//! The pendulum's own program: every tool of this workspace (`train`, `eval`,
//! `optimal`, `sample`, `export`, `simulate`, `inspect`, `pil`) for the pendulum, its
//! constants read from `--constants FILE.json` (docs/extending.md, "7. The program").

use host_trainer::host_support::problems::{DisturbanceChannel, DisturbanceKind, ProblemType};
use pendulum_example::PendulumProblem;

/// The pendulum in both scalars, as the tools register it.
struct Pendulum;

impl ProblemType for Pendulum {
    type F64 = PendulumProblem<f64>;
    type F32 = PendulumProblem<f32>;

    /// The simulator's `disturbance` scenario: `--torque` on the angular rate ω.
    fn disturbance_channels(_: &Self::F64) -> Vec<DisturbanceChannel> {
        vec![DisturbanceChannel {
            state: 1,
            kind: DisturbanceKind::Angular,
        }]
    }
}

host_trainer::problem_main!(
    Pendulum,
    preset = pendulum_example::tools::preset(),
    firmware = pendulum_example::PendulumProblem,
);

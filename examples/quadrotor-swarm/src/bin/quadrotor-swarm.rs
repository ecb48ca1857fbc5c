//! The quadrotor swarm's own program: every tool of this workspace (`train`, `eval`,
//! `optimal`, `sample`, `export`, `simulate`, `inspect`, `pil`) for the swarm, its
//! constants (N among them) read from `--constants FILE.json`.

use host_trainer::host_support::problems::{DisturbanceChannel, DisturbanceKind, ProblemType};
use quadrotor_swarm_example::{Swarm, AGENT_STATE_DIM};

/// The swarm in both scalars, as the tools register it.
struct QuadrotorSwarm;

impl ProblemType for QuadrotorSwarm {
    type F64 = Swarm<f64>;
    type F32 = Swarm<f32>;

    /// The simulator's `disturbance` scenario acts on every quadrotor as on the built-in
    /// one: `--accel` on vx and vy (wind), `--torque` on the three angular rates.
    fn disturbance_channels(swarm: &Swarm<f64>) -> Vec<DisturbanceChannel> {
        let channel = |state, kind| DisturbanceChannel { state, kind };
        (0..swarm.count)
            .flat_map(|i| {
                let z = i * AGENT_STATE_DIM;
                [
                    channel(z + 6, DisturbanceKind::Linear),
                    channel(z + 7, DisturbanceKind::Linear),
                    channel(z + 9, DisturbanceKind::Angular),
                    channel(z + 10, DisturbanceKind::Angular),
                    channel(z + 11, DisturbanceKind::Angular),
                ]
            })
            .collect()
    }
}

host_trainer::problem_main!(
    QuadrotorSwarm,
    preset = quadrotor_swarm_example::train::program_preset(),
    firmware = quadrotor_swarm_example::Swarm,
);

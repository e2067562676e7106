//! # osteodrill-sim
//!
//! The drill–bone simulation behind osteodrill, pure: no async runtime, no network. It
//! implements `shared/design/MODEL.md`:
//!
//! - [`params`]: one parameter struct per subsystem, with units, defaults and their sources,
//!   TOML-loadable and validated;
//! - [`bone`]: the bone generator and the exact cutting integrals over the drill's cone;
//! - [`rig`]: slave motor and controller, master trigger, haptic law, feed, sensors, heat;
//! - [`feed_control`] and [`breakthrough`]: the two tasks, and `felt`, what a driller
//!   remembers of the bone, which both observe;
//! - [`batch`]: N environments stepped in parallel, seeded and autoreset in one place;
//! - [`scenario`]: the paper's experiments and a constant-feed drilling run.
//!
//! Units are SI throughout; names carry the unit where it could be misread.

pub mod engine;
pub mod error;
pub mod physics;
pub mod scenario;
pub mod tasks;

use rand::SeedableRng;

pub use engine::{AnyBatch, AutoresetMode, Batch, BatchView, Seeds};
pub use error::{ConfigError, SimError};
pub use physics::params::ModelConfig;
pub use tasks::breakthrough::Breakthrough;
pub use tasks::feed_control::FeedControl;
pub use tasks::task::{EnvSpec, EpisodeRng, Space, StepInfo, Task};

/// Names of the tasks [`make_batch`] knows.
pub const TASKS: [&str; 2] = ["FeedControl", "Breakthrough"];

/// The random stream of episode `episode` of an env seeded `seed`: ChaCha8 keyed by the pair
/// (and a domain tag), so it depends on nothing else.
pub fn episode_rng(seed: u64, episode: u64) -> EpisodeRng {
    let mut key = [0u8; 32];
    key[..8].copy_from_slice(&seed.to_le_bytes());
    key[8..16].copy_from_slice(&episode.to_le_bytes());
    key[16..24].copy_from_slice(b"osteodrl");
    EpisodeRng::from_seed(key)
}

/// A batch of the named task. Validates `config` first.
pub fn make_batch(task: &str, config: &ModelConfig, num_envs: usize, seed: u64, mode: AutoresetMode) -> Result<Box<dyn AnyBatch>, SimError> {
    config.validate()?;
    Ok(match task {
        "FeedControl" => Box::new(Batch::new(FeedControl::new(config), num_envs, seed, mode)?),
        "Breakthrough" => Box::new(Batch::new(Breakthrough::new(config), num_envs, seed, mode)?),
        other => return Err(SimError::UnknownTask(other.to_string())),
    })
}

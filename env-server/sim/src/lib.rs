//! # osteodrill-sim
//!
//! The drill–bone simulation behind osteodrill, pure: no async runtime, no network. It
//! implements the model of `docs/model.md`, in layers that import only downwards:
//!
//! - [`physics`], the bottom:
//!   - [`physics::params`]: one parameter struct per subsystem, with units, defaults and
//!     their sources, TOML-loadable and validated, and [`PhysicsParams`], the twelve of them;
//!   - [`physics::bone`]: the bone generator and the exact cutting integrals over the drill's cone;
//!   - [`physics::rig`]: slave motor and controller, master trigger, haptic law, feed, sensors, heat;
//! - [`tasks`], above physics:
//!   - [`tasks::task`]: what the batch engine needs from a task, and the drilling core;
//!   - [`tasks::feed_control`] and [`tasks::breakthrough`]: the two tasks, and `felt`, what a
//!     driller remembers of the bone, which both observe;
//!   - [`tasks::detector`]: the built-in breakthrough detectors;
//! - [`config`]: [`ModelConfig`], every table (physics and tasks) of one TOML document;
//! - [`engine`]: N environments stepped in parallel, seeded and autoreset in one place, and
//!   [`make_batch`], a batch of a named task;
//! - [`episodes`]: whole episodes run by a built-in actor, one record each (above the engine);
//! - [`scenario`]: the paper's experiments and a constant-feed drilling run;
//! - [`error`]: the errors, below everything, and [`checks`], the checks of a restored
//!   state (from a snapshot) that the envs and the engine share.
//!
//! The model beside published measurements, its calibration and their reports are the lab's
//! (`osteodrill-lab`, above this crate).
//!
//! Units are SI throughout; names carry the unit where it could be misread.

pub mod checks;
pub mod config;
pub mod engine;
pub mod episodes;
pub mod error;
pub mod physics;
pub mod scenario;
pub mod tasks;

pub use config::ModelConfig;
pub use engine::{
    batch_cost, make_batch, parse_task, runnable_task_ids, task_versions, AnyBatch, AutoresetMode,
    Batch, BatchCost, BatchView, Seeds, TASKS,
};
pub use error::{ConfigError, SimError};
pub use physics::params::PhysicsParams;
pub use tasks::breakthrough::Breakthrough;
pub use tasks::feed_control::FeedControl;
pub use tasks::task::{episode_rng, EnvSpec, EpisodeRng, Space, StepInfo, Task, TaskVersion};

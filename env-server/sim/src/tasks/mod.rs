//! The tasks layer, above physics: what a task is and the drilling core the tasks share
//! ([`task`]), what a driller remembers of the bone (`felt`), what the surgeon's finger feels of the trigger torque (`finger`), the breakthrough [`detector`],
//! and the two tasks, [`feed_control`] and [`breakthrough`], each with its parameter table.
//! It imports [`crate::physics`], [`crate::error`] and itself; never the engine or the
//! configuration.

pub mod breakthrough;
pub mod detector;
pub mod feed_control;
mod felt;
mod finger;
pub mod task;

pub use breakthrough::Breakthrough;
pub use feed_control::FeedControl;
pub use task::{Env, EnvSpec, EpisodeRng, Space, StepInfo, Task};

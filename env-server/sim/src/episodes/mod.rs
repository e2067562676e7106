//! Whole episodes run in the simulation: a batch of seeds driven to the end of their
//! episodes by a built-in actor, each episode summarised in one record (what a client's
//! stepped evaluation loop would have summed up, bit for bit), and ended slots refilled with
//! the next seed or left idle — they do not step.
//!
//! - [`actors`]: the built-in actors (the Breakthrough hand alone, the FeedControl baselines);
//! - [`run`]: [`EpisodeRun`], resumable so that a server can interleave it with other work.

pub mod actors;
pub mod run;

pub use actors::{Actor, ActorKind};
pub use run::{run_episodes, EpisodeRecord, EpisodeRun};

//! The physics layer, the bottom of the crate: the model's parameters ([`params`]), the bone
//! ([`bone`]) and the drill rig ([`rig`]) — everything MODEL.md describes, knowing nothing of
//! tasks, batches or configuration files. It imports only [`crate::error`] and itself.

pub mod bone;
pub mod params;
pub mod rig;

pub use bone::Bone;
pub use rig::Rig;

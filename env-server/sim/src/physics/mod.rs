//! The physics layer, the bottom of the crate: the model's parameters ([`params`], gathered
//! in [`PhysicsParams`]), the bone ([`bone`]) and the drill rig ([`rig`]), knowing nothing of
//! tasks, batches or configuration files. It imports only [`crate::error`] and itself.

pub mod bone;
pub mod params;
pub mod rig;

pub use bone::Bone;
pub use params::PhysicsParams;
pub use rig::Rig;

//! # osteodrill-server
//!
//! The gRPC environment service (`proto/osteodrill/v1`) over the simulation core. Handlers
//! are thin: they validate, hand the batch to a rayon pool (never a tokio worker), and map
//! errors to `tonic::Status` in one place ([`error`]).

pub mod auth;
pub mod connections;
pub mod convert;
pub mod describe;
pub mod error;
pub mod plane;
pub mod proto;
pub mod serve;
pub mod service;
pub mod sessions;
pub mod snapshot;
pub mod wire_status;

pub use serve::{serve, Listener, ServeConfig, UnixSocket};

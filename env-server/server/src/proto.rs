//! Code generated from `proto/osteodrill/v1/osteodrill.proto` at build time (protox +
//! tonic-prost-build; see `build.rs`), and its encoded descriptor set for reflection.

#![allow(missing_docs, missing_debug_implementations, clippy::all)]

tonic::include_proto!("osteodrill.v1");

/// The encoded `FileDescriptorSet` of the osteodrill protos.
pub const FILE_DESCRIPTOR_SET: &[u8] =
    include_bytes!(concat!(env!("OUT_DIR"), "/osteodrill_descriptor.bin"));

/// The wire protocol version this build speaks (the `v1` of `osteodrill.v1`).
pub const PROTOCOL_VERSION: u32 = 1;

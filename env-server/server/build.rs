//! Generates the gRPC code from `proto/` with protox (a pure-Rust protobuf compiler), so no
//! `protoc` is needed on any machine, and keeps the descriptor set for server reflection.

use std::path::PathBuf;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    // Read when the script runs, not when it was compiled: the sdist's builds reuse one target
    // directory (release_check) from a new temporary source directory each time, and cargo keeps
    // a compiled build script whose sources did not change.
    let root = PathBuf::from(std::env::var("CARGO_MANIFEST_DIR")?).join("../../proto");
    let proto = root.join("osteodrill/v1/osteodrill.proto");
    println!("cargo:rerun-if-changed={}", proto.display());
    let fds = protox::compile([&proto], [&root])?;
    let out = PathBuf::from(std::env::var("OUT_DIR")?);
    std::fs::write(
        out.join("osteodrill_descriptor.bin"),
        prost::Message::encode_to_vec(&fds),
    )?;
    tonic_prost_build::configure().compile_fds(fds)?;
    Ok(())
}

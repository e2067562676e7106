#!/usr/bin/env bash
# The whole test suite: every Rust crate's unit, integration and doc tests.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --locked

#!/usr/bin/env bash
# The whole test suite: Rust unit, integration and compliance tests, then the Python unit
# tests and the end-to-end tests across the wire (real server, real client), then the wheel
# installed into a fresh venv.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo test --workspace --locked
cargo build --release --locked -p osteodrill-server
source scripts/venv.sh test,sb3,plot,clients,ray
"$PY" -m pytest -q python-client/tests tests examples
# The wheel with the server inside, installed as a user would: fresh venv, no Rust, no checkout.
PY="$PY" bash scripts/wheel.sh
bash scripts/wheel_check.sh

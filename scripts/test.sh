#!/usr/bin/env bash
# The whole test suite: the habits (rustfmt, clippy, rustdoc, ruff lint and format), the Rust
# unit, integration and compliance tests, then the Python unit tests and the end-to-end tests
# across the wire (real server, real client; import-linter's floors among them), the type
# check of the public API, the documentation site (mkdocs --strict), then the release:
# manylinux wheels for x86_64 and aarch64 and the sdist, checked by scripts/release_check.py
# (tags, the aarch64 server under qemu, a local package index, every supported Python).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo fmt --all -- --check
cargo clippy --workspace --all-targets --locked --quiet -- -D warnings
RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked --quiet
cargo test --workspace --locked
cargo build --release --locked -p osteodrill-server
source scripts/venv.sh test,sb3,plot,clients,ray
"$PY" -m ruff check --no-cache .
"$PY" -m ruff format --no-cache --check .
"$PY" -m pytest -q python-client/tests tests examples
(cd python-client && "$PY" -m mypy)
bash scripts/docs.sh
# The wheels and the sdist, installed as users would: from an index, fresh venvs, no Rust, no checkout.
bash scripts/wheel.sh
.venv-release/bin/python scripts/release_check.py

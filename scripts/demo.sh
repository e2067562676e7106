#!/usr/bin/env bash
# The main job on a fresh machine: build the server, make .venv, install the client, and run
# the demo: the paper-scenario plots, then the learned policies the package ships beside the
# scripted baselines (FeedControl) and the classic detectors (Breakthrough), on evaluate's
# held-out seeds, and the command that trains your own.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p osteodrill-cli
source scripts/venv.sh sb3,plot
"$PY" -m osteodrill demo "$@"

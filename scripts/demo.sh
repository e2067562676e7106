#!/usr/bin/env bash
# The main job on a fresh machine: build the server, make .venv, install the client, and run
# the demo (paper-scenario plots, a short PPO training, a seeded evaluation table, the
# shipped learned breakthrough detectors beside the classic one).
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p osteodrill-server
source scripts/venv.sh sb3,plot
"$PY" -m osteodrill demo "$@"

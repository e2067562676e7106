#!/usr/bin/env bash
# The main job: build the server, run the paper's scenarios and one drilled bone, and write
# their CSVs and plots to out/.
set -euo pipefail
cd "$(dirname "$0")/.."
cargo build --release --locked -p osteodrill-server
bin=target/release/osteodrill-server
mkdir -p out
"$bin" scenario paper-idle --out out/paper-idle.csv --plot out/paper-idle.png
"$bin" scenario paper-load --out out/paper-load.csv --plot out/paper-load.png
"$bin" scenario drill --seed 0 --out out/drill.csv --plot out/drill.png
echo "wrote: $(ls out/*.csv out/*.png | tr '\n' ' ')"

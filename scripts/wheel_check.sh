#!/usr/bin/env bash
# Installs the wheel from scripts/wheel.sh into a fresh venv outside the checkout, with cargo
# off PATH and no OSTEODRILL_SERVER, and runs tests/wheel_smoke.py there.
#   bash scripts/wheel_check.sh [dist/osteodrill-….whl]
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
wheel="$(realpath "${1:-$(ls -t "$root"/dist/osteodrill-*.whl | head -1)}")"
work="$(mktemp -d)"
trap 'rm -rf "$work"' EXIT
python3 -m venv "$work/venv"
log="$work/pip.log"
"$work/venv/bin/python" -m pip install --quiet "$wheel" >"$log" 2>&1 || { cat "$log"; exit 1; }
if grep -i -E "warning|deprecat" "$log"; then
  echo "wheel_check.sh: pip install printed warnings (above)" >&2
  exit 1
fi
path="$(echo "$PATH" | tr ':' '\n' | grep -v -E 'cargo|rustup' | paste -sd: -)"
cd "$work"
env -u OSTEODRILL_SERVER PATH="$path" "$work/venv/bin/python" "$root/tests/wheel_smoke.py"

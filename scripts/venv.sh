#!/usr/bin/env bash
# Sourced by demo.sh and test.sh: a virtual environment inside the repo with the client and
# the given extras installed. Usage: source scripts/venv.sh EXTRAS
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -x "$root/.venv/bin/python" ]; then
  python3 -m venv "$root/.venv"
  "$root/.venv/bin/python" -m pip install -q --upgrade pip
fi
"$root/.venv/bin/python" -m pip install -q -e "$root/python-client[$1]"
PY="$root/.venv/bin/python"

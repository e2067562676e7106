#!/usr/bin/env bash
# Sourced by demo.sh and test.sh: a virtual environment inside the repo with the client and
# the given extras installed. Usage: source scripts/venv.sh EXTRAS
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
if [ ! -x "$root/.venv/bin/python" ]; then
  python3 -m venv "$root/.venv"
  "$root/.venv/bin/python" -m pip install -q --upgrade pip
fi
# Quiet on success (setuptools prints an informational banner for every editable install);
# the whole log on failure.
echo "installing the osteodrill client [$1] into .venv (the first time downloads the wheels: torch is ~3 GB)" >&2
log="$(mktemp)"
"$root/.venv/bin/python" -m pip install -q -e "$root/python-client[$1]" >"$log" 2>&1 || { cat "$log"; rm -f "$log"; exit 1; }
rm -f "$log"
PY="$root/.venv/bin/python"

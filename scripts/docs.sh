#!/usr/bin/env bash
# The documentation site: makes or updates .venv-docs from docs/requirements.txt, then
# `mkdocs build --strict` into out/site (any warning fails). Quiet when it passes; on a
# failure it prints the build's log. Serve it while editing: .venv-docs/bin/mkdocs serve
set -euo pipefail
cd "$(dirname "$0")/.."
venv=.venv-docs
log=out/docs-build.log
mkdir -p out
stamp="$venv/.requirements.txt"
if [ ! -x "$venv/bin/mkdocs" ] || ! cmp -s docs/requirements.txt "$stamp"; then
  [ -x "$venv/bin/python" ] || python3 -m venv "$venv"
  if ! "$venv/bin/python" -m pip install --quiet --disable-pip-version-check -r docs/requirements.txt >"$log" 2>&1; then
    cat "$log" >&2
    echo "docs: installing docs/requirements.txt into $venv failed" >&2
    exit 1
  fi
  cp docs/requirements.txt "$stamp"
fi
if ! NO_MKDOCS_2_WARNING=1 "$venv/bin/mkdocs" build --strict --site-dir out/site >"$log" 2>&1; then
  cat "$log" >&2
  echo "docs: mkdocs build --strict failed (log: $log)" >&2
  exit 1
fi

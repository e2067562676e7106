#!/usr/bin/env bash
# Sourced by wheel.sh and release_check.py's callers: the release tools of
# scripts/release-tools.txt in .venv-release (made again when the list changes), put first on
# PATH, and Rust's aarch64 standard library (rustup target add; cargo-zigbuild links with zig,
# so no cross gcc is needed).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
tools="$root/.venv-release"
if ! cmp -s "$root/scripts/release-tools.txt" "$tools/release-tools.txt" 2>/dev/null; then
  echo "installing the release tools (zig, cargo-zigbuild, auditwheel, build, pypiserver, twine) into .venv-release" >&2
  rm -rf "$tools"
  python3 -m venv "$tools"
  log="$(mktemp)"
  "$tools/bin/python" -m pip install -q -r "$root/scripts/release-tools.txt" >"$log" 2>&1 || { cat "$log"; rm -f "$log"; exit 1; }
  rm -f "$log"
  cp "$root/scripts/release-tools.txt" "$tools/release-tools.txt"
fi
export PATH="$tools/bin:$PATH"
if ! rustup target list --installed | grep -qx aarch64-unknown-linux-gnu; then
  rustup target add aarch64-unknown-linux-gnu >&2
fi

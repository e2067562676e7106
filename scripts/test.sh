#!/usr/bin/env bash
# The tests, in two tiers (CONTRIBUTING.md):
#
#   bash scripts/test.sh         the whole suite, what CI runs: the habits (rustfmt, clippy,
#                                rustdoc, ruff lint and format), the Rust unit, integration and
#                                compliance tests, then every Python test across the wire (real
#                                server, real client; import-linter's floors among them; two at a
#                                time, those that start Ray after them one at a time), the type
#                                check of the public API, the documentation site (mkdocs --strict),
#                                then the release: manylinux wheels for x86_64 and aarch64 and the
#                                sdist, checked by scripts/release_check.py (tags, the aarch64
#                                server under qemu, a local package index, every supported Python).
#   bash scripts/test.sh quick   the inner loop, minutes: formatting, lints, the Rust tests and
#                                the Python tests marked neither slow, ray nor release, two at a
#                                time (pytest-xdist).
#
# Each stage's wall time is printed at the end.
set -euo pipefail
cd "$(dirname "$0")/.."
tier="${1:-full}"
case "$tier" in
  quick | full) ;;
  *)
    echo "usage: bash scripts/test.sh [quick]   (no argument: the whole suite)" >&2
    exit 2
    ;;
esac

# Debian packages, checked before anything runs: the plots need a TrueType font
# (fonts-dejavu-core); the release check runs the aarch64 server under qemu-user with Debian's
# aarch64 C library (libc6-arm64-cross). Installed where we can (root with apt-get, as CI is);
# otherwise one line naming the command, now rather than half an hour in.
packages=()
[ -f /usr/share/fonts/truetype/dejavu/DejaVuSans.ttf ] || packages+=(fonts-dejavu-core)
if [ "$tier" = full ]; then
  command -v qemu-aarch64 >/dev/null || packages+=(qemu-user)
  [ -f /usr/aarch64-linux-gnu/lib/ld-linux-aarch64.so.1 ] || packages+=(libc6-arm64-cross)
fi
if [ ${#packages[@]} -gt 0 ]; then
  if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${packages[@]}"
  else
    echo "scripts/test.sh: missing Debian packages; install them first: sudo apt-get install ${packages[*]}" >&2
    exit 1
  fi
fi

times=()
stage() {
  local start=$SECONDS
  "$@"
  times+=("$(printf '%5d s  %s' $((SECONDS - start)) "$*")")
}
report() {
  [ ${#times[@]} -gt 0 ] || return 0
  echo "scripts/test.sh $tier: stage times (a failed stage is not listed)" >&2
  printf '  %s\n' "${times[@]}" >&2
}
trap report EXIT

stage cargo fmt --all -- --check
stage cargo clippy --workspace --all-targets --locked --quiet -- -D warnings
if [ "$tier" = full ]; then
  stage env RUSTDOCFLAGS="-D warnings" cargo doc --workspace --no-deps --locked --quiet
fi
stage cargo test --workspace --locked
# The Python tests start the release server (target/release), as users do.
stage cargo build --release --locked -p osteodrill-cli
make_venv() { source scripts/venv.sh test,sb3,plot,clients,ray,baselines; }
stage make_venv # sets $PY
stage "$PY" -m ruff check --no-cache .
stage "$PY" -m ruff format --no-cache --check .
if [ "$tier" = quick ]; then
  # Each xdist worker starts its own session server (tests/conftest.py).
  stage "$PY" -m pytest -q -n 2 -m "not slow and not ray and not release" python-client/tests tests examples
  exit 0
fi
# Two at a time, as in the quick tier; the tests that start Ray (a cluster of nodes, each with
# its own server and workers) one at a time after them, alone on the machine.
stage "$PY" -m pytest -q -n 2 -m "not ray" python-client/tests tests examples
stage "$PY" -m pytest -q -m ray python-client/tests tests examples
mypy_api() { (cd python-client && "$PY" -m mypy); }
stage mypy_api
stage bash scripts/docs.sh
# The wheels and the sdist, installed as users would: from an index, fresh venvs, no Rust, no checkout.
stage bash scripts/wheel.sh
stage .venv-release/bin/python scripts/release_check.py

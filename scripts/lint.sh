#!/usr/bin/env bash
# The lint gate (run by scripts/test.sh, so CI enforces it): Python style, format and
# types, the package's structure (no import circle, no oversized module or function), the
# extension's stub against the built module, Rust format and clippy.  Python is the
# checkout's environment (scripts/_python.sh).
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_python.sh
require_python

step() { echo "lint: $*"; "$@"; }
step "$py" -m ruff check python tests benches
step "$py" -m ruff format --check python tests benches
step "$py" -m mypy
step "$py" scripts/check_structure.py
step "$py" -m mypy.stubtest thor._tops
step cargo fmt --all -- --check
step cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "lint: all clean"

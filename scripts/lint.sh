#!/usr/bin/env bash
# The lint gate (run by scripts/test.sh, so CI enforces it): Python style, format and
# types, the package's structure (no import circle, no oversized module or function), the
# extension's stub against the built module, Rust format and clippy.
set -euo pipefail
cd "$(dirname "$0")/.."

step() { echo "lint: $*"; "$@"; }
step python3 -m ruff check python tests benches
step python3 -m ruff format --check python tests benches
step python3 -m mypy
step python3 scripts/check_structure.py
step python3 -m mypy.stubtest thor._tops
step cargo fmt --all -- --check
step cargo clippy --workspace --all-targets --quiet -- -D warnings
echo "lint: all clean"

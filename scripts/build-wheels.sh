#!/usr/bin/env bash
# Build the release artefacts into dist/ (or $1): stripped abi3 wheels (one per platform for
# every CPython >= 3.10) tagged manylinux2014 (glibc >= 2.17) for x86_64 and aarch64, linked
# through zig so that no newer glibc symbol leaks in, and the sdist; then `auditwheel show`
# each wheel.  Needs: maturin >= 1.9, ziglang and auditwheel (pip), and the Rust targets
# (rustup target add x86_64-unknown-linux-gnu aarch64-unknown-linux-gnu).
# Usage: bash scripts/build-wheels.sh [out-dir]
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-dist}
mkdir -p "$out"

for tool in maturin auditwheel; do
    command -v "$tool" >/dev/null || { echo "build-wheels.sh: $tool not found; pip install 'maturin>=1.9,<2' ziglang auditwheel" >&2; exit 1; }
done
# maturin looks for a `zig` binary on PATH; the ziglang package ships one.
zigdir=$(python3 -c "import os, ziglang; print(os.path.dirname(ziglang.__file__))" 2>/dev/null) ||
    { echo "build-wheels.sh: ziglang not found; pip install ziglang" >&2; exit 1; }
export PATH="$zigdir:$PATH"
installed=$(rustup target list --installed)
for target in x86_64-unknown-linux-gnu aarch64-unknown-linux-gnu; do
    grep -qx "$target" <<<"$installed" || { echo "build-wheels.sh: rustup target add $target" >&2; exit 1; }
done

for target in x86_64-unknown-linux-gnu aarch64-unknown-linux-gnu; do
    # pyproject's features (pyo3/extension-module) plus the stable ABI of CPython 3.10.
    maturin build --release --strip --zig --compatibility manylinux2014 --target "$target" \
        --features pyo3/extension-module,pyo3/abi3-py310 --out "$out"
done
maturin sdist --out "$out"

for wheel in "$out"/*.whl; do
    auditwheel show "$wheel"
done
ls -l "$out"

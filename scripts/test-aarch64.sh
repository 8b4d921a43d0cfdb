#!/usr/bin/env bash
# The Rust core's tests (unit tests and proptest properties) built for aarch64 and run under
# qemu user-mode emulation, on an x86-64 machine.  Needs (Debian/Ubuntu): apt-get install
# qemu-user-static gcc-aarch64-linux-gnu libc6-dev-arm64-cross; rustup target add
# aarch64-unknown-linux-gnu.  Usage: bash scripts/test-aarch64.sh [cargo test args]
set -euo pipefail
cd "$(dirname "$0")/.."

for tool in qemu-aarch64-static aarch64-linux-gnu-gcc; do
    command -v "$tool" >/dev/null || {
        echo "test-aarch64.sh: $tool not found; apt-get install qemu-user-static gcc-aarch64-linux-gnu libc6-dev-arm64-cross" >&2
        exit 1
    }
done
rustup target list --installed | grep -qx aarch64-unknown-linux-gnu ||
    { echo "test-aarch64.sh: rustup target add aarch64-unknown-linux-gnu" >&2; exit 1; }

export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_LINKER=aarch64-linux-gnu-gcc
export CARGO_TARGET_AARCH64_UNKNOWN_LINUX_GNU_RUNNER="qemu-aarch64-static -L /usr/aarch64-linux-gnu"
cargo test --target aarch64-unknown-linux-gnu -p tops-core -p thor-kernels "$@"

#!/usr/bin/env bash
# Install thor and what it needs on a fresh Debian/Ubuntu machine: the system libraries
# Open3D loads (libusb-1.0, libgomp, libGL), then the package itself with every extra
# (`[all]`: training, rendering, reports; the Rust extension is built by maturin through
# pip).  Usage: bash scripts/install.sh [more pip extras, e.g. test]
# A robot that only recognizes needs the base install: pip install thor-tops (no Open3D).
set -euo pipefail
cd "$(dirname "$0")/.."

missing=()
libs=$(ldconfig -p)  # captured first: `ldconfig -p | grep -q` dies of SIGPIPE under pipefail
for lib in libusb-1.0.so.0:libusb-1.0-0 libgomp.so.1:libgomp1 libGL.so.1:libgl1; do
    grep -qF "${lib%%:*}" <<<"$libs" || missing+=("${lib##*:}")
done
if ((${#missing[@]})); then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install.sh: Open3D needs ${missing[*]}; run: sudo apt-get install -y ${missing[*]}" >&2
        exit 1
    fi
    echo "install.sh: installing ${missing[*]} (needed by Open3D)"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi

extras="[all${1:+,$1}]"
python3 -m pip install --quiet --disable-pip-version-check -e ".${extras}"

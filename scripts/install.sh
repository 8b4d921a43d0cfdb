#!/usr/bin/env bash
# Install thor and what it needs on a fresh Debian/Ubuntu machine, as root or as a user:
# the system packages (Open3D's libusb-1.0, libgomp, libGL, libEGL; gcc, which Rust links
# with; python3-venv when it is needed), the project environment .venv/ (scripts/_python.sh:
# not when THOR_PYTHON is set or a virtual environment is active), then the package itself
# into it with every extra (`[all]`: training, rendering, reports; the Rust extension is built
# by maturin through pip).  As root the missing system packages are apt-get installed; as a
# user the script names them in one `sudo apt-get install` line, except python3-venv: without
# it .venv is made with --without-pip and given pip by the system pip (>= 22.3, --python).
# Needs Python >= 3.10 (python3) and a Rust toolchain (cargo on PATH, e.g. from rustup).
# Usage: bash scripts/install.sh [more pip extras, e.g. test]
set -euo pipefail
cd "$(dirname "$0")/.."
source scripts/_python.sh

command -v cargo >/dev/null || {
    echo "install.sh: the Rust extension needs a Rust toolchain (cargo) on PATH; install one for your user with rustup (https://rustup.rs), then open a new shell" >&2
    exit 1
}

missing=()
# Captured first: `ldconfig -p | grep -q` dies of SIGPIPE under pipefail.  A user's PATH on
# Debian has no /sbin, where ldconfig is.
libs=$(PATH="$PATH:/usr/sbin:/sbin" ldconfig -p)
for lib in libusb-1.0.so.0:libusb-1.0-0 libgomp.so.1:libgomp1 libGL.so.1:libgl1 libEGL.so.1:libegl1; do
    grep -qF "${lib%%:*}" <<<"$libs" || missing+=("${lib##*:}")
done
command -v cc >/dev/null || missing+=(gcc)

venv=none  # how .venv is made: none (it is there, or py is not .venv), ensurepip, or system-pip
if [ "$py" = "$repo/.venv/bin/python" ] && ! "$py" -m pip --version >/dev/null 2>&1; then
    python3 -c 'import sys; sys.exit(sys.version_info < (3, 10))' 2>/dev/null || {
        echo "install.sh: thor needs Python >= 3.10 as python3; found: $(python3 --version 2>&1)" >&2
        exit 1
    }
    venv=ensurepip
    if ! python3 -c 'from ensurepip import bootstrap' 2>/dev/null; then  # Debian's python3 without python3-venv
        if [ "$(id -u)" -ne 0 ] && python3 -c 'import pip, sys; sys.exit(tuple(map(int, pip.__version__.split(".")[:2])) < (22, 3))' 2>/dev/null; then
            venv=system-pip
        else
            missing+=(python3-venv)
        fi
    fi
fi

if ((${#missing[@]})); then
    if [ "$(id -u)" -ne 0 ]; then
        echo "install.sh: missing system packages; run: sudo apt-get install -y ${missing[*]}" >&2
        exit 1
    fi
    echo "install.sh: apt-get installing ${missing[*]}"
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
fi

case $venv in
ensurepip)
    echo "install.sh: making the project environment .venv/ (python3 -m venv)"
    python3 -m venv .venv
    ;;
system-pip)
    echo "install.sh: making the project environment .venv/ with the system pip (python3 has no ensurepip: no python3-venv)"
    python3 -m venv --without-pip .venv
    python3 -m pip --python .venv/bin/python install --quiet --disable-pip-version-check pip
    ;;
esac

extras="[all${1:+,$1}]"
echo "install.sh: pip install -e .${extras} into $("$py" -c 'import sys; print(sys.prefix)'): first the" \
    "dependencies (1.1 GB installed), then the Rust extension's release build, during which pip prints nothing" \
    "(about 2 minutes on 2 free cores, longer on a busy machine; less when only thor's code changed)"
start=$SECONDS
"$py" -m pip install --quiet --disable-pip-version-check -e ".${extras}"
echo "install.sh: installed in $((SECONDS - start)) s; the command is" \
    "$("$py" -c 'import os, sysconfig; print(os.path.join(sysconfig.get_path("scripts"), "thor"))')"

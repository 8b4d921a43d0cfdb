#!/usr/bin/env bash
# Install a built x86-64 wheel (scripts/build-wheels.sh) into a fresh virtual environment --
# no system site-packages, no Rust on PATH, outside the checkout -- with its base
# dependencies only (no extras), then recognize a frame there: through the Python API from a
# plain script with 2 worker processes, and through `thor recognize`.  Prints the base
# install's size and distribution count.  The library and the frame are made first by the
# checkout's own environment (which has the [train] extra).
# Usage: bash scripts/wheel-smoke.sh dist/thor_tops-*-manylinux2014_x86_64*.whl
set -euo pipefail
wheel=$(realpath "${1:?usage: wheel-smoke.sh WHEEL}")
source "$(dirname "$0")/_python.sh"  # repo, py: the checkout and its environment
require_python
work=$(mktemp -d /tmp/thor-wheel-smoke.XXXXXX)
trap 'rm -rf "$work"' EXIT

echo "wheel-smoke: library and frame from the checkout's environment"
"$py" "$repo/scripts/_smoke_frame.py" "$work"

echo "wheel-smoke: fresh venv, base install of $(basename "$wheel")"
clean_env=(env -i "HOME=$work" "PATH=/usr/local/bin:/usr/bin:/bin" "LANG=C.UTF-8")
"${clean_env[@]}" python3 -m venv "$work/venv"
"${clean_env[@]}" "$work/venv/bin/python" -m pip install --quiet --disable-pip-version-check "$wheel"
if "${clean_env[@]}" sh -c 'command -v cargo || command -v rustc' >/dev/null; then
    echo "wheel-smoke: Rust is on the clean PATH; the test would not prove the wheel needs none" >&2
    exit 1
fi
site=$("$work/venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")
n=$("$work/venv/bin/python" -m pip list --format=freeze --exclude pip --exclude setuptools 2>/dev/null | wc -l)
echo "wheel-smoke: base install: $n distributions besides pip, $(du -sm "$site" | cut -f1) MiB in site-packages" \
    "($(du -sm "$work/venv" | cut -f1) MiB the whole venv)"

cat >"$work/plain.py" <<'PY'
import sys

import numpy as np
from thor import CameraIntrinsics, Library, Recognizer, RecognizerParams

lib = Library.load(sys.argv[1] + "/lib")
depth, labels = np.load(sys.argv[1] + "/depth.npy"), np.load(sys.argv[1] + "/labels.npy")
with Recognizer(lib, RecognizerParams(max_workers=2)).start() as rec:
    result = rec.recognize_frame(depth, labels, CameraIntrinsics.read(sys.argv[1] + "/camera.json"))
heavy = sorted(m for m in ("open3d", "trimesh", "matplotlib") if m in sys.modules)
print("wheel-smoke: api:", [(r.instance_id, r.status, r.label) for r in result.instances], "heavy:", heavy)
assert len(result.instances) == 3 and any(r.status == "ok" for r in result.instances) and not heavy
PY
(cd "$work" && "${clean_env[@]}" "$work/venv/bin/python" plain.py "$work")
(cd "$work" && "${clean_env[@]}" "$work/venv/bin/thor" recognize lib --depth depth.npy --labels labels.npy \
    --intrinsics camera.json >"$work/result.json")
"$work/venv/bin/python" -c "import json, sys; d = json.load(open(sys.argv[1])); print('wheel-smoke: cli:', len(d['instances']), 'instances')" "$work/result.json"
if (cd "$work" && "${clean_env[@]}" "$work/venv/bin/thor" build-library --procedural -o lib2 2>"$work/err"); then
    echo "wheel-smoke: build-library ran without the [train] extra" >&2
    exit 1
fi
echo "wheel-smoke: build-library without [train]: $(cat "$work/err")"
echo "wheel-smoke: ok"

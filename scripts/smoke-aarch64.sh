#!/usr/bin/env bash
# Recognize a frame with the aarch64 wheel on an emulated aarch64 CPython: a Debian arm64
# root unpacked by debootstrap (first stage only; its .debs are unpacked with dpkg-deb, no
# arm64 maintainer script runs), the wheel and its base dependencies (aarch64 wheels from
# PyPI, installed with pip --target --platform from this machine), run in a chroot through
# qemu-aarch64 (binfmt_misc; registered for the run if it is not, and unregistered after).
# Runs the plain-script Recognizer example with 1 and 2 worker processes and `thor recognize`.
# Needs root, debootstrap, qemu-user-static; the library and frame are made by the checkout's
# environment ([train] extra).  Usage: sudo bash scripts/smoke-aarch64.sh WHEEL [ROOTFS]
set -euo pipefail
wheel=$(realpath "${1:?usage: smoke-aarch64.sh WHEEL [ROOTFS]}")
root=${2:-/tmp/thor-arm64-root}
source "$(dirname "$0")/_python.sh"  # repo, py: the checkout and its environment
require_python
[ "$(id -u)" -eq 0 ] || { echo "smoke-aarch64.sh: needs root (debootstrap, binfmt_misc, chroot)" >&2; exit 1; }
for tool in debootstrap qemu-aarch64-static dpkg-deb; do
    command -v "$tool" >/dev/null || { echo "smoke-aarch64.sh: $tool not found; apt-get install debootstrap qemu-user-static" >&2; exit 1; }
done

if [ ! -x "$root/usr/bin/python3.11" ]; then
    debootstrap --arch=arm64 --foreign --variant=minbase --include=python3 bookworm "$root" http://deb.debian.org/debian
    for deb in "$root"/var/cache/apt/archives/*.deb; do dpkg-deb -x "$deb" "$root"; done
fi

registered=0
cleanup() {
    mountpoint -q "$root/proc" && umount "$root/proc"
    mountpoint -q "$root/dev" && umount "$root/dev"
    if [ "$registered" -eq 1 ]; then echo -1 >/proc/sys/fs/binfmt_misc/qemu-aarch64; fi
}
trap cleanup EXIT
if [ ! -e /proc/sys/fs/binfmt_misc/qemu-aarch64 ]; then
    mountpoint -q /proc/sys/fs/binfmt_misc || mount -t binfmt_misc binfmt_misc /proc/sys/fs/binfmt_misc
    cat /usr/lib/binfmt.d/qemu-aarch64.conf >/proc/sys/fs/binfmt_misc/register
    registered=1
fi

rm -rf "$root/site" "$root/work"
mkdir -p "$root/site" "$root/work"
platforms=()
for p in manylinux2014 manylinux_2_17 manylinux_2_28 manylinux_2_31 manylinux_2_34 manylinux_2_35 manylinux_2_36; do
    platforms+=(--platform "${p}_aarch64")
done
python3 -m pip install --quiet --disable-pip-version-check --target "$root/site" "${platforms[@]}" \
    --only-binary=:all: --python-version 3.11 --implementation cp --abi cp311 --abi abi3 --abi none "$wheel"

"$py" "$repo/scripts/_smoke_frame.py" "$root/work"
cat >"$root/work/plain.py" <<'PY'
import platform, sys, time

t0 = time.perf_counter()
import numpy as np
from thor import CameraIntrinsics, Library, Recognizer, RecognizerParams

t1 = time.perf_counter()
lib = Library.load("/work/lib")
depth, labels = np.load("/work/depth.npy"), np.load("/work/labels.npy")
t2 = time.perf_counter()
with Recognizer(lib, RecognizerParams(max_workers=int(sys.argv[1]))).start() as rec:
    t3 = time.perf_counter()
    result = rec.recognize_frame(depth, labels, CameraIntrinsics.read("/work/camera.json"))
heavy = sorted(m for m in ("open3d", "trimesh", "matplotlib") if m in sys.modules)
print(f"smoke-aarch64: {platform.machine()}, {sys.argv[1]} worker(s):",
      [(r.instance_id, r.status, r.label) for r in result.instances],
      f"import {t1 - t0:.1f} s, load {t2 - t1:.1f} s, workers ready {t3 - t2:.1f} s, frame {result.total_ms:.0f} ms")
assert platform.machine() == "aarch64" and len(result.instances) == 3 and not heavy
assert any(r.status == "ok" for r in result.instances)
PY

mount --bind /dev "$root/dev"
mount -t proc proc "$root/proc"
run=(chroot "$root" /usr/bin/env -i PATH=/usr/bin:/bin PYTHONPATH=/site HOME=/work LANG=C.UTF-8)
"${run[@]}" /usr/bin/python3.11 /work/plain.py 1
"${run[@]}" /usr/bin/python3.11 /work/plain.py 2
"${run[@]}" /bin/sh -c 'cd /work && python3.11 -m thor recognize lib --depth depth.npy --labels labels.npy --intrinsics camera.json' \
    | python3 -c "import json, sys; d = json.load(sys.stdin); print('smoke-aarch64: thor recognize:', [(i['instance_id'], i['status'], i['label']) for i in d['instances']])"
echo "smoke-aarch64: ok"

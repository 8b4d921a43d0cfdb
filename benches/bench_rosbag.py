"""Benchmark: recognizing a robot recording against the same frames from PNG files, and the
memory of reading a long recording.

    python benches/bench_rosbag.py LIB [--frames 500] [--workers 2] [--memory-frames 10000]

Frames: 4 procedural scenes (3 objects each, 640x480, ``thor.synthetic.generate_scenes``)
repeated to ``--frames``, written once as an MCAP bag (rosbags' writer: 16UC1 depth, 16UC1
labels, CameraInfo; tests/_recordings.py) and once as depth/label PNG pairs.  Table 1: per
frame wall time (read + recognize, and read alone), medians and p95, and the frames per
second of the medians, bag vs PNG side by side.  Table 2: peak memory of a process that only
reads every frame of a recording (``ru_maxrss``, and the tracemalloc peak of Python/NumPy
allocations) for 1/10 and all of ``--memory-frames`` frames (320x240 to bound the disk
space: about 230 KB per frame).  Needs the ``ros`` and ``train`` extras.
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from collections.abc import Iterator
from pathlib import Path

import numpy as np
from PIL import Image

from _common import REPO, median_p95

sys.path.insert(0, str(REPO / "tests"))  # the recording writer the tests use

from _recordings import DEPTH, LABELS, SourceFrame, write_recording  # noqa: E402
from thor.datasets import open_dataset, open_recording, read_depth_image, read_label_image  # noqa: E402
from thor.frames import FrameParams  # noqa: E402
from thor.library import Library  # noqa: E402
from thor.recognize import Recognizer, RecognizerParams  # noqa: E402


def scene_frames(root: Path, scale: float = 1.0) -> list[SourceFrame]:
    from thor.synthetic.scenes import LOWER_CAMERA, SceneParams, generate_scenes
    from thor.synthetic.views import DEFAULT_INTRINSICS

    intr = DEFAULT_INTRINSICS if scale == 1.0 else DEFAULT_INTRINSICS.scaled(scale)
    params = SceneParams(n_objects=(3, 3), intrinsics=intr, cameras=(LOWER_CAMERA,))
    folder = root / f"scenes-{scale}"
    generate_scenes(None, folder, 4, seed=31, params=params)
    return [SourceFrame(f.depth, f.depth_unit, f.labels, None, f.intrinsics) for f in open_dataset(folder, "thor")]


def cycle(frames: list[SourceFrame], n: int) -> Iterator[SourceFrame]:
    for k in range(n):
        yield frames[k % len(frames)]


def timed_frames(frames: Iterator[tuple[object, object, object, float]], rec: Recognizer | None) -> list[float]:
    """Per-frame seconds from the end of the previous frame (so the read is included)."""
    out: list[float] = []
    t = time.perf_counter()
    for depth, labels, intr, unit in frames:
        if rec is not None:
            rec.recognize_frame(depth, labels, intr, frame_params=FrameParams(depth_unit=unit))  # type: ignore[arg-type]
        now = time.perf_counter()
        out.append(now - t)
        t = now
    return out


def speed(lib: Library, root: Path, n: int, workers: int) -> None:
    frames = scene_frames(root)
    bag = write_recording(root / "bench-bag", cycle(frames, n), kind="mcap")
    pngs = []
    for k, f in enumerate(cycle(frames, n)):
        d, lab = root / f"png/{k:05d}-depth.png", root / f"png/{k:05d}-labels.png"
        d.parent.mkdir(exist_ok=True)
        Image.fromarray(f.depth).save(d)
        Image.fromarray(f.labels.astype(np.uint16)).save(lab)
        pngs.append((d, lab))
    intr = frames[0].intrinsics

    def from_bag() -> Iterator[tuple[object, object, object, float]]:
        for f in open_recording(bag, depth_topic=DEPTH, labels_topic=LABELS):
            yield f.depth, f.labels, f.intrinsics, f.depth_unit

    def from_png() -> Iterator[tuple[object, object, object, float]]:
        for d, lab in pngs:
            yield read_depth_image(d), read_label_image(lab), intr, 0.001

    rows = []
    with Recognizer(lib, RecognizerParams(max_workers=workers)).start() as rec:
        for name, source in (("bag (MCAP, 16UC1)", from_bag), ("PNG files", from_png)):
            read = timed_frames(source(), None)
            full = timed_frames(source(), rec)
            rows.append((name, median_p95(full, 1e3), median_p95(read, 1e3)))
    load = os.getloadavg()[0]
    print(f"\n{n} frames 640x480, 3 instances each, {workers} workers, load {load:.1f} on {os.cpu_count()} cores")
    head = f"{'read+recognize ms (median / p95)':>34} {'fps':>6} {'read ms (median / p95)':>24} {'read fps':>9}"
    print(f"{'source':<20} {head}")
    for name, (fm, fp), (rm, rp) in rows:
        print(f"{name:<20} {fm:>20.1f} / {fp:>10.1f} {1e3 / fm:>6.2f} {rm:>12.2f} / {rp:>8.2f} {1e3 / rm:>9.0f}")


READER = textwrap.dedent(
    """
    import resource, sys, tracemalloc
    from thor.datasets import open_recording
    tracemalloc.start()
    ds = open_recording(sys.argv[1], depth_topic=sys.argv[2], labels_topic=sys.argv[3])
    n = sum(1 for _ in ds)
    peak = tracemalloc.get_traced_memory()[1]
    print(n, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss, peak, ds.stats["max_buffered"])
    """
)


def memory(root: Path, n: int) -> None:
    frames = scene_frames(root, scale=0.5)
    print(
        f"\npeak memory reading every frame (320x240 depth + labels + CameraInfo, MCAP), load {os.getloadavg()[0]:.1f}"
    )
    print(
        f"{'frames':>8} {'file MB':>8} {'read s':>7} {'ru_maxrss MB':>13} {'tracemalloc peak MB':>20} {'msgs held':>10}"
    )
    env = {**os.environ, "PYTHONPATH": str(REPO / "python")}
    for count in (n // 10, n):
        bag = write_recording(root / f"mem-{count}", cycle(frames, count), kind="mcap")
        size = sum(p.stat().st_size for p in bag.iterdir()) / 2**20
        t = time.perf_counter()
        r = subprocess.run(
            [sys.executable, "-c", READER, str(bag), DEPTH, LABELS], capture_output=True, text=True, env=env, check=True
        )
        secs = time.perf_counter() - t
        got, rss_kb, peak, held = (int(v) for v in r.stdout.split())
        assert got == count, r.stdout
        print(f"{count:>8} {size:>8.0f} {secs:>7.1f} {rss_kb / 1024:>13.1f} {peak / 2**20:>20.1f} {held:>10}")
        for p in bag.iterdir():
            p.unlink()
        bag.rmdir()


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("library", type=Path)
    ap.add_argument("--frames", type=int, default=500)
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--memory-frames", type=int, default=10_000)
    ap.add_argument("--skip-speed", action="store_true")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="bench-rosbag-") as tmp:
        root = Path(tmp)
        if not args.skip_speed:
            speed(Library.load(args.library), root, args.frames, args.workers)
        if args.memory_frames:
            memory(root, args.memory_frames)


if __name__ == "__main__":
    main()

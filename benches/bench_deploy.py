"""Benchmark: what a robot pays to start and to stream -- import time, workers ready, serve overhead.

    python benches/bench_deploy.py LIB SCENES [--frames 50] [--runs 5] [--workers 2]

- ``import thor.recognize``: the total of ``python -X importtime`` (fresh interpreters).
- Recognizer ready: ``Recognizer(lib, RecognizerParams(max_workers=W)).start()`` in a fresh
  interpreter that has imported thor and loaded the library (the workers' start only).
- Per-frame latency over ``--frames`` frames (SCENES is a ``thor scenes`` folder, cycled):
  in-process (``np.load`` of the frame's .npy files + ``recognize_frame``) against a
  ``thor serve LIB`` round trip (request line written, result line read) with the same
  files and worker count, run in alternating blocks of 10 so that both see the same load.
  The serve overhead is measured per frame as the wall time beyond the frame's own
  ``total_ms`` (which both report), so that the load of other jobs cancels out.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from _common import median_p95
from thor.camera import CameraIntrinsics
from thor.library import Library
from thor.recognize import Recognizer, RecognizerParams
from thor.synthetic.scene_format import read_frame

READY = r"""
import sys, time
from thor import Library, Recognizer, RecognizerParams
lib = Library.load(sys.argv[1])
t = time.perf_counter()
rec = Recognizer(lib, RecognizerParams(max_workers=int(sys.argv[2]))).start()
print(time.perf_counter() - t)
rec.close()
"""


def import_ms() -> float:
    out = subprocess.run(
        [sys.executable, "-X", "importtime", "-c", "import thor.recognize"], capture_output=True, text=True, check=True
    )
    last = [line for line in out.stderr.splitlines() if line.rstrip().endswith("| thor.recognize")][-1]
    return int(last.split("|")[1]) / 1e3


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("library", type=Path)
    ap.add_argument("scenes", type=Path)
    ap.add_argument("--frames", type=int, default=50)
    ap.add_argument("--runs", type=int, default=5)
    ap.add_argument("--workers", type=int, default=2)
    args = ap.parse_args()

    imports = [import_ms() for _ in range(args.runs)]
    print(f"import thor.recognize: median {statistics.median(imports):.0f} ms over {args.runs} fresh interpreters")
    ready = [
        float(
            subprocess.run(
                [sys.executable, "-c", READY, str(args.library), str(args.workers)],
                capture_output=True,
                text=True,
                check=True,
            ).stdout
        )
        for _ in range(args.runs)
    ]
    print(
        f"Recognizer ready with {args.workers} workers: median {statistics.median(ready):.2f} s "
        f"(min {min(ready):.2f}, max {max(ready):.2f}) over {args.runs} runs"
    )

    metas = sorted(args.scenes.glob("*.json"))
    with tempfile.TemporaryDirectory() as tmp:
        files = []
        for k, meta in enumerate(metas):
            f = read_frame(meta)
            d, lab, cam = Path(tmp, f"d{k}.npy"), Path(tmp, f"l{k}.npy"), Path(tmp, f"c{k}.json")
            np.save(d, f.depth)
            np.save(lab, f.labels)
            f.intrinsics.save(cam)
            files.append((d, lab, cam))
        order = [files[k % len(files)] for k in range(args.frames)]
        lib = Library.load(args.library)
        local: list[float] = []
        served: list[float] = []
        local_extra: list[float] = []  # wall time beyond recognize_frame's own total_ms
        served_extra: list[float] = []
        serve = subprocess.Popen(
            [sys.executable, "-m", "thor", "serve", str(args.library), "--workers", str(args.workers)],
            stdin=subprocess.PIPE,
            stdout=subprocess.PIPE,
            text=True,
        )
        assert serve.stdin is not None and serve.stdout is not None
        with Recognizer(lib, RecognizerParams(max_workers=args.workers)).start() as rec:

            def in_process(d: Path, lab: Path, cam: Path) -> None:
                t = time.perf_counter()
                result = rec.recognize_frame(np.load(d), np.load(lab), CameraIntrinsics.read(cam))
                local.append((time.perf_counter() - t) * 1e3)
                local_extra.append(local[-1] - result.total_ms)

            def round_trip(d: Path, lab: Path, cam: Path) -> None:
                assert serve.stdin is not None and serve.stdout is not None
                t = time.perf_counter()
                serve.stdin.write(json.dumps({"depth": str(d), "labels": str(lab), "intrinsics": str(cam)}) + "\n")
                serve.stdin.flush()
                doc = json.loads(serve.stdout.readline())
                served.append((time.perf_counter() - t) * 1e3)
                assert "error" not in doc, doc
                served_extra.append(served[-1] - doc["total_ms"])

            for warm in order[:2]:  # both sides warm (first-call caches, the server's start-up)
                in_process(*warm)
                round_trip(*warm)
            for values in (local, served, local_extra, served_extra):
                values.clear()
            for start in range(0, len(order), 10):
                for frame in order[start : start + 10]:
                    in_process(*frame)
                for frame in order[start : start + 10]:
                    round_trip(*frame)
        serve.stdin.close()
        serve.wait(timeout=60)
    lm, lp = median_p95(local)
    sm, sp = median_p95(served)
    print(f"per frame over {len(order)} frames, {args.workers} workers ({len(files)} distinct frames):")
    print(f"  in-process np.load + recognize_frame: median {lm:.1f} ms, p95 {lp:.1f} ms")
    print(f"  thor serve round trip:                median {sm:.1f} ms, p95 {sp:.1f} ms")
    print(f"  difference of medians: {sm - lm:+.1f} ms per frame (includes load noise between the runs)")
    le, se = statistics.median(local_extra), statistics.median(served_extra)
    print(
        f"  beyond recognize_frame's own total_ms, per frame: in-process {le:.2f} ms (np.load, camera file), "
        f"thor serve {se:.2f} ms (request, files, JSON out, pipes); serve overhead {se - le:+.2f} ms"
    )


if __name__ == "__main__":
    main()

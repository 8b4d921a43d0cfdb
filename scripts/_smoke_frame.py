"""A small library and one frame for the wheel smoke tests (scripts/wheel-smoke.sh,
scripts/smoke-aarch64.sh), made by the checkout's own environment (it needs [train]):
OUT/lib, OUT/depth.npy, OUT/labels.npy, OUT/camera.json.  Usage: python3 _smoke_frame.py OUT
"""

import sys
from pathlib import Path

import numpy as np

from thor.library import LibraryConfig, build_library
from thor.library.classifiers import ClassifierConfig
from thor.library.config import TrainsetConfig
from thor.synthetic.procedural import make_object
from thor.synthetic.scene_format import read_frame
from thor.synthetic.scenes import SceneParams, generate_scenes

out = Path(sys.argv[1])
meshes = {n: make_object(n) for n in ("cracker_box", "soup_can", "bottle")}
config = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=30.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=60, patience=8),
    heldout_fraction=0.0,
    n_jobs=1,
)
build_library(meshes, out / "lib", config, progress=False)
(path,) = generate_scenes(
    meshes, out / "scene", n=1, seed=3, params=SceneParams(n_objects=(3, 3), cameras=SceneParams().cameras[:1])
)
frame = read_frame(path)
np.save(out / "depth.npy", frame.depth)
np.save(out / "labels.npy", frame.labels)
frame.intrinsics.save(out / "camera.json")

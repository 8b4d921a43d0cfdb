"""What a library build depends on: :class:`TrainsetConfig` (how training samples are
made) and :class:`LibraryConfig` (samples, classifiers, split, seeds), both saved in the
library's manifest, and the demo presets.

This module imports no renderer: a loaded library reads its configuration back without
Open3D or trimesh.
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np

from thor._validate import check_fields, check_int, check_number, check_pair
from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError
from thor.library.classifiers import ClassifierConfig
from thor.params import TopsParams
from thor.preprocess import COMPONENT_VOXELS, PreprocessParams, scale_aware_outlier_params
from thor.synthetic.sensor import SensorFamily, SensorNoise
from thor.synthetic.views import DEFAULT_INTRINSICS, ViewSphere, sphere_angles

__all__ = ["DEMO_CONFIG", "DEMO_QUICK_CONFIG", "PAPER_TRAINSET", "LibraryConfig", "TrainsetConfig"]


@dataclass(frozen=True)
class TrainsetConfig:
    """How training samples are made.

    Attributes:
        view_step_deg: polar and azimuth step of the view sphere (degrees; 5, i.e. the
            paper's pi/36, Sec. VI-A1).
        polar_min_deg, polar_max_deg: polar range (degrees; 10, 170: the authors' reference
            code drops the poles of the paper's [0, 180], Sec. VI-A1).
        intrinsics: the virtual camera (default 640 x 480, f = 525 px).
        voxel_size: voxel grid of training clouds (metres; 0.003, the test-time voxel; the
            authors' reference code uses 0.004 for synthetic clouds, 0.01 in scaled units).
        mirror: add the x, y and xy mirror images of every view (4x data).
        min_points: views with fewer points after the voxel grid are skipped (and counted).
        tops: descriptor parameters (σs, σ1, σ2, α, image grid, pad value 0.0).
        noise: the depth-sensor model each rendered view passes through before
            back-projection (:class:`~thor.synthetic.sensor.SensorNoise`; the default
            structured-light model), a :class:`~thor.synthetic.sensor.SensorFamily` (each
            view draws its own sensor from its seeded generator, :meth:`view_noise`), or
            ``None`` for ideal depth (the paper's training views).
        distance_range_m: (near, far) camera distance from the object's centre, drawn
            uniformly per view (metres; 0.5 .. 1.6 m), or ``None`` for the sphere's one
            distance per object (the nearest that keeps the object within 80 % of the image).
        outlier_removal: run the radius outlier removal that test-time clouds get
            (:data:`thor.preprocess.REAL_SENSOR`'s, scaled to ``voxel_size``) on every
            training view too.
        random_state: seeds the noise and distance of view ``v`` as ``(random_state, v)``,
            so samples do not depend on how views are split over workers.
        occluded_copies: per view, this many occluded copies are added as training samples
            (0: none, the paper's way): the view cut by a straight occluder edge at a random
            angle in the image, keeping a random ``visible_range`` fraction of its pixels;
            the pixels along the cut carry occlusion-boundary flags, and the copy is
            flipped and sliced exactly as an occluded test instance is (paper Sec. IV-D3).
            Seeded by ``(random_state, v, 1 + copy)``.
        visible_range: (low, high) fraction of a view's pixels an occluded copy keeps
            (0 < low <= high <= 1; 0.4 .. 0.9).
        component_filter: keep only the main pieces of every training cloud, as test-time
            clouds are (:func:`thor.preprocess.main_components`, linked within 3 voxels).
    """

    view_step_deg: float = 5.0
    polar_min_deg: float = 10.0
    polar_max_deg: float = 170.0
    intrinsics: CameraIntrinsics = DEFAULT_INTRINSICS
    # 3 mm, the test-time voxel (REAL_SENSOR); the paper's training views use 4 mm (PAPER_TRAINSET).
    voxel_size: float = 0.003
    mirror: bool = True
    min_points: int = 50
    # Pad 0.0, not the reference's 1.0: on held-out views of the procedural set (12
    # classes, full-slice MLP models) 0.98-0.99 accuracy against 0.54-0.84 with 1.0
    # (benches/bench_library.py compare).
    tops: TopsParams = field(default_factory=lambda: TopsParams(pad_value=0.0))
    # Train as you test (issue 12): on 21 YCB-Video classes at 20°, the paper's ideal,
    # fixed-distance, unfiltered training views scored 79.8 ± 5.2 / 78.4 ± 7.4 % mean
    # per-class accuracy on two held-out synthetic clutter configurations and 13/21 real
    # YCB-Video instances; these defaults 89.0 ± 1.3 / 84.3 ± 3.9 % and 16/21
    # (benches/bench_accuracy.py, 3 seeds x 6 scenes).
    noise: SensorNoise | SensorFamily | None = field(default_factory=SensorNoise)
    distance_range_m: tuple[float, float] | None = (0.5, 1.6)
    outlier_removal: bool = True
    random_state: int = 0
    # Occlusion in training (issue 12): off by default because, measured on the same 21
    # classes at 20° (benches/bench_accuracy.py, 3 seeds x 6 scenes, heuristics), one copy per
    # view gave robot clutter 90.8 +- 0.8 % (default 89.0 +- 1.3), handheld clutter 81.5 +- 2.4
    # (84.4 +- 3.6), real YCB-Video frames 14/21 (16/21), and a build 1.1-1.8x as long.
    occluded_copies: int = 0
    visible_range: tuple[float, float] = (0.4, 0.9)
    component_filter: bool = True

    def __post_init__(self) -> None:
        check_number("TrainsetConfig", "view_step_deg", self.view_step_deg, lo=0, hi=180, lo_open=True, unit="degrees")
        check_number("TrainsetConfig", "voxel_size", self.voxel_size, lo=0, lo_open=True, unit="metres")
        for name in ("polar_min_deg", "polar_max_deg"):  # the sphere checks their order
            check_number("TrainsetConfig", name, getattr(self, name), lo=0, hi=180, unit="degrees")
        check_int("TrainsetConfig", "min_points", self.min_points, lo=4)
        if self.distance_range_m is not None:
            near_far = check_pair("TrainsetConfig", "distance_range_m", self.distance_range_m, lo=0.05, strict=False)
            object.__setattr__(self, "distance_range_m", near_far)
        for name in ("outlier_removal", "component_filter"):
            if not isinstance(getattr(self, name), bool):
                raise InvalidParameterError(f"TrainsetConfig.{name} = {getattr(self, name)!r}: must be a bool")
        check_int("TrainsetConfig", "random_state", self.random_state, lo=0)
        check_int("TrainsetConfig", "occluded_copies", self.occluded_copies, lo=0, hi=16)
        visible = check_pair(
            "TrainsetConfig", "visible_range", self.visible_range, lo=0.0, strict=False, unit="fractions"
        )
        if visible[0] <= 0 or visible[1] > 1:
            raise InvalidParameterError(
                f"TrainsetConfig.visible_range = {self.visible_range!r}: "
                "need 0 < low <= high <= 1 (fractions of a view)"
            )
        object.__setattr__(self, "visible_range", visible)
        self.sphere()  # validates the polar range

    def sphere(self) -> ViewSphere:
        """The view sphere of these settings."""
        step = math.radians(self.view_step_deg)
        return ViewSphere(
            polar_step=step,
            azimuth_step=step,
            polar_min=math.radians(self.polar_min_deg),
            polar_max=math.radians(self.polar_max_deg),
        )

    def preprocess(self) -> PreprocessParams:
        """Training-view preprocessing: voxel grid, radius outlier removal only with
        ``outlier_removal``, the main pieces only with ``component_filter``, scale by σs."""
        radius, neighbours = scale_aware_outlier_params(self.voxel_size) if self.outlier_removal else (None, 1)
        return PreprocessParams(
            voxel_size=self.voxel_size,
            outlier_radius=radius,
            outlier_min_neighbours=neighbours,
            sigma_s=self.tops.sigma_s,
            component_radius=COMPONENT_VOXELS * self.voxel_size if self.component_filter else None,
        )

    def view_rng(self, view: int) -> np.random.Generator | None:
        """The generator of view ``view``'s noise and distance (``None`` when neither is used)."""
        if self.noise is None and self.distance_range_m is None:
            return None
        return np.random.default_rng([self.random_state, int(view)])

    def view_noise(self, rng: np.random.Generator | None) -> SensorNoise | None:
        """The sensor model of a view whose generator is ``rng`` (:meth:`view_rng`, after its
        distance draw): ``noise`` itself, or a draw from it when it is a family."""
        if isinstance(self.noise, SensorFamily):
            assert rng is not None  # view_rng gives one whenever noise is set
            return self.noise.sample(rng)
        return self.noise

    def occlusion_rng(self, view: int, copy: int) -> np.random.Generator:
        """The generator of occluded copy ``copy`` of view ``view`` (independent of the view's
        noise and distance draws, so adding copies leaves the whole views unchanged)."""
        return np.random.default_rng([self.random_state, int(view), 1 + int(copy)])

    @property
    def n_views(self) -> int:
        """Views per object."""
        return int(sphere_angles(self.sphere())[0].size)

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form."""
        d = asdict(self)
        d["intrinsics"] = self.intrinsics.to_dict()
        d["tops"] = self.tops.to_dict()
        if isinstance(self.noise, SensorFamily):
            d["noise"] = {"family": self.noise.to_dict()}
        else:
            d["noise"] = None if self.noise is None else self.noise.to_dict()
        d["distance_range_m"] = None if self.distance_range_m is None else list(self.distance_range_m)
        d["visible_range"] = list(self.visible_range)
        return d

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrainsetConfig:
        """Inverse of :meth:`to_dict`; every field is required and unknown keys are an error."""
        d = {**_BEFORE_ADDED, **check_fields(cls, data, optional=_BEFORE_ADDED)}
        d["intrinsics"] = CameraIntrinsics.from_dict(d["intrinsics"])
        d["tops"] = TopsParams.from_dict(d["tops"])
        if isinstance(d.get("noise"), dict) and "family" in d["noise"]:
            d["noise"] = SensorFamily.from_dict(check_fields(_FamilyForm, d["noise"])["family"])
        elif d.get("noise") is not None:
            d["noise"] = SensorNoise.from_dict(d["noise"])
        if d.get("distance_range_m") is not None:
            d["distance_range_m"] = tuple(d["distance_range_m"])
        d["visible_range"] = tuple(d["visible_range"])
        return cls(**d)

    def digest(self) -> str:
        """sha256 of the canonical JSON form: what a cache must match.  Fields added after
        the first format version count only when they differ from the values that builds
        had before them, so caches made then stay valid."""
        d = self.to_dict()
        for name, before in _BEFORE_ADDED.items():
            if d[name] == before:
                del d[name]
        return hashlib.sha256(json.dumps(d, sort_keys=True, allow_nan=False).encode()).hexdigest()


@dataclass(frozen=True)
class _FamilyForm:
    """The JSON form of a family-valued ``TrainsetConfig.noise``: ``{"family": {...}}``."""

    family: dict[str, Any]


#: Fields added to TrainsetConfig after libraries of format version 1 were first written,
#: with the values every build had before them (ideal depth, the sphere's one distance, no
#: outlier removal, no occluded copies, no component filter): a manifest or cache stamp
#: without them means these values, whatever the defaults are now.
_BEFORE_ADDED: dict[str, Any] = {
    "noise": None,
    "distance_range_m": None,
    "outlier_removal": False,
    "random_state": 0,
    "occluded_copies": 0,
    "visible_range": [0.4, 0.9],
    "component_filter": False,
}


@dataclass(frozen=True)
class LibraryConfig:
    """Everything a library build depends on; saved in the library's manifest.

    Attributes:
        trainset: views, preprocessing and descriptor parameters.
        classifier: classifier kind and hyperparameters.
        heldout_fraction: share of each object's views (with their mirror images) held
            out to report accuracy; the models are trained on the rest.
        face_tolerance: two face areas are similar within this fraction of the larger.
        random_state: seeds the split and the classifiers.
        n_jobs: local worker processes for rendering, descriptors and training (results do
            not depend on it; a build with ``scheduler=`` uses the cluster's workers instead).
        max_build_seconds: warn (:class:`LibraryCostWarning`) when the estimate exceeds it.
    """

    trainset: TrainsetConfig = field(default_factory=TrainsetConfig)
    classifier: ClassifierConfig = field(default_factory=ClassifierConfig)
    heldout_fraction: float = 0.15
    face_tolerance: float = 0.2
    random_state: int = 0
    n_jobs: int = 2
    max_build_seconds: float = 4 * 3600.0

    def __post_init__(self) -> None:
        check_number("LibraryConfig", "heldout_fraction", self.heldout_fraction, lo=0, hi=1, hi_open=True)
        check_number("LibraryConfig", "face_tolerance", self.face_tolerance, lo=0, hi=1, hi_open=True)
        check_int("LibraryConfig", "random_state", self.random_state, lo=0)
        check_int("LibraryConfig", "n_jobs", self.n_jobs, lo=1)
        check_number("LibraryConfig", "max_build_seconds", self.max_build_seconds, lo=0, lo_open=True, unit="seconds")

    def to_dict(self) -> dict[str, Any]:
        """Plain-JSON form (what the manifest stores)."""
        return {
            "trainset": self.trainset.to_dict(),
            "classifier": self.classifier.to_dict(),
            "heldout_fraction": self.heldout_fraction,
            "face_tolerance": self.face_tolerance,
            "random_state": self.random_state,
            "n_jobs": self.n_jobs,
            "max_build_seconds": self.max_build_seconds,
        }

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> LibraryConfig:
        """Inverse of :meth:`to_dict`; every field is required and unknown keys are an error."""
        d = check_fields(cls, data)
        d["trainset"] = TrainsetConfig.from_dict(d["trainset"])
        d["classifier"] = ClassifierConfig.from_dict(d["classifier"])
        return cls(**d)


#: Training views as the paper makes them (Sec. VI-A1): ideal depth, one camera distance per
#: object, 4 mm voxels, no outlier removal (``thor build-library --paper``).
PAPER_TRAINSET = TrainsetConfig(
    voxel_size=0.004, noise=None, distance_range_m=None, outlier_removal=False, random_state=0, component_filter=False
)

#: The demo's settings: 20° views and a smaller MLP (256-128), for a build of the 12
#: procedural objects in about two minutes on two cores.
DEMO_CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=20.0, polar_min_deg=20.0, polar_max_deg=160.0),
    classifier=ClassifierConfig(hidden_layers=(256, 128), max_epochs=30, patience=5),
)

#: ``thor demo --quick``: 30° views and a small MLP, for a sub-minute run (CI).
DEMO_QUICK_CONFIG = LibraryConfig(
    trainset=TrainsetConfig(view_step_deg=30.0, polar_min_deg=30.0, polar_max_deg=150.0),
    classifier=ClassifierConfig(hidden_layers=(64,), max_epochs=15, patience=4),
)

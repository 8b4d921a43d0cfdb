"""The geometry of training views: the view sphere, camera poses on it, and (re-exported
from :mod:`thor.groups`, where recognition reads them) the three view groups front/side/top
with the rule that assigns views to them (paper Sec. IV-C1).

Nothing here ray-casts, so this module imports neither Open3D nor trimesh at run time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from thor.camera import CameraIntrinsics
from thor.errors import InvalidParameterError
from thor.groups import GROUPS, main_view_axes, view_groups

if TYPE_CHECKING:
    import trimesh

__all__ = [
    "DEFAULT_INTRINSICS",
    "GROUPS",
    "ViewSphere",
    "camera_pose_on_sphere",
    "look_at_pose",
    "main_view_axes",
    "sphere_angles",
    "view_groups",
]

#: A 640×480 structured-light camera (PrimeSense / Kinect v1 class), the default.
DEFAULT_INTRINSICS = CameraIntrinsics(fx=525.0, fy=525.0, cx=319.5, cy=239.5, width=640, height=480)


@dataclass(frozen=True)
class ViewSphere:
    """Camera positions on a sphere around the object (angles in radians, distance in metres).

    Polar angles are ``k * polar_step`` for k = 0, 1, … within [``polar_min``,
    ``polar_max``]; the defaults (step π/36, 10°…170°) drop 0°, 5°, 175° and 180° as the
    reference does, giving 33 polar × 72 azimuth = 2,376 views.  ``distance_m=None`` picks
    the smallest distance ≥ ``min_distance_m`` at which the mesh's bounding sphere fills at
    most ``fill`` of the half-height/half-width of the image.
    """

    polar_step: float = math.pi / 36
    azimuth_step: float = math.pi / 36
    polar_min: float = math.pi / 18
    polar_max: float = 17 * math.pi / 18
    distance_m: float | None = None
    min_distance_m: float = 0.6
    fill: float = 0.8
    overlap: float = math.radians(10.0)

    def __post_init__(self) -> None:
        for name in ("polar_step", "azimuth_step"):
            v = getattr(self, name)
            if not (math.isfinite(v) and 0 < v <= math.pi):
                raise InvalidParameterError(f"ViewSphere.{name}={v!r} must be in (0, π] radians")
        if not (0 <= self.polar_min <= self.polar_max <= math.pi):
            raise InvalidParameterError(
                f"ViewSphere polar range [{self.polar_min!r}, {self.polar_max!r}] must satisfy "
                "0 <= polar_min <= polar_max <= π (radians)"
            )
        if self.distance_m is not None and not (math.isfinite(self.distance_m) and self.distance_m > 0):
            raise InvalidParameterError(f"ViewSphere.distance_m={self.distance_m!r} must be > 0 m")
        if not (math.isfinite(self.min_distance_m) and self.min_distance_m > 0):
            raise InvalidParameterError(f"ViewSphere.min_distance_m={self.min_distance_m!r} must be > 0 m")
        if not (0 < self.fill <= 1):
            raise InvalidParameterError(f"ViewSphere.fill={self.fill!r} must be in (0, 1]")
        if not (0 <= self.overlap < math.pi / 2):
            raise InvalidParameterError(f"ViewSphere.overlap={self.overlap!r} must be in [0, π/2) radians")

    def distance_for(self, mesh: trimesh.Trimesh, intrinsics: CameraIntrinsics) -> float:
        """Camera distance (m) from the bounding-box centre for this mesh and camera."""
        if self.distance_m is not None:
            return self.distance_m
        radius = 0.5 * float(np.linalg.norm(mesh.extents))
        half_fov = min(
            math.atan(self.fill * intrinsics.width / 2 / intrinsics.fx),
            math.atan(self.fill * intrinsics.height / 2 / intrinsics.fy),
        )
        return max(self.min_distance_m, radius / math.sin(half_fov))


def sphere_angles(sphere: ViewSphere) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Polar and azimuth angles (n,) of every view, polar-major (view index order)."""
    eps = 1e-9
    n_polar = int(math.floor(math.pi / sphere.polar_step + eps)) + 1
    polar = np.arange(n_polar) * sphere.polar_step
    polar = polar[(polar >= sphere.polar_min - eps) & (polar <= sphere.polar_max + eps)]
    n_az = int(math.ceil(2 * math.pi / sphere.azimuth_step - eps))
    azimuth = np.arange(n_az) * sphere.azimuth_step
    pp, aa = np.meshgrid(polar, azimuth, indexing="ij")
    return pp.reshape(-1), aa.reshape(-1)


def camera_pose_on_sphere(
    polar: float, azimuth: float, distance: float, centre: NDArray[np.float64]
) -> NDArray[np.float64]:
    """4×4 camera-to-object transform of the camera at (polar, azimuth) looking at ``centre``."""
    st, ct, sp, cp = math.sin(polar), math.cos(polar), math.sin(azimuth), math.cos(azimuth)
    r_hat = np.array([st * cp, st * sp, ct])
    e_theta = np.array([ct * cp, ct * sp, -st])
    e_phi = np.array([-sp, cp, 0.0])
    pose = np.eye(4)
    pose[:3, 0] = e_phi
    pose[:3, 1] = e_theta
    pose[:3, 2] = -r_hat
    pose[:3, 3] = np.asarray(centre, dtype=np.float64) + distance * r_hat
    return pose


def look_at_pose(
    position: NDArray[np.float64], target: NDArray[np.float64], down: NDArray[np.float64]
) -> NDArray[np.float64]:
    """4×4 camera-to-world pose of a camera at ``position`` looking at ``target``.

    ``down`` is the world direction that should appear downwards in the image (e.g. −z for
    a z-up world); it must not be parallel to the viewing direction.
    """
    pos = np.asarray(position, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - pos
    nz = np.linalg.norm(z)
    if nz == 0:
        raise InvalidParameterError("look_at_pose: position and target coincide")
    z /= nz
    d = np.asarray(down, dtype=np.float64)
    y = d - (d @ z) * z
    ny = np.linalg.norm(y)
    if ny < 1e-9:
        raise InvalidParameterError("look_at_pose: 'down' is parallel to the viewing direction")
    y /= ny
    x = np.cross(y, z)
    pose = np.eye(4)
    pose[:3, 0], pose[:3, 1], pose[:3, 2], pose[:3, 3] = x, y, z, pos
    return pose

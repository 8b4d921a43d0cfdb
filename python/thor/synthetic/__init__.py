"""Synthetic data: meshes in, training views and cluttered scenes with exact ground truth out.

- :mod:`thor.synthetic.meshes`       -- mesh loading (OBJ/PLY/STL/GLB; YCB folder layouts), metric-scale checks
- :mod:`thor.synthetic.procedural`   -- the embedded default objects: 12 procedural household classes
- :mod:`thor.synthetic.render`       -- training views on a view sphere (CPU ray casting)
- :mod:`thor.synthetic.views`        -- the view sphere and camera poses (groups: :mod:`thor.groups`)
- :mod:`thor.synthetic.sensor`       -- the depth-sensor noise model and families of them
- :mod:`thor.synthetic.scenes`       -- cluttered table-top scenes seen by robot-like cameras
- :mod:`thor.synthetic.scene_format` -- the ``thor-scene`` on-disk format (reading needs no renderer)

The names below are loaded on first use, so ``import thor.synthetic`` does not import
Open3D or trimesh.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from thor._lazy import lazy_exports

if TYPE_CHECKING:
    from thor.synthetic.meshes import load_mesh, load_mesh_set
    from thor.synthetic.procedural import default_objects
    from thor.synthetic.render import render_view, render_views
    from thor.synthetic.scene_format import InstanceInfo, SceneFrame, list_frames, read_frame, write_frame
    from thor.synthetic.scenes import CameraRig, SceneParams, generate_scenes
    from thor.synthetic.sensor import SensorFamily, SensorNoise, apply_sensor_noise
    from thor.synthetic.views import ViewSphere

__all__ = [
    "CameraRig",
    "InstanceInfo",
    "SceneFrame",
    "SceneParams",
    "SensorFamily",
    "SensorNoise",
    "ViewSphere",
    "apply_sensor_noise",
    "default_objects",
    "generate_scenes",
    "list_frames",
    "load_mesh",
    "load_mesh_set",
    "read_frame",
    "render_view",
    "render_views",
    "write_frame",
]

__getattr__, __dir__ = lazy_exports(
    __name__,
    {
        "load_mesh": "thor.synthetic.meshes",
        "load_mesh_set": "thor.synthetic.meshes",
        "default_objects": "thor.synthetic.procedural",
        "ViewSphere": "thor.synthetic.render",
        "render_view": "thor.synthetic.render",
        "render_views": "thor.synthetic.render",
        "InstanceInfo": "thor.synthetic.scene_format",
        "SceneFrame": "thor.synthetic.scene_format",
        "list_frames": "thor.synthetic.scene_format",
        "read_frame": "thor.synthetic.scene_format",
        "write_frame": "thor.synthetic.scene_format",
        "CameraRig": "thor.synthetic.scenes",
        "SceneParams": "thor.synthetic.scenes",
        "generate_scenes": "thor.synthetic.scenes",
        "SensorFamily": "thor.synthetic.sensor",
        "SensorNoise": "thor.synthetic.sensor",
        "apply_sensor_noise": "thor.synthetic.sensor",
    },
    __all__,
)

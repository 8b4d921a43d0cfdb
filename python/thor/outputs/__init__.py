"""Recognition results written for robotics tools, on the recording's clock.

- :mod:`thor.outputs.geometry` -- :func:`frame_geometry`: each instance's mask summary and its
  3-D centroid and extents in the camera frame (from the cloud the descriptor saw)
- :mod:`thor.outputs.mcap`     -- :class:`ResultsWriter`: one message per frame into an MCAP
  file, ``vision_msgs/Detection3DArray`` plus a complete JSON ``std_msgs/String`` (the ``ros`` extra)
- :mod:`thor.outputs.rrd`      -- :class:`RerunWriter`: a Rerun ``.rrd`` recording (the ``rerun`` extra)

Each writes into a temporary file beside its target and moves it into place when closed
without an error (:func:`thor._io.atomic_write`): a reader never sees half a file.
"""

from __future__ import annotations

import os
from pathlib import Path

from thor._io import atomic_write

__all__ = ["publish_file"]


def publish_file(finished: Path, target: Path) -> Path:
    """Move the complete file ``finished`` to ``target`` atomically (fsynced, then renamed)."""
    return atomic_write(target, lambda tmp: os.replace(finished, tmp))

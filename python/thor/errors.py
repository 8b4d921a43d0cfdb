"""Typed errors raised by thor.

Every error thor raises for bad input is a :class:`ThorValueError` (a ``ValueError``), and
its message names the offending input, the limit it broke and how to fix it.  Errors raised
by the Rust core (``thor._tops``) are instances of the classes below too: the binding looks
them up here, so there is one hierarchy for the whole package.
"""

from __future__ import annotations

__all__ = [
    "ThorError",
    "ThorValueError",
    "InvalidCloudError",
    "DegenerateCloudError",
    "InvalidParameterError",
    "InvalidFiltrationError",
    "GridRangeError",
    "SliceCountError",
    "IntrinsicsError",
    "FrameError",
    "SegmentationError",
    "MeshError",
    "SceneError",
    "MeshScaleWarning",
    "LibraryError",
    "LibraryInputError",
    "LibraryCostWarning",
    "CacheMismatchError",
    "LibraryExistsError",
    "LibraryFormatError",
    "LibraryIntegrityError",
    "LibraryParamsError",
    "UntrustedModelError",
    "LibraryChangedError",
    "CalibrationError",
    "NotCalibratedError",
    "DatasetError",
    "RecordingError",
    "InputFileError",
    "WorkerError",
    "ClusterError",
    "MissingExtraError",
    "UsageError",
    "CommandError",
    "OutputPathError",
    "SwapJournalError",
]


class ThorError(Exception):
    """Base class of every error raised by thor."""


class ThorValueError(ThorError, ValueError):
    """Bad input: a value that thor cannot work with.  Subclasses say which kind."""


class InvalidCloudError(ThorValueError):
    """A point cloud that is empty, of the wrong shape or dtype, or holds NaN/inf or a
    coordinate beyond the core's magnitude limit (``thor._tops.MAX_MAGNITUDE``)."""


class DegenerateCloudError(InvalidCloudError):
    """A cloud with too few points, or coplanar/collinear points, for the requested step."""


class InvalidParameterError(ThorValueError):
    """A parameter outside its valid range (e.g. a non-positive slice thickness)."""


class GridRangeError(ThorValueError):
    """A persistence pair falls outside the persistence-image grid (object too wide), or a
    cloud is wider than the core's strip limit (``thor._tops.MAX_STRIPS`` strips along x or
    sigma2 widths along y: a wrong scale or a far outlier), refused before any work."""


class SliceCountError(ThorValueError):
    """A cloud has more TOPS slices than the descriptor length (``n_slices``) allows, or than
    the core's slice limit (``thor._tops.MAX_SLICES``), refused before any work."""


class IntrinsicsError(ThorValueError):
    """Camera intrinsics that are malformed (non-positive focal length, bad size, ...)."""


class FrameError(ThorValueError):
    """An RGB-D frame whose images disagree (shapes, dtypes, label ids)."""


class SegmentationError(FrameError):
    """A depth frame that cannot be segmented without a mask: too few valid depth pixels, no
    support plane with enough inliers, or a given plane that no pixel lies above.  The
    message names the frame's numbers and the parameter to change (or: pass ``--labels``)."""


class MeshError(ThorValueError):
    """A mesh file that cannot be read, is empty, or is not in metres."""


class SceneError(ThorValueError):
    """A scene that cannot be generated or read (objects do not fit, bad metadata)."""


class MeshScaleWarning(UserWarning):
    """A mesh whose size suggests it is not in metres (e.g. millimetres); the message names
    the file, the extent found and the scale factor that would fix it."""


class InvalidFiltrationError(ThorValueError):
    """A vertex/edge filtration that is not one (edge before its vertices, NaN, bad index),
    or a persistence diagram that is not one (a NaN, a death before its birth)."""


class LibraryError(ThorValueError):
    """A trained-model library directory that cannot be written or loaded.  Subclasses say why."""


class LibraryInputError(ThorValueError):
    """Meshes a library cannot be built from (none, one class, duplicate names)."""


class LibraryCostWarning(UserWarning):
    """The requested build is estimated to take very long."""


class CacheMismatchError(ThorValueError):
    """A descriptor cache made with other parameters, or for another mesh."""


class LibraryExistsError(LibraryError):
    """The target of a library write already exists (and ``overwrite`` is off, or it is not a
    thor library that may be replaced)."""


class LibraryFormatError(LibraryError):
    """A library whose ``manifest.json`` is missing, unreadable, malformed, of another format
    or of an unsupported format version, or whose models cannot be loaded by this install."""


class LibraryIntegrityError(LibraryError):
    """A library whose files do not match its manifest: checksum mismatch (tampered or
    truncated), a listed file missing, an unlisted file present, or an unsafe path."""


class LibraryParamsError(LibraryError):
    """A library built with parameters other than the ones the caller expects."""


class UntrustedModelError(LibraryError):
    """A model file holding types outside the explicit trusted list (it is not loaded)."""


class LibraryChangedError(LibraryError):
    """The library folder a running recognizer loaded was changed, replaced or removed since:
    its worker processes are not restarted on another library (the recognizer would answer
    from two).  Load the library again: a new :class:`~thor.recognize.Recognizer`, or restart
    ``thor serve``."""


class CalibrationError(ThorValueError):
    """Calibration data a temperature cannot be fitted on (no instance a model group can
    score, mismatched logits and labels)."""


class NotCalibratedError(CalibrationError):
    """Calibrated thresholds or the combined novelty asked of a library that has none
    (never calibrated, calibrated by an older thor, or built without Mahalanobis
    statistics); the message names the library and the command that fixes it."""


class DatasetError(ThorValueError):
    """A dataset folder that cannot be read: wrong layout, no frames, images of mismatched
    sizes, ground truth naming classes the library does not know.  The message names the
    file and what was expected."""


class RecordingError(DatasetError):
    """A robot recording (ROS 1 bag, ROS 2 bag, MCAP file) that cannot be read as frames: a
    missing or truncated file, a topic it does not have (the message lists those it has), a
    message type or image encoding thor does not decode, no camera intrinsics.  The message
    names the file (and topic) and the fix."""


class InputFileError(ThorValueError):
    """A file passed on the command line that cannot be read safely: missing, binary where
    text is expected, malformed, or declaring more data than thor's limits allow (the limits
    are in :mod:`thor._files`).  The message names the file and the limit."""


class WorkerError(ThorError, RuntimeError):
    """A worker process of a parallel recognizer could not start or died; the message
    carries the worker's own error."""


class ClusterError(ThorError, RuntimeError):
    """A Dask cluster that cannot be used: a malformed ``--scheduler`` address, a scheduler
    that cannot be reached, no workers, or a build whose cache is not where the workers can
    read it; the message names the address or path and the fix."""


class MissingExtraError(ThorError, ImportError):
    """A feature whose optional dependencies are not installed (rendering and library building
    need ``thor-tops[train]``, figures ``thor-tops[report]``); the message names the extra to
    install.  An ``ImportError`` too, so code that probes for optional features still works."""


class UsageError(ThorError):
    """Command-line arguments that do not make sense together (``thor`` exits with 2)."""


class CommandError(ThorError):
    """A ``thor`` command that cannot do its job; the message is the one line shown (exit 1)."""


class OutputPathError(ThorValueError):
    """An output path that cannot be written (missing or file-typed parent, read-only
    folder, a folder where a file is wanted); raised before any work is done."""


class SwapJournalError(ThorError, OSError):
    """A swap marker (``.<name>.swap``, the journal of a folder replacement) that thor's
    writer cannot have left: not a small regular file (a symlink, a FIFO, a device, too
    large), not the writer's JSON, or naming entries other than the writer's own staging and
    aside folders.  Recovery refuses it and changes nothing; the message names the marker and
    the fix (remove it).  An ``OSError`` too, as every other failure of the swap."""

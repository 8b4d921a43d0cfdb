"""Class-conditional Mahalanobis novelty in the last hidden layer of a library's MLPs, and
its storage in the library.

Open set is not in the paper (its decision, Sec. IV-D3, always answers a library class).  Each
MLP model gets the statistics of Lee et al. (NeurIPS 2018): the means of the last hidden
layer's activations (after the ReLU) over each class's training views and one covariance
shared by the classes (tied, Ledoit-Wolf), fitted at build time (:func:`fit_model_stats`).
An instance's distance for one model is the squared Mahalanobis distance to the *closest*
class mean relative to its median over the training views, on a log scale
(:meth:`MahalanobisStats.distance`; 0 = as typical as a median training view); its distance
is the mean over the model groups the recognizer selected.  :mod:`thor.library.calibration`
combines it with the support novelty of :mod:`thor.recognize`.  Storage: :func:`pack_stats`.
Measurements: docs/decisions.md ("Mahalanobis novelty: cost, AUROC, combination").
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray
from sklearn.pipeline import Pipeline

from thor._files import brief
from thor._validate import finite_float
from thor.errors import InvalidParameterError, LibraryFormatError
from thor.library.forward import compile_forward

__all__ = [
    "NOVELTY_METHOD",
    "NOVELTY_VERSION",
    "SCALE_RANGE",
    "MahalanobisStats",
    "fit_model_stats",
    "pack_stats",
    "stats_file_name",
    "unpack_stats",
]

#: The version of the manifest's ``"novelty"`` object this thor writes and reads.
NOVELTY_VERSION = 1
#: What the statistics are: class means and one tied covariance of the last hidden layer.
NOVELTY_METHOD = "mahalanobis-tied-last-hidden"
_MODEL_KEYS = ("file", "classes", "dim", "scale", "n_train")
_ARRAY_NAMES = ("means", "whitening")
#: Floor of a squared distance (and of the training median) before the log.
_TINY = 1e-12
#: The stored ``scale`` (a median squared whitened distance) a library may hold: from the
#: fitter's floor (:data:`_TINY`) to 1e12.  A subnormal or zero scale makes distances
#: overflow to infinity; inside, every finite squared distance up to 1e296 gives a finite one.
SCALE_RANGE: tuple[float, float] = (_TINY, 1e12)
#: The most training views a model's statistics may claim (a library has ~10^3-10^5).
MAX_TRAIN_VIEWS = 10**9
_REBUILD = "rebuild the library (the Mahalanobis statistics are fitted at build time)"


@dataclass(frozen=True, eq=False)
class MahalanobisStats:
    """One model's statistics.

    Attributes:
        classes: (k,) library class index of each row of ``means`` (the model's ``classes_``).
        means: (k, d) class means of the last hidden layer, whitened (``mu @ whitening``), float32.
        whitening: (d, d) ``W`` with ``W W^T`` = the inverse of the shared covariance, float32.
        scale: median over the training views of their squared distance to the closest class
            mean (squared whitened units, > 0).
        n_train: training views the statistics were fitted on.
    """

    classes: NDArray[np.intp]
    means: NDArray[np.float32]
    whitening: NDArray[np.float32]
    scale: float
    n_train: int
    #: squared norms of the whitened means (computed)
    mean_sq: NDArray[np.float64] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        for arr in (self.classes, self.means, self.whitening):
            arr.setflags(write=False)
        means = self.means.astype(np.float64)
        object.__setattr__(self, "mean_sq", np.einsum("kd,kd->k", means, means))

    @property
    def dim(self) -> int:
        """Width of the hidden layer."""
        return int(self.whitening.shape[0])

    def squared(self, hidden: ArrayLike) -> NDArray[np.float64]:
        """Squared Mahalanobis distance (m,) of hidden activations (m, d) to the closest class mean."""
        z = np.asarray(hidden, dtype=np.float32).reshape(-1, self.dim) @ self.whitening
        z64 = z.astype(np.float64)
        d2 = np.einsum("md,md->m", z64, z64)[:, None] - 2.0 * (z64 @ self.means.T.astype(np.float64))
        d2 += self.mean_sq[None, :]
        out: NDArray[np.float64] = np.maximum(d2.min(axis=1), 0.0)
        return out

    def distance(self, hidden: ArrayLike) -> NDArray[np.float64]:
        """The novelty distance (m,): ``log`` of :meth:`squared` over :attr:`scale` (0: as
        far from its closest class as the median training view; larger: farther)."""
        return np.log(np.maximum(self.squared(hidden), _TINY) / self.scale)


def fit_model_stats(model: Pipeline, x_train: ArrayLike, y_train: ArrayLike) -> MahalanobisStats | None:
    """The Mahalanobis statistics of one fitted model from its training matrix ``x_train``
    (m, features) and labels ``y_train`` (m,; the library class indices it was fitted on);
    ``None`` for a model without a compiled MLP forward pass (the SVM).

    Called once per fitted model by :func:`thor.library.build.build_library`.  The covariance is
    the Ledoit-Wolf shrinkage estimate (shrinkage chosen from the data, no parameter): the ReLU
    layer has dead and near-collinear units, so the plain estimate is singular.  It is stored as
    a whitening matrix ``W`` (``W W^T`` = the inverse covariance) with the class means already
    whitened, so recognition costs one ``(1, d) x (d, d)`` product and ``k`` squared norms.
    """
    from sklearn.covariance import ledoit_wolf

    forward = compile_forward(model)
    if forward is None:
        return None
    x = np.asarray(x_train, dtype=forward.dtype)
    y = np.asarray(y_train).ravel()
    classes = np.asarray(model.classes_).astype(np.intp)
    if x.ndim != 2 or x.shape[0] != y.size or not y.size or not np.isin(y, classes).all():
        raise InvalidParameterError(
            f"fit_model_stats: {x.shape} training matrix with {y.size} labels in {sorted(set(y.tolist()))[:20]}; "
            f"expected one row per label (at least one), labels among the model's classes {classes.tolist()[:20]}"
        )
    # in chunks: bounded temporaries on large training sets
    hidden = np.concatenate(
        [forward.hidden_and_logits(x[i : i + 4096])[0].astype(np.float64) for i in range(0, x.shape[0], 4096)]
    )
    index = np.searchsorted(classes, y)
    means = np.zeros((classes.size, hidden.shape[1]))
    np.add.at(means, index, hidden)
    counts = np.bincount(index, minlength=classes.size)
    means /= np.maximum(counts, 1)[:, None]
    cov, _ = ledoit_wolf(hidden - means[index], assume_centered=True)
    lam, vec = np.linalg.eigh(cov)
    # The shrinkage target (a multiple of I) keeps lam > 0 unless every unit is dead.
    lam = np.maximum(lam, _TINY * max(float(np.trace(cov)) / max(cov.shape[0], 1), 1.0))
    whitening = (vec / np.sqrt(lam)[None, :]).astype(np.float32)
    stats = MahalanobisStats(
        classes=classes,
        means=(means @ whitening.astype(np.float64)).astype(np.float32),
        whitening=whitening,
        scale=1.0,
        n_train=int(x.shape[0]),
    )
    scale = float(np.median(stats.squared(hidden)))
    return MahalanobisStats(
        classes=stats.classes,
        means=stats.means,
        whitening=stats.whitening,
        scale=max(scale, _TINY),
        n_train=stats.n_train,
    )


def stats_file_name(key: tuple[str, int]) -> str:
    """Relative path of a model's statistics inside the library, e.g. ``novelty/front_03.npz``."""
    return f"novelty/{key[0]}_{key[1]:02d}.npz"


def pack_stats(
    stats: Mapping[tuple[str, int], MahalanobisStats | None],
) -> tuple[dict[str, Any] | None, dict[str, dict[str, NDArray[Any]]]]:
    """The manifest's ``"novelty"`` object and the arrays to write
    (:func:`thor.library.format.write_library` ``arrays=``) for the models that have
    statistics; ``(None, {})`` when none has.

    The object is ``{"version": 1, "method": "mahalanobis-tied-last-hidden", "models":
    {"front/3": {"file": "novelty/front_03.npz", "classes": [...], "dim": d, "scale": s,
    "n_train": m}, ...}}``; each file is an uncompressed ``.npz`` with the arrays ``means``
    (k, d) and ``whitening`` (d, d), float32, listed with its sha256 and size in the manifest's
    ``files`` like every other file (versioned and checksummed like the models).  A library
    without the key (built before it, or of SVMs, which have no hidden layer) loads as before,
    and the recognizer falls back to the support novelty.
    """
    entries: dict[str, Any] = {}
    arrays: dict[str, dict[str, NDArray[Any]]] = {}
    for key in sorted(k for k, s in stats.items() if s is not None):
        s = stats[key]
        assert s is not None
        rel = stats_file_name(key)
        entries[f"{key[0]}/{key[1]}"] = {
            "file": rel,
            "classes": [int(c) for c in s.classes],
            "dim": s.dim,
            "scale": float(s.scale),
            "n_train": int(s.n_train),
        }
        arrays[rel] = {"means": np.asarray(s.means), "whitening": np.asarray(s.whitening)}
    if not entries:
        return None, {}
    return {"version": NOVELTY_VERSION, "method": NOVELTY_METHOD, "models": entries}, arrays


def unpack_stats(
    doc: object,
    arrays: Mapping[str, Mapping[str, NDArray[Any]]],
    models: Mapping[tuple[str, int], Pipeline],
    where: str,
) -> dict[tuple[str, int], MahalanobisStats]:
    """Strictly parse the manifest's ``"novelty"`` object against the loaded ``arrays``
    (relative path -> named arrays, :func:`thor.library.format.load_arrays`, read with
    ``allow_pickle=False``) and the ``models``: every key, shape, class list and width against
    the model.  Raises :class:`~thor.errors.LibraryFormatError` naming the field.
    """
    if not (isinstance(doc, dict) and set(doc) == {"version", "method", "models"}):
        raise LibraryFormatError(
            f"{where}: 'novelty' = {brief(doc)} must be an object with exactly the keys "
            f"['version', 'method', 'models']; {_REBUILD}"
        )
    if doc["version"] != NOVELTY_VERSION or isinstance(doc["version"], bool):
        raise LibraryFormatError(
            f"{where}: novelty version {brief(doc['version'])} is not the version this thor reads "
            f"({NOVELTY_VERSION}); {_REBUILD}"
        )
    if doc["method"] != NOVELTY_METHOD:
        raise LibraryFormatError(
            f"{where}: novelty method {brief(doc['method'])} is not {NOVELTY_METHOD!r}; {_REBUILD}"
        )
    table = doc["models"]
    if not isinstance(table, dict) or not table:
        raise LibraryFormatError(f"{where}: novelty models = {brief(table)} must be a non-empty object; {_REBUILD}")
    out: dict[tuple[str, int], MahalanobisStats] = {}
    by_name = {f"{g}/{n}": (g, n) for g, n in models}
    for name, entry in table.items():
        what = f"{where}: novelty model {brief(name)}"
        if name not in by_name:
            raise LibraryFormatError(f"{what} is not a model of the library; {_REBUILD}")
        key = by_name[name]
        if not (isinstance(entry, dict) and set(entry) == set(_MODEL_KEYS)):
            raise LibraryFormatError(
                f"{what} = {brief(entry)} must be an object with exactly the keys {list(_MODEL_KEYS)}; {_REBUILD}"
            )
        forward = compile_forward(models[key])
        width = None if forward is None else int(forward.weights[-1].shape[0])
        classes = np.asarray(models[key].classes_)
        dim, scale, n_train = entry["dim"], finite_float(entry["scale"]), entry["n_train"]
        if (
            entry["file"] != stats_file_name(key)
            or not _is_int(dim)
            or dim != width
            or scale is None
            or not SCALE_RANGE[0] <= scale <= SCALE_RANGE[1]
            or not _is_int(n_train)
            or not 1 <= n_train <= MAX_TRAIN_VIEWS
            or entry["classes"] != classes.tolist()
        ):
            raise LibraryFormatError(
                f"{what} = {brief(entry)}: expected file {stats_file_name(key)!r}, dim = the model's last hidden "
                f"width ({width}), a scale in [{SCALE_RANGE[0]:g}, {SCALE_RANGE[1]:g}], n_train in "
                f"[1, {MAX_TRAIN_VIEWS}] and classes = the model's {classes.tolist()[:20]}; {_REBUILD}"
            )
        named = arrays.get(entry["file"])
        if named is None or set(named) != set(_ARRAY_NAMES):
            raise LibraryFormatError(
                f"{what}: {entry['file']} must be a listed file holding exactly the arrays {list(_ARRAY_NAMES)}; "
                f"{_REBUILD}"
            )
        means, whitening = named["means"], named["whitening"]
        if (
            means.dtype != np.float32
            or whitening.dtype != np.float32
            or means.shape != (classes.size, dim)
            or whitening.shape != (dim, dim)
            or not (np.isfinite(means).all() and np.isfinite(whitening).all())
        ):
            raise LibraryFormatError(
                f"{what}: {entry['file']} holds means {means.dtype}{means.shape} and whitening "
                f"{whitening.dtype}{whitening.shape}; expected finite float32 ({classes.size}, {dim}) and "
                f"({dim}, {dim}); {_REBUILD}"
            )
        out[key] = MahalanobisStats(
            classes=classes.astype(np.intp),
            means=np.array(means),
            whitening=np.array(whitening),
            scale=float(scale),
            n_train=int(n_train),
        )
    return out


def _is_int(v: object) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)

"""The TOPS figure of one cloud (the paper's Fig. 3): the aligned cloud coloured by slice,
then per slice its 2-D points with the origin and termination points of every strip (from
the Rust core), its persistence diagram and its persistence image.

Figures are built on :class:`matplotlib.figure.Figure` with the Agg canvas directly: no
pyplot, no global backend or rcParams change.  Evaluation plots live in
:mod:`thor.evaluation.report`.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from thor._arrays import Float64Array
from thor._extras import requires
from thor._validate import as_cloud
from thor.descriptor import diagrams, persistence_images, strip_table
from thor.errors import InvalidParameterError
from thor.normalize import NormalizedView, normalize_view
from thor.params import TopsParams

with requires("report", "the TOPS figure (thor.figures.describe)"):
    from matplotlib import colormaps
    from matplotlib.axes import Axes
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure, SubFigure

__all__ = ["SliceStrips", "TopsSlicing", "describe_figure", "save_describe_figure", "tops_slicing"]

#: Paper's colours: origin points black, termination points blue.
_ORIGIN_COLOUR = "black"
_TERMINATION_COLOUR = "tab:blue"
#: Points drawn at most per 3-D / side view and per slice panel (every k-th point beyond).
_MAX_DRAWN = 6000
_LABEL_FONT = 7
_TICK_FONT = 6


# --------------------------------------------------------------------------- slicing


@dataclass(frozen=True)
class SliceStrips:
    """One TOPS slice Sⁱ of an aligned cloud and its strips (paper Eq. (1), Fig. 3), scaled units.

    - ``index``: slice number i; the slice holds i·σ1 <= z < (i+1)·σ1.
    - ``points`` (m, 2): the (x, y) of the slice's aligned points (z is dropped: every
      point of Sⁱ gets z = i·σ1).
    - ``strip`` (m,) int: strip number j of each point, j·σ2 <= x < (j+1)·σ2.
    - ``strips`` (k,) int: the non-empty strips, ascending.
    - ``origins`` (k, 2): per strip, o = ((j+1)·σ2, min y) (its z is i·σ1 + ε1).
    - ``terminations`` (k, 2): per strip, t = ((j+1)·σ2, max y) (z = i·σ1 + ε2).
    """

    index: int
    points: Float64Array
    strip: NDArray[np.int64]
    strips: NDArray[np.int64]
    origins: Float64Array
    terminations: Float64Array

    @property
    def n_points(self) -> int:
        """Points in the slice."""
        return int(self.points.shape[0])

    def expected_diagram(self) -> Float64Array:
        """The slice's filtered diagram (paper Sec. IV-B, the filter after Eq. (5)): one (birth, death) pair per
        strip, (x', x' + (max y - min y)), ascending in birth: (k, 2)."""
        births = self.origins[:, 0]
        return np.stack([births, births + (self.terminations[:, 1] - self.origins[:, 1])], axis=1)


@dataclass(frozen=True)
class TopsSlicing:
    """The core's slicing of one view-normalized cloud: ``aligned`` (n, 3) is the cloud
    rotated by -α about y and moved to the first octant (:func:`thor.descriptor.align`),
    ``slice_of`` (n,) each point's slice number, ``slices`` every slice 0 .. ⌊h/σ1⌋
    (empty ones included, as the descriptor has them)."""

    aligned: Float64Array
    slice_of: NDArray[np.int64]
    slices: list[SliceStrips]

    @property
    def n_slices(self) -> int:
        """Number of slices, ⌊h/σ1⌋ + 1 with h the aligned z extent."""
        return len(self.slices)


def tops_slicing(points: ArrayLike, params: TopsParams | None = None) -> TopsSlicing:
    """Slices, strips, origin and termination points of a view-normalized cloud (n, 3),
    scaled units, as the Rust core computes them (:func:`thor.descriptor.strip_table`,
    the slicing behind :func:`thor.descriptor.diagrams`), grouped by slice for drawing:
    :meth:`SliceStrips.expected_diagram` equals the core's diagrams slice by slice."""
    table = strip_table(points, params)
    order = np.argsort(table.point_slice, kind="stable")
    bounds = np.searchsorted(table.point_slice[order], np.arange(table.n_slices + 1))
    slices: list[SliceStrips] = []
    for i in range(table.n_slices):
        members, own = order[bounds[i] : bounds[i + 1]], slice(table.offsets[i], table.offsets[i + 1])
        slices.append(
            SliceStrips(
                index=i,
                points=table.aligned[members, :2],
                strip=table.point_strip[members],
                strips=table.strip[own],
                origins=table.origins[own],
                terminations=table.terminations[own],
            )
        )
    return TopsSlicing(aligned=table.aligned, slice_of=table.point_slice, slices=slices)


# --------------------------------------------------------------------------- describe figure


def _slice_colours(n: int) -> list[Any]:
    """One colour per slice: tab10 up to 10 slices, viridis samples beyond."""
    if n <= 10:
        cmap = colormaps["tab10"]
        return [cmap(i) for i in range(n)]
    cmap = colormaps["viridis"]
    return [cmap(v) for v in np.linspace(0.0, 0.95, n)]


def _every(n: int, limit: int = _MAX_DRAWN) -> slice:
    """A stride that keeps at most ``limit`` of ``n`` items (for drawing only)."""
    return slice(None, None, max(1, -(-n // limit)))


def _small(ax: Axes) -> None:
    ax.tick_params(labelsize=_TICK_FONT, length=2, pad=1)


def _draw_overview(
    sub: SubFigure,
    slicing: TopsSlicing,
    images: Float64Array,
    colours: list[Any],
    params: TopsParams,
    shown: int,
) -> None:
    """Top row: aligned cloud in 3-D, its x-z side view, and the stacked descriptor."""
    ax3d, axside, axdesc = (
        sub.add_subplot(1, 3, 1, projection="3d"),
        sub.add_subplot(1, 3, 2),
        sub.add_subplot(1, 3, 3),
    )
    pts = slicing.aligned
    keep = _every(pts.shape[0])
    face = np.asarray(colours, dtype=np.float64)[slicing.slice_of[keep]] if colours else None
    hi = pts.max(axis=0)
    # (a) 3-D: points coloured by slice; slice boundaries z = i*sigma1 as rectangles.
    ax3d.scatter(pts[keep, 0], pts[keep, 1], pts[keep, 2], c=face, s=1.0, depthshade=False, linewidths=0)
    rx = [0.0, hi[0], hi[0], 0.0, 0.0]
    ry = [0.0, 0.0, hi[1], hi[1], 0.0]
    for i in range(slicing.n_slices + 1):
        ax3d.plot(rx, ry, [i * params.sigma1] * 5, color="0.4", linewidth=0.6)
    ax3d.set_box_aspect((max(hi[0], 1e-9), max(hi[1], 1e-9), slicing.n_slices * params.sigma1))
    ax3d.set_xlabel("x", fontsize=_LABEL_FONT, labelpad=-6)
    ax3d.set_ylabel("y", fontsize=_LABEL_FONT, labelpad=-6)
    ax3d.set_zlabel("z", fontsize=_LABEL_FONT, labelpad=-6)
    ax3d.tick_params(labelsize=5, pad=-2)
    ax3d.locator_params(nbins=4)
    ax3d.view_init(elev=18, azim=-60)
    ax3d.set_title("(a) aligned cloud (rotated by -α about y)", fontsize=_LABEL_FONT + 1)
    ax3d.set_label("overview-3d")
    # Side view x-z: the slicing planes are horizontal lines.
    axside.scatter(pts[keep, 0], pts[keep, 2], c=face, s=1.0, linewidths=0)
    for i in range(slicing.n_slices + 1):
        axside.axhline(i * params.sigma1, color="0.4", linewidth=0.6)
    for s in slicing.slices:
        axside.text(
            hi[0] * 1.02,
            (s.index + 0.5) * params.sigma1,
            f"S{s.index}",
            fontsize=_TICK_FONT,
            va="center",
            ha="left",
            color=colours[s.index],
        )
    axside.set_xlim(-0.02 * hi[0], hi[0] * 1.12)
    axside.set_aspect("equal", adjustable="box")
    axside.set_xlabel("x (scaled units)", fontsize=_LABEL_FONT)
    axside.set_ylabel("z", fontsize=_LABEL_FONT)
    axside.set_title(f"side view: slices of σ1 = {params.sigma1:g} along z", fontsize=_LABEL_FONT + 1)
    axside.set_label("overview-side")
    _small(axside)
    # The descriptor: each slice's vectorized PI, one row a slice.
    desc = images.reshape(images.shape[0], -1)
    axdesc.imshow(desc, aspect="auto", interpolation="nearest", cmap="magma")
    axdesc.set_yticks(range(desc.shape[0]), [f"S{i}" for i in range(desc.shape[0])])
    axdesc.set_xlabel(f"pixel of the {params.pi_shape[0]}×{params.pi_shape[1]} PI, flattened", fontsize=_LABEL_FONT)
    more = f" (first {shown} drawn below)" if shown < slicing.n_slices else ""
    axdesc.set_title(
        f"TOPS descriptor: {desc.shape[0]} stacked PI{'' if desc.shape[0] == 1 else 's'}{more}",
        fontsize=_LABEL_FONT + 1,
    )
    axdesc.set_label("overview-descriptor")
    _small(axdesc)


def _draw_slice_block(
    sub: SubFigure,
    slicing: TopsSlicing,
    dgms: list[Float64Array],
    images: Float64Array,
    colours: list[Any],
    params: TopsParams,
    indices: range,
    cols: int,
    vmax: float,
) -> None:
    """One block of up to ``cols`` slices: rows are 2-D points, diagram, image."""
    axes = sub.subplots(3, cols, squeeze=False)
    hi = slicing.aligned.max(axis=0)
    (b0, b1), (p0, p1) = params.pi_birth_range, params.pi_pers_range
    pad_x, pad_y = 0.04 * max(hi[0], 1e-9), 0.06 * max(hi[1], 1e-9)
    last_image = None
    for c in range(cols):
        ax_pts, ax_pd, ax_pi = axes[0, c], axes[1, c], axes[2, c]
        if c >= len(indices):
            for ax in (ax_pts, ax_pd, ax_pi):
                ax.set_axis_off()
            continue
        i = indices[c]
        s = slicing.slices[i]
        colour = colours[i]
        # Slice points, strip edges, origin (black) and termination (blue) points.
        keep = _every(s.n_points, _MAX_DRAWN // 2)
        ax_pts.scatter(s.points[keep, 0], s.points[keep, 1], s=1.5, color=colour, alpha=0.5, linewidths=0)
        if s.strips.size:
            edges = np.arange(s.strips.min(), s.strips.max() + 2) * params.sigma2
            ax_pts.vlines(edges, -pad_y, hi[1] + pad_y, colors="0.85", linewidth=0.4, zorder=0)
            ax_pts.vlines(s.origins[:, 0], s.origins[:, 1], s.terminations[:, 1], colors="0.5", linewidth=0.5)
        ax_pts.scatter(s.origins[:, 0], s.origins[:, 1], s=6, color=_ORIGIN_COLOUR, label="origin o", zorder=3)
        ax_pts.scatter(
            s.terminations[:, 0], s.terminations[:, 1], s=6, color=_TERMINATION_COLOUR, label="termination t", zorder=3
        )
        if s.n_points == 0:
            ax_pts.text(
                0.5, 0.5, "empty slice", transform=ax_pts.transAxes, ha="center", va="center", fontsize=_LABEL_FONT
            )
        ax_pts.set_xlim(-pad_x, hi[0] + params.sigma2 + pad_x)
        ax_pts.set_ylim(-pad_y, hi[1] + pad_y)
        ax_pts.set_aspect("equal", adjustable="box")
        ax_pts.set_title(
            f"S{i}: {i * params.sigma1:.2f} ≤ z < {(i + 1) * params.sigma1:.2f}\n"
            f"{s.n_points} pts, {s.strips.size} strips",
            fontsize=_LABEL_FONT,
            color=colour,
        )
        ax_pts.set_label(f"slice{i}-points")
        # Diagram in the PI's coordinates (birth, persistence), on the PI's grid.
        d = dgms[i]
        ax_pd.scatter(d[:, 0], d[:, 1] - d[:, 0], s=7, color=colour, edgecolors="black", linewidths=0.3)
        ax_pd.set_xlim(b0, b1)
        ax_pd.set_ylim(p0, p1)
        ax_pd.set_aspect("equal", adjustable="box")
        ax_pd.grid(True, linewidth=0.3, color="0.9")
        ax_pd.set_title(f"diagram: {len(d)} pairs", fontsize=_LABEL_FONT)
        ax_pd.set_label(f"slice{i}-diagram")
        # Persistence image [birth, persistence] shown with birth across, persistence up.
        last_image = ax_pi.imshow(
            images[i].T,
            origin="lower",
            extent=(b0, b1, p0, p1),
            cmap="magma",
            vmin=0.0,
            vmax=vmax,
            interpolation="nearest",
        )
        ax_pi.set_title(f"persistence image {params.pi_shape[0]}×{params.pi_shape[1]}", fontsize=_LABEL_FONT)
        ax_pi.set_label(f"slice{i}-image")
        for ax in (ax_pts, ax_pd, ax_pi):
            _small(ax)
        if c == 0:
            ax_pts.set_ylabel("y", fontsize=_LABEL_FONT)
            ax_pd.set_ylabel("persistence\n(strip length)", fontsize=_LABEL_FONT)
            ax_pi.set_ylabel("persistence", fontsize=_LABEL_FONT)
        ax_pts.set_xlabel("x", fontsize=_LABEL_FONT, labelpad=1)
        ax_pd.set_xlabel("birth x′", fontsize=_LABEL_FONT, labelpad=1)
        ax_pi.set_xlabel("birth", fontsize=_LABEL_FONT, labelpad=1)
    if indices and indices[0] == 0:
        handles, names = axes[0, 0].get_legend_handles_labels()
        sub.legend(handles, names, loc="upper left", fontsize=_TICK_FONT, markerscale=1.2, frameon=False, ncols=2)
    if last_image is not None:  # beside the block's last image: does not move the grid
        holder = axes[2, len(indices) - 1]
        bar = sub.colorbar(last_image, cax=holder.inset_axes((1.06, 0.0, 0.07, 1.0)))
        bar.ax.tick_params(labelsize=_TICK_FONT)


def describe_figure(
    points: ArrayLike | NormalizedView,
    params: TopsParams = TopsParams(),
    *,
    title: str | None = None,
    normalized: bool = False,
    max_slices: int | None = None,
    cols: int = 7,
) -> Figure:
    """The TOPS descriptor of one cloud, drawn like the paper's Fig. 3.

    ``points`` (n, 3) in scaled units (metres x ``params.sigma_s``), or a
    :class:`~thor.normalize.NormalizedView`.  Unless ``normalized``, the cloud is first
    view-normalized with :func:`~thor.normalize.normalize_view` (camera at the origin
    looking along +z: a cloud in the camera frame).

    The top row shows the aligned cloud (rotated by -alpha about y, first octant) in 3-D
    and from the side (x-z), coloured by slice with the slice planes z = i·σ1 drawn, and
    the stacked descriptor (one row per slice).  Below, per slice (``cols`` to a row of
    blocks; the first ``max_slices`` if given): its (x, y) points with the strip edges
    x = j·σ2, the origin (black) and termination (blue) point of every strip at
    x' = (j+1)·σ2 joined by the strip's length; its persistence diagram in the
    persistence image's (birth, persistence) coordinates on the image grid; and its
    persistence image (shared colour scale).  The slices, strips, origin and termination
    points are the Rust core's (:func:`tops_slicing`, :func:`thor.descriptor.strip_table`),
    as are the diagrams; the images are the descriptor's own.
    At most a few thousand points per panel are drawn (every k-th), all are used.

    Raises what the descriptor raises (e.g. :class:`~thor.errors.GridRangeError` for an
    object too wide for the image grid) and :class:`InvalidParameterError` for bad
    ``max_slices`` / ``cols``.  Returns a Figure with an Agg canvas attached.
    """
    for name, value in (("cols", cols), ("max_slices", max_slices)):
        if value is not None and not (isinstance(value, (int, np.integer)) and value >= 1):
            raise InvalidParameterError(f"{name} = {value!r}: must be a positive integer")
    if isinstance(points, NormalizedView):
        cloud = points.points
    elif normalized:
        cloud = as_cloud(points, finite=False)
    else:
        cloud = normalize_view(as_cloud(points, finite=False), name="describe_figure points").points
    slicing = tops_slicing(cloud, params)
    dgms = diagrams(cloud, params)
    if len(dgms) != slicing.n_slices:  # the two slicings must agree, or the picture lies
        raise RuntimeError(f"the core's strip table has {slicing.n_slices} slices but its diagrams {len(dgms)}")
    images = persistence_images(dgms, params)
    n = slicing.n_slices
    shown = n if max_slices is None else min(n, int(max_slices))
    cols = min(int(cols), shown)
    blocks = [range(start, min(start + cols, shown)) for start in range(0, shown, cols)]
    colours = _slice_colours(n)
    vmax = float(images[:shown].max()) if shown and images[:shown].max() > 0 else 1.0

    width = max(11.0, 1.9 * cols + 0.9)
    block_h = 5.4
    fig = Figure(figsize=(width, 3.6 + block_h * len(blocks)), layout="constrained")
    FigureCanvasAgg(fig)
    subs = fig.subfigures(1 + len(blocks), 1, height_ratios=[3.6] + [block_h] * len(blocks), squeeze=False)[:, 0]
    _draw_overview(subs[0], slicing, images, colours, params, shown)
    for sub, idx in zip(subs[1:], blocks, strict=True):
        _draw_slice_block(sub, slicing, dgms, images, colours, params, idx, cols, vmax)
        which = f"slice S{idx[0]}" if len(idx) == 1 else f"slices S{idx[0]}–S{idx[-1]}"
        sub.suptitle(f"(b) {which}: points and strips, diagram, persistence image", fontsize=_LABEL_FONT + 1)
    head = title or "TOPS descriptor"
    fig.suptitle(
        f"{head} — {cloud.shape[0]} points, {n} slice{'' if n == 1 else 's'}; "
        f"σ1 = {params.sigma1:g}, σ2 = {params.sigma2:g}, "
        f"α = {np.degrees(params.alpha):.0f}°",
        fontsize=_LABEL_FONT + 3,
    )
    return fig


def save_describe_figure(
    points: ArrayLike | NormalizedView,
    path: str | Path,
    params: TopsParams = TopsParams(),
    *,
    title: str | None = None,
    normalized: bool = False,
    max_slices: int | None = None,
    dpi: float = 130.0,
) -> Path:
    """:func:`describe_figure` written to ``path`` (format from the suffix, e.g. .png);
    returns the path."""
    fig = describe_figure(points, params, title=title, normalized=normalized, max_slices=max_slices)
    out = Path(path)
    fig.savefig(out, dpi=dpi)
    return out

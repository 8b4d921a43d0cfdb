"""The report people look at: :func:`write_report` writes the folder (confusion matrix,
accuracy by attribute, the instances as CSV, the summary as JSON / Markdown / HTML);
:func:`format_table` is the terminal view of an :class:`~thor.evaluation.summary.EvaluationSummary`.

Plots use :class:`matplotlib.figure.Figure` with the Agg canvas directly: no pyplot, no
global backend switch; matplotlib is imported only when a report is written.
"""

from __future__ import annotations

import html
import json
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from thor._extras import requires
from thor._outputs import check_output_path
from thor.errors import InvalidParameterError
from thor.evaluation.records import InstanceRecord, check_records, write_instances_csv
from thor.evaluation.summary import AttributeValueAccuracy, EvaluationSummary, FoldStat

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from thor.library.calibration import Calibration

__all__ = ["CONFUSION_PNG", "RELIABILITY_PNG", "REPORT_FILES", "calibration_summary", "format_table", "write_report"]

CONFUSION_PNG = "confusion.png"
RELIABILITY_PNG = "reliability.png"
#: The names a report folder holds (glob patterns): :func:`write_report`'s, ``thor evaluate
#: --open-set``'s ``openset.json``, ``--segment``'s ``segmentation.*``, ``thor demo``'s
#: figures.  A folder holding anything else is not written into (:func:`check_output_path`).
REPORT_FILES = (
    "summary.md",
    "summary.html",
    "summary.json",
    "instances.csv",
    CONFUSION_PNG,
    "accuracy_by_*.png",
    RELIABILITY_PNG,
    "openset.json",
    "segmentation.csv",
    "segmentation.json",
    "overlay.png",
    "describe.png",
)

# --------------------------------------------------------------------------- text


def _pct(x: float | None) -> str:
    return "—" if x is None else f"{100 * x:.1f}"


def _pm(s: FoldStat) -> str:
    return f"{100 * s.mean:.1f} ± {100 * s.std:.1f}"


def _fold_word(n: int) -> str:
    return f"{n} fold" + ("" if n == 1 else "s")


def _text_table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool]) -> str:
    widths = [max(len(h), *(len(r[i]) for r in rows)) if rows else len(h) for i, h in enumerate(headers)]

    def line(cells: Sequence[str]) -> str:
        return "  ".join(
            c.rjust(w) if rj else c.ljust(w) for c, w, rj in zip(cells, widths, right, strict=True)
        ).rstrip()

    return "\n".join([line(headers), line(["-" * w for w in widths]), *(line(r) for r in rows)])


def _class_rows(s: EvaluationSummary) -> list[list[str]]:
    return [
        [c.name, str(c.n), str(c.n_correct), str(c.n_unknown), str(c.n_failed), _pct(c.accuracy)] for c in s.per_class
    ]


def _value_rows(rows: Sequence[AttributeValueAccuracy]) -> list[list[str]]:
    return [
        [
            v.value,
            str(v.n),
            str(v.n_unknown),
            str(v.n_failed),
            _pm(v.accuracy),
            str(v.accuracy.n_folds),
            _pct(v.accuracy.pooled),
        ]
        for v in rows
    ]


_CLASS_HEAD = ["class", "n", "correct", "unknown", "failed", "accuracy %"]
_VALUE_HEAD = ["value", "n", "unknown", "failed", "accuracy % (mean ± std)", "folds", "pooled %"]


def _headline(s: EvaluationSummary) -> list[str]:
    a = s.accuracy
    lines = [
        f"mean per-class accuracy: {_pm(a)} % ({_fold_word(a.n_folds)}; pooled {_pct(a.pooled)} %)",
        f"instances: {s.n_instances} ({s.n_correct} correct, {s.n_unknown} unknown, {s.n_failed} failed; "
        f"instance accuracy {_pct(s.instance_accuracy)} %); {len(s.classes)} classes",
    ]
    if s.time is not None:
        lines.append(f"time per instance: median {s.time.median_ms:.1f} ms, p95 {s.time.p95_ms:.1f} ms (n={s.time.n})")
    return lines


def format_table(summary: EvaluationSummary) -> str:
    """A plain-text view for the terminal: headline, per-class table, breakdowns."""
    parts = ["\n".join(_headline(summary)), _text_table(_CLASS_HEAD, _class_rows(summary), [False] + [True] * 5)]
    for key, rows in summary.breakdowns.items():
        extra = f" ({summary.missing[key]} instances without it)" if summary.missing.get(key) else ""
        parts.append(f"by {key}{extra}:\n" + _text_table(_VALUE_HEAD, _value_rows(rows), [False] + [True] * 6))
    if summary.failures:
        parts.append(f"{len(summary.failures)} failed instances (see the report's failures table)")
    return "\n\n".join(parts) + "\n"


def _md_cell(x: str) -> str:
    return " ".join(x.split()).replace("|", "\\|")


def _md_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    out = ["| " + " | ".join(_md_cell(h) for h in headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(_md_cell(c) for c in r) + " |" for r in rows]
    return "\n".join(out)


def _failure_rows(s: EvaluationSummary) -> list[list[str]]:
    return [[f.fold, f.frame_id, str(f.instance_id), f.truth, f.reason or "(no reason given)"] for f in s.failures]


_FAIL_HEAD = ["fold", "frame", "instance", "truth", "reason"]


def _markdown(s: EvaluationSummary, title: str, images: Mapping[str, str], figures: Mapping[str, str]) -> str:
    """``images`` maps each breakdown key to its chart's file name; ``figures`` caption -> file."""
    out = [f"# {_md_cell(title)}", "", *(f"- {line}" for line in _headline(s)), ""]
    out += ["Files: [instances.csv](instances.csv), [summary.json](summary.json), [summary.html](summary.html)", ""]
    out += ["## Confusion matrix", "", f"![confusion matrix]({CONFUSION_PNG})", ""]
    out += ["## Per class", "", _md_table(_CLASS_HEAD, _class_rows(s)), ""]
    for key, rows in s.breakdowns.items():
        out += [f"## By {_md_cell(key)}", ""]
        if s.missing.get(key):
            out += [f"{s.missing[key]} instances have no {_md_cell(key)}.", ""]
        out += [_md_table(_VALUE_HEAD, _value_rows(rows)), "", f"![accuracy by {_md_cell(key)}]({images[key]})", ""]
    out += [f"## Failed instances ({len(s.failures)})", ""]
    out += [_md_table(_FAIL_HEAD, _failure_rows(s)) if s.failures else "None.", ""]
    for caption, name in figures.items():
        out += [f"## {_md_cell(caption)}", "", f"![{_md_cell(caption)}]({name})", ""]
    return "\n".join(out)


def _html_table(headers: Sequence[str], rows: Sequence[Sequence[str]], right: Sequence[bool]) -> str:
    def cell(tag: str, x: str, rj: bool) -> str:
        return f"<{tag}{' class=r' if rj else ''}>{html.escape(x)}</{tag}>"

    head = "<tr>" + "".join(cell("th", h, rj) for h, rj in zip(headers, right, strict=True)) + "</tr>"
    body = "".join("<tr>" + "".join(cell("td", c, rj) for c, rj in zip(r, right, strict=True)) + "</tr>" for r in rows)
    return f"<table>{head}{body}</table>"


_CSS = (
    "body{font-family:system-ui,sans-serif;margin:2em;max-width:75em}"
    "table{border-collapse:collapse;margin:.5em 0 1.5em}"
    "td,th{border:1px solid #ccc;padding:.2em .6em}th{background:#f3f3f3}.r{text-align:right}"
    "img{max-width:100%}"
)


def _html(s: EvaluationSummary, title: str, images: Mapping[str, str], figures: Mapping[str, str]) -> str:
    e = html.escape
    out = [
        f"<!DOCTYPE html><html><head><meta charset='utf-8'><title>{e(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{e(title)}</h1><ul>" + "".join(f"<li>{e(line)}</li>" for line in _headline(s)) + "</ul>",
        "<p>Files: <a href='instances.csv'>instances.csv</a>, <a href='summary.json'>summary.json</a>, "
        "<a href='summary.md'>summary.md</a></p>",
        f"<h2>Confusion matrix</h2><img src='{CONFUSION_PNG}' alt='confusion matrix'>",
        "<h2>Per class</h2>" + _html_table(_CLASS_HEAD, _class_rows(s), [False] + [True] * 5),
    ]
    for key, rows in s.breakdowns.items():
        out.append(f"<h2>By {e(key)}</h2>")
        if s.missing.get(key):
            out.append(f"<p>{s.missing[key]} instances have no {e(key)}.</p>")
        out.append(_html_table(_VALUE_HEAD, _value_rows(rows), [False] + [True] * 6))
        out.append(f"<img src='{e(images[key])}' alt='accuracy by {e(key)}'>")
    out.append(f"<h2>Failed instances ({len(s.failures)})</h2>")
    if s.failures:
        out.append(_html_table(_FAIL_HEAD, _failure_rows(s), [False, False, True, False, False]))
    else:
        out.append("<p>None.</p>")
    for caption, name in figures.items():
        out.append(f"<h2>{e(caption)}</h2><img src='{e(name)}' alt='{e(caption)}'>")
    out.append("</body></html>\n")
    return "\n".join(out)


# --------------------------------------------------------------------------- plots


def _new_figure(w_in: float, h_in: float, dpi: int = 110) -> Figure:
    with requires("report", "the report's figures (thor.evaluation.report)"):
        from matplotlib.backends.backend_agg import FigureCanvasAgg
        from matplotlib.figure import Figure

    fig = Figure(figsize=(w_in, h_in), dpi=dpi)
    FigureCanvasAgg(fig)
    return fig


def _plot_confusion(s: EvaluationSummary, path: Path, title: str) -> None:
    cm = np.array(s.confusion.counts, dtype=np.int64).reshape(len(s.confusion.rows), len(s.confusion.columns))
    n_r, n_c = cm.shape
    tot = cm.sum(axis=1, keepdims=True)
    norm = np.divide(cm, tot, out=np.zeros(cm.shape, dtype=np.float64), where=tot > 0)
    n_by_class = {c.name: c.n for c in s.per_class}
    ylabels = [f"{c} (n={n_by_class.get(c, 0)})" for c in s.confusion.rows]
    xlabels = list(s.confusion.columns)
    cell = 0.42 if max(n_r, n_c) <= 24 else 0.3
    fs = 8 if n_c <= 14 else 7
    ch = fs / 72 * 0.6  # approximate character width (DejaVu Sans), inches
    left = 0.45 + ch * max(len(t) for t in ylabels)
    bottom = 0.55 + ch * max(len(t) for t in xlabels) * 0.77  # labels at 50°: sin 50°
    top, right = 0.7, 1.1
    w, h = left + n_c * cell + right, bottom + n_r * cell + top
    fig = _new_figure(w, h)
    ax = fig.add_axes((left / w, bottom / h, n_c * cell / w, n_r * cell / h))
    im = ax.imshow(norm, cmap="Blues", vmin=0.0, vmax=1.0, aspect="auto", interpolation="nearest")
    for i in range(n_r):
        for j in range(n_c):
            if cm[i, j]:
                ax.text(
                    j,
                    i,
                    str(cm[i, j]),
                    ha="center",
                    va="center",
                    fontsize=fs,
                    color="white" if norm[i, j] > 0.55 else "black",
                )
    ax.set_xticks(range(n_c))
    ax.set_xticklabels(xlabels, rotation=50, ha="right", rotation_mode="anchor", fontsize=fs)
    ax.set_yticks(range(n_r))
    ax.set_yticklabels(ylabels, fontsize=fs)
    ax.set_xticks(np.arange(-0.5, n_c), minor=True)
    ax.set_yticks(np.arange(-0.5, n_r), minor=True)
    ax.grid(which="minor", color="#dddddd", linewidth=0.5)
    ax.tick_params(which="minor", length=0)
    ax.axvline(n_r - 0.5, color="#444444", linewidth=1.2)  # classes | unknown, failed
    for i in range(min(n_r, n_c - 2)):
        ax.add_patch(_diag_box(i))
    ax.set_xlabel("predicted", fontsize=fs + 1)
    ax.set_ylabel("truth", fontsize=fs + 1)
    a = s.accuracy
    ax.set_title(
        f"{title}\nmean per-class accuracy {_pm(a)} % ({_fold_word(a.n_folds)}), n={s.n_instances}",
        fontsize=fs + 2,
    )
    cax = fig.add_axes(((left + n_c * cell + 0.2) / w, bottom / h, 0.15 / w, n_r * cell / h))
    cb = fig.colorbar(im, cax=cax)
    cb.set_label("fraction of the true class (row)", fontsize=fs)
    cb.ax.tick_params(labelsize=fs)
    fig.savefig(path, format="png")


def _diag_box(i: int) -> Any:
    with requires("report", "the report's figures (thor.evaluation.report)"):
        from matplotlib.patches import Rectangle

    return Rectangle((i - 0.5, i - 0.5), 1, 1, fill=False, edgecolor="#e08000", linewidth=0.9)


def _plot_attribute(
    key: str, rows: Sequence[AttributeValueAccuracy], overall: FoldStat, path: Path, title: str
) -> None:
    n = len(rows)
    labels = [r.value for r in rows]
    rotate = n > 6 or max(len(t) for t in labels) > 10
    bottom = 0.6 + (0.06 * max(len(t) for t in labels) if rotate else 0.0)
    w = max(5.0, 1.3 + 0.75 * n)
    h = 3.0 + 0.7 + bottom
    fig = _new_figure(w, h)
    ax = fig.add_axes((0.85 / w, bottom / h, (w - 1.1) / w, 3.0 / h))
    x = np.arange(n)
    means = np.array([100 * r.accuracy.mean for r in rows])
    stds = np.array([100 * r.accuracy.std for r in rows])
    multi = any(r.accuracy.n_folds > 1 for r in rows)  # one fold: no error bars to draw
    ax.bar(
        x,
        means,
        yerr=stds if multi else None,
        capsize=4,
        color="#4c78a8",
        edgecolor="#2c4868",
        width=0.7,
        error_kw={"elinewidth": 1.0, "ecolor": "#222222"},
    )
    for xi, m, sd, r in zip(x, means, stds, rows, strict=True):
        label = f"{m:.1f} ± {sd:.1f}" if r.accuracy.n_folds > 1 else f"{m:.1f}"
        ax.text(
            float(xi),
            min(m + sd, 100) + 2,
            f"{label}\nn={r.n}",
            ha="center",
            va="bottom",
            fontsize=7,
            bbox={"facecolor": "white", "edgecolor": "none", "pad": 0.5, "alpha": 0.8},
        )
    ax.axhline(100 * overall.mean, color="#c44e52", linestyle="--", linewidth=1, label=f"overall {_pm(overall)} %")
    ax.set_xticks(x)
    if rotate:
        ax.set_xticklabels(labels, rotation=45, ha="right", rotation_mode="anchor", fontsize=8)
    else:
        ax.set_xticklabels(labels, fontsize=9)
    ax.set_xlim(-0.6, n - 0.4)
    ax.set_ylim(0, 125)
    ax.set_yticks(range(0, 101, 20))
    ax.set_ylabel("mean per-class accuracy %", fontsize=9)
    ax.set_xlabel(key, fontsize=9)
    ax.legend(loc="upper right", fontsize=7, frameon=False)
    ax.set_title(f"{title}\naccuracy by {key}, mean ± std over {_fold_word(overall.n_folds)}", fontsize=9)
    fig.savefig(path, format="png")


# --------------------------------------------------------------------------- report


def write_report(
    summary: EvaluationSummary,
    records: Sequence[InstanceRecord],
    out_dir: str | Path,
    *,
    title: str = "THOR evaluation",
    figures: Mapping[str, str] | None = None,
    calibration: Calibration | None = None,
) -> Path:
    """Write the report folder ``out_dir`` and return the path of its ``summary.md``.

    Files (overwritten if present): ``confusion.png``, ``accuracy_by_<attribute>.png`` per
    breakdown attribute (stale ``accuracy_by_*.png`` of earlier reports are removed),
    ``reliability.png`` (:func:`calibration_summary`: the answers' reliability diagram,
    before/after the temperatures when the records carry uncalibrated answers),
    ``instances.csv``, ``summary.json`` (with the ECE under ``"calibration"``),
    ``summary.md``, ``summary.html``.  ``records`` must be the ones ``summary`` was made from
    (their count is checked).  ``figures``: caption -> file name of more images already in
    ``out_dir`` (e.g. a label overlay), shown at the end of the summaries; a name that is not
    a file there is an error.  ``calibration``: the library's, whose calibration-scene ECE
    and thresholds the JSON repeats.  Raises :class:`~thor.errors.OutputPathError` if
    ``out_dir`` holds other files than a report's (:data:`REPORT_FILES` and ``figures``) or
    lies inside a thor library.
    """
    records = list(records)
    check_records(records)
    if len(records) != summary.n_instances:
        raise InvalidParameterError(
            f"write_report: {len(records)} records but the summary counts {summary.n_instances}; "
            "pass the records the summary was made from"
        )
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise InvalidParameterError(f"report folder {out} exists and is not a directory")
    extra = dict(figures or {})
    check_output_path(out, "report folder", own=(*REPORT_FILES, *extra.values()))
    out.mkdir(parents=True, exist_ok=True)
    for caption, name in extra.items():
        if Path(name).name != name or not (out / name).is_file():
            raise InvalidParameterError(
                f"write_report: figure {caption!r} = {name!r} must be the name of a file in {out}"
            )
    images = {k: f"accuracy_by_{k}.png" for k in summary.breakdowns}
    for old in out.glob("accuracy_by_*.png"):
        if old.name not in images.values():
            old.unlink()
    _plot_confusion(summary, out / CONFUSION_PNG, title)
    for key, rows in summary.breakdowns.items():
        _plot_attribute(key, rows, summary.accuracy, out / images[key], title)
    cal_doc, panels = calibration_summary(records, calibration)
    if panels:
        from thor.figures.reliability import save_reliability_figure

        save_reliability_figure(panels, out / RELIABILITY_PNG, title=f"{title}: reliability of the answers")
        extra = {"Reliability of the answers (15 bins)": RELIABILITY_PNG, **extra}
    elif (out / RELIABILITY_PNG).exists():
        (out / RELIABILITY_PNG).unlink()  # stale, of an earlier report
    write_instances_csv(records, out / "instances.csv")
    doc = json.loads(summary.to_json())
    doc["calibration"] = cal_doc
    (out / "summary.json").write_text(json.dumps(doc, indent=1, allow_nan=False) + "\n", encoding="utf-8")
    (out / "summary.html").write_text(_html(summary, title, images, extra), encoding="utf-8")
    md = out / "summary.md"
    md.write_text(_markdown(summary, title, images, extra), encoding="utf-8")
    return md


def calibration_summary(
    records: Sequence[InstanceRecord], calibration: Calibration | None = None, n_bins: int = 15
) -> tuple[dict[str, Any], dict[str, Any]]:
    """The ECE of the answered records (status ``"ok"``: confidence = probability, correct =
    right class) and, when any record carries an ``uncalibrated`` answer, of the models' own
    answers (``ece_uncalibrated``; records without one answered the same); with
    ``calibration``, the library's calibration-scene ECE and thresholds.  Returns (the JSON
    object, caption -> :class:`~thor.library.calibration.ReliabilityBins` of the diagram's
    panels; empty when nothing was answered)."""
    from thor.library.calibration import reliability_bins

    answered = [r for r in records if r.status == "ok" and r.probability is not None]
    doc: dict[str, Any] = {"n_answers": len(answered), "n_bins": n_bins, "ece": None, "ece_uncalibrated": None}
    panels: dict[str, Any] = {}
    if answered:
        after = reliability_bins([r.probability or 0.0 for r in answered], [r.correct for r in answered], n_bins)
        doc["ece"] = after.ece
        if any(r.uncalibrated is not None for r in answered):
            raw = [r.uncalibrated or (r.predicted or "", r.probability or 0.0) for r in answered]
            before = reliability_bins(
                [p for _, p in raw], [lab == r.truth for (lab, _), r in zip(raw, answered, strict=True)], n_bins
            )
            doc["ece_uncalibrated"] = before.ece
            panels["uncalibrated"] = before
            panels["temperature-scaled"] = after
        else:
            panels["answers"] = after
    if calibration is not None:
        doc["library"] = {
            "ece_before": calibration.ece_before,
            "ece_after": calibration.ece_after,
            "seeds": list(calibration.seeds),
            "n_scenes": calibration.n_scenes,
            "temperatures": dict(calibration.temperatures),
            "coverage": calibration.coverage,
            "thresholds": dict(calibration.thresholds),
        }
    return doc, panels

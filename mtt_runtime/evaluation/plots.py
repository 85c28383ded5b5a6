"""Precision and success plots as PNG, in the style of the paper's (and pysot's) OPE figures.

matplotlib is optional (the ``eval`` extra): it is imported only when a plot is drawn, and only
its object-oriented API is used (a ``Figure`` on an Agg canvas, no pyplot), so plotting neither
needs a display nor changes the caller's matplotlib state. :func:`missing_hint` tells whether it
is there.

Style: title "Success plots of OPE on DATASET" / "Precision plots of OPE on DATASET", the
paper's axis names, one line per tracker, the legend sorted best first with the score in
brackets before the name ("[0.663] MT-Track"); the first tracker given (ours) is drawn red and
thicker.
"""

from __future__ import annotations

import io
import math
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from mtt_runtime.atomic_output import write_all, write_bytes
from mtt_runtime.evaluation.scoring import (
    NORM_PRECISION_AT,
    NORM_PRECISION_THRESHOLDS,
    PRECISION_PX,
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
)

from .ope import Curves, TrackerEvaluation

PLOT_FILES = {
    "success": "success.png",
    "precision": "precision.png",
    "norm_precision": "norm_precision.png",
}
# Ours first in red; rivals in distinguishable colours and dash styles (pysot-like).
_COLOURS = ("#d62728", "#1f77b4", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b", "#e377c2",
            "#7f7f7f", "#bcbd22", "#17becf")
_STYLES = ("-", "--", "-.", ":")


def missing_hint() -> str | None:
    """None if matplotlib can be imported, else a one-line hint on how to get the plots."""
    try:
        import matplotlib  # noqa: F401  (a real import: a broken install counts as missing)
    except ImportError:
        return "plots skipped: matplotlib is not installed (pip install 'mtt[eval]')"
    return None


def legend_label(name: str, score: float) -> str:
    """``[0.663] MT-Track``: the score first, as in the paper's legends."""
    shown = f"{score:.3f}" if math.isfinite(score) else "n/a"
    return f"[{shown}] {name}"


def _kinds() -> dict[str, dict[str, Any]]:
    return {
        "success": {
            "x": SUCCESS_THRESHOLDS,
            "curve": lambda c: c.success,
            "score": lambda c: c.success_auc,
            "title": "Success plots of OPE on {}",
            "xlabel": "Overlap threshold",
            "ylabel": "Success rate",
            "xlim": (0.0, 1.0),
        },
        "precision": {
            "x": PRECISION_THRESHOLDS,
            "curve": lambda c: c.precision,
            "score": lambda c: c.precision_score,
            "title": "Precision plots of OPE on {}",
            "xlabel": "Location error threshold (px)",
            "ylabel": "Precision",
            "xlim": (0.0, float(PRECISION_THRESHOLDS[-1])),
            "mark": PRECISION_PX,
        },
        "norm_precision": {
            "x": NORM_PRECISION_THRESHOLDS,
            "curve": lambda c: c.norm_precision,
            "score": lambda c: c.norm_precision_score,
            "title": "Normalized precision plots of OPE on {}",
            "xlabel": "Location error threshold (fraction of target size)",
            "ylabel": "Normalized precision",
            "xlim": (0.0, float(NORM_PRECISION_THRESHOLDS[-1])),
            "mark": NORM_PRECISION_AT,
        },
    }


def ope_figure(
    kind: str, curves: Sequence[tuple[str, Curves]], dataset: str, subtitle: str | None = None
) -> Any:
    """A matplotlib Figure of one OPE plot; ``curves``: (tracker, curves), ours first.

    ``kind``: 'success', 'precision' or 'norm_precision'. Needs matplotlib.
    """
    from matplotlib.figure import Figure

    spec = _kinds()[kind]
    figure = Figure(figsize=(6.4, 4.8), dpi=100)
    axes = figure.add_subplot(1, 1, 1)
    colour_of = {name: _COLOURS[i % len(_COLOURS)] for i, (name, _) in enumerate(curves)}
    style_of = {name: _STYLES[i % len(_STYLES)] for i, (name, _) in enumerate(curves)}
    ours = curves[0][0] if curves else None

    def rank(item: tuple[str, Curves]) -> float:
        score = spec["score"](item[1])
        return -score if math.isfinite(score) else math.inf

    for name, c in sorted(curves, key=rank):
        values = np.asarray(spec["curve"](c), dtype=np.float64)
        axes.plot(
            spec["x"],
            values,
            color=colour_of[name],
            linestyle="-" if name == ours else style_of[name],
            linewidth=2.5 if name == ours else 1.6,
            label=legend_label(name, spec["score"](c)),
        )
    if "mark" in spec:  # the threshold the score is read at
        axes.axvline(spec["mark"], color="0.6", linewidth=0.8, linestyle=":")
    title = spec["title"].format(dataset)
    axes.set_title(title if subtitle is None else f"{title}\n{subtitle}", fontsize=12)
    axes.set_xlabel(spec["xlabel"])
    axes.set_ylabel(spec["ylabel"])
    axes.set_xlim(*spec["xlim"])
    axes.set_ylim(0.0, 1.0)
    axes.grid(True, linestyle="--", linewidth=0.5, alpha=0.6)
    # The paper puts the legend in a lower corner; with weak trackers the curves run there
    # too, so matplotlib picks the emptiest spot.
    axes.legend(loc="best", fontsize=9, framealpha=0.9)
    figure.tight_layout()
    return figure


def png_bytes(figure: Any) -> bytes:
    """The figure rendered as PNG on an Agg canvas."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(figure)
    buffer = io.BytesIO()
    figure.savefig(buffer, format="png")
    return buffer.getvalue()


def save_figure(figure: Any, path: str | os.PathLike[str]) -> Path:
    """Write the figure as a PNG atomically (temp name, then rename)."""
    return write_bytes(path, png_bytes(figure))


def ope_plots(
    evaluations: Sequence[TrackerEvaluation],
    out_dir: str | os.PathLike[str],
    dataset: str,
    prefix: str = "",
    kinds: Sequence[str] = ("success", "precision", "norm_precision"),
) -> list[tuple[Path, bytes]]:
    """``(path, PNG)`` of ``<prefix>success.png``, ``<prefix>precision.png`` (and the normalised
    precision plot) for the trackers' overall curves in ``out_dir``; ours is ``evaluations[0]``.
    Rendered in memory, so the caller writes them together with its other outputs."""
    curves = [(e.tracker, e.overall) for e in evaluations]
    subtitle = _subtitle(evaluations)
    return [(Path(out_dir) / f"{prefix}{PLOT_FILES[kind]}",
             png_bytes(ope_figure(kind, curves, dataset, subtitle))) for kind in kinds]


def save_ope_plots(
    evaluations: Sequence[TrackerEvaluation],
    out_dir: str | os.PathLike[str],
    dataset: str,
    prefix: str = "",
    kinds: Sequence[str] = ("success", "precision", "norm_precision"),
) -> list[Path]:
    """Write :func:`ope_plots`' files, all or none."""
    return write_all(ope_plots(evaluations, out_dir, dataset, prefix, kinds))


def _subtitle(evaluations: Sequence[TrackerEvaluation]) -> str | None:
    if not evaluations:
        return None
    first = evaluations[0].overall
    return f"{first.sequences} sequences, {first.frames} frames scored"

"""One-pass evaluation (OPE): the precision, normalised precision and success plots and scores
per sequence, per attribute and overall, for one tracker or several side by side.

Per frame the quantities are :mod:`mtt_runtime.evaluation.scoring`'s (centre error,
normalised centre error, IoU), under one of its ``PROTOCOLS``: frames without usable ground
truth excluded (``got10k``, the default) or scored as pysot scores them (``pysot``). Per
sequence, a curve is the share of its scored frames under each threshold:

* precision: ``PRECISION_THRESHOLDS`` 0..50 px, score = the value at 20 px;
* normalised precision: ``NORM_PRECISION_THRESHOLDS`` 0..0.5, score = the value at 0.2;
* success: ``SUCCESS_THRESHOLDS`` 0, 0.05, ..., 1 (IoU > t), score = mean of the 21 values
  (the area under the curve).

Over several sequences (overall, or those with an attribute) the curves are averaged with each
sequence weighing the same, as the OTB/pysot toolkits do; the scores are the averaged curves'
(so the overall AUC is the mean of the sequences' AUCs). Sequences with no scored frame have no
curve and are left out of the average.

Result folders follow pysot: ``<folder>/<sequence>.txt``, one ``x,y,w,h`` line a frame.
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.scoring import (
    NORM_PRECISION_AT,
    NORM_PRECISION_THRESHOLDS,
    PRECISION_PX,
    PRECISION_THRESHOLDS,
    SUCCESS_THRESHOLDS,
    center_errors,
    ious,
    normalized_center_errors,
    precision_curve,
    success_curve,
)
from mtt_runtime.frontends.video import read_boxes

from .datasets import Dataset

SCORE_KEYS: tuple[str, ...] = ("precision", "norm_precision", "success_auc")
_AT_PX = int(np.flatnonzero(PRECISION_THRESHOLDS == PRECISION_PX)[0])
_AT_NORM = int(np.flatnonzero(NORM_PRECISION_THRESHOLDS == NORM_PRECISION_AT)[0])


@dataclass(frozen=True)
class Curves:
    """The three OPE curves of a sequence or an average of sequences.

    ``frames``: frames scored (summed over sequences); ``sequences``: sequences averaged (0
    when none had a scored frame: the curves are then NaN).
    """

    precision: np.ndarray
    norm_precision: np.ndarray
    success: np.ndarray
    frames: int
    sequences: int = 1

    @property
    def precision_score(self) -> float:
        return float(self.precision[_AT_PX])

    @property
    def norm_precision_score(self) -> float:
        return float(self.norm_precision[_AT_NORM])

    @property
    def success_auc(self) -> float:
        return float(np.mean(self.success))

    def scores(self) -> dict[str, float]:
        """``{"precision", "norm_precision", "success_auc"}`` (NaN when nothing was scored)."""
        return {
            "precision": self.precision_score,
            "norm_precision": self.norm_precision_score,
            "success_auc": self.success_auc,
        }


def sequence_curves(pred: np.ndarray | list, gt: np.ndarray | list,
                    protocol: str = "got10k") -> Curves:
    """OPE curves of one sequence: ``pred`` and ``gt`` are (F, 4) x,y,w,h, row i = frame i."""
    errors = center_errors(pred, gt, protocol)
    return Curves(
        precision=precision_curve(errors, PRECISION_THRESHOLDS),
        norm_precision=precision_curve(
            normalized_center_errors(pred, gt, protocol), NORM_PRECISION_THRESHOLDS
        ),
        success=success_curve(ious(pred, gt, protocol)),
        frames=int(np.count_nonzero(~np.isnan(errors))),
    )


def average(curves: Iterable[Curves]) -> Curves:
    """Sequence-weighted mean of per-sequence curves (those with a scored frame)."""
    scored = [c for c in curves if c.frames > 0]
    if not scored:
        return Curves(
            np.full(len(PRECISION_THRESHOLDS), np.nan),
            np.full(len(NORM_PRECISION_THRESHOLDS), np.nan),
            np.full(len(SUCCESS_THRESHOLDS), np.nan),
            frames=0,
            sequences=0,
        )
    return Curves(
        precision=np.mean([c.precision for c in scored], axis=0),
        norm_precision=np.mean([c.norm_precision for c in scored], axis=0),
        success=np.mean([c.success for c in scored], axis=0),
        frames=sum(c.frames for c in scored),
        sequences=len(scored),
    )


@dataclass
class TrackerEvaluation:
    """One tracker on one dataset: curves per sequence, per attribute and overall.

    ``fps``: frames per second of tracking (init frames excluded) where known.
    """

    tracker: str
    sequences: dict[str, Curves]
    overall: Curves
    attributes: dict[str, Curves]
    fps: float | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        def entry(c: Curves, count: str | None = None) -> dict[str, Any]:
            out: dict[str, Any] = {k: json_number(v) for k, v in c.scores().items()}
            out["frames"] = c.frames
            if count:
                out[count] = c.sequences
            return out

        return {
            "tracker": self.tracker,
            "overall": entry(self.overall, "sequences"),
            "sequences": {name: entry(c) for name, c in self.sequences.items()},
            "attributes": {name: entry(c, "sequences") for name, c in self.attributes.items()},
            "fps": json_number(self.fps),
            **self.extra,
        }


def evaluate(
    tracker: str,
    dataset: Dataset,
    predictions: Mapping[str, np.ndarray],
    fps: float | None = None,
    protocol: str = "got10k",
) -> TrackerEvaluation:
    """Score ``predictions`` (sequence name -> (F, 4) boxes) on every sequence of ``dataset``
    under ``protocol`` (see :mod:`~mtt_runtime.evaluation.scoring`).

    Every sequence must have a prediction with exactly as many rows as its ground truth.
    """
    per_sequence: dict[str, Curves] = {}
    for seq in dataset.sequences:
        if seq.name not in predictions:
            raise InputError(f"{tracker}: no result for sequence {seq.name}")
        pred = np.asarray(predictions[seq.name], dtype=np.float64)
        gt = seq.ground_truth()
        if len(pred) != len(gt):
            raise InputError(
                f"{tracker}: {seq.name} has {len(pred)} result boxes for {len(gt)} frames"
            )
        per_sequence[seq.name] = sequence_curves(pred, gt, protocol)
    groups: dict[str, list[Curves]] = {}
    for seq in dataset.sequences:
        for attribute in seq.attributes:
            groups.setdefault(attribute, []).append(per_sequence[seq.name])
    return TrackerEvaluation(
        tracker=tracker,
        sequences=per_sequence,
        overall=average(per_sequence.values()),
        attributes={name: average(group) for name, group in sorted(groups.items())},
        fps=fps,
    )


def results_root(folder: str | os.PathLike[str], dataset: Dataset) -> Path:
    """The folder that holds ``dataset``'s result files: ``folder`` itself, or its ``results/``
    subfolder (an ``mtt-eval`` output folder) when ``folder`` has no result of the first
    sequence. A folder that is not there is a one-line InputError."""
    root = Path(folder)
    if (root / "results").is_dir() and not (root / f"{dataset.sequences[0].name}.txt").exists():
        root = root / "results"
    if not root.is_dir():
        raise InputError(f"{root}: no such result folder")
    return root


def load_results(folder: str | os.PathLike[str], dataset: Dataset) -> dict[str, np.ndarray]:
    """A pysot-style result folder (``<sequence>.txt`` per sequence) for ``dataset``.

    Also accepts the output folder of ``mtt-eval`` (its ``results/`` subfolder is read).
    A missing file is a one-line InputError naming it.
    """
    root = results_root(folder, dataset)
    out = {}
    for seq in dataset.sequences:
        path = root / f"{seq.name}.txt"
        if not path.is_file():
            raise InputError(f"{root}: no result file {path.name} for sequence {seq.name}")
        out[seq.name] = read_boxes(path)
    return out


def results_fps(folder: str | os.PathLike[str]) -> float | None:
    """The FPS an ``mtt-eval``/rivals output folder recorded in its summary.json, if any."""
    root = Path(folder)
    for candidate in (root / "summary.json", root.parent / "summary.json"):
        if candidate.is_file():
            try:
                value = json.loads(candidate.read_text(encoding="utf-8")).get("fps")
            except (OSError, ValueError, AttributeError):
                return None
            return float(value) if isinstance(value, int | float) else None
    return None


def json_number(value: float | None, digits: int = 6) -> float | None:
    """JSON has no NaN or inf: ``null`` says "no value"."""
    if value is None or not math.isfinite(value):
        return None
    return round(float(value), digits)


def _cell(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def ranking(evaluations: Iterable[TrackerEvaluation]) -> list[TrackerEvaluation]:
    """Trackers by overall success AUC, best first (NaN last), as the paper's tables."""
    def key(e: TrackerEvaluation) -> float:
        auc = e.overall.success_auc
        return -auc if math.isfinite(auc) else math.inf

    return sorted(evaluations, key=key)


def markdown_table(evaluations: Iterable[TrackerEvaluation], title: str) -> str:
    """The overall table (precision, normalised precision, success AUC, FPS) and the success
    AUC per attribute, trackers as columns, as Markdown."""
    ranked = ranking(evaluations)
    lines = [
        f"## {title}",
        "",
        "| Tracker | Precision (20 px) | Norm. precision (0.2) | Success AUC | FPS | Frames |",
        "|---|---:|---:|---:|---:|---:|",
    ]
    for e in ranked:
        s = e.overall.scores()
        lines.append(
            f"| {e.tracker} | {_cell(s['precision'])} | {_cell(s['norm_precision'])} | "
            f"{_cell(s['success_auc'])} | {_cell(e.fps, 1)} | {e.overall.frames} |"
        )
    attributes = sorted({a for e in ranked for a in e.attributes})
    if attributes:
        lines += [
            "",
            "Success AUC per attribute (sequences with the attribute in brackets):",
            "",
            "| Attribute | " + " | ".join(e.tracker for e in ranked) + " |",
            "|---|" + "---:|" * len(ranked),
        ]
        for a in attributes:
            count = max((e.attributes[a].sequences for e in ranked if a in e.attributes), default=0)
            cells = [
                _cell(e.attributes[a].success_auc) if a in e.attributes else "-" for e in ranked
            ]
            lines.append(f"| {a} ({count}) | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

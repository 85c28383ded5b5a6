"""Sweeps: one dataset under a grid of settings (model folders, tunable tracking constants),
every (setting, sequence) pair a task of one run on one backend, scored into one table.

    mtt-eval --suite uav-val --sweep --constant lr=0.05,0.08,0.12 --constant penalty_k=0.5,1
    mtt-eval DATASET --sweep --model a/ --model b/ --backend ray --address HEAD:PORT

A constant is applied at run time (``Tracker(constants=...)``): the manifest is not touched, so
one exported model serves every value; so is a precision (``--precision fp32,bf16``), which
picks the engine for the same folder.
Each point's result files go to ``OUT/<point>/results/``; the table to ``OUT/sweep.md`` and
``OUT/sweep.json``.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

from mtt_runtime.constants import parse_constant_options
from mtt_runtime.engines.precision import check_precision
from mtt_runtime.errors import InputError

from .backend import Backend
from .datasets import Dataset
from .ope import TrackerEvaluation, evaluate, json_number, load_results
from .runner import DatasetRun, MttFactory, TrackerFactory, memory_update_rate, run_fps, run_grid

MODEL_AXIS = "model"
PRECISION_AXIS = "precision"


@dataclass(frozen=True)
class SweepAxis:
    """A setting that varies: ``model`` (folders) or a tunable constant; ``labels`` as the user
    wrote them (folder names for models), ``values`` what they mean."""

    name: str
    labels: tuple[str, ...]
    values: tuple[Any, ...]


@dataclass(frozen=True)
class SweepPoint:
    """One setting of every axis: ``settings`` (axis, label) pairs, its tracker factory and
    where its result files go."""

    settings: tuple[tuple[str, str], ...]
    factory: TrackerFactory
    results_dir: Path

    @property
    def label(self) -> str:
        return " ".join(f"{axis}={value}" for axis, value in self.settings) or "default"


@dataclass(frozen=True)
class PointResult:
    """A point's run and its scores over the sequences it tracked (``run.skipped`` not)."""

    point: SweepPoint
    run: DatasetRun
    evaluation: TrackerEvaluation


def constant_axes(items: Sequence[str]) -> list[SweepAxis]:
    """``("lr=0.05,0.08", "tau=3")`` -> one axis per constant, its values checked by
    ``parse_constant_options``; one-line InputError otherwise."""
    return [SweepAxis(name, labels, values)
            for name, (labels, values) in parse_constant_options(items, lists=True).items()]


def precision_axis(text: str) -> SweepAxis:
    """``"fp32,bf16"`` -> the precision axis, each value checked; one-line error otherwise."""
    labels = tuple(p.strip() for p in text.split(",") if p.strip())
    if not labels or len(set(labels)) != len(labels):
        raise InputError(f"--precision {text!r}: give each precision once")
    return SweepAxis(PRECISION_AXIS, labels,
                     tuple(check_precision(p, "--precision") for p in labels))


def model_axis(models: Sequence[Path]) -> SweepAxis:
    """Model folders, labelled by their names (numbered where two share one)."""
    names = [Path(m).resolve().name or str(m) for m in models]
    labels = [n if names.count(n) == 1 else f"{n}-{names[:i + 1].count(n)}"
              for i, n in enumerate(names)]
    return SweepAxis(MODEL_AXIS, tuple(labels), tuple(str(m) for m in models))


def grid_points(axes: Sequence[SweepAxis], out: Path, name: str = "MT-Track", threads: int = 1,
                precision: str = "fp32") -> list[SweepPoint]:
    """Every combination of the axes' values (the first axis slowest) as MT-Track points with
    ``threads`` engine threads, at the precision axis's value or else ``precision``; the model
    axis must be there (a single folder is an axis of one value)."""
    model = next((a for a in axes if a.name == MODEL_AXIS), None)
    if model is None:
        raise ValueError("a sweep needs the model axis")
    points = []
    for combination in itertools.product(*(range(len(a.labels)) for a in axes)):
        chosen = {a.name: i for a, i in zip(axes, combination, strict=True)}
        constants = tuple((a.name, float(a.values[chosen[a.name]]))
                          for a in axes if a.name not in (MODEL_AXIS, PRECISION_AXIS))
        point_precision = next((str(a.values[chosen[a.name]]) for a in axes
                                if a.name == PRECISION_AXIS), precision)
        # Only what varies names the point; a model given once is not a setting of it.
        settings = tuple((a.name, a.labels[chosen[a.name]]) for a in axes if len(a.labels) > 1)
        folder = "_".join(f"{k}={v}" for k, v in settings) or "default"
        factory = MttFactory(str(model.values[chosen[MODEL_AXIS]]), name=name,
                             constants=constants, threads=threads, precision=point_precision)
        points.append(SweepPoint(settings, factory, out / folder / "results"))
    return points


def score_point(point: SweepPoint, run: DatasetRun, dataset: Dataset) -> PointResult:
    """Scores from the result files as written (what re-scoring the folder gives)."""
    scored = run.scored(dataset)
    predictions = load_results(point.results_dir, scored) if scored.sequences else {}
    evaluation = evaluate(point.label, scored, predictions, fps=run_fps(run))
    return PointResult(point, run, evaluation)


def run_sweep(dataset: Dataset, points: Sequence[SweepPoint], backend: Backend | None = None,
              progress: bool | TextIO = True) -> list[PointResult]:
    """Every point over every sequence of ``dataset`` as tasks of one run on ``backend``."""
    runs = run_grid(dataset, [p.factory for p in points], [p.results_dir for p in points],
                    backend, progress, label=f"sweep ({len(points)} settings)")
    return [score_point(p, r, dataset) for p, r in zip(points, runs, strict=True)]


def _cell(value: float | None, digits: int = 3) -> str:
    return "-" if value is None or not math.isfinite(value) else f"{value:.{digits}f}"


def sweep_markdown(results: Sequence[PointResult], axes: Sequence[str], title: str,
                   notes: Sequence[str] = ()) -> str:
    """One row per point, in grid order; the best success AUC in bold."""
    aucs = [r.evaluation.overall.success_auc for r in results]
    finite = [a for a in aucs if math.isfinite(a)]
    best = max(finite) if finite else None
    lines = [
        f"## {title}",
        "",
        "| " + " | ".join([*axes, "Precision (20 px)", "Norm. precision (0.2)", "Success AUC",
                          "FPS", "Updates per frame", "Skipped"]) + " |",
        "|" + "---|" * len(axes) + "---:|" * 6,
    ]
    for r, auc in zip(results, aucs, strict=True):
        settings = dict(r.point.settings)
        s = r.evaluation.overall.scores()
        auc_cell = _cell(auc)
        if best is not None and auc == best:
            auc_cell = f"**{auc_cell}**"
        cells = [settings.get(a, "") for a in axes] + [
            _cell(s["precision"]), _cell(s["norm_precision"]), auc_cell,
            _cell(r.evaluation.fps, 1), _cell(memory_update_rate(r.run)),
            str(len(r.run.skipped)),
        ]
        lines.append("| " + " | ".join(cells) + " |")
    lines.append("")
    lines += [f"- {n}" for n in notes]
    return "\n".join(lines) + "\n"


def sweep_document(results: Sequence[PointResult], axes: Sequence[SweepAxis],
                   dataset: Dataset, extra: dict[str, Any]) -> dict[str, Any]:
    """sweep.json: the axes, and per point its settings, scores, results folder and what it
    skipped."""
    return {
        "dataset": dataset.name,
        "root": str(dataset.root),
        "sequences": len(dataset),
        "axes": {a.name: list(a.labels) for a in axes},
        **extra,
        "points": [
            {
                "settings": dict(r.point.settings),
                "label": r.point.label,
                "results": str(r.point.results_dir),
                **{k: json_number(v) for k, v in r.evaluation.overall.scores().items()},
                "frames": r.evaluation.overall.frames,
                "fps": json_number(r.evaluation.fps),
                "memory_update_rate": json_number(memory_update_rate(r.run)),
                "skipped": r.run.skipped,
            }
            for r in results
        ],
    }

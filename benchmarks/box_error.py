"""Where a tracker's box error comes from: the network's own centre bias, and what its boxes
would score with their size or centre replaced by the ground truth.

    python -m benchmarks.box_error --suite uav --with MT-Track=eval_out
        [--with CSRT=eval_out/rivals/CSRT] [--model MODEL_DIR] [--out benchmarks/results]

The first ``--with`` folder is the one analysed: an ``mtt-eval --out`` folder of the model given
by ``--model`` (the recentred run below measures that model's bias). The others (any pysot
result folder) are scored as they are, for reference.

1. Recentred run (the model, default the demo model): every frame's search crop is cut on the
   previous frame's true box, with no motion lead, so the error of the new centre is the
   answer of the network, as the runtime selects it (cosine window and penalties included), and
   not an error carried over from earlier frames. Its mean (dx, dy) over the frames within 20 px
   of the truth, per sequence and overall, in frame pixels, in the convention
   ``cx = x + (w-1)/2`` that the init and the reported box share.
2. Oracles: the analysed boxes, on the frames they track (centre within 20 px of the truth),
   with each frame's true size; with the recentred bias taken off each centre; both; with the
   true centre; and with the true centre and size (the truth itself on those frames). Frames
   not tracked are left as they are.
   These bound what a better size or centre answer could give; no tracker produces them (and
   the bias row takes off a bias measured on the same sequences).

Writes OUT/box_error.md and OUT/box_error.json.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from mtt_runtime.crop import box_to_center, center_to_box
from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.errors import MttError
from mtt_runtime.evaluation.cli import parse_compare
from mtt_runtime.evaluation.datasets import Dataset, Sequence
from mtt_runtime.evaluation.ope import (
    TrackerEvaluation,
    average,
    evaluate,
    json_number,
    load_results,
    sequence_curves,
)
from mtt_runtime.evaluation.scoring import PRECISION_PX, box_centers, center_errors, usable_boxes
from mtt_runtime.frontends.video import open_source
from mtt_runtime.tracker import Tracker

from .harness_cli import dataset_from_args, run_reporting_errors, scoring_parser, write_together

PROG = "box_error.py"


def tracked_frames(pred: np.ndarray, gt: np.ndarray) -> np.ndarray:
    """(F,) bool: frames after the first whose predicted centre is within 20 px of the truth
    (frames without usable ground truth are never tracked)."""
    errors = center_errors(pred, gt)
    with np.errstate(invalid="ignore"):
        tracked = errors <= PRECISION_PX  # NaN (no ground truth) compares False
    tracked[0] = False  # the init box is the ground truth itself
    return tracked


def oracle_boxes(
    pred: np.ndarray,
    gt: np.ndarray,
    tracked: np.ndarray,
    true_size: bool = False,
    true_center: bool = False,
    center_shift: tuple[float, float] = (0.0, 0.0),
) -> np.ndarray:
    """``pred`` with, on the ``tracked`` frames, the true size and/or centre put in.

    ``true_center``: the box the runtime reports for the true centre. Otherwise the predicted
    centre is kept, moved by ``center_shift``.
    Centres are in the scored convention (:func:`mtt_runtime.evaluation.scoring.box_centers`),
    so a box whose size alone is replaced keeps its scored centre.
    """
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    out = pred.copy()
    rows = np.flatnonzero(tracked)
    if len(rows) == 0:
        return out
    sizes = gt[rows, 2:] if true_size else pred[rows, 2:]
    if true_center:
        # box_centers is the init's formula too (cx = x + (w-1)/2), here over arrays.
        true = box_centers(gt[rows])
        x, y, _, _ = center_to_box(
            true[:, 0], true[:, 1], sizes[:, 0], sizes[:, 1]  # type: ignore[arg-type]
        )
        out[rows, 0], out[rows, 1] = x, y
    else:
        centers = box_centers(pred[rows]) + np.asarray(center_shift, dtype=np.float64)
        out[rows, :2] = centers - (sizes - 1.0) / 2.0
    out[rows, 2:] = sizes
    return out


def size_ratio(pred: np.ndarray, gt: np.ndarray, tracked: np.ndarray) -> tuple[float, float]:
    """Geometric mean of predicted / true width and height over the tracked frames."""
    if not tracked.any():
        return float("nan"), float("nan")
    ratio = np.exp(np.log(pred[tracked, 2:] / gt[tracked, 2:]).mean(axis=0))
    return float(ratio[0]), float(ratio[1])


def recentred_errors(tracker: Tracker, seq: Sequence) -> np.ndarray:
    """(K, 2) centre errors (frame px) of ``tracker`` on ``seq`` when every frame's crop is cut
    on the previous frame's true box: one row per frame whose truth, and the previous frame's,
    is usable. Frames that cannot be decoded are left out."""
    gt = seq.ground_truth()
    usable = usable_boxes(gt)
    errors = []
    states = None
    with open_source(seq.source, on_bad_frame=lambda index, reason: None) as source:
        for frame in source:
            i = frame.index
            if i >= len(gt):
                break
            if states is None:
                if usable[i]:
                    states = tracker.start(frame.image, [tuple(gt[i])])  # type: ignore[list-item]
                continue
            if not (usable[i] and usable[i - 1]):
                continue
            cx, cy, w, h = box_to_center(tuple(gt[i - 1]))  # type: ignore[arg-type]
            placed = replace(states[0], center=np.array([cx, cy]), size=np.array([w, h]),
                             velocity=np.zeros(2))
            states, _ = tracker.advance(frame.image, [placed])
            true_x, true_y, _, _ = box_to_center(tuple(gt[i]))  # type: ignore[arg-type]
            errors.append(states[0].center - np.array([true_x, true_y]))
    return np.array(errors, dtype=np.float64).reshape(-1, 2)


@dataclass(frozen=True)
class SequenceRow:
    name: str
    tracked: int
    frames: int
    auc: float
    size_ratio: tuple[float, float]
    recentred_bias: tuple[float, float]


@dataclass(frozen=True)
class OracleRow:
    label: str
    precision: float
    auc: float


def _bias(errors: np.ndarray) -> tuple[float, float]:
    near = errors[np.linalg.norm(errors, axis=1) <= PRECISION_PX]
    if len(near) == 0:
        return float("nan"), float("nan")
    mean = near.mean(axis=0)
    return float(mean[0]), float(mean[1])


def analyse(
    dataset: Dataset,
    evaluation: TrackerEvaluation,
    predictions: dict[str, np.ndarray],
    tracker: Tracker,
    progress: bool = True,
) -> tuple[list[SequenceRow], tuple[float, float], list[OracleRow]]:
    """Per-sequence rows, the overall recentred bias, and the oracle rows, for ``predictions``
    (already scored, and so checked against the ground truth, in ``evaluation``)."""
    # Each sequence's boxes, truth and tracked frames, read and found once for every row below.
    inputs = []
    for seq in dataset.sequences:
        pred, gt = predictions[seq.name], seq.ground_truth()
        inputs.append((seq, pred, gt, tracked_frames(pred, gt)))
    rows, all_errors = [], []
    for seq, pred, gt, tracked in inputs:
        errors = recentred_errors(tracker, seq)
        all_errors.append(errors)
        rows.append(SequenceRow(seq.name, int(tracked.sum()), len(gt),
                                evaluation.sequences[seq.name].success_auc,
                                size_ratio(pred, gt, tracked), _bias(errors)))
        if progress:
            print(f"{PROG}: {seq.name} done", file=sys.stderr, flush=True)
    bias = _bias(np.concatenate(all_errors))
    measured = bool(np.isfinite(bias).all())  # not when no frame came within 20 px
    unbiased = (-bias[0], -bias[1]) if measured else (0.0, 0.0)
    off = "recentred bias taken off" + ("" if measured else " (none measured)")
    variants: list[tuple[str, dict[str, Any]]] = [
        ("as tracked", {}),
        ("true size", {"true_size": True}),
        (off, {"center_shift": unbiased}),
        (f"true size, {off}", {"true_size": True, "center_shift": unbiased}),
        ("true centre", {"true_center": True}),
        ("true centre and true size", {"true_center": True, "true_size": True}),
    ]
    oracles = []
    for label, options in variants:
        scores = average(sequence_curves(oracle_boxes(pred, gt, tracked, **options), gt)
                         for _, pred, gt, tracked in inputs)
        oracles.append(OracleRow(label, scores.precision_score, scores.success_auc))
    return rows, bias, oracles


def _finite(value: object) -> object:
    """``value`` with every float rounded and NaN made ``null`` (JSON has no NaN)."""
    if isinstance(value, float):
        return json_number(value)
    if isinstance(value, dict):
        return {k: _finite(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [_finite(v) for v in value]
    return value


def _home_relative(path: Path) -> str:
    """``path`` with the home folder written ``~`` (the result files are committed)."""
    try:
        return str(Path("~") / Path(path).resolve().relative_to(Path.home().resolve()))
    except ValueError:
        return str(path)


def _number(value: float, spec: str) -> str:
    return f"{value:{spec}}" if np.isfinite(value) else "-"


def _pair(values: tuple[float, float], spec: str) -> str:
    return " / ".join(_number(v, spec) for v in values)


def markdown(title: str, analysed: str, model: str, rows: list[SequenceRow],
             bias: tuple[float, float], oracles: list[OracleRow],
             references: dict[str, OracleRow]) -> str:
    lines = [f"## {title}", "", f"Recentred run: the model in `{model}`.", "",
             f"### {analysed}: per sequence", "",
             "| sequence | tracked frames | AUC | size ratio w / h | recentred bias dx / dy (px) |",
             "|---|---:|---:|---:|---:|"]
    for r in rows:
        lines.append(f"| {r.name} | {r.tracked} / {r.frames} | {_number(r.auc, '.3f')} | "
                     f"{_pair(r.size_ratio, '.3f')} | {_pair(r.recentred_bias, '+.2f')} |")
    lines += ["", f"Recentred bias over all sequences: {_pair(bias, '+.3f')} px (dx / dy).", "",
              f"### {analysed}'s boxes with parts replaced by the truth (oracles)", "",
              "| boxes | precision | AUC |", "|---|---:|---:|"]
    lines += [f"| {o.label} | {_number(o.precision, '.3f')} | {_number(o.auc, '.3f')} |"
              for o in oracles + [replace(o, label=f"{n}, as it is") for n, o in
                                  references.items()]]
    lines += [
        "",
        "- Tracked frames: centre within 20 px of the truth; only they get a true size or centre.",
        "- Size ratio: geometric mean of predicted / true width and height on tracked frames.",
        "- Recentred bias: the mean centre error when every search crop is cut on the previous "
        "frame's true box (centre cx = x + (w-1)/2, the init's and the report's convention).",
        "- Produced by `python -m benchmarks.box_error` (`--help` says what each row is).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = scoring_parser(PROG, __doc__)
    parser.add_argument("--with", dest="ran", action="append", default=[], metavar="NAME=DIR",
                        required=True,
                        help="result folder (repeatable): the first is --model's, analysed; "
                             "the rest are references")
    parser.add_argument("--model", type=Path,
                        help="the model the first folder came from, for the recentred run "
                             "(default $MTT_MODEL, else the demo model)")
    parser.add_argument("--out", type=Path, default=Path("benchmarks/results"),
                        help="where box_error.md and box_error.json go (default: %(default)s)")
    parser.add_argument("--quiet", action="store_true", help="no progress lines")
    return run_reporting_errors(PROG, _run, parser.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    dataset = dataset_from_args(args)
    ran = [parse_compare(text) for text in args.ran]
    names = [name for name, _ in ran]
    if len(set(names)) != len(names):
        raise MttError(f"--with names must differ (got {', '.join(names)}): write NAME=DIR")
    # Every folder is read and scored before the slow part, so a wrong one costs nothing;
    # evaluate() also checks each file's row count against the ground truth.
    results = {name: load_results(folder, dataset) for name, folder in ran}
    evaluations = {name: evaluate(name, dataset, predictions)
                   for name, predictions in results.items()}
    model = resolve_model_dir(args.model)
    tracker = Tracker(model, threads=1)
    analysed = names[0]
    rows, bias, oracles = analyse(dataset, evaluations[analysed], results[analysed], tracker,
                                  not args.quiet)
    references = {
        name: OracleRow(name, e.overall.precision_score, e.overall.success_auc)
        for name, e in list(evaluations.items())[1:]
    }
    title = f"Where {analysed}'s box error comes from, on {dataset.name}"
    shown = _home_relative(model)
    document = {
        "dataset": dataset.name,
        "analysed": analysed,
        "model": shown,
        "recentred_bias": _finite(list(bias)),
        "sequences": [_finite(dataclasses.asdict(r)) for r in rows],
        "oracles": [_finite(dataclasses.asdict(o)) for o in oracles],
        "references": {name: _finite(dataclasses.asdict(o)) for name, o in references.items()},
    }
    text = json.dumps(document, indent=1, allow_nan=False) + "\n"
    write_together(args.out, {
        "box_error.md": lambda p: p.write_text(
            markdown(title, analysed, shown, rows, bias, oracles, references), "utf-8"),
        "box_error.json": lambda p: p.write_text(text, "utf-8"),
    })
    print(f"wrote {args.out / 'box_error.md'} and box_error.json")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""MT-Track beside the OpenCV trackers a CPU user would pick instead, on the same sequences.

Every tracker runs through the same harness as ``mtt-eval`` (:mod:`mtt_runtime.evaluation`):
the same one-pass protocol, one process per core, one thread per process (onnxruntime's
intra-op threads and OpenCV's), the same scoring. The table gives precision at 20 px,
normalised precision, success AUC and FPS (frames per second of ``update`` calls in one
process, init frames and decoding excluded).

Rivals: MIL ships with opencv-python-headless; KCF and CSRT are in opencv-contrib-python-headless
only. Both wheels install the same ``cv2`` package, so they must not share an environment: the
contrib trackers run in a separate venv (``make bench-env`` -> ``.venv-bench``, which holds the
runtime with contrib instead of the plain wheel). A tracker whose OpenCV lacks it is listed as not
run, with the reason. When an OpenCV tracker reports a lost target, its previous box is kept
(what an application using it would draw); OPE has no re-initialisation. Its ``ok`` is its
presence decision, with a score of 1 (found) or 0 (lost), so on a dataset that marks absent
frames the long-term figures (:mod:`mtt_runtime.evaluation.longterm`) compare it with
MT-Track's decision and presence score.

    python -m benchmarks.rivals --suite uav --model MODEL_DIR [--out benchmarks/results]
    python -m benchmarks.rivals DATASET_DIR --model MODEL_DIR --trackers MT-Track,CSRT
    python -m benchmarks.rivals --suite uav --trackers MIL,KCF,CSRT --with MT-Track=eval_out

``--with NAME=DIR`` adds a tracker that already ran (an ``mtt-eval --out`` folder, or any
pysot result folder): its results are scored here by the same code and its FPS is read from the
folder's summary.json, so ``make eval`` tracks with MT-Track once, in ``mtt-eval``.

Writes OUT/rivals.md (the table; on a dataset with absent frames, the long-term tables after
it), OUT/rivals.json (with each tracker's ``"longterm"`` there), OUT/rivals_success.png and
OUT/rivals_precision.png; the per-sequence result files (and presence files) go to --work
(default ``eval_out/rivals/<tracker>/``), not to the repository.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import sys
from dataclasses import dataclass
from typing import Any

import cv2
import numpy as np

from mtt_runtime.defaults import resolve_model_dir
from mtt_runtime.errors import MttError
from mtt_runtime.evaluation.cli import parse_compare
from mtt_runtime.evaluation.longterm import (
    LongTermEvaluation,
    evaluate_longterm,
    has_absences,
    longterm_markdown,
    longterm_title,
)
from mtt_runtime.evaluation.ope import (
    TrackerEvaluation,
    evaluate,
    json_number,
    load_results,
    markdown_table,
    results_fps,
)
from mtt_runtime.evaluation.presence_files import ReportedPresence, load_presence, presences_of
from mtt_runtime.evaluation.runner import MttFactory, default_workers, run_dataset

from .harness_cli import (
    add_dataset_arguments,
    backend_from_args,
    dataset_from_args,
    harness_parser,
    run_reporting_errors,
)

PROG = "rivals.py"
MTT = "MT-Track"
# OpenCV tracker name -> (constructor names to try, where it comes from).
OPENCV_TRACKERS: dict[str, tuple[tuple[str, ...], str]] = {
    "MIL": (("TrackerMIL_create",), "opencv-python-headless"),
    "KCF": (("TrackerKCF_create", "legacy.TrackerKCF_create"), "opencv-contrib-python-headless"),
    "CSRT": (("TrackerCSRT_create", "legacy.TrackerCSRT_create"),
             "opencv-contrib-python-headless"),
}
DEFAULT_TRACKERS = (MTT, "MIL", "KCF", "CSRT")


def _constructor(name: str) -> Any | None:
    """The cv2 factory function for tracker ``name`` in this environment's OpenCV, or None."""
    for path in OPENCV_TRACKERS[name][0]:
        target: Any = cv2
        for part in path.split("."):
            target = getattr(target, part, None)
            if target is None:
                break
        if target is not None:
            return target
    return None


class _OpenCvSequenceTracker:
    """cv2.Tracker* behind the harness's init/update interface (float boxes in and out)."""

    def __init__(self, name: str) -> None:
        create = _constructor(name)
        if create is None:
            raise MttError(f"{name} is not in this OpenCV ({cv2.__version__})")
        self._create = create
        self._tracker: Any = None
        self._last = (0.0, 0.0, 1.0, 1.0)
        # The last update's (decision, score): OpenCV's ok, as 1 or 0.
        self.presence: tuple[bool, float] = (True, float("nan"))

    def init(self, frame: np.ndarray, box: tuple[float, float, float, float]) -> None:
        # A fresh instance per sequence: OpenCV trackers cannot be re-initialised reliably.
        self._tracker = self._create()
        x, y, w, h = box
        # cv2 trackers take an integer Rect; the rounding is theirs, not ours.
        rect = (round(x), round(y), max(1, round(w)), max(1, round(h)))
        self._tracker.init(frame, rect)
        self._last = tuple(float(v) for v in rect)  # type: ignore[assignment]

    def update(self, frame: np.ndarray) -> tuple[float, float, float, float]:
        ok, rect = self._tracker.update(frame)
        if ok:
            self._last = tuple(float(v) for v in rect)  # type: ignore[assignment]
        self.presence = (bool(ok), 1.0 if ok else 0.0)
        return self._last


@dataclass(frozen=True)
class OpenCvFactory:
    """Picklable factory for the harness's worker processes."""

    name: str

    def __call__(self) -> _OpenCvSequenceTracker:
        return _OpenCvSequenceTracker(self.name)


def availability(name: str) -> str | None:
    """None if tracker ``name`` can run here, else why not (one line)."""
    if name == MTT:
        return None
    if name not in OPENCV_TRACKERS:
        return f"unknown tracker (known: {', '.join(DEFAULT_TRACKERS)})"
    if _constructor(name) is None:
        return (
            f"not in this OpenCV {cv2.__version__}: needs {OPENCV_TRACKERS[name][1]} "
            "(run in .venv-bench: make bench-env)"
        )
    return None


def _opencv_build() -> str:
    contrib = _constructor("CSRT") is not None
    return f"OpenCV {cv2.__version__} ({'contrib' if contrib else 'main'} wheel)"


def rivals_markdown(
    evaluations: list[TrackerEvaluation], not_run: dict[str, str], title: str, notes: list[str],
    longterm: list[LongTermEvaluation] | None = None, longterm_title: str = "",
) -> str:
    table = markdown_table(evaluations, title)
    lines = [table.rstrip("\n"), ""]
    for name, reason in not_run.items():
        lines.append(f"- {name}: not run: {reason}")
    lines += [f"- {note}" for note in notes]
    if longterm:
        lines += ["", longterm_markdown(longterm, longterm_title).rstrip("\n")]
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = harness_parser(PROG, __doc__, "eval_out/rivals")
    add_dataset_arguments(parser)
    parser.add_argument("--trackers", default=",".join(DEFAULT_TRACKERS),
                        help="comma-separated (default: %(default)s)")
    parser.add_argument("--with", dest="ran", action="append", default=[], metavar="NAME=DIR",
                        help="a tracker that already ran: score its result folder (repeatable)")
    return run_reporting_errors(PROG, _run, parser.parse_args(argv))


def _run(args: argparse.Namespace) -> int:
    dataset = dataset_from_args(args)
    ran = [parse_compare(text) for text in args.ran]
    # Read before tracking, so a wrong folder costs no tracking time.
    done = [(name, load_results(folder, dataset), results_fps(folder),
             load_presence(folder, dataset)) for name, folder in ran]
    names = [n.strip() for n in args.trackers.split(",") if n.strip()]
    names = [n for n in names if n not in {name for name, _ in ran}]
    not_run = {n: why for n in names if (why := availability(n))}
    model_dir = resolve_model_dir(args.model) if MTT in names else None
    backend = backend_from_args(args)
    workers = min(args.workers or default_workers(), len(dataset))  # until a run says

    evaluations: list[TrackerEvaluation] = [
        evaluate(name, dataset, predictions, fps=fps) for name, predictions, fps, _ in done
    ]
    # Each tracker's boxes and presence, for the long-term figures.
    tracks: dict[str, tuple[dict[str, np.ndarray], dict[str, ReportedPresence]]] = {
        name: (predictions, presences) for name, predictions, _, presences in done}
    for name in names:
        if name in not_run:
            print(f"{PROG}: {name} not run: {not_run[name]}", file=sys.stderr)
            continue
        factory = MttFactory(str(model_dir)) if name == MTT else OpenCvFactory(name)
        runs = run_dataset(dataset, factory, args.work / name / "results", backend=backend,
                           progress=not args.quiet)
        if runs.skipped:  # the trackers are compared on the same sequences or not at all
            sequence, error = next(iter(runs.skipped.items()))
            raise MttError(f"{name}: sequence {sequence} failed on every attempt ({error})")
        workers = runs.workers
        seconds = sum(r.seconds for r in runs.values())
        fps = sum(r.tracked for r in runs.values()) / seconds if seconds > 0 else None
        boxes = {n: r.boxes for n, r in runs.items()}
        evaluation = evaluate(name, dataset, boxes, fps=fps)
        tracks[name] = (boxes, presences_of(runs))
        evaluations.append(evaluation)
        (args.work / name / "summary.json").write_text(
            json.dumps(evaluation.to_json(), indent=1, allow_nan=False) + "\n", "utf-8"
        )
    if not evaluations:
        raise MttError("no tracker could run here")
    # MT-Track first: the plots draw the first tracker as "ours" (red, thick).
    evaluations.sort(key=lambda e: e.tracker != MTT)
    longterm = ([evaluate_longterm(e.tracker, dataset, *tracks[e.tracker]) for e in evaluations]
                if has_absences(dataset) else [])

    frames = sum(s.frames for s in dataset.sequences)
    cpu = platform.processor() or platform.machine()
    notes = [
        f"{len(dataset)} sequences, {frames} frames; {workers} processes, "
        f"1 thread each; {_opencv_build()}; {cpu}, {os.cpu_count()} cores.",
        "FPS: update calls only, per process (decoding and init excluded).",
    ]
    if any(e.tracker == MTT for e in evaluations):
        notes.append("MT-Track: the model given to make eval (make eval exports the demo "
                     "weights, weights/demo.pt; see weights/README.md).")
    args.out.mkdir(parents=True, exist_ok=True)
    title = f"MT-Track and its rivals on {dataset.name}"
    lt_title = longterm_title(dataset.name, len(dataset), longterm[0]) if longterm else ""
    (args.out / "rivals.md").write_text(
        rivals_markdown(evaluations, not_run, title, notes, longterm, lt_title), "utf-8")
    document = {
        "dataset": dataset.name,
        "sequences": len(dataset),
        "frames": frames,
        "workers": workers,
        "opencv": _opencv_build(),
        "trackers": {
            e.tracker: {**e.overall.scores(), "fps": e.fps} for e in evaluations
        },
        "not_run": not_run,
    }
    for entry in document["trackers"].values():
        for key, value in entry.items():
            entry[key] = json_number(value) if isinstance(value, float) or value is None else value
    for figures in longterm:
        document["trackers"][figures.tracker]["longterm"] = figures.to_json()
    (args.out / "rivals.json").write_text(json.dumps(document, indent=1, allow_nan=False) + "\n",
                                          "utf-8")
    from mtt_runtime.evaluation.plots import missing_hint, save_ope_plots

    hint = missing_hint()
    if hint:
        print(f"{PROG}: {hint}", file=sys.stderr)
    else:
        save_ope_plots(evaluations, args.out, dataset.name, prefix="rivals_",
                       kinds=("success", "precision"))
    print((args.out / "rivals.md").read_text("utf-8"), end="")
    return 0


if __name__ == "__main__":
    sys.exit(main())

"""Long-term tracking figures (VOT's long-term measures) for targets that leave and come back.

Ground truth marks the frames where the target is absent with a NaN row (or a box without
area), as UAV123 and the long-term suites do. A tracker gives per frame a box, a decision
(present or not) and a score (higher: more likely present; NaN: none), :mod:`.presence_files`; one
that reports nothing is present on every frame with no score. Frame 0, where the tracker is
given the box, is left out of every figure here. IoU per frame is
:func:`~mtt_runtime.evaluation.scoring.ious`'s, 0 where the target is absent.

At a threshold t a frame is *reported present* where its score is >= t; a frame without a
score is reported present where its decision says so, at every threshold. Per sequence:

* tracking precision Pr(t): the mean IoU over the frames reported present (a frame whose
  target is absent adds 0); 1 where no frame is reported present (VOT's convention);
* tracking recall Re(t): the IoU summed over the frames reported present, over the number of
  frames whose target is present (a present target the tracker calls absent adds 0).

Over a suite, Pr(t) and Re(t) are averaged over its sequences, each weighing the same (those
without a present frame are left out of Re's average), and F(t) = 2 Pr Re / (Pr + Re) (0 where
both are 0). The thresholds are every score the tracker gave in the suite and -inf (every frame
with a score present). **F-score** is the largest F(t), given with its Pr, Re and t (VOT's
tracking F-score); **at the decision** gives Pr, Re and F with "reported present" taken from
the decision instead.

At the decision too, with frames pooled over the suite: the share of the frames whose target is
absent that the tracker flags absent, and the share of the frames whose target is present that
it keeps present.

**Re-acquisition.** A *return* is the first frame whose target is present after a run of absent
frames. The tracker re-acquires the target on a frame it reports present (its decision) with an
IoU of at least ``REACQUIRE_IOU`` (0.3); the return counts as re-acquired when that happens
within ``REACQUIRE_FRAMES`` (30) frames: on the return frame or one of the 29 after it, up to
the next absent frame or the sequence's end. Each return records the frames it took (0: on the
return frame). Over a suite: returns re-acquired, k of n, by kind of absence where the
sequences name the kinds, and the sequences all of whose returns were re-acquired, k of the n
with a return. A sequence's ``absences.txt`` (the long-term suites write one: ``kind,first
frame,frames`` a line) names each absence's kind; a return takes the kind of the absence it
ends.

**Key frames.** A sequence marked by hand on some frames only (``benchmarks/marked``) lists
them in ``keyframes.txt`` (one frame number a line); its other rows are NaN because they are
not marked, not because the target is absent, so every figure here is taken over its key
frames alone (frame 0 left out): a key frame with a NaN row is one whose target is absent, a
return is the first key frame marked present after absent ones, ``away`` and ``taken`` count
frames of the video, and re-acquisition looks at the key frames within ``REACQUIRE_FRAMES``
frames of the return. An OTB-layout sequence keeps ``absences.txt`` and ``keyframes.txt``
beside its ``groundtruth_rect.txt``; a video ``<seq>.avi`` keeps ``<seq>.absences.txt`` and
``<seq>.keyframes.txt`` beside it, as it keeps ``<seq>.attributes.txt``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from mtt_runtime.errors import InputError

from .datasets import GT_FILE, Dataset
from .datasets import Sequence as DatasetSequence
from .presence_files import ReportedPresence
from .scoring import ious, usable_boxes

REACQUIRE_IOU = 0.3
REACQUIRE_FRAMES = 30
ABSENCES_FILE = "absences.txt"
KEY_FRAMES_FILE = "keyframes.txt"


# -- the kinds of absence a sequence names ---------------------------------------------------


def write_absences(folder: str | os.PathLike[str],
                   absences: Iterable[tuple[str, int, int]]) -> Path:
    """``folder/absences.txt``: one ``kind,first frame,frames`` line per absence."""
    path = Path(folder) / ABSENCES_FILE
    path.write_text("".join(f"{kind},{first},{frames}\n" for kind, first, frames in absences),
                    "utf-8")
    return path


def sequence_file(seq: DatasetSequence, name: str) -> Path | None:
    """Where ``seq`` keeps its file ``name`` (``absences.txt``, ``keyframes.txt``): beside an
    OTB-layout ``groundtruth_rect.txt``, or ``<seq>.<name>`` beside a video; None for a
    sequence that has no folder of its own (the UAV123 layouts)."""
    if seq.gt_path.name == GT_FILE:
        return seq.gt_path.parent / name
    if seq.source.is_file():
        return seq.source.with_suffix(f".{name}")
    return None


def read_absences(seq: DatasetSequence) -> list[tuple[str, int, int]]:
    """The absences ``seq`` names (:func:`sequence_file`); none without the file."""
    path = sequence_file(seq, ABSENCES_FILE)
    if path is None or not path.is_file():
        return []
    out = []
    for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        fields = [f.strip() for f in line.split(",")]
        try:
            kind, first, frames = fields[0], int(fields[1]), int(fields[2])
        except (IndexError, ValueError):
            raise InputError(f"{path}:{number}: expected kind,first frame,frames, got "
                             f"{line.strip()!r}") from None
        out.append((kind, first, frames))
    return out


def read_key_frames(seq: DatasetSequence) -> np.ndarray | None:
    """The frames ``seq`` is marked on (:func:`sequence_file`), ascending; None without the
    file (every frame is marked). A line that is not a frame number of the sequence, a frame
    listed twice or out of order, a list without frame 0, or a box in the ground truth on a
    frame the list leaves out is a one-line InputError."""
    path = sequence_file(seq, KEY_FRAMES_FILE)
    if path is None or not path.is_file():
        return None
    frames = []
    for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        try:
            frame = int(line.strip())
        except ValueError:
            raise InputError(f"{path}:{number}: expected a frame number, got "
                             f"{line.strip()!r}") from None
        if not 0 <= frame < seq.frames:
            raise InputError(f"{path}:{number}: frame {frame} is not one of the {seq.frames} "
                             f"frames of {seq.name}")
        frames.append(frame)
    key = np.array(frames, dtype=np.int64)
    if len(np.unique(key)) != len(key) or (np.diff(key) < 0).any():
        raise InputError(f"{path}: key frames must be listed once each, in ascending order")
    if not len(key) or key[0] != 0:
        raise InputError(f"{path}: frame 0, where the tracker is given the box, must be a key "
                         "frame")
    unmarked = np.ones(seq.frames, dtype=bool)
    unmarked[key] = False
    boxed = np.flatnonzero(unmarked & ~np.isnan(seq.ground_truth()).all(axis=1))
    if len(boxed):
        raise InputError(f"{seq.gt_path}: frame {boxed[0]} has a box but is not a key frame in "
                         f"{path}")
    return key


# -- one sequence ------------------------------------------------------------------------------


@dataclass(frozen=True)
class Return:
    """One return of the target: ``frame`` the first frame it is present again, ``away`` the
    frames it was absent before it, ``kind`` the absence's kind (None where not named), and
    ``taken`` the frames from the return to its re-acquisition (None: not within
    ``REACQUIRE_FRAMES``)."""

    sequence: str
    frame: int
    away: int
    kind: str | None
    taken: int | None

    @property
    def reacquired(self) -> bool:
        return self.taken is not None

    def to_json(self) -> dict[str, Any]:
        return {"sequence": self.sequence, "frame": self.frame, "away": self.away,
                "kind": self.kind, "reacquired": self.reacquired, "frames_taken": self.taken}


@dataclass(frozen=True)
class SequenceFrames:
    """What the figures read of one sequence, frame 0 left out: ``iou`` (0 where the target is
    absent), ``visible`` (the target present), the tracker's ``present`` and ``score``, and
    the sequence's returns."""

    name: str
    iou: np.ndarray
    visible: np.ndarray
    present: np.ndarray
    score: np.ndarray
    returns: tuple[Return, ...]

    def curves(self, thresholds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(Pr(t), Re(t)) at each threshold (ascending)."""
        scored = np.isfinite(self.score)
        fixed = ~scored & self.present  # present at every threshold
        order = np.argsort(self.score[scored], kind="stable")
        ranked = self.score[scored][order]
        # Sums of IoU over the frames ranked i.. (those with the i-th lowest score and above).
        tail = np.concatenate([np.cumsum(self.iou[scored][order][::-1])[::-1], [0.0]])
        first = np.searchsorted(ranked, thresholds, side="left")
        count = (len(ranked) - first) + np.count_nonzero(fixed)
        total = tail[first] + float(self.iou[fixed].sum())
        with np.errstate(invalid="ignore", divide="ignore"):
            precision = np.where(count > 0, total / np.maximum(count, 1), 1.0)
        visible = np.count_nonzero(self.visible)
        recall = total / visible if visible else np.full(len(thresholds), np.nan)
        return precision, recall

    def at_decision(self) -> tuple[float, float]:
        """(Pr, Re) with the frames the decision calls present."""
        count = np.count_nonzero(self.present)
        total = float(self.iou[self.present].sum())
        visible = np.count_nonzero(self.visible)
        return (total / count if count else 1.0,
                total / visible if visible else math.nan)


def sequence_returns(name: str, iou: np.ndarray, visible: np.ndarray, present: np.ndarray,
                     absences: Sequence[tuple[str, int, int]] = (),
                     frames: np.ndarray | None = None) -> tuple[Return, ...]:
    """The returns of one sequence and whether each was re-acquired (see the module
    docstring); ``frames`` is the frame number of each row (None: 0, 1, 2, ...), ``absences``
    the (kind, first frame, frames) the sequence names."""
    n = len(visible)
    number = np.arange(n) if frames is None else np.asarray(frames, dtype=np.int64)
    out = []
    for i in range(1, n):
        if not visible[i] or visible[i - 1]:
            continue
        start = i - 1
        while start > 0 and not visible[start - 1]:
            start -= 1
        frame, gone = int(number[i]), int(number[start])
        kind = next((k for k, first, length in absences
                     if first < frame and first + length > gone), None)
        taken = None
        for j in range(i, n):
            if not visible[j] or number[j] - frame >= REACQUIRE_FRAMES:
                break
            if present[j] and iou[j] >= REACQUIRE_IOU:
                taken = int(number[j]) - frame
                break
        out.append(Return(name, frame, frame - gone, kind, taken))
    return tuple(out)


def sequence_frames(name: str, pred: np.ndarray, gt: np.ndarray, presence: ReportedPresence,
                    absences: Sequence[tuple[str, int, int]] = (),
                    key_frames: np.ndarray | None = None) -> SequenceFrames:
    """One sequence's frames for the figures: ``pred`` and ``gt`` (F, 4), ``presence`` of F
    frames, taken on ``key_frames`` alone where given (None: every frame); frame 0 is left
    out."""
    pred, gt = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if not (len(pred) == len(gt) == len(presence)):
        raise InputError(f"{name}: {len(pred)} boxes and {len(presence)} presence lines for "
                         f"{len(gt)} frames")
    rows = scored_frames(len(gt), key_frames)
    visible = usable_boxes(gt)[rows]
    iou = np.nan_to_num(ious(pred, gt), nan=0.0)[rows]
    present, score = presence.present[rows], presence.score[rows]
    returns = sequence_returns(name, iou, visible, present, absences, frames=rows)
    return SequenceFrames(name, iou, visible, present, score, returns)


def scored_frames(frames: int, key_frames: np.ndarray | None = None) -> np.ndarray:
    """The frame numbers the figures read: the key frames, or every frame, less frame 0."""
    rows = np.arange(frames) if key_frames is None else np.asarray(key_frames, dtype=np.int64)
    return rows[rows > 0]


# -- a suite -----------------------------------------------------------------------------------


def _f(precision: float | np.ndarray, recall: float | np.ndarray) -> Any:
    p, r = np.asarray(precision, np.float64), np.asarray(recall, np.float64)
    with np.errstate(invalid="ignore", divide="ignore"):
        f = np.where(p + r > 0, 2 * p * r / np.where(p + r > 0, p + r, 1.0), 0.0)
    return f if f.ndim else float(f)


@dataclass(frozen=True)
class LongTermEvaluation:
    """One tracker's long-term figures on a dataset (see the module docstring)."""

    tracker: str
    f_score: float
    precision: float
    recall: float
    threshold: float  # -inf: every frame with a score counts as present
    scored: bool  # whether the tracker gave any score (if not, F-score is its decision's)
    decision_precision: float
    decision_recall: float
    decision_f_score: float
    absent_frames: int
    flagged_absent: int
    present_frames: int
    kept_present: int
    returns: tuple[Return, ...]
    sequences: dict[str, tuple[float, float]]  # name -> (Pr, Re) at the decision

    @property
    def flagged_absent_share(self) -> float:
        return self.flagged_absent / self.absent_frames if self.absent_frames else math.nan

    @property
    def kept_present_share(self) -> float:
        return self.kept_present / self.present_frames if self.present_frames else math.nan

    def reacquired(self, kind: str | None = None) -> tuple[int, int]:
        """(returns re-acquired, returns), of one kind of absence or all."""
        chosen = [r for r in self.returns if kind is None or r.kind == kind]
        return sum(r.reacquired for r in chosen), len(chosen)

    def sequences_reacquired(self) -> tuple[int, int]:
        """(sequences all of whose returns were re-acquired, sequences with a return)."""
        by: dict[str, bool] = {}
        for r in self.returns:
            by[r.sequence] = by.get(r.sequence, True) and r.reacquired
        return sum(by.values()), len(by)

    def kinds(self) -> list[str]:
        return sorted({r.kind for r in self.returns if r.kind is not None})

    def to_json(self) -> dict[str, Any]:
        def number(v: float) -> float | None:
            return round(float(v), 6) if math.isfinite(v) else None

        done, total = self.reacquired()
        seq_done, seq_total = self.sequences_reacquired()
        return {
            "f_score": number(self.f_score),
            "precision": number(self.precision),
            "recall": number(self.recall),
            "threshold": number(self.threshold),
            "scored": self.scored,
            "at_decision": {"f_score": number(self.decision_f_score),
                            "precision": number(self.decision_precision),
                            "recall": number(self.decision_recall)},
            "absent_frames": self.absent_frames,
            "flagged_absent": self.flagged_absent,
            "flagged_absent_share": number(self.flagged_absent_share),
            "present_frames": self.present_frames,
            "kept_present": self.kept_present,
            "kept_present_share": number(self.kept_present_share),
            "reacquire_within_frames": REACQUIRE_FRAMES,
            "reacquire_iou": REACQUIRE_IOU,
            "returns_reacquired": done,
            "returns": total,
            "returns_by_kind": {k: dict(zip(("reacquired", "returns"), self.reacquired(k),
                                            strict=True)) for k in self.kinds()},
            "sequences_all_reacquired": seq_done,
            "sequences_with_returns": seq_total,
            "per_return": [r.to_json() for r in self.returns],
            "sequences": {name: {"precision": number(p), "recall": number(r)}
                          for name, (p, r) in self.sequences.items()},
        }


def longterm_figures(tracker: str, frames: Sequence[SequenceFrames]) -> LongTermEvaluation:
    """The suite's figures from its sequences' frames."""
    if not frames:
        raise ValueError("no sequence to score")
    scores = np.concatenate([f.score for f in frames])
    thresholds = np.concatenate([[-np.inf], np.unique(scores[np.isfinite(scores)])])
    curves = [f.curves(thresholds) for f in frames]
    precision = np.mean([p for p, _ in curves], axis=0)
    recalls = np.array([r for _, r in curves])
    with np.errstate(invalid="ignore"):
        recall = (np.nanmean(recalls, axis=0) if np.isfinite(recalls).any()
                  else np.zeros(len(thresholds)))
    f = _f(precision, recall)
    best = int(np.argmax(f))
    decided = {s.name: s.at_decision() for s in frames}
    d_precision = float(np.mean([p for p, _ in decided.values()]))
    d_recalls = [r for _, r in decided.values() if math.isfinite(r)]
    d_recall = float(np.mean(d_recalls)) if d_recalls else 0.0
    absent = np.concatenate([~s.visible for s in frames])
    said = np.concatenate([s.present for s in frames])
    return LongTermEvaluation(
        tracker=tracker,
        f_score=float(f[best]),
        precision=float(precision[best]),
        recall=float(recall[best]),
        threshold=float(thresholds[best]),
        scored=len(thresholds) > 1,
        decision_precision=d_precision,
        decision_recall=d_recall,
        decision_f_score=_f(d_precision, d_recall),
        absent_frames=int(absent.sum()),
        flagged_absent=int((absent & ~said).sum()),
        present_frames=int((~absent).sum()),
        kept_present=int((~absent & said).sum()),
        returns=tuple(r for s in frames for r in s.returns),
        sequences=decided,
    )


def has_absences(dataset: Dataset) -> bool:
    """Whether a sequence of ``dataset`` has a frame (after the first; of its key frames where
    it lists them) whose target is absent: the datasets the long-term figures are for."""
    return any(not usable_boxes(seq.ground_truth())[scored_frames(seq.frames,
                                                                  read_key_frames(seq))].all()
               for seq in dataset.sequences)


def evaluate_longterm(tracker: str, dataset: Dataset, predictions: Mapping[str, np.ndarray],
                      presences: Mapping[str, ReportedPresence]) -> LongTermEvaluation:
    """The long-term figures of ``predictions`` (sequence name -> (F, 4) boxes) with
    ``presences`` (name -> :class:`ReportedPresence`; a missing name: always present) on every
    sequence of ``dataset``."""
    frames = []
    for seq in dataset.sequences:
        if seq.name not in predictions:
            raise InputError(f"{tracker}: no result for sequence {seq.name}")
        gt = seq.ground_truth()
        presence = presences.get(seq.name) or ReportedPresence.always(len(gt))
        frames.append(sequence_frames(seq.name, predictions[seq.name], gt, presence,
                                      read_absences(seq), read_key_frames(seq)))
    return longterm_figures(tracker, frames)


# -- tables ------------------------------------------------------------------------------------


def _cell(value: float, digits: int = 3) -> str:
    return "-" if not math.isfinite(value) else f"{value:.{digits}f}"


def _share(part: int, whole: int) -> str:
    return "-" if not whole else f"{part / whole:.3f} ({part}/{whole})"


def _threshold(e: LongTermEvaluation) -> str:
    if not e.scored:
        return "no score"
    return "any" if e.threshold == -math.inf else f">= {e.threshold:.4g}"


def longterm_title(dataset: str, sequences: int, figures: LongTermEvaluation) -> str:
    """The long-term tables' title: the dataset, its sequences, absent frames and returns."""
    returns = len(figures.returns)
    return (f"Long-term figures on {dataset} ({sequences} sequences, {figures.absent_frames} "
            f"absent frames, {returns} return{'' if returns == 1 else 's'})")


def longterm_ranking(evaluations: Iterable[LongTermEvaluation]) -> list[LongTermEvaluation]:
    """Best F-score first (NaN last)."""
    return sorted(evaluations,
                  key=lambda e: -e.f_score if math.isfinite(e.f_score) else math.inf)


def longterm_markdown(evaluations: Iterable[LongTermEvaluation], title: str,
                      per_return: bool = True) -> str:
    """The long-term tables as Markdown: F-score, Pr and Re (at the best threshold and at the
    decision), the absence figures and re-acquisition, by kind, and (``per_return``) each
    return with the frames each tracker took."""
    ranked = longterm_ranking(evaluations)
    if not ranked:
        return ""
    lines = [
        f"## {title}",
        "",
        "| Tracker | F-score | Pr | Re | at score | F (decision) | Pr (decision) | "
        "Re (decision) |",
        "|---|---:|---:|---:|---|---:|---:|---:|",
    ]
    for e in ranked:
        lines.append(
            f"| {e.tracker} | {_cell(e.f_score)} | {_cell(e.precision)} | {_cell(e.recall)} | "
            f"{_threshold(e)} | {_cell(e.decision_f_score)} | {_cell(e.decision_precision)} | "
            f"{_cell(e.decision_recall)} |")
    lines += [
        "",
        f"At the decision; re-acquired: reported present with IoU >= {REACQUIRE_IOU} within "
        f"{REACQUIRE_FRAMES} frames of the return.",
        "",
        "| Tracker | Absent frames flagged absent | Present frames kept present | "
        "Returns re-acquired | Sequences with every return re-acquired |",
        "|---|---:|---:|---:|---:|",
    ]
    for e in ranked:
        done, total = e.reacquired()
        seq_done, seq_total = e.sequences_reacquired()
        lines.append(
            f"| {e.tracker} | {_share(e.flagged_absent, e.absent_frames)} | "
            f"{_share(e.kept_present, e.present_frames)} | {done} of {total} | "
            f"{seq_done} of {seq_total} |")
    kinds = sorted({k for e in ranked for k in e.kinds()})
    if kinds:
        lines += ["", "Returns re-acquired by kind of absence:", "",
                  "| Absence (returns) | " + " | ".join(e.tracker for e in ranked) + " |",
                  "|---|" + "---:|" * len(ranked)]
        for kind in kinds:
            count = max(e.reacquired(kind)[1] for e in ranked)
            lines.append(f"| {kind} ({count}) | "
                         + " | ".join(str(e.reacquired(kind)[0]) for e in ranked) + " |")
    if per_return and ranked[0].returns:
        lines += ["", "Frames from each return to its re-acquisition (- : not within "
                  f"{REACQUIRE_FRAMES}):", "",
                  "| Sequence | Return frame | Away (frames) | Absence | "
                  + " | ".join(e.tracker for e in ranked) + " |",
                  "|---|---:|---:|---|" + "---:|" * len(ranked)]
        for index, first in enumerate(ranked[0].returns):
            cells = []
            for e in ranked:
                r = e.returns[index] if index < len(e.returns) else None
                cells.append("-" if r is None or r.taken is None else str(r.taken))
            lines.append(f"| {first.sequence} | {first.frame} | {first.away} | "
                         f"{first.kind or '-'} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"

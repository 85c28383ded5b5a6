"""Per-frame presence: whether a tracker says its target is in view, and the score that says it.

A result folder (``<folder>/<sequence>.txt``, pysot's box files, unchanged) holds it in
``<folder>/presence/<sequence>.txt``: one ``decision,score`` line a frame, row i = frame i,
the decision 1 (present) or 0 (absent), the score (higher: more likely present) with 7
significant digits, or ``nan`` where the tracker gives none. Frame 0, where the tracker is
given the box, is ``1,nan``. A sequence without a presence file (a pysot result folder, a
tracker that reports nothing) is present on every frame with no score, which
:mod:`.longterm` scores as a tracker that always says present.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from mtt_runtime.atomic_output import write_text
from mtt_runtime.errors import InputError

from .datasets import Dataset
from .ope import results_root
from .tracking import SequenceRun

PRESENCE_DIR = "presence"


@dataclass(frozen=True)
class ReportedPresence:
    """One sequence's presence: ``present`` (F,) bool, the tracker's decision per frame, and
    ``score`` (F,) float64, its score (NaN where it gives none)."""

    present: np.ndarray
    score: np.ndarray

    def __post_init__(self) -> None:
        present = np.asarray(self.present, dtype=bool).reshape(-1)
        score = np.asarray(self.score, dtype=np.float64).reshape(-1)
        if len(present) != len(score):
            raise ValueError(f"{len(present)} decisions for {len(score)} scores")
        object.__setattr__(self, "present", present)
        object.__setattr__(self, "score", score)

    def __len__(self) -> int:
        return len(self.present)

    @classmethod
    def always(cls, frames: int) -> ReportedPresence:
        """Present on every frame, no score: what a tracker that reports nothing says."""
        return cls(np.ones(frames, dtype=bool), np.full(frames, np.nan))


def presence_file(results: str | os.PathLike[str], sequence: str) -> Path:
    """Where the presence of ``sequence`` lies beside its box file in ``results``."""
    return Path(results) / PRESENCE_DIR / f"{sequence}.txt"


def format_presence_line(present: bool, score: float) -> str:
    return f"{int(bool(present))},{'nan' if not math.isfinite(score) else f'{score:.7g}'}"


def write_presence(path: str | os.PathLike[str], presence: ReportedPresence) -> None:
    """Write ``presence`` to ``path`` atomically (its folder made if need be)."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    text = "".join(format_presence_line(p, s) + "\n"
                   for p, s in zip(presence.present, presence.score, strict=True))
    write_text(path, text, "presence")


def read_presence(path: str | os.PathLike[str]) -> ReportedPresence:
    """A presence file; a line that is not ``0|1,score`` is a one-line InputError."""
    file = Path(path)
    try:
        lines = file.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        reason = getattr(exc, "strerror", None) or "not a text file"
        raise InputError(f"{file}: cannot read presence ({reason})") from None
    while lines and not lines[-1].strip():
        lines.pop()
    present, score = [], []
    for number, line in enumerate(lines, start=1):
        decision, comma, value = line.strip().partition(",")
        try:
            number_value = float(value)
        except ValueError:
            number_value = None
        if decision not in ("0", "1") or not comma or number_value is None \
                or math.isinf(number_value):
            raise InputError(f"{file}:{number}: expected 'decision,score' (decision 0 or 1, "
                             f"score a number or nan), got {line.strip()!r}")
        present.append(decision == "1")
        score.append(number_value)
    return ReportedPresence(np.array(present, dtype=bool), np.array(score, dtype=np.float64))


def load_presence(folder: str | os.PathLike[str], dataset: Dataset) -> dict[str, ReportedPresence]:
    """The presence of every sequence of ``dataset`` in a result folder (an ``mtt-eval``
    output folder too), :meth:`ReportedPresence.always` where it has no presence file. A file with
    another number of lines than the sequence has frames is a one-line InputError."""
    root = results_root(folder, dataset)
    out = {}
    for seq in dataset.sequences:
        path = presence_file(root, seq.name)
        if not path.is_file():
            out[seq.name] = ReportedPresence.always(seq.frames)
            continue
        presence = read_presence(path)
        if len(presence) != seq.frames:
            raise InputError(f"{path}: {len(presence)} lines for the {seq.frames} frames of "
                             f"sequence {seq.name}")
        out[seq.name] = presence
    return out


def run_presence(run: SequenceRun) -> ReportedPresence | None:
    """What a run's tracker said of the target's presence; None where it said nothing."""
    if run.present is None or run.presence is None:
        return None
    return ReportedPresence(run.present, run.presence)


def presences_of(runs: Mapping[str, SequenceRun]) -> dict[str, ReportedPresence]:
    """The presence of each run, :meth:`ReportedPresence.always` where its tracker reported none."""
    return {name: run_presence(run) or ReportedPresence.always(len(run.boxes))
            for name, run in runs.items()}

"""Is B better than A on this dataset, or did a few sequences flip? A paired comparison.

Suites of a few dozen sequences score a tracker by the mean over sequences, and one sequence
lost or held moves that mean by a few hundredths. :func:`paired_difference` takes two trackers'
per-sequence scores on the same sequences and gives the difference of the means with a
bootstrap interval over sequences (resampled together for both trackers), and the sequences
that moved most, so a choice between checkpoints or constants can say whether it rests on the
whole suite or on two sequences.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from mtt_runtime.errors import InputError

from .ope import TrackerEvaluation

METRICS = ("success_auc", "precision", "norm_precision")


@dataclass(frozen=True)
class PairedDifference:
    """``mean_b - mean_a`` of one metric over the sequences both scored, with its bootstrap
    interval (``level``, percentile method); ``moves`` is (sequence, a, b) for every sequence,
    largest |b - a| first."""

    metric: str
    mean_a: float
    mean_b: float
    difference: float
    low: float
    high: float
    level: float
    sequences: int
    moves: list[tuple[str, float, float]]

    @property
    def decided(self) -> bool:
        """Whether the interval excludes zero (B better, or worse, on the suite as a whole)."""
        return self.low > 0.0 or self.high < 0.0


def paired_difference(a: TrackerEvaluation, b: TrackerEvaluation, metric: str = "success_auc",
                      resamples: int = 10_000, level: float = 0.9,
                      seed: int = 0) -> PairedDifference:
    """B's mean minus A's over the sequences both have scored, with a bootstrap interval.

    The means are sequence-weighted, as :func:`~mtt_runtime.evaluation.ope.average` makes a
    suite's figure. A sequence only one of them has, or that has no scored frame, is left out;
    none in common is an InputError.
    """
    if metric not in METRICS:
        raise InputError(f"unknown metric {metric!r} (one of {', '.join(METRICS)})")
    if not 0.0 < level < 1.0:
        raise InputError(f"interval level {level}: must lie strictly between 0 and 1")
    if resamples < 1:
        raise InputError("resamples must be at least 1")
    names = [n for n in a.sequences if n in b.sequences
             and a.sequences[n].frames > 0 and b.sequences[n].frames > 0]
    if not names:
        raise InputError(f"{a.tracker} and {b.tracker} have no scored sequence in common")
    score_a = np.array([a.sequences[n].scores()[metric] for n in names])
    score_b = np.array([b.sequences[n].scores()[metric] for n in names])
    delta = score_b - score_a
    rng = np.random.default_rng(seed)
    picks = rng.integers(0, len(names), size=(resamples, len(names)))
    boot = delta[picks].mean(axis=1)
    tail = (1.0 - level) / 2.0 * 100.0
    low, high = np.percentile(boot, [tail, 100.0 - tail])
    order = np.argsort(-np.abs(delta), kind="stable")
    return PairedDifference(
        metric=metric, mean_a=float(score_a.mean()), mean_b=float(score_b.mean()),
        difference=float(delta.mean()), low=float(low), high=float(high), level=level,
        sequences=len(names),
        moves=[(names[i], float(score_a[i]), float(score_b[i])) for i in order],
    )


def paired_markdown(result: PairedDifference, name_a: str, name_b: str, dataset: str,
                    shown: int = 8) -> str:
    """The comparison as a short markdown report: the means, the interval, the largest moves."""
    pct = round(result.level * 100)
    verdict = ("the interval excludes 0" if result.decided
               else "the interval includes 0: not decided by this suite")
    lines = [
        f"## {name_b} against {name_a} on {dataset}: {result.metric}",
        "",
        f"- {name_a} {result.mean_a:.3f}, {name_b} {result.mean_b:.3f}: difference "
        f"{result.difference:+.3f}, {pct} % bootstrap interval "
        f"[{result.low:+.3f}, {result.high:+.3f}] over {result.sequences} sequences "
        f"({verdict}).",
        "",
        f"| sequence | {name_a} | {name_b} | difference |",
        "|---|---:|---:|---:|",
    ]
    for name, sa, sb in result.moves[:shown]:
        lines.append(f"| {name} | {sa:.3f} | {sb:.3f} | {sb - sa:+.3f} |")
    return "\n".join(lines) + "\n"

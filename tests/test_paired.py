"""The paired comparison of two trackers: the difference of the suite means, its bootstrap
interval over sequences, and the command on a generated suite."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from benchmarks import paired
from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.datasets import load_dataset
from mtt_runtime.evaluation.ope import TrackerEvaluation, average, sequence_curves
from mtt_runtime.evaluation.paired import paired_difference
from mtt_runtime.evaluation.suite import ensure_suite

GT = np.array([[20.0, 20.0, 10.0, 10.0]] * 5)


def _evaluation(name: str, shifts: list[float]) -> TrackerEvaluation:
    """One sequence per shift: every box moved right by that many pixels."""
    curves = {}
    for i, shift in enumerate(shifts):
        pred = GT.copy()
        pred[:, 0] += shift
        curves[f"seq{i}"] = sequence_curves(pred, GT)
    return TrackerEvaluation(name, curves, average(curves.values()), {})


def test_identical_trackers_differ_by_nothing() -> None:
    a = _evaluation("A", [0, 2, 4, 6])
    result = paired_difference(a, _evaluation("B", [0, 2, 4, 6]))
    assert (result.difference, result.low, result.high) == (0.0, 0.0, 0.0)
    assert not result.decided
    assert result.mean_a == pytest.approx(a.overall.success_auc)  # the suite's own figure


def test_better_on_every_sequence_is_decided() -> None:
    a, b = _evaluation("A", [3.0] * 8), _evaluation("B", [0.0] * 8)
    result = paired_difference(a, b)
    assert result.difference > 0.1 and result.decided
    assert result.low == pytest.approx(result.difference)  # every sequence moved alike
    assert paired_difference(b, a).high < 0  # and the other way round, worse


def test_one_sequence_flipped_among_many_does_not_decide() -> None:
    # B loses one of ten sequences entirely and is equal elsewhere: the mean falls by a tenth
    # of that loss, but a resample without that sequence is as likely as not.
    a = _evaluation("A", [0.0] * 10)
    b = _evaluation("B", [0.0] * 9 + [40.0])
    result = paired_difference(a, b)
    assert result.difference < -0.05
    assert result.high == 0.0 and not result.decided
    assert result.moves[0][0] == "seq9"
    assert result.moves[0][2] - result.moves[0][1] == pytest.approx(10 * result.difference)


def test_only_sequences_both_scored_are_compared() -> None:
    a = _evaluation("A", [0.0, 0.0, 8.0])
    b = _evaluation("B", [0.0, 0.0])
    assert paired_difference(a, b).sequences == 2
    with pytest.raises(InputError, match="no scored sequence in common"):
        paired_difference(a, TrackerEvaluation("C", {}, average([]), {}))
    with pytest.raises(InputError, match="unknown metric"):
        paired_difference(a, b, metric="auc")
    with pytest.raises(InputError, match="interval level"):
        paired_difference(a, b, level=1.0)


def test_the_command_reports_the_difference_and_writes_it(tmp_path: Path, capsys) -> None:
    cache = tmp_path / "cache"
    perfect, shifted = tmp_path / "perfect", tmp_path / "shifted"
    perfect.mkdir()
    shifted.mkdir()
    for seq in load_dataset(ensure_suite("tiny", cache)).sequences:
        boxes = seq.ground_truth()
        np.savetxt(perfect / f"{seq.name}.txt", boxes, fmt="%.3f", delimiter=",")
        boxes[:, 0] += 0.5 * boxes[:, 2]  # half a box off on every frame
        np.savetxt(shifted / f"{seq.name}.txt", boxes, fmt="%.3f", delimiter=",")
    out = tmp_path / "report.md"
    code = paired.main(["--suite", "tiny", "--cache", str(cache), "--with", f"Shifted={shifted}",
                        "--with", f"Perfect={perfect}", "--metric", "success_auc",
                        "--metric", "precision", "--out", str(out)])
    assert code == 0
    text = out.read_text()
    assert text == capsys.readouterr().out
    assert "Perfect against Shifted on tiny suite: success_auc" in text
    assert "Perfect against Shifted on tiny suite: precision" in text
    assert "the interval excludes 0" in text
    assert "| tiny_a |" in text and "| tiny_b |" in text

    # A user's mistake is one line and exit code 2, and no report is written.
    out.unlink()
    assert paired.main(["--suite", "tiny", "--cache", str(cache),
                        "--with", f"A={perfect}", "--out", str(out)]) == 2
    assert paired.main(["--suite", "tiny", "--cache", str(cache), "--with", f"A={perfect}",
                        "--with", f"B={tmp_path / 'missing'}", "--out", str(out)]) == 2
    error = capsys.readouterr().err.strip().splitlines()
    assert len(error) == 2 and all(line.startswith(paired.PROG) for line in error)
    assert not out.exists()

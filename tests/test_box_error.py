"""benchmarks/box_error.py: the oracle boxes on hand-made boxes, the recentred run on a real
model and clip, and the command end to end (files, one-line errors)."""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks import box_error
from mtt_runtime.crop import box_to_center
from mtt_runtime.evaluation.datasets import load_dataset
from mtt_runtime.evaluation.suite import ensure_suite
from mtt_runtime.frontends.video import open_source
from mtt_runtime.tracker import Tracker

GT = np.array([[10.0, 20.0, 8.0, 6.0], [12.0, 20.0, 8.0, 6.0], [14.0, 20.0, 8.0, 6.0],
               [np.nan] * 4])
# Frame 1 is tracked (centre 2.83 px off), frame 2 is lost, frame 3 has no ground truth.
PRED = np.array([[10.0, 20.0, 8.0, 6.0], [13.0, 21.0, 10.0, 8.0], [60.0, 60.0, 8.0, 6.0],
                 [16.0, 20.0, 8.0, 6.0]])


def test_only_frames_near_the_truth_after_the_first_are_tracked() -> None:
    assert box_error.tracked_frames(PRED, GT).tolist() == [False, True, False, False]


@pytest.mark.parametrize(
    ("options", "frame_1"),
    [
        ({}, [13.0, 21.0, 10.0, 8.0]),
        # The predicted centre (17.5, 24.5) kept, the true 8x6 size around it.
        ({"true_size": True}, [14.0, 22.0, 8.0, 6.0]),
        ({"center_shift": (1.0, -2.0)}, [14.0, 19.0, 10.0, 8.0]),
        # True centre (15.5, 22.5), reported as x = cx - (w-1)/2 with the predicted 10x8 size.
        ({"true_center": True}, [11.0, 19.0, 10.0, 8.0]),
        # Both: the truth itself.
        ({"true_center": True, "true_size": True}, [12.0, 20.0, 8.0, 6.0]),
    ],
)
def test_oracle_boxes_replace_only_the_tracked_frames(options: dict, frame_1: list) -> None:
    out = box_error.oracle_boxes(PRED, GT, box_error.tracked_frames(PRED, GT), **options)
    np.testing.assert_allclose(out[1], frame_1)
    np.testing.assert_array_equal(out[[0, 2, 3]], PRED[[0, 2, 3]])


def test_size_ratio_is_the_geometric_mean_over_tracked_frames() -> None:
    pred = PRED.copy()
    pred[1, 2:] = (16.0, 3.0)  # 2x wide, half as tall on the one tracked frame
    pred[2, 2:] = (800.0, 600.0)  # lost: must not count
    ratio = box_error.size_ratio(pred, GT, box_error.tracked_frames(pred, GT))
    assert ratio == pytest.approx((2.0, 0.5))
    nothing = np.zeros(4, dtype=bool)
    assert all(math.isnan(v) for v in box_error.size_ratio(pred, GT, nothing))


def test_recentred_run_starts_each_frame_from_the_previous_true_box(
    small_model_dir: Path, tmp_path: Path
) -> None:
    dataset = load_dataset(ensure_suite("tiny", tmp_path / "cache"))
    for seq in dataset.sequences:
        gt = seq.ground_truth()
        usable = np.isfinite(gt).all(axis=1)
        errors = box_error.recentred_errors(Tracker(small_model_dir, threads=1), seq)
        # One row per frame whose truth and the previous frame's are both known.
        assert len(errors) == int((usable[1:] & usable[:-1]).sum())
    # On frame 1 the crop is cut on frame 0's true box, where a plain tracker starts too.
    seq = dataset.sequences[0]
    gt = seq.ground_truth()
    with open_source(seq.source) as source:
        frames = [frame.image for frame, _ in zip(source, range(2), strict=False)]
    plain = Tracker(small_model_dir, threads=1)
    plain.init(frames[0], tuple(gt[0]))
    plain.update(frames[1])
    true_x, true_y, _, _ = box_to_center(tuple(gt[1]))
    errors = box_error.recentred_errors(Tracker(small_model_dir, threads=1), seq)
    np.testing.assert_allclose(errors[0], plain.states[0].center - (true_x, true_y), atol=1e-9)

    # Frame 3's crop is cut on frame 2's true box: moving that box, or resizing it, changes
    # frame 3's answer (plain tracking never reads frame 2's truth).
    for name, change in (("moved", (3.0, 0.0, 0.0, 0.0)), ("wider", (-3.0, 0.0, 6.0, 0.0))):
        gt_changed = gt.copy()
        gt_changed[2] += change  # "wider" keeps the centre: only the size changes
        changed = _with_ground_truth(seq, gt_changed, tmp_path / name)
        again = box_error.recentred_errors(Tracker(small_model_dir, threads=1), changed)
        np.testing.assert_allclose(again[0], errors[0], atol=1e-9)
        # Frame 2's answer is the same; only its truth's centre can have moved.
        np.testing.assert_allclose(again[1] - errors[1], [-change[0] - change[2] / 2, 0.0],
                                   atol=1e-9)
        assert not np.allclose(again[2], errors[2])

    # No step is carried over: a motion lead (and the widening, which reads the same step)
    # changes nothing.
    leading = Tracker(small_model_dir, threads=1)
    leading.constants = leading.constants.replace(motion_lead=0.5, search_per_step=50.0)
    np.testing.assert_allclose(box_error.recentred_errors(leading, seq), errors, atol=1e-9)


def _with_ground_truth(seq, gt: np.ndarray, root: Path):
    """A copy of ``seq`` under ``root`` whose ground truth is ``gt``."""
    shutil.copytree(seq.source.parent if seq.source.name == "img" else seq.source,
                    root / seq.name)
    np.savetxt(root / seq.name / "groundtruth_rect.txt", gt, fmt="%.3f", delimiter=",")
    (copied,) = [s for s in load_dataset(root).sequences if s.name == seq.name]
    return copied


def test_box_error_command_writes_both_files(small_model_dir: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    suite = ensure_suite("tiny", cache)
    perfect = tmp_path / "perfect"
    perfect.mkdir()
    for seq in load_dataset(suite).sequences:
        (perfect / f"{seq.name}.txt").write_text(seq.gt_path.read_text())
    out = tmp_path / "out"
    code = box_error.main(["--suite", "tiny", "--cache", str(cache), "--with",
                           f"Perfect={perfect}", "--with", f"Again={perfect}", "--model",
                           str(small_model_dir), "--out", str(out), "--quiet"])
    assert code == 0
    document = json.loads((out / "box_error.json").read_text())
    oracles = {o["label"]: o for o in document["oracles"]}
    # A perfect tracker's AUC is 20/21 (no IoU is above 1); its true size or centre changes
    # nothing, since the reported box is the inverse of the init convention.
    assert oracles["as tracked"]["auc"] == pytest.approx(20 / 21, abs=1e-6)
    assert oracles["true size"]["auc"] == oracles["as tracked"]["auc"]
    assert oracles["true centre and true size"]["auc"] == pytest.approx(20 / 21, abs=1e-6)
    assert document["references"]["Again"]["auc"] == oracles["as tracked"]["auc"]
    assert [s["name"] for s in document["sequences"]] == ["tiny_a", "tiny_b"]
    assert "| as tracked |" in (out / "box_error.md").read_text()


def test_a_tracker_lost_everywhere_gets_nulls_not_nan(small_model_dir: Path,
                                                       tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    lost = tmp_path / "lost"
    lost.mkdir()
    for seq in load_dataset(ensure_suite("tiny", cache)).sequences:
        boxes = seq.ground_truth()
        boxes[1:] = (150.0, 110.0, 5.0, 5.0)  # far from every target after the first frame
        np.savetxt(lost / f"{seq.name}.txt", boxes, fmt="%.3f", delimiter=",")
    out = tmp_path / "out"
    assert box_error.main(["--suite", "tiny", "--cache", str(cache), "--with", f"Lost={lost}",
                           "--model", str(small_model_dir), "--out", str(out), "--quiet"]) == 0

    def no_nan(name: str) -> float:
        raise AssertionError(f"{name} in box_error.json")

    document = json.loads((out / "box_error.json").read_text(), parse_constant=no_nan)
    assert all(s["tracked"] == 0 and s["size_ratio"] == [None, None]
               for s in document["sequences"])
    assert "| - / - |" in (out / "box_error.md").read_text()


def test_box_error_user_errors_are_one_line(
    small_model_dir: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    cache = tmp_path / "cache"
    dataset = load_dataset(ensure_suite("tiny", cache))
    short = tmp_path / "short"
    short.mkdir()
    for seq in dataset.sequences:  # one box fewer than frames
        lines = seq.gt_path.read_text().splitlines()
        (short / f"{seq.name}.txt").write_text("\n".join(lines[:-1]) + "\n")
    cases = {
        "missing": ["--with", f"X={tmp_path / 'missing'}"],
        "4 result boxes for 5 frames": ["--with", f"X={short}"],
        "names must differ": ["--with", f"X={short}", "--with", f"X={short}"],
    }
    out = tmp_path / "out"
    for message, arguments in cases.items():
        code = box_error.main(["--suite", "tiny", "--cache", str(cache), *arguments, "--model",
                               str(small_model_dir), "--out", str(out), "--quiet"])
        err = capsys.readouterr().err.strip()
        assert code == 2 and "\n" not in err and message in err, err
    assert not out.exists()

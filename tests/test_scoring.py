"""OTB-protocol scores (mtt_runtime.evaluation.scoring), on boxes worked out by hand."""

from __future__ import annotations

import math

import numpy as np
import pytest

from mtt_runtime.evaluation.ope import sequence_curves
from mtt_runtime.evaluation.scoring import (
    SUCCESS_THRESHOLDS,
    center_errors,
    ious,
    precision_at,
    score_sequence,
    success_auc,
    success_curve,
)

GT = [0.0, 0.0, 10.0, 10.0]  # centre (4.5, 4.5), area 100
# Each prediction against GT, worked by hand (centre = x + (w-1)/2):
PRED = [
    # a: identical. IoU 1, error 0.
    [0.0, 0.0, 10.0, 10.0],
    # b: shifted 5 px right. Overlap x [5, 10) * y [0, 10) = 50; union 100 + 100 - 50 = 150;
    #    IoU 1/3. Centre (9.5, 4.5): error 5.
    [5.0, 0.0, 10.0, 10.0],
    # c: 6 px wider. Overlap 100 (all of GT); union 160 + 100 - 100 = 160; IoU 0.625.
    #    Centre (7.5, 4.5): error 3.
    [0.0, 0.0, 16.0, 10.0],
    # d: far away. IoU 0. Centre (34.5, 44.5): error sqrt(30^2 + 40^2) = 50.
    [30.0, 40.0, 10.0, 10.0],
    # e: no overlap (x [12, 22) vs [0, 10)), IoU 0. Centre (16.5, 20.5): error
    #    sqrt(12^2 + 16^2) = 20 exactly, on the precision threshold (which counts as a hit).
    [12.0, 16.0, 10.0, 10.0],
]
ERRORS = [0.0, 5.0, 3.0, 50.0, 20.0]
IOUS = [1.0, 1.0 / 3.0, 0.625, 0.0, 0.0]
# Precision at 20 px: errors <= 20 are a, b, c, e -> 4/5.
PRECISION = 0.8
# Success rate at threshold t = share of IoUs > t:
#   t = 0.00 ... 0.30 (7 thresholds): a, b, c -> 3/5
#   t = 0.35 ... 0.60 (6 thresholds): a, c    -> 2/5
#   t = 0.65 ... 0.95 (7 thresholds): a       -> 1/5
#   t = 1.00          (1 threshold) : none    -> 0
# AUC = (7*3 + 6*2 + 7*1 + 0) / (5 * 21) = 40/105 = 8/21.
AUC = 8.0 / 21.0


def _gt(n: int) -> np.ndarray:
    return np.tile(GT, (n, 1))


def test_thresholds_are_the_otb_ones() -> None:
    assert len(SUCCESS_THRESHOLDS) == 21
    assert SUCCESS_THRESHOLDS[0] == 0.0 and SUCCESS_THRESHOLDS[-1] == 1.0


def test_center_errors_by_hand() -> None:
    np.testing.assert_allclose(center_errors(PRED, _gt(5)), ERRORS, atol=1e-12)


def test_center_convention_is_shared_by_both_boxes() -> None:
    # 11 wide vs 10 wide at the same x: centres 0 + 10/2 = 5 and 0 + 9/2 = 4.5 -> 0.5 px.
    assert center_errors([[0, 0, 11, 10]], [GT])[0] == pytest.approx(0.5)


def test_ious_by_hand() -> None:
    np.testing.assert_allclose(ious(PRED, _gt(5)), IOUS, atol=1e-12)


def test_iou_is_symmetric_and_bounded() -> None:
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.uniform(0, 50, (100, 2)), rng.uniform(1, 40, (100, 2))])
    b = np.column_stack([rng.uniform(0, 50, (100, 2)), rng.uniform(1, 40, (100, 2))])
    np.testing.assert_allclose(ious(a, b), ious(b, a))
    assert ((ious(a, b) >= 0) & (ious(a, b) <= 1)).all()


def test_precision_and_auc_by_hand() -> None:
    assert precision_at(ERRORS) == pytest.approx(PRECISION)
    assert precision_at(ERRORS, px=4.0) == pytest.approx(2 / 5)  # a (0) and c (3)
    assert success_auc(IOUS) == pytest.approx(AUC)
    curve = success_curve(IOUS)
    assert curve[0] == pytest.approx(3 / 5) and curve[-1] == 0.0


def test_perfect_tracker_scores_twenty_of_twenty_one() -> None:
    # IoU 1 is not > 1, so the last threshold never passes (the published convention).
    assert success_auc([1.0, 1.0]) == pytest.approx(20 / 21)


def test_score_sequence_by_hand() -> None:
    scores = score_sequence(PRED, _gt(5))
    assert scores == {"precision": pytest.approx(PRECISION), "success_auc": pytest.approx(AUC),
                      "frames": 5}


def test_missing_and_empty_ground_truth_are_excluded() -> None:
    # Two extra frames: gt NaN (target absent) and gt of zero width. Whatever is predicted there
    # (a perfect box and a far-off one), the scores are those of the five frames above.
    pred = [*PRED, [0, 0, 10, 10], [300, 300, 10, 10]]
    gt = [*_gt(5), [math.nan] * 4, [0, 0, 0, 10]]
    errors, overlaps = center_errors(pred, gt), ious(pred, gt)
    assert np.isnan(errors[5:]).all() and np.isnan(overlaps[5:]).all()
    scores = score_sequence(pred, gt)
    assert scores["frames"] == 5
    assert scores["precision"] == pytest.approx(PRECISION)
    assert scores["success_auc"] == pytest.approx(AUC)


def test_negative_height_ground_truth_is_excluded() -> None:
    assert score_sequence([GT, GT], [GT, [0, 0, 10, -1]])["frames"] == 1


def test_bad_prediction_counts_as_a_miss() -> None:
    # A NaN or empty prediction where gt exists is a failure, not an excluded frame.
    pred = [[math.nan] * 4, [0, 0, 0, 10]]
    assert center_errors(pred, _gt(2)).tolist() == [math.inf, math.inf]
    assert ious(pred, _gt(2)).tolist() == [0.0, 0.0]
    assert score_sequence(pred, _gt(2)) == {"precision": 0.0, "success_auc": 0.0, "frames": 2}


def test_no_scorable_frame_gives_nan() -> None:
    scores = score_sequence([GT], [[math.nan] * 4])
    assert scores["frames"] == 0
    assert math.isnan(scores["precision"]) and math.isnan(scores["success_auc"])


def test_shapes_are_checked() -> None:
    with pytest.raises(ValueError, match="2 boxes but gt has 1"):
        score_sequence([GT, GT], [GT])
    with pytest.raises(ValueError, match=r"shape \(F, 4\)"):
        ious([[0, 0, 1]], [[0, 0, 1]])


# -- the two protocols on frames without usable ground truth -----------------------------------
# Five frames worked by hand; centres are x + (w-1)/2.
P_GT = [
    [10.0, 10.0, 20.0, 20.0],  # 0: usable, centre (19.5, 19.5)
    [math.nan] * 4,  # 1: absent
    [5.0, 5.0, 0.0, 10.0],  # 2: no area; centre (4.5, 9.5), both > 0
    [-30.0, -30.0, 20.0, 20.0],  # 3: usable, centre (-20.5, -20.5), not > 0
    [0.0, 0.0, 10.0, 10.0],  # 4: usable, centre (4.5, 4.5)
]
P_PRED = [
    [10.0, 10.0, 20.0, 20.0],  # 0: exact: error 0, IoU 1
    [10.0, 10.0, 20.0, 20.0],  # 1
    [5.0, 5.0, 10.0, 10.0],  # 2: centre (9.5, 9.5): 5 px from the truth's
    [-30.0, -30.0, 20.0, 20.0],  # 3: exact
    [50.0, 50.0, 10.0, 10.0],  # 4: centre (54.5, 54.5): 50 sqrt 2 = 70.7 px off, IoU 0
]


def test_got10k_protocol_leaves_unusable_frames_out() -> None:
    # Scored: 0, 3, 4. Precision@20: 0 and 3 -> 2/3. Success at t < 1: 0 and 3 -> 2/3, at
    # t = 1 none: AUC = 20 * (2/3) / 21 = 40/63. Normalised: errors 0, 0, 7.07 -> 2/3.
    curves = sequence_curves(P_PRED, P_GT, "got10k")
    assert curves.frames == 3
    assert curves.precision_score == pytest.approx(2 / 3)
    assert curves.success_auc == pytest.approx(40 / 63)
    assert curves.norm_precision_score == pytest.approx(2 / 3)
    assert sequence_curves(P_PRED, P_GT).scores() == curves.scores()  # the default


def test_pysot_protocol_keeps_every_frame() -> None:
    # All 5 frames count. Precision: 0 hit (0 px); 1 hit (NaN truth); 2 scored by its centre,
    # 5 px: hit; 3 hit (centre not > 0); 4 miss -> 4/5. Success: only w, h > 0 are scored:
    # 0 (IoU 1) and 3 (IoU 1) pass every t < 1; 1, 2 are misses, 4 has IoU 0 -> 2/5 for
    # t < 1, 0 at t = 1: AUC = 20 * (2/5) / 21 = 8/21. Normalised precision: 0 hit; 1 hit;
    # 2 divides by a width of 1e-16: a miss; 3 hit; 4 is (5, 5) sizes off, a miss -> 3/5.
    curves = sequence_curves(P_PRED, P_GT, "pysot")
    assert curves.frames == 5
    assert curves.precision_score == pytest.approx(4 / 5)
    assert curves.success_auc == pytest.approx(8 / 21)
    assert curves.norm_precision_score == pytest.approx(3 / 5)
    np.testing.assert_array_equal(center_errors(P_PRED, P_GT, "pysot")[[1, 3]], [0.0, 0.0])
    np.testing.assert_array_equal(ious(P_PRED, P_GT, "pysot")[[1, 2]], [0.0, 0.0])


def test_protocols_agree_where_every_truth_is_usable() -> None:
    assert sequence_curves(PRED, _gt(5), "pysot").scores() == pytest.approx(
        sequence_curves(PRED, _gt(5), "got10k").scores())


def test_unknown_protocol_is_refused() -> None:
    with pytest.raises(ValueError, match="got10k, pysot"):
        center_errors(PRED, _gt(5), "otb")

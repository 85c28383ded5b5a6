"""Long-term tracking: the VOT long-term figures worked by hand, presence files through the
runner and mtt-eval, the long-term suites' absences, and the older suites rendered unchanged."""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np
import pytest

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.datasets import Sequence, load_dataset
from mtt_runtime.evaluation.longterm import (
    REACQUIRE_FRAMES,
    longterm_figures,
    longterm_markdown,
    sequence_frames,
)
from mtt_runtime.evaluation.presence_files import (
    ReportedPresence,
    format_presence_line,
    load_presence,
    presence_file,
    read_presence,
    write_presence,
)
from mtt_runtime.evaluation.runner import run_dataset, track_sequence
from mtt_runtime.evaluation.suite import SUITES, ensure_suite
from mtt_runtime.synthetic.clips import (
    ABSENCE_KINDS,
    CAMERA_CUT,
    CUT_AWAY,
    HIDDEN,
    LEAVES_VIEW,
    Absence,
    ClipSpec,
    generate_clip,
)

NAN = [math.nan] * 4
G = [0.0, 0.0, 10.0, 10.0]  # the truth where the target is present: area 100

# -- the hand-worked example ------------------------------------------------------------------
#
# Six frames; frame 0 is the init and is left out. The target is present on frames 1, 2 and 5
# and absent on 3 and 4. IoUs: frame 1 the truth itself (1), frame 2 half its height (0.5),
# frame 5 four tenths of it (0.4); on 3 and 4 any box scores 0.
GT = np.array([G, G, G, NAN, NAN, G])
PRED = np.array([G, G, [0, 0, 10, 5], [50, 50, 10, 10], [0, 0, 10, 10], [0, 0, 10, 4]], float)
# Scores: high on frame 3, where the target is absent (a false re-detection).
SCORES = [math.nan, 0.9, 0.6, 0.8, 0.2, 0.4]
DECISIONS = [True, True, True, True, False, False]


def _hand() -> ReportedPresence:
    return ReportedPresence(np.array(DECISIONS), np.array(SCORES))


def test_precision_recall_and_f_by_hand() -> None:
    frames = sequence_frames("a", PRED, GT, _hand())
    np.testing.assert_allclose(frames.iou, [1.0, 0.5, 0.0, 0.0, 0.4])
    # Thresholds -inf, 0.2, 0.4, 0.6, 0.8, 0.9; 3 frames with the target present.
    # t <= 0.2: all five frames: IoU sum 1.9 -> Pr 1.9/5, Re 1.9/3.
    # t = 0.4: frames 1, 2, 3, 5 -> Pr 1.9/4, Re 1.9/3 (the largest F, 722/1330).
    # t = 0.6: frames 1, 2, 3 -> Pr 1.5/3, Re 1.5/3.  t = 0.8: frames 1, 3 -> Pr 1/2, Re 1/3.
    # t = 0.9: frame 1 -> Pr 1, Re 1/3.
    precision, recall = frames.curves(np.array([-np.inf, 0.2, 0.4, 0.6, 0.8, 0.9]))
    np.testing.assert_allclose(precision, [0.38, 0.38, 0.475, 0.5, 0.5, 1.0])
    np.testing.assert_allclose(recall, [1.9 / 3, 1.9 / 3, 1.9 / 3, 0.5, 1 / 3, 1 / 3])
    figures = longterm_figures("T", [frames])
    assert figures.f_score == pytest.approx(722 / 1330)
    assert figures.threshold == 0.4
    assert (figures.precision, figures.recall) == pytest.approx((0.475, 1.9 / 3))
    # The decision says present on frames 1, 2, 3: Pr 1.5/3, Re 1.5/3, F 0.5.
    assert (figures.decision_precision, figures.decision_recall, figures.decision_f_score) \
        == pytest.approx((0.5, 0.5, 0.5))
    # Absent frames 3, 4: frame 4 flagged. Present frames 1, 2, 5: 1 and 2 kept.
    assert (figures.flagged_absent, figures.absent_frames) == (1, 2)
    assert (figures.kept_present, figures.present_frames) == (2, 3)
    # One return, on frame 5 after two absent frames: the decision says absent there, and the
    # sequence ends, so it is not re-acquired.
    (back,) = figures.returns
    assert (back.frame, back.away, back.taken) == (5, 2, None)
    assert figures.reacquired() == (0, 1) and figures.sequences_reacquired() == (0, 1)


def test_a_return_counts_where_the_decision_and_the_box_agree() -> None:
    decisions = [True, True, True, True, False, True]
    figures = longterm_figures("T", [sequence_frames("a", PRED, GT,
                                                     ReportedPresence(decisions, SCORES))])
    (back,) = figures.returns
    assert back.taken == 0 and figures.reacquired() == (1, 1)  # IoU 0.4 >= 0.3 on frame 5


def test_sequences_weigh_the_same_and_nothing_reported_is_precision_one() -> None:
    a = sequence_frames("a", PRED, GT, _hand())
    # Three frames, the target always there, and a tracker that always says absent, with no
    # score: Pr 1 and Re 0 at every threshold.
    quiet = ReportedPresence([True, False, False], [math.nan] * 3)
    b = sequence_frames("b", np.array([G, G, G]), np.array([G, G, G]), quiet)
    figures = longterm_figures("T", [a, b])
    # Averages at t = 0.4: Pr (0.475 + 1) / 2, Re (1.9/3 + 0) / 2; the largest F again.
    pr, re = (0.475 + 1) / 2, 1.9 / 6
    assert figures.threshold == 0.4
    assert figures.f_score == pytest.approx(2 * pr * re / (pr + re))
    assert figures.decision_precision == pytest.approx((0.5 + 1) / 2)
    assert figures.decision_recall == pytest.approx(0.25)
    assert figures.sequences == {"a": pytest.approx((0.5, 0.5)), "b": (1.0, 0.0)}


def test_a_tracker_without_scores_is_scored_at_its_decision() -> None:
    always = sequence_frames("a", PRED, GT, ReportedPresence.always(6))
    figures = longterm_figures("T", [always])
    # Every frame present: Pr 1.9/5, Re 1.9/3, whatever the threshold.
    assert figures.threshold == -math.inf
    assert (figures.precision, figures.recall) == pytest.approx((0.38, 1.9 / 3))
    assert figures.f_score == pytest.approx(figures.decision_f_score)
    assert figures.flagged_absent == 0 and figures.kept_present == 3


def test_reacquisition_window_is_thirty_frames_from_the_return() -> None:
    # Present on 0-1, absent on 2-3, back from frame 4 to the end (frame 40).
    gt = np.array([G, G, NAN, NAN] + [G] * 37)
    for late, taken in ((REACQUIRE_FRAMES - 1, REACQUIRE_FRAMES - 1), (REACQUIRE_FRAMES, None)):
        pred = np.array([G] * 4 + [[30.0, 30.0, 10.0, 10.0]] * 37)
        pred[4 + late:] = G  # on the target from this frame on
        frames = sequence_frames("a", pred, gt, ReportedPresence.always(41),
                                 absences=[(CUT_AWAY, 2, 2)])
        (back,) = frames.returns
        assert (back.frame, back.away, back.kind, back.taken) == (4, 2, CUT_AWAY, taken)


def test_markdown_ranks_by_f_score_and_lists_each_return() -> None:
    best = longterm_figures("Best", [sequence_frames("a", PRED, GT, _hand(),
                                                     [(HIDDEN, 3, 2)])])
    always = longterm_figures("Always", [sequence_frames("a", PRED, GT, ReportedPresence.always(6),
                                                         [(HIDDEN, 3, 2)])])
    text = longterm_markdown([always, best], "LT")
    rows = [line for line in text.splitlines() if line.startswith("| Best") or
            line.startswith("| Always")]
    assert rows[0].startswith("| Best | 0.543 | 0.475 | 0.633 | >= 0.4 | 0.500 |")
    assert "| Always | 0.475 | 0.380 | 0.633 | no score |" in text
    assert "| full-occlusion (1) | 0 | 1 |" in text  # Always re-acquires frame 5 (IoU 0.4)
    assert "| a | 5 | 2 | full-occlusion | - | 0 |" in text
    document = best.to_json()
    assert document["returns_by_kind"] == {HIDDEN: {"reacquired": 0, "returns": 1}}
    json.dumps(document, allow_nan=False)


# -- presence files ----------------------------------------------------------------------------


def test_presence_file_round_trip_and_one_line_errors(tmp_path: Path) -> None:
    presence = ReportedPresence([True, False, True], [math.nan, 0.125, 0.75])
    write_presence(tmp_path / "presence" / "a.txt", presence)
    assert (tmp_path / "presence" / "a.txt").read_text() == "1,nan\n0,0.125\n1,0.75\n"
    back = read_presence(tmp_path / "presence" / "a.txt")
    np.testing.assert_array_equal(back.present, presence.present)
    np.testing.assert_array_equal(back.score, presence.score)
    assert format_presence_line(True, 1 / 3) == "1,0.3333333"
    (tmp_path / "bad.txt").write_text("1,nan\nyes,0.5\n")
    with pytest.raises(InputError, match="bad.txt:2: expected 'decision,score'"):
        read_presence(tmp_path / "bad.txt")


class _Seer:
    """A fake tracker that holds its init box and says present on even frames, with the frame
    number as its score."""

    def __init__(self) -> None:
        self.frame = 0
        self.box = (0.0, 0.0, 1.0, 1.0)

    def init(self, frame: np.ndarray, box: tuple[float, float, float, float]) -> None:
        self.frame, self.box = 0, box

    def update(self, frame: np.ndarray) -> tuple[float, float, float, float]:
        self.frame += 1
        self.presence = (self.frame % 2 == 0, float(self.frame))
        return self.box


class _SeerFactory:
    name = "Seer"

    def __call__(self) -> _Seer:
        return _Seer()


class _Blind(_Seer):
    def update(self, frame: np.ndarray) -> tuple[float, float, float, float]:
        return self.box


class _BlindFactory:
    name = "Blind"

    def __call__(self) -> _Blind:
        return _Blind()


def test_runner_writes_presence_beside_the_boxes(tmp_path: Path) -> None:
    data = load_dataset(ensure_suite("tiny", tmp_path / "cache"))
    results = tmp_path / "res"
    runs = run_dataset(data, _SeerFactory(), results, workers=1, progress=False)
    for seq in data.sequences:
        assert presence_file(results, seq.name).read_text() == \
            "1,nan\n0,1\n1,2\n0,3\n1,4\n"  # frame 0 the init
        np.testing.assert_array_equal(runs[seq.name].present, [1, 0, 1, 0, 1])
    assert sorted(p.name for p in results.glob("*.txt")) == ["tiny_a.txt", "tiny_b.txt"]
    # A tracker that reports nothing leaves no presence file (an older one is removed), and
    # reads back as always present.
    blind = run_dataset(data, _BlindFactory(), results, workers=1, progress=False)
    assert blind["tiny_a"].present is None
    assert not list((results / "presence").iterdir())
    loaded = load_presence(tmp_path / "res", data)
    assert loaded["tiny_b"].present.all() and np.isnan(loaded["tiny_b"].score).all()


def test_undecodable_frames_repeat_the_last_presence(tmp_path: Path) -> None:
    seq_dir = ensure_suite("tiny", tmp_path / "cache") / "tiny_a"
    longer = tmp_path / "gt7.txt"
    longer.write_text((seq_dir / "groundtruth_rect.txt").read_text() + "1,1,5,5\n1,1,5,5\n")
    run = track_sequence(_Seer(), Sequence("a", seq_dir / "img", longer, 7))
    np.testing.assert_array_equal(run.present, [1, 0, 1, 0, 1, 1, 1])
    np.testing.assert_array_equal(run.presence[1:], [1, 2, 3, 4, 4, 4])


def test_mtt_eval_adds_the_long_term_tables_where_frames_are_absent(tmp_path: Path) -> None:
    from click.testing import CliRunner

    from mtt_runtime.evaluation.cli import eval_main

    suite = ensure_suite("tiny", tmp_path / "cache")
    dataset = load_dataset(suite)
    results, plain = tmp_path / "oracle", tmp_path / "plain"
    results.mkdir()
    plain.mkdir()
    for seq in dataset.sequences:  # the truth as boxes (held where it is NaN), absent there
        gt = seq.ground_truth()
        absent = np.isnan(gt).any(axis=1)
        boxes = gt.copy()
        for i in np.flatnonzero(absent):
            boxes[i] = boxes[i - 1]
        text = "".join(",".join(f"{v:.4f}" for v in b) + "\n" for b in boxes)
        (results / f"{seq.name}.txt").write_text(text)
        (plain / f"{seq.name}.txt").write_text(text)  # the same boxes, no presence: present
        write_presence(presence_file(results, seq.name), ReportedPresence(~absent, (~absent) * 1.0))
    out = tmp_path / "out"
    result = CliRunner().invoke(eval_main, ["--suite", "tiny", "--cache", str(tmp_path / "cache"),
                                            "--no-track", "--no-plots", "--out", str(out),
                                            "--compare", f"Oracle={results}",
                                            "--compare", f"Plain={plain}"])
    assert result.exit_code == 0, result.output
    table = (out / "table.md").read_text()
    assert "## Long-term figures on tiny suite" in table
    summary = json.loads((out / "summary.json").read_text())
    oracle = summary["longterm"]
    assert oracle["f_score"] == pytest.approx(1.0) and oracle["flagged_absent_share"] == 1.0
    assert oracle["returns_reacquired"] == oracle["returns"]
    always = summary["compared"]["Plain"]["longterm"]
    assert always["flagged_absent_share"] == 0.0 and always["kept_present_share"] == 1.0
    assert always["f_score"] < oracle["f_score"]  # it says present where the target is not


# -- the long-term suites ----------------------------------------------------------------------


def test_absences_must_fit_the_clip_and_keep_apart() -> None:
    with pytest.raises(InputError, match="clear frames"):
        ClipSpec(frames=200, absences=(Absence(LEAVES_VIEW, 30, 20), Absence(HIDDEN, 60, 20)))
    with pytest.raises(InputError, match="before the clip's end"):
        ClipSpec(frames=100, absences=(Absence(CUT_AWAY, 60, 30),))
    with pytest.raises(InputError, match="one or the other"):
        ClipSpec(frames=200, out_of_view=True, absences=(Absence(CUT_AWAY, 60, 30),))
    with pytest.raises(InputError, match="of kind"):
        ClipSpec(frames=200, absences=(Absence("teleport", 60, 30),))


def test_long_term_suites_hold_absences_of_every_kind() -> None:
    for name in ("uav-lt", "uav-lt-val"):
        entries = SUITES[name]
        assert 12 <= len(entries) <= 24
        kinds: set[str] = set()
        lookalike_away = 0
        for entry in entries:
            clip = generate_clip(entry.spec)
            missing = np.isnan(clip.boxes).any(axis=1)
            assert clip.absences, entry.name
            assert sum(frames for _, _, frames in clip.absences) == missing.sum()
            for kind, first, frames in clip.absences:
                kinds.add(kind)
                assert 10 <= frames <= 300, (entry.name, kind, frames)
                assert missing[first:first + frames].all()
                assert first + frames + REACQUIRE_FRAMES <= len(clip)  # room to re-acquire
            if CAMERA_CUT in clip.attributes:
                # The target comes back at another place.
                for kind, first, frames in clip.absences:
                    if kind == CUT_AWAY:
                        before = clip.drawn_boxes[first - 1, :2]
                        after = clip.drawn_boxes[first + frames, :2]
                        assert np.hypot(*(after - before)) > 50, entry.name
            if entry.spec.distractor:
                # The look-alike is in view on the frames the target is away.
                d = clip.distractor_boxes[missing]
                inside = (d[:, 0] >= 0) & (d[:, 0] + d[:, 2] <= clip.spec.width)
                lookalike_away += inside.all()
        assert kinds == set(ABSENCE_KINDS), name
        assert lookalike_away >= len(entries) / 2, name
    seeds = {name: {e.spec.seed for e in SUITES[name]} for name in SUITES}
    assert not seeds["uav-lt"] & seeds["uav-lt-val"]


def _real_library(split: str):
    from mtt_runtime.realdata.library import open_library

    try:
        library = open_library(None, split, verify=False)
    except InputError:
        pytest.skip("no real imagery here (make data)")
    if not library.images or not library.cutouts:
        pytest.skip("no real imagery here (make data)")
    return library


def test_real_long_term_suites_hold_absences_of_every_kind() -> None:
    from mtt_runtime.realdata.compose import compose
    from mtt_runtime.realdata.split import TEST, VAL
    from mtt_runtime.realdata.suites import REAL_SUITES

    assert REAL_SUITES["real-lt"][0] == TEST and REAL_SUITES["real-lt-val"][0] == VAL
    seeds = {name: {e.spec.seed for e in entries} for name, (_, entries) in REAL_SUITES.items()}
    assert not seeds["real-lt"] & (seeds["real-lt-val"] | seeds["real-lt-val-32"])
    # The wide validation suite holds real-lt-val whole, and a second draw of each condition.
    assert REAL_SUITES["real-lt-val-32"][0] == VAL
    assert seeds["real-lt-val"] < seeds["real-lt-val-32"]
    assert len(REAL_SUITES["real-lt-val-32"][1]) == 2 * len(REAL_SUITES["real-lt-val"][1])
    library = _real_library(TEST)
    entries = {e.name: e for e in REAL_SUITES["real-lt"][1]}
    kinds: set[str] = set()
    # One sequence with each kind of absence, a look-alike in view while the target is away.
    composition = compose(entries["lookalike_mixed_t1"].spec, library)
    clip = composition.clip
    missing = np.isnan(clip.boxes).any(axis=1)
    for kind, first, frames in clip.absences:
        kinds.add(kind)
        assert 10 <= frames <= 300 and missing[first:first + frames].all()
    assert sum(frames for _, _, frames in clip.absences) == missing.sum()
    assert kinds == set(ABSENCE_KINDS)
    assert {"cover 1", "cut 1", "distractor"} <= set(composition.sources)


# -- the older suites render as they did -------------------------------------------------------


def _clip_digest(clip) -> str:
    digest = hashlib.sha256()
    for frame in clip.frames:
        digest.update(frame.tobytes())
    digest.update(np.ascontiguousarray(clip.boxes).tobytes())
    digest.update(repr(clip.attributes).encode())
    return digest.hexdigest()[:16]


# Frames, ground truth and tags of every uav and tiny sequence, before absences existed.
UAV_DIGESTS = {
    "car_cruise": "21b5d8719393d5d7", "car_small": "757702a15aa00d5f",
    "truck_turn": "1998d0b7b97f2abb", "car_fast_blur": "84422a85939d490b",
    "pan_shake": "d04cd17bef8e6a50", "twin_cars": "5435d33c44214c70",
    "tree_pass": "71f51fc81120d2ef", "roof_pass": "3fd8fb902644786b",
    "leaves_view": "a8fb5f1d6346402c", "dusk": "c123f04756e51651",
    "low_res": "6f617b6fbc66a1cc", "hard_mix": "eb125e45339a8d72",
    "tiny_a": "e389781f611497b9", "tiny_b": "95fb32727b41bf55",
}
REAL_DIGESTS = {
    "stamp_small_pan_t1": "962d1d849becd172", "lookalike_crop_t1": "fdf95dbdae211a3c",
    "passes_behind_t1": "1112175596d340e1", "large_close_t1": "d4d16aa727173e75",
}


def test_older_suites_render_unchanged() -> None:
    for entry in (*SUITES["uav"], *SUITES["tiny"]):
        assert _clip_digest(generate_clip(entry.spec)) == UAV_DIGESTS[entry.name], entry.name


def test_older_real_suites_compose_unchanged() -> None:
    from mtt_runtime.realdata.compose import compose
    from mtt_runtime.realdata.split import TEST
    from mtt_runtime.realdata.suites import REAL_SUITES

    library = _real_library(TEST)
    entries = {e.name: e for e in REAL_SUITES["real"][1]}
    for name, expected in REAL_DIGESTS.items():
        assert _clip_digest(compose(entries[name].spec, library).clip) == expected, name

"""The presence rule and the search for a lost target: hysteresis both ways, nothing learnt
while lost, a target found again far from where it was lost, a look-alike left alone,
snapshots of a searching state, and batches where one target is lost and one is not."""

from __future__ import annotations

import json
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from textured_scenes import box_around, paste, texture

from mtt_export.presets import PRESETS
from mtt_runtime.aids import Aid, AidChain
from mtt_runtime.aids.box_refine import first_patch, frame_matches
from mtt_runtime.constants import TrackingConstants
from mtt_runtime.frontends.opencv_adapter import create_tracker
from mtt_runtime.presence import Presence, held, held_update, lost_update
from mtt_runtime.redetect import search_centres, tile_grid
from mtt_runtime.tracker import TargetState, Tracker

# The demo weights' own settings (mtt-export --preset demo) with the rule on.
DEMO = {**PRESETS["demo"].constants, "presence": 1}
RULE = TrackingConstants().replace(presence=1, lost_below=0.8, lost_frames=3, found_above=0.9,
                                   found_frames=2)
ZERO, ONE = np.zeros(2), np.ones(2)

# A scene the demo weights hold: a textured target over a dim blurred ground, 640x360.
WH = (640, 360)
SIZE = np.array([48.0, 36.0])
START, RETURN, ELSEWHERE = (150.0, 180.0), (520.0, 110.0), (480.0, 260.0)


def _ground() -> np.ndarray:
    return (texture(1, WH, blur=31).astype(np.float32) * 0.5 + 64).astype(np.uint8)


def _frame(target=None, look_alike=None) -> np.ndarray:
    """The ground with the target at ``target``, and at ``look_alike`` another object of the
    same size and make (the same kind of texture, another pattern)."""
    frame = _ground()
    if look_alike is not None:
        paste(frame, 8, look_alike, SIZE)
    if target is not None:
        paste(frame, 7, target, SIZE)
    return frame


def _away_and_back(away: int = 20, back: int = 12, look_alike=None) -> list[np.ndarray]:
    """12 frames moving right from START, ``away`` frames without it, then ``back`` at
    RETURN, 390 px from where it went."""
    return ([_frame((START[0] + 2 * t, START[1])) for t in range(12)]
            + [_frame(None, look_alike) for _ in range(away)]
            + [_frame(RETURN) for _ in range(back)])


def _track(tracker: Tracker, frames: list[np.ndarray]):
    tracker.init(frames[0], box_around(START, SIZE))
    return [tracker.update(f) for f in frames[1:]]


# ---- the rule alone -------------------------------------------------------------------------

def test_the_reference_starts_at_the_first_confidence_and_follows_held_frames() -> None:
    p = held_update(held(), 2.0, ZERO, ONE, RULE)
    assert p.present and p.reference == 2.0 and p.score == pytest.approx(0.5 * 1 + 0.5 * 1)
    p = held_update(p, 3.0, ZERO, ONE, RULE)
    assert p.reference == pytest.approx(0.95 * 2.0 + 0.05 * 3.0)
    assert p.score == pytest.approx(0.5 * 1.0 + 0.5 * 3.0 / 2.0)


def test_one_weak_frame_never_drops_the_target() -> None:
    p = Presence(True, 1.0, 1.0, last_center=ZERO, last_size=ONE)
    p = held_update(p, 0.0, ONE, ONE, RULE)  # score 0.5: weak
    assert p.present and p.weak == 1
    p = held_update(p, 1.2, ONE, ONE, RULE)  # score 0.85: held again, the count restarts
    assert p.present and p.weak == 0


def test_a_followed_frame_is_held_whatever_its_score_unless_refused() -> None:
    p = Presence(True, 1.0, 1.0, last_center=ZERO, last_size=ONE)
    for _ in range(RULE.lost_frames + 2):
        p = held_update(p, 0.2, ONE, ONE, RULE, followed=True)
        assert p.present and p.weak == 0 and p.score < RULE.lost_below
    np.testing.assert_array_equal(p.last_center, ONE)
    assert p.reference == 1.0  # a low frame never teaches the reference
    refused = held_update(p, 0.2, ONE, ONE, RULE, confirmed=False, followed=True)
    assert refused.weak == 1


def test_lost_frames_weak_frames_in_a_row_lose_it_at_its_last_held_box() -> None:
    p = Presence(True, 1.0, 1.0, last_center=np.array([5.0, 6.0]), last_size=ONE)
    for expected_weak in (1, 2):
        p = held_update(p, 0.0, np.array([50.0, 60.0]), ONE, RULE)
        assert p.present and p.weak == expected_weak
    p = held_update(p, 0.0, np.array([50.0, 60.0]), ONE, RULE)
    assert not p.present
    np.testing.assert_array_equal(p.last_center, [5.0, 6.0])


def _searched(state: Presence, confidence: float, center, size=ONE, sweep: int = 4,
              followed_confidence: float = 1.0, followed_step: float = 0.0) -> Presence:
    return lost_update(state, confidence, np.array(center, np.float64), size, RULE, sweep,
                       followed_confidence=followed_confidence, followed_step=followed_step)


def test_a_candidate_must_hold_found_frames_in_a_row_near_the_last() -> None:
    lost = Presence(False, 0.1, 2.0, last_center=ZERO, last_size=np.array([10.0, 10.0]))
    first = _searched(lost, 1.9, [100.0, 100.0], sweep=3)
    assert not first.present and first.found == 1
    assert first.sweep == 3 and first.lost_for == 1
    # The next frame's candidate 30 px away (3 of the target's sizes): another object.
    jumped = _searched(first, 1.9, [130.0, 100.0])
    assert not jumped.present and jumped.found == 1
    found = _searched(first, 1.9, [104.0, 103.0], np.array([9.0, 8.0]))
    assert found.present and found.reference == 2.0 and found.score == pytest.approx(0.95)
    np.testing.assert_array_equal(found.last_center, [104.0, 103.0])
    np.testing.assert_array_equal(found.last_size, [9.0, 8.0])
    weak = _searched(first, 1.7, [104.0, 103.0])  # 0.85 < 0.9
    assert not weak.present and weak.found == 0 and weak.candidate is None


def test_while_lost_the_score_is_the_followed_box_s_and_its_hold_breaks_once() -> None:
    lost = Presence(False, 0.1, 2.0, last_center=ZERO, last_size=np.array([10.0, 10.0]))
    # The score is the followed box's, whatever the best candidate scored.
    followed = _searched(lost, 1.98, [100.0, 100.0], followed_confidence=1.9, followed_step=9.0)
    assert followed.score == pytest.approx(0.95) and followed.following
    # A followed answer under found_above (0.9 of the reference), or a step past the target's
    # size (10 px), breaks the hold, and it stays broken.
    for confidence, step in ((1.7, 0.0), (2.0, 11.0)):
        broken = _searched(followed, 0.0, ZERO, followed_confidence=confidence,
                           followed_step=step)
        assert not broken.following
        assert not _searched(broken, 0.0, ZERO, followed_confidence=2.0).following
    # It rides in a snapshot; one without it (older) is unbroken, and a non-flag is refused.
    arrays = broken.arrays()
    assert not Presence.from_arrays(arrays).following
    assert Presence.from_arrays({k: v for k, v in arrays.items() if k != "following"}).following
    with pytest.raises(ValueError, match="following"):
        Presence.from_arrays({**arrays, "following": np.array(1)})


def test_the_search_covers_the_frame_nearest_first_and_wraps_round() -> None:
    c = TrackingConstants()
    grid = tile_grid((640, 360), 143.0, c, np.array([600.0, 20.0]))
    reach = (c.score_size - 1) * c.head_stride * 143.0 / c.search_size
    # Every pixel lies within the head's reach of some crop centre.
    ys, xs = np.mgrid[0:360:7, 0:640:7]
    points = np.stack([xs.ravel(), ys.ravel()], axis=1)
    nearest = np.abs(points[:, None] - grid[None]).max(axis=2).min(axis=1)
    assert nearest.max() <= reach / 2
    distances = np.hypot(*(grid - [600.0, 20.0]).T)
    assert (np.diff(distances) >= 0).all()
    centres, sweep = search_centres(grid, [np.array([1.0, 2.0])], 4, len(grid) - 1)
    np.testing.assert_array_equal(centres[0], [1.0, 2.0])
    np.testing.assert_array_equal(centres[1:], grid[[len(grid) - 1, 0, 1]])
    assert sweep == 2
    # The aids' proposals come after the first crop and leave fewer crops to the sweep.
    leading = [np.array([1.0, 2.0]), np.array([300.0, 100.0]), np.array([50.0, 60.0])]
    centres, sweep = search_centres(grid, leading, 4, 0)
    np.testing.assert_array_equal(centres[:3], np.stack(leading))
    np.testing.assert_array_equal(centres[3:], grid[[0]])
    assert sweep == 1


# ---- in the tracker -------------------------------------------------------------------------

def test_nothing_is_learnt_while_lost(small_model_dir) -> None:
    # A bar no confidence reaches: the target is lost after lost_frames and never found.
    constants = {"presence": 1, "lost_below": 1e6, "found_above": 1e6, "lost_frames": 2,
                 "correlation_filter": 1, "target_flow": 1, "tau": 0.0}
    frames = _away_and_back(away=4, back=2)
    tracker = Tracker(small_model_dir, constants=constants)
    results = _track(tracker, frames[:4])
    assert [r.present for r in results] == [True, False, False]
    before = tracker.states[0]
    for frame in frames[4:8]:
        result = tracker.update(frame)
        state = tracker.states[0]
        assert not result.present and not result.memory_updated
        for name in ("memory", "previous", "history", "backbone_state1"):
            np.testing.assert_array_equal(state.tensors[name], before.tensors[name])
        assert state.aids["correlation_filter"] is before.aids["correlation_filter"]
        assert state.aids["target_flow"] is before.aids["target_flow"]
        # The box may follow the search's first crop, at the size the target was last held.
        np.testing.assert_array_equal(state.size, before.presence.last_size)
    assert tracker.states[0].presence.lost_for == 5


def test_a_target_given_up_in_view_is_still_boxed_where_it_moves(demo_dir) -> None:
    # A bar no confidence reaches and no flow to vouch: lost on the second frame, never found;
    # the target moves on 6 px a frame, 150 px in all, and the box follows it while the flag
    # says it is lost.
    constants = {**DEMO, "lost_below": 1e6, "found_above": 1e6, "lost_frames": 2,
                 "target_flow": 0}
    frames = [_frame((START[0] + 6 * t, START[1])) for t in range(26)]
    results = _track(Tracker(demo_dir, constants=constants), frames)
    assert results[0].present and not any(r.present for r in results[1:])
    for t in (10, 18, 25):
        box = results[t - 1].box
        centre = (box[0] + (box[2] - 1) / 2, box[1] + (box[3] - 1) / 2)
        assert np.hypot(centre[0] - (START[0] + 6 * t), centre[1] - START[1]) < 8, t


def test_a_lost_target_is_found_again_far_away(demo_dir) -> None:
    frames = _away_and_back()
    results = _track(Tracker(demo_dir, constants=DEMO), frames)
    flags = [r.present for r in results]
    assert all(flags[:10])
    # Absent from frame 12 to 31 (results 11 to 30): flagged within four frames, never held
    # while away.
    assert not any(flags[15:31])
    back = flags[31:].index(True)
    assert back <= 4
    box = results[-1].box
    centre = (box[0] + (box[2] - 1) / 2, box[1] + (box[3] - 1) / 2)
    assert np.hypot(centre[0] - RETURN[0], centre[1] - RETURN[1]) < 8
    # Without the rule, the same tracker keeps a box where the target left.
    plain = _track(Tracker(demo_dir, constants={**DEMO, "presence": 0}), frames)
    assert all(r.present for r in plain)
    assert plain[-1].box[0] < 300


def test_a_look_alike_is_left_alone(demo_dir) -> None:
    frames = _away_and_back(away=30, back=0, look_alike=ELSEWHERE)
    results = _track(Tracker(demo_dir, constants=DEMO), frames)
    assert not any(r.present for r in results[15:])
    assert results[-1].box[0] < 300  # the last held box, not the look-alike's
    # The network alone finds candidates strong enough while the target is away (the
    # look-alike, or ground like it): the filter's refusal keeps them out.
    unverified = _track(Tracker(demo_dir, constants={**DEMO, "correlation_filter": 0}), frames)
    assert any(r.present for r in unverified[20:])


def test_a_snapshot_of_a_searching_target_searches_on_alike(demo_dir) -> None:
    frames = _away_and_back()
    tracker = Tracker(demo_dir, constants=DEMO)
    _track(tracker, frames[:20])
    state = tracker.states[0]
    assert not state.presence.present and state.presence.sweep > 0
    restored = Tracker(demo_dir, constants=DEMO)
    restored.states = [TargetState.from_bytes(state.to_bytes())]
    straight = [(r.box, r.present, r.presence) for r in map(tracker.update, frames[20:])]
    assert [(r.box, r.present, r.presence) for r in map(restored.update, frames[20:])] == straight
    assert straight[-1][1]  # found again in both


def test_in_a_batch_one_target_is_lost_while_the_other_is_held(demo_dir) -> None:
    frames = _away_and_back(away=12, back=6)
    steady = box_around((320.0, 300.0), SIZE)
    for frame in frames:
        paste(frame, 9, (320.0, 300.0), SIZE)
    # The aids that read the background's motion leave every target out of it, so a batch's
    # other target changes it; without them, the held target tracks in the batch as alone.
    network = {**DEMO, "camera_zoom": 0, "target_flow": 0}
    both = Tracker(demo_dir, constants=network)
    both.init_many(frames[0], [box_around(START, SIZE), steady])
    pairs = [both.update_many(f) for f in frames[1:]]
    alone = Tracker(demo_dir, constants=network)
    alone.init(frames[0], steady)
    held_alone = [alone.update(f) for f in frames[1:]]
    assert all(p[1].present for p in pairs)
    np.testing.assert_allclose([p[1].box for p in pairs], [r.box for r in held_alone],
                               atol=1e-3)
    assert not any(p[0].present for p in pairs[15:23])
    assert pairs[-1][0].present



def test_a_box_the_filter_refuses_is_not_learnt_by_it_and_counts_as_weak(demo_dir) -> None:
    # The target's pattern swapped for another where it stands: the filter refuses the box,
    # and the flow cannot follow the old pattern's points into it.
    frames = [_frame(START) for _ in range(12)] + [_frame(None, look_alike=START)] * 2
    tracker = Tracker(demo_dir, constants=DEMO)
    results = _track(tracker, frames[:12])
    assert all(r.present for r in results)
    before = tracker.states[0]
    assert float(before.aids["correlation_filter"].level) >= 15.0  # it judges
    tracker.update(frames[12])
    after = tracker.states[0]
    assert after.presence.weak == 1
    assert after.aids["correlation_filter"] is before.aids["correlation_filter"]
    assert after.aids["target_flow"] is not before.aids["target_flow"]  # the others learn


class _Refuses(Aid):
    """An aid that refuses every box, as an appearance aid does once the target changes."""

    name = "refuses"

    def start(self, frame, center, size):
        return None

    def confirms(self, state, frame, center, size, candidate):
        return False


@pytest.mark.parametrize("flow", [1, 0])
def test_a_refused_box_the_flow_follows_into_stays_held(demo_dir, flow) -> None:
    frames = [_frame((START[0] + 2 * t, START[1])) for t in range(24)]
    tracker = Tracker(demo_dir, constants={**DEMO, "correlation_filter": 0, "target_flow": flow})
    tracker.aids = AidChain([*tracker.aids.aids, _Refuses()])
    flags = [r.present for r in _track(tracker, frames)]
    if flow:  # the network holds it near its usual confidence, and its points follow
        assert all(flags)
    else:
        assert not any(flags[TrackingConstants().lost_frames - 1:])


@pytest.mark.parametrize("flow", [1, 0])
def test_a_box_weak_by_its_score_that_the_flow_follows_into_stays_held(demo_dir, flow) -> None:
    # lost_below 2 makes every frame weak by its running score, which stays near 1: the
    # network scores the target as usual, so only the flow can hold it.
    frames = [_frame((START[0] + 2 * t, START[1])) for t in range(24)]
    tracker = Tracker(demo_dir, constants={**DEMO, "target_flow": flow, "lost_below": 2.0})
    results = _track(tracker, frames)
    if flow:
        assert all(r.present for r in results)
        assert all(r.presence < 2.0 for r in results[1:])  # weak by the score all along
    else:  # lost on the lost_frames-th weak frame
        n = TrackingConstants().lost_frames
        assert [r.present for r in results[:n]] == [True] * (n - 1) + [False]


def test_a_box_weak_by_its_score_reached_across_a_break_is_lost(demo_dir) -> None:
    # As above, and at frame 12 a look-alike replaces the target and moves on as smoothly.
    frames = [_frame((START[0] + 2 * t, START[1])) for t in range(12)] + [
        _frame(None, look_alike=(START[0] + 2 * t, START[1])) for t in range(12, 24)]
    tracker = Tracker(demo_dir, constants={**DEMO, "correlation_filter": 0, "lost_below": 2.0})
    assert all(r.present for r in _track(tracker, frames[:12]))
    assert tracker.states[0].presence.trail
    tracker.update(frames[12])
    assert not tracker.states[0].presence.trail
    n = TrackingConstants().lost_frames
    flags = [tracker.update(f).present for f in frames[13:12 + n]]
    assert flags == [True] * (n - 2) + [False]


def test_a_refused_box_reached_across_a_break_is_never_vouched_for(demo_dir) -> None:
    # The target moves right; at frame 12 another pattern replaces it (a cut to a look-alike),
    # which then moves on as smoothly.
    frames = [_frame((START[0] + 2 * t, START[1])) for t in range(12)] + [
        _frame(None, look_alike=(START[0] + 2 * t, START[1])) for t in range(12, 24)]
    tracker = Tracker(demo_dir, constants={**DEMO, "correlation_filter": 0})
    tracker.aids = AidChain([*tracker.aids.aids, _Refuses()])
    results = _track(tracker, frames[:12])
    assert all(r.present for r in results) and tracker.states[0].presence.trail
    tracker.update(frames[12])
    assert not tracker.states[0].presence.trail
    restored = TargetState.from_bytes(tracker.states[0].to_bytes())
    assert not restored.presence.trail
    flags = [tracker.update(f).present for f in frames[13:]]
    assert not any(flags[TrackingConstants().lost_frames - 2:])


def test_a_candidate_no_aid_judges_counts_lower_near_where_the_target_was_held(demo_dir
                                                                           ) -> None:
    # Every aid off: the network alone speaks. At 0.8 of the reference a candidate counts
    # near the last held box (over lost_below), not four sizes away (under 0.9).
    tracker = Tracker(demo_dir, constants={**DEMO, "camera_zoom": 0, "correlation_filter": 0,
                                           "target_flow": 0, "box_refine": 0})
    frame = _frame(START)
    state = replace(tracker.start(frame, [box_around(START, SIZE)])[0], presence=Presence(
        False, 0.0, 2.0, last_center=np.array(START), last_size=SIZE))
    sizes = [SIZE, SIZE]
    for center, counted in ((np.array(START) + 10.0, True), (np.array(START) + 4 * SIZE, False)):
        row, confirmed = tracker._best_candidate(state, frame, [0, 1], np.array([1.6, 0.2]),
                                                 [center, np.array(START)], sizes)
        assert row == 0 and confirmed is counted
    # Four sizes away, beside the box that has followed the target there since it was lost,
    # it counts as it would near the last held box; once that hold broke, it does not.
    far = np.array(START) + 4 * SIZE
    moved = replace(state, center=far + 10.0)
    for following in (True, False):
        lost = replace(moved, presence=replace(moved.presence, following=following))
        row, confirmed = tracker._best_candidate(lost, frame, [0, 1], np.array([1.6, 0.2]),
                                                 [far, np.array(START)], sizes)
        assert row == 0 and confirmed is following


def test_the_first_patch_is_matched_over_the_whole_frame_best_first() -> None:
    start = _frame(START)
    patch = first_patch(start, np.array(START), SIZE)
    # Where it went, beside a look-alike of its make: the target matches best, and no two
    # proposals lie within a box of each other.
    frame = _frame(RETURN, look_alike=ELSEWHERE)
    proposals = frame_matches(frame, SIZE, patch, 3)
    assert len(proposals) == 3
    assert np.hypot(*(proposals[0] - RETURN)) < 4
    for a in range(3):
        for b in range(a):
            gap = np.abs(proposals[a] - proposals[b])
            assert gap[0] > SIZE[0] / 2 or gap[1] > SIZE[1] / 2
    # Found at a 4K frame's scale too, from a frame shrunk to a few hundred pixels.
    big = cv2.resize(frame, (3840, 2160), interpolation=cv2.INTER_LINEAR)
    far = frame_matches(big, SIZE * 6, patch, 1)[0]
    assert np.hypot(*(far - (np.array(RETURN) + 0.5) * 6 + 0.5)) < 24
    assert frame_matches(frame, SIZE, np.full((48, 64, 3), 90, np.uint8), 3) == []
    assert frame_matches(frame, SIZE * 20, patch, 3) == []  # a box wider than the frame


def test_the_search_goes_first_where_the_first_patch_matches(demo_dir) -> None:
    # A 1920x1080 frame takes a sweep of dozens of crops; with one crop about the lost box,
    # one at the last place held and one more a frame, only the proposal reaches the target
    # where it came back.
    wide = (1920, 1080)
    ground = (texture(1, wide, blur=31).astype(np.float32) * 0.5 + 64).astype(np.uint8)
    back_at = (1700.0, 900.0)

    def frame(center):
        out = ground.copy()
        if center is not None:
            paste(out, 7, center, SIZE)
        return out

    frames = ([frame((START[0] + 2 * t, START[1])) for t in range(12)]
              + [frame(None) for _ in range(12)] + [frame(back_at) for _ in range(8)])
    results = {}
    for proposals in (1, 0):
        tracker = Tracker(demo_dir, constants={**DEMO, "search_tiles": 3,
                                               "search_proposals": proposals})
        results[proposals] = _track(tracker, frames)
    found = [r.present for r in results[1]]
    assert not any(found[15:23])
    assert any(found[23:27])
    box = results[1][-1].box
    assert np.hypot(box[0] + (box[2] - 1) / 2 - back_at[0],
                    box[1] + (box[3] - 1) / 2 - back_at[1]) < 8
    assert not any(r.present for r in results[0][15:])


# ---- what apps and mtt-run see --------------------------------------------------------------

@pytest.fixture(scope="module")
def lt_model_dir(tmp_path_factory):
    """The demo weights exported with the demo preset and the presence rule."""
    pytest.importorskip("torch")
    from click.testing import CliRunner

    from mtt_export.cli import export_main

    out = tmp_path_factory.mktemp("lt") / "model"
    weights = Path(__file__).resolve().parents[1] / "weights" / "demo.pt"
    result = CliRunner().invoke(export_main, [str(weights), str(out), "--preset", "demo-lt",
                                              "--no-check", "--precision", "fp32"])
    assert result.exit_code == 0, result.output
    return out


def test_cvtrackers_ok_is_false_while_the_target_is_lost(lt_model_dir) -> None:
    frames = _away_and_back()
    tracker = create_tracker(lt_model_dir)
    tracker.init(frames[0], box_around(START, SIZE))
    oks = [tracker.update(f)[0] for f in frames[1:]]
    assert all(oks[:10]) and not any(oks[15:31]) and oks[-1]


def test_mtt_run_flags_absent_frames_and_writes_nan_rows(lt_model_dir, tmp_path) -> None:
    from click.testing import CliRunner

    from mtt_runtime.frontends.run_cli import run_main

    folder = tmp_path / "frames"
    folder.mkdir()
    for k, frame in enumerate(_away_and_back()):
        cv2.imwrite(str(folder / f"{k:04d}.png"), frame)
    x, y, w, h = box_around(START, SIZE)
    args = [str(folder), "--init", f"{x},{y},{w},{h}", "--model", str(lt_model_dir), "-q",
            "-o", str(tmp_path / "boxes.txt"), "--json", str(tmp_path / "track.json")]
    result = CliRunner().invoke(run_main, [*args, "--absent", "nan"])
    assert result.exit_code == 0, result.output
    document = json.loads((tmp_path / "track.json").read_text())
    present = [f["present"] for f in document["frames"]]
    absent = present.count(False)
    assert 15 <= absent <= 24 and document["summary"]["absent"] == absent
    assert f"target lost on {absent} of 44 frames" in result.output
    rows = (tmp_path / "boxes.txt").read_text().splitlines()
    assert [row == "nan,nan,nan,nan" for row in rows] == [not p for p in present]
    # By default the lost target's box (where the search follows it).
    result = CliRunner().invoke(run_main, args)
    assert result.exit_code == 0, result.output
    rows = (tmp_path / "boxes.txt").read_text().splitlines()
    assert len(rows) == len(present) and not any("nan" in row for row in rows)


def test_the_filter_judges_a_box_only_once_it_knows_the_target() -> None:
    from mtt_runtime.aids.correlation_filter import CorrelationFilter

    aid = CorrelationFilter()
    frame = _frame(START)
    other = _frame(None, look_alike=START)  # another pattern where the target was
    center = np.array(START)
    state = aid.start(frame, center, SIZE)
    assert aid.confirms(state, frame, center, SIZE, candidate=True) is None  # no level yet
    # Learning its own box with a clear peak (the note refine passes) sets the level.
    for _ in range(3):
        state = aid.learn(state, frame, center, SIZE, 40.0)
    assert float(state.level) == pytest.approx(40.0)
    assert aid.confirms(state, frame, center, SIZE, candidate=True) is True
    assert aid.confirms(state, other, center, SIZE, candidate=True) is False
    # A filter whose peaks stay faint (a dark target) has no say.
    faint = aid.learn(aid.start(frame, center, SIZE), frame, center, SIZE, 6.0)
    assert aid.confirms(faint, other, center, SIZE, candidate=True) is None

"""The aid interface: registered aids run in their declared order at each of their three
moments, their states ride in snapshots with no code of the snapshot's own, and snapshots of
the previous format still load and track on."""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from mtt_runtime import snapshot
from mtt_runtime.aids import Aid, AidState, AidTarget, active_aids, registry
from mtt_runtime.constants import TrackingConstants
from mtt_runtime.snapshot import SnapshotError
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip
from mtt_runtime.tracker import TargetState, Tracker

DATA = Path(__file__).parent / "data"
ALL_AIDS = {"camera_zoom": 1, "box_refine": 1, "correlation_filter": 1, "target_flow": 1}


@dataclass(frozen=True, eq=False)
class Tally(AidState):
    """A test aid's state: how many frames it learnt, and the last box it saw."""

    count: np.ndarray
    last: np.ndarray | None = None

    def check(self) -> None:
        if self.count.shape != () or self.count.dtype.kind not in "iu" or int(self.count) < 0:
            raise ValueError(f"count {self.count!r} is not a count")


class Recording(Aid):
    """Runs whatever the constants say and logs each call; ``shift`` moves the box right."""

    uses_motion = True

    def __init__(self, name: str, log: list[tuple[str, str]], shift: float = 0.0) -> None:
        self.name = name  # type: ignore[misc]
        self.log = log
        self.shift = shift

    def enabled(self, constants: object) -> bool:
        return True

    def start(self, frame: np.ndarray, center: np.ndarray, size: np.ndarray) -> Tally:
        self.log.append((self.name, "start"))
        return Tally(np.array(0))

    def before_crop(self, state: AidState | None, target: AidTarget) -> np.ndarray:
        self.log.append((self.name, "before_crop"))
        assert target.motion is None or target.motion.shape == (2, 3)
        return target.size

    def refine(self, state, frame, target, center, size):
        self.log.append((self.name, "refine"))
        return center + np.array([self.shift, 0.0]), size, self.shift

    def learn(self, state, frame, center, size, note):
        self.log.append((self.name, "learn"))
        assert note == self.shift
        count = 0 if state is None else int(state.count)
        return Tally(np.array(count + 1), np.concatenate([center, size]))


@pytest.fixture
def two_aids():
    log: list[tuple[str, str]] = []
    first = registry.register(Recording("test_first", log, shift=2.0), Tally)
    second = registry.register(Recording("test_second", log, shift=-0.5), Tally)
    try:
        yield log, first, second
    finally:
        registry.unregister("test_first")
        registry.unregister("test_second")


def test_the_declared_order_is_zoom_filter_flow_refine() -> None:
    constants = TrackingConstants().replace(**ALL_AIDS)
    assert [a.name for a in active_aids(constants)] == [
        "camera_zoom", "correlation_filter", "target_flow", "box_refine"]
    assert active_aids(TrackingConstants()) == ()


def test_registered_aids_run_in_order_at_each_moment(small_model_dir, two_aids) -> None:
    log, _, _ = two_aids
    clip = generate_clip(ClipSpec(frames=3, seed=4))
    tracker = Tracker(small_model_dir)
    assert tracker.aids.names == ("test_first", "test_second")
    tracker.init(clip.frames[0], tuple(clip.boxes[0]))
    assert log == [("test_first", "start"), ("test_second", "start")]
    log.clear()
    result = tracker.update(clip.frames[1])
    assert log == [("test_first", "before_crop"), ("test_second", "before_crop"),
                   ("test_first", "refine"), ("test_second", "refine"),
                   ("test_first", "learn"), ("test_second", "learn")]
    # Both shifts applied to the network's box, in that order (+2 then -0.5 px).
    registry.unregister("test_first")
    registry.unregister("test_second")
    try:
        plain = Tracker(small_model_dir)
        plain.init(clip.frames[0], tuple(clip.boxes[0]))
        network = plain.update(clip.frames[1])
    finally:
        registry.register(two_aids[1], Tally)
        registry.register(two_aids[2], Tally)
    assert result.box[0] == pytest.approx(network.box[0] + 1.5, abs=1e-9)
    state = tracker.states[0].aids["test_second"]
    assert int(state.count) == 1
    np.testing.assert_allclose(state.last[:2], tracker.states[0].center)


def test_an_aid_registered_before_another_runs_before_it(two_aids) -> None:
    log, _, _ = two_aids
    early = registry.register(Recording("test_early", log), Tally, before="test_first")
    try:
        assert registry.aid_names()[-3:] == ("test_early", "test_first", "test_second")
        with pytest.raises(ValueError, match="already registered"):
            registry.register(Recording("test_early", log))
    finally:
        registry.unregister(early.name)


def test_a_registered_aids_state_rides_in_a_snapshot(small_model_dir, two_aids) -> None:
    clip = generate_clip(ClipSpec(frames=5, seed=4))
    tracker = Tracker(small_model_dir)
    tracker.init(clip.frames[0], tuple(clip.boxes[0]))
    tracker.update(clip.frames[1])
    data = tracker.states[0].to_bytes()
    restored = TargetState.from_bytes(data)
    assert int(restored.aids["test_first"].count) == 1
    np.testing.assert_array_equal(restored.aids["test_second"].last,
                                  tracker.states[0].aids["test_second"].last)
    again = Tracker(small_model_dir)
    again.states = [restored]
    assert [again.update(f).box for f in clip.frames[2:]] == [
        tracker.update(f).box for f in clip.frames[2:]]
    # Its own check refuses what it could not have made.
    arrays = snapshot.decode(data)
    arrays["aid:test_first:count"] = np.array(-1)
    with pytest.raises(SnapshotError, match="test_first: count"):
        TargetState.from_bytes(snapshot.encode(arrays))


def test_a_snapshot_of_an_aid_this_runtime_does_not_know_is_refused(small_model_dir,
                                                                   two_aids) -> None:
    clip = generate_clip(ClipSpec(frames=2, seed=4))
    tracker = Tracker(small_model_dir)
    tracker.init(clip.frames[0], tuple(clip.boxes[0]))
    data = tracker.states[0].to_bytes()
    registry.unregister("test_first")
    try:
        with pytest.raises(SnapshotError, match="unknown aid 'test_first'"):
            TargetState.from_bytes(data)
    finally:
        registry.register(two_aids[1], Tally, before="test_second")


def test_a_state_of_an_aid_the_tracker_does_not_run_is_dropped(small_model_dir) -> None:
    clip = generate_clip(ClipSpec(frames=3, seed=4))
    on = Tracker(small_model_dir, constants=ALL_AIDS)
    on.init(clip.frames[0], tuple(clip.boxes[0]))
    assert set(on.states[0].aids) == {"box_refine", "correlation_filter", "target_flow"}
    off = Tracker(small_model_dir)
    states, _ = off.advance(clip.frames[1], on.states)
    assert states[0].aids == {} and states[0].background is None


def test_a_format_3_snapshot_loads_and_tracks_on_as_before(small_model_dir) -> None:
    # Written by the runtime of format 3 (tests/data/target-state-format3.json says how),
    # with the boxes that runtime tracked on the next four frames.
    data = (DATA / "target-state-format3.snap").read_bytes()
    assert data[4] == 3
    expected = json.loads((DATA / "target-state-format3.json").read_text())["boxes_after"]
    state = TargetState.from_bytes(data)
    assert set(state.aids) == {"box_refine", "correlation_filter", "target_flow"}
    assert state.background is not None and state.aids["target_flow"].step is not None
    clip = generate_clip(ClipSpec(frames=10, camera_jitter=1.0, seed=3))
    tracker = Tracker(small_model_dir, constants=ALL_AIDS)
    tracker.states = [state]
    boxes = [tracker.update(f).box for f in clip.frames[6:10]]
    np.testing.assert_allclose(boxes, expected, atol=1e-3)
    # Saved again, it is the current format, and the same state.
    resaved = tracker.states[0].to_bytes()
    assert resaved[4] == snapshot.VERSION == 4
    assert TargetState.from_bytes(resaved).frames == state.frames + 4

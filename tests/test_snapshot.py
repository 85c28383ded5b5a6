"""Target-state snapshots: a round trip restores every array; any damaged, truncated or foreign
bytes raise SnapshotError (a ValueError), never another exception or a different state."""

from __future__ import annotations

import io

import numpy as np
import pytest

from mtt_runtime import snapshot
from mtt_runtime.aids.background import ZoomFrame
from mtt_runtime.aids.box_refine import FirstPatch
from mtt_runtime.aids.target_flow import FlowPatch, FlowTrack
from mtt_runtime.snapshot import MAX_PIXELS
from mtt_runtime.tracker import SnapshotError, TargetState


def _state(seed: int = 0) -> TargetState:
    """A state with the per-target shapes of a quarter-width model (no model needed)."""
    rng = np.random.default_rng(seed)
    f32 = lambda *shape: rng.standard_normal(shape).astype(np.float32)  # noqa: E731
    return TargetState(
        center=np.array([120.5, 80.25]), size=np.array([40.0, 30.0]),
        tensors={"backbone_state1": f32(96, 2), "backbone_state2": f32(96, 2),
                 "template": f32(64, 6, 6), "memory": f32(3, 64), "previous": f32(64, 6, 6),
                 "history": f32(121, 48)},
        frames=7, velocity=np.array([1.5, -2.0]), context=61.5, fill=np.array([1.0, 2.5, 3.0]),
    )


def _same(a: TargetState, b: TargetState, first_frame: bool = True) -> None:
    for name in ("center", "size", "velocity"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert a.frames == b.frames and a.tensors.keys() == b.tensors.keys()
    for name, value in a.tensors.items():
        np.testing.assert_array_equal(value, b.tensors[name])
        assert value.dtype == b.tensors[name].dtype
    if first_frame:
        assert a.context == b.context
        np.testing.assert_array_equal(a.fill, b.fill)


def test_round_trip_restores_every_array() -> None:
    state = _state()
    _same(TargetState.from_bytes(state.to_bytes()), state)


def test_round_trip_restores_the_camera_zooms_frame() -> None:
    gray = np.arange(20, dtype=np.uint8).reshape(4, 5)
    state = _with(background=ZoomFrame(gray, 0.25))
    restored = TargetState.from_bytes(state.to_bytes())
    _same(restored, state)
    assert restored.background is not None and restored.background.factor == 0.25
    np.testing.assert_array_equal(restored.background.gray, gray)
    assert restored.background.gray.dtype == np.uint8
    assert TargetState.from_bytes(_state().to_bytes()).background is None


@pytest.mark.parametrize("shape", [(6, 8, 3), (6, 8)])  # BGR, and grey as older snapshots hold
def test_round_trip_restores_the_first_patch(shape: tuple[int, ...]) -> None:
    patch = np.arange(int(np.prod(shape)), dtype=np.uint8).reshape(shape)
    restored = TargetState.from_bytes(_with(aids={"box_refine": FirstPatch(patch)}).to_bytes())
    restored_patch = restored.aids["box_refine"].patch
    assert restored_patch.dtype == np.uint8
    np.testing.assert_array_equal(restored_patch, patch)
    assert TargetState.from_bytes(_state().to_bytes()).aids == {}


def test_round_trip_restores_the_target_flows_window_and_step() -> None:
    gray = np.arange(30, dtype=np.uint8).reshape(5, 6)
    state = _flow(FlowTrack(FlowPatch(gray, (12, 7)), np.array([-2.5, 0.75]),
                            np.array([118.0, 82.5])))
    flow = TargetState.from_bytes(state.to_bytes()).aids["target_flow"]
    assert flow.patch.origin == (12, 7)
    np.testing.assert_array_equal(flow.patch.gray, gray)
    assert flow.patch.gray.dtype == np.uint8
    np.testing.assert_array_equal(flow.step, [-2.5, 0.75])
    np.testing.assert_array_equal(flow.center, [118.0, 82.5])
    started = TargetState.from_bytes(_flow(FlowTrack(FlowPatch(gray, (0, 0)))).to_bytes())
    flow = started.aids["target_flow"]
    assert flow.step is None and flow.center is None
    assert "target_flow" not in TargetState.from_bytes(_state().to_bytes()).aids


def test_half_of_the_flow_pair_is_refused() -> None:
    arrays = snapshot.decode(_flow(FlowTrack(FlowPatch(np.zeros((4, 5), np.uint8),
                                                       (0, 0)))).to_bytes())
    del arrays["aid:target_flow:origin"]
    with pytest.raises(SnapshotError, match=r"target_flow: missing \['origin'\]"):
        TargetState.from_bytes(snapshot.encode(arrays))


def test_half_of_the_zoom_pair_is_refused() -> None:
    arrays = snapshot.decode(_with(background=ZoomFrame(np.zeros((4, 5), np.uint8),
                                                        0.5)).to_bytes())
    del arrays["background:factor"]
    with pytest.raises(SnapshotError, match=r"background: missing \['factor'\]"):
        TargetState.from_bytes(snapshot.encode(arrays))


def test_every_sampled_bit_flip_is_refused() -> None:
    data = _state().to_bytes()
    rng = np.random.default_rng(1)
    # Header and the first bytes of the payload in full, then a sample of the rest.
    positions = [*range(64), *rng.choice(np.arange(64, len(data)), 400, replace=False)]
    for position in positions:
        for bit in ((0, 7) if position >= 64 else range(8)):
            damaged = bytearray(data)
            damaged[position] ^= 1 << bit
            with pytest.raises(SnapshotError):
                TargetState.from_bytes(bytes(damaged))
    assert TargetState.from_bytes(data).frames == 7  # the sample damaged copies only


def test_every_sampled_truncation_is_refused() -> None:
    data = _state().to_bytes()
    rng = np.random.default_rng(2)
    for length in [0, 1, 4, 5, 36, 37, 38, 100, len(data) - 1,
                   *rng.integers(38, len(data), 60)]:
        with pytest.raises(SnapshotError):
            TargetState.from_bytes(data[:length])


@pytest.mark.parametrize(
    "data", [b"", b"not a snapshot", b"PK\x03\x04garbage", b"MTTS\x09" + bytes(40)]
)
def test_foreign_bytes_are_refused(data: bytes) -> None:
    with pytest.raises(SnapshotError):
        TargetState.from_bytes(data)


_PATCH = FlowPatch(np.zeros((4, 5), np.uint8), (0, 0))


def _patch(patch: np.ndarray) -> dict:
    return {"aids": {"box_refine": FirstPatch(patch)}}


def _track(track: FlowTrack) -> dict:
    return {"aids": {"target_flow": track}}


def _flow(track: FlowTrack) -> TargetState:
    return _with(aids={"target_flow": track})


def _with(**changes) -> TargetState:
    state = _state()
    for name, value in changes.items():
        if name in state.tensors:
            state.tensors[name] = value
        else:
            setattr(state, name, value)
    return state


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"template": np.full((64, 6, 6), np.nan, np.float32)}, "template is not finite"),
        ({"velocity": np.array([1e300, 0.0])}, "velocity"),
        ({"center": np.array([MAX_PIXELS * 2, 0.0])}, "center"),
        ({"size": np.array([0.0, 30.0])}, "size"),
        ({"history": np.zeros((0, 48), np.float32)}, "empty tensors"),
        ({"memory": np.float32(1.0)}, "empty tensors"),
        ({"tensors": {}}, "no state tensors"),
        ({"context": -1.0}, "context"),
        ({"fill": np.zeros(2)}, "fill"),
        ({"frames": -1}, "frames"),
        ({"background": ZoomFrame(np.zeros((4, 5), np.float32), 0.5)}, "background: gray"),
        ({"background": ZoomFrame(np.zeros((4, 5), np.uint8), 0.0)}, "background: factor"),
        ({"background": ZoomFrame(np.zeros((4, 5), np.uint8), 1.5)}, "background: factor"),
        ({"background": ZoomFrame(np.zeros((4, 400), np.uint8), 1.0)}, "background: gray"),
        (_patch(np.zeros((4, 5), np.float32)), "box_refine: patch"),
        (_patch(np.zeros((4, 5, 4), np.uint8)), "box_refine: patch"),
        (_patch(np.zeros((4, 5, 3, 1), np.uint8)), "box_refine: patch"),
        (_patch(np.zeros((0, 5, 3), np.uint8)), "box_refine: patch"),
        (_patch(np.zeros((4, 200), np.uint8)), "box_refine: patch"),
        (_patch(np.zeros((4, 200, 3), np.uint8)), "box_refine: patch"),
        (_track(FlowTrack(FlowPatch(np.zeros((4, 5), np.float32), (0, 0)))), "target_flow: gray"),
        (_track(FlowTrack(FlowPatch(np.zeros((0, 5), np.uint8), (0, 0)))), "target_flow: gray"),
        (_track(FlowTrack(FlowPatch(np.zeros((4, 5), np.uint8), (-1, 0)))), "target_flow: origin"),
        (_track(FlowTrack(_PATCH, np.array([np.nan, 0.0]))), "target_flow: step"),
        (_track(FlowTrack(_PATCH, np.zeros(3))), "target_flow: step"),
        (_track(FlowTrack(_PATCH, None, np.array([MAX_PIXELS * 2, 0.0]))), "target_flow: center"),
    ],
)
def test_intact_bytes_of_an_impossible_state_are_refused(changes: dict, problem: str) -> None:
    with pytest.raises(SnapshotError, match=problem):
        TargetState.from_bytes(_with(**changes).to_bytes())


def _format1(state: TargetState, drop: tuple[str, ...] = ()) -> bytes:
    """MT-Track's state as format 1 stored it: tensors by role, backbone by index."""
    t = state.tensors
    arrays = {"format": np.array("mtt-target-state-1"), "center": state.center,
              "size": state.size, "template": t["template"], "memory": t["memory"],
              "previous": t["previous"], "history": t["history"],
              "frames": np.array(state.frames), "velocity": state.velocity,
              "backbone0": t["backbone_state1"], "backbone1": t["backbone_state2"]}
    buffer = io.BytesIO()
    np.savez(buffer, **{k: v for k, v in arrays.items() if k not in drop})
    return buffer.getvalue()


def test_format_1_snapshots_still_load_with_the_same_checks() -> None:
    state = _state()
    old = TargetState.from_bytes(_format1(state))
    _same(old, state, first_frame=False)
    assert old.context == 0.0 and old.fill is None  # unknown there; MT-Track never reads them
    # From before the motion lead: no velocity, a target at rest.
    resting = TargetState.from_bytes(_format1(state, drop=("velocity",)))
    assert resting.velocity.shape == (2,) and not resting.velocity.any()
    with pytest.raises(SnapshotError, match="velocity"):
        TargetState.from_bytes(_format1(_with(velocity=np.array([np.nan, 0.0]))))
    with pytest.raises(SnapshotError):
        TargetState.from_bytes(_format1(state)[:-20])

"""Target-state snapshots: a round trip restores every array; any damaged, truncated or foreign
bytes raise SnapshotError (a ValueError), never another exception or a different state."""

from __future__ import annotations

import io

import numpy as np
import pytest

from mtt_runtime.snapshot import MAX_PIXELS
from mtt_runtime.tracker import SnapshotError, TargetState


def _state(seed: int = 0) -> TargetState:
    """A state with the per-target shapes of a quarter-width model (no model needed)."""
    rng = np.random.default_rng(seed)
    f32 = lambda *shape: rng.standard_normal(shape).astype(np.float32)  # noqa: E731
    return TargetState(
        center=np.array([120.5, 80.25]), size=np.array([40.0, 30.0]),
        backbone=(f32(96, 2), f32(96, 2)), template=f32(64, 6, 6), memory=f32(3, 64),
        previous=f32(64, 6, 6), history=f32(121, 48), frames=7, velocity=np.array([1.5, -2.0]),
    )


def _same(a: TargetState, b: TargetState) -> None:
    for name in ("center", "size", "template", "memory", "previous", "history", "velocity"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert len(a.backbone) == len(b.backbone) and a.frames == b.frames
    for x, y in zip(a.backbone, b.backbone, strict=True):
        np.testing.assert_array_equal(x, y)


def test_round_trip_restores_every_array() -> None:
    state = _state()
    _same(TargetState.from_bytes(state.to_bytes()), state)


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


def _with(**changes) -> TargetState:
    state = _state()
    for name, value in changes.items():
        setattr(state, name, value)
    return state


@pytest.mark.parametrize(
    ("changes", "problem"),
    [
        ({"template": np.full((64, 6, 6), np.nan, np.float32)}, "template is not finite"),
        ({"velocity": np.array([1e300, 0.0])}, "velocity"),
        ({"center": np.array([MAX_PIXELS * 2, 0.0])}, "center"),
        ({"size": np.array([0.0, 30.0])}, "size"),
        ({"previous": np.zeros((64, 5, 5), np.float32)}, "previous"),
        ({"memory": np.zeros((3, 32), np.float32)}, "memory"),
        ({"history": np.zeros(121, np.float32)}, "history"),
        ({"backbone": ()}, "backbone"),
        ({"frames": -1}, "frames"),
    ],
)
def test_intact_bytes_of_an_impossible_state_are_refused(changes: dict, problem: str) -> None:
    with pytest.raises(SnapshotError, match=problem):
        TargetState.from_bytes(_with(**changes).to_bytes())


def _format1(state: TargetState, drop: tuple[str, ...] = ()) -> bytes:
    arrays = {"format": np.array("mtt-target-state-1"), "center": state.center,
              "size": state.size, "template": state.template, "memory": state.memory,
              "previous": state.previous, "history": state.history,
              "frames": np.array(state.frames), "velocity": state.velocity,
              **{f"backbone{i}": b for i, b in enumerate(state.backbone)}}
    buffer = io.BytesIO()
    np.savez(buffer, **{k: v for k, v in arrays.items() if k not in drop})
    return buffer.getvalue()


def test_format_1_snapshots_still_load_with_the_same_checks() -> None:
    state = _state()
    _same(TargetState.from_bytes(_format1(state)), state)
    # From before the motion lead: no velocity, a target at rest.
    resting = TargetState.from_bytes(_format1(state, drop=("velocity",)))
    assert resting.velocity.shape == (2,) and not resting.velocity.any()
    with pytest.raises(SnapshotError, match="velocity"):
        TargetState.from_bytes(_format1(_with(velocity=np.array([np.nan, 0.0]))))
    with pytest.raises(SnapshotError):
        TargetState.from_bytes(_format1(state)[:-20])

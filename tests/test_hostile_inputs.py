"""What an app's habits and odd frames do to the tracker: frames scaled to 0..1, featureless
frames, every target dropped, a single-target call on a batch, a snapshot of another model."""

from __future__ import annotations

import numpy as np
import pytest

from mtt_runtime.synthetic.clips import ClipSpec, generate_clip
from mtt_runtime.tracker import TargetState, Tracker

BOX = (100.0, 80.0, 40.0, 30.0)


@pytest.fixture(scope="module")
def clip():
    return generate_clip(ClipSpec(frames=4, seed=21))


@pytest.fixture(scope="module")
def other_small_model_dir(tmp_path_factory):
    """A second quarter-width export, of other random weights: the same tensor shapes."""
    pytest.importorskip("torch")
    from mtt_export.config import ModelConfig
    from mtt_export.export import export_model
    from mtt_export.random_init import seeded_random_model

    out = tmp_path_factory.mktemp("export") / "other_small"
    export_model(seeded_random_model(seed=2, config=ModelConfig.scaled(0.25)), out)
    return out


def test_a_frame_scaled_to_0_1_is_refused_in_one_line(small_model_dir, clip) -> None:
    tracker = Tracker(small_model_dir)
    scaled = clip.frames[0].astype(np.float32) / 255.0
    with pytest.raises(ValueError, match=r"values in 0\.\.1: the tracker reads 0\.\.255"):
        tracker.init(scaled, tuple(clip.boxes[0]))
    tracker.init(clip.frames[0], tuple(clip.boxes[0]))
    with pytest.raises(ValueError, match="multiply by 255"):
        tracker.update(clip.frames[1].astype(np.float64) / 255.0)
    # The same frame in 0..255 as floats tracks as its uint8 twin.
    twin = Tracker(small_model_dir)
    twin.init(clip.frames[0], tuple(clip.boxes[0]))
    as_float = tracker.update(clip.frames[1].astype(np.float32)).box
    assert as_float == pytest.approx(twin.update(clip.frames[1]).box, abs=1e-3)


@pytest.mark.parametrize("level", [0, 255, 128])
def test_on_featureless_frames_the_box_stays(small_model_dir, clip, level: int) -> None:
    tracker = Tracker(small_model_dir)
    tracker.init(clip.frames[0], BOX)
    flat = np.full_like(clip.frames[0], level)
    results = [tracker.update(flat) for _ in range(30)]
    np.testing.assert_allclose([r.box for r in results], [BOX] * 30, atol=1e-9)
    assert all(r.confidence == 0.0 and not r.memory_updated for r in results)


def test_featureless_frames_lose_the_target_under_the_presence_rule(small_model_dir,
                                                                   clip) -> None:
    tracker = Tracker(small_model_dir, constants={"presence": 1})
    tracker.init(clip.frames[0], BOX)
    flat = np.zeros_like(clip.frames[0])
    flags = [tracker.update(flat).present for _ in range(8)]
    assert not flags[-1]


def test_advancing_no_targets_returns_nothing(small_model_dir, clip) -> None:
    assert Tracker(small_model_dir).advance(clip.frames[1], []) == ([], [])


def test_update_after_init_many_names_update_many(small_model_dir, clip) -> None:
    tracker = Tracker(small_model_dir)
    tracker.init_many(clip.frames[0], [BOX, (200.0, 100.0, 30.0, 30.0)])
    with pytest.raises(RuntimeError, match=r"holds 2 targets \(init_many\): use update_many"):
        tracker.update(clip.frames[1])


def test_a_snapshot_of_another_model_of_the_same_shapes_is_refused(
        small_model_dir, other_small_model_dir, clip) -> None:
    tracker = Tracker(small_model_dir)
    tracker.init(clip.frames[0], BOX)
    data = tracker.states[0].to_bytes()
    restored = TargetState.from_bytes(data)
    assert restored.model == tracker.model_id != Tracker(other_small_model_dir).model_id
    other = Tracker(other_small_model_dir)
    with pytest.raises(ValueError, match="belongs to another model"):
        other.advance(clip.frames[1], [restored])
    # Its own model takes it.
    again = Tracker(small_model_dir)
    assert again.advance(clip.frames[1], [restored])[1][0].box == tracker.update(
        clip.frames[1]).box

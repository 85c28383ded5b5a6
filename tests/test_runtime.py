"""The torch-free runtime: no torch, parity with the PyTorch reference, state, batching, threads."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import threading
from dataclasses import replace
from pathlib import Path
from typing import NamedTuple

import numpy as np
import pytest
from torchless import run_without_torch

from mtt_runtime.crop import channel_mean, crop, crop_sides, search_side
from mtt_runtime.engines.onnx_engine import OnnxEngine
from mtt_runtime.errors import InputError, ModelError
from mtt_runtime.frontends.video import check_box_in_frame
from mtt_runtime.heads import decode_heads, select_box
from mtt_runtime.manifest import sha256_of
from mtt_runtime.synthetic.clips import write_video
from mtt_runtime.tracker import TargetState, Tracker

BIN = Path(sys.executable).parent
# Above the median confidence of the quarter-width random model on the parity clip, so the
# memory update fires on some frames and not on others (both paths are compared).
PARITY_TAU = 0.27
# The random model's box moves by a few pixels on a few frames and coasts on the rest, so at
# this ratio the search side is widened on some frames of the parity clip and not on others.
WIDE_PER_STEP = 50.0


def test_runtime_runs_end_to_end_where_torch_cannot_be_imported(small_model_dir, tmp_path):
    result = run_without_torch(f"""
        import sys
        try:
            import torch  # noqa
            raise SystemExit("torch imported")
        except ImportError:
            pass
        from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_video
        from mtt_runtime.tracker import Tracker
        from mtt_runtime.frontends.run_cli import run_main

        clip = generate_clip(ClipSpec(frames=8, seed=3))
        tracker = Tracker({str(small_model_dir)!r})
        tracker.init(clip.frames[0], tuple(clip.boxes[0]))
        results = [tracker.update(f) for f in clip.frames[1:]]
        assert len(results) == 7
        video = write_video(clip, {str(tmp_path / 'clip.mp4')!r})
        x, y, w, h = clip.boxes[0]
        try:
            run_main([str(video), "--init", f"{{x}},{{y}},{{w}},{{h}}", "--model",
                      {str(small_model_dir)!r}, "--output", {str(tmp_path / 'boxes.txt')!r},
                      "--quiet"])
        except SystemExit as exit:
            assert exit.code in (0, None), exit.code
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
    assert len((tmp_path / "boxes.txt").read_text().splitlines()) == 8


def _corner_diff(a, b) -> float:
    return max(abs(a[0] - b[0]), abs(a[1] - b[1]),
               abs(a[0] + a[2] - b[0] - b[2]), abs(a[1] + a[3] - b[1] - b[3]))


@pytest.mark.parametrize("motion, per_step", [(0.0, 0.0), (0.5, 0.0), (0.5, WIDE_PER_STEP)])
def test_runtime_matches_the_reference_on_every_frame(small_model, small_model_dir, parity_clip,
                                                      motion: float, per_step: float):
    from mtt_export.reference import reference_tracker

    runtime = Tracker(small_model_dir, tau=PARITY_TAU)
    reference = reference_tracker(small_model, tau=PARITY_TAU)
    for tracker in (runtime, reference):
        tracker.constants = tracker.constants.replace(motion_lead=motion,
                                                      search_per_step=per_step)
    box = tuple(parity_clip.boxes[0])
    runtime.init(parity_clip.frames[0], box)
    reference.init(parity_clip.frames[0], box)
    updates = []
    for frame in parity_clip.frames[1:]:
        got, want = runtime.update(frame), reference.update(frame)
        assert _corner_diff(got.box, want.box) < 0.5
        assert abs(got.confidence - want.confidence) < 1e-4
        assert got.memory_updated == want.memory_updated
        updates.append(got.memory_updated)
    assert 0 < sum(updates) < len(updates)  # both branches of the tau rule were exercised
    first, last = parity_clip.boxes[0], runtime.states[0]
    assert np.abs(last.center - (first[:2] + first[2:] / 2)).max() > 20  # the box did move


def test_mtt_verify_reports_parity_on_a_video(small_checkpoint, small_model_dir, parity_clip,
                                              tmp_path):
    video = write_video(parity_clip, tmp_path / "clip.mp4")
    x, y, w, h = parity_clip.boxes[0]
    result = subprocess.run(
        [str(BIN / "mtt-verify"), str(small_checkpoint), str(small_model_dir), str(video),
         "--init", f"{x},{y},{w},{h}", "--frames", "200", "--tau", str(PARITY_TAU)],
        capture_output=True, text=True, timeout=600,
    )
    assert result.returncode == 0, result.stderr
    report = json.loads(result.stdout.strip().splitlines()[-1])
    assert report["frames"] == 200
    assert report["max_box_diff_px"] < 0.5
    assert set(report["graphs"]) >= {"template_embed", "temporal_correlation",
                                     "mutual_transformer"}
    assert all(g["max_rel_diff"] <= 1e-4 for g in report["graphs"].values())


def test_snapshot_and_restore_continue_bit_identically(small_model_dir, parity_clip):
    frames = parity_clip.frames[:24]
    tracker = Tracker(small_model_dir, tau=PARITY_TAU)
    # With a motion lead the next crop depends on the last step too, so it must be restored.
    led = tracker.constants.replace(motion_lead=0.5)
    tracker.constants = led
    tracker.init(frames[0], tuple(parity_clip.boxes[0]))
    for frame in frames[1:12]:
        tracker.update(frame)
    snapshot = tracker.states[0].to_bytes()
    copy = tracker.states[0].copy()
    straight = [tracker.update(f) for f in frames[12:]]

    for state in (TargetState.from_bytes(snapshot), copy):
        restored = Tracker(small_model_dir, tau=PARITY_TAU)
        restored.constants = led
        restored.states = [state]
        again = [restored.update(f) for f in frames[12:]]
        assert [r.box for r in again] == [r.box for r in straight]
        assert [r.confidence for r in again] == [r.confidence for r in straight]
        assert [r.memory_updated for r in again] == [r.memory_updated for r in straight]


def test_a_state_that_does_not_fit_the_model_is_refused_in_one_line(small_model_dir,
                                                                    parity_clip) -> None:
    tracker = Tracker(small_model_dir)
    frames = parity_clip.frames
    tracker.init(frames[0], tuple(parity_clip.boxes[0]))
    state = tracker.states[0]
    memory = state.tensors["memory"]
    narrow = replace(state, tensors={**state.tensors, "memory": memory[:, :8].copy()})
    # A snapshot carries no model: its bytes restore, and the model refuses it at its frame.
    restored = TargetState.from_bytes(narrow.to_bytes())
    for bad in (narrow, restored):
        with pytest.raises(ValueError, match=r"memory is float32 \(3, 8\), the model's is"):
            tracker.advance(frames[1], [bad])
    wide = replace(state, tensors={**state.tensors, "memory": memory.astype(np.float64)})
    with pytest.raises(ValueError, match="memory is float64"):
        tracker.advance(frames[1], [wide])
    fewer = replace(state, tensors={k: v for k, v in state.tensors.items() if k != "history"})
    with pytest.raises(ValueError, match="the model's state is .*history"):
        tracker.advance(frames[1], [state, fewer])
    assert tracker.advance(frames[1], [state])[1][0].box  # the state itself still fits


class _Heads(NamedTuple):
    cls: np.ndarray
    quality: np.ndarray
    loc: np.ndarray


class _RecordingEngine(OnnxEngine):
    """The real engine, keeping the last search crops it was given and the heads it gave."""

    def run(self, graph, feeds):
        out = super().run(graph, feeds)
        if graph == "temporal_correlation":
            self.last_search = feeds["search_crop"].copy()
        if graph == "mutual_transformer":
            self.last_heads = _Heads(out["cls"], out["quality"], out["loc"])
        return out


def test_the_search_crop_leads_the_target_by_motion_times_its_last_step(small_model_dir,
                                                                       parity_clip) -> None:
    engine = _RecordingEngine(small_model_dir)
    tracker = Tracker(engine)
    c = tracker.constants = tracker.constants.replace(motion_lead=0.5)
    tracker.init(parity_clip.frames[0], tuple(parity_clip.boxes[0]))
    before = tracker.states[0].copy()
    assert not before.velocity.any()  # no step yet: the first crop is at the init centre
    for frame in parity_clip.frames[1:8]:
        tracker.update(frame)
        after = tracker.states[0]
        _, s_x, scale = crop_sides(float(before.size[0]), float(before.size[1]), c)
        lead = before.center + 0.5 * before.velocity
        want = crop(frame, (lead[0], lead[1]), s_x, c.search_size, channel_mean(frame))
        np.testing.assert_array_equal(engine.last_search[0], want)
        # The selected offset is measured in that crop, so it moves the target from the lead.
        h = engine.last_heads
        score, boxes = decode_heads(h.cls, h.quality, h.loc, c)
        sel = select_box(score[0], boxes[0], (before.size[0], before.size[1]), scale,
                         tracker.window, c)
        np.testing.assert_allclose(after.center, lead + np.array([sel.dx, sel.dy]) / scale)
        np.testing.assert_allclose(after.velocity, after.center - before.center)
        before = after.copy()
    assert np.abs(before.velocity).max() > 0.5  # it moved, so the lead was not zero


def test_the_search_side_widens_to_search_per_step_times_the_last_step(small_model_dir,
                                                                       parity_clip) -> None:
    engine = _RecordingEngine(small_model_dir)
    tracker = Tracker(engine, tau=PARITY_TAU)
    c = tracker.constants = tracker.constants.replace(motion_lead=0.5,
                                                      search_per_step=WIDE_PER_STEP)
    tracker.init(parity_clip.frames[0], tuple(parity_clip.boxes[0]))
    before = tracker.states[0].copy()
    kinds = {"spec": 0, "widened": 0, "bounded": 0}
    updates_at_spec_side = 0
    frames = parity_clip.frames[1:40]
    for frame in frames:
        result = tracker.update(frame)
        after = tracker.states[0]
        _, spec_side, _ = crop_sides(float(before.size[0]), float(before.size[1]), c)
        wanted = WIDE_PER_STEP * float(np.hypot(*before.velocity))
        side = min(max(spec_side, wanted), c.max_search_widening * spec_side)
        kind = "spec" if side == spec_side else "widened" if side == wanted else "bounded"
        kinds[kind] += 1
        lead = before.center + 0.5 * before.velocity
        want = crop(frame, (lead[0], lead[1]), side, c.search_size, channel_mean(frame))
        np.testing.assert_array_equal(engine.last_search[0], want)
        # Offsets and sizes come back at the widened crop's scale, not the template's.
        scale = c.search_size / side
        h = engine.last_heads
        score, boxes = decode_heads(h.cls, h.quality, h.loc, c)
        sel = select_box(score[0], boxes[0], (before.size[0], before.size[1]), scale,
                         tracker.window, c)
        np.testing.assert_allclose(after.center, lead + np.array([sel.dx, sel.dy]) / scale)
        want_w = (1 - sel.lr) * before.size[0] + sel.lr * sel.w / scale
        np.testing.assert_allclose(after.size[0], max(c.min_size, want_w))
        # A widened crop shows the target at another scale than T_0: it never updates memory.
        if kind == "spec":
            updates_at_spec_side += result.memory_updated
        else:
            assert not result.memory_updated
        before = after.copy()
    assert all(kinds.values()), kinds  # the spec's side, a widened one and a bounded one
    assert updates_at_spec_side > 0  # so the tau rule did fire where the side was the spec's


def test_search_side_is_the_specs_until_the_step_asks_for_more() -> None:
    from mtt_runtime.constants import TrackingConstants

    c = TrackingConstants(search_per_step=4.0)
    _, spec_side, spec_scale = crop_sides(16.0, 12.0, c)
    assert search_side(16.0, 12.0, 0.0, c) == (spec_side, spec_scale, False)
    assert search_side(16.0, 12.0, spec_side / 4 - 1, c) == (spec_side, spec_scale, False)
    # A 16x12 target moving 30 px a frame: its 63 px side becomes 120 px.
    assert search_side(16.0, 12.0, 30.0, c) == (120.0, c.search_size / 120.0, True)
    # One wild jump (a switch to a distractor, a clip at the frame edge) is bounded.
    assert search_side(16.0, 12.0, 1e4, c)[0] == pytest.approx(2.0 * spec_side)
    wider = c.replace(max_search_widening=3.0)
    assert search_side(16.0, 12.0, 1e4, wider)[0] == pytest.approx(3.0 * spec_side)
    off = TrackingConstants()  # 0: the spec's side whatever the step
    assert search_side(16.0, 12.0, 1e4, off) == (spec_side, spec_scale, False)


@pytest.mark.parametrize("name, value", [("motion_lead", 0.5), ("search_per_step", 4.0),
                                         ("max_search_widening", 3.0), ("camera_zoom", 1),
                                         ("box_refine", 1), ("correlation_filter", 1)])
def test_a_manifest_names_a_newer_constant_only_when_it_is_used(small_model_dir, name: str,
                                                                 value: float) -> None:
    # Left out at its default, an export still loads in a runtime that predates the constant.
    from mtt_runtime.constants import TrackingConstants

    plain = Tracker(small_model_dir).constants
    assert name not in plain.to_dict()
    used = plain.replace(**{name: value})
    assert used.to_dict()[name] == value
    assert TrackingConstants.from_dict(used.to_dict()) == used
    assert TrackingConstants.from_dict(plain.to_dict()) == plain


def _three_boxes(clip):
    b = clip.boxes[0]
    d = clip.distractor_boxes[0]
    return [tuple(b), tuple(d), (40.0, 50.0, 30.0, 60.0)]


@pytest.mark.parametrize("motion, per_step", [(0.0, 0.0), (0.5, 0.0), (0.5, WIDE_PER_STEP)])
def test_three_targets_batched_equal_three_single_runs(small_model_dir, parity_clip,
                                                       motion: float, per_step: float):
    frames = parity_clip.frames[:15]
    boxes = _three_boxes(parity_clip)
    tracker = Tracker(small_model_dir, tau=PARITY_TAU)
    # With a lead (and a widened side), each target's crop also depends on its own last step,
    # so each has its own crop scale in the batch: nothing may mix.
    tracker.constants = tracker.constants.replace(motion_lead=motion, search_per_step=per_step)
    tracker.init_many(frames[0], boxes)
    batched, mixed = [], 0
    for frame in frames[1:]:
        sides = [search_side(float(s.size[0]), float(s.size[1]), s.step_length,
                             tracker.constants) for s in tracker.states]
        mixed += len({widened for _, _, widened in sides}) == 2
        batched.append(tracker.update_many(frame))
    if per_step:  # some frame batched a widened crop beside one at the spec's side
        assert mixed > 0
    for k, box in enumerate(boxes):
        single = Tracker(small_model_dir, tau=PARITY_TAU)
        single.constants = tracker.constants
        single.init(frames[0], box)
        for t, frame in enumerate(frames[1:]):
            r = single.update(frame)
            assert _corner_diff(r.box, batched[t][k].box) < 1e-3
            assert abs(r.confidence - batched[t][k].confidence) < 1e-5
            assert r.memory_updated == batched[t][k].memory_updated


def test_threads_give_the_same_boxes_as_sequential_use(small_model_dir, parity_clip):
    frames = parity_clip.frames[:12]
    boxes = _three_boxes(parity_clip)
    tracker = Tracker(small_model_dir, tau=PARITY_TAU, threads=1)

    def run(box):
        states = tracker.start(frames[0], [box])
        out = []
        for frame in frames[1:]:
            states, results = tracker.advance(frame, states)
            out.append(results[0].box)
        return out

    sequential = [run(b) for b in boxes]
    threaded: dict[int, list] = {}
    workers = [threading.Thread(target=lambda k=k: threaded.__setitem__(k, run(boxes[k])))
               for k in range(3)]
    for w in workers:
        w.start()
    for w in workers:
        w.join()
    assert [threaded[k] for k in range(3)] == sequential


@pytest.mark.parametrize("motion, per_step", [(0.0, 0.0), (0.5, 4.0)])
def test_a_target_outside_the_frame_or_tiny_stays_finite(small_model_dir, parity_clip,
                                                         motion: float, per_step: float):
    frames = parity_clip.frames[:6]
    tracker = Tracker(small_model_dir)
    # With the demo's lead and widening, the clip back into the frame is a step of hundreds of
    # pixels, so the next crop is cut far ahead and as wide as the bound allows.
    c = tracker.constants = tracker.constants.replace(motion_lead=motion,
                                                      search_per_step=per_step)
    h, w = frames[0].shape[:2]
    # A 2x2 px box at the corner, then moved far outside the frame.
    tracker.init(frames[0], (w - 2.0, h - 2.0, 2.0, 2.0))
    tracker.states[0].center[:] = (w + 500.0, -300.0)
    for k, frame in enumerate(frames[1:]):
        s = tracker.states[0]
        _, _, widened = search_side(float(s.size[0]), float(s.size[1]), s.step_length, c)
        if per_step and k == 1:
            assert widened  # the clip back into the frame was a long step
        r = tracker.update(frame)
        assert np.isfinite(r.box).all() and np.isfinite(r.confidence)
        assert r.box[2] >= 10 and r.box[3] >= 10  # clipped to min_size


def _bad_frames() -> list[tuple[object, str]]:
    nan = np.full((48, 64, 3), 100.0, np.float32)
    nan[5, 7, 1] = np.nan
    inf = np.full((48, 64, 3), 100.0, np.float64)
    inf[0, 0, 0] = np.inf
    return [
        (np.zeros((48, 64, 3), np.uint16), "uint16"),
        (np.zeros((48, 64, 3), bool), "bool"),
        (np.zeros((48, 64, 3), object), "object"),
        (np.zeros((48, 64, 3), np.float16), "float16"),
        (None, "NoneType"),
        ([[[0, 0, 0]]], "list"),
        (np.zeros((0, 0, 3), np.uint8), r"\(0, 0, 3\)"),
        (np.zeros((48, 64), np.uint8), r"\(48, 64\)"),
        (np.zeros((48, 64, 4), np.uint8), r"\(48, 64, 4\)"),
        (nan, "NaN or infinite"),
        (inf, "NaN or infinite"),
    ]


def test_init_and_update_refuse_frames_they_cannot_read(small_model_dir) -> None:
    tracker = Tracker(small_model_dir)
    good = np.full((48, 64, 3), 120, np.uint8)
    box = (20.0, 14.0, 16.0, 12.0)
    for frame, problem in _bad_frames():
        with pytest.raises(ValueError, match=problem):
            tracker.init(frame, box)  # type: ignore[arg-type]
        tracker.init(good, box)
        with pytest.raises(ValueError, match=problem):
            tracker.update(frame)  # type: ignore[arg-type]
    # What it reads: uint8, and float32/float64 in 0..255, the same boxes from each.
    boxes = []
    for dtype in (np.uint8, np.float32, np.float64):
        tracker.init(good.astype(dtype), box)
        boxes.append(tracker.update(good.astype(dtype)).box)
    assert boxes[1] == pytest.approx(boxes[0], abs=1e-3)
    assert boxes[2] == pytest.approx(boxes[0], abs=1e-3)


@pytest.mark.parametrize(
    ("box", "problem"),
    [
        ((100.0, 10.0, 16.0, 12.0), "outside the 64x48 frame"),
        ((-30.0, 10.0, 16.0, 12.0), "outside the 64x48 frame"),
        ((20.0, 14.0, -16.0, 12.0), "positive width"),
        ((20.0, 14.0, 16.0, float("nan")), "finite"),
        ((10.0, 10.0, 1e308, 1e308), "times the size"),
        ((10.0, 10.0, 1e154, 1e154), "times the size"),
        ((0.0, 0.0, 640.0, 30.0), "more than 2 times the size"),  # ten times the frame's width
        ((10.0, 10.0, 1e-300, 1e-300), "at least 1 pixel"),
        ((10.0, 10.0, 5e-324, 5e-324), "at least 1 pixel"),
    ],
)
def test_init_refuses_boxes_mtt_run_refuses(small_model_dir, box, problem: str) -> None:
    frame = np.full((48, 64, 3), 120, np.uint8)
    with pytest.raises(ValueError, match=problem):
        Tracker(small_model_dir).init(frame, box)
    with pytest.raises(InputError, match=problem):  # the CLI's check is the same rule
        check_box_in_frame(box, frame.shape)


def _edited_model(source: Path, folder: Path, edit) -> Path:
    shutil.copytree(source, folder)
    manifest = json.loads((folder / "manifest.json").read_text())
    edit(folder, manifest)
    for graph in manifest["graphs"].values():  # hashes that fit the files as they are now
        graph["sha256"] = sha256_of(folder / graph["file"])
    (folder / "manifest.json").write_text(json.dumps(manifest))
    return folder


def _swap_files(folder: Path, manifest: dict) -> None:
    a, b = folder / "template_embed.onnx", folder / "mutual_transformer.onnx"
    a.rename(folder / "swap.onnx")
    b.rename(a)
    (folder / "swap.onnx").rename(b)


def _resize_input(folder: Path, manifest: dict) -> None:
    manifest["graphs"]["template_embed"]["inputs"][0]["shape"][2] = 255


def _drop_axis(folder: Path, manifest: dict) -> None:
    manifest["graphs"]["mutual_transformer"]["outputs"][0]["shape"].pop()


@pytest.mark.parametrize(
    ("edit", "problem"),
    [
        (_swap_files, "template_embed.onnx: graph inputs correlation_map, history are not the "
                      "manifest's search_crop, template_crop"),
        (_resize_input, r"input template_crop is tensor\(float\) \['N', 3, 127, 127\], the "
                        r"manifest says float32 \['N', 3, 255, 127\]"),
        (_drop_axis, "output cls is"),
    ],
)
def test_graphs_that_do_not_fit_the_manifest_are_a_model_error(small_model_dir, tmp_path,
                                                               edit, problem: str) -> None:
    folder = _edited_model(small_model_dir, tmp_path / "model", edit)
    with pytest.raises(ModelError, match=problem) as info:
        Tracker(folder)
    assert "\n" not in str(info.value)


def test_update_before_init_is_a_clear_error(small_model_dir) -> None:
    with pytest.raises(RuntimeError, match="init"):
        Tracker(small_model_dir).update(np.zeros((50, 50, 3), np.uint8))


def test_the_memory_changes_exactly_when_the_confidence_beats_tau(small_model_dir, parity_clip):
    tracker = Tracker(small_model_dir, tau=PARITY_TAU)
    tracker.init(parity_clip.frames[0], tuple(parity_clip.boxes[0]))
    start = tracker.states[0].tensors
    # The spec's start: three copies of the centre window's descriptor; T_prev = that window.
    assert np.array_equal(start["memory"], np.repeat(start["memory"][:1], 3, axis=0))
    assert np.allclose(start["previous"].mean(axis=(1, 2)), start["memory"][0], atol=1e-5)
    seen = set()
    for frame in parity_clip.frames[1:40]:
        before = tracker.states[0].tensors
        result = tracker.update(frame)
        after = tracker.states[0].tensors
        assert result.memory_updated == (result.confidence > PARITY_TAU)
        seen.add(result.memory_updated)
        if result.memory_updated:
            assert np.array_equal(after["memory"][:-1], before["memory"][1:])  # the oldest popped
            # The pushed descriptor is the mean of the new T_prev (the region of interest).
            assert np.allclose(after["memory"][-1], after["previous"].mean(axis=(1, 2)),
                               atol=1e-5)
            assert not np.array_equal(after["previous"], before["previous"])
        else:
            assert np.array_equal(after["memory"], before["memory"])
            assert np.array_equal(after["previous"], before["previous"])
    assert seen == {True, False}


def test_memory_update_off_keeps_the_first_frames_memory(small_model_dir, parity_clip) -> None:
    # tau far below any confidence: with the rule on every frame would update.
    tracker = Tracker(small_model_dir, tau=-1e6, memory_update=False)
    tracker.init(parity_clip.frames[0], tuple(parity_clip.boxes[0]))
    start = tracker.states[0]
    for frame in parity_clip.frames[1:6]:
        assert not tracker.update(frame).memory_updated
    assert np.array_equal(tracker.states[0].tensors["memory"], start.tensors["memory"])
    assert np.array_equal(tracker.states[0].tensors["previous"], start.tensors["previous"])
    on = Tracker(small_model_dir, tau=-1e6)
    on.init(parity_clip.frames[0], tuple(parity_clip.boxes[0]))
    assert all(on.update(frame).memory_updated for frame in parity_clip.frames[1:6])

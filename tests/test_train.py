"""The training loop: labels and losses behave, and the full-size network trains a step."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

from mtt_export.model import tracking_constants
from mtt_export.train import learning_rate, tracking_losses
from mtt_export.train_data import TRAIN_SEEDS, SequencePool, TrainConfig, sample_batch
from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.suite import SUITES


def test_learning_rate_decays_in_log_space() -> None:
    cfg = TrainConfig(steps=101, lr_start=1e-2, lr_end=1e-4)
    assert abs(learning_rate(cfg, 0) - 1e-2) < 1e-15
    assert abs(learning_rate(cfg, 50) - 1e-3) < 1e-12  # the geometric midpoint
    assert abs(learning_rate(cfg, 100) - 1e-4) < 1e-12


def test_perfect_heads_have_lower_losses_than_wrong_ones(fresh_model) -> None:
    c = tracking_constants(fresh_model)
    target = torch.tensor([[123.0, 113.0, 163.0, 173.0]])  # 40x60 box centred on (143, 143)
    pos = torch.arange(11.0) * 16 + 63
    px, py = pos[None, :].expand(11, 11), pos[:, None].expand(11, 11)
    sides = torch.stack([px - 123, 163 - px, py - 113, 173 - py])[None]
    good_loc = torch.tanh(sides.clamp(min=1) / c.loc_scale)
    cls = torch.zeros(1, 2, 11, 11)
    cls[:, 1, 5, 5] = 5.0  # foreground at the centre cell only
    good = tracking_losses(cls, torch.full((1, 1, 11, 11), 2.0), good_loc, target, c)
    bad = tracking_losses(-cls, torch.full((1, 1, 11, 11), -2.0), good_loc * 0.2, target, c)
    assert good["iou"] < 1e-3  # exact boxes at the positive cells
    for key in ("cls", "quality", "iou"):
        assert good[key] < bad[key]


def test_sampled_batches_put_the_target_where_the_labels_say(fresh_model) -> None:
    cfg = TrainConfig(batch=4, pool=2, clip_frames=20, seed=3, crops="centred")
    c = tracking_constants(fresh_model)
    pool = SequencePool(cfg, np.random.default_rng(3))
    batch = sample_batch(pool, cfg, c)
    assert tuple(batch.template.shape) == (4, 3, 127, 127)
    assert tuple(batch.search.shape) == (4, 4, 3, 287, 287)
    assert tuple(batch.roi_centers.shape) == (4, 2, 2)
    centre = (batch.target[:, :2] + batch.target[:, 2:]) / 2
    # The crop shift keeps the target well inside the search crop.
    assert ((centre > 40) & (centre < 247)).all()


def test_the_full_size_network_trains_one_step(fresh_model) -> None:
    import copy

    model = copy.deepcopy(fresh_model).train()
    cfg = TrainConfig(width=1.0, batch=1, pool=1, clip_frames=12, seed=1)
    c = tracking_constants(model)
    batch = sample_batch(SequencePool(cfg, np.random.default_rng(1)), cfg, c)
    opt = torch.optim.SGD(model.parameters(), lr=1e-3, momentum=0.9)
    before = {k: v.clone() for k, v in model.state_dict().items()}
    losses = tracking_losses(*model.forward_clip(batch.template, batch.search, batch.roi_centers),
                             batch.target, c)
    total = sum(losses.values())
    assert torch.isfinite(total)
    opt.zero_grad()
    total.backward()
    opt.step()
    changed = [k for k, v in model.state_dict().items() if not torch.equal(v, before[k])]
    assert any(k.startswith("backbone.") for k in changed)
    assert any(k.startswith("grader.transformer.") for k in changed)


def test_frames_are_picked_only_where_the_target_shows() -> None:
    from mtt_export.train_data import _pick_frames
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    clip = generate_clip(ClipSpec(frames=60, width=320, height=240, target_size=(30, 20),
                                  out_of_view=True, full_occlusion=True, seed=100_007))
    seen = np.isfinite(clip.boxes).all(axis=1)
    assert not seen.all()  # the clip does hide the target
    rng = np.random.default_rng(0)
    for _ in range(200):
        current, template = _pick_frames(clip, 4, 100, rng)
        assert seen[current - 3 : current + 1].all()
        assert np.allclose(clip.boxes[template], clip.drawn_boxes[template])  # wholly in view
    for _ in range(100):  # windows two frames apart
        current, _ = _pick_frames(clip, 4, 100, rng, stride=2)
        assert current >= 6 and seen[current - 6 : current + 1 : 2].all()
    boxes = clip.boxes.copy()
    boxes[::3] = np.nan  # never four visible frames in a row
    assert _pick_frames(dataclasses.replace(clip, boxes=boxes), 4, 100, rng) is None


def test_the_uav_mix_batches_have_finite_labels(fresh_model) -> None:
    cfg = TrainConfig(batch=6, pool=6, clip_frames=40, seed=4, mix="uav")
    c = tracking_constants(fresh_model)
    pool = SequencePool(cfg, np.random.default_rng(4))
    batch = sample_batch(pool, cfg, c)
    assert tuple(batch.search.shape) == (6, 4, 3, 287, 287)
    assert torch.isfinite(batch.target).all() and torch.isfinite(batch.roi_centers).all()
    assert ((batch.target[:, 2:] - batch.target[:, :2]) > 0).all()


def test_training_starts_from_the_given_network_and_leaves_it_alone(small_model, tmp_path) -> None:
    from mtt_export.train import train

    before = {k: v.clone() for k, v in small_model.named_parameters()}
    # A learning rate too small to move anything: the result must be the starting network
    # (a fresh seeded one would differ everywhere).
    cfg = TrainConfig(width=0.25, steps=1, batch=1, pool=1, clip_frames=12, seed=2,
                      lr_start=1e-12, lr_end=1e-12)
    trained = train(cfg, tmp_path / "run", resume=False, log=lambda _: None,
                    init_from=small_model)
    assert trained is not small_model
    for name, value in trained.named_parameters():
        assert torch.allclose(value, before[name], atol=1e-9), name
    assert all(torch.equal(v, before[k]) for k, v in small_model.named_parameters())
    assert (tmp_path / "run" / "model.pt").is_file()
    assert len((tmp_path / "run" / "log.jsonl").read_text().splitlines()) == 1

    # Resuming that folder with other options is refused, not silently mixed.
    other = dataclasses.replace(cfg, steps=2, mix="uav")
    with pytest.raises(InputError, match="other options .*mix, steps"):
        train(other, tmp_path / "run", log=lambda _: None)

    # A run saved before an option existed had that option's default: the default resumes it,
    # another value is refused.
    resume_file = tmp_path / "run" / "resume.pt"
    saved = torch.load(resume_file, weights_only=True)
    del saved["config"]["scale_jitter"]
    torch.save(saved, resume_file)
    with pytest.raises(InputError, match=r"other options \(scale_jitter\)"):
        train(dataclasses.replace(cfg, scale_jitter=0.4), tmp_path / "run", log=lambda _: None)
    lines: list[str] = []
    train(cfg, tmp_path / "run", log=lines.append)
    assert [line for line in lines if not line.startswith("precision:")] == ["resumed at step 1"]


@pytest.mark.parametrize("changes, message", [
    ({"mix": "UAV"}, "unknown sequence mix"),
    ({"crops": "Tracking"}, "unknown crop policy"),
    ({"clip_frames": 4}, "too short"),
    ({"scale_jitter": -0.1}, "--scale-jitter"),
    ({"aspect_change_share": 1.2}, "--aspect-change-share"),
    ({"aspect_change_share": float("nan")}, "--aspect-change-share"),
    ({"recolour_share": 1.5}, "--recolour-share"),
    ({"camouflage_share": float("nan")}, "--camouflage-share"),
    ({"iou_weight": 0.0}, "--iou-weight"),
    ({"iou_weight": float("inf")}, "--iou-weight"),
])
def test_bad_training_options_are_refused(changes: dict, message: str) -> None:
    with pytest.raises(InputError, match=message):
        TrainConfig(**changes)


def test_mtt_train_refuses_a_checkpoint_of_another_width(small_checkpoint, tmp_path) -> None:
    from click.testing import CliRunner

    from mtt_export.cli import train_main

    result = CliRunner().invoke(train_main, [str(tmp_path / "run"), "--init-from",
                                             str(small_checkpoint), "--width", "0.5"])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and "not of width 0.5" in lines[0]
    assert not (tmp_path / "run").exists()


def test_crops_follow_the_previous_frame_as_tracking_does(fresh_model) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    c = tracking_constants(fresh_model)
    clip = generate_clip(ClipSpec(frames=30, target_size=(40, 24), motion="fast", seed=100_011))
    centres = {}
    for crops in ("centred", "tracking"):
        cfg = TrainConfig(batch=12, pool=1, clip_frames=30, seed=5, crops=crops, shift=0.0)
        pool = SequencePool(cfg, np.random.default_rng(5))
        pool.clips = [clip]
        batch = sample_batch(pool, cfg, c)
        centres[crops] = ((batch.target[:, :2] + batch.target[:, 2:]) / 2).numpy()
    # Without a shift, a crop on the frame's own target has it at the centre ...
    assert np.allclose(centres["centred"], c.search_center, atol=1e-3)
    # ... and a crop on the previous frame's target has it where the motion took it, always
    # within the head's reach.
    offsets = np.linalg.norm(centres["tracking"] - c.search_center, axis=1)
    assert offsets.min() > 5
    reach = (c.head_offset, c.head_offset + c.head_stride * (c.score_size - 1))
    assert ((centres["tracking"] >= reach[0]) & (centres["tracking"] <= reach[1])).all()


def test_scale_jitter_sets_how_far_the_target_size_in_the_crop_strays(fresh_model) -> None:
    from mtt_runtime.crop import crop_sides
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    c = tracking_constants(fresh_model)
    clip = generate_clip(ClipSpec(frames=20, target_size=(40, 24), motion="static", seed=100_013))
    _, s_x, _ = crop_sides(40, 24, c)
    nominal = 40 * c.search_size / s_x  # the target's width in a crop sized on its own box
    spread = {}
    for jitter in (0.0, 0.4):
        cfg = TrainConfig(batch=24, pool=1, clip_frames=20, seed=6, crops="centred", shift=0.0,
                          scale_jitter=jitter)
        pool = SequencePool(cfg, np.random.default_rng(6))
        pool.clips = [clip]
        target = sample_batch(pool, cfg, c).target
        width = target[:, 2] - target[:, 0]
        spread[jitter] = np.log(width.numpy() / nominal)
    assert np.abs(spread[0.0]).max() < 1e-4
    # Log-uniform in [-0.4, 0.4]: 24 draws land on both sides, beyond the old +-0.15.
    assert spread[0.4].min() < -0.15 and spread[0.4].max() > 0.15
    assert np.abs(spread[0.4]).max() <= 0.4 + 1e-4


def test_the_scale_slope_is_the_share_of_the_size_answer_taken_from_the_crop() -> None:
    from mtt_export.scale_response import ScaleRow, slope

    follows_half = [ScaleRow(j, 0.1 + 0.5 * j, 0.1 + 0.5 * j) for j in (-0.4, 0.0, 0.4)]
    assert slope(follows_half) == pytest.approx(0.5)
    measures = [ScaleRow(j, 0.02, -0.02) for j in (-0.4, 0.0, 0.4)]
    assert slope(measures) == pytest.approx(0.0, abs=1e-12)
    with pytest.raises(InputError, match="two scale errors"):
        slope(measures[:1])


def test_scale_response_tables_a_checkpoint_and_refuses_a_missing_one(small_checkpoint,
                                                                       tmp_path, capsys) -> None:
    import json

    from benchmarks.scale_response import main

    assert main([str(small_checkpoint), "--samples", "2", "--out", str(tmp_path)]) == 0
    document = json.loads((tmp_path / "scale_response.json").read_text())
    rows = document["checkpoints"]["small"]["rows"]
    assert [r["jitter"] for r in rows] == [-0.4, -0.2, 0.0, 0.2, 0.4]
    assert all(np.isfinite([r["log_width"], r["log_height"]]).all() for r in rows)
    assert "| small |" in (tmp_path / "scale_response.md").read_text()

    capsys.readouterr()
    out = tmp_path / "other"
    assert main([str(tmp_path / "missing.pt"), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"scale_response.py: error: {tmp_path / 'missing.pt'}: no such checkpoint"]
    assert not out.exists()


def test_a_network_that_reads_the_size_off_the_crop_has_slope_one(small_model) -> None:
    import copy

    from mtt_export.scale_response import scale_response, slope

    # A stub head: the same 60x60 crop-pixel box whatever it sees, so its size answer is all
    # crop scale. The check must report a slope of exactly 1 (the geometry, its sign and units).
    stub = copy.deepcopy(small_model).train()
    c = tracking_constants(stub)

    def constant_box(template, search, roi_centers=None, update=None):
        n = len(search)
        loc = torch.full((n, 4, c.score_size, c.score_size), float(np.tanh(30 / c.loc_scale)))
        return (torch.zeros(n, 2, c.score_size, c.score_size),
                torch.zeros(n, 1, c.score_size, c.score_size), loc)

    stub.forward_clip = constant_box
    rows = scale_response(stub, jitters=(-0.3, 0.0, 0.3), samples=3)
    assert slope(rows) == pytest.approx(1.0, abs=1e-6)
    assert rows[2].log_width - rows[0].log_width == pytest.approx(0.6, abs=1e-6)
    assert stub.training  # the caller's mode is left as it was


def test_held_out_suites_share_no_seed_with_training_or_each_other() -> None:
    # "Held out" is only true while no suite seed falls in the range training draws from.
    names = tuple(SUITES)
    seeds = {name: [e.spec.seed for e in SUITES[name]] for name in names}
    for name in names:
        assert len(set(seeds[name])) == len(seeds[name])
        assert not [s for s in seeds[name] if s in TRAIN_SEEDS], name
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            assert not set(seeds[a]) & set(seeds[b]), (a, b)
    # The reseeded suites repeat the benchmark's conditions exactly, seed aside.
    benchmark = {e.name: e.spec for e in SUITES["uav"]}
    for name in ("uav-val", "uav-test"):
        assert len(SUITES[name]) == 3 * len(benchmark)
        for e in SUITES[name]:
            base = benchmark[e.name.rsplit("_", 1)[0]]
            assert dataclasses.replace(e.spec, seed=base.seed) == base


def test_the_worker_process_cuts_the_same_batches_as_this_process(fresh_model) -> None:
    from mtt_export.batches import InProcessBatches, WorkerBatches

    cfg = TrainConfig(batch=2, pool=2, clip_frames=12, refresh=1, seed=7)
    c = tracking_constants(fresh_model)
    here = InProcessBatches(cfg, c, seed=11)
    there = WorkerBatches(cfg, c, seed=11)
    try:
        for _ in range(3):  # the pool's refresh between batches must match too
            a, b = here.next(), there.next()
            for field in ("template", "search", "roi_centers", "target"):
                assert torch.equal(getattr(a, field), getattr(b, field)), field
    finally:
        there.close()
    other = InProcessBatches(cfg, c, seed=12).next()
    assert not torch.equal(other.target, a.target)  # the seed decides the batches


def test_a_failing_data_worker_stops_training_with_one_line() -> None:
    from mtt_export.batches import WorkerBatches
    from mtt_runtime.constants import TrackingConstants
    from mtt_runtime.errors import MttError

    # The head cannot reach any target in a 1-cell map: every sample is refused, so the worker
    # raises; the trainer sees one MttError naming it.
    cfg = TrainConfig(batch=1, pool=1, clip_frames=12)
    impossible = TrackingConstants(score_size=1, head_offset=0)
    source = WorkerBatches(cfg, impossible, seed=0)
    try:
        with pytest.raises(MttError, match="training data worker failed: RuntimeError"):
            source.next()
    finally:
        source.close()


def test_bf16_is_chosen_only_where_the_cpu_has_it(monkeypatch: pytest.MonkeyPatch) -> None:
    from mtt_export import train

    monkeypatch.setattr(train, "native_bf16", lambda: False)
    assert train.resolve_precision("auto") == "fp32"
    monkeypatch.setattr(train, "native_bf16", lambda: True)
    assert train.resolve_precision("auto") == "bf16"
    assert train.resolve_precision("fp32") == "fp32"
    with pytest.raises(InputError, match="unknown precision"):
        TrainConfig(precision="fp16")


def test_a_still_pair_trains_with_its_first_view_as_template(fresh_model) -> None:
    from mtt_export.train_data import _pick_frames, still_clip, template_crop
    from mtt_runtime.realdata.stills import still_pair_from_photo

    rng = np.random.default_rng(2)
    photo = rng.integers(0, 255, size=(300, 400, 3), dtype=np.uint8)
    pair = still_pair_from_photo(photo, rng, size=(320, 240))
    clip = still_clip(pair, 5)
    assert len(clip.frames) == 6 and np.array_equal(clip.boxes[0], pair.template_box)
    assert all(np.array_equal(b, pair.search_box) for b in clip.boxes[1:])
    # Any view would do as a template without the restriction; with it, only the first.
    picks = {_pick_frames(clip, 5, 100, np.random.default_rng(s), 1, np.array([0]))[1]
             for s in range(20)}
    assert picks == {0}
    free = {_pick_frames(clip, 5, 100, np.random.default_rng(s))[1] for s in range(20)}
    assert free - {0}

    cfg = TrainConfig(batch=2, pool=1, clip_frames=12, crops="centred", shift=0.0,
                      scale_jitter=0.0)
    c = tracking_constants(fresh_model)
    pool = SequencePool(cfg, np.random.default_rng(0))
    pool.clips[0], pool.template_frames[0] = clip, np.array([0])
    batch = sample_batch(pool, cfg, c)
    assert torch.equal(batch.template[0], torch.from_numpy(template_crop(clip, 0, c)))
    assert torch.isfinite(batch.target).all()


def test_real_and_still_shares_are_bounded() -> None:
    with pytest.raises(InputError, match="together at most 1"):
        TrainConfig(real_share=0.7, still_share=0.4)
    with pytest.raises(InputError, match="each in 0..1"):
        TrainConfig(real_share=-0.1)
    with pytest.raises(InputError, match="--large-target-share"):
        TrainConfig(real_share=0.5, large_target_share=1.5)
    with pytest.raises(InputError, match="needs --real-share"):
        TrainConfig(large_target_share=0.25)


def test_large_target_specs_fill_the_stated_share_of_a_small_frame() -> None:
    from mtt_export.train_data import LARGE_TARGET_SIDES
    from mtt_runtime.realdata.training import random_real_spec

    low, high = LARGE_TARGET_SIDES
    rng = np.random.default_rng(0)
    sides = [random_real_spec(rng, 12, 176, 144, seed=1, min_side_share=low,
                              max_side_share=high).target_side for _ in range(200)]
    assert low * 144 <= min(sides) and max(sides) <= high * 144
    # Without a lower share the side is the earlier phases' draw: log-uniform from 8 px, the
    # first draw of the stream.
    for seed in range(5):
        side = random_real_spec(np.random.default_rng(seed), 12, 176, 144, seed=1,
                                max_side_share=high).target_side
        expected = np.exp(np.random.default_rng(seed).uniform(np.log(8), np.log(high * 144)))
        assert side == pytest.approx(float(expected), rel=1e-12)
    with pytest.raises(InputError, match="target side shares"):
        random_real_spec(rng, 12, 176, 144, seed=1, min_side_share=0.5, max_side_share=0.3)


def test_the_aspect_change_share_sets_how_many_targets_turn_and_nothing_else() -> None:
    from mtt_runtime.realdata.training import ASPECT_CHANGE_SHARE, random_real_spec

    def specs(share: float) -> list:
        rng = np.random.default_rng(3)
        return [random_real_spec(rng, 12, 640, 360, seed=1, aspect_change_share=share)
                for _ in range(200)]

    never, default, always = specs(0.0), specs(ASPECT_CHANGE_SHARE), specs(1.0)
    assert all(s.aspect_change == 0.0 for s in never)
    assert all(s.aspect_change != 0.0 for s in always)
    assert 0.2 < np.mean([s.aspect_change != 0.0 for s in default]) < 0.4
    # The share moves a threshold: what is drawn before the aspect is drawn alike (the first
    # spec of each stream), so the default replays the earlier phases' clips.
    a, b = never[0], always[0]
    assert (a.target_side, a.target, a.background, a.motion, a.scale_change) == (
        b.target_side, b.target, b.background, b.motion, b.scale_change)
    with pytest.raises(InputError, match="aspect change share"):
        random_real_spec(np.random.default_rng(0), 12, 640, 360, seed=1, aspect_change_share=2)


def test_tone_shares_add_recolour_and_camouflage_after_every_other_draw() -> None:
    import dataclasses

    from mtt_runtime.realdata.training import (
        CAMOUFLAGE_RANGE,
        RECOLOUR_RANGE,
        random_real_spec,
    )

    def specs(**shares: float) -> list:
        rng = np.random.default_rng(5)
        return [random_real_spec(rng, 12, 640, 360, seed=1, **shares) for _ in range(100)]

    plain, toned = specs(), specs(recolour_share=1.0, camouflage_share=1.0)
    assert all(s.recolour == 0.0 and s.camouflage == 0.0 for s in plain)
    assert all(RECOLOUR_RANGE[0] <= s.recolour <= RECOLOUR_RANGE[1] for s in toned)
    assert all(CAMOUFLAGE_RANGE[0] <= s.camouflage <= CAMOUFLAGE_RANGE[1] for s in toned)
    # The first spec's other fields are drawn before the tones, so they are the plain one's.
    assert dataclasses.replace(toned[0], recolour=0.0, camouflage=0.0) == plain[0]
    some = specs(recolour_share=0.3)
    assert 0.15 < np.mean([s.recolour > 0 for s in some]) < 0.45
    assert all(s.camouflage == 0.0 for s in some)
    with pytest.raises(InputError, match="camouflage share"):
        random_real_spec(np.random.default_rng(0), 12, 640, 360, seed=1, camouflage_share=-1)


def test_the_iou_weight_scales_the_box_loss_in_the_step_and_the_log(
        small_model, tmp_path, monkeypatch: pytest.MonkeyPatch) -> None:
    import copy
    import json
    import math

    from mtt_export import train as train_module
    from mtt_export.train import _step, train

    cfg = TrainConfig(width=0.25, steps=1, batch=2, clip_frames=12, pool=2, precision="fp32")
    c = tracking_constants(small_model)
    batch = sample_batch(SequencePool(cfg, np.random.default_rng(0)), cfg, c)

    # Unclipped, so that the gradient left on the parameters is the loss's own.
    monkeypatch.setattr(train_module, "GRAD_CLIP_NORM", math.inf)

    def gradient(weight: float) -> torch.Tensor:
        model = copy.deepcopy(small_model)
        _step(model, torch.optim.SGD(model.parameters(), lr=1e-3), batch, c, bf16=False,
              iou_weight=weight)
        return torch.cat([p.grad.flatten() for p in model.parameters() if p.grad is not None])

    # The total is cls + quality + weight * iou: its gradient is linear in the weight.
    one, two, three = gradient(1.0), gradient(2.0), gradient(3.0)
    step = two - one  # the box loss's own gradient
    assert step.abs().max() > 1e-3
    assert torch.allclose(three - two, step, atol=1e-5 * float(step.abs().max()), rtol=1e-4)

    monkeypatch.undo()
    run = dataclasses.replace(cfg, iou_weight=3.0)
    train(run, tmp_path / "run", init_from=small_model, log=lambda _: None, data_worker=False)
    record = json.loads((tmp_path / "run" / "log.jsonl").read_text().splitlines()[0])
    assert record["loss"] == pytest.approx(record["cls"] + record["quality"]
                                           + 3.0 * record["iou"], rel=1e-6)


def test_recomputed_batch_norm_statistics_are_the_average_over_every_call(small_model) -> None:
    import copy

    from mtt_export.batch_norm_stats import recompute_batch_norms
    from mtt_export.batches import InProcessBatches

    model = copy.deepcopy(small_model)
    weights = {k: v.clone() for k, v in model.named_parameters()}
    first = model.backbone.block1[1]
    seen: list[torch.Tensor] = []
    hook = first.register_forward_hook(lambda _m, inputs, _out: seen.append(inputs[0].detach()))
    cfg = TrainConfig(batch=2, pool=2, clip_frames=12, refresh=1, seed=3)
    recompute_batch_norms(model, InProcessBatches(cfg, tracking_constants(model), seed=5), 2)
    hook.remove()
    # Each forward call (two clips: a template and several search frames each) counts once.
    assert len(seen) > 2
    means = torch.stack([x.mean(dim=(0, 2, 3)) for x in seen])
    variances = torch.stack([x.var(dim=(0, 2, 3), unbiased=True) for x in seen])
    torch.testing.assert_close(first.running_mean, means.mean(0), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(first.running_var, variances.mean(0), rtol=1e-4, atol=1e-5)
    assert not torch.allclose(first.running_mean, small_model.backbone.block1[1].running_mean)
    for name, value in model.named_parameters():  # the weights are left as they were
        assert torch.equal(value, weights[name]), name
    assert not model.training and first.momentum == 0.1


def test_a_run_stopped_at_step_0_only_recomputes_the_statistics(small_model, tmp_path) -> None:
    from mtt_export.checkpoint import load_checkpoint
    from mtt_export.train import train

    cfg = TrainConfig(width=0.25, steps=5, batch=1, pool=1, clip_frames=12, seed=2)
    lines: list[str] = []
    train(cfg, tmp_path / "run", resume=False, log=lines.append, stop_after=0,
          init_from=small_model, bn_batches=1)
    saved = load_checkpoint(tmp_path / "run" / "model.pt")
    start = dict(small_model.named_buffers())
    for name, value in saved.named_parameters():
        assert torch.equal(value, dict(small_model.named_parameters())[name]), name
    moved = [k for k, v in saved.named_buffers() if "running_mean" in k
             and not torch.equal(v, start[k])]
    assert len(moved) == sum("running_mean" in k for k in start)
    assert (tmp_path / "run" / "log.jsonl").read_text() == ""  # no step was taken
    assert "batch-norm statistics: averaging over 1 batches" in lines


@pytest.mark.parametrize("args, message", [
    (["--stop-after", "0"], "--stop-after 0 trains nothing"),
    (["--bn-batches", "-1"], "at least 0"),
    (["--stop-after", "-2"], "at least 0"),
])
def test_mtt_train_refuses_a_run_that_would_do_nothing(args: list[str], message: str,
                                                       tmp_path) -> None:
    from click.testing import CliRunner

    from mtt_export.cli import train_main

    result = CliRunner().invoke(train_main, [str(tmp_path / "run"), *args])
    assert result.exit_code == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and message in lines[0]
    assert not (tmp_path / "run").exists()

"""The training loop: labels and losses behave, and the full-size network trains a step."""

from __future__ import annotations

import numpy as np
import torch

from mtt_export.reference import tracking_constants
from mtt_export.train import SequencePool, TrainConfig, learning_rate, sample_batch, tracking_losses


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
    cfg = TrainConfig(batch=4, pool=2, clip_frames=20, seed=3)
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

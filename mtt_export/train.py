"""Training MT-Track (the paper's recipe where it applies): losses, schedule and the loop.

Losses (TCTrack lineage): cross-entropy on the classification map, binary cross-entropy on the
quality logit against the centre-ness of positive cells, and an IoU loss on the boxes of
positive cells. SGD with momentum 0.9; the learning rate decays in log space from ``lr_start``
to ``lr_end``. The samples come from :mod:`mtt_export.train_data`, cut in this process or in a
worker process (:mod:`mtt_export.batches`).
"""

from __future__ import annotations

import copy
import json
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import Tensor
from torch.nn import functional as F

from mtt_runtime.atomic_output import atomic_open
from mtt_runtime.constants import TrackingConstants
from mtt_runtime.engines.cpu_features import native_bf16
from mtt_runtime.errors import InputError

from .batch_norm_stats import recompute_batch_norms
from .batches import make_batch_source
from .checkpoint import build_model, save_checkpoint
from .model import MTTrack, tracking_constants
from .train_data import Batch, TrainConfig

GRAD_CLIP_NORM = 10.0  # the gradient's norm is clipped to this before each step


def cell_centers(c: TrackingConstants) -> Tensor:
    """(S,) crop-pixel positions of the head cells along one axis."""
    return torch.arange(c.score_size, dtype=torch.float32) * c.head_stride + c.head_offset


def tracking_losses(
    cls: Tensor, quality: Tensor, loc: Tensor, target: Tensor, c: TrackingConstants
) -> dict[str, Tensor]:
    """The three losses for head maps (B,2|1|4,S,S) against boxes (B,4) x1,y1,x2,y2."""
    pos = cell_centers(c)
    px = pos[None, None, :]  # columns
    py = pos[None, :, None]  # rows
    x1, y1, x2, y2 = (target[:, k, None, None] for k in range(4))
    size = c.score_size
    left, right, top, bottom = (
        v.expand(-1, size, size) for v in (px - x1, x2 - px, py - y1, y2 - py)
    )
    inside = (left > 0) & (right > 0) & (top > 0) & (bottom > 0)
    gcx, gcy = (x1 + x2) / 2, (y1 + y2) / 2
    central = (((px - gcx).abs() < (x2 - x1) / 4) & ((py - gcy).abs() < (y2 - y1) / 4))
    central = central.expand(-1, size, size).clone()
    positive = (inside & central).clone()
    # Every sample has at least the cell nearest to its centre as a positive.
    nearest_x = (pos[None, :] - gcx[:, 0]).abs().argmin(dim=1)
    nearest_y = (pos[None, :] - gcy[:, 0]).abs().argmin(dim=1)
    positive[torch.arange(len(target)), nearest_y, nearest_x] = True
    label = positive.long()

    ce = F.cross_entropy(cls, label, reduction="none")
    pos_w, neg_w = positive.float(), (~positive).float()
    loss_cls = 0.5 * ((ce * pos_w).sum() / pos_w.sum().clamp(min=1)
                      + (ce * neg_w).sum() / neg_w.sum().clamp(min=1))

    sides_t = torch.stack([left, right, top, bottom], dim=1).clamp(min=1e-3)
    sides_p = torch.atanh(loc.clamp(-c.loc_clip, c.loc_clip)) * c.loc_scale
    sides_p = sides_p.clamp(min=0)
    overlap = torch.minimum(sides_p, sides_t)  # both boxes share the cell as a corner point
    inter = (overlap[:, 0] + overlap[:, 1]) * (overlap[:, 2] + overlap[:, 3])
    area_p = (sides_p[:, 0] + sides_p[:, 1]) * (sides_p[:, 2] + sides_p[:, 3])
    area_t = (sides_t[:, 0] + sides_t[:, 1]) * (sides_t[:, 2] + sides_t[:, 3])
    iou = inter / (area_p + area_t - inter).clamp(min=1e-6)
    loss_iou = ((1 - iou) * pos_w).sum() / pos_w.sum().clamp(min=1)

    def ratio(a: Tensor, b: Tensor) -> Tensor:
        return torch.minimum(a, b) / torch.maximum(a, b)

    s = sides_t
    centerness = torch.sqrt(ratio(s[:, 0], s[:, 1]) * ratio(s[:, 2], s[:, 3]))
    bce = F.binary_cross_entropy_with_logits(quality[:, 0], centerness, reduction="none")
    loss_quality = (bce * pos_w).sum() / pos_w.sum().clamp(min=1)
    return {"cls": loss_cls, "quality": loss_quality, "iou": loss_iou}


def learning_rate(cfg: TrainConfig, step: int) -> float:
    """Log-space decay from lr_start to lr_end over the run (the paper's schedule)."""
    frac = step / max(1, cfg.steps - 1)
    return float(math.exp(math.log(cfg.lr_start) + frac * math.log(cfg.lr_end / cfg.lr_start)))


@dataclass
class TrainState:
    step: int = 0
    history: list[dict] = field(default_factory=list)


def _save(model: MTTrack, opt: torch.optim.Optimizer, state: TrainState, cfg: TrainConfig,
          folder: Path) -> None:
    save_checkpoint(model, folder / "model.pt")
    with atomic_open(folder / "resume.pt", mode="wb") as handle:
        torch.save({"optimizer": opt.state_dict(), "step": state.step, "config": asdict(cfg),
                    "history": state.history}, handle)


def _step(model: MTTrack, opt: torch.optim.Optimizer, batch: Batch, c: TrackingConstants,
          bf16: bool, iou_weight: float = 1.0) -> dict[str, float]:
    """One optimiser step; returns the losses. Under bf16 the network runs in autocast and the
    losses in fp32 (their logs and ratios lose too much in bf16)."""
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
        cls, quality, loc = model.forward_clip(batch.template, batch.search, batch.roi_centers)
    losses = tracking_losses(cls.float(), quality.float(), loc.float(), batch.target, c)
    total = losses["cls"] + losses["quality"] + iou_weight * losses["iou"]
    opt.zero_grad(set_to_none=True)
    total.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), GRAD_CLIP_NORM)
    opt.step()
    return {k: float(v.detach()) for k, v in losses.items()}


def resolve_precision(precision: str) -> str:
    """``auto`` is bf16 where the CPU does bf16 natively (AVX512-BF16 or AMX), else fp32."""
    if precision == "auto":
        return "bf16" if native_bf16() else "fp32"
    return precision


def train(cfg: TrainConfig, folder: Path, resume: bool = True,
          log: Callable[[str], None] = print, stop_after: int | None = None,
          init_from: MTTrack | None = None, data_worker: bool = False,
          bn_batches: int = 0) -> MTTrack:
    """Train into ``folder`` (model.pt, resume.pt, log.jsonl); resumes from resume.pt.

    ``stop_after`` ends the run after that many steps of the ``cfg.steps`` schedule (the
    learning rate still follows the full schedule), so a short run is the exact prefix of a
    long one. A run resumed from resume.pt draws different samples from then on than an
    uninterrupted one would (the sampler restarts from the step's seed).

    ``init_from`` starts from that network's weights (a later phase that fine-tunes an earlier
    one, with its own schedule and a fresh optimizer) instead of a seeded random network.
    ``data_worker`` cuts the batches in a worker process (the same batches as in this one).
    ``bn_batches`` > 0: when the run stops, every batch norm's running statistics are replaced
    by their averages over that many further batches of the run's mix
    (:mod:`mtt_export.batch_norm_stats`) and the checkpoint is saved again; with ``stop_after``
    0 that is all the run does, to the ``init_from`` or resumed network.
    """
    if init_from is not None and init_from.config != cfg.model_config():
        raise InputError(f"--init-from: its network is not of width {cfg.width} "
                         "(pass the --width it was trained at)")
    folder.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(cfg.seed)
    if init_from is not None:
        model = copy.deepcopy(init_from)
    else:
        model = build_model(seed=cfg.seed, config=cfg.model_config())
    c = tracking_constants(model)
    opt = torch.optim.SGD(model.parameters(), lr=cfg.lr_start, momentum=cfg.momentum,
                          weight_decay=cfg.weight_decay)
    state = TrainState()
    if resume and (folder / "resume.pt").is_file():
        from .checkpoint import load_checkpoint

        model = load_checkpoint(folder / "model.pt")
        opt = torch.optim.SGD(model.parameters(), lr=cfg.lr_start, momentum=cfg.momentum,
                              weight_decay=cfg.weight_decay)
        saved = torch.load(folder / "resume.pt", weights_only=True)
        # An option the saved run predates had its default then.
        defaults = asdict(TrainConfig())
        changed = sorted(k for k, v in asdict(cfg).items()
                         if saved["config"].get(k, defaults[k]) != v)
        if changed:
            raise InputError(f"{folder / 'resume.pt'} was made with other options "
                             f"({', '.join(changed)}): rerun with them, or --no-resume")
        opt.load_state_dict(saved["optimizer"])
        state = TrainState(step=int(saved["step"]), history=list(saved["history"]))
        log(f"resumed at step {state.step}"
            + (" (the --init-from weights only start a fresh run)" if init_from else ""))
    bf16 = resolve_precision(cfg.precision) == "bf16"
    log(f"precision: {'bf16 autocast' if bf16 else 'fp32'}; batches cut "
        f"{'in a worker process' if data_worker else 'in this process'}")
    batches = make_batch_source(cfg, c, cfg.seed + state.step, worker=data_worker)
    model.train()
    start = time.perf_counter()
    # A fresh run starts a fresh log; a resumed one continues it.
    with open(folder / "log.jsonl", "a" if state.step else "w") as log_file:
        last = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
        try:
            while state.step < last:
                lr = learning_rate(cfg, state.step)
                for group in opt.param_groups:
                    group["lr"] = lr
                batch = batches.next()
                losses = _step(model, opt, batch, c, bf16, cfg.iou_weight)
                state.step += 1
                record = {"step": state.step, "lr": lr,
                          "loss": (losses["cls"] + losses["quality"]
                                   + cfg.iou_weight * losses["iou"]),
                          **losses,
                          "elapsed_s": round(time.perf_counter() - start, 1)}
                state.history.append(record)
                log_file.write(json.dumps(record) + "\n")
                if state.step % cfg.log_every == 0 or state.step == last:
                    log_file.flush()
                    log(" ".join(f"{k}={v:.4g}" if isinstance(v, float) else f"{k}={v}"
                                 for k, v in record.items()))
                if state.step % cfg.save_every == 0 or state.step == last:
                    _save(model, opt, state, cfg, folder)
            if bn_batches > 0:
                log(f"batch-norm statistics: averaging over {bn_batches} batches")
                recompute_batch_norms(model, batches, bn_batches)
                _save(model, opt, state, cfg, folder)
        finally:
            batches.close()
    model.eval()
    return model

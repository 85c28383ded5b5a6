"""Batch-norm running statistics, measured as plain averages over chosen inputs.

Training keeps each BatchNorm's running mean and variance as an exponential average (momentum
0.1) updated by every forward call, the template's and each search frame's, so a saved
checkpoint's statistics follow only its last few batches: one unusual batch at the end can leave
a checkpoint whose classification peak is weak everywhere although its weights are sound.
Recomputing them as the average over many fresh batches puts every checkpoint of a run on the
same footing.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

import torch
from torch import nn

if TYPE_CHECKING:
    from .batches import BatchSource

__all__ = ["averaged_batch_norms", "recompute_batch_norms"]


@contextmanager
def averaged_batch_norms(model: nn.Module) -> Iterator[None]:
    """Inside: every BatchNorm's statistics reset and then averaged over each forward call
    (cumulative, no momentum), the model in train mode. On leaving: each layer's momentum as it
    was and the model in eval mode, normalising with those averages."""
    norms = [m for m in model.modules() if isinstance(m, nn.modules.batchnorm._BatchNorm)]
    momenta = [bn.momentum for bn in norms]
    for bn in norms:
        bn.reset_running_stats()
        bn.momentum = None
    model.train()
    try:
        yield
    finally:
        for bn, momentum in zip(norms, momenta, strict=True):
            bn.momentum = momentum
        model.eval()


@torch.no_grad()
def recompute_batch_norms(model: nn.Module, batches: BatchSource, count: int) -> None:
    """Replace the running statistics of ``model`` (an MTTrack) by their averages over the next
    ``count`` training batches of ``batches``, in fp32 and without touching any weight."""
    if count < 1:
        raise ValueError(f"count must be at least 1, not {count}")
    with averaged_batch_norms(model):
        for _ in range(count):
            batch = batches.next()
            model.forward_clip(batch.template, batch.search, batch.roi_centers)

"""TCTrack to the toolkit's three-graph contract, and its manifest.

The graphs fill the same three slots as MT-Track's, so the manifest keeps the slot names:
``template_embed`` (template crop, first search crop -> state), ``temporal_correlation``
(backbone step + correlation) and ``mutual_transformer``, whose slot here holds TCTrack's
temporal transformer and heads. State: the two TAdaConv descriptor states, the template
feature (constant) and the transformer's ``context`` (role ``history``: made by the first
graph, read and advanced by the third every frame). TCTrack has no descriptor memory and no
region of interest, so the manifest has no ``memory``/``previous`` state, no ``search_feature``
and no tau rule. What differs from MT-Track's way of tracking is in its ``tracking`` section
(``mtt_runtime.tracking_rules``).
"""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn

from mtt_runtime.engines.state_wiring import StateWiring
from mtt_runtime.manifest import Manifest, StateSpec
from mtt_runtime.tracking_rules import SECTION

from ..export import (
    GraphPlan,
    assemble_manifest,
    backbone_states,
    crop_inputs,
    write_export,
    write_graphs,
)
from .model import ARCHITECTURE, SEARCH_SIZE, TEMPLATE_SIZE, TCTrack
from .settings import TCTRACK_RULES, tctrack_constants

EMBED, CORRELATE, REFINE = "template_embed", "temporal_correlation", "mutual_transformer"


class _Embed(nn.Module):
    def __init__(self, model: TCTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, template_crop, search_crop):
        return self.model.embed_template(template_crop, search_crop)


class _Correlate(nn.Module):
    def __init__(self, model: TCTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, search_crop, backbone_state1, backbone_state2, template):
        return self.model.correlate(search_crop, backbone_state1, backbone_state2, template)


class _Refine(nn.Module):
    def __init__(self, model: TCTrack) -> None:
        super().__init__()
        self.model = model

    def forward(self, correlation_map, context):
        return self.model.refine(correlation_map, context)


PLANS = (
    GraphPlan(EMBED, _Embed, ("template_crop", "search_crop"),  # type: ignore[arg-type]
              ("template", "backbone_state1", "backbone_state2", "context")),
    GraphPlan(CORRELATE, _Correlate,  # type: ignore[arg-type]
              ("search_crop", "backbone_state1", "backbone_state2", "template"),
              ("correlation_map", "backbone_state1_next", "backbone_state2_next")),
    GraphPlan(REFINE, _Refine, ("correlation_map", "context"),  # type: ignore[arg-type]
              ("cls", "quality", "loc", "context_next")),
)


def example_inputs(model: TCTrack, n: int = 1, seed: int = 0) -> dict[str, dict[str, torch.Tensor]]:
    """Inputs of every graph for n targets: random crops, and the states they lead to."""
    gen = torch.Generator().manual_seed(seed)
    template_crop = torch.rand(n, 3, TEMPLATE_SIZE, TEMPLATE_SIZE, generator=gen) * 255
    first = torch.rand(n, 3, SEARCH_SIZE, SEARCH_SIZE, generator=gen) * 255
    search = torch.rand(n, 3, SEARCH_SIZE, SEARCH_SIZE, generator=gen) * 255
    with torch.no_grad():
        template, s1, s2, context = model.embed_template(template_crop, first)
        corr_map, _, _ = model.correlate(search, s1, s2, template)
    return {
        EMBED: {"template_crop": template_crop, "search_crop": first},
        CORRELATE: {"search_crop": search, "backbone_state1": s1, "backbone_state2": s2,
                    "template": template},
        REFINE: {"correlation_map": corr_map, "context": context},
    }


def model_config() -> dict:
    """TCTrack's fixed shape numbers (its code has no width option), for the manifest."""
    return {
        "architecture": ARCHITECTURE,
        "backbone_channels": [96, 256, 384, 384, 256],
        "corr_channels": 192,
        "num_heads": 6,
        "encoder_layers": 1,
        "decoder_layers": 2,
        "feedforward": 384,
    }


def state_wiring(shape_of: Callable[[str], tuple[int | str, ...]]) -> StateWiring:
    """TCTrack's state and bindings; ``shape_of`` gives a template-graph output's shape."""
    state = (
        *backbone_states(shape_of),
        StateSpec("template", "template", shape_of("template"), "float32",
                  f"{EMBED}:template", f"{CORRELATE}:template", None),
        StateSpec("context", "history", shape_of("context"), "float32",
                  f"{EMBED}:context", f"{REFINE}:context", f"{REFINE}:context_next"),
    )
    return StateWiring(
        state=state,
        feeds={f"{CORRELATE}:correlation_map": f"{REFINE}:correlation_map"},
        runtime_inputs=crop_inputs(),
        runtime_outputs={r: f"{REFINE}:{r}" for r in ("cls", "quality", "loc")},
    )


def build_manifest(model: TCTrack, folder: Path, **constant_overrides: float) -> Manifest:
    return assemble_manifest(folder, state_wiring, tctrack_constants(model, **constant_overrides),
                             model_config(),
                             {"architecture": ARCHITECTURE, SECTION: TCTRACK_RULES.to_dict()})


def export_tctrack(
    model: TCTrack,
    out: str | Path,
    force: bool = False,
    verify: Callable[[TCTrack, Path], object] | None = None,
    progress: Callable[[str], None] = lambda _: None,
    constants: dict[str, float] | None = None,
) -> Manifest:
    """Write the three graphs and the manifest into ``out``; ``verify`` runs before the rename,
    and a failure anywhere leaves nothing behind (as ``mtt_export.export.export_model``)."""
    model = model.eval()

    return write_export(out, force, lambda tmp: write_graphs(
        model, tmp, PLANS, example_inputs(model, n=1),
        lambda folder: build_manifest(model, folder, **(constants or {})), verify, progress))

"""The tensor names each engine call feeds and fetches, resolved once from the manifest.

Every engine (onnxruntime's, OpenVINO's) runs the same three graphs through the same calls, so
the names come from one place: the manifest's state, feed and runtime bindings. No tensor name
or shape is written into an engine.
"""

from __future__ import annotations

from dataclasses import dataclass

from .errors import ModelError
from .manifest import GRAPH_NAMES, Manifest, split_binding


@dataclass(frozen=True)
class Bindings:
    """Input and output names of each graph call, in the order the engine passes values."""

    embed_inputs: tuple[str, ...]  # template crop, first search crop
    embed_outputs: tuple[str, ...]  # backbone states..., template, memory, previous, history
    n_backbone: int
    corr_search: str
    corr_state_inputs: tuple[str, ...]  # backbone states..., template, memory, previous
    corr_outputs: tuple[str, ...]  # correlation map, search feature, next backbone states...
    refine_inputs: tuple[str, ...]  # correlation map, history
    refine_outputs: tuple[str, ...]  # cls, quality, loc, next history


def resolve_bindings(m: Manifest) -> Bindings:
    """The names of every per-call tensor; ModelError (one line) if the manifest lacks one."""

    def tensor(binding: str, graph: str) -> str:
        g, t = split_binding(binding)
        if g != graph:
            raise ModelError(f"manifest binds {binding} where {graph} was expected")
        return t

    backbone = m.states("backbone")
    singles = {role: m.states(role) for role in ("template", "memory", "previous", "history")}
    if not backbone or any(len(v) != 1 for v in singles.values()):
        raise ModelError(
            "manifest state must hold backbone, template, memory, previous and history"
        )
    template, memory, previous, history = (singles[r][0] for r in singles)
    embed, corr, refine = GRAPH_NAMES
    try:
        corr_map_out, refine_map_in = next(
            (split_binding(src)[1], split_binding(dst)[1])
            for src, dst in m.feeds.items()
            if split_binding(src)[0] == corr and split_binding(dst)[0] == refine
        )
    except StopIteration:
        raise ModelError(f"manifest feeds nothing from {corr} into {refine}") from None
    return Bindings(
        embed_inputs=(
            tensor(m.runtime_inputs["template_crop"], embed),
            tensor(m.runtime_inputs["first_search_crop"], embed),
        ),
        embed_outputs=tuple(tensor(s.init, embed) for s in backbone) + tuple(
            tensor(s.init, embed) for s in (template, memory, previous, history)
        ),
        n_backbone=len(backbone),
        corr_search=tensor(m.runtime_inputs["search_crop"], corr),
        corr_state_inputs=tuple(tensor(s.input, corr) for s in backbone) + tuple(
            tensor(s.input, corr) for s in (template, memory, previous)
        ),
        corr_outputs=(
            corr_map_out,
            tensor(m.runtime_outputs["search_feature"], corr),
            *[tensor(s.next, corr) for s in backbone],
        ),
        refine_inputs=(refine_map_in, tensor(history.input, refine)),
        refine_outputs=tuple(
            tensor(m.runtime_outputs[r], refine) for r in ("cls", "quality", "loc")
        ) + (tensor(history.next, refine),),
    )

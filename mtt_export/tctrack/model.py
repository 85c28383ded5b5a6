"""TCTrack (``ModelBuilder_tctrack`` in test mode) as three tracking steps.

``embed_template`` / ``correlate`` / ``refine`` are TCTrack's ``template`` and ``track`` split
into the toolkit's three graphs, every piece of temporal state an explicit tensor in and out:
the two TAdaConv descriptor states, the template feature and the transformer's context.
Running them frame by frame computes what TCTrack's ``template(z, x)`` then ``track(x)`` calls
compute for one target.
"""

from __future__ import annotations

from torch import Tensor, nn

from ..backbone import TemporalAlexNet
from ..model import FEATURE_STRIDE, SEARCH_SIZE, TEMPLATE_SIZE, _feature_size
from .grader import TCTGrader

ARCHITECTURE = "tctrack"

__all__ = ["ARCHITECTURE", "FEATURE_STRIDE", "SEARCH_SIZE", "TEMPLATE_SIZE", "TCTrack"]


class TCTrack(nn.Module):
    """Keys ``backbone.*`` and ``grader.*``: a TCTrack checkpoint loads with ``strict=True``."""

    def __init__(self) -> None:
        super().__init__()
        self.backbone = TemporalAlexNet()
        self.grader = TCTGrader()

    @property
    def feature_size(self) -> int:
        return _feature_size(SEARCH_SIZE)

    @property
    def feature_offset(self) -> float:
        """Search-crop pixel of the first feature cell's centre (43 at 287)."""
        return (SEARCH_SIZE - 1 - FEATURE_STRIDE * (self.feature_size - 1)) / 2.0

    @property
    def template_feature_size(self) -> int:
        return _feature_size(TEMPLATE_SIZE)

    def embed_template(
        self, template_crop: Tensor, first_search_crop: Tensor
    ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> template feature, backbone state (2 tensors), context (TCTrack's ``template``)."""
        template, _ = self.backbone.step(template_crop, None)  # the template never advances
        feature, (state1, state2) = self.backbone.step(first_search_crop, None)
        return template, state1, state2, self.grader.initial_context(feature, template)

    def correlate(
        self, search_crop: Tensor, state1: Tensor, state2: Tensor, template: Tensor
    ) -> tuple[Tensor, Tensor, Tensor]:
        """-> correlation map, next backbone state (2 tensors)."""
        feature, (state1, state2) = self.backbone.step(search_crop, (state1, state2))
        return self.grader.correlation_map(feature, template), state1, state2

    def refine(self, corr_map: Tensor, context: Tensor) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """-> cls logits, quality logit, loc, next context."""
        return self.grader.refine(corr_map, context)

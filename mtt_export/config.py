"""Network hyper-parameters: the few numbers that fix every tensor shape of MT-Track."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields


@dataclass(frozen=True)
class ModelConfig:
    """Channel widths and depths of MT-Track (defaults are the paper's full-size network).

    ``width`` scales every channel count except the 3 input colours and keeps the transformer's
    head size fixed, so a reduced-width model (for training on a CPU) has the same structure.
    """

    backbone_channels: tuple[int, int, int, int, int] = (96, 256, 384, 384, 256)
    corr_channels: int = 192
    num_heads: int = 6
    filter_reduction: int = 2
    decoder_layers: int = 2
    head_convs: int = 4
    memory_length: int = 3

    @classmethod
    def scaled(cls, width: float) -> ModelConfig:
        """A config whose channel counts are the full-size ones times ``width``."""
        base = cls()
        heads = base.num_heads
        # The head count is kept; the head size follows the width.
        corr = max(1, int(round(base.corr_channels * width / heads))) * heads
        backbone = tuple(max(8, int(round(c * width))) for c in base.backbone_channels)
        return cls(backbone_channels=backbone, corr_channels=corr)  # type: ignore[arg-type]

    @property
    def feature_channels(self) -> int:
        """Channels of the backbone's output (the template and search features)."""
        return self.backbone_channels[-1]

    def to_dict(self) -> dict:
        d = asdict(self)
        d["backbone_channels"] = list(self.backbone_channels)
        return d

    @classmethod
    def from_dict(cls, d: dict) -> ModelConfig:
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(d) - known)
        if unknown:
            raise ValueError(f"unknown model config keys: {', '.join(unknown)}")
        d = dict(d)
        if "backbone_channels" in d:
            d["backbone_channels"] = tuple(int(c) for c in d["backbone_channels"])
        return cls(**d)

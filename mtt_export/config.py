"""Network hyper-parameters: the few numbers that fix every tensor shape of MT-Track."""

from __future__ import annotations

from dataclasses import asdict, dataclass, fields

# Beyond any MT-Track: a larger count in a config is damage, and building it would exhaust memory.
MAX_SIZE = 16384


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

    def __post_init__(self) -> None:
        # A config comes from a checkpoint file, so anything may be in it; torch would fail
        # deep inside a layer (an AssertionError for 5 heads of 192 channels) or build nonsense.
        channels = self.backbone_channels
        if not isinstance(channels, tuple) or len(channels) != 5:
            raise ValueError(f"backbone_channels must be 5 channel counts, got {channels!r}")
        for name, value, low in (
            *((f"backbone_channels[{i}]", c, 1) for i, c in enumerate(channels)),
            ("corr_channels", self.corr_channels, 1), ("num_heads", self.num_heads, 1),
            ("filter_reduction", self.filter_reduction, 1),
            ("decoder_layers", self.decoder_layers, 1), ("head_convs", self.head_convs, 0),
            ("memory_length", self.memory_length, 1),
        ):
            if isinstance(value, bool) or not isinstance(value, int):
                raise ValueError(f"{name} must be an integer, got {value!r}")
            if not low <= value <= MAX_SIZE:
                raise ValueError(f"{name} must lie in {low}..{MAX_SIZE}, got {value}")
        if self.corr_channels % self.num_heads:
            raise ValueError(f"corr_channels {self.corr_channels} is not divisible by "
                             f"num_heads {self.num_heads}")
        if self.filter_reduction > self.corr_channels:
            raise ValueError(f"filter_reduction {self.filter_reduction} is larger than "
                             f"corr_channels {self.corr_channels}")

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
            channels = d["backbone_channels"]
            if not isinstance(channels, list | tuple):
                raise ValueError(f"backbone_channels must be a list, got {channels!r}")
            d["backbone_channels"] = tuple(channels)
        return cls(**d)

"""Building, saving and loading MT-Track checkpoints, with one clear error per way they go bad."""

from __future__ import annotations

import io
import math
import os
import pickle
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path

import torch
from torch import nn

from mtt_runtime.atomic_output import write_bytes
from mtt_runtime.errors import MttError

from .config import ModelConfig
from .model import MTTrack

CHECKPOINT_FORMAT = "mtt-checkpoint"
# The parts MT-Track adds to the TCTrack lineage: a TCTrack checkpoint has none of them.
MTTRACK_ONLY_PREFIXES = ("grader.mtf.", "grader.transformer.")
_SHOWN = 3  # how many offending keys an error names


class CheckpointError(MttError):
    """A checkpoint that cannot be loaded; the message says why in one line."""


@dataclass
class LoadReport:
    """What a partial load did: keys left at their initial values and keys it ignored."""

    initialised: list[str] = field(default_factory=list)
    ignored: list[str] = field(default_factory=list)


def build_model(seed: int | None = None, config: ModelConfig | None = None) -> MTTrack:
    """A freshly initialised MT-Track in eval mode; a seed makes the weights reproducible."""
    if seed is None:
        return MTTrack(config).eval()
    state = torch.random.get_rng_state()
    try:
        torch.manual_seed(seed)
        return MTTrack(config).eval()
    finally:
        torch.random.set_rng_state(state)


def save_checkpoint(model: MTTrack, path: str | os.PathLike) -> Path:
    """Write ``{"format", "config", "state_dict"}`` atomically (a temp file renamed into place)."""
    path = Path(path)
    payload = {
        "format": CHECKPOINT_FORMAT,
        "config": model.config.to_dict(),
        "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()},
    }
    return _atomic_save(payload, path)


def _atomic_save(payload: dict, path: Path) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise CheckpointError(f"{path}: cannot create its folder ({exc.strerror or exc})") from None
    # Serialised in memory first: torch.save turns a failed write into a RuntimeError of its
    # own, while a plain write's OSError becomes atomic_open's one-line OutputError.
    buffer = io.BytesIO()
    torch.save(payload, buffer)
    write_bytes(path, buffer.getvalue(), "checkpoint")
    return path


def _read(path: Path) -> object:
    if not path.exists():
        raise CheckpointError(f"checkpoint not found: {path}")
    if path.is_dir():
        raise CheckpointError(f"checkpoint is a folder, not a file: {path}")
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        text = str(exc)
        if "Weights only load failed" in text:
            # torch names the offending global, e.g. "Unsupported global: GLOBAL os.system".
            culprit = next(
                (line.split("GLOBAL", 1)[1].strip().split()[0].rstrip(".,")
                 for line in text.splitlines() if "GLOBAL" in line),
                None,
            )
            if culprit is not None:
                raise CheckpointError(
                    f"refusing to load {path}: it holds pickled code ({culprit}), not only weights"
                ) from None
            # No global named: garbage the weights-only unpickler could not parse (random bytes).
            _, marker, rest = text.partition("WeightsUnpickler error:")
            detail = next((ln.strip() for ln in rest.splitlines() if ln.strip()), "")
            detail = detail if marker and detail else "unreadable pickle"
            raise CheckpointError(f"not a PyTorch checkpoint: {path} ({detail[:160]})") from None
        raise CheckpointError(f"not a PyTorch checkpoint: {path} ({_first_line(exc)})") from None
    except Exception as exc:  # torch raises many types for text, random bytes and truncation
        raise CheckpointError(f"not a PyTorch checkpoint: {path} ({_first_line(exc)})") from None


def _first_line(exc: BaseException) -> str:
    text = str(exc).strip().splitlines()
    return (text[0] if text else type(exc).__name__)[:160]


def _state_dict_of(
    obj: object, path: Path
) -> tuple[dict[str, torch.Tensor], ModelConfig | None]:
    """The state dict and the config saved with it (None: the checkpoint has none)."""
    config = None
    if isinstance(obj, Mapping) and "config" in obj and not isinstance(obj["config"],
                                                                        torch.Tensor):
        if not isinstance(obj["config"], Mapping):
            raise CheckpointError(f"checkpoint {path} has a bad model config: not a mapping "
                                  f"but {type(obj['config']).__name__}")
        try:
            config = ModelConfig.from_dict(dict(obj["config"]))
        except (TypeError, ValueError) as exc:
            raise CheckpointError(f"checkpoint {path} has a bad model config: {exc}") from None
    for key in ("state_dict", "model"):
        if isinstance(obj, Mapping) and isinstance(obj.get(key), Mapping):
            obj = obj[key]
            break
    if not isinstance(obj, Mapping) or not obj:
        raise CheckpointError(f"checkpoint {path} holds no state dict")
    bad = [k for k, v in obj.items() if not isinstance(v, torch.Tensor)]
    if bad:
        raise CheckpointError(
            f"checkpoint {path} is not a state dict: non-tensor entries {_names(bad)}"
        )
    state = {}
    for key, value in obj.items():
        name = str(key)
        if name.startswith("module."):  # saved from DataParallel / DistributedDataParallel
            name = name[len("module."):]
        state[name] = value
    return state, config


def infer_config(state: Mapping[str, torch.Tensor]) -> ModelConfig | None:
    """The config whose tensor shapes ``state`` has, read off the layers that fix each count
    (the head count, which no shape shows, kept at its default); None where they say nothing
    consistent. For state dicts saved without their config, such as a reduced-width model's."""
    def out_channels(key: str, axis: int = 0) -> int:
        return int(state[key].shape[axis])

    try:
        backbone = (out_channels("backbone.block1.0.weight"),
                    out_channels("backbone.block2.0.weight"),
                    out_channels("backbone.block3.0.weight"),
                    out_channels("backbone.temporalconv1.weight", 2),
                    out_channels("backbone.temporalconv2.weight", 2))
        corr = out_channels("grader.conv2.0.weight")
        reduce = out_channels("grader.transformer.decoder.0.filter.reduce.weight")
        # A TCTrack-lineage checkpoint has no memory fusion: the default length then.
        fused = (out_channels("grader.mtf.linear.weight", 1) if "grader.mtf.linear.weight" in state
                 else ModelConfig.memory_length * backbone[-1])
    except (KeyError, IndexError):
        return None
    layers = {k.split(".")[3] for k in state if k.startswith("grader.transformer.decoder.")}
    heads = [k for k in state if k.startswith("grader.convcls.") and k.endswith(".weight")
             and state[k].ndim == 4]
    try:
        return ModelConfig(backbone_channels=backbone, corr_channels=corr,
                           filter_reduction=max(1, corr // max(reduce, 1)),
                           decoder_layers=len(layers), head_convs=len(heads),
                           memory_length=fused // backbone[-1])
    except ValueError:
        return None


def _shape_problems(state: Mapping[str, torch.Tensor],
                    expected: Mapping[str, torch.Tensor]) -> list[str]:
    return [
        f"{k} {tuple(state[k].shape)} != {tuple(expected[k].shape)}"
        for k in state
        if k in expected and state[k].shape != expected[k].shape
    ]


def _names(keys: list[str]) -> str:
    shown = ", ".join(keys[:_SHOWN])
    return shown + (f" and {len(keys) - _SHOWN} more" if len(keys) > _SHOWN else "")


def load_checkpoint(
    path: str | os.PathLike, allow_partial: bool = False
) -> MTTrack | tuple[MTTrack, LoadReport]:
    """Load a checkpoint into a new MT-Track in eval mode.

    Accepts a raw state dict, ``{"state_dict": ...}`` or ``{"model": ...}``, with or without a
    ``module.`` prefix. ``allow_partial`` accepts a TCTrack-lineage checkpoint that has only the
    shared parts (backbone, conv2, heads): the MT-Track-only parts keep their initial values, and
    the call returns ``(model, LoadReport)`` saying which.
    """
    path = Path(path)
    state, config = _state_dict_of(_read(path), path)
    model, report = _load_mttrack(path, state, config, allow_partial)
    return (model, report) if allow_partial else model


def _load_mttrack(
    path: Path, state: dict[str, torch.Tensor], config: ModelConfig | None, allow_partial: bool
) -> tuple[MTTrack, LoadReport]:
    model = MTTrack(config).eval()
    expected = model.state_dict()
    if config is None and _shape_problems(state, expected):
        # No config saved with it: the shapes say which network it is (a reduced width), and
        # any key that still does not fit is reported against that network.
        inferred = infer_config(state)
        if inferred is not None and inferred != model.config:
            candidate = MTTrack(inferred).eval()
            if len(_shape_problems(state, candidate.state_dict())) < len(
                    _shape_problems(state, expected)):
                model = candidate
    report = _load_into(model, state, path, MTTRACK_ONLY_PREFIXES if allow_partial else None)
    return model, report


def _load_into(
    model: nn.Module, state: dict[str, torch.Tensor], path: Path,
    partial_prefixes: tuple[str, ...] | None = None,
) -> LoadReport:
    """Check ``state`` against ``model`` key by key (one-line errors naming the keys), then load.

    ``partial_prefixes``: keys under these may be missing (they keep their initial values) and
    unexpected keys are ignored; the report lists both. None loads strictly.
    """
    expected = model.state_dict()
    report = LoadReport()
    unexpected = [k for k in state if k not in expected]
    missing = [k for k in expected if k not in state]
    wrong_shape = _shape_problems(state, expected)
    if partial_prefixes is not None:
        report.ignored = unexpected
        report.initialised = [k for k in missing if k.startswith(partial_prefixes)]
        missing = [k for k in missing if not k.startswith(partial_prefixes)]
        unexpected = []
    if missing:
        raise CheckpointError(
            f"checkpoint {path} is missing {len(missing)} keys: {_names(missing)}"
        )
    if unexpected:
        raise CheckpointError(
            f"checkpoint {path} has {len(unexpected)} unexpected keys: {_names(unexpected)}"
        )
    if wrong_shape:
        raise CheckpointError(
            f"checkpoint {path} has {len(wrong_shape)} wrongly shaped keys: {_names(wrong_shape)}"
        )
    wrong_type = [
        f"{k} ({str(state[k].dtype).removeprefix('torch.')})"
        for k in state
        if k in expected and expected[k].is_floating_point() and not state[k].is_floating_point()
    ]
    if wrong_type:
        # load_state_dict would cast them: an int32 tensor of small weights becomes all zeros.
        raise CheckpointError(
            f"checkpoint {path} has {len(wrong_type)} weights that are not floating point: "
            f"{_names(wrong_type)}"
        )
    not_finite = [
        k for k, v in state.items()
        if k in expected and v.is_floating_point() and not bool(torch.isfinite(v).all())
    ]
    if not_finite:
        raise CheckpointError(
            f"checkpoint {path} has NaN or Inf in {len(not_finite)} weights: {_names(not_finite)}"
        )
    loadable = {k: v for k, v in state.items() if k in expected}
    model.load_state_dict(loadable, strict=partial_prefixes is None)
    return report


# ---- which network a checkpoint holds -------------------------------------------------------
ARCHITECTURES = ("mtt", "tctrack")
ARCHITECTURE_NAMES = {"mtt": "MT-Track", "tctrack": "TCTrack"}
# Keys only one of the two networks has (their shared parts: backbone, conv2, heads, and the
# transformer's final encoder norm). TCTrack's conv1 makes its first context; its transformer
# nests layers under encoder.layers / decoder.layers, MT-Track's does not.
_MARKERS = {
    "mtt": ("grader.mtf.", "grader.transformer.encoder.attn.", "grader.transformer.decoder.0."),
    "tctrack": ("grader.conv1.", "grader.transformer.encoder.layers.",
                "grader.transformer.decoder.layers."),
}


def architecture_evidence(keys: Iterable[str]) -> dict[str, str]:
    """For each architecture whose own keys occur, the first such key."""
    found: dict[str, str] = {}
    for key in keys:
        for arch, prefixes in _MARKERS.items():
            if arch not in found and key.startswith(prefixes):
                found[arch] = key
    return found


def detect_architecture(keys: Iterable[str]) -> str | None:
    """``"mtt"`` or ``"tctrack"`` from a state dict's keys; None if they show neither or both."""
    found = architecture_evidence(keys)
    return next(iter(found)) if len(found) == 1 else None


@dataclass
class LoadedCheckpoint:
    """A loaded network, which architecture it is, and whether the keys said so themselves."""

    architecture: str
    detected: str | None
    model: nn.Module
    report: LoadReport = field(default_factory=LoadReport)


def load_model(
    path: str | os.PathLike, arch: str | None = None, allow_partial: bool = False
) -> LoadedCheckpoint:
    """Load a checkpoint of either architecture; ``arch=None`` takes the one its keys show.

    Layouts as :func:`load_checkpoint`. A checkpoint whose keys show the other architecture
    than ``arch`` is refused in one line; one whose keys show neither loads as ``arch``
    (MT-Track by default), and the key comparison then names what does not fit.
    ``allow_partial`` is MT-Track's partial load of a TCTrack-lineage checkpoint (the shared
    parts only), so it implies ``arch="mtt"`` and does not combine with ``"tctrack"``.
    """
    if arch is not None and arch not in ARCHITECTURES:
        raise CheckpointError(f"unknown architecture {arch!r} (one of {', '.join(ARCHITECTURES)})")
    if allow_partial and arch == "tctrack":
        raise CheckpointError("a partial load fills MT-Track's own parts: it does not apply to "
                              "TCTrack, whose checkpoints load whole")
    path = Path(path)
    state, config = _state_dict_of(_read(path), path)
    evidence = architecture_evidence(state)
    detected = next(iter(evidence)) if len(evidence) == 1 else None
    chosen = arch or ("mtt" if allow_partial else detected or "mtt")
    if detected is not None and detected != chosen and not allow_partial:
        raise CheckpointError(
            f"checkpoint {path} holds {ARCHITECTURE_NAMES[detected]}, not "
            f"{ARCHITECTURE_NAMES[chosen]} (it has {evidence[detected]}): its architecture is "
            f"{detected!r}"
        )
    if chosen == "tctrack":
        from .tctrack.model import TCTrack

        model: nn.Module = TCTrack().eval()
        return LoadedCheckpoint(chosen, detected, model, _load_into(model, state, path))
    mtt, report = _load_mttrack(path, state, config, allow_partial)
    return LoadedCheckpoint(chosen, detected, mtt, report)


def save_state_dict(model: nn.Module, path: str | os.PathLike, **extra: object) -> Path:
    """Write ``{"state_dict": ..., **extra}`` atomically: the layout TCTrack's training saves
    (with ``epoch`` and ``optimizer`` beside it), which every loader here accepts."""
    path = Path(path)
    payload = {**extra, "state_dict": {k: v.detach().cpu() for k, v in model.state_dict().items()}}
    return _atomic_save(payload, path)


def exercise_weights(model: MTTrack, seed: int = 0, scale: float = 0.05) -> MTTrack:
    """Give the zero-initialised parameters (TAdaConv calibration, beta) random values.

    A freshly built model computes the temporal paths with zeros (beta = 0, identity
    calibration), so a parity check on it could not see a broken memory or TAdaConv state.
    """
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for conv in (model.backbone.temporalconv1, model.backbone.temporalconv2):
            for sub in (conv.temporalconv, conv.fc):
                fan_in = sub.weight[0].numel()
                sub.weight.copy_(torch.randn(sub.weight.shape, generator=gen) / math.sqrt(fan_in))
                sub.bias.copy_(torch.randn(sub.bias.shape, generator=gen) * scale)
        model.grader.mtf.beta.fill_(0.5)
    return model

"""Which numeric precision the network runs at, and what the machine offers for it.

``fp32``: the exported graphs as they are. ``bf16``: the same graphs in OpenVINO's CPU runtime
with its inference precision hint at bf16 (onnxruntime's OpenVINO execution provider takes only
FP32 on a CPU, so bf16 needs OpenVINO's own runtime). ``int8``: the statically quantized graphs
that ``mtt-export`` writes beside the fp32 ones. ``auto``: the fastest of those that this CPU
runs natively and the folder holds, measured (``auto_precision``).
"""

from __future__ import annotations

from collections.abc import Iterable
from types import ModuleType

from ..errors import InputError, MttError
from .cpu_features import NATIVE_BF16_FLAGS

PRECISIONS = ("fp32", "bf16", "int8")
AUTO = "auto"
# What --precision and precision= take: a variant, or auto to measure and choose one.
PRECISION_CHOICES = (*PRECISIONS, AUTO)
OPENVINO_EXTRA = "pip install '.[openvino]'"


class PrecisionError(InputError, ValueError):
    """An unknown or unusable precision: one line for the commands, a ValueError for the API."""


class MissingExtraError(MttError, ImportError):
    """An optional dependency that the requested precision needs is not installed."""


def check_precision(precision: str, what: str = "precision", auto: bool = True) -> str:
    """``precision`` if it is one of PRECISIONS (or ``auto``, unless ``auto`` is False), else
    PrecisionError naming ``what``."""
    allowed = PRECISION_CHOICES if auto else PRECISIONS
    if precision not in allowed:
        raise PrecisionError(
            f"{what} {precision!r}: not a precision (one of {', '.join(allowed)})"
        )
    return precision


def bf16_fallback_reason(flags: Iterable[str], capabilities: Iterable[str]) -> str | None:
    """Why bf16 would not run natively here (None: it would): the CPU flags lack both
    NATIVE_BF16_FLAGS, or OpenVINO's OPTIMIZATION_CAPABILITIES lacks BF16."""
    flags = set(flags)
    if not flags & set(NATIVE_BF16_FLAGS):
        return f"this CPU has neither {' nor '.join(NATIVE_BF16_FLAGS)}"
    if "BF16" not in set(capabilities):
        return "OpenVINO's CPU plugin does not list BF16 among its capabilities"
    return None


def import_openvino(precision: str) -> ModuleType:
    """The ``openvino`` module, or MissingExtraError in one line naming the extra."""
    try:
        import openvino
    except ImportError:
        raise MissingExtraError(
            f"precision {precision} runs on OpenVINO, which is not installed: {OPENVINO_EXTRA}"
        ) from None
    return openvino

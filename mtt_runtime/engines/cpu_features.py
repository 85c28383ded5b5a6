"""What this CPU can do fast: the instruction-set flags that decide which precision wins."""

from __future__ import annotations

import functools
from collections.abc import Iterable
from pathlib import Path

# The flags that decide between fp32, bf16 and int8 on x86: wide vectors, int8 dot products,
# native bf16 (AVX512-BF16, or AMX tiles), AMX int8.
SPEED_FLAGS = ("avx2", "avx512f", "avx512_vnni", "avx512_bf16", "amx_bf16", "amx_int8")
# Either flag means bf16 dot products in hardware; without both, bf16 is emulated and runs
# slower than fp32.
NATIVE_BF16_FLAGS = ("avx512_bf16", "amx_bf16")


@functools.cache
def cpu_flags(path: str = "/proc/cpuinfo") -> frozenset[str]:
    """The first CPU's feature flags as Linux reports them (empty where there are none)."""
    try:
        text = Path(path).read_text(encoding="utf-8", errors="replace")
    except OSError:
        return frozenset()
    for line in text.splitlines():
        key, _, value = line.partition(":")
        if key.strip() in ("flags", "Features"):
            return frozenset(value.split())
    return frozenset()


@functools.cache
def cpu_model(path: str = "/proc/cpuinfo") -> str:
    """The CPU's model name as Linux reports it (x86 says "model name"; ARM boards such as the
    Xavier say "Model" or "Hardware"); else Python's guess."""
    import platform

    try:
        with open(path, encoding="utf-8", errors="replace") as f:
            for line in f:
                key, _, value = line.partition(":")
                if key.strip() in ("model name", "Model", "Hardware") and value.strip():
                    return value.strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def native_bf16() -> bool:
    """Whether the CPU computes in bf16 natively (else bf16 is emulated, slower than fp32)."""
    return bool(set(NATIVE_BF16_FLAGS) & cpu_flags())


def speed_flags() -> list[str]:
    """Which of :data:`SPEED_FLAGS` this CPU has, in that order."""
    flags = cpu_flags()
    return [flag for flag in SPEED_FLAGS if flag in flags]


def speed_flags_text(present: Iterable[str]) -> str:
    """Every one of :data:`SPEED_FLAGS` with yes or no, for the line beside a speed figure."""
    have = set(present)
    return ", ".join(f"{flag} {'yes' if flag in have else 'no'}" for flag in SPEED_FLAGS)

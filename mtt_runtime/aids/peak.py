"""Sub-sample peak location shared by the response maps that place a box (the colour match's
and the correlation filter's)."""

from __future__ import annotations

__all__ = ["parabola_offset"]


def parabola_offset(a: float, b: float, c: float) -> float:
    """Sub-sample offset of a peak b between its neighbours a and c, from the parabola through
    the three (at most half a sample; 0 where the three are not a peak)."""
    d = a - 2.0 * b + c
    return 0.0 if d >= 0 else min(0.5, max(-0.5, 0.5 * (a - c) / d))

"""User-facing errors of the MT-Track runtime.

CLI contract: every error that is the user's to fix (a bad video, a bad argument, a bad model
folder) is raised as a subclass of :class:`MttError` whose message is one self-contained line.
The command-line entry points catch ``MttError``, print ``mtt: error: <message>`` on one line to
stderr and exit with status 2; anything else is a bug and keeps its traceback.
"""

from __future__ import annotations

import math


class MttError(Exception):
    """Base class of errors the user can fix; ``str(err)`` is the one-line message."""


class InputError(MttError):
    """Bad input video/frames/camera, or a bad argument (box, output path, option value)."""


class ModelError(MttError):
    """Bad model folder: missing or unreadable files, wrong format, mismatching metadata."""


class SettingError(InputError, ValueError):
    """A setting the model cannot take: one line for the commands, a ValueError for the API."""


def plain_float(text: str) -> float:
    """``float(text)``, except that digit separators (``1_0``, which ``float`` reads as 10) are a
    ValueError: in a box or an option they are a typo far more often than a number."""
    if "_" in text:
        raise ValueError(f"could not convert string to float: {text!r}")
    return float(text)


def finite_number(text: str, what: str) -> float:
    """``float(text)`` for a number the user typed; ``what`` names it in the one-line error
    (``"<what>='abc' is not a number"``, ``"<what> must be a finite number"``)."""
    try:
        value = plain_float(text)
    except ValueError:
        raise InputError(f"{what}={text!r} is not a number") from None
    if not math.isfinite(value):
        raise InputError(f"{what} must be a finite number")
    return value

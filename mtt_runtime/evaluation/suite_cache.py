"""Where rendered suites are cached, and how one is rendered without ever leaving half of it.

A suite's folder is complete when it holds ``.complete``; it is written into a staged folder
renamed into place, so an interrupted run or two runs at once never leave a folder a later run
would trust. The generated suites (``suite.py``) and the real-imagery ones
(``realdata/suites.py``) both render through :func:`render_cached`.
"""

from __future__ import annotations

import shutil
from collections.abc import Callable
from pathlib import Path

from mtt_runtime.atomic_output import staged_folder
from mtt_runtime.defaults import mtt_home
from mtt_runtime.errors import InputError

SUITES_DIR_NAME = "suites"
_COMPLETE = ".complete"


def default_cache_dir() -> Path:
    """``$MTT_HOME/suites`` (``~/.cache/mtt/suites``)."""
    return mtt_home() / SUITES_DIR_NAME


def render_cached(base: Path, target: Path, write_all: Callable[[Path], int]) -> Path:
    """``target``, made by ``write_all(work)`` (which returns how many sequences it wrote)
    unless a complete copy is there: into a temporary folder renamed when complete."""
    if (target / _COMPLETE).is_file():
        return target
    try:
        base.mkdir(parents=True, exist_ok=True)
        if target.exists() and not (target / _COMPLETE).is_file():
            shutil.rmtree(target)  # incomplete: made by hand, or by a copy interrupted midway
        # A second run that finishes first wins: its suite is the same, and may be in use.
        with staged_folder(target, replace_existing=False) as work:
            count = write_all(work)
            (work / _COMPLETE).write_text(f"{count} sequences\n", "utf-8")
    except OSError as exc:
        raise InputError(f"{base}: cannot write suite ({exc.strerror or exc})") from None
    return target

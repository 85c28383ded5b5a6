"""Where the runtime looks for a model when the user names none."""

from __future__ import annotations

import os
from pathlib import Path

from .errors import ModelError
from .manifest import MANIFEST_NAME

MODEL_ENV = "MTT_MODEL"
HOME_ENV = "MTT_HOME"


def mtt_home() -> Path:
    """``$MTT_HOME``, else ``~/.cache/mtt``: where ``make demo`` puts the model it builds."""
    return Path(os.environ.get(HOME_ENV) or Path.home() / ".cache" / "mtt")


def demo_model_dir() -> Path:
    return mtt_home() / "demo-model"


def resolve_model_dir(model: str | os.PathLike | None) -> Path:
    """``--model``, else ``$MTT_MODEL``, else the demo model; one-line error if there is none."""
    if model:
        return Path(model)
    if os.environ.get(MODEL_ENV):
        return Path(os.environ[MODEL_ENV])
    demo = demo_model_dir()
    if (demo / MANIFEST_NAME).is_file():
        return demo
    raise ModelError(
        f"no model given: pass --model DIR, set ${MODEL_ENV}, or run 'make demo' "
        f"(it builds one in {demo})"
    )

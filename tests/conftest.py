"""Shared fixtures: one seeded random model and one export per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

torch = pytest.importorskip("torch")


@pytest.fixture(scope="session")
def random_model():
    """Random weights in every part (temporal paths included), calibrated batch norms."""
    from mtt_export.random_init import seeded_random_model

    return seeded_random_model(seed=0)


@pytest.fixture(scope="session")
def fresh_model():
    """A freshly built model (training init: beta = 0, identity TAdaConv calibration)."""
    from mtt_export.checkpoint import build_model

    return build_model(seed=0)


@pytest.fixture(scope="session")
def checkpoint_path(random_model, tmp_path_factory) -> Path:
    from mtt_export.checkpoint import save_checkpoint

    return save_checkpoint(random_model, tmp_path_factory.mktemp("ckpt") / "random.pt")


@pytest.fixture(scope="session")
def model_dir(random_model, tmp_path_factory) -> Path:
    """The random model exported once (verification included) for every test that needs it."""
    from mtt_export.cli import _check_clip, _check_tau
    from mtt_export.export import export_model
    from mtt_export.verify import verify_export

    out = tmp_path_factory.mktemp("export") / "model"

    def verify(model, folder):
        frames, box = _check_clip(10)
        verify_export(model, folder, frames, box, tau=_check_tau())

    export_model(random_model, out, verify=verify)
    return out

"""Shared fixtures: one seeded random model and one export per test session."""

from __future__ import annotations

from pathlib import Path

import pytest

# Fixtures that need torch skip themselves where it is missing, so the torch-free tests
# (geometry, video, scoring) still run in a runtime-only environment.


@pytest.fixture(scope="session")
def random_model():
    """Random weights in every part (temporal paths included), calibrated batch norms."""
    pytest.importorskip("torch")
    from mtt_export.random_init import seeded_random_model

    return seeded_random_model(seed=0)


@pytest.fixture(scope="session")
def fresh_model():
    """A freshly built model (training init: beta = 0, identity TAdaConv calibration)."""
    pytest.importorskip("torch")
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


@pytest.fixture(scope="session")
def small_model():
    """The same network at a quarter of the width: for long sequences (16x fewer MACs)."""
    pytest.importorskip("torch")
    from mtt_export.config import ModelConfig
    from mtt_export.random_init import seeded_random_model

    return seeded_random_model(seed=1, config=ModelConfig.scaled(0.25))


@pytest.fixture(scope="session")
def small_checkpoint(small_model, tmp_path_factory) -> Path:
    from mtt_export.checkpoint import save_checkpoint

    return save_checkpoint(small_model, tmp_path_factory.mktemp("ckpt") / "small.pt")


@pytest.fixture(scope="session")
def small_model_dir(small_model, tmp_path_factory) -> Path:
    from mtt_export.export import export_model

    out = tmp_path_factory.mktemp("export") / "small"
    export_model(small_model, out)  # verified by the tests that use it
    return out


@pytest.fixture(scope="session")
def demo_dir(tmp_path_factory) -> Path:
    """The committed demo weights exported (fp32 only, the spec's tracking constants)."""
    pytest.importorskip("torch")
    from mtt_export.checkpoint import load_checkpoint
    from mtt_export.export import export_model

    out = tmp_path_factory.mktemp("demo") / "demo"
    export_model(load_checkpoint(Path(__file__).resolve().parents[1] / "weights" / "demo.pt"),
                 out)
    return out


@pytest.fixture(scope="session")
def parity_clip():
    """300 frames with motion, scale change and a distractor (for sequence parity)."""
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    return generate_clip(
        ClipSpec(frames=300, scale_change=0.4, distractor=True, camera_jitter=1.0, seed=11)
    )

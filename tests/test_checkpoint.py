"""Checkpoints: build, save, load, the accepted layouts, and one clear error per bad checkpoint.

The bad checkpoints run through the real command-line tools in a subprocess, so the tests see
exactly what a user sees: the exit code, the one line on stderr, and no traceback.
"""

from __future__ import annotations

import json
import os
import random
import shlex
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
import torch
from diskfull import file_size_limit

from mtt_export.checkpoint import (
    MTTRACK_ONLY_PREFIXES,
    CheckpointError,
    LoadReport,
    build_model,
    load_checkpoint,
    save_checkpoint,
)
from mtt_export.config import ModelConfig
from mtt_export.model import MTTrack

# The bad checkpoints hold a reduced-width network (its config saved with it): same keys and
# structure as the full-size one, a sixteenth of the bytes to write.
SMALL = ModelConfig.scaled(0.25)

# Keys a TCTrack checkpoint has and MT-Track does not (TCTrack's grader convolutions).
TCTRACK_ONLY = {
    "grader.conv1.0.weight": (192, 256, 3, 3),
    "grader.conv1.1.weight": (192,),
    "grader.conv3.0.weight": (192, 256, 3, 3),
}


# ---- helpers -------------------------------------------------------------------------------
def _crops(n: int, size: int, seed: int) -> torch.Tensor:
    gen = torch.Generator().manual_seed(seed)
    return torch.rand(n, 3, size, size, generator=gen) * 255


def _tracking_outputs(model: MTTrack) -> list[torch.Tensor]:
    """Every output of the three tracking steps on fixed random crops."""
    with torch.no_grad():
        t0, s1, s2, memory, previous, history = model.embed_template(
            _crops(1, 127, 1), _crops(1, 287, 2)
        )
        corr_map, feature, n1, n2 = model.correlate(
            _crops(1, 287, 3), s1, s2, t0, memory, previous
        )
        cls, quality, loc, history2 = model.refine(corr_map, history)
    return [t0, s1, s2, memory, previous, history, corr_map, feature, n1, n2,
            cls, quality, loc, history2]


def _state(model: MTTrack) -> dict[str, torch.Tensor]:
    return {k: v.detach().clone() for k, v in model.state_dict().items()}


def _assert_same_weights(model: MTTrack, expected: dict[str, torch.Tensor]) -> None:
    got = model.state_dict()
    assert got.keys() == expected.keys()
    for key, value in expected.items():
        assert torch.equal(got[key], value), key


def _tool(prog: str) -> list[str]:
    """The installed console script next to this interpreter, else the same entry point."""
    script = Path(sys.executable).with_name(prog)
    if script.is_file():
        return [str(script)]
    entry = {"mtt-checkpoint": "checkpoint_main", "mtt-export": "export_main"}[prog]
    return [sys.executable, "-c", f"from mtt_export.cli import {entry}; {entry}()"]


def _run(prog: str, *args: str | Path, cwd: Path) -> subprocess.CompletedProcess[str]:
    return subprocess.run(
        [*_tool(prog), *map(str, args)], cwd=cwd, capture_output=True, text=True, timeout=300
    )


def _assert_one_line_error(proc: subprocess.CompletedProcess[str], prog: str) -> str:
    """Exit code 2 and exactly one stderr line ``PROG: error: ...``; returns that line."""
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stderr.endswith("\n") and proc.stderr.count("\n") == 1, proc.stderr
    line = proc.stderr.rstrip("\n")
    assert line.startswith(f"{prog}: error: "), line
    return line


# ---- the bad checkpoints -------------------------------------------------------------------
class _RunsCode:
    """Pickles as a call of os.system: loading it without weights_only would run the command."""

    def __init__(self, command: str) -> None:
        self.command = command

    def __reduce__(self):
        return (os.system, (self.command,))


def _save(path: Path, state: dict) -> Path:
    torch.save({"config": SMALL.to_dict(), "state_dict": state}, path)
    return path


def _sentinel(folder: Path) -> Path:
    return folder / "PWNED"


def _malicious(folder: Path, state: dict[str, torch.Tensor]) -> Path:
    path = folder / "malicious.pt"
    payload = dict(state)
    command = f"echo pwned > {shlex.quote(str(_sentinel(folder)))}"
    payload["backbone.block1.0.weight"] = _RunsCode(command)
    return _save(path, payload)


def _tctrack_state(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """A TCTrack-lineage state dict: the shared parts only, plus TCTrack's own keys."""
    gen = torch.Generator().manual_seed(5)
    shared = {k: v for k, v in state.items() if not k.startswith(MTTRACK_ONLY_PREFIXES)}
    extra = {k: torch.randn(shape, generator=gen) for k, shape in TCTRACK_ONLY.items()}
    return {**shared, **extra}


def _poisoned(value: float) -> Callable[[Path, dict[str, torch.Tensor]], Path]:
    def make(folder: Path, state: dict[str, torch.Tensor]) -> Path:
        bad = dict(state)
        weight = bad["grader.cls2.weight"].clone()
        weight.view(-1)[7] = value
        bad["grader.cls2.weight"] = weight
        return _save(folder / "poisoned.pt", bad)

    return make


def _write(name: str, data: bytes | str) -> Callable[[Path, dict[str, torch.Tensor]], Path]:
    def make(folder: Path, state: dict[str, torch.Tensor]) -> Path:
        path = folder / name
        path.write_bytes(data.encode() if isinstance(data, str) else data)
        return path

    return make


def _truncated(folder: Path, state: dict[str, torch.Tensor]) -> Path:
    data = _save(folder / "whole.pt", state).read_bytes()
    path = folder / "truncated.pt"
    path.write_bytes(data[: len(data) // 2])
    return path


def _edited(edit: Callable[[dict], None]) -> Callable[[Path, dict[str, torch.Tensor]], Path]:
    def make(folder: Path, state: dict[str, torch.Tensor]) -> Path:
        bad = dict(state)
        edit(bad)
        return _save(folder / "edited.pt", bad)

    return make


def _drop_mttrack_parts(state: dict) -> None:
    tctrack = _tctrack_state(state)
    state.clear()
    state.update(tctrack)


def _add_unexpected(state: dict) -> None:
    state["grader.extra_head.weight"] = torch.zeros(4, SMALL.corr_channels, 3, 3)


def _reshape(state: dict) -> None:
    state["grader.cls1.weight"] = torch.zeros(3, SMALL.corr_channels, 3, 3)  # not (2, d, 3, 3)


# name -> (make the file, substrings its one-line error must contain). "{path}" is replaced by
# the checkpoint's path, "{system}" by the pickled name of os.system ("posix.system" on Linux).
BAD = {
    "missing_file": (lambda folder, state: folder / "nowhere.pt", ["not found", "{path}"]),
    "text": (_write("notes.pt", "this is a text file, not weights\n" * 20),
             ["not a PyTorch checkpoint", "{path}"]),
    "random_bytes": (_write("noise.pt", random.Random(0).randbytes(4096)),
                     ["not a PyTorch checkpoint", "{path}"]),
    "truncated": (_truncated, ["not a PyTorch checkpoint", "{path}"]),
    "pickled_code": (_malicious, ["pickled code", "{system}", "{path}"]),
    # A TCTrack checkpoint without --allow-partial: MT-Track's own parts are missing.
    "missing_keys": (_edited(_drop_mttrack_parts),
                     ["missing 49 keys", "grader.mtf.beta", "grader.mtf.linear.weight",
                      "and 46 more"]),
    "unexpected_keys": (_edited(_add_unexpected), ["unexpected", "grader.extra_head.weight"]),
    "wrong_shape": (_edited(_reshape),
                    ["wrongly shaped", "grader.cls1.weight",
                     f"(3, {SMALL.corr_channels}, 3, 3) != (2, {SMALL.corr_channels}, 3, 3)"]),
    "nan": (_poisoned(float("nan")), ["NaN or Inf", "grader.cls2.weight"]),
    "inf": (_poisoned(float("-inf")), ["NaN or Inf", "grader.cls2.weight"]),
}


def _int_weights(state: dict) -> None:
    # Small weights as int32 would load as an all-zero conv.
    state["grader.cls2.weight"] = state["grader.cls2.weight"].to(torch.int32)


def _with_config(config: object) -> Callable[[Path, dict[str, torch.Tensor]], Path]:
    def make(folder: Path, state: dict[str, torch.Tensor]) -> Path:
        torch.save({"config": config, "state_dict": state}, folder / "config.pt")
        return folder / "config.pt"

    return make


BAD["int_weights"] = (_edited(_int_weights),
                      ["not floating point", "grader.cls2.weight (int32)"])
BAD["five_heads"] = (_with_config({**SMALL.to_dict(), "num_heads": 5}),
                     ["bad model config", "corr_channels 48 is not divisible by num_heads 5"])
# Cases the Python API checks (their command line is the same code as BAD's).
BAD_CONFIGS = {
    "not_a_dict": ("notadict", "not a mapping but str"),
    "negative_heads": ({**SMALL.to_dict(), "num_heads": -1}, "num_heads must lie in 1.."),
    "bool_heads": ({**SMALL.to_dict(), "num_heads": True}, "num_heads must be an integer"),
    "three_channels": ({**SMALL.to_dict(), "backbone_channels": [24, 64, 96]},
                       "backbone_channels must be 5 channel counts"),
    "zero_memory": ({**SMALL.to_dict(), "memory_length": 0}, "memory_length must lie in"),
    "huge": ({**SMALL.to_dict(), "corr_channels": 10**9}, "corr_channels must lie in"),
}


def _expected(fragments: list[str], path: Path) -> list[str]:
    system = f"{os.system.__module__}.{os.system.__name__}"
    return [f.replace("{path}", str(path)).replace("{system}", system) for f in fragments]


@pytest.fixture(scope="module")
def state(random_model: MTTrack) -> dict[str, torch.Tensor]:
    return _state(random_model)


@pytest.fixture(scope="module")
def small_state() -> dict[str, torch.Tensor]:
    return _state(build_model(seed=3, config=SMALL))


# ---- building, saving, loading --------------------------------------------------------------
def test_seeded_build_is_reproducible_and_seeds_differ() -> None:
    rng_before = torch.random.get_rng_state()
    a, b, c = build_model(seed=0), build_model(seed=0), build_model(seed=1)
    assert torch.equal(torch.random.get_rng_state(), rng_before)  # the global RNG is untouched
    _assert_same_weights(b, _state(a))
    differ = [k for k, v in a.state_dict().items()
              if v.is_floating_point() and v.numel() > 1 and not torch.equal(v, c.state_dict()[k])]
    assert "backbone.block1.0.weight" in differ and "grader.cls1.weight" in differ
    assert not a.training and not build_model().training


def test_save_then_load_gives_the_same_network(random_model: MTTrack, tmp_path: Path) -> None:
    path = save_checkpoint(random_model, tmp_path / "sub" / "ckpt.pt")
    assert path == tmp_path / "sub" / "ckpt.pt" and path.is_file()
    assert [p.name for p in path.parent.iterdir()] == ["ckpt.pt"]  # no temp file left behind
    loaded = load_checkpoint(path)
    assert isinstance(loaded, MTTrack) and not loaded.training
    assert loaded.config == random_model.config
    _assert_same_weights(loaded, _state(random_model))
    for got, want in zip(_tracking_outputs(loaded), _tracking_outputs(random_model), strict=True):
        assert torch.equal(got, want)


def test_the_session_checkpoint_loads(checkpoint_path: Path, random_model: MTTrack) -> None:
    _assert_same_weights(load_checkpoint(checkpoint_path), _state(random_model))


def test_loads_with_weights_only(
    checkpoint_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    calls: list[dict] = []
    real_load = torch.load

    def spy(*args, **kwargs):
        calls.append(kwargs)
        return real_load(*args, **kwargs)

    monkeypatch.setattr(torch, "load", spy)
    load_checkpoint(checkpoint_path)
    assert calls and all(kw.get("weights_only") is True for kw in calls)


@pytest.mark.parametrize(
    "layout", ["raw", "state_dict", "model", "raw_module_prefix", "state_dict_module_prefix"]
)
def test_accepted_layouts(
    layout: str, state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    weights = dict(state)
    if layout.endswith("module_prefix"):
        weights = {f"module.{k}": v for k, v in weights.items()}
    if layout.startswith("state_dict"):
        payload: object = {"state_dict": weights, "epoch": 19}
    elif layout == "model":
        payload = {"model": weights, "optimizer": {"lr": torch.tensor(0.01)}}
    else:
        payload = weights
    torch.save(payload, tmp_path / "layout.pt")
    model = load_checkpoint(tmp_path / "layout.pt")
    _assert_same_weights(model, state)  # the same weights: the same outputs (see above)


# ---- every bad checkpoint: the Python API ---------------------------------------------------
@pytest.mark.parametrize("case", sorted(BAD))
def test_bad_checkpoint_raises_one_line_error(
    case: str, small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    make, fragments = BAD[case]
    path = make(tmp_path, small_state)
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(path)
    message = str(info.value)
    assert "\n" not in message
    for fragment in _expected(fragments, path):
        assert fragment in message, (fragment, message)
    assert not _sentinel(tmp_path).exists()


@pytest.mark.parametrize("case", sorted(BAD_CONFIGS))
def test_bad_model_config_is_a_checkpoint_error(
    case: str, small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    config, fragment = BAD_CONFIGS[case]
    with pytest.raises(CheckpointError, match="bad model config") as info:
        load_checkpoint(_with_config(config)(tmp_path, small_state))
    assert fragment in str(info.value) and "\n" not in str(info.value)


def test_a_raw_state_dict_of_another_width_loads_at_that_width(
    small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    torch.save(small_state, tmp_path / "raw.pt")  # no config saved with it
    model = load_checkpoint(tmp_path / "raw.pt")
    assert model.config == SMALL
    _assert_same_weights(model, small_state)
    # A key that fits no width is still named, against the width the others fit.
    bad = dict(small_state)
    _reshape(bad)
    torch.save(bad, tmp_path / "raw_bad.pt")
    with pytest.raises(CheckpointError, match=r"has 1 wrongly shaped keys: grader.cls1.weight"):
        load_checkpoint(tmp_path / "raw_bad.pt")


def test_other_non_checkpoints_are_refused(tmp_path: Path) -> None:
    torch.save([1, 2, 3], tmp_path / "list.pt")
    with pytest.raises(CheckpointError, match="holds no state dict"):
        load_checkpoint(tmp_path / "list.pt")
    torch.save({"a": torch.zeros(1), "b": 3}, tmp_path / "mixed.pt")
    with pytest.raises(CheckpointError, match="non-tensor entries b"):
        load_checkpoint(tmp_path / "mixed.pt")
    (tmp_path / "folder.pt").mkdir()
    with pytest.raises(CheckpointError, match="folder"):
        load_checkpoint(tmp_path / "folder.pt")


def test_errors_name_at_most_three_keys(
    small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    _save(tmp_path / "ckpt.pt", {k: v for k, v in small_state.items()
                                 if not k.startswith("grader.cls")})
    with pytest.raises(CheckpointError) as info:
        load_checkpoint(tmp_path / "ckpt.pt")
    assert str(info.value).endswith(
        "missing 4 keys: grader.cls1.weight, grader.cls1.bias, grader.cls2.weight and 1 more"
    )


# ---- every bad checkpoint: the command line -------------------------------------------------
@pytest.mark.parametrize("case", sorted(BAD))
def test_info_reports_bad_checkpoint_in_one_line(
    case: str, small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    make, fragments = BAD[case]
    path = make(tmp_path, small_state)
    line = _assert_one_line_error(_run("mtt-checkpoint", "info", path, cwd=tmp_path),
                                  "mtt-checkpoint")
    for fragment in _expected(fragments, path):
        assert fragment in line, (fragment, line)
    assert not _sentinel(tmp_path).exists()


@pytest.mark.parametrize("case", ["pickled_code", "nan"])
def test_export_refuses_bad_checkpoint_and_writes_nothing(
    case: str, small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    make, fragments = BAD[case]
    path = make(tmp_path, small_state)
    out = tmp_path / "out"
    before = sorted(p.name for p in tmp_path.iterdir())
    line = _assert_one_line_error(_run("mtt-export", path, out, cwd=tmp_path), "mtt-export")
    for fragment in _expected(fragments, path):
        assert fragment in line, (fragment, line)
    assert not out.exists()
    assert not _sentinel(tmp_path).exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == before  # not even a temp folder


def test_random_on_a_full_disk_is_one_line_and_keeps_the_old_file(tmp_path: Path) -> None:
    old = tmp_path / "ckpt.pt"
    old.write_bytes(b"an earlier checkpoint")
    proc = subprocess.run(
        [*_tool("mtt-checkpoint"), "random", str(old), "--width", "0.05", "--force"],
        cwd=tmp_path,
        capture_output=True, text=True, timeout=300, preexec_fn=file_size_limit(16384),
    )
    line = _assert_one_line_error(proc, "mtt-checkpoint")
    assert line == f"mtt-checkpoint: error: checkpoint {old}: cannot write (File too large)"
    assert list(tmp_path.iterdir()) == [old] and old.read_bytes() == b"an earlier checkpoint"



def test_random_refuses_an_existing_file_without_force(tmp_path: Path) -> None:
    old = tmp_path / "precious.pt"
    old.write_bytes(b"a trained checkpoint")
    line = _assert_one_line_error(
        _run("mtt-checkpoint", "random", old, "--width", "0.05", cwd=tmp_path),
        "mtt-checkpoint")
    assert line == f"mtt-checkpoint: error: {old} exists (use --force to replace it)"
    assert list(tmp_path.iterdir()) == [old] and old.read_bytes() == b"a trained checkpoint"
    forced = _run("mtt-checkpoint", "random", old, "--width", "0.05", "--force", cwd=tmp_path)
    assert forced.returncode == 0, forced.stderr
    assert old.read_bytes() != b"a trained checkpoint"

# ---- a TCTrack-lineage checkpoint ------------------------------------------------------------
@pytest.fixture(scope="module")
def tctrack_checkpoint(state: dict[str, torch.Tensor], tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("tctrack") / "tctrack.pth"
    torch.save({"epoch": 100, "state_dict": {f"module.{k}": v
                                             for k, v in _tctrack_state(state).items()}}, path)
    return path


def _mttrack_only(state: dict[str, torch.Tensor]) -> list[str]:
    return [k for k in state if k.startswith(MTTRACK_ONLY_PREFIXES)]


def test_partial_load_keeps_the_shared_weights(
    tctrack_checkpoint: Path, state: dict[str, torch.Tensor]
) -> None:
    with pytest.raises(CheckpointError, match="missing 49 keys"):
        load_checkpoint(tctrack_checkpoint)
    result = load_checkpoint(tctrack_checkpoint, allow_partial=True)
    assert isinstance(result, tuple)
    model, report = result
    assert isinstance(model, MTTrack) and isinstance(report, LoadReport) and not model.training
    assert report.initialised == _mttrack_only(state)
    assert sorted(report.ignored) == sorted(TCTRACK_ONLY)
    loaded = model.state_dict()
    shared = [k for k in state if not k.startswith(MTTRACK_ONLY_PREFIXES)]
    assert len(shared) == len(state) - 49
    for key in shared:
        assert torch.equal(loaded[key], state[key]), key
    # Left at initial values: beta starts at zero, so the MTF passes the template through.
    assert torch.equal(loaded["grader.mtf.beta"], torch.zeros(1))


def test_partial_load_still_needs_the_shared_parts(
    small_state: dict[str, torch.Tensor], tmp_path: Path
) -> None:
    tctrack = _tctrack_state(small_state)
    del tctrack["backbone.temporalconv2.weight"]
    _save(tmp_path / "ckpt.pt", tctrack)
    with pytest.raises(CheckpointError, match="missing 1 keys: backbone.temporalconv2.weight"):
        load_checkpoint(tmp_path / "ckpt.pt", allow_partial=True)


def test_info_allow_partial_lists_what_was_initialised(
    tctrack_checkpoint: Path, state: dict[str, torch.Tensor], random_model: MTTrack
) -> None:
    proc = _run("mtt-checkpoint", "info", "--allow-partial", tctrack_checkpoint,
                cwd=tctrack_checkpoint.parent)
    assert proc.returncode == 0, proc.stderr
    assert "Traceback" not in proc.stderr
    assert "49 MT-Track-only tensors left at their initial values" in proc.stderr
    listed = {line.strip() for line in proc.stderr.splitlines() if line.startswith("  ")}
    assert listed == set(_mttrack_only(state)) | set(TCTRACK_ONLY)
    info = json.loads(proc.stdout.strip().splitlines()[-1])
    assert info["params"] == sum(p.numel() for p in random_model.parameters())

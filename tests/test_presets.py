"""mtt-export --preset: the named tracking constants, the --constant flags over them, and the
one-line errors."""

from __future__ import annotations

import json
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch

from mtt_export.presets import PRESETS, preset_constants
from mtt_runtime.constants import TUNABLE_CONSTANTS, parse_constant_options
from mtt_runtime.manifest import MANIFEST_NAME, load_manifest

BIN = Path(sys.executable).parent
ROOT = Path(__file__).resolve().parent.parent

# The flags `make demo` passed before the preset named them; the preset must export the same.
DEMO_FLAGS = (
    "window_influence=0.15", "penalty_k=1", "lr=0.01", "motion_lead=0.75", "search_per_step=4",
    "camera_zoom=1", "box_refine=1", "min_size=4", "correlation_filter=1", "target_flow=1",
)


def _export(*args: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([str(BIN / "mtt-export"), *args], capture_output=True, text=True,
                          timeout=600)


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtt-export: error: "), proc.stderr
    return lines[0]


def _constants(folder: Path) -> dict:
    return json.loads((folder / MANIFEST_NAME).read_text())["constants"]


@pytest.mark.parametrize("name", sorted(PRESETS))
def test_every_preset_sets_tunable_constants_within_their_bounds(name: str) -> None:
    preset = PRESETS[name]
    assert preset.constants and preset.summary
    assert set(preset.constants) <= set(TUNABLE_CONSTANTS)
    parsed = parse_constant_options([f"{k}={v!r}" for k, v in preset.constants.items()])
    assert {k: values[0] for k, (_, values) in parsed.items()} == dict(preset.constants)


def test_constant_flags_override_the_preset_and_keep_the_rest() -> None:
    merged = preset_constants("demo", {"lr": 0.05, "tau": 2.0})
    assert merged["lr"] == 0.05 and merged["tau"] == 2.0
    assert {k: v for k, v in merged.items() if k not in ("lr", "tau")} == {
        k: v for k, v in PRESETS["demo"].constants.items() if k != "lr"}
    assert preset_constants(None, {"lr": 0.05}) == {"lr": 0.05}


def test_the_demo_preset_exports_what_its_flags_export(small_checkpoint: Path,
                                                           tmp_path: Path) -> None:
    by_flags = tmp_path / "flags"
    proc = _export(str(small_checkpoint), str(by_flags), "--no-check", "--precision", "fp32",
                   *(arg for flag in DEMO_FLAGS for arg in ("--constant", flag)))
    assert proc.returncode == 0, proc.stderr
    by_preset = tmp_path / "preset"
    proc = _export(str(small_checkpoint), str(by_preset), "--no-check", "--precision", "fp32",
                   "--preset", "demo")
    assert proc.returncode == 0, proc.stderr
    assert _constants(by_preset) == _constants(by_flags)
    assert load_manifest(by_preset).constants == load_manifest(by_flags).constants
    # The export says which constants it set, and where they came from.
    line = next(ln for ln in proc.stderr.splitlines() if ln.startswith("constants: "))
    assert "preset demo" in line and "target_flow=1" in line and "window_influence=0.15" in line


def test_a_constant_flag_overrides_the_preset_in_the_manifest(small_checkpoint: Path,
                                                              tmp_path: Path) -> None:
    out = tmp_path / "model"
    proc = _export(str(small_checkpoint), str(out), "--no-check", "--precision", "fp32",
                   "--preset", "demo", "--constant", "target_flow=0", "--constant", "lr=0.05")
    assert proc.returncode == 0, proc.stderr
    constants = load_manifest(out).constants
    assert constants.target_flow == 0 and constants.lr == 0.05
    demo = PRESETS["demo"].constants
    assert constants.window_influence == demo["window_influence"]
    assert constants.min_size == demo["min_size"] and constants.camera_zoom == demo["camera_zoom"]


def test_an_unknown_preset_is_one_line_naming_the_presets(small_checkpoint: Path,
                                                          tmp_path: Path) -> None:
    out = tmp_path / "model"
    line = _one_line_error(_export(str(small_checkpoint), str(out), "--preset", "fast"))
    assert "--preset" in line and "'fast'" in line
    for name in PRESETS:
        assert f"'{name}'" in line
    assert not out.exists()


def test_a_preset_for_another_network_is_refused_in_one_line(tmp_path: Path) -> None:
    from mtt_export.tctrack.random_init import seeded_random_tctrack

    checkpoint = tmp_path / "tctrack.pth"
    torch.save({"state_dict": seeded_random_tctrack(seed=0).state_dict()}, checkpoint)
    out = tmp_path / "model"
    line = _one_line_error(_export(str(checkpoint), str(out), "--preset", "demo"))
    assert "--preset demo is for MT-Track checkpoints" in line and "TCTrack" in line
    assert not out.exists()


def test_help_names_the_presets() -> None:
    proc = _export("--help")
    assert proc.returncode == 0
    text = " ".join(proc.stdout.split())
    for name, preset in PRESETS.items():
        assert f"{name}: {' '.join(preset.summary.split())}" in text
    assert "--preset demo" in text


def test_the_makefile_exports_the_demo_with_the_preset() -> None:
    """The demo's constants live in the preset only: each export of the demo model names it."""
    makefile = (ROOT / "Makefile").read_text()
    exports = [ln for ln in makefile.splitlines() if "mtt-export" in ln and "DEMO_WEIGHTS" in ln]
    assert exports and all("--preset demo" in ln for ln in exports)
    for path in (ROOT / "Makefile", ROOT / "README.md", ROOT / "weights" / "README.md"):
        text = path.read_text()
        copied = [flag for flag in DEMO_FLAGS if re.search(rf"{flag}\b", text)]
        assert len(copied) < len(DEMO_FLAGS) // 2, (path, copied)

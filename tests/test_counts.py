"""benchmarks/counts.py: the paper's thop convention reproduced, and the true counts beside it."""

from __future__ import annotations

import importlib
import importlib.util
import json
from pathlib import Path

import pytest

from mtt_export.model import MTTrack

pytest.importorskip("thop")


def _counts_module():
    """``benchmarks.counts``; loaded from its file where the repository root is not on sys.path
    (the console-script pytest does not put it there)."""
    try:
        return importlib.import_module("benchmarks.counts")
    except ModuleNotFoundError:
        path = Path(__file__).resolve().parents[1] / "benchmarks" / "counts.py"
        spec = importlib.util.spec_from_file_location("benchmarks_counts", path)
        assert spec is not None and spec.loader is not None
        module = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(module)
        return module


_counts = _counts_module()
PAPER = _counts.PAPER
main = _counts.main
paper_convention_counts = _counts.paper_convention_counts
true_param_count = _counts.true_param_count


@pytest.fixture(scope="module")
def convention(fresh_model: MTTrack) -> tuple[int, int]:
    return paper_convention_counts(fresh_model)


def test_paper_convention_macs_match_the_paper(convention: tuple[int, int]) -> None:
    macs, _ = convention
    assert abs(macs - 4.50e9) / 4.50e9 <= 0.02, macs
    assert PAPER["MT-Track"]["macs"] == 4.50e9


def test_paper_convention_params_in_the_spec_range(convention: tuple[int, int]) -> None:
    _, params = convention
    assert 6.0e6 <= params <= 6.6e6, params


def test_true_params_exceed_the_paper_convention(
    fresh_model: MTTrack, convention: tuple[int, int]
) -> None:
    true = true_param_count(fresh_model)
    assert true == sum(p.numel() for p in fresh_model.parameters())
    backbone = fresh_model.backbone
    tada = backbone.temporalconv1.weight.numel() + backbone.temporalconv2.weight.numel()
    # thop cannot see TAdaConv's own weights (a functional conv) nor the attention projections.
    assert true - convention[1] >= tada


def test_profiling_leaves_the_model_untouched(fresh_model: MTTrack) -> None:
    keys = list(fresh_model.state_dict())
    training = fresh_model.training
    paper_convention_counts(fresh_model, seed=1)
    assert list(fresh_model.state_dict()) == keys
    assert not any(hasattr(m, "total_ops") for m in fresh_model.modules())
    assert fresh_model.training == training


def test_json_report(tmp_path: Path, capsys: pytest.CaptureFixture[str],
                     fresh_model: MTTrack, convention: tuple[int, int]) -> None:
    out = tmp_path / "counts.json"
    assert main(["--seed", "0", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    assert report["paper_convention"] == {"macs": convention[0], "params": convention[1]}
    assert report["true"] == {"params": true_param_count(fresh_model)}
    table = capsys.readouterr().out
    assert table.startswith("| ") and "paper convention" in table and "6.100 M" in table


def test_true_macs_from_an_export(
    model_dir: Path, tmp_path: Path, convention: tuple[int, int]
) -> None:
    from mtt_runtime.manifest import load_manifest

    out = tmp_path / "counts.json"
    assert main(["--json", str(out), "--model-dir", str(model_dir)]) == 0
    report = json.loads(out.read_text())
    graphs = json.loads((model_dir / "manifest.json").read_text())["graphs"]
    expected = graphs["temporal_correlation"]["macs"] + graphs["mutual_transformer"]["macs"]
    assert report["true"]["macs"] == expected == load_manifest(model_dir).total_macs()
    # The graphs count what thop misses: TAdaConv's conv, attention and correlation products.
    assert report["true"]["macs"] > convention[0]


def test_bad_model_dir_is_one_line_error(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["--model-dir", str(tmp_path / "nowhere")]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("counts.py: error: model folder not found")


# thop 0.1.1's profile of TCTrack's own per-frame step (its public code, measured once).
TCTRACK_THOP_MACS = 4_507_580_000
TCTRACK_THOP_PARAMS = 6_257_801


def test_counts_reproduce_the_papers_tctrack_row(tmp_path: Path) -> None:
    out = tmp_path / "counts.json"
    assert main(["--arch", "tctrack", "--json", str(out)]) == 0
    report = json.loads(out.read_text())
    macs, params = report["paper_convention"]["macs"], report["paper_convention"]["params"]
    assert abs(macs - 4.51e9) / 4.51e9 <= 0.005 and abs(params - 6.26e6) / 6.26e6 <= 0.005
    # thop sees the modules TCTrack's code runs, less its TAdaConv pooling module (a mean here).
    assert params == TCTRACK_THOP_PARAMS
    assert abs(macs - TCTRACK_THOP_MACS) / TCTRACK_THOP_MACS < 2e-4
    assert report["architecture"] == "tctrack" and report["true"]["params"] == 10_396_426

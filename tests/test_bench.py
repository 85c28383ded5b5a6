"""The benchmark's figure computations (``mtt_runtime.profiler.bench``,
``benchmarks/run_bench.py``) and ``mtt-bench`` end to end.

The figures are checked on tiny hand-computed inputs; the one real run is a few frames of the
quarter-width model in an interpreter where torch cannot be imported. No test asserts a speed:
the timings of a shared CI machine say nothing.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import pytest
from click.testing import CliRunner
from torchless import run_without_torch

from mtt_runtime.errors import InputError
from mtt_runtime.manifest import GraphSpec
from mtt_runtime.profiler.bench import (
    FLOPS_PER_MAC,
    UNITS,
    BenchResult,
    FrameLoop,
    Samples,
    StageSummary,
    gflops_per_s,
    median_overhead,
    overhead_ratio,
    percentile,
    speed_ratio,
    target_boxes,
    targets_per_s,
)
from mtt_runtime.profiler.cli import bench_main, resolve_provider
from mtt_runtime.tracker import STAGES, TrackResult

REQUIRED_TOP = {"fps", "targets_per_s", "overhead", "stages", "graphs"}


# ---- percentiles and stage summaries ------------------------------------------------------------


@pytest.mark.parametrize(
    ("values", "q", "expected"),
    [
        ([1, 2, 3, 4], 50, 2.5),  # rank 1.5: halfway between 2 and 3
        ([1, 2, 3, 4], 90, 3.7),  # rank 2.7: 3 + 0.7 * (4 - 3)
        ([4, 1, 3, 2], 90, 3.7),  # order of the input does not matter
        ([1, 2, 3, 4, 5], 50, 3.0),  # odd count: the middle value
        ([10, 20, 30, 40, 50, 60, 70, 80, 90, 100], 90, 91.0),  # rank 8.1
        ([7], 50, 7.0),
        ([7], 90, 7.0),
        ([1, 2, 3], 0, 1.0),
        ([1, 2, 3], 100, 3.0),
    ],
)
def test_percentile_matches_hand_computed_values(values, q, expected) -> None:
    assert percentile(values, q) == pytest.approx(expected)


def test_percentile_rejects_no_values_and_bad_q() -> None:
    with pytest.raises(ValueError):
        percentile([], 50)
    with pytest.raises(ValueError):
        percentile([1.0], 101)
    with pytest.raises(ValueError):
        percentile([1.0], -1)


def test_stage_summary_is_in_milliseconds() -> None:
    s = StageSummary.from_seconds([0.004, 0.001, 0.003, 0.002])
    assert (s.p50_ms, s.p90_ms, s.mean_ms, s.samples) == pytest.approx((2.5, 3.7, 2.5, 4))
    assert set(s.to_dict()) >= {"p50_ms", "p90_ms"}


# ---- rates and ratios -----------------------------------------------------------------------


def test_gflops_counts_two_flops_per_mac() -> None:
    assert FLOPS_PER_MAC == 2
    assert gflops_per_s(1e9, 0.5) == pytest.approx(4.0)  # 2e9 FLOPs in half a second
    assert gflops_per_s(3e6, 1e-3) == pytest.approx(6.0)
    with pytest.raises(ValueError):
        gflops_per_s(1e9, 0.0)


def test_overhead_is_frame_time_over_graph_time() -> None:
    assert overhead_ratio(0.11, 0.10) == pytest.approx(1.1)
    # Per-frame ratios 1.1, 1.2, 1.0: the median is 1.1 (a ratio of totals would be 4.4/3.9).
    assert median_overhead([1.1, 2.4, 0.9], [1.0, 2.0, 0.9]) == pytest.approx(1.1)
    with pytest.raises(ValueError):
        overhead_ratio(0.1, 0.0)
    with pytest.raises(ValueError):
        median_overhead([0.1, 0.2], [0.1])


def test_targets_per_second_and_speed_ratio() -> None:
    assert targets_per_s(8, 0.5) == pytest.approx(16.0)
    assert targets_per_s(1, 0.04) == pytest.approx(25.0)
    assert speed_ratio(0.3, 0.1) == pytest.approx(3.0)  # 0.1 s instead of 0.3 s: 3x faster
    with pytest.raises(ValueError):
        speed_ratio(0.3, 0.0)
    # The batched/one-by-one figure is a ratio of targets/s: 8 in 0.4 s vs 8 in 0.6 s.
    assert targets_per_s(8, 0.4) / targets_per_s(8, 0.6) == pytest.approx(1.5)


# ---- a result from made-up samples ------------------------------------------------------------


def _graphs() -> dict[str, GraphSpec]:
    def spec(macs: int, params: int) -> GraphSpec:
        return GraphSpec("g.onnx", "0" * 64, (), (), macs, params)

    return {"template_embed": spec(5_000_000, 10), "temporal_correlation": spec(3_000_000, 20),
            "mutual_transformer": spec(1_000_000, 30)}


class _Manifest:
    graphs = _graphs()


def _samples() -> Samples:
    """Four frames of 2 targets: graphs 3 ms + 1 ms, frames 4.4 ms (overhead 1.1)."""
    s = Samples()
    s.frame = [0.0044] * 4
    s.stages = {"crop": [0.0002] * 4, "temporal_correlation": [0.003] * 4,
                "mutual_transformer": [0.001] * 4, "decode_update": [0.0002] * 4}
    s.init = [0.01, 0.02]
    return s


def test_result_from_samples_computes_every_figure() -> None:
    r = BenchResult.from_samples(_samples(), _Manifest(), {"targets": 2})
    assert r.frame.p50_ms == pytest.approx(4.4)
    assert r.fps == pytest.approx(1e3 / 4.4)
    assert r.targets_per_s == pytest.approx(2e3 / 4.4)
    assert r.overhead == pytest.approx(1.1)
    assert r.overhead_mean == pytest.approx(1.1)
    # 2 targets x 3e6 MACs x 2 FLOPs in 3 ms = 4 GFLOP/s; 2 x 1e6 x 2 in 1 ms = 4 GFLOP/s.
    assert r.graphs["temporal_correlation"].gflops_per_s == pytest.approx(4.0)
    assert r.graphs["mutual_transformer"].gflops_per_s == pytest.approx(4.0)
    assert r.graphs["template_embed"].gflops_per_s is None  # once per track, not per frame
    assert r.init_ms == pytest.approx(15.0)


def test_result_json_has_every_required_key() -> None:
    doc = json.loads(BenchResult.from_samples(_samples(), _Manifest(), {"targets": 2}).to_json())
    assert REQUIRED_TOP <= set(doc)
    assert set(doc["stages"]) == set(STAGES)
    assert all({"p50_ms", "p90_ms"} <= set(v) for v in doc["stages"].values())
    assert all({"macs", "params", "gflops_per_s", "flops"} <= set(v)
               for v in doc["graphs"].values())
    assert doc["graphs"]["temporal_correlation"]["flops"] == 6_000_000
    assert "2 FLOPs" in doc["units"]["flops"] and doc["units"] == UNITS


def test_result_without_frames_is_an_error() -> None:
    with pytest.raises(ValueError):
        BenchResult.from_samples(Samples(), _Manifest(), {"targets": 1})


# ---- the frame loop on a stand-in tracker ----------------------------------------------------


class _FakeTracker:
    """Records calls; each target's advance reports fixed stage times."""

    def __init__(self) -> None:
        self.starts: list[int] = []
        self.advances: list[int] = []

    def start(self, frame, boxes):
        self.starts.append(len(boxes))
        return [object() for _ in boxes]

    def advance(self, frame, states):
        self.advances.append(len(states))
        timings = dict(zip(STAGES, (0.001, 0.002, 0.003, 0.004), strict=True))
        return list(states), [TrackResult((0, 0, 1, 1), 0.0, False, timings) for _ in states]


@pytest.mark.parametrize("batched", [True, False])
def test_frame_loop_times_warmup_apart_and_sums_one_by_one(batched: bool) -> None:
    import numpy as np

    frames = [np.zeros((40, 40, 3), np.uint8)] * 3
    tracker = _FakeTracker()
    loop = FrameLoop(tracker, frames, target_boxes((10, 10, 8, 8), 3, (40, 40)), batched)
    samples = loop.run(frames=5, warmup=2)
    assert len(samples.frame) == 5 and all(len(v) == 5 for v in samples.stages.values())
    calls = 1 if batched else 3
    assert tracker.starts == ([3] if batched else [1, 1, 1])
    assert len(tracker.advances) == 7 * calls  # warm-up frames ran, untimed
    per_frame = 0.002 * (1 if batched else 3)
    assert samples.stages["temporal_correlation"] == pytest.approx([per_frame] * 5)
    assert samples.graph_seconds() == pytest.approx([2.5 * per_frame] * 5)


def test_target_boxes_are_distinct_and_inside_the_frame() -> None:
    boxes = target_boxes((1, 2, 30, 20), 8, (60, 80, 3))
    assert len(set(boxes)) == 8 and boxes[0] == (1, 2, 30, 20)
    for x, y, w, h in boxes:
        assert 0 <= x <= 80 - w and 0 <= y <= 60 - h and (w, h) == (30, 20)


# ---- the suite's comparisons (benchmarks/run_bench.py) ----------------------------------------


def _result(frame_ms: float, targets: int = 1, tc_ms: float | None = None) -> BenchResult:
    tc = (frame_ms * 0.8 if tc_ms is None else tc_ms) / 1e3
    s = Samples()
    s.frame = [frame_ms / 1e3] * 3
    s.stages = {"crop": [0.0] * 3, "temporal_correlation": [tc] * 3,
                "mutual_transformer": [frame_ms * 0.15 / 1e3] * 3, "decode_update": [0.0] * 3}
    return BenchResult.from_samples(s, _Manifest(), {"targets": targets})


def test_suite_comparisons_and_targets() -> None:
    pytest.importorskip("torch")
    from benchmarks import run_bench

    results = {
        "runtime": _result(100), "reference": _result(250),
        "runtime_1t": _result(150), "reference_1t": _result(300),
        "opt_disable": _result(200), "opt_basic": _result(125), "opt_extended": _result(80),
        "batched_4": _result(300, 4), "one_by_one_4": _result(400, 4),
        "batched_8": _result(500, 8), "one_by_one_8": _result(800, 8),
        "spin": _result(200),
        "bf16_1t": _result(40), "bf16_2t": _result(18), "bf16_batched_8": _result(100, 8),
        "int8_1t": _result(75), "int8_2t": _result(50), "int8_batched_8": _result(250, 8),
    }
    assert {c.name for c in run_bench.plan(2)} == set(results)
    assert {c.name for c in run_bench.plan(2, with_openvino=False)} == {
        k for k in results if not k.startswith(("bf16", "int8"))}
    comp = run_bench.comparisons(results, main_threads=2)
    assert comp["speedup_vs_reference"]["2"]["frame"] == pytest.approx(2.5)
    assert comp["speedup_vs_reference"]["1"]["frame"] == pytest.approx(2.0)
    assert comp["threads"]["runtime"]["scaling"] == pytest.approx(1.5)  # 150 ms -> 100 ms
    assert comp["targets"]["8"]["ratio"] == pytest.approx(1.6)  # 800 ms / 500 ms
    assert comp["targets"]["1"]["ratio"] == pytest.approx(1.0)
    assert comp["optimization"]["best"] == "extended"
    assert comp["optimization"]["best_vs_disable"] == pytest.approx(2.5)
    assert comp["optimization"]["best_vs_all"] == pytest.approx(1.25)
    assert comp["overhead"] == pytest.approx(1 / 0.95)
    assert comp["spinning_on"]["shipped_vs_spinning"] == pytest.approx(2.0)
    bf16 = comp["precision"]["bf16"]
    assert bf16["vs_fp32"] == pytest.approx({"1": 150 / 40, "2": 100 / 18})
    assert bf16["batched_8_targets_per_s"] == pytest.approx(80.0)
    assert comp["precision"]["int8"]["vs_reference"]["2"] == pytest.approx(5.0)
    rows = run_bench.check_targets(results, comp, main_threads=2)
    assert [r["target"].split(" ")[0] for r in rows] == ["fp32", "bf16", "bf16", "overhead"]
    assert [r["met"] for r in rows] == [True, True, True, False]  # 1.053 > 1.05
    results["reference"] = _result(120)
    results["bf16_2t"] = _result(40)
    comp = run_bench.comparisons(results, main_threads=2)
    rows = run_bench.check_targets(results, comp, main_threads=2)
    assert [r["met"] for r in rows] == [False, False, False, False]
    assert rows[0]["value"] == pytest.approx(1.2) and "Spinning on" in rows[0]["note"]
    assert rows[1]["value"] == pytest.approx(2.5) and "temporal_correlation" in rows[1]["note"]


def test_profile_summary_keeps_the_last_runs_by_op_type() -> None:
    pytest.importorskip("torch")
    from benchmarks import run_bench

    def node(ts: int, op: str, dur: int) -> dict:
        return {"cat": "Node", "name": f"n{ts}_kernel_time", "ts": ts, "dur": dur,
                "args": {"op_name": op}}

    events = [
        {"cat": "Session", "name": "model_run", "ts": 0, "dur": 100},  # warm-up run: dropped
        node(1, "Conv", 5000),
        {"cat": "Session", "name": "model_run", "ts": 100, "dur": 10},
        node(101, "Conv", 3000), node(102, "Add", 1000),
        {"cat": "Session", "name": "model_run", "ts": 200, "dur": 10},
        node(201, "Conv", 5000), node(202, "Add", 1000),
        {"cat": "Node", "name": "n203_fence_before", "ts": 203, "dur": 999},  # not kernel time
    ]
    ops = run_bench.summarize_profile(events, last_runs=2)
    assert ops == pytest.approx({"Conv": 4.0, "Add": 1.0})  # ms per run
    assert list(ops) == ["Conv", "Add"]  # largest first
    assert run_bench.conv_share({"temporal_correlation": ops}) == pytest.approx(0.8)
    assert math.isnan(run_bench.conv_share({}))
    table = run_bench.profile_markdown({"g": ops}, top=1)
    assert "| g | Conv | 4.00 | 80.0% |" in table and "other (1 op types)" in table


def test_busy_machine_gets_a_warning() -> None:
    pytest.importorskip("torch")
    from benchmarks import run_bench

    def report(*shares: float | None) -> dict:
        return {"load_average": {"rounds": [{"other_processes_cpu_share": v} for v in shares]}}

    assert run_bench.busy_warning(report(0.01, 0.05, None)) == ""
    assert "up to 40%" in run_bench.busy_warning(report(0.01, 0.4))


def test_other_processes_share_of_the_cpus() -> None:
    from mtt_runtime.profiler.bench import CpuMeter, others_share

    # 2 cores for 10 s = 20 CPU-seconds; 15 busy of which 5 ours: others used 50%.
    assert others_share(15.0, 5.0, 10.0, 2) == pytest.approx(0.5)
    assert others_share(4.0, 5.0, 10.0, 2) == 0.0  # rounding of the tick counters: never < 0
    with pytest.raises(ValueError):
        others_share(1.0, 0.0, 0.0, 2)
    share = CpuMeter().share()
    if Path("/proc/stat").is_file():  # Linux: the counters must be read, not skipped
        assert share is not None and 0.0 <= share <= 1.0


def test_markdown_table_and_readme_section(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from benchmarks import run_bench

    table = run_bench.md_table(("a", "b"), [(1, 2.5)])
    assert table.splitlines() == ["| a | b |", "|---|---:|", "| 1 | 2.5 |"]
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{run_bench.README_BEGIN}\nold\n{run_bench.README_END}\nend\n")
    run_bench.update_readme(readme, "new table")
    assert readme.read_text() == (
        f"top\n{run_bench.README_BEGIN}\nnew table\n{run_bench.README_END}\nend\n"
    )
    (tmp_path / "plain.md").write_text("no markers\n")
    with pytest.raises(ValueError):
        run_bench.update_readme(tmp_path / "plain.md", "x")


def test_variant_accuracy_bounds_only_the_loss_against_fp32() -> None:
    """A variant above fp32 holds the bound however far; one more than the bound below on any
    suite does not."""
    from benchmarks.variant_accuracy import AUC_BOUND, markdown

    def row(*diffs: float) -> dict:
        return {s: {"success_auc": 0.7 + d, "auc_vs_fp32": d, "fps": 20.0}
                for s, d in zip(("a", "b"), diffs, strict=True)}

    report = {"model_dir": "M", "suites": ["a", "b"], "bound": AUC_BOUND,
              "machine": {"cpu": "cpu", "cpu_flags": [], "usable_cores": 2},
              "variants": {"fp32": row(0.0, 0.0), "above": row(0.03, -AUC_BOUND),
                           "below": row(0.03, -AUC_BOUND - 0.002)}}
    verdicts = {line.split(" | ")[0].lstrip("| "): line.rstrip(" |").rsplit(" | ", 1)[1]
                for line in markdown(report).splitlines() if line.startswith("| ")}
    assert verdicts == {"variant": f"at most {AUC_BOUND} below fp32", "fp32": "yes",
                        "above": "yes", "below": "no"}


# ---- mtt-bench ----------------------------------------------------------------------------------


def test_unknown_provider_is_an_input_error() -> None:
    assert resolve_provider("cpu") == "CPUExecutionProvider"
    with pytest.raises(InputError, match="available"):
        resolve_provider("NoSuchExecutionProvider")


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--frames", "0"], "--frames must be at least 1"),
        (["--targets", "0"], "--targets must be at least 1"),
        (["--threads", "-1"], "--threads"),
        (["--warmup", "-1"], "--warmup"),
        (["--provider", "bogus"], "not available"),
    ],
)
def test_bad_options_are_one_line_errors(tmp_path: Path, args: list[str], message: str) -> None:
    result = CliRunner().invoke(bench_main, [str(tmp_path), *args])
    assert result.exit_code == 2
    lines = result.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtt-bench: error: ") and message in lines[0]


def test_missing_model_and_bad_json_path_are_one_line_errors(tmp_path: Path) -> None:
    result = CliRunner().invoke(bench_main, [str(tmp_path / "nope")])
    assert result.exit_code == 2 and "model folder not found" in result.stderr
    assert len(result.stderr.splitlines()) == 1
    result = CliRunner().invoke(bench_main, [str(tmp_path), "--json", str(tmp_path / "x/y.json")])
    assert result.exit_code == 2 and "does not exist" in result.stderr


def test_without_model_dir_it_takes_the_default_model(small_model_dir: Path, tmp_path: Path,
                                                      monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("MTT_HOME", str(tmp_path))
    monkeypatch.delenv("MTT_MODEL", raising=False)
    result = CliRunner().invoke(bench_main, ["--frames", "1", "--warmup", "0"])
    assert result.exit_code == 2 and len(result.stderr.splitlines()) == 1
    assert "no model given" in result.stderr and str(tmp_path / "demo-model") in result.stderr
    monkeypatch.setenv("MTT_MODEL", str(small_model_dir))
    result = CliRunner().invoke(bench_main, ["--frames", "1", "--warmup", "0", "--threads", "1"])
    assert result.exit_code == 0, result.stderr
    assert "temporal_correlation" in result.output


def test_help_has_an_example() -> None:
    result = CliRunner().invoke(bench_main, ["--help"])
    assert result.exit_code == 0 and "Example:" in result.output and "mtt-bench" in result.output


def test_mtt_bench_runs_where_torch_cannot_be_imported(small_model_dir: Path,
                                                       tmp_path: Path) -> None:
    out = tmp_path / "bench.json"
    result = run_without_torch(f"""
        import sys
        from mtt_runtime.profiler.cli import bench_main
        try:
            bench_main([{str(small_model_dir)!r}, "--frames", "3", "--warmup", "1",
                        "--targets", "2", "--threads", "1", "--json", {str(out)!r}])
        except SystemExit as exit:
            assert exit.code in (0, None), exit.code
    """)
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip().endswith("ok")
    assert "temporal_correlation" in result.stdout and "FPS" in result.stdout
    doc = json.loads(out.read_text())
    assert REQUIRED_TOP <= set(doc)
    numbers = [doc["fps"], doc["targets_per_s"], doc["overhead"]]
    assert set(doc["stages"]) == set(STAGES)
    for stage in doc["stages"].values():
        numbers += [stage["p50_ms"], stage["p90_ms"]]
    for name in ("temporal_correlation", "mutual_transformer"):
        g = doc["graphs"][name]
        numbers += [g["macs"], g["params"], g["gflops_per_s"]]
    assert {"macs", "params"} <= set(doc["graphs"]["template_embed"])
    assert all(isinstance(v, int | float) and math.isfinite(v) for v in numbers), numbers
    assert doc["config"]["targets"] == 2 and doc["frame"]["samples"] == 3
    assert doc["targets_per_s"] == pytest.approx(2 * doc["fps"])

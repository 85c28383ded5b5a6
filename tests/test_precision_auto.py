"""``precision="auto"``: which variant it picks for given CPU flags and folders, the measured
decision and its cache, its record in the commands' JSON, and the int8 graphs mtt-export writes
by default (with the record of their calibration frames). Speed is never asserted."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import pytest
from click.testing import CliRunner

from mtt_runtime.engines.auto_precision import (
    Candidate,
    candidates,
    fastest,
    resolve_auto,
)
from mtt_runtime.engines.cpu_features import speed_flags
from mtt_runtime.engines.factory import make_engine, precision_choice
from mtt_runtime.engines.precision import PRECISIONS, PrecisionError
from mtt_runtime.errors import ModelError
from mtt_runtime.manifest import MANIFEST_NAME, load_manifest
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

AVX2_ONLY = {"avx2"}
ZEN4 = {"avx2", "avx512f", "avx512_vnni", "avx512_bf16"}
SAPPHIRE_RAPIDS = {*ZEN4, "amx_bf16", "amx_int8"}


def _never(candidate: Candidate):
    raise AssertionError(f"no engine may be built without timing ({candidate})")


@pytest.fixture(scope="module")
def int8_dir(small_model_dir, tmp_path_factory) -> Path:
    """The small export with int8 graphs, calibrated on a short generated clip."""
    from mtt_export.quantize import quantize_model

    out = tmp_path_factory.mktemp("auto") / "small_int8"
    shutil.copytree(small_model_dir, out)
    clip = generate_clip(ClipSpec(frames=8, seed=5))
    quantize_model(out, list(clip.frames), source="generated clip seed 5")
    return out


# ---- the decision for given flags and folders ------------------------------------------------


def test_bf16_with_native_bf16_and_openvino(small_model_dir):
    for flags in (ZEN4, SAPPHIRE_RAPIDS):
        choice, engine = resolve_auto(small_model_dir, _never, flags=flags, openvino=True,
                                      measure=False)
        assert (choice.precision, choice.backend, choice.decided_by) == ("bf16", "openvino",
                                                                         "rule")
        assert engine is None and "int8: the folder has no int8 graphs" in choice.reason


def test_int8_where_the_folder_has_it_and_bf16_is_not_native(small_model_dir, int8_dir):
    choice, _ = resolve_auto(int8_dir, _never, flags=AVX2_ONLY, openvino=True, measure=False)
    assert (choice.precision, choice.backend) == ("int8", "onnxruntime")
    assert "bf16: no avx512_bf16 or amx_bf16" in choice.reason
    assert choice.flags == ("avx2",)
    # Native bf16 without OpenVINO: int8 is what is left.
    choice, _ = resolve_auto(int8_dir, _never, flags=ZEN4, openvino=False, measure=False)
    assert (choice.precision, choice.backend) == ("int8", "onnxruntime")
    assert "bf16: OpenVINO is not installed" in choice.reason


def test_fp32_on_avx2_only_without_int8_graphs(small_model_dir):
    choice, engine = resolve_auto(small_model_dir, _never, flags=AVX2_ONLY, openvino=True)
    assert (choice.precision, choice.backend) == ("fp32", "onnxruntime") and engine is None
    assert choice.reason.startswith("the only variant that runs natively here")
    assert "bf16: no avx512_bf16 or amx_bf16 (it would run as f32)" in choice.reason
    assert "int8: the folder has no int8 graphs" in choice.reason


def test_candidates_list_int8_on_both_runtimes(int8_dir):
    found, left_out = candidates(load_manifest(int8_dir), SAPPHIRE_RAPIDS, openvino=True)
    assert found == [Candidate("fp32", "onnxruntime"), Candidate("bf16", "openvino"),
                     Candidate("int8", "onnxruntime"), Candidate("int8", "openvino")]
    assert left_out == []


def test_fastest_needs_a_clear_gain_over_fp32():
    found = [Candidate("fp32", "onnxruntime"), Candidate("int8", "onnxruntime"),
             Candidate("int8", "openvino")]
    times = {"fp32 on onnxruntime": 60.0, "int8 on onnxruntime": 40.0, "int8 on openvino": 30.0}
    assert fastest(times, found) == Candidate("int8", "openvino")
    times = {"fp32 on onnxruntime": 60.0, "int8 on onnxruntime": 58.0, "int8 on openvino": 59.0}
    assert fastest(times, found) == Candidate("fp32", "onnxruntime")
    times = {"fp32 on onnxruntime": 50.0, "int8 on onnxruntime": 70.0, "int8 on openvino": 80.0}
    assert fastest(times, found) == Candidate("fp32", "onnxruntime")


# ---- the measured decision and its cache -----------------------------------------------------


def test_measured_choice_is_cached_and_reused(int8_dir, tmp_path):
    cache = tmp_path / "cache" / "auto.json"
    built: list[Candidate] = []

    def build(candidate: Candidate):
        built.append(candidate)
        backend = None if candidate.precision == "fp32" else candidate.backend
        return make_engine(int8_dir, candidate.precision, threads=1, backend=backend)

    choice, engine = resolve_auto(int8_dir, build, threads=1, flags=AVX2_ONLY, openvino=False,
                                  cache=cache)
    assert choice.decided_by == "measured"
    assert set(choice.timings_ms) == {"fp32 on onnxruntime", "int8 on onnxruntime"}
    assert all(ms > 0 for ms in choice.timings_ms.values())
    assert Candidate(choice.precision, choice.backend) in built and engine is not None
    assert choice.reason.startswith("fastest of ")
    assert len(json.loads(cache.read_text())) == 1
    again, engine = resolve_auto(int8_dir, _never, threads=1, flags=AVX2_ONLY, openvino=False,
                                 cache=cache)
    assert (again.precision, again.backend, again.decided_by) == (
        choice.precision, choice.backend, "cache")
    assert engine is None and again.timings_ms == choice.timings_ms
    # Other flags are another machine: measured again, beside the first entry.
    other, _ = resolve_auto(int8_dir, build, threads=1, flags=ZEN4, openvino=False, cache=cache)
    assert other.decided_by == "measured" and len(json.loads(cache.read_text())) == 2


def test_an_unwritable_cache_is_not_an_error(int8_dir, tmp_path):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")

    def build(candidate: Candidate):
        return make_engine(int8_dir, candidate.precision, threads=1,
                           backend=None if candidate.precision == "fp32" else candidate.backend)

    choice, engine = resolve_auto(int8_dir, build, threads=1, flags=AVX2_ONLY, openvino=False,
                                  cache=blocker / "auto.json")
    assert choice.decided_by == "measured" and engine is not None


def test_a_candidate_that_cannot_load_is_left_out_with_its_error(int8_dir, tmp_path):
    def build(candidate: Candidate):
        if candidate.precision == "int8":
            raise ModelError("onnxruntime cannot load x.onnx: broken")
        return make_engine(int8_dir, "fp32", threads=1)

    choice, engine = resolve_auto(int8_dir, build, threads=1, flags=AVX2_ONLY, openvino=False,
                                  cache=tmp_path / "auto.json")
    assert (choice.precision, choice.decided_by) == ("fp32", "measured") and engine is not None
    assert list(choice.timings_ms) == ["fp32 on onnxruntime"]
    assert "int8 on onnxruntime: onnxruntime cannot load x.onnx: broken" in choice.reason


def test_make_engine_auto_records_its_choice(int8_dir, tmp_path, monkeypatch):
    monkeypatch.setenv("MTT_HOME", str(tmp_path))
    engine = make_engine(int8_dir, "auto", threads=1)
    choice = precision_choice(engine)
    assert choice is not None and choice.precision in PRECISIONS
    assert choice.decided_by == "measured" and (tmp_path / "cache").is_dir()
    assert choice.flags == tuple(speed_flags())
    assert precision_choice(make_engine(int8_dir, "auto", threads=1)).decided_by == "cache"
    asked = precision_choice(make_engine(int8_dir, "int8", threads=1))
    assert (asked.precision, asked.backend, asked.decided_by) == ("int8", "onnxruntime", "asked")


def test_auto_errors_are_one_line(small_model_dir):
    with pytest.raises(PrecisionError, match="chooses the backend itself"):
        make_engine(small_model_dir, "auto", backend="openvino")
    with pytest.raises(PrecisionError, match=r"not a precision \(one of fp32, bf16, int8, auto\)"):
        make_engine(small_model_dir, "fastest")


# ---- the commands ------------------------------------------------------------------------------


def test_bench_json_names_the_variant_and_the_reason(int8_dir, tmp_path, monkeypatch):
    from mtt_runtime.profiler.cli import bench_main

    monkeypatch.setenv("MTT_HOME", str(tmp_path))
    out = tmp_path / "bench.json"
    result = CliRunner().invoke(bench_main, [str(int8_dir), "--frames", "2", "--warmup", "0",
                                             "--threads", "1", "--json", str(out)])
    assert result.exit_code == 0, result.output
    config = json.loads(out.read_text())["config"]
    choice = config["precision_choice"]
    assert config["precision_asked"] == "auto" and config["precision"] == choice["precision"]
    assert choice["precision"] in PRECISIONS and choice["backend"] in ("onnxruntime", "openvino")
    assert choice["decided_by"] == "measured" and choice["reason"].startswith("fastest of ")
    assert choice["flags"] == speed_flags()
    assert f"precision {choice['precision']} on {choice['backend']} (measured: " in result.output


@pytest.mark.parametrize("command", ["bench", "run", "eval"])
def test_bad_precision_is_one_line_in_every_command(command, small_model_dir, tmp_path):
    from mtt_runtime.evaluation.cli import eval_main
    from mtt_runtime.frontends.run_cli import run_main
    from mtt_runtime.profiler.cli import bench_main

    main, args = {
        "bench": (bench_main, [str(small_model_dir)]),
        "run": (run_main, [str(tmp_path / "x.mp4"), "--init", "1,1,4,4"]),
        "eval": (eval_main, ["--suite", "uav", "--model", str(small_model_dir)]),
    }[command]
    result = CliRunner().invoke(main, [*args, "--precision", "fast"])
    assert result.exit_code == 2
    lines = result.output.strip().splitlines()
    assert len(lines) == 1 and "'fast': not a precision (one of fp32, bf16, int8, auto)" in lines[0]


# ---- mtt-export writes int8 by default ---------------------------------------------------------


def test_export_writes_int8_by_default_and_records_the_frames(small_checkpoint, tmp_path,
                                                               monkeypatch):
    from mtt_export.calibration import FRAMES_PER_CLIP, GENERATED_CLIPS
    from mtt_export.cli import export_main

    monkeypatch.setenv("MTT_HOME", str(tmp_path / "home"))  # no make data there
    out = tmp_path / "model"
    result = CliRunner().invoke(export_main, [str(small_checkpoint), str(out), "--no-check"])
    assert result.exit_code == 0, result.output
    assert (out / "temporal_correlation.int8.onnx").is_file()
    variant = json.loads((out / MANIFEST_NAME).read_text())["variants"]["int8"]
    record = variant["calibration"]["source"]
    assert [c["spec"] for c in record["generated"]] == list(GENERATED_CLIPS)
    assert all(c["frames"] == FRAMES_PER_CLIP and c["seed"] >= 100_000 for c in record["generated"])
    assert record["real"]["files"] == [] and "make data" in record["real"]["missing"]
    assert record["frames"] == len(GENERATED_CLIPS) * FRAMES_PER_CLIP
    assert "no real frames (make data's train split is missing" in result.output
    make_engine(out, "int8", threads=1)  # the hashes hold


def test_export_precision_fp32_writes_no_int8(small_checkpoint, tmp_path):
    from mtt_export.cli import export_main

    out = tmp_path / "model"
    result = CliRunner().invoke(export_main, [str(small_checkpoint), str(out), "--no-check",
                                              "--precision", "fp32"])
    assert result.exit_code == 0, result.output
    assert not list(out.glob("*.int8.onnx"))
    assert "variants" not in json.loads((out / MANIFEST_NAME).read_text())
    assert "int8" not in result.output


def test_real_calibration_frames_come_from_the_train_split():
    from mtt_export.calibration import FRAME_SIZE, CalibrationSet, real_frames
    from mtt_runtime.realdata.manifest import default_data_dir

    if not (default_data_dir() / "manifest.json").is_file():
        pytest.skip("make data has not run here")
    found = CalibrationSet()
    real_frames(found)
    files = found.record["real"]["files"]
    assert found.record["real"]["split"] == "train" and files
    assert len(found.frames) % 4 == 0  # whole segments of the calibration tracks
    assert all(f.shape == (FRAME_SIZE[1], FRAME_SIZE[0], 3) for f in found.frames)
    assert all(len(f["sha256"]) == 64 for f in files)


def test_run_json_and_summary_say_what_ran(small_model_dir, tmp_path, monkeypatch):
    from mtt_runtime.frontends.run_cli import run_main
    from mtt_runtime.synthetic.clips import write_video

    monkeypatch.setenv("MTT_HOME", str(tmp_path))
    clip = generate_clip(ClipSpec(frames=3, seed=2))
    video = tmp_path / "clip.mp4"
    write_video(clip, video)
    init = ",".join(f"{v:g}" for v in clip.boxes[0])
    for args, decided in (([], "measured"), (["--precision", "fp32"], "asked")):
        out = tmp_path / "run.json"
        result = CliRunner().invoke(run_main, [str(video), "--init", init, "--model",
                                               str(small_model_dir), "--json", str(out), "-q",
                                               *args])
        assert result.exit_code == 0, result.output
        document = json.loads(out.read_text())
        choice = document["precision_choice"]
        assert choice["decided_by"] == decided and document["precision"] == choice["precision"]
        assert choice["flags"] == speed_flags() and choice["cpu"]
        assert result.stdout.splitlines()[0].startswith(
            f"precision {choice['precision']} on {choice['backend']} ({decided}: ")


def test_bench_backend_errors_are_one_line(small_model_dir):
    from mtt_runtime.profiler.cli import bench_main

    for args, message in ((["--precision", "auto", "--backend", "openvino"],
                           "auto chooses the backend itself"),
                          (["--precision", "bf16", "--backend", "onnxruntime"],
                           "bf16 runs on openvino only")):
        result = CliRunner().invoke(bench_main, [str(small_model_dir), *args])
        lines = result.output.strip().splitlines()
        assert result.exit_code == 2 and len(lines) == 1 and message in lines[0], result.output


def test_eval_auto_decides_once_and_records_it(small_model_dir, tmp_path, monkeypatch):
    from mtt_runtime.evaluation.cli import eval_main

    monkeypatch.setenv("MTT_HOME", str(tmp_path / "home"))
    out = tmp_path / "eval"
    result = CliRunner().invoke(eval_main, [
        "--suite", "tiny", "--cache", str(tmp_path / "suites"), "--model", str(small_model_dir),
        "--precision", "auto", "--workers", "1", "--out", str(out), "--quiet", "--no-plots"])
    assert result.exit_code == 0, result.output
    summary = json.loads((out / "summary.json").read_text())
    choice = summary["precision_choice"]
    assert summary["precision"] == choice["precision"] and choice["decided_by"] == "measured"
    assert f"mtt-eval: precision {choice['precision']} on {choice['backend']} (measured: " in (
        result.stderr)
    # The workers' engines found the same decision in the cache.
    cached = json.loads((tmp_path / "home" / "cache" / "auto-precision.json").read_text())
    assert [(e["precision"], e["backend"]) for e in cached.values()] == [
        (choice["precision"], choice["backend"])]

"""Precision choice (fp32 | bf16 | int8): selection, its errors, parity with fp32, the thread bound.

Parity runs on the committed demo weights (a trained quarter-width network): a random network's
activations have no structure for int8 ranges to fit, so its int8 error says little about a real
model's. Tolerances are relative to each output's scale (``verify.relative_difference``), with a
margin over the worst output the phase 6 demo weights gave on this machine (bf16: 7.6e-3 on the
second backbone state; int8 calibrated on the 16 frames of ``calib_clip``: 3.1e-2 on the search
feature). Speed is never asserted.
"""

from __future__ import annotations

import json
import logging
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from click.testing import CliRunner

from mtt_runtime.engines import cpu_features
from mtt_runtime.engines.factory import make_engine, preflight
from mtt_runtime.engines.onnx_engine import OnnxEngine, SessionConfig
from mtt_runtime.engines.precision import (
    MissingExtraError,
    PrecisionError,
    bf16_fallback_reason,
    check_precision,
)
from mtt_runtime.engines.threads import ThreadCountError, check_threads, usable_cores
from mtt_runtime.errors import ModelError, MttError
from mtt_runtime.manifest import GRAPH_NAMES, MANIFEST_NAME, load_manifest
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip
from mtt_runtime.tracker import Tracker

ROOT = Path(__file__).resolve().parents[1]
BF16_TOLERANCE = 3e-2  # of each output's scale, per graph call
INT8_TOLERANCE = 0.1
# Box centre drift from the fp32 track over the clip, pixels (mean, max); measured here with the
# phase 6 demo weights: bf16 0.08 / 0.94, int8 0.03 / 0.08. int8 keeps more margin: CPUs
# without VNNI run other int8 kernels.
BF16_DRIFT_PX = (0.5, 2.0)
INT8_DRIFT_PX = (1.0, 3.0)

needs_openvino = pytest.mark.skipif(
    __import__("importlib").util.find_spec("openvino") is None,
    reason="openvino is not installed (pip install '.[openvino]')",
)


# ---- fixtures ----------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def calib_clip():
    return generate_clip(ClipSpec(frames=16, distractor=True, seed=900100))


@pytest.fixture(scope="module")
def drift_clip():
    return generate_clip(ClipSpec(frames=60, scale_change=0.2, distractor=True, seed=900002))


@pytest.fixture(scope="module")
def demo_int8_dir(demo_dir, calib_clip, tmp_path_factory) -> Path:
    """The same export with int8 graphs calibrated on a generated clip."""
    from mtt_export.quantize import quantize_model

    out = tmp_path_factory.mktemp("precision") / "demo_int8"
    shutil.copytree(demo_dir, out)
    quantize_model(out, list(calib_clip.frames), source="generated clip")
    return out


def _inputs(model_dir: Path, clip):
    """Real graph inputs: crops and states from the fp32 tracker along ``clip``."""
    from mtt_export.quantize import collect_feeds

    return collect_feeds(model_dir, list(clip.frames), segment=8)


def _worst(a: OnnxEngine | object, b: object, feeds) -> dict[str, float]:
    """Largest relative difference of every output of every graph between two engines."""
    from mtt_export.verify import relative_difference

    worst: dict[str, float] = {}
    for graph in GRAPH_NAMES:
        for feed in feeds[graph][:6]:
            x, y = a.run(graph, feed), b.run(graph, feed)
            for name, u in x.items():
                key = f"{graph}:{name}"
                worst[key] = max(worst.get(key, 0.0), relative_difference(y[name], u))
    return worst


def _track(engine, clip) -> np.ndarray:
    tracker = Tracker(engine)
    box = tuple(float(v) for v in clip.boxes[0])
    tracker.init(clip.frames[0], box)
    return np.array([box] + [tracker.update(f).box for f in clip.frames[1:]])


def _drift(boxes: np.ndarray, reference: np.ndarray) -> tuple[float, float]:
    centre = lambda b: b[:, :2] + b[:, 2:] / 2  # noqa: E731
    d = np.hypot(*(centre(boxes) - centre(reference)).T)
    return float(d.mean()), float(d.max())


# ---- selection and its errors ------------------------------------------------------------------


def test_unknown_precision_is_a_value_error_and_a_one_line_error(small_model_dir):
    with pytest.raises(PrecisionError, match="not a precision"):
        check_precision("fp16")
    assert issubclass(PrecisionError, ValueError) and issubclass(PrecisionError, MttError)
    with pytest.raises(ValueError, match="fp16"):
        Tracker(small_model_dir, precision="fp16")
    result = CliRunner().invoke(_run_main(), ["x.mp4", "--init", "1,1,4,4", "--precision",
                                              "fp16"])
    assert result.exit_code == 2
    assert result.output.strip().count("\n") == 0 and "not a precision" in result.output


def test_int8_without_int8_graphs_is_one_line(small_model_dir):
    with pytest.raises(ModelError, match="no int8 graphs") as err:
        make_engine(small_model_dir, precision="int8")
    assert "\n" not in str(err.value) and "unless --precision fp32" in str(err.value)


def test_bf16_needs_openvino_in_one_line(small_model_dir):
    """With ``import openvino`` failing, bf16 names the extra to install, in one line."""
    script = textwrap.dedent(f'''
        import importlib.abc, sys
        class Block(importlib.abc.MetaPathFinder):
            def find_spec(self, name, path=None, target=None):
                if name.split(".")[0] == "openvino":
                    raise ImportError("blocked")
        sys.meta_path.insert(0, Block())
        from mtt_runtime.engines.factory import make_engine
        from mtt_runtime.engines.precision import MissingExtraError
        try:
            make_engine({str(small_model_dir)!r}, precision="bf16")
        except MissingExtraError as exc:
            print("MESSAGE", exc)
        from mtt_runtime.frontends.run_cli import run_main
        run_main(["x.mp4", "--init", "1,1,4,4", "--model", {str(small_model_dir)!r},
                  "--precision", "bf16"])
    ''')
    proc = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True,
                          timeout=120, cwd=ROOT)
    assert "MESSAGE precision bf16 runs on OpenVINO, which is not installed: pip install " \
           "'.[openvino]'" in proc.stdout
    assert proc.returncode == 2
    assert proc.stderr.strip().splitlines() == [
        "mtt-run: error: precision bf16 runs on OpenVINO, which is not installed: "
        "pip install '.[openvino]'"]
    assert issubclass(MissingExtraError, ImportError)


def test_bf16_fallback_reason():
    assert bf16_fallback_reason({"avx2", "avx512_bf16"}, ["BF16", "FP32"]) is None
    assert bf16_fallback_reason({"amx_bf16"}, ["BF16"]) is None
    assert "neither avx512_bf16 nor amx_bf16" in bf16_fallback_reason({"avx2"}, ["BF16"])
    assert "BF16 among its capabilities" in bf16_fallback_reason({"amx_bf16"}, ["FP32"])


@needs_openvino
def test_bf16_without_native_support_runs_f32_with_one_note(small_model_dir, monkeypatch):
    from mtt_runtime.engines import openvino_engine

    monkeypatch.setattr(openvino_engine, "cpu_flags", lambda: frozenset({"avx2", "fma"}))
    engine = make_engine(small_model_dir, precision="bf16", threads=1)
    assert engine.inference_precision == "f32"
    assert len(engine.notes) == 1 and "running f32" in engine.notes[0]
    assert preflight(small_model_dir, "bf16", 1) == engine.notes


def test_cpu_flags_reads_the_flags_line(tmp_path):
    info = tmp_path / "cpuinfo"
    info.write_text("processor\t: 0\nflags\t\t: fpu avx2 amx_bf16\n\nprocessor\t: 1\n")
    assert cpu_features.cpu_flags(str(info)) == {"fpu", "avx2", "amx_bf16"}
    assert cpu_features.cpu_flags(str(tmp_path / "missing")) == frozenset()


# ---- the thread bound --------------------------------------------------------------------------


@pytest.mark.parametrize("threads", [usable_cores() + 1, 1000, 2**31, -1])
def test_thread_counts_out_of_range_are_value_errors(threads, small_model_dir):
    with pytest.raises(ThreadCountError):
        check_threads(threads)
    with pytest.raises(ValueError):
        SessionConfig(threads)
    with pytest.raises(ValueError, match="threads"):
        Tracker(small_model_dir, threads=threads)


def test_thread_counts_in_range_pass():
    assert [check_threads(t) for t in range(usable_cores() + 1)] == list(
        range(usable_cores() + 1))
    with pytest.raises(ThreadCountError, match="whole number"):
        check_threads(1.5)  # type: ignore[arg-type]


def _run_main():
    from mtt_runtime.frontends.run_cli import run_main

    return run_main


@pytest.mark.parametrize("threads", ["1000", "2147483648"])
def test_threads_above_the_cores_are_one_line_errors_in_every_command(threads, small_model_dir,
                                                                      tmp_path):
    from mtt_runtime.evaluation.cli import eval_main
    from mtt_runtime.profiler.cli import bench_main

    commands = [
        (_run_main(), ["x.mp4", "--init", "1,1,4,4", "--model", small_model_dir]),
        (bench_main, [small_model_dir]),
        (eval_main, [tmp_path, "--model", small_model_dir]),
    ]
    for command, args in commands:
        result = CliRunner().invoke(command, [*map(str, args), "--threads", threads])
        assert result.exit_code == 2, result.output
        lines = result.output.strip().splitlines()
        assert len(lines) == 1 and f"--threads {threads}: more than the" in lines[0]
        assert not isinstance(result.exception, TypeError)


# ---- the int8 variant in the manifest ----------------------------------------------------------


def test_manifest_lists_int8_graphs_with_hashes(demo_int8_dir, demo_dir):
    from mtt_runtime.engines.variants import variant_graph_files

    manifest = load_manifest(demo_int8_dir)
    files = variant_graph_files(demo_int8_dir, manifest, "int8")
    assert files["temporal_correlation"].name == "temporal_correlation.int8.onnx"
    assert files["template_embed"].name == "template_embed.onnx"  # runs once per track: fp32
    assert files["mutual_transformer"].name == "mutual_transformer.onnx"  # a tenth of the time
    info = manifest.extra["variants"]["int8"]
    assert info["quantized_graphs"] == ["temporal_correlation"]
    kept = info["fp32_nodes"]["temporal_correlation"]
    assert "/conv2/conv2.0/Conv" in kept, "the correlation-map conv stays fp32"
    assert {"/fc/Conv", "/temporalconv/Conv"} <= set(kept), "the descriptor convs stay fp32"
    # A manifest without int8 graphs stays valid, and so does one with them (schema).
    jsonschema = pytest.importorskip("jsonschema")
    schema = json.loads((ROOT / "tests" / "data" / "manifest.schema.json").read_text())
    for folder in (demo_dir, demo_int8_dir):
        jsonschema.validate(json.loads((folder / MANIFEST_NAME).read_text()), schema)


def test_a_changed_int8_graph_is_refused(demo_int8_dir, tmp_path):
    copy = tmp_path / "m"
    shutil.copytree(demo_int8_dir, copy)
    with open(copy / "temporal_correlation.int8.onnx", "ab") as f:
        f.write(b"\0")
    with pytest.raises(ModelError, match="does not match the SHA-256"):
        make_engine(copy, precision="int8")


def test_heads_are_found_from_the_outputs(demo_dir):
    import onnx

    from mtt_export.quantize import head_nodes

    proto = onnx.load(str(demo_dir / "mutual_transformer.onnx"))
    nodes = head_nodes(proto, ["cls", "quality", "loc"])
    ops = {n.name: n.op_type for n in proto.graph.node}
    assert nodes and all(ops[n] == "Conv" for n in nodes)


# ---- parity with fp32 --------------------------------------------------------------------------


@needs_openvino
def test_openvino_fp32_matches_onnxruntime(demo_dir, calib_clip):
    feeds = _inputs(demo_dir, calib_clip)
    worst = _worst(OnnxEngine(demo_dir, SessionConfig(1)),
                   make_engine(demo_dir, "fp32", threads=1, backend="openvino"), feeds)
    assert max(worst.values()) < 1e-4, worst


@needs_openvino
def test_bf16_outputs_match_fp32_within_tolerance(demo_dir, calib_clip):
    engine = make_engine(demo_dir, "bf16", threads=1)
    if engine.notes:
        pytest.skip(engine.notes[0])
    worst = _worst(OnnxEngine(demo_dir, SessionConfig(1)), engine, _inputs(demo_dir, calib_clip))
    assert max(worst.values()) < BF16_TOLERANCE, worst


@pytest.mark.parametrize("backend", ["onnxruntime",
                                     pytest.param("openvino", marks=needs_openvino)])
def test_int8_outputs_match_fp32_within_tolerance(demo_int8_dir, drift_clip, backend):
    """Every output, the states later frames read included (the backbone's descriptors and the
    search feature), on a clip the graphs were not calibrated on."""
    engine = make_engine(demo_int8_dir, "int8", threads=1, backend=backend)
    worst = _worst(OnnxEngine(demo_int8_dir, SessionConfig(1)), engine,
                   _inputs(demo_int8_dir, drift_clip))
    exact = {k: v for k, v in worst.items() if not k.startswith("temporal_correlation")}
    assert max(exact.values()) < 1e-4, exact  # the fp32 graphs
    frame = {k: v for k, v in worst.items() if k.startswith("temporal_correlation")}
    assert max(frame.values()) < INT8_TOLERANCE, frame


def test_calibrated_ranges_are_widened_and_products_signed():
    from mtt_export.quantize import widened_ranges

    ranges = {"relu": (0.0, 2.0), "conv": (-1.0, 0.5), "product": (0.0, 4.0),
              "shifted": (0.5, 2.0)}
    got = {k: (float(v[0]["rmin"]), float(v[0]["rmax"]))
           for k, v in widened_ranges(ranges, 1.5, signed={"product"}).items()}
    assert got == {"relu": (0.0, 3.0), "conv": (-1.5, 0.75), "product": (-6.0, 6.0),
                   "shifted": (0.0, 3.0)}


def test_the_written_int8_graph_holds_signed_products_and_unsigned_relus(demo_int8_dir):
    """The overrides reach the graph: a scaled temporal-convolution input is quantized around
    the middle of uint8 (127 or 128: negative values kept), a ReLU output from zero point 0."""
    import onnx
    from onnx import numpy_helper

    proto = onnx.load(str(demo_int8_dir / "temporal_correlation.int8.onnx"))
    init = {i.name: numpy_helper.to_array(i) for i in proto.graph.initializer}
    zero_points = {n.input[0]: int(init[n.input[2]]) for n in proto.graph.node
                   if n.op_type == "QuantizeLinear" and n.input[2] in init}
    assert {zero_points["/Mul_output_0"], zero_points["/Mul_2_output_0"]} <= {127, 128}
    assert zero_points["/block1/block1.3/Relu_output_0"] == 0


@pytest.mark.parametrize("options, message", [({"headroom": 0.5}, "headroom 0.5"),
                                              ({"method": "kl"}, "calibration method 'kl'")])
def test_bad_quantize_options_are_refused_before_anything_is_written(demo_dir, calib_clip,
                                                                     options, message):
    from mtt_export.quantize import QuantizeError, quantize_model

    before = sorted(p.name for p in demo_dir.iterdir())
    with pytest.raises(QuantizeError, match=message):
        quantize_model(demo_dir, list(calib_clip.frames[:4]), **options)
    assert sorted(p.name for p in demo_dir.iterdir()) == before


def test_descriptor_convs_are_the_pooled_ones(demo_dir):
    import onnx

    from mtt_export.quantize import descriptor_convs

    proto = onnx.load(str(demo_dir / "temporal_correlation.onnx"))
    assert sorted(descriptor_convs(proto)) == sorted(
        ["/temporalconv/Conv", "/fc/Conv", "/temporalconv_1/Conv", "/fc_1/Conv"])


@needs_openvino
def test_bf16_boxes_stay_with_fp32_over_a_clip(demo_dir, drift_clip):
    engine = make_engine(demo_dir, "bf16", threads=1)
    reference = _track(OnnxEngine(demo_dir, SessionConfig(1)), drift_clip)
    mean, worst = _drift(_track(engine, drift_clip), reference)
    assert mean < BF16_DRIFT_PX[0] and worst < BF16_DRIFT_PX[1], (mean, worst)


def test_int8_boxes_stay_with_fp32_over_a_clip(demo_int8_dir, drift_clip):
    reference = _track(OnnxEngine(demo_int8_dir, SessionConfig(1)), drift_clip)
    mean, worst = _drift(_track(make_engine(demo_int8_dir, "int8", threads=1), drift_clip),
                         reference)
    assert mean < INT8_DRIFT_PX[0] and worst < INT8_DRIFT_PX[1], (mean, worst)


def test_export_writes_int8_graphs_from_the_command_line(tmp_path, small_checkpoint, caplog):
    """``mtt-export --precision int8 --calibrate DATA`` on a video; its errors in one line."""
    from mtt_export.cli import export_main
    from mtt_runtime.synthetic.clips import write_video

    video = tmp_path / "calib.mp4"
    write_video(generate_clip(ClipSpec(frames=8, seed=3)), video)
    out = tmp_path / "model"
    runner = CliRunner()
    for args, message in [
        (["--precision", "fp32", "--calibrate", str(video)], "--calibrate is for --precision int8"),
        (["--precision", "bf16"], "needs no graphs of its own"),
        (["--precision", "int8", "--calibrate", str(tmp_path / "none.mp4")], "--calibrate"),
    ]:
        result = runner.invoke(export_main, [str(small_checkpoint), str(out), *args])
        assert result.exit_code == 2 and message in result.output, result.output
        assert not out.exists()
    result = runner.invoke(export_main, [str(small_checkpoint), str(out), "--no-check",
                                         "--precision", "int8", "--calibrate", str(video)])
    assert result.exit_code == 0, result.output
    assert (out / "temporal_correlation.int8.onnx").is_file()
    assert "int8 graphs" in result.output
    assert "histogram" not in result.output  # onnxruntime's calibrators print their progress
    # ... and its quantizer logs advice on the root logger
    assert not [r for r in caplog.records if r.levelno >= logging.WARNING], caplog.text
    Tracker(out, precision="int8", threads=1)  # loads, hashes checked

"""mtt-export: files, manifest, graph hygiene, parity with PyTorch, FLOPs, error paths."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import pytest
import torch
from diskfull import file_size_limit

from mtt_export.export import PLANS, ExportError, example_inputs, export_model
from mtt_export.graph_stats import count_graph
from mtt_runtime.constants import TrackingConstants
from mtt_runtime.manifest import MANIFEST_NAME, load_manifest

BIN = Path(sys.executable).parent
SCHEMA = Path(__file__).parent / "data" / "manifest.schema.json"


def test_export_writes_four_files_and_a_valid_manifest(model_dir: Path) -> None:
    import jsonschema

    assert sorted(p.name for p in model_dir.iterdir()) == [
        MANIFEST_NAME, "mutual_transformer.onnx", "template_embed.onnx",
        "temporal_correlation.onnx",
    ]
    raw = json.loads((model_dir / MANIFEST_NAME).read_text())
    jsonschema.validate(raw, json.loads(SCHEMA.read_text()))
    manifest = load_manifest(model_dir)  # checks every SHA-256 too
    # Every state binding names a real graph tensor.
    for state in manifest.state:
        for binding in (state.init, state.input, state.next):
            if binding is None or binding.startswith("runtime:"):
                continue
            graph, name = binding.split(":")
            spec = manifest.graphs[graph]
            assert name in {t.name for t in (*spec.inputs, *spec.outputs)}, binding
            tensor = next(t for t in (*spec.inputs, *spec.outputs) if t.name == name)
            assert tensor.shape == state.shape, binding


@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.name)
def test_each_graph_is_clean(model_dir: Path, plan) -> None:
    path = model_dir / f"{plan.name}.onnx"
    onnx.checker.check_model(str(path), full_check=True)
    proto = onnx.load(str(path))
    assert {op.domain for op in proto.opset_import} <= {"", "ai.onnx"}
    assert not [n.op_type for n in proto.graph.node if n.domain not in ("", "ai.onnx")]
    assert not [n.op_type for n in proto.graph.node if "ATen" in n.op_type]
    # Batch-dynamic everywhere: the first axis of every input and output is the symbol N.
    for value in (*proto.graph.input, *proto.graph.output):
        assert value.type.tensor_type.shape.dim[0].dim_param == "N", value.name
    # No attribute may depend on N: every Conv's group is a small constant.
    for node in proto.graph.node:
        if node.op_type == "Conv":
            group = next((a.i for a in node.attribute if a.name == "group"), 1)
            assert group == 1, node.name


def _run_graph(model_dir: Path, name: str, feeds: dict[str, np.ndarray]) -> list[np.ndarray]:
    session = ort.InferenceSession(str(model_dir / f"{name}.onnx"),
                                   providers=["CPUExecutionProvider"])
    return session.run(None, feeds)


def _torch_outputs(model, plan, inputs: dict[str, torch.Tensor]) -> list[np.ndarray]:
    with torch.no_grad():
        out = plan.module(model)(*(inputs[k] for k in plan.inputs))
    return [o.numpy() for o in out]


@pytest.mark.parametrize("n", [1, 3])
@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.name)
def test_onnxruntime_matches_pytorch(random_model, model_dir: Path, plan, n: int) -> None:
    inputs = example_inputs(random_model, n=n, seed=100 + n)[plan.name]
    expected = _torch_outputs(random_model, plan, inputs)
    got = _run_graph(model_dir, plan.name, {k: v.numpy() for k, v in inputs.items()})
    for name, a, b in zip(plan.outputs, got, expected, strict=True):
        assert a.shape == b.shape, name
        scale = np.abs(b).max()
        assert np.abs(a - b).max() <= 1e-4 * scale, name


@pytest.mark.parametrize("plan", PLANS, ids=lambda p: p.name)
def test_a_batch_of_three_equals_three_single_runs(random_model, model_dir, plan) -> None:
    inputs = example_inputs(random_model, n=3, seed=7)[plan.name]
    batched = _run_graph(model_dir, plan.name, {k: v.numpy() for k, v in inputs.items()})
    for i in range(3):
        single = _run_graph(model_dir, plan.name,
                            {k: v[i : i + 1].numpy() for k, v in inputs.items()})
        for name, a, b in zip(plan.outputs, batched, single, strict=True):
            assert np.abs(a[i : i + 1] - b).max() <= 1e-5 * max(np.abs(b).max(), 1e-12), name


def test_mutual_transformer_macs_match_a_hand_count(model_dir: Path) -> None:
    manifest = load_manifest(model_dir)
    tokens, d, heads, hd = 121, 192, 6, 32
    cells, k9 = 11 * 11, 3 * 3
    encoder = 2 * (  # both branches, shared weights, one batch of 2
        tokens * d * 3 * d  # in-projection (Q, K, V)
        + 2 * heads * tokens * tokens * hd  # Q K^T and A V
        + tokens * d * d  # out-projection
    )
    decoder_layer = (
        tokens * 2 * d * (d // 2) + tokens * (d // 2) * 2 * d  # filter W_a, W_b
        + 2 * tokens * d  # gating: c * w_c, h * w_h (element-wise products)
        + 6 * tokens * d * d  # q, k, v_c, v_h, out_h, out_c
        + heads * tokens * tokens * hd  # the one similarity matrix A
        + 2 * heads * tokens * tokens * hd  # softmax(A) v_c and softmax(A^T) v_h
    )
    heads_macs = (
        8 * cells * d * d * k9  # 4 + 4 tower convs
        + cells * 4 * d * k9 + cells * 2 * d * k9 + cells * 1 * d * k9  # loc, cls1, cls2
    )
    expected = encoder + 2 * decoder_layer + heads_macs
    assert manifest.graphs["mutual_transformer"].macs == expected


def test_manifest_macs_are_the_true_count_of_one_step(random_model, model_dir: Path) -> None:
    """Independent count: torch's FLOP counter on the eager step (matmuls and convs), plus
    the element-wise products the counter does not see, computed from the spec's shapes."""
    from torch.utils.flop_counter import FlopCounterMode

    manifest = load_manifest(model_dir)
    inputs = example_inputs(random_model, n=1)
    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        corr_inputs = inputs["temporal_correlation"]
        corr_map, *_ = random_model.correlate(*(corr_inputs[k] for k in PLANS[1].inputs))
        random_model.refine(corr_map, inputs["mutual_transformer"]["history"])
    elementwise = (
        256 * 21 * 21 * 36  # depth-wise correlation: one product per kernel tap
        + 384 * 30 * 30 + 384 * 28 * 28  # TAdaConv inputs scaled by (1 + s)
        + 384 + 256  # TAdaConv biases scaled by (1 + f)
        + 256 * 6 * 6  # MTF: alpha * T_prev
        + 2 * 2 * 121 * 192  # the filter's gating, two decoder layers
    )
    assert manifest.total_macs() == counter.get_total_flops() // 2 + elementwise
    assert manifest.total_macs() == sum(
        count_graph(model_dir / f"{g}.onnx").macs
        for g in ("temporal_correlation", "mutual_transformer")
    )


def test_export_refuses_a_non_empty_folder(random_model, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "keep.txt").write_text("mine")
    with pytest.raises(ExportError, match="not empty"):
        export_model(random_model, out)
    assert [p.name for p in out.iterdir()] == ["keep.txt"]


def test_a_failed_export_leaves_nothing_behind(random_model, tmp_path: Path) -> None:
    out = tmp_path / "out"

    def broken_verify(model, folder):
        assert (folder / MANIFEST_NAME).is_file()  # it fails after writing everything
        raise ExportError("verification failed: simulated")

    with pytest.raises(ExportError, match="simulated"):
        export_model(random_model, out, verify=broken_verify)
    assert list(tmp_path.iterdir()) == []


def test_pytorch_outputs_that_overflow_are_blamed_on_the_weights(small_model,
                                                                 tmp_path: Path) -> None:
    import copy

    from mtt_export.cli import _check_clip
    from mtt_export.verify import NotFiniteError, verify_export

    model = copy.deepcopy(small_model)
    with torch.no_grad():  # what an uninitialised bias can hold
        model.backbone.temporalconv1.bias.fill_(1e33)

    def verify(model, folder):
        frames, box = _check_clip(3)
        verify_export(model, folder, frames, box)

    out = tmp_path / "out"
    with pytest.raises(NotFiniteError) as caught:
        export_model(model, out, verify=verify)
    assert str(caught.value) == (
        "PyTorch's own template_embed output template is not finite (NaN or infinity), so the "
        "graphs cannot be checked against it: the checkpoint's weights make the network "
        "overflow (its largest weight is backbone.temporalconv1.bias, 1.0e+33)")
    assert list(tmp_path.iterdir()) == []


def test_force_replaces_an_existing_export(small_model, small_model_dir: Path,
                                           tmp_path: Path) -> None:
    out = tmp_path / "out"
    shutil.copytree(small_model_dir, out)
    before = {p.name: p.stat().st_ino for p in out.iterdir()}
    export_model(small_model, out, force=True)
    after = {p.name: p.stat().st_ino for p in out.iterdir()}
    assert after.keys() == before.keys() and not set(after.values()) & set(before.values())
    assert [p.name for p in tmp_path.iterdir()] == ["out"]


@pytest.mark.parametrize("foreign", ["notes.txt", "sub/"])
def test_force_refuses_a_folder_holding_files_no_export_wrote(
    small_model, small_model_dir: Path, tmp_path: Path, foreign: str
) -> None:
    out = tmp_path / "out"
    shutil.copytree(small_model_dir, out)
    if foreign.endswith("/"):
        (out / foreign).mkdir()
    else:
        (out / foreign).write_text("mine")
    before = sorted(p.name for p in out.iterdir())
    name = foreign.rstrip("/")
    with pytest.raises(ExportError, match=f"holds files no export wrote \\({name}\\): --force "
                                          "replaces only an earlier export"):
        export_model(small_model, out, force=True)
    assert sorted(p.name for p in out.iterdir()) == before
    plain = tmp_path / "plain"  # a folder of the user's, no manifest at all
    plain.mkdir()
    (plain / "a.txt").write_text("a")
    with pytest.raises(ExportError, match="no export wrote \\(a.txt\\)"):
        export_model(small_model, plain, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "plain"]


def test_a_failed_rename_of_the_old_folder_leaves_nothing_beside_it(tmp_path: Path,
                                                                    monkeypatch) -> None:
    import errno

    from mtt_runtime.atomic_output import staged_folder

    out = tmp_path / "out"
    out.mkdir()
    (out / "old").write_text("old")
    real = os.replace

    def busy(src, dst):
        if Path(src) == out:
            raise OSError(errno.EBUSY, os.strerror(errno.EBUSY))
        return real(src, dst)

    monkeypatch.setattr(os, "replace", busy)
    with pytest.raises(OSError), staged_folder(out) as work:
        (work / "new").write_text("new")
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    assert [p.name for p in out.iterdir()] == ["old"]


def _dead_pid() -> int:
    child = subprocess.Popen([sys.executable, "-c", "pass"])
    child.wait()
    return child.pid


def test_an_export_removes_staging_folders_of_killed_exports(small_model, tmp_path: Path) -> None:
    out = tmp_path / "out"
    # What a SIGKILL or SIGTERM during an export of the same output leaves behind.
    stale = tmp_path / f".out.partial-{_dead_pid()}-x1y2"
    stale.mkdir()
    (stale / "template_embed.onnx").write_bytes(b"half a graph")
    live = tmp_path / f".out.partial-{os.getpid()}-a1b2"  # a writer still at work
    live.mkdir()
    other = tmp_path / f".other.partial-{_dead_pid()}-c3d4"  # another output's
    other.mkdir()
    export_model(small_model, out)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(["out", live.name, other.name])


def test_a_failed_manifest_write_leaves_the_old_export(small_model, small_model_dir, tmp_path,
                                                       monkeypatch) -> None:
    from diskfull import no_space_error

    out = tmp_path / "out"
    shutil.copytree(small_model_dir, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real = Path.write_text

    def write_text(self: Path, *args, **kwargs):
        if self.name == MANIFEST_NAME:
            raise no_space_error()
        return real(self, *args, **kwargs)

    monkeypatch.setattr(Path, "write_text", write_text)
    with pytest.raises(ExportError, match="cannot write .No space left on device.") as info:
        export_model(small_model, out, force=True)
    assert "\n" not in str(info.value)
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def test_cli_on_a_full_disk_is_one_line_and_keeps_the_old_export(small_checkpoint,
                                                                small_model_dir, tmp_path):
    out = tmp_path / "out"
    shutil.copytree(small_model_dir, out)
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    result = subprocess.run(
        [str(BIN / "mtt-export"), str(small_checkpoint), str(out), "--force", "--no-check"],
        capture_output=True, text=True, timeout=600, preexec_fn=file_size_limit(65536),
    )
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines()[-1] == (
        f"mtt-export: error: {out}: cannot write (File too large)"
    )
    assert "Traceback" not in result.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["out"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / args[0]), *args[1:]], capture_output=True, text=True,
                          timeout=600)


def test_cli_refuses_non_empty_out_with_one_line(small_checkpoint, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    (out / "x").write_text("x")
    result = _cli("mtt-export", str(small_checkpoint), str(out))
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtt-export: error:")
    assert "not empty" in lines[0] and "--force" in lines[0]
    assert [p.name for p in out.iterdir()] == ["x"]


@pytest.mark.parametrize("force", [[], ["--force"]])
def test_cli_refuses_an_output_that_holds_the_checkpoint(small_checkpoint, tmp_path: Path,
                                                         force: list[str]) -> None:
    folder = tmp_path / "ckdir"
    folder.mkdir()
    ckpt = folder / "my.pt"
    shutil.copy(small_checkpoint, ckpt)
    for out in (folder, tmp_path):  # the checkpoint's own folder, and one above it
        result = _cli("mtt-export", str(ckpt), str(out), "--no-check", *force)
        assert result.returncode == 2, result.stderr
        assert result.stderr.splitlines() == [
            f"mtt-export: error: output folder {out} holds the input {ckpt}: the export would "
            "replace it; name another folder"]
    assert [p.name for p in folder.iterdir()] == ["my.pt"]
    assert ckpt.read_bytes() == small_checkpoint.read_bytes()


@pytest.mark.parametrize("out", [".", "..", "CWD"])
def test_cli_refuses_the_current_folder_up_front(small_checkpoint, tmp_path: Path,
                                                out: str) -> None:
    work = tmp_path / "work"
    work.mkdir()
    (work / "mine.txt").write_text("mine")
    ckpt = tmp_path / "demo.pt"
    shutil.copy(small_checkpoint, ckpt)
    target = str(work) if out == "CWD" else out
    result = subprocess.run([str(BIN / "mtt-export"), str(ckpt), target, "--force",
                             "--no-check"], capture_output=True, text=True, timeout=600,
                            cwd=work)
    assert result.returncode == 2, result.stderr
    assert result.stderr.splitlines() == [
        f"mtt-export: error: output folder {target} is the current folder or holds it; name a "
        "new folder for the export"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["demo.pt", "work"]
    assert [p.name for p in work.iterdir()] == ["mine.txt"]


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores folder permissions")
def test_cli_reports_an_unwritable_parent(small_checkpoint, tmp_path: Path) -> None:
    parent = tmp_path / "ro"
    parent.mkdir()
    parent.chmod(0o500)
    result = _cli("mtt-export", str(small_checkpoint), str(parent / "out"))
    assert result.returncode == 2 and "cannot write" in result.stderr


def test_cli_reports_a_missing_parent(small_checkpoint, tmp_path: Path) -> None:
    result = _cli("mtt-export", str(small_checkpoint), str(tmp_path / "no" / "out"))
    assert result.returncode == 2
    assert "parent folder does not exist" in result.stderr
    assert "Traceback" not in result.stderr


def test_verify_refuses_a_checkpoint_of_another_width_before_running(
    small_model_dir: Path, tmp_path: Path
) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_video

    clip = generate_clip(ClipSpec(frames=3, width=160, height=120, target_size=(20, 14)))
    video = write_video(clip, tmp_path / "clip.mp4")
    other = tmp_path / "narrow.pt"
    made = _cli("mtt-checkpoint", "random", str(other), "--width", "0.05")
    assert made.returncode == 0, made.stderr
    x, y, w, h = clip.boxes[0]
    result = _cli("mtt-verify", str(other), str(small_model_dir), str(video),
                  "--init", f"{x},{y},{w},{h}")
    assert result.returncode == 2, result.stderr  # 1 would say: the boxes differ
    assert "Traceback" not in result.stderr
    assert result.stderr.splitlines()[-1] == (
        f"mtt-verify: error: {other} is not the network {small_model_dir} was exported from: "
        "backbone_channels [8, 13, 19, 19, 13] in the checkpoint, [24, 64, 96, 96, 64] in the "
        "export; corr_channels 12 in the checkpoint, 48 in the export")


def test_the_int8_summary_says_why_each_graph_stays_fp32(capsys) -> None:
    from mtt_export.cli import _print_int8
    from mtt_export.quantize import QuantizeReport

    report = QuantizeReport(
        files={"template_embed": "template_embed.onnx",
               "temporal_correlation": "temporal_correlation.int8.onnx",
               "mutual_transformer": "mutual_transformer.onnx"},
        fp32_nodes={"temporal_correlation": []},
        parity={"temporal_correlation": {"correlation_map": 0.01}})
    _print_int8(report)
    lines = capsys.readouterr().out.splitlines()
    assert lines[1] == "  template_embed        fp32 (template_embed.onnx: runs once per track)"
    assert lines[3] == ("  mutual_transformer    fp32 (mutual_transformer.onnx: runs every frame; "
                        "kept fp32 for accuracy)")


# Every message of the --constant parser: test_cli_support.py; here, that mtt-export reports
# them in one line and writes nothing.
@pytest.mark.parametrize("constant, message", [
    ("search_size=300", "not a tunable constant"),
    ("window_influence=1.5", "window_influence must lie in [0, 1]"),
])
def test_cli_rejects_bad_constants_before_writing(small_checkpoint, tmp_path: Path,
                                                  constant: str, message: str) -> None:
    out = tmp_path / "model"
    result = _cli("mtt-export", str(small_checkpoint), str(out), "--constant", constant)
    assert result.returncode == 2
    lines = result.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("mtt-export: error: --constant")
    assert message in lines[0]
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_cli_exports_and_prints_the_summary(small_checkpoint, tmp_path: Path) -> None:
    out = tmp_path / "model"
    result = _cli("mtt-export", str(small_checkpoint), str(out), "--check-frames", "5",
                  "--constant", "window_influence=0.2", "--constant", "tau=1.5")
    assert result.returncode == 0, result.stderr
    constants = load_manifest(out).constants
    assert constants.window_influence == 0.2 and constants.tau == 1.5
    assert constants.penalty_k == TrackingConstants().penalty_k  # the rest as they were
    for name in ("template_embed", "temporal_correlation", "mutual_transformer"):
        line = next(ln for ln in result.stdout.splitlines() if ln.startswith(name))
        assert float(line.split()[-1]) <= 1e-4  # the largest relative difference, checked
    assert load_manifest(out).model_config["corr_channels"] == 48

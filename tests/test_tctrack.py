"""TCTrack through the toolkit: its checkpoint keys, loading, detection, export, the reference
tracker's arithmetic, and the paper's FLOPs row.

The expected keys are transcribed from TCTrack's source (``ModelBuilder_tctrack('test')``:
``pysot/models/backbone/temporalbackbone.py``, ``utile_tctrack/utiletest.py`` and
``utile_tctrack/trantime.py``), not derived from the code under test.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from mtt_export.checkpoint import (
    CheckpointError,
    build_model,
    detect_architecture,
    load_model,
    save_checkpoint,
    save_state_dict,
)
from mtt_export.config import ModelConfig
from mtt_export.tctrack import reference
from mtt_export.tctrack.export import CORRELATE, EMBED, REFINE
from mtt_export.tctrack.model import TCTrack
from mtt_export.tctrack.random_init import build_tctrack, seeded_random_tctrack
from mtt_export.tctrack.reference import ReferenceTCTrack, get_subwindow, torch_engine
from mtt_export.tctrack.verify import compare_trackers
from mtt_export.verify import TOLERANCE, compare_along_clip, compare_random
from mtt_runtime.engines.onnx_engine import OnnxEngine
from mtt_runtime.engines.state_wiring import StateWiring
from mtt_runtime.manifest import Manifest, load_manifest
from mtt_runtime.tracker import Tracker
from mtt_runtime.tracking_rules import TrackingRules, rules_of

# ---- TCTrack's state dict, as its source declares it ---------------------------------------
# (kind, name, shape or width): "bn" is a BatchNorm2d, "ln" a LayerNorm, "mha" an
# nn.MultiheadAttention of that width, "param" one tensor.
TCTRACK_LAYOUT = [
    ("param", "backbone.block1.0.weight", (96, 3, 11, 11)),
    ("param", "backbone.block1.0.bias", (96,)),
    ("bn", "backbone.block1.1", 96),
    ("param", "backbone.block2.0.weight", (256, 96, 5, 5)),
    ("param", "backbone.block2.0.bias", (256,)),
    ("bn", "backbone.block2.1", 256),
    ("param", "backbone.block3.0.weight", (384, 256, 3, 3)),
    ("param", "backbone.block3.0.bias", (384,)),
    ("bn", "backbone.block3.1", 384),
    ("param", "backbone.temporalconv1.weight", (1, 1, 384, 384, 3, 3)),
    ("param", "backbone.temporalconv1.bias", (1, 1, 384)),
    ("param", "backbone.temporalconv1.temporalconv.weight", (384, 384, 3, 1, 1)),
    ("param", "backbone.temporalconv1.temporalconv.bias", (384,)),
    ("param", "backbone.temporalconv1.fc.weight", (1, 384, 3, 1, 1)),
    ("param", "backbone.temporalconv1.fc.bias", (1,)),
    ("bn", "backbone.b_f1.0", 384),
    ("param", "backbone.temporalconv2.weight", (1, 1, 256, 384, 3, 3)),
    ("param", "backbone.temporalconv2.bias", (1, 1, 256)),
    ("param", "backbone.temporalconv2.temporalconv.weight", (384, 384, 3, 1, 1)),
    ("param", "backbone.temporalconv2.temporalconv.bias", (384,)),
    ("param", "backbone.temporalconv2.fc.weight", (1, 384, 3, 1, 1)),
    ("param", "backbone.temporalconv2.fc.bias", (1,)),
    ("bn", "backbone.b_f2", 256),
    ("param", "grader.conv1.0.weight", (192, 256, 3, 3)),
    ("bn", "grader.conv1.1", 192),
    ("param", "grader.conv2.0.weight", (192, 256, 3, 3)),
    ("bn", "grader.conv2.1", 192),
    *[item for i in (0, 3, 6, 9) for item in (
        ("param", f"grader.convloc.{i}.weight", (192, 192, 3, 3)),
        ("param", f"grader.convloc.{i}.bias", (192,)),
        ("bn", f"grader.convloc.{i + 1}", 192),
        ("param", f"grader.convcls.{i}.weight", (192, 192, 3, 3)),
        ("param", f"grader.convcls.{i}.bias", (192,)),
        ("bn", f"grader.convcls.{i + 1}", 192),
    )],
    ("param", "grader.convloc.12.weight", (4, 192, 3, 3)),
    ("param", "grader.convloc.12.bias", (4,)),
    ("mha", "grader.transformer.encoder.layers.0.self_attn1", 192),
    ("mha", "grader.transformer.encoder.layers.0.self_attn2", 192),
    ("mha", "grader.transformer.encoder.layers.0.self_attn3", 192),
    ("param", "grader.transformer.encoder.layers.0.modulation.gamma", (1,)),
    ("param", "grader.transformer.encoder.layers.0.modulation.conv1.0.weight", (384, 192, 1, 1)),
    ("param", "grader.transformer.encoder.layers.0.modulation.conv1.0.bias", (192,)),
    ("param", "grader.transformer.encoder.layers.0.modulation.conv2.0.weight", (192, 192, 3, 3)),
    ("param", "grader.transformer.encoder.layers.0.modulation.conv2.0.bias", (192,)),
    ("bn", "grader.transformer.encoder.layers.0.modulation.conv2.1", 192),
    ("param", "grader.transformer.encoder.layers.0.modulation.linear1.weight", (32, 192, 1, 1)),
    ("param", "grader.transformer.encoder.layers.0.modulation.linear2.weight", (192, 32, 1, 1)),
    ("mha", "grader.transformer.encoder.layers.0.cross_attn", 192),
    ("ln", "grader.transformer.encoder.layers.0.norm0", 192),
    ("ln", "grader.transformer.encoder.layers.0.norm1", 192),
    ("ln", "grader.transformer.encoder.layers.0.norm2", 192),
    ("ln", "grader.transformer.encoder.layers.0.norm3", 192),
    ("ln", "grader.transformer.encoder.norm", 192),
    *[item for i in (0, 1) for item in (
        ("mha", f"grader.transformer.decoder.layers.{i}.self_attn", 192),
        ("mha", f"grader.transformer.decoder.layers.{i}.multihead_attn1", 192),
        ("mha", f"grader.transformer.decoder.layers.{i}.multihead_attn2", 192),
        ("param", f"grader.transformer.decoder.layers.{i}.linear1.weight", (384, 192)),
        ("param", f"grader.transformer.decoder.layers.{i}.linear1.bias", (384,)),
        ("param", f"grader.transformer.decoder.layers.{i}.linear2.weight", (192, 384)),
        ("param", f"grader.transformer.decoder.layers.{i}.linear2.bias", (192,)),
        ("ln", f"grader.transformer.decoder.layers.{i}.norm1", 192),
        ("ln", f"grader.transformer.decoder.layers.{i}.norm2", 192),
        ("ln", f"grader.transformer.decoder.layers.{i}.norm3", 192),
        ("ln", f"grader.transformer.decoder.layers.{i}.norm4", 192),
    )],
    ("ln", "grader.transformer.decoder.norm", 192),
    ("param", "grader.cls1.weight", (2, 192, 3, 3)),
    ("param", "grader.cls1.bias", (2,)),
    ("param", "grader.cls2.weight", (1, 192, 3, 3)),
    ("param", "grader.cls2.bias", (1,)),
]


def _expand(layout) -> tuple[dict[str, tuple[int, ...]], set[str]]:
    """-> every key with its shape, and which of them are parameters (not buffers)."""
    shapes: dict[str, tuple[int, ...]] = {}
    params: set[str] = set()
    for kind, name, spec in layout:
        if kind == "param":
            entries = {"": spec}
            learnable = {""}
        elif kind == "bn":
            entries = {".weight": (spec,), ".bias": (spec,), ".running_mean": (spec,),
                       ".running_var": (spec,), ".num_batches_tracked": ()}
            learnable = {".weight", ".bias"}
        elif kind == "ln":
            entries = {".weight": (spec,), ".bias": (spec,)}
            learnable = set(entries)
        else:  # mha
            entries = {".in_proj_weight": (3 * spec, spec), ".in_proj_bias": (3 * spec,),
                       ".out_proj.weight": (spec, spec), ".out_proj.bias": (spec,)}
            learnable = set(entries)
        for suffix, shape in entries.items():
            shapes[name + suffix] = tuple(shape)
            if suffix in learnable:
                params.add(name + suffix)
    return shapes, params


TCTRACK_KEYS, TCTRACK_PARAMS = _expand(TCTRACK_LAYOUT)
BIN = Path(sys.executable).parent
SCHEMA = Path(__file__).parent / "data" / "manifest.schema.json"


def _tool(prog: str) -> list[str]:
    """The installed console script next to this interpreter, else the same entry point."""
    script = BIN / prog
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from mtt_export.cli import export_main; export_main()"]


def _one_line_error(proc: subprocess.CompletedProcess[str]) -> str:
    assert "Traceback" not in proc.stderr, proc.stderr
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert proc.stderr.count("\n") == 1 and proc.stderr.endswith("\n"), proc.stderr
    assert proc.stderr.startswith("mtt-export: error: "), proc.stderr
    return proc.stderr.rstrip("\n")


@pytest.fixture(scope="module")
def tctrack() -> TCTrack:
    return seeded_random_tctrack(seed=0)


@pytest.fixture(scope="module")
def tctrack_checkpoint(tctrack: TCTrack, tmp_path_factory) -> Path:
    """As TCTrack's training writes it: {epoch, state_dict, ...} of a DataParallel's module."""
    path = tmp_path_factory.mktemp("tctrack") / "checkpoint_e100.pth"
    state = {f"module.{k}": v for k, v in tctrack.state_dict().items()}
    torch.save({"epoch": 100, "state_dict": state}, path)
    return path


@pytest.fixture(scope="module")
def tctrack_export(tctrack_checkpoint: Path) -> tuple[Path, subprocess.CompletedProcess[str]]:
    """``mtt-export`` without --arch on the TCTrack checkpoint (checked by the tests below)."""
    out = tctrack_checkpoint.parent / "model"
    proc = subprocess.run([*_tool("mtt-export"), str(tctrack_checkpoint), str(out), "--no-check"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    return out, proc


@pytest.fixture(scope="module")
def small_mtt_checkpoint(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("mtt") / "small.pt"
    return save_checkpoint(build_model(seed=3, config=ModelConfig.scaled(0.25)), path)


# ---- keys, loading, detection ----------------------------------------------------------------
def test_the_network_has_tctracks_keys_and_shapes() -> None:
    state = TCTrack().state_dict()
    assert len(TCTRACK_KEYS) == 205
    assert set(state) == set(TCTRACK_KEYS)
    wrong = {k: tuple(v.shape) for k, v in state.items() if tuple(v.shape) != TCTRACK_KEYS[k]}
    assert not wrong
    params = dict(TCTrack().named_parameters())
    assert set(params) == TCTRACK_PARAMS
    assert sum(math.prod(TCTRACK_KEYS[k]) for k in TCTRACK_PARAMS) == 10_396_426


def test_a_tctrack_state_dict_loads_strictly() -> None:
    gen = torch.Generator().manual_seed(0)
    state = {k: (torch.zeros(s, dtype=torch.long) if k.endswith("num_batches_tracked")
                 else torch.randn(s, generator=gen)) for k, s in TCTRACK_KEYS.items()}
    model = TCTrack()
    model.load_state_dict(state, strict=True)
    assert torch.equal(model.state_dict()["grader.cls2.weight"], state["grader.cls2.weight"])


@pytest.mark.parametrize("layout", ["raw", "state_dict", "model"])
@pytest.mark.parametrize("prefix", ["", "module."])
def test_round_trip_in_every_layout(layout: str, prefix: str, tmp_path: Path) -> None:
    model = build_tctrack(seed=1)
    weights = {f"{prefix}{k}": v for k, v in model.state_dict().items()}
    payload: object = weights if layout == "raw" else {layout: weights, "epoch": 7}
    torch.save(payload, tmp_path / "ckpt.pth")
    loaded = load_model(tmp_path / "ckpt.pth")
    assert (loaded.architecture, loaded.detected) == ("tctrack", "tctrack")
    assert isinstance(loaded.model, TCTrack) and not loaded.model.training
    for key, value in model.state_dict().items():
        assert torch.equal(loaded.model.state_dict()[key], value), key


def test_save_state_dict_writes_tctracks_layout(tmp_path: Path) -> None:
    model = build_tctrack(seed=2)
    path = save_state_dict(model, tmp_path / "out.pth", epoch=3)
    raw = torch.load(path, weights_only=True)
    assert raw["epoch"] == 3 and set(raw["state_dict"]) == set(TCTRACK_KEYS)
    assert isinstance(load_model(path, arch="tctrack").model, TCTrack)


def test_detection_from_keys() -> None:
    mtt_keys = list(build_model(config=ModelConfig.scaled(0.25)).state_dict())
    shared = [k for k in TCTRACK_KEYS if k in set(mtt_keys)]
    assert detect_architecture(TCTRACK_KEYS) == "tctrack"
    assert detect_architecture(mtt_keys) == "mtt"
    assert shared and detect_architecture(shared) is None  # backbone, conv2, heads, final norm
    assert detect_architecture([*mtt_keys, "grader.conv1.0.weight"]) is None


def test_key_and_shape_mismatches_name_the_keys(tmp_path: Path) -> None:
    state = build_tctrack(seed=0).state_dict()
    missing = {k: v for k, v in state.items() if "decoder.layers.1.norm3" not in k}
    torch.save(missing, tmp_path / "missing.pth")
    with pytest.raises(CheckpointError, match=r"missing 2 keys: grader\.transformer\.decoder"
                                              r"\.layers\.1\.norm3\.weight"):
        load_model(tmp_path / "missing.pth")
    reshaped = dict(state)
    reshaped["grader.conv1.0.weight"] = torch.zeros(192, 256, 5, 5)
    torch.save(reshaped, tmp_path / "shape.pth")
    with pytest.raises(CheckpointError, match=r"grader\.conv1\.0\.weight \(192, 256, 5, 5\) "
                                              r"!= \(192, 256, 3, 3\)"):
        load_model(tmp_path / "shape.pth")


def test_wrong_architecture_is_refused_in_one_line(
    small_mtt_checkpoint: Path, tctrack_checkpoint: Path, tmp_path: Path
) -> None:
    proc = subprocess.run([*_tool("mtt-export"), str(small_mtt_checkpoint), str(tmp_path / "a"),
                           "--arch", "tctrack"], capture_output=True, text=True, timeout=300)
    line = _one_line_error(proc)
    assert "holds MT-Track, not TCTrack" in line and "grader.mtf." in line
    proc = subprocess.run([*_tool("mtt-export"), str(tctrack_checkpoint), str(tmp_path / "b"),
                           "--arch", "mtt"], capture_output=True, text=True, timeout=300)
    line = _one_line_error(proc)
    assert "holds TCTrack, not MT-Track" in line and "grader.conv1.0.weight" in line
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_constants_tctrack_does_not_use_are_refused(tctrack_checkpoint: Path,
                                                     tmp_path: Path) -> None:
    proc = subprocess.run([*_tool("mtt-export"), str(tctrack_checkpoint), str(tmp_path / "m"),
                           "--constant", "tau=1"], capture_output=True, text=True, timeout=300)
    line = _one_line_error(proc)
    assert "not tunable for TCTrack: tau" in line and not (tmp_path / "m").exists()


# ---- the export --------------------------------------------------------------------------------
def test_export_detects_tctrack_and_writes_its_manifest(tctrack_export) -> None:
    out, proc = tctrack_export
    assert proc.stderr.splitlines()[0] == "architecture: tctrack (TCTrack, detected from its keys)"
    import jsonschema

    raw = json.loads((out / "manifest.json").read_text())
    jsonschema.validate(raw, json.loads(SCHEMA.read_text()))  # the schema MT-Track's meets
    manifest = load_manifest(out)  # every SHA-256 checked
    assert manifest.extra["architecture"] == "tctrack"
    state = {s.name: (s.role, s.shape, s.init, s.input, s.next) for s in manifest.state}
    assert state == {
        "backbone_state1": ("backbone", ("N", 384, 2), "template_embed:backbone_state1",
                            "temporal_correlation:backbone_state1",
                            "temporal_correlation:backbone_state1_next"),
        "backbone_state2": ("backbone", ("N", 384, 2), "template_embed:backbone_state2",
                            "temporal_correlation:backbone_state2",
                            "temporal_correlation:backbone_state2_next"),
        "template": ("template", ("N", 256, 6, 6), "template_embed:template",
                     "temporal_correlation:template", None),
        "context": ("history", ("N", 192, 11, 11), "template_embed:context",
                    "mutual_transformer:context", "mutual_transformer:context_next"),
    }
    assert manifest.feeds == {"temporal_correlation:correlation_map":
                              "mutual_transformer:correlation_map"}
    assert set(manifest.runtime_outputs) == {"cls", "quality", "loc"}
    c = manifest.constants
    assert (c.penalty_k, c.window_influence, c.lr, c.min_size) == (0.0595, 0.43985, 0.3148, 10.0)
    assert (c.template_size, c.search_size, c.score_size, c.head_stride, c.head_offset,
            c.loc_scale, c.loc_clip, c.context_amount) == (127, 287, 11, 16, 63, 143.0, 0.99, 0.5)
    assert rules_of(manifest.extra).to_dict() == {
        "crop": "subwindow", "crop_fill": "first_frame_mean", "round_init_context": True,
        "score_weights": [1.0, 1.0], "lr_clip": False, "min_decoded_side": 1.0,
        "ratio_eps": 1e-5, "loc_clip": "outside_unit", "large_target_area": 0.5,
        "box_origin": "center_minus_half",
    }


def test_graphs_match_pytorch_on_random_inputs(tctrack: TCTrack, tctrack_export) -> None:
    engine = OnnxEngine(tctrack_export[0])
    for n, seed in ((1, 0), (2, 1)):
        diffs = compare_random(torch_engine(tctrack), engine, n=n, seed=seed)
        assert set(diffs.outputs) == {EMBED, CORRELATE, REFINE}  # no region of interest
        graph, name, worst = diffs.worst()
        assert worst <= TOLERANCE, (n, graph, name, worst)


def test_graphs_and_trackers_match_along_a_clip(tctrack: TCTrack, tctrack_export) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    clip = generate_clip(ClipSpec(frames=6, scale_change=0.2, distractor=True, seed=7))
    box = tuple(float(v) for v in clip.boxes[0])
    engine = OnnxEngine(tctrack_export[0])
    diffs = compare_along_clip(torch_engine(tctrack), engine, clip.frames, box)
    assert diffs.worst()[2] <= TOLERANCE, diffs.worst()
    # TCTrack's tracker on PyTorch against the torch-free runtime on the export, each on its
    # own state: float round-off only, which this network's sharpened recurrent context carries
    # forward and grows (to 1.5e-3 px and 2.9e-3 in score over these frames).
    report = compare_trackers(tctrack, tctrack_export[0], clip.frames, box)
    assert report["max_box_diff_px"] < 0.05 and report["max_score_diff"] < 0.02, report


def test_the_runtime_tracks_a_default_tctrack_as_its_own_tracker_for_30_frames(
        tmp_path: Path) -> None:
    """TCTrack as ``ModelBuilder_tctrack('test')`` builds it (seeded default initialisation),
    its checkpoint in TCTrack's layout, exported by mtt-export --arch tctrack."""
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    model = build_tctrack(seed=1)
    ckpt = tmp_path / "tctrack.pth"
    torch.save({"epoch": 1, "state_dict": model.state_dict()}, ckpt)
    proc = subprocess.run([*_tool("mtt-export"), str(ckpt), str(tmp_path / "model"), "--arch",
                           "tctrack", "--no-check"], capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    clip = generate_clip(ClipSpec(frames=30, scale_change=0.2, distractor=True, seed=8))
    box = tuple(float(v) for v in clip.boxes[0])
    report = compare_trackers(model, tmp_path / "model", clip.frames, box)
    assert report["frames"] == 30
    # Measured: 1.6e-5 px and 2.8e-8 in score at most.
    assert report["max_box_diff_px"] < 0.5 and report["max_score_diff"] < 1e-3, report

    # mtt-verify: the same comparison on a video, every graph call checked beside it.
    from mtt_runtime.synthetic.clips import write_video

    video = write_video(clip, tmp_path / "clip.avi")
    init = ",".join(f"{v:g}" for v in box)
    verify = [str(BIN / "mtt-verify"), str(ckpt), str(tmp_path / "model"), str(video),
              "--init", init, "--frames", "12"]
    proc = subprocess.run([*verify, "--arch", "tctrack"], capture_output=True, text=True,
                          timeout=600)
    assert proc.returncode == 0, proc.stderr
    shown = json.loads(proc.stdout.strip().splitlines()[-1])
    assert shown["frames"] == 12 and shown["max_box_diff_px"] < 0.5, shown
    assert set(shown["graphs"]) == {EMBED, CORRELATE, REFINE}
    assert "tctrack" in proc.stderr  # the architecture it found
    # A tau for a model without the tau rule: one line from the runtime's own check, in both.
    for command in (verify, [str(BIN / "mtt-run"), str(video), "--init", init, "--model",
                             str(tmp_path / "model")]):
        proc = subprocess.run([*command, "--tau", "0.5"], capture_output=True, text=True,
                              timeout=600)
        last = proc.stderr.strip().splitlines()[-1]
        assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
        assert last.endswith("no tau rule (no memory): tau does not apply"), last


def test_mtt_verify_refuses_a_checkpoint_of_another_network_in_one_line(
        small_mtt_checkpoint: Path, tctrack_export, tmp_path: Path) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_video

    video = write_video(generate_clip(ClipSpec(frames=3, seed=1)), tmp_path / "clip.avi")
    proc = subprocess.run([str(BIN / "mtt-verify"), str(small_mtt_checkpoint),
                           str(tctrack_export[0]), str(video), "--init", "10,10,20,20"],
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 2 and "Traceback" not in proc.stderr, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("mtt-verify: error: ") and "an export of tctrack" in last, last


def test_the_runtime_reads_tctracks_state_and_rules_from_the_manifest(tctrack_export) -> None:
    tracker = Tracker(tctrack_export[0])
    assert tracker.rules == rules_of(load_manifest(tctrack_export[0]).extra)
    assert tracker.rules.crop == "subwindow" and not tracker.wiring.runtime_owned()
    frame = np.full((120, 160, 3), 90, np.uint8)
    tracker.init(frame, (60.0, 40.0, 30.0, 20.0))
    assert sorted(tracker.states[0].tensors) == sorted(reference.STATE_NAMES)
    result = tracker.update(frame)
    assert not result.memory_updated  # no tau rule in TCTrack
    with pytest.raises(ValueError, match="uint8"):  # pysot's crop reads uint8 frames only
        tracker.update(frame.astype(np.float32))


def test_tracking_rules_default_to_mt_track() -> None:
    assert rules_of({}) == TrackingRules()
    assert rules_of({"tracking": {"lr_clip": False}}) == TrackingRules(lr_clip=False)
    with pytest.raises(ValueError, match="unknown tracking rule"):
        rules_of({"tracking": {"crop_kind": "subwindow"}})
    with pytest.raises(ValueError, match="crop must be one of"):
        TrackingRules(crop="nearest")


# ---- the reference tracker's arithmetic, on fixed head maps ------------------------------------
class FixedHeads:
    """A graph engine whose heads give the same maps every frame; it records the crops."""

    def __init__(self, loc: np.ndarray, quality: float = 0.0) -> None:
        self.loc = loc[None].astype(np.float32)
        self.cls = np.zeros((1, 2, 11, 11), np.float32)
        self.quality = np.full((1, 1, 11, 11), quality, np.float32)
        self.crops: list[np.ndarray] = []

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        zeros = {"backbone_state1": np.zeros((1, 384, 2), np.float32),
                 "backbone_state2": np.zeros((1, 384, 2), np.float32)}
        if graph == EMBED:
            self.crops.append(feeds["search_crop"][0])
            return {**zeros, "template": np.zeros((1, 256, 6, 6), np.float32),
                    "context": np.zeros((1, 192, 11, 11), np.float32)}
        if graph == CORRELATE:
            self.crops.append(feeds["search_crop"][0])
            return {"correlation_map": np.zeros((1, 192, 11, 11), np.float32),
                    **{f"{k}_next": v for k, v in zeros.items()}}
        return {"cls": self.cls, "quality": self.quality, "loc": self.loc,
                "context_next": feeds["context"]}


def _loc_for(w: float, h: float, scale: float) -> np.ndarray:
    """loc maps whose every cell decodes to a box of w x h crop pixels centred on the cell."""
    sides = np.array([w / 2, w / 2, h / 2, h / 2]) * scale / 143.0
    return np.broadcast_to(np.tanh(sides)[:, None, None], (4, 11, 11)).copy()


def _scale(w: float, h: float) -> float:
    pad = 0.5 * (w + h)
    return 127.0 / math.sqrt((w + pad) * (h + pad))


def test_a_target_that_keeps_its_box_reports_half_a_pixel_up_left() -> None:
    frame = np.full((200, 300, 3), 90, np.uint8)
    box = (100.0, 60.0, 40.0, 30.0)
    tracker = ReferenceTCTrack(FixedHeads(_loc_for(40, 30, _scale(40, 30))))
    tracker.init(frame, box)
    result = tracker.track(frame)
    # Uniform scores and no size change: the window picks the centre cell, nothing moves, and
    # TCTrack reports cx - w/2 of a centre it set to x + (w-1)/2.
    assert result.cell == 60 and result.score == pytest.approx(0.25)
    assert result.box == pytest.approx((99.5, 59.5, 40.0, 30.0), abs=1e-3)


def test_the_size_rate_is_not_clipped() -> None:
    frame = np.full((200, 300, 3), 90, np.uint8)
    tracker = ReferenceTCTrack(FixedHeads(_loc_for(80, 60, _scale(40, 30)), quality=-1.0))
    tracker.init(frame, (100.0, 60.0, 40.0, 30.0))
    result = tracker.track(frame)
    # Boxes twice the size (s_c = 2, r_c = 1) and a negative score: lr < 0, which TCTrack keeps.
    lr = math.exp(-(2.0 - 1.0) * 0.0595) * ((0.5 - 1.0) / 2) * 0.3148
    assert lr < 0
    assert result.box[2:] == pytest.approx((40 * (1 - lr) + 80 * lr, 30 * (1 - lr) + 60 * lr),
                                           abs=1e-3)


def test_a_large_target_keeps_the_first_frames_rounded_context(monkeypatch) -> None:
    sides: list[int] = []

    def recording(image, pos, model_sz, original_sz, avg_chans):
        sides.append(original_sz)
        return get_subwindow(image, pos, model_sz, original_sz, avg_chans)

    monkeypatch.setattr(reference, "get_subwindow", recording)
    frame = np.full((100, 120, 3), 90, np.uint8)
    w, h = 100.0, 80.0  # 8000 px > 0.5 * 12000
    s_z = math.sqrt((w + 90) * (h + 90))  # 179.72: rounded to 180 on the first frame
    tracker = ReferenceTCTrack(FixedHeads(_loc_for(w, h, 127 / 180)))
    tracker.init(frame, (10.0, 10.0, w, h))
    tracker.track(frame)
    assert sides == [180, round(180 * 287 / 127), round(180 * 287 / 127)]  # 180, 407, 407
    assert round(s_z * 287 / 127) == 406  # what a small target of this size would get


def test_the_crop_fill_is_the_first_frames_mean_truncated() -> None:
    first = np.zeros((100, 120, 3), np.uint8)
    first[:, :60] = 100
    first[:, 60:] = 101  # mean 100.5 -> padding 100
    later = np.full((100, 120, 3), 200, np.uint8)
    heads = FixedHeads(_loc_for(30, 30, _scale(30, 30)))
    tracker = ReferenceTCTrack(heads)
    tracker.init(first, (0.0, 0.0, 30.0, 30.0))
    tracker.track(later)
    corner = heads.crops[-1][:, 0, 0]  # deep in the padding above and left of the frame
    assert corner.tolist() == [100.0, 100.0, 100.0]


def test_get_subwindow_pads_then_slices() -> None:
    image = np.arange(4 * 5 * 3, dtype=np.uint8).reshape(4, 5, 3)
    fill = np.array([7.9, 8.2, 9.5])
    # Side 3 at (0.2, 0.4): first pixel floor(0.2 - 2 + 0.5) = -2 (x), floor(0.4 - 2 + 0.5) = -2.
    patch = get_subwindow(image, (0.2, 0.4), 3, 3, fill)
    expected = np.empty((3, 3, 3), np.float32)
    expected[:] = [7, 8, 9]
    expected[2, 2] = image[0, 0]
    assert np.array_equal(patch, expected.transpose(2, 0, 1))
    inside = get_subwindow(image, (3.0, 1.6), 3, 3, fill)  # x floor(1.5) = 1..3, y 0..2
    assert np.array_equal(inside, image[0:3, 1:4].transpose(2, 0, 1).astype(np.float32))


# ---- the runtime's pieces for TCTrack's rules ---------------------------------------------------
def test_subwindow_gives_pysots_crop() -> None:
    from mtt_runtime.subwindow import crop_subwindow_into, subwindow_side

    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (60, 80, 3), dtype=np.uint8)
    fill = frame.mean(axis=(0, 1)) + 0.7  # fractional: the padding truncates it
    out = np.empty((3, 31, 31), np.float32)
    for _ in range(60):
        center = (float(rng.uniform(-40, 120)), float(rng.uniform(-40, 100)))
        side = subwindow_side(float(rng.choice([31.0, rng.uniform(5, 140)])))
        crop_subwindow_into(frame, center, side, 31, fill, out)
        assert np.array_equal(out, get_subwindow(frame, center, 31, side, fill)), (center, side)
    assert subwindow_side(406.5) == 406 and subwindow_side(407.5) == 408  # half to even


class RandomHeads(FixedHeads):
    """Seeded random head maps each frame (some loc values past 0.99 and past 1)."""

    def __init__(self, seed: int) -> None:
        super().__init__(np.zeros((4, 11, 11)))
        self.rng = np.random.default_rng(seed)

    def run(self, graph: str, feeds: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        if graph == REFINE:
            self.cls = self.rng.normal(0, 2, (1, 2, 11, 11)).astype(np.float32)
            self.quality = self.rng.normal(0, 1, (1, 1, 11, 11)).astype(np.float32)
            loc = self.rng.uniform(-0.2, 0.5, (1, 4, 11, 11))
            loc.reshape(-1)[self.rng.integers(0, loc.size, 40)] = [0.995, 1.05] * 20
            self.loc = loc.astype(np.float32)
        return super().run(graph, feeds)


class _RuntimeEngine:
    """A fake graph engine as the runtime's ``Engine``: wired and ruled as the manifest says."""

    def __init__(self, graphs, manifest: Manifest) -> None:
        self.run = graphs.run
        self.constants = manifest.constants
        self.rules = rules_of(manifest.extra)
        self.wiring = StateWiring.of(manifest)

    def roi(self, feature, centers):
        raise AssertionError("TCTrack has no region of interest")


def _runtime_tracking(graphs, manifest, frames, box) -> list[tuple[tuple[float, ...], float]]:
    tracker = Tracker(_RuntimeEngine(graphs, manifest))
    tracker.init(frames[0], box)
    return [(r.box, r.confidence) for r in (tracker.update(f) for f in frames[1:])]


def _reference_tracking(engine, constants, frames, box) -> list[tuple[tuple[float, ...], float]]:
    tracker = ReferenceTCTrack(engine, constants)
    tracker.init(frames[0], box)
    return [(r.box, r.score) for r in (tracker.track(f) for f in frames[1:])]


def _worst(a, b) -> tuple[float, float]:
    boxes = max(float(np.max(np.abs(np.subtract(x[0], y[0])))) for x, y in zip(a, b, strict=True))
    return boxes, max(abs(x[1] - y[1]) for x, y in zip(a, b, strict=True))


def test_the_runtime_tracks_as_tctrack_on_any_heads(tctrack_export) -> None:
    manifest = load_manifest(tctrack_export[0])
    rng = np.random.default_rng(3)
    frames = [rng.integers(0, 256, (120, 160, 3), dtype=np.uint8) for _ in range(40)]
    # Inside, across the border, and larger than half the frame (the large-target rule).
    for seed, box in enumerate([(60.0, 40.0, 30.0, 20.0), (-10.0, 90.0, 40.0, 40.0),
                                (5.0, 5.0, 140.0, 100.0)]):
        ours = _runtime_tracking(RandomHeads(seed), manifest, frames, box)
        theirs = _reference_tracking(RandomHeads(seed), manifest.constants, frames, box)
        worst_box, worst_score = _worst(ours, theirs)
        # The same cells every frame; what is left is TCTrack's float32 decoding (the reference
        # keeps it, the runtime decodes in float64): 3e-5 px here, 1e-13 px when both use float64.
        assert worst_box < 1e-4 and worst_score < 1e-6, (box, worst_box, worst_score)


def test_the_runtime_tracks_as_the_reference_on_the_exports_graphs(tctrack_export) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip

    clip = generate_clip(ClipSpec(frames=5, scale_change=0.2, seed=9))
    box = tuple(float(v) for v in clip.boxes[0])
    engine = OnnxEngine(tctrack_export[0])
    ours = _runtime_tracking(engine, engine.manifest, clip.frames, box)
    theirs = _reference_tracking(engine, engine.constants, clip.frames, box)
    worst_box, worst_score = _worst(ours, theirs)
    assert worst_box < 1e-4 and worst_score < 1e-6, (worst_box, worst_score)  # float32 decode


def test_the_runtime_tracks_a_tctrack_export_without_torch(tctrack_export) -> None:
    from torchless import run_without_torch

    proc = run_without_torch(f'''
        import numpy as np
        from mtt_runtime.tracker import Tracker
        tracker = Tracker({str(tctrack_export[0])!r})
        frame = np.full((120, 160, 3), 90, np.uint8)
        tracker.init(frame, (60.0, 40.0, 30.0, 20.0))
        assert len(tracker.update(frame).box) == 4
    ''')
    assert proc.returncode == 0 and proc.stdout.strip().endswith("ok"), proc.stderr

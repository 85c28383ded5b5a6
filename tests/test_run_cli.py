"""``mtt-run`` (mtt_runtime.frontends.run_cli): outputs, scores, bad input, Ctrl-C.

Every tracked frame runs the full network on the CPU, so clips are a handful of frames and one
run serves several checks. Error paths run the installed console script in a subprocess, to see
the real exit code and stderr.
"""

from __future__ import annotations

import json
import math
import os
import re
import shutil
import signal
import stat
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest
from broken_videos import truncated_avi
from click.testing import CliRunner, Result
from diskfull import file_size_limit, no_space_error

from mtt_runtime.frontends import run_cli as cli
from mtt_runtime.frontends.run_cli import format_box, run_main
from mtt_runtime.frontends.video import parse_box, read_boxes
from mtt_runtime.synthetic.clips import (
    Clip,
    ClipSpec,
    generate_clip,
    write_otb_sequence,
    write_video,
)
from mtt_runtime.tracker import STAGES, Tracker

FRAMES = 6
ENTRY_KEYS = {"frame", "box", "confidence", "present", "presence", "memory_updated", "latency_ms",
              "skipped"}
_SCRIPT = Path(sys.executable).parent / "mtt-run"


@pytest.fixture(scope="module")
def clip() -> Clip:
    return generate_clip(
        ClipSpec(frames=FRAMES, width=320, height=240, target_size=(40, 30), seed=5)
    )


@pytest.fixture(scope="module")
def data(clip: Clip, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """clip.mp4, an OTB sequence folder seq/ (with groundtruth_rect.txt) and gt.txt."""
    root = tmp_path_factory.mktemp("run_cli")
    write_video(clip, root / "clip.mp4")
    write_otb_sequence(clip, root / "seq")
    shutil.copy(root / "seq" / "groundtruth_rect.txt", root / "gt.txt")
    return root


def _init(clip: Clip) -> str:
    return format_box(tuple(float(v) for v in clip.boxes[0]))


def _invoke(args: list[str]) -> Result:
    return CliRunner().invoke(run_main, [str(a) for a in args])


def _script(args: list[Any], env: dict[str, str] | None = None) -> subprocess.CompletedProcess:
    command = [str(_SCRIPT)] if _SCRIPT.exists() else [
        sys.executable, "-c", "from mtt_runtime.frontends.run_cli import run_main; run_main()"
    ]
    return subprocess.run(
        command + [str(a) for a in args], capture_output=True, text=True, timeout=120,
        env={**os.environ, **(env or {})},
    )


def _lines(path: Path) -> list[str]:
    return path.read_text().splitlines()


def _video_frames(path: Path) -> int:
    capture = cv2.VideoCapture(str(path))
    count = 0
    while capture.grab():
        count += 1
    capture.release()
    return count


# -- a full run on a video file ----------------------------------------------------------------


@pytest.fixture(scope="module")
def video_run(model_dir: Path, clip: Clip, data: Path, tmp_path_factory: pytest.TempPathFactory):
    out = tmp_path_factory.mktemp("video_run")
    result = _invoke([
        data / "clip.mp4", "--init", _init(clip), "--model", model_dir,
        "--output", out / "boxes.txt", "--json", out / "run.json",
        "--save-video", out / "run.mp4", "--gt", data / "gt.txt", "--tau", "0",
    ])
    return result, out


def test_video_boxes_file(video_run, clip: Clip) -> None:
    result, out = video_run
    assert result.exit_code == 0, result.output
    lines = _lines(out / "boxes.txt")
    assert len(lines) == FRAMES
    assert lines[0] == _init(clip)
    boxes = read_boxes(out / "boxes.txt")
    assert np.isfinite(boxes).all() and (boxes[:, 2:] > 0).all()
    assert not list(out.glob("*.tmp*"))  # every temporary renamed


def test_video_json(video_run) -> None:
    _, out = video_run
    doc = json.loads((out / "run.json").read_text())
    assert {"video", "model", "tau", "init", "summary", "scores", "frames"} <= set(doc)
    assert doc["tau"] == 0.0
    frames = doc["frames"]
    assert len(frames) == FRAMES
    assert all(set(f) == ENTRY_KEYS for f in frames)
    assert [f["frame"] for f in frames] == list(range(FRAMES))
    assert frames[0]["confidence"] is None and frames[0]["box"] == doc["init"]
    for f in frames[1:]:
        assert isinstance(f["confidence"], float) and isinstance(f["memory_updated"], bool)
        assert f["latency_ms"] > 0 and f["skipped"] is False
    # tau 0: the memory update fires whenever the confidence is positive.
    assert any(f["memory_updated"] for f in frames[1:])
    assert set(doc["summary"]["mean_latency_ms"]) == {*STAGES, "total"}


def test_video_saved(video_run) -> None:
    _, out = video_run
    assert _video_frames(out / "run.mp4") == FRAMES


def test_video_summary_and_scores(video_run, data: Path) -> None:
    result, out = video_run
    stdout = result.stdout
    assert "frames: 6" in stdout
    assert "FPS" in stdout
    assert all(stage in stdout for stage in STAGES)
    assert f"wrote boxes: {out / 'boxes.txt'}" in stdout
    assert f"wrote video: {out / 'run.mp4'}" in stdout
    assert "precision@20px:" in stdout and "success AUC:" in stdout
    assert "6 frames scored" in stdout
    doc = json.loads((out / "run.json").read_text())
    assert 0.0 <= doc["scores"]["precision"] <= 1.0
    assert doc["scores"]["frames"] == FRAMES and doc["scores"]["note"] is None
    # No warnings; at most a periodic progress line, should this machine be slow.
    assert all(re.fullmatch(r"mtt-run: frame \d+/6", line) for line in result.stderr.splitlines())


# -- a folder of frames, --frames, gt of another length ----------------------------------------


def test_folder_with_frame_limit(model_dir: Path, clip: Clip, data: Path, tmp_path: Path) -> None:
    result = _invoke([
        data / "seq", "--init", _init(clip), "--model", model_dir, "-o", tmp_path / "b.txt",
        "--frames", 3, "--gt", data / "seq" / "groundtruth_rect.txt", "--quiet",
    ])
    assert result.exit_code == 0, result.output
    lines = _lines(tmp_path / "b.txt")
    assert len(lines) == 3 and lines[0] == _init(clip)
    assert "ground truth has 6 boxes for 3 frames: scored the first 3" in result.stdout


def test_same_boxes_as_the_tracker(model_dir: Path, clip: Clip, data: Path, tmp_path: Path):
    # The folder's JPEGs read back identically, so the CLI must reproduce the library exactly.
    result = _invoke([data / "seq", "--init", _init(clip), "--model", model_dir,
                      "--json", tmp_path / "r.json", "--frames", 3, "-q", "--precision", "fp32"])
    assert result.exit_code == 0, result.output
    images = sorted((data / "seq" / "img").iterdir())
    frames = [cv2.imread(str(p)) for p in images[:3]]
    tracker = Tracker(model_dir)
    tracker.init(frames[0], parse_box(_init(clip)))  # the box as the CLI got it
    want = [tracker.update(f).box for f in frames[1:]]
    got = [f["box"] for f in json.loads((tmp_path / "r.json").read_text())["frames"][1:]]
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_undecodable_frame_is_reported_and_skipped(
    model_dir: Path, clip: Clip, data: Path, tmp_path: Path
) -> None:
    seq = tmp_path / "seq"
    shutil.copytree(data / "seq", seq)
    (seq / "img" / "0003.jpg").write_bytes(b"not a jpeg")  # frame index 2
    result = _invoke([seq, "--init", _init(clip), "--model", model_dir, "-o", tmp_path / "b.txt",
                      "--json", tmp_path / "b.json", "--frames", 4, "-q"])
    assert result.exit_code == 0, result.output
    assert result.stderr.splitlines() == [
        "mtt-run: warning: frame 2 skipped: 0003.jpg: not a decodable image"
    ]
    lines = _lines(tmp_path / "b.txt")
    assert len(lines) == 4 and lines[2] == lines[1]  # the previous box, so line i = frame i
    frames = json.loads((tmp_path / "b.json").read_text())["frames"]
    assert [f["skipped"] for f in frames] == [False, False, True, False]
    assert frames[2]["confidence"] is None and frames[2]["latency_ms"] is None
    assert "1 undecodable, skipped" in result.stdout


def test_target_leaving_the_frame(model_dir: Path, tmp_path: Path) -> None:
    # A square drifting out through the right edge, from a box at the border; and a 2x2 box in
    # the corner. Neither may produce NaN, a crash or a box of no size.
    folder = tmp_path / "exit"
    folder.mkdir()
    for i in range(4):
        frame = np.full((120, 160, 3), 90, np.uint8)
        frame[50:62, 140 + 10 * i :] = (30, 220, 250)
        cv2.imwrite(str(folder / f"{i:03d}.png"), frame)
    for init in ("140,50,12,12", "158,118,2,2"):
        out = tmp_path / "boxes.txt"
        result = _invoke([folder, "--init", init, "--model", model_dir, "-o", out, "-q"])
        assert result.exit_code == 0, result.output
        boxes = read_boxes(out)
        assert len(boxes) == 4 and np.isfinite(boxes).all() and (boxes[:, 2:] > 0).all()
        centres = boxes[:, :2] + boxes[:, 2:] / 2
        assert ((centres >= 0) & (centres <= [160, 120])).all()


def test_existing_output_is_replaced(model_dir: Path, clip: Clip, data: Path, tmp_path: Path):
    out = tmp_path / "b.txt"
    out.write_text("old\n" * 50)
    result = _invoke([data / "seq", "--init", _init(clip), "--model", model_dir, "-o", out,
                      "--frames", 1, "-q"])
    assert result.exit_code == 0, result.output
    assert _lines(out) == [_init(clip)]
    assert "speed: n/a" in result.stdout


def test_help_teaches() -> None:
    result = _invoke(["--help"])
    assert result.exit_code == 0
    text = result.output
    assert "Example:" in text and "mtt-run clip.mp4 --init" in text
    assert "repeats the previous box" in text  # the documented bad-frame rule
    for option in ("--model", "--output", "--json", "--save-video", "--gt", "--tau",
                   "--threads", "--frames", "--quiet"):
        assert option in text


def test_format_box() -> None:
    assert format_box((300.0, 160.0, 48.0, 32.0)) == "300,160,48,32"
    assert format_box((1.23456, -0.0001, 2.5, 10.1)) == "1.235,0,2.5,10.1"


# -- bad input: one line, exit 2, nothing written ----------------------------------------------


def _bad_inputs(data: Path, model_dir: Path, tmp: Path) -> list[tuple[list[Any], str]]:
    (tmp / "text.mp4").write_text("not a video\n")
    (tmp / "empty.mp4").write_bytes(b"")
    (tmp / "no_images").mkdir()
    (tmp / "not_a_model").mkdir()
    bad_hash = tmp / "bad_hash"
    shutil.copytree(model_dir, bad_hash)
    with open(bad_hash / "mutual_transformer.onnx", "ab") as f:
        f.write(b"\0")
    newer = tmp / "newer"
    shutil.copytree(model_dir, newer)
    manifest = json.loads((newer / "manifest.json").read_text())
    manifest["format_version"] = 99
    (newer / "manifest.json").write_text(json.dumps(manifest))
    video, box, model = data / "clip.mp4", "100,80,40,30", ["--model", model_dir]
    return [
        ([tmp / "missing.mp4", "--init", box, *model], "missing.mp4: no such file or folder"),
        ([tmp / "text.mp4", "--init", box, *model], "not a video OpenCV can read"),
        ([tmp / "empty.mp4", "--init", box, *model], "file is empty, not a video"),
        ([tmp / "no_images", "--init", box, *model], "folder contains no images"),
        ([video, "--init", "1,2,3", *model], "--init: invalid box '1,2,3': expected 4 numbers"),
        ([video, "--init", "a,2,3,4", *model], "x='a' is not a number"),
        ([video, "--init", "10,10,0,5", *model], "width and height must be positive"),
        ([video, "--init", "10,10,-4,5", *model], "width and height must be positive"),
        ([video, "--init", "400,10,20,20", *model], "lies entirely outside the 320x240 frame"),
        ([video, "--init", box, *model, "-o", tmp / "nowhere" / "b.txt"],
         "nowhere does not exist"),
        ([video, "--init", box, *model, "--json", tmp / "no_images"], "is a folder"),
        ([video, "--init", box, *model, "--save-video", tmp / "nowhere" / "v.mp4"],
         "does not exist"),
        ([video, "--init", box, *model, "--save-video", tmp / "v.mkv"],
         "unsupported extension '.mkv'"),
        ([video, "--init", box, *model, "-o", video], "--output and VIDEO name the same file"),
        ([video, "--init", box, *model, "--gt", tmp / "missing.txt"], "--gt:"),
        ([video, "--init", box, *model, "--tau", "nan"], "'nan' is not a finite number"),
        ([video, "--init", box, *model, "--frames", "0"], "--frames must be at least 1"),
        ([video, "--init", box, "--model", tmp / "not_a_model"], "no manifest.json"),
        ([video, "--init", box, "--model", bad_hash], "does not match the SHA-256"),
        ([video, "--init", box, "--model", newer], "newer than this runtime reads"),
    ]


def test_bad_input(model_dir: Path, data: Path, tmp_path: Path) -> None:
    out = tmp_path / "out"
    out.mkdir()
    for args, message in _bad_inputs(data, model_dir, tmp_path):
        # A valid output too (unless the case is about that option), to see nothing is written.
        extra = ["--json", out / "r.json"] if "-o" in args else ["-o", out / "b.txt"]
        proc = _script([*args, *extra])
        where = f"mtt-run {' '.join(map(str, args))}"
        assert proc.returncode == 2, f"{where}: {proc.stderr}"
        lines = proc.stderr.splitlines()
        assert len(lines) == 1, f"{where}: {proc.stderr}"
        assert lines[0].startswith("mtt-run: error: ") and message in lines[0], where
        assert "Traceback" not in proc.stderr + proc.stdout
        assert list(out.iterdir()) == [], f"{where} wrote {list(out.iterdir())}"


def test_no_model_anywhere(data: Path, tmp_path: Path) -> None:
    env = {"MTT_HOME": str(tmp_path), "MTT_MODEL": ""}
    proc = _script([data / "clip.mp4", "--init", "100,80,40,30"], env=env)
    assert proc.returncode == 2
    assert proc.stderr.splitlines() == [
        f"mtt-run: error: no model given: pass --model DIR, set $MTT_MODEL, or run 'make demo' "
        f"(it builds one in {tmp_path / 'demo-model'})"
    ]


@pytest.mark.skipif(not hasattr(os, "geteuid") or os.geteuid() == 0,
                    reason="permissions do not bind root")
def test_unreadable_video_and_unwritable_folder(model_dir: Path, data: Path, tmp_path: Path):
    video = tmp_path / "clip.mp4"
    shutil.copy(data / "clip.mp4", video)
    video.chmod(0)
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        proc = _script([video, "--init", "100,80,40,30", "--model", model_dir])
        assert proc.returncode == 2 and "permission denied" in proc.stderr
        proc = _script([data / "clip.mp4", "--init", "100,80,40,30", "--model", model_dir,
                        "-o", locked / "b.txt"])
        assert proc.returncode == 2 and len(proc.stderr.splitlines()) == 1
        assert "cannot write in folder" in proc.stderr
    finally:
        locked.chmod(0o700)


def test_permission_errors_simulated(
    model_dir: Path, data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # The same two checks where root runs the tests: os.access denies exactly these paths.
    locked, video = tmp_path / "locked", tmp_path / "clip.mp4"
    locked.mkdir()
    shutil.copy(data / "clip.mp4", video)
    real_access = os.access
    monkeypatch.setattr(
        os, "access", lambda p, mode: Path(p) not in (locked, video) and real_access(p, mode)
    )
    result = _invoke([video, "--init", "100,80,40,30", "--model", model_dir])
    assert result.exit_code == 2
    assert result.stderr.strip() == f"mtt-run: error: {video}: permission denied"
    result = _invoke([data / "clip.mp4", "--init", "100,80,40,30", "--model", model_dir,
                      "-o", locked / "b.txt"])
    assert result.exit_code == 2
    assert "cannot write in folder" in result.stderr and not list(locked.iterdir())


def test_bad_init_boxes_are_one_line(model_dir: Path, data: Path, tmp_path: Path) -> None:
    for box, message in (("100,100,1e308,1e308", "times the size"),
                         ("100,100,1e154,1e154", "times the size"),
                         ("100,100,1e-300,1e-300", "at least 1 pixel"),
                         ("100,100,5e-324,5e-324", "at least 1 pixel"),
                         ("1_0,1,20,20", "x='1_0' is not a number")):
        result = _invoke([data / "clip.mp4", "--init", box, "--model", model_dir,
                          "-o", tmp_path / "b.txt", "-q"])
        assert result.exit_code == 2, (box, result.output)
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and lines[0].startswith("mtt-run: error: --init: "), lines
        assert message in lines[0], lines[0]
    assert list(tmp_path.iterdir()) == []


# -- what an output may replace ----------------------------------------------------------------


def test_outputs_never_replace_the_inputs(model_dir: Path, data: Path, tmp_path: Path) -> None:
    seq = tmp_path / "seq"
    shutil.copytree(data / "seq", seq)
    video = tmp_path / "clip.mp4"
    shutil.copy(data / "clip.mp4", video)
    (tmp_path / "clip.mp4.gt.txt").write_text((data / "gt.txt").read_text())
    (tmp_path / "link.jpg").symlink_to(seq / "img" / "0002.jpg")
    before = {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()}
    for args, message in (
        ([seq, "-o", seq / "img" / "0005.jpg"], "--output and a frame of VIDEO"),
        ([seq, "--json", seq / "groundtruth_rect.txt"], "--json and VIDEO's ground truth"),
        ([seq / "img", "-o", seq / "groundtruth_rect.txt"], "--output and VIDEO's ground truth"),
        ([seq, "--save-video", tmp_path / "link.jpg"], "unsupported extension"),
        ([seq, "-o", tmp_path / "link.jpg"], "--output and a frame of VIDEO"),
        ([video, "-o", tmp_path / "clip.mp4.gt.txt"], "--output and VIDEO's ground truth"),
        ([video, "--gt", data / "gt.txt", "--json", data / "gt.txt"], "--json and --gt"),
    ):
        result = _invoke([args[0], "--init", "100,80,40,30", "--model", model_dir, *args[1:]])
        assert result.exit_code == 2, (args, result.output)
        lines = result.stderr.splitlines()
        assert len(lines) == 1 and message in lines[0], (args, lines)
    assert {p: p.read_bytes() for p in tmp_path.rglob("*") if p.is_file()} == before


def _device(tmp_path: Path, name: str, minor: int) -> Path:
    """A twin of /dev/<name> in tmp_path where one can be made (as root), so that a regression
    replaces the twin, not the machine's device; elsewhere the real one, which only root could
    replace."""
    twin = tmp_path / name
    try:
        os.mknod(twin, 0o666 | stat.S_IFCHR, os.makedev(1, minor))
    except (OSError, AttributeError):
        return Path("/dev") / name
    return twin


def test_devices_fifos_and_symlinks_as_outputs(model_dir: Path, clip: Clip, data: Path,
                                               tmp_path: Path) -> None:
    fifo = tmp_path / "fifo"
    os.mkfifo(fifo)
    for device in (_device(tmp_path, "full", 7), _device(tmp_path, "null", 3), fifo):
        if not device.exists():
            continue
        mode = device.stat().st_mode
        result = _invoke([data / "clip.mp4", "--init", _init(clip), "--model", model_dir,
                          "-o", device, "-q"])
        assert result.exit_code == 2 and "is a device, FIFO or socket" in result.stderr
        assert device.stat().st_mode == mode  # never replaced by a regular file
    # A symlink is written through: its target gets the boxes, the link stays a link.
    real, link = tmp_path / "real.txt", tmp_path / "link.txt"
    real.write_text("old\n")
    link.symlink_to(real)
    (tmp_path / "json").mkdir()
    dangling = tmp_path / "doc.json"
    dangling.symlink_to(tmp_path / "json" / "r.json")
    result = _invoke([data / "clip.mp4", "--init", _init(clip), "--model", model_dir,
                      "-o", link, "--json", dangling, "--frames", 2, "-q"])
    assert result.exit_code == 0, result.output
    assert link.is_symlink() and dangling.is_symlink()
    assert len(_lines(real)) == 2 and _lines(real)[0] == _init(clip)
    assert len(json.loads((tmp_path / "json" / "r.json").read_text())["frames"]) == 2


def _fsync_fails_for(monkeypatch: pytest.MonkeyPatch, name: str) -> None:
    """fsync of any file whose name holds ``name`` fails as on a full disk."""
    real = os.fsync

    def fsync(fd: int) -> None:
        if name in os.readlink(f"/proc/self/fd/{fd}"):
            raise no_space_error()
        real(fd)

    monkeypatch.setattr(os, "fsync", fsync)


@pytest.mark.skipif(not Path("/proc/self/fd").is_dir(), reason="needs /proc/self/fd")
def test_a_failed_json_leaves_every_output_as_it_was(
    model_dir: Path, clip: Clip, data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    out, doc = tmp_path / "b.txt", tmp_path / "r.json"
    out.write_text("old boxes\n")
    doc.write_text("old json\n")
    # Files of the user's that look like temporaries: no run may touch them.
    mine = {tmp_path / n: f"mine {n}\n" for n in ("b.txt.tmp", ".b.txt.tmp", "r.json.tmp",
                                                   ".r.json.tmp", ".b.txt.1234.tmp")}
    for path, text in mine.items():
        path.write_text(text)
    args = [data / "clip.mp4", "--init", _init(clip), "--model", model_dir, "-o", out,
            "--json", doc, "--frames", 2, "-q"]
    with monkeypatch.context() as patch:
        _fsync_fails_for(patch, "r.json")
        result = _invoke(args)
    assert result.exit_code == 2, result.output
    assert result.stderr.splitlines() == [
        f"mtt-run: error: --json {doc}: cannot write (No space left on device)"
    ]
    assert out.read_text() == "old boxes\n" and doc.read_text() == "old json\n"
    assert {p for p in tmp_path.iterdir()} == {out, doc, *mine}
    assert all(p.read_text() == t for p, t in mine.items())
    result = _invoke(args)
    assert result.exit_code == 0, result.output
    assert len(_lines(out)) == 2 and len(json.loads(doc.read_text())["frames"]) == 2
    assert {p for p in tmp_path.iterdir()} == {out, doc, *mine}
    assert all(p.read_text() == t for p, t in mine.items())


def test_a_saved_video_that_does_not_read_back_keeps_nothing(
    model_dir: Path, clip: Clip, data: Path, tmp_path: Path
) -> None:
    out = tmp_path / "b.txt"
    out.write_text("old\n")
    command = [str(_SCRIPT)] if _SCRIPT.exists() else [
        sys.executable, "-c", "from mtt_runtime.frontends.run_cli import run_main; run_main()"
    ]
    # Room for the boxes but not for the video: OpenCV's writer fails without a word.
    proc = subprocess.run(
        [*command, str(data / "clip.mp4"), "--init", _init(clip), "--model", str(model_dir),
         "-o", str(out), "--save-video", str(tmp_path / "v.mp4"), "-q"],
        capture_output=True, text=True, timeout=120, preexec_fn=file_size_limit(8192),
    )
    assert proc.returncode == 2, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].startswith(
        f"mtt-run: error: --save-video {tmp_path / 'v.mp4'}: wrote {FRAMES} frames but "
    ), lines
    assert list(tmp_path.iterdir()) == [out] and out.read_text() == "old\n"


# -- frames that fail: line i stays frame i ----------------------------------------------------


def test_frames_that_fail_at_the_end_keep_their_lines(
    model_dir: Path, clip: Clip, data: Path, tmp_path: Path
) -> None:
    last = tmp_path / "last"
    shutil.copytree(data / "seq", last)
    (last / "img" / f"{FRAMES:04d}.jpg").write_bytes(b"not a jpeg")
    resized = tmp_path / "resized"
    shutil.copytree(data / "seq", resized)
    for path in sorted((resized / "img").iterdir())[3:]:
        cv2.imwrite(str(path), cv2.resize(cv2.imread(str(path)), (160, 120)))
    truncated = truncated_avi(clip, tmp_path / "cut.avi", keep=3)
    for source, skipped, warning in (
        (last, [5], "frame 5 skipped: 0006.jpg: not a decodable image"),
        (resized, [3, 4, 5], "frame 3 skipped: 0004.jpg: size 160x120 differs"),
        (truncated, [3, 4, 5], "frame 3 skipped: no frame could be read from frame 3 on"),
    ):
        out, doc = tmp_path / "b.txt", tmp_path / "r.json"
        result = _invoke([source, "--init", _init(clip), "--model", model_dir, "-o", out,
                          "--json", doc])
        assert result.exit_code == 0, result.output
        assert warning in result.stderr
        lines = _lines(out)
        assert len(lines) == FRAMES, source
        frames = json.loads(doc.read_text())
        assert [f["frame"] for f in frames["frames"]] == list(range(FRAMES))
        assert [f["frame"] for f in frames["frames"] if f["skipped"]] == skipped
        assert all(lines[i] == lines[skipped[0] - 1] for i in skipped)  # the last box held
        assert frames["summary"]["skipped"] == len(skipped)
        assert f"frames: {FRAMES} ({len(skipped)} undecodable, skipped)" in result.stdout


# -- Ctrl-C ------------------------------------------------------------------------------------


@pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")
def test_sigint_keeps_results(model_dir: Path, tmp_path: Path) -> None:
    long_clip = generate_clip(ClipSpec(frames=40, width=320, height=240, target_size=(40, 30)))
    video = write_video(long_clip, tmp_path / "long.mp4")
    out, doc, saved = tmp_path / "b.txt", tmp_path / "r.json", tmp_path / "v.avi"
    command = [str(_SCRIPT)] if _SCRIPT.exists() else [
        sys.executable, "-c", "from mtt_runtime.frontends.run_cli import run_main; run_main()"
    ]
    command += [str(video), "--init", format_box(tuple(long_clip.boxes[0])), "--model",
                str(model_dir), "-o", str(out), "--json", str(doc), "--save-video", str(saved)]
    # A shell's background job may have inherited SIGINT ignored; Ctrl-C must reach the child.
    proc = subprocess.Popen(
        command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL),
    )
    _wait_for_staged_lines(proc, tmp_path, out)
    assert proc.poll() is None, "finished before it could be interrupted"
    proc.send_signal(signal.SIGINT)
    stdout, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 130, stderr
    assert "Traceback" not in stderr
    kept = _lines(out)
    assert 3 <= len(kept) < 40 and kept[0] == format_box(tuple(long_clip.boxes[0]))
    frames = json.loads(doc.read_text())["frames"]
    assert len(frames) == len(kept)
    assert _video_frames(saved) == len(kept)
    assert f"frames: {len(kept)} (interrupted)" in stdout
    assert "interrupted after" in stderr
    assert not list(tmp_path.glob(".*.tmp*"))


def _wait_for_staged_lines(proc: subprocess.Popen, folder: Path, out: Path) -> None:
    """Until the run has staged three lines of ``out`` in ``folder`` (or ended, or 90 s)."""
    deadline = time.monotonic() + 90
    while time.monotonic() < deadline and proc.poll() is None:
        staged = list(folder.glob(f".{out.name}.*.tmp"))
        if staged and staged[0].read_text().count("\n") >= 3:
            break
        time.sleep(0.05)


@pytest.mark.skipif(os.name != "posix", reason="needs POSIX signals")
def test_sigterm_keeps_the_old_outputs_and_removes_its_staged_files(model_dir: Path,
                                                                    tmp_path: Path) -> None:
    long_clip = generate_clip(ClipSpec(frames=40, width=320, height=240, target_size=(40, 30)))
    video = write_video(long_clip, tmp_path / "long.mp4")
    out, doc, saved = tmp_path / "b.txt", tmp_path / "r.json", tmp_path / "v.mp4"
    old = {out: b"old boxes\n", doc: b"old json\n", saved: video.read_bytes()}
    for path, data in old.items():
        path.write_bytes(data)
    command = [str(_SCRIPT)] if _SCRIPT.exists() else [
        sys.executable, "-c", "from mtt_runtime.frontends.run_cli import run_main; run_main()"
    ]
    command += [str(video), "--init", format_box(tuple(long_clip.boxes[0])), "--model",
                str(model_dir), "-o", str(out), "--json", str(doc), "--save-video", str(saved)]
    proc = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    _wait_for_staged_lines(proc, tmp_path, out)
    assert proc.poll() is None, "finished before it could be stopped"
    assert list(tmp_path.glob(".v.*.tmp.mp4"))
    proc.send_signal(signal.SIGTERM)
    _, stderr = proc.communicate(timeout=60)
    assert proc.returncode == 143, stderr
    assert stderr.splitlines()[-1] == "mtt-run: terminated", stderr
    assert "Traceback" not in stderr
    assert {path: path.read_bytes() for path in old} == old
    assert sorted(p.name for p in tmp_path.iterdir()) == ["b.txt", "long.mp4", "r.json", "v.mp4"]


@pytest.mark.parametrize("keep_suffix", [False, True])
def test_the_next_writer_removes_what_a_killed_one_staged(tmp_path: Path,
                                                          keep_suffix: bool) -> None:
    from mtt_runtime.atomic_output import StagedFile

    dead = subprocess.Popen([sys.executable, "-c", "pass"])
    dead.wait()
    target = tmp_path / "v.mp4"
    name = (lambda pid, rand: f".v.{pid}-{rand}.tmp.mp4") if keep_suffix else (
        lambda pid, rand: f".v.mp4.{pid}-{rand}.tmp")
    stale = [tmp_path / name(dead.pid, "k1ll3d_a"), tmp_path / name(dead.pid, "x9y8z7w6")]
    live = tmp_path / name(os.getpid(), "runn1ng0")  # a writer at work: stays
    # Files of the user's (or another target's) that look alike: stay.
    others = [tmp_path / n for n in (".v.mp4.tmp", ".v.mp4.1234.tmp", "v.mp4.99-abc.tmp",
                                     f".w.mp4.{dead.pid}-abcdefgh.tmp",
                                     f".v.{dead.pid}-abcdefgh.tmp.avi")]
    for path in [*stale, live, *others]:
        path.write_text("staged")
    staged = StagedFile(target, keep_suffix=keep_suffix)
    assert str(os.getpid()) in staged.tmp.name
    staged.discard()
    assert sorted(tmp_path.iterdir()) == sorted([live, *others])


def test_interrupt_after_k_frames_in_process(
    model_dir: Path, clip: Clip, data: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    # Deterministic twin of the signal test: the third update raises KeyboardInterrupt.
    class Interrupted(Tracker):
        calls = 0

        def update(self, frame):  # type: ignore[override]
            type(self).calls += 1
            if self.calls == 3:
                raise KeyboardInterrupt
            return super().update(frame)

    monkeypatch.setattr(cli, "Tracker", Interrupted)
    result = _invoke([data / "seq", "--init", _init(clip), "--model", model_dir,
                      "-o", tmp_path / "b.txt", "--json", tmp_path / "r.json", "-q"])
    assert result.exit_code == 130
    assert len(_lines(tmp_path / "b.txt")) == 3  # init + two updates
    doc = json.loads((tmp_path / "r.json").read_text())
    assert doc["summary"]["interrupted"] is True and len(doc["frames"]) == 3
    assert "frames: 3 (interrupted)" in result.stdout
    assert not math.isnan(doc["summary"]["fps"])


def test_ctrl_c_inside_a_frame_waits_for_the_frame_to_reach_every_output() -> None:
    import os

    from mtt_runtime.frontends.run_cli import _ctrl_c_deferred

    # A background job may start with SIGINT ignored: set Python's handler for the test.
    outer = signal.signal(signal.SIGINT, signal.default_int_handler)
    try:
        done: list[str] = []
        with pytest.raises(KeyboardInterrupt):
            with _ctrl_c_deferred():
                os.kill(os.getpid(), signal.SIGINT)
                time.sleep(0.05)  # the signal is handled here, between two outputs
                done.append("video")
        assert done == ["video"]
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler

        # Where SIGINT is ignored, it stays ignored.
        signal.signal(signal.SIGINT, signal.SIG_IGN)
        with _ctrl_c_deferred():
            os.kill(os.getpid(), signal.SIGINT)
            time.sleep(0.05)
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
    finally:
        signal.signal(signal.SIGINT, outer)

"""The marked-clip benchmark: the shipped ground truth read as make eval-marked reads it, the
long-term figures taken on key frames only, and the cuts of make data's videos."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from benchmarks.marked.cut import MARKED_DIR, SIDE_FILES, Cut, read_cuts, write_cut
from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.datasets import load_dataset
from mtt_runtime.evaluation.longterm import (
    evaluate_longterm,
    has_absences,
    read_absences,
    read_key_frames,
    sequence_frames,
)
from mtt_runtime.evaluation.presence_files import ReportedPresence
from mtt_runtime.frontends.video import open_source, open_writer

# sequence -> (frames, key frames, absent key frames, absences named), as the README's table.
SHIPPED = {
    "cup": (217, 22, 0, []),
    "box": (455, 46, 0, []),
    "vtest-red-coat": (221, 23, 3, [("out-of-view", 150, 30)]),
    "vtest-navy-jacket": (231, 24, 13, [("out-of-view", 50, 130)]),
    "vtest-blonde-woman": (231, 24, 14, [("out-of-view", 40, 140)]),
    "vtest-light-blue-hood": (181, 19, 8, [("out-of-view", 110, 71)]),  # away to the end
}
VIDEO_OF = {"cup": "cup.mp4", "box": "box.mp4"}


def _clips(tmp_path: Path, names: list[str]) -> Path:
    """The shipped files of ``names`` in a video-layout folder, each video an empty stand-in
    (the loader reads the ground truth, not the frames)."""
    folder = tmp_path / "clips"
    folder.mkdir()
    for name in names:
        video = VIDEO_OF.get(name, f"{name}.avi")
        (folder / video).touch()
        shutil.copy(MARKED_DIR / f"{video}.gt.txt", folder)
        for side in ("keyframes.txt", "absences.txt"):
            if (MARKED_DIR / f"{name}.{side}").is_file():
                shutil.copy(MARKED_DIR / f"{name}.{side}", folder)
    return folder


def test_shipped_ground_truth_parses_into_the_marked_sequences(tmp_path: Path) -> None:
    dataset = load_dataset(_clips(tmp_path, list(SHIPPED)), "video")
    assert not dataset.skipped
    assert sorted(s.name for s in dataset.sequences) == sorted(SHIPPED)
    for seq in dataset.sequences:
        frames, keys, absent, absences = SHIPPED[seq.name]
        key = read_key_frames(seq)
        gt = seq.ground_truth()
        assert seq.frames == frames, seq.name
        assert key is not None and len(key) == keys, seq.name
        assert set(np.diff(key)) == {10}, seq.name  # every 10th frame, from frame 0
        marked_absent = np.isnan(gt[key]).all(axis=1)
        assert int(marked_absent.sum()) == absent, seq.name
        assert read_absences(seq) == absences, seq.name
        # Each absence runs from its first absent key frame to the next key frame marked
        # present (the target back), or to the sequence's end.
        for _, first, length in absences:
            assert np.isnan(gt[first]).all()
            assert first + length == frames or np.isfinite(gt[first + length]).all()
            assert np.isnan(gt[key[(key >= first) & (key < first + length)]]).all()
        boxes = gt[key[~marked_absent]]
        assert (boxes[:, 2:] > 0).all(), seq.name


def test_the_cuts_have_as_many_frames_as_their_ground_truth() -> None:
    cuts = read_cuts()
    assert {c.name for c in cuts} == {n for n in SHIPPED if n not in VIDEO_OF}
    for cut in cuts:
        assert cut.frames == SHIPPED[cut.name][0]
        for pattern in SIDE_FILES:
            assert (MARKED_DIR / pattern.format(name=cut.name)).is_file()


def test_key_frames_keep_unmarked_rows_out_of_the_long_term_figures(tmp_path: Path) -> None:
    # cup and box mark no absence: their NaN rows are frames not marked, so no long-term
    # figures; without the key-frame list every such row would be an absent target.
    still = load_dataset(_clips(tmp_path, ["cup", "box"]), "video")
    assert not has_absences(still)
    (still.root / "cup.keyframes.txt").unlink()
    assert has_absences(load_dataset(still.root, "video"))


def test_long_term_figures_on_key_frames_count_frames_of_the_video() -> None:
    # 41 frames marked every 10th: present on 0, 10, absent on 20, back on 30 and 40.
    g = [0.0, 0.0, 10.0, 10.0]
    gt = np.full((41, 4), math.nan)
    for f in (0, 10, 30, 40):
        gt[f] = g
    pred = np.tile(g, (41, 1))
    pred[30] = [50, 50, 10, 10]  # missed on the return, found 10 frames later
    presence = ReportedPresence.always(41)
    frames = sequence_frames("s", pred, gt, presence, [("out-of-view", 20, 10)],
                             key_frames=np.arange(0, 41, 10))
    assert frames.visible.tolist() == [True, False, True, True]
    assert frames.iou.tolist() == [1.0, 0.0, 0.0, 1.0]
    (ret,) = frames.returns
    assert (ret.frame, ret.away, ret.kind, ret.taken) == (30, 10, "out-of-view", 10)
    # The same rows read without the key frames: every unmarked row is an absent target (37
    # of frames 1-40) and each marked frame after one is a return.
    every = sequence_frames("s", pred, gt, presence)
    assert np.count_nonzero(~every.visible) == 37
    assert [r.frame for r in every.returns] == [10, 30, 40]


def test_key_frames_file_errors_are_one_line(tmp_path: Path) -> None:
    folder = _clips(tmp_path, ["vtest-red-coat"])
    keys = folder / "vtest-red-coat.keyframes.txt"
    seq = load_dataset(folder, "video").sequences[0]
    keys.write_text("".join(f"{k}\n" for k in range(10, 221, 10)))
    with pytest.raises(InputError, match="frame 0"):
        read_key_frames(seq)
    keys.write_text("0\n20\n")  # frame 10 has a box
    with pytest.raises(InputError, match="frame 10 has a box"):
        read_key_frames(seq)
    keys.write_text("0\nten\n")
    with pytest.raises(InputError, match=":2: expected a frame number"):
        read_key_frames(seq)
    keys.write_text("0\n221\n")
    with pytest.raises(InputError, match="not one of the 221 frames"):
        read_key_frames(seq)


def test_longterm_evaluation_reads_the_key_frames(tmp_path: Path) -> None:
    dataset = load_dataset(_clips(tmp_path, ["vtest-navy-jacket"]), "video")
    seq = dataset.sequences[0]
    gt = seq.ground_truth()
    # A tracker that sits on the truth where it is marked and says present throughout.
    pred = np.where(np.isnan(gt), 0.0, gt)
    pred[np.isnan(gt).all(axis=1)] = gt[0]
    figures = evaluate_longterm("T", dataset, {seq.name: pred}, {})
    assert figures.absent_frames == 13 and figures.flagged_absent == 0
    assert figures.present_frames == 10 and figures.kept_present == 10
    assert figures.reacquired() == (1, 1)
    assert figures.returns[0].frame == 180 and figures.returns[0].taken == 0


def test_write_cut_keeps_the_frames_asked_for(tmp_path: Path) -> None:
    source = tmp_path / "src"
    source.mkdir()
    with open_writer(source / "clip.avi", 10.0, (64, 48)) as writer:
        for i in range(12):
            writer.write(np.full((48, 64, 3), 20 * i, np.uint8))
    out = tmp_path / "out"
    out.mkdir()
    write_cut(Cut("part", "clip.avi", 3, 7), source, out)
    with open_source(out / "part.avi") as cut:
        levels = [float(f.image.mean()) for f in cut]
    assert len(levels) == 5
    assert np.allclose(levels, [60, 80, 100, 120, 140], atol=3)
    with pytest.raises(InputError, match="6 frames for the 7"):
        write_cut(Cut("long", "clip.avi", 6, 12), source, out)

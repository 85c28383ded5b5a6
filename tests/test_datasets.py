"""Reading the real benchmarks' folder layouts (mtt_runtime.evaluation.datasets).

Each test writes a tiny folder in the layout of one released dataset (3-4 frames of 32x24
images) and checks the sequences, ground truth, attributes and detection read from it.
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from mtt_runtime.errors import InputError
from mtt_runtime.evaluation.datasets import (
    UAV123_ATTRIBUTES,
    detect_layout,
    load_dataset,
)
from mtt_runtime.frontends.video import open_source

BOX = "4,5,10,8"


def _frames(folder: Path, count: int, digits: int, start: int = 1) -> None:
    folder.mkdir(parents=True, exist_ok=True)
    for i in range(start, start + count):
        image = np.full((24, 32, 3), 40 * (i % 5), np.uint8)
        cv2.imwrite(str(folder / f"{i:0{digits}d}.jpg"), image)


def _gt(path: Path, lines: list[str]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{line}\n" for line in lines))


def _frame_count(source: Path) -> int:
    with open_source(str(source)) as frames:
        return sum(1 for _ in frames)


def test_otb_layout(tmp_path: Path) -> None:
    # OTB100: <seq>/img/0001.jpg, groundtruth_rect.txt (commas or tabs).
    _frames(tmp_path / "Car4" / "img", 3, 4)
    _gt(tmp_path / "Car4" / "groundtruth_rect.txt", [BOX, "5\t5\t10\t8", "6,5,10,8"])
    _frames(tmp_path / "Bolt" / "img", 4, 4)
    _gt(tmp_path / "Bolt" / "groundtruth_rect.txt", [BOX] * 4)
    (tmp_path / "notes").mkdir()  # a folder without ground truth is not a sequence
    assert detect_layout(tmp_path) == "otb"
    data = load_dataset(tmp_path)
    assert data.layout == "otb" and data.name == tmp_path.name
    assert [s.name for s in data.sequences] == ["Bolt", "Car4"]
    car = data.by_name()["Car4"]
    assert car.frames == 3 and car.source == tmp_path / "Car4" / "img"
    np.testing.assert_array_equal(car.ground_truth()[1], [5, 5, 10, 8])
    assert _frame_count(car.source) == 3
    # One sequence folder on its own is a dataset of one.
    assert [s.name for s in load_dataset(tmp_path / "Car4").sequences] == ["Car4"]


def test_dtb70_layout_with_our_attributes(tmp_path: Path) -> None:
    # DTB70: the OTB layout with 5-digit frame names; attributes.txt is ours (generated suites).
    _frames(tmp_path / "BMX4" / "img", 4, 5)
    _gt(tmp_path / "BMX4" / "groundtruth_rect.txt", [BOX] * 4)
    (tmp_path / "BMX4" / "attributes.txt").write_text("Fast Motion\nCamera Motion\n")
    data = load_dataset(tmp_path, layout="dtb70")
    seq = data.sequences[0]
    assert data.layout == "otb" and seq.name == "BMX4" and seq.frames == 4
    assert seq.attributes == ("Fast Motion", "Camera Motion")
    assert sorted(p.name for p in seq.source.iterdir())[0] == "00001.jpg"


def _uav123(root: Path, subset: str) -> None:
    _frames(root / "data_seq" / subset / "bike1", 4, 6)
    _gt(root / "anno" / subset / "bike1.txt", [BOX, "NaN,NaN,NaN,NaN", "NaN,NaN,NaN,NaN", BOX])
    flags = ["0"] * 12
    flags[UAV123_ATTRIBUTES.index("Full Occlusion")] = "1"
    flags[UAV123_ATTRIBUTES.index("Similar Object")] = "1"
    _gt(root / "anno" / subset / "att" / "bike1.txt", [",".join(flags)])
    _frames(root / "data_seq" / subset / "car2", 3, 6)
    _gt(root / "anno" / subset / "car2.txt", [BOX] * 3)
    # bird1_1 is a frame range of data_seq/<subset>/bird1 (configSeqs.m): not supported.
    _frames(root / "data_seq" / subset / "bird1", 3, 6)
    _gt(root / "anno" / subset / "bird1_1.txt", [BOX] * 2)


def test_uav123_layout(tmp_path: Path) -> None:
    _uav123(tmp_path, "UAV123")
    assert detect_layout(tmp_path) == "uav123"
    data = load_dataset(tmp_path)
    assert data.name == "UAV123"
    assert [s.name for s in data.sequences] == ["bike1", "car2"]
    bike = data.by_name()["bike1"]
    assert bike.source == tmp_path / "data_seq" / "UAV123" / "bike1"
    assert bike.attributes == ("Full Occlusion", "Similar Object")
    gt = bike.ground_truth()
    assert gt.shape == (4, 4) and np.isnan(gt[1:3]).all()  # absent target: NaN rows kept
    assert _frame_count(bike.source) == 4
    assert "bird1_1" in data.skipped and "configSeqs.m" in data.skipped["bird1_1"]


def test_uav123_10fps_layout(tmp_path: Path) -> None:
    _uav123(tmp_path, "UAV123_10fps")
    data = load_dataset(tmp_path)
    assert data.layout == "uav123" and data.name == "UAV123_10fps"
    assert [s.name for s in data.sequences] == ["bike1", "car2"]
    # With both subsets unpacked side by side, the layout name picks one.
    _uav123(tmp_path, "UAV123")
    assert load_dataset(tmp_path).name == "UAV123"
    assert load_dataset(tmp_path, layout="uav123_10fps").name == "UAV123_10fps"


@pytest.mark.parametrize("made, message", [
    ((), "no anno/ folder (the UAV123 layout has anno/<subset>/*.txt and "
         "data_seq/<subset>/<sequence>/)"),
    (("anno/UAV123",), "no data_seq/ folder (the UAV123 layout has anno/<subset>/*.txt and "
                       "data_seq/<subset>/<sequence>/)"),
    (("anno", "data_seq"), "anno/ holds no subset (a folder of <sequence>.txt annotations, "
                           "such as anno/UAV123)"),
])
def test_a_folder_without_the_uav123_layout_says_what_is_missing(
    tmp_path: Path, made: tuple[str, ...], message: str
) -> None:
    for folder in made:
        (tmp_path / folder).mkdir(parents=True)
    with pytest.raises(InputError) as caught:
        load_dataset(tmp_path, layout="uav123")
    assert str(caught.value) == f"{tmp_path}: {message}"


def test_uavtrack112_l_layout(tmp_path: Path) -> None:
    for name, frames in (("bike6", 4), ("car11", 3), ("short1", 3)):
        _frames(tmp_path / "data_seq" / name, frames, 4)
        _gt(tmp_path / "anno" / f"{name}.txt", [BOX] * frames)
    # anno_l/ names the long-term subset (UAVTrack112_L); ground truth is read from anno/.
    for name in ("bike6", "car11"):
        _gt(tmp_path / "anno_l" / f"{name}.txt", ["0,0,1,1"])
    assert detect_layout(tmp_path) == "uavtrack112"
    data = load_dataset(tmp_path, layout="uavtrack112_l")
    assert data.name.endswith("_L")
    assert [s.name for s in data.sequences] == ["bike6", "car11"]
    bike = data.by_name()["bike6"]
    np.testing.assert_array_equal(bike.ground_truth()[0], [4, 5, 10, 8])
    assert bike.frames == 4 and _frame_count(bike.source) == 4
    # Without anno_l/ it is the whole UAVTrack112.
    for p in (tmp_path / "anno_l").iterdir():
        p.unlink()
    (tmp_path / "anno_l").rmdir()
    assert len(load_dataset(tmp_path)) == 3


def test_video_layout(tmp_path: Path) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_video

    clip = generate_clip(ClipSpec(frames=4, width=64, height=48, target_size=(12, 10), seed=3))
    write_video(clip, tmp_path / "clip.avi")
    _gt(tmp_path / "clip.avi.gt.txt", [",".join(f"{v:.3f}" for v in b) for b in clip.boxes])
    (tmp_path / "clip.attributes.txt").write_text("Low Resolution\n")
    assert detect_layout(tmp_path) == "video"
    seq = load_dataset(tmp_path).sequences[0]
    assert (seq.name, seq.frames, seq.attributes) == ("clip", 4, ("Low Resolution",))


def test_sequences_that_cannot_be_aligned_are_skipped(tmp_path: Path) -> None:
    _frames(tmp_path / "good" / "img", 3, 4)
    _gt(tmp_path / "good" / "groundtruth_rect.txt", [BOX] * 3)
    _frames(tmp_path / "long" / "img", 4, 4)  # 4 frames, 3 boxes: where does the gt start?
    _gt(tmp_path / "long" / "groundtruth_rect.txt", [BOX] * 3)
    _frames(tmp_path / "absent" / "img", 2, 4)  # no first box to initialise on
    _gt(tmp_path / "absent" / "groundtruth_rect.txt", ["NaN,NaN,NaN,NaN", BOX])
    data = load_dataset(tmp_path)
    assert [s.name for s in data.sequences] == ["good"]
    assert "4 images" in data.skipped["long"] and "3 ground-truth rows" in data.skipped["long"]
    assert "initialise" in data.skipped["absent"]


def test_sequence_filter_and_errors(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="no such dataset folder"):
        load_dataset(tmp_path / "missing")
    with pytest.raises(InputError, match="not a dataset layout"):
        detect_layout(tmp_path)
    with pytest.raises(InputError, match="unknown layout"):
        load_dataset(tmp_path, layout="vot2018")
    _frames(tmp_path / "a" / "img", 3, 4)
    _gt(tmp_path / "a" / "groundtruth_rect.txt", [BOX] * 3)
    _frames(tmp_path / "b" / "img", 3, 4)
    _gt(tmp_path / "b" / "groundtruth_rect.txt", [BOX] * 3)
    assert [s.name for s in load_dataset(tmp_path, names=["b"]).sequences] == ["b"]
    with pytest.raises(InputError, match="no sequence named zzz"):
        load_dataset(tmp_path, names=["zzz"])


def test_unreadable_or_missing_ground_truth_skips_only_that_sequence(tmp_path: Path) -> None:
    for name in ("good", "empty", "binary", "no_gt"):
        _frames(tmp_path / name / "img", 3, 4)
    _gt(tmp_path / "good" / "groundtruth_rect.txt", [BOX] * 3)
    (tmp_path / "empty" / "groundtruth_rect.txt").write_text("")
    (tmp_path / "binary" / "groundtruth_rect.txt").write_bytes(bytes(range(256)))
    (tmp_path / "results").mkdir()  # no frames: not a sequence, not mentioned
    (tmp_path / "results" / "good.txt").write_text(f"{BOX}\n")
    data = load_dataset(tmp_path)
    assert [s.name for s in data.sequences] == ["good"]
    assert set(data.skipped) == {"empty", "binary", "no_gt"}
    assert "contains no boxes" in data.skipped["empty"]
    assert "cannot read boxes (not a text file)" in data.skipped["binary"]
    assert "no ground truth" in data.skipped["no_gt"] and "groundtruth_rect.txt" in \
        data.skipped["no_gt"]


def test_video_layout_skips_a_video_with_unreadable_ground_truth(tmp_path: Path) -> None:
    from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_video

    clip = generate_clip(ClipSpec(frames=3, width=64, height=48, target_size=(12, 10), seed=3))
    for name in ("good", "empty"):
        write_video(clip, tmp_path / f"{name}.avi")
    _gt(tmp_path / "good.avi.gt.txt", [",".join(f"{v:.3f}" for v in b) for b in clip.boxes])
    (tmp_path / "empty.avi.gt.txt").write_text("\n\n")
    data = load_dataset(tmp_path)
    assert [s.name for s in data.sequences] == ["good"]
    assert "contains no boxes" in data.skipped["empty"]

"""Benchmark datasets on disk: which layout a folder has, and the sequences in it.

The layouts are the released datasets' own (as the pysot toolkit and TCTrack's toolkit read
them), so a downloaded dataset is evaluated where it was unpacked:

``otb``
    ``DATASET/<seq>/img/0001.jpg ...`` and ``DATASET/<seq>/groundtruth_rect.txt``: OTB100,
    DTB70 (``img/00001.jpg``) and the generated suites (which add ``attributes.txt``, one
    attribute name a line). A single sequence folder is a dataset of one.
``uav123``
    ``DATASET/data_seq/<SUBSET>/<seq>/000001.jpg ...`` and ``DATASET/anno/<SUBSET>/<seq>.txt``,
    attributes in ``anno/<SUBSET>/att/<seq>.txt`` (12 flags): UAV123 (SUBSET ``UAV123``),
    UAV123@10fps (``UAV123_10fps``), UAV20L. Limitation: some UAV123 sequences (``bird1_1``,
    ``bird1_2`` ...) are frame ranges of one image folder, set in the release's
    ``configSeqs.m``; only sequences with an image folder of their own are read, the others are
    skipped with a reason (split them into folders of their own to include them).
``uavtrack112``
    ``DATASET/data_seq/<seq>/*.jpg`` and ``DATASET/anno/<seq>.txt``: UAVTrack112 and, when
    ``anno_l/`` is there, its long-term subset UAVTrack112_L (the sequences named in
    ``anno_l/``; their ground truth is ``anno/<seq>.txt``, as TCTrack's toolkit reads it). The
    flat UAV123@10fps repackaging some toolkits ship has this layout too.
``video``
    ``DATASET/<seq>.mp4`` (or .avi) with ``<seq>.mp4.gt.txt`` (what ``mtt-clip`` writes) or
    ``<seq>.txt``, and optionally ``<seq>.attributes.txt``.

Ground-truth files are read by :func:`mtt_runtime.frontends.video.read_boxes`: commas, tabs
or spaces, NaN rows (UAV123: target fully occluded or out of view) kept as NaN so row i stays
frame i.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.video import (
    IMAGE_EXTENSIONS,
    OTB_GROUND_TRUTH,
    VIDEO_FOURCC,
    read_boxes,
)

LAYOUTS: tuple[str, ...] = ("otb", "uav123", "uavtrack112", "video")
# The datasets' own names, accepted by --layout, to the layout that reads them.
LAYOUT_ALIASES: dict[str, str] = {
    "dtb70": "otb",
    "ours": "otb",
    "uav123_10fps": "uav123",
    "uav123@10fps": "uav123",
    "uav20l": "uav123",
    "uavtrack112_l": "uavtrack112",
}
# The UAV123 subset each alias means (``uav123`` alone: the one that is there).
_ALIAS_SUBSET = {"uav123_10fps": "UAV123_10fps", "uav123@10fps": "UAV123_10fps", "uav20l": "UAV20L"}

GT_FILE = OTB_GROUND_TRUTH
ATTRIBUTES_FILE = "attributes.txt"

# UAV123's 12 attribute flags, in the order of its att/<seq>.txt files (paper names; the same
# strings as mtt_runtime.synthetic.clips's tags, so generated and real sequences group together).
UAV123_ATTRIBUTES: tuple[str, ...] = (
    "Scale Variation",
    "Aspect Ratio Change",
    "Low Resolution",
    "Fast Motion",
    "Full Occlusion",
    "Partial Occlusion",
    "Out-of-View",
    "Background Clutter",
    "Illumination Variation",
    "Viewpoint Change",
    "Camera Motion",
    "Similar Object",
)


@dataclass(frozen=True)
class Sequence:
    """One sequence: ``source`` is what :func:`mtt_runtime.frontends.video.open_source` reads (a
    folder of frames or a video file), ``gt_path`` its ground truth, ``frames`` the number of ground
    truth rows (= frames scored and written)."""

    name: str
    source: Path
    gt_path: Path
    frames: int
    attributes: tuple[str, ...] = ()

    def ground_truth(self) -> np.ndarray:
        return read_boxes(self.gt_path)


@dataclass(frozen=True)
class Dataset:
    """A dataset folder read in one layout. ``skipped``: sequence name -> why it was left out."""

    root: Path
    layout: str
    name: str
    sequences: tuple[Sequence, ...]
    skipped: dict[str, str] = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.sequences)

    def by_name(self) -> dict[str, Sequence]:
        return {s.name: s for s in self.sequences}


# -- small helpers ---------------------------------------------------------------------------


def _dirs(folder: Path) -> list[Path]:
    try:
        return sorted(p for p in folder.iterdir() if p.is_dir() and not p.name.startswith("."))
    except OSError as exc:
        raise InputError(f"{folder}: cannot list folder ({exc.strerror or exc})") from None


def _files(folder: Path, suffixes: tuple[str, ...]) -> list[Path]:
    try:
        entries = list(folder.iterdir())
    except OSError:
        return []
    # Dot files are skipped, as the frame reader skips them (macOS "._0001.jpg" twins).
    return sorted(
        p
        for p in entries
        if p.suffix.lower() in suffixes and not p.name.startswith(".") and p.is_file()
    )


def _count_images(folder: Path) -> int:
    return len(_files(folder, IMAGE_EXTENSIONS))


def _read_attribute_names(path: Path) -> tuple[str, ...]:
    """One attribute name a line (our format); a missing file means no attribute."""
    if not path.is_file():
        return ()
    try:
        lines = path.read_text(encoding="utf-8-sig").splitlines()
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"{path}: cannot read attributes ({exc})") from None
    return tuple(line.strip() for line in lines if line.strip())


def _read_uav123_flags(path: Path) -> tuple[str, ...]:
    """UAV123's att/<seq>.txt: one line of 12 comma-separated 0/1 flags."""
    if not path.is_file():
        return ()
    try:
        first = path.read_text(encoding="utf-8-sig").strip().splitlines()[0]
    except (OSError, UnicodeDecodeError, IndexError):
        raise InputError(f"{path}: cannot read attribute flags") from None
    flags = [f.strip() for f in first.replace("\t", ",").replace(" ", ",").split(",") if f.strip()]
    if len(flags) != len(UAV123_ATTRIBUTES) or any(f not in ("0", "1") for f in flags):
        raise InputError(f"{path}: expected {len(UAV123_ATTRIBUTES)} flags 0/1, got {first!r}")
    return tuple(name for name, f in zip(UAV123_ATTRIBUTES, flags, strict=True) if f == "1")


def _check_first_box(boxes: np.ndarray) -> str | None:
    """Why the sequence cannot be run (no usable first box to initialise on), or None."""
    first = boxes[0]
    if not all(math.isfinite(v) for v in first) or first[2] <= 0 or first[3] <= 0:
        return f"first ground-truth box {first.tolist()} is not a box to initialise on"
    return None


def _ground_truth(name: str, gt: Path, skipped: dict[str, str]) -> np.ndarray | None:
    """The sequence's boxes, or None with the reason in ``skipped`` (an empty, binary or
    malformed file costs that sequence, not the whole dataset)."""
    try:
        return read_boxes(gt)
    except InputError as exc:
        skipped[name] = str(exc)
        return None


def _folder_sequence(
    name: str, frames: Path, gt: Path, attributes: tuple[str, ...], skipped: dict[str, str]
) -> Sequence | None:
    """A sequence whose frames are the images in ``frames``, or None (reason in ``skipped``)."""
    if not frames.is_dir():
        skipped[name] = f"no image folder {frames}"
        return None
    images = _count_images(frames)
    if images == 0:
        skipped[name] = f"no images in {frames}"
        return None
    boxes = _ground_truth(name, gt, skipped)
    if boxes is None:
        return None
    rows = len(boxes)
    if rows != images:
        # OPE needs frame i <-> row i; a folder with more or fewer frames cannot be aligned
        # without knowing where the annotated range starts (OTB's David, UAV123's sub-ranges).
        skipped[name] = f"{images} images in {frames} but {rows} ground-truth rows in {gt}"
        return None
    reason = _check_first_box(boxes)
    if reason:
        skipped[name] = reason
        return None
    return Sequence(name, frames, gt, rows, attributes)


# -- the layouts -----------------------------------------------------------------------------


def _uav123_subsets(root: Path) -> list[str]:
    anno = root / "anno"
    if not (anno.is_dir() and (root / "data_seq").is_dir()):
        return []
    return [d.name for d in _dirs(anno) if d.name != "att" and _files(d, (".txt",))]


def _read_otb(root: Path) -> tuple[str, list[Sequence], dict[str, str]]:
    skipped: dict[str, str] = {}
    if (root / GT_FILE).is_file():  # one sequence folder given as the dataset
        folders = [root]
    else:
        folders = [d for d in _dirs(root) if (d / GT_FILE).is_file()]
        # A folder of frames without ground truth is a sequence that cannot be scored: said, not
        # passed over (a folder without images, results/ say, is no sequence at all).
        for d in _dirs(root):
            if d not in folders and (_count_images(d) or _count_images(d / "img")):
                skipped[d.name] = f"no ground truth {d / GT_FILE}"
    sequences = []
    for folder in folders:
        frames = folder / "img" if (folder / "img").is_dir() else folder
        attributes = _read_attribute_names(folder / ATTRIBUTES_FILE)
        seq = _folder_sequence(folder.name, frames, folder / GT_FILE, attributes, skipped)
        if seq:
            sequences.append(seq)
    return root.resolve().name, sequences, skipped


def _read_uav123(root: Path, subset: str | None) -> tuple[str, list[Sequence], dict[str, str]]:
    for part in ("anno", "data_seq"):
        if not (root / part).is_dir():
            raise InputError(f"{root}: no {part}/ folder (the UAV123 layout has "
                             "anno/<subset>/*.txt and data_seq/<subset>/<sequence>/)")
    subsets = _uav123_subsets(root)
    if subset is None and not subsets:
        raise InputError(f"{root}: anno/ holds no subset (a folder of <sequence>.txt "
                         "annotations, such as anno/UAV123)")
    if subset is None:
        if len(subsets) == 1:
            subset = subsets[0]
        elif "UAV123" in subsets:
            subset = "UAV123"  # the release ships UAV123 and UAV20L annotations side by side
        else:
            raise InputError(
                f"{root}: anno/ holds several subsets ({', '.join(subsets) or 'none'}); "
                "choose one with --layout (uav123, uav123_10fps, uav20l)"
            )
    anno = root / "anno" / subset
    if not anno.is_dir():
        raise InputError(f"{root}: no annotation folder anno/{subset}")
    images = root / "data_seq" / subset
    if not images.is_dir() and (root / "data_seq" / "UAV123").is_dir():
        images = root / "data_seq" / "UAV123"  # UAV20L's annotations refer to UAV123's frames
    skipped: dict[str, str] = {}
    sequences = []
    for gt in _files(anno, (".txt",)):
        name = gt.stem
        attributes = _read_uav123_flags(anno / "att" / gt.name)
        seq = _folder_sequence(name, images / name, gt, attributes, skipped)
        if seq is None and not (images / name).is_dir():
            skipped[name] += (
                " (a frame range of a shared folder, set in configSeqs.m? such sequences are "
                "not supported: give each its own folder)"
            )
        if seq:
            sequences.append(seq)
    return subset, sequences, skipped


def _read_uavtrack112(root: Path) -> tuple[str, list[Sequence], dict[str, str]]:
    anno = root / "anno"
    long_term = root / "anno_l"
    listed = _files(long_term, (".txt",)) if long_term.is_dir() else _files(anno, (".txt",))
    skipped: dict[str, str] = {}
    sequences = []
    for entry in listed:
        name = entry.stem
        gt = anno / entry.name if (anno / entry.name).is_file() else entry
        # The release has no per-sequence attribute files in this layout.
        seq = _folder_sequence(name, root / "data_seq" / name, gt, (), skipped)
        if seq:
            sequences.append(seq)
    name = root.resolve().name
    if long_term.is_dir() and not name.endswith("_L"):
        name += "_L"
    return name, sequences, skipped


def _video_gt(video: Path) -> Path | None:
    for candidate in (video.with_name(video.name + ".gt.txt"), video.with_suffix(".txt")):
        if candidate.is_file():
            return candidate
    return None


def _read_videos(root: Path) -> tuple[str, list[Sequence], dict[str, str]]:
    skipped: dict[str, str] = {}
    sequences = []
    for video in _files(root, tuple(VIDEO_FOURCC)):
        gt = _video_gt(video)
        if gt is None:
            skipped[video.stem] = f"no ground truth {video.name}.gt.txt or {video.stem}.txt"
            continue
        boxes = _ground_truth(video.stem, gt, skipped)
        if boxes is None:
            continue
        reason = _check_first_box(boxes)
        if reason:
            skipped[video.stem] = reason
            continue
        attributes = _read_attribute_names(video.with_suffix(".attributes.txt"))
        sequences.append(Sequence(video.stem, video, gt, len(boxes), attributes))
    return root.resolve().name, sequences, skipped


# -- public ----------------------------------------------------------------------------------


def detect_layout(root: str | os.PathLike[str]) -> str:
    """The layout of a dataset folder (one of ``LAYOUTS``), or a one-line InputError."""
    folder = Path(root)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such dataset folder")
    if (folder / "data_seq").is_dir() and (folder / "anno").is_dir():
        if _uav123_subsets(folder):
            return "uav123"
        if _files(folder / "anno", (".txt",)) or (folder / "anno_l").is_dir():
            return "uavtrack112"
    if (folder / GT_FILE).is_file() or any((d / GT_FILE).is_file() for d in _dirs(folder)):
        return "otb"
    if any(_video_gt(v) for v in _files(folder, tuple(VIDEO_FOURCC))):
        return "video"
    raise InputError(
        f"{folder}: not a dataset layout mtt-eval knows (expected <seq>/groundtruth_rect.txt, "
        "data_seq/ with anno/, or videos with .gt.txt files; see --layout)"
    )


def normalize_layout(layout: str) -> tuple[str, str | None]:
    """``--layout`` value -> (layout, UAV123 subset or None); InputError if unknown."""
    key = layout.strip().lower()
    if key in LAYOUTS:
        return key, None
    if key in LAYOUT_ALIASES:
        return LAYOUT_ALIASES[key], _ALIAS_SUBSET.get(key)
    names = ", ".join([*LAYOUTS, *LAYOUT_ALIASES])
    raise InputError(f"unknown layout {layout!r}; use one of {names}")


def load_dataset(
    root: str | os.PathLike[str],
    layout: str | None = None,
    names: list[str] | None = None,
) -> Dataset:
    """Read a dataset folder (layout detected unless given; ``names`` keeps those sequences).

    Sequences that cannot be evaluated (no frames, no or unreadable ground truth, frame count !=
    ground-truth rows, no usable first box) are left out and listed in ``Dataset.skipped``; a
    folder with none left is an InputError.
    """
    folder = Path(root)
    if not folder.is_dir():
        raise InputError(f"{folder}: no such dataset folder")
    kind, subset = normalize_layout(layout) if layout else (detect_layout(folder), None)
    try:
        if kind == "otb":
            name, sequences, skipped = _read_otb(folder)
        elif kind == "uav123":
            name, sequences, skipped = _read_uav123(folder, subset)
        elif kind == "uavtrack112":
            name, sequences, skipped = _read_uavtrack112(folder)
        else:
            name, sequences, skipped = _read_videos(folder)
    except MttError:
        raise
    except OSError as exc:
        raise InputError(f"{folder}: cannot read dataset ({exc.strerror or exc})") from None
    if names:
        wanted = set(names)
        unknown = wanted - {s.name for s in sequences} - set(skipped)
        if unknown:
            raise InputError(f"{folder}: no sequence named {', '.join(sorted(unknown))}")
        sequences = [s for s in sequences if s.name in wanted]
        skipped = {k: v for k, v in skipped.items() if k in wanted}
    if not sequences:
        first = next(iter(skipped.items()), None)
        why = f" ({first[0]}: {first[1]})" if first else ""
        raise InputError(f"{folder}: no sequence to evaluate in the {kind} layout{why}")
    return Dataset(folder, kind, name, tuple(sequences), skipped)

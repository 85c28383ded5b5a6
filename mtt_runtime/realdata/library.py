"""The fetched imagery of one split, decoded on demand and kept while it is reused.

Composing a clip reads one or two photographs and a few cutouts; training composes many clips
in a row, so decoded files are cached (photographs reduced to at most
:data:`MAX_PHOTO_SIDE` on their long side: a 640x360 view never needs more, and a 5 MP photo
would take tens of ms to decode again every clip).
"""

from __future__ import annotations

import os
from collections import OrderedDict
from collections.abc import Collection
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

from mtt_runtime.errors import InputError

from .fetch import sha256_file
from .manifest import FETCH_HINT, DataFile, default_data_dir, read_manifest
from .packages import CUTOUT, IMAGE, VIDEO
from .split import files_of_split

MAX_PHOTO_SIDE = 2048
# Decoded photographs kept at once (each at most 2048 x 1280 x 3 bytes, 7.9 MB): every
# photograph of the train split (38 today), so that training decodes each once.
PHOTO_CACHE = 64
# Alpha below this (out of 255) is a faint halo or shadow, not the object: it is cleared, so
# that the cutout's box (its ground truth) is the object's outline.
ALPHA_FLOOR = 16


@dataclass(eq=False)
class SourceLibrary:
    """The images, videos and cutouts of one split of the data folder."""

    data_dir: Path
    split: str
    images: list[DataFile]
    videos: list[DataFile]
    cutouts: list[DataFile]
    _photos: OrderedDict[str, np.ndarray] = field(default_factory=OrderedDict, repr=False)
    _cutouts: dict[str, np.ndarray] = field(default_factory=dict, repr=False)

    def files(self) -> list[DataFile]:
        return [*self.images, *self.videos, *self.cutouts]

    def path(self, entry: DataFile) -> Path:
        return self.data_dir / entry.file

    def photo(self, entry: DataFile) -> np.ndarray:
        """The image as uint8 BGR, long side at most MAX_PHOTO_SIDE (read-only: shared)."""
        cached = self._photos.get(entry.file)
        if cached is not None:
            self._photos.move_to_end(entry.file)
            return cached
        # JPEG decodes at half size far faster than at full size and then reduced.
        flags = cv2.IMREAD_COLOR
        if max(entry.width, entry.height) >= 2 * MAX_PHOTO_SIDE:
            flags = cv2.IMREAD_REDUCED_COLOR_2
        pixels = cv2.imread(str(self.path(entry)), flags)
        if pixels is None:
            raise InputError(f"{self.path(entry)}: cannot read the image; {FETCH_HINT}")
        side = max(pixels.shape[:2])
        if side > MAX_PHOTO_SIDE:
            scale = MAX_PHOTO_SIDE / side
            size = (round(pixels.shape[1] * scale), round(pixels.shape[0] * scale))
            pixels = cv2.resize(pixels, size, interpolation=cv2.INTER_AREA)
        pixels.setflags(write=False)
        self._photos[entry.file] = pixels
        while len(self._photos) > PHOTO_CACHE:
            self._photos.popitem(last=False)
        return pixels

    def cutout(self, entry: DataFile) -> np.ndarray:
        """The cutout as premultiplied BGRA float32 (alpha 0..1), cropped to its outline."""
        cached = self._cutouts.get(entry.file)
        if cached is not None:
            return cached
        pixels = cv2.imread(str(self.path(entry)), cv2.IMREAD_UNCHANGED)
        if pixels is None or pixels.ndim != 3 or pixels.shape[2] != 4:
            raise InputError(f"{self.path(entry)}: cannot read the cutout; {FETCH_HINT}")
        alpha = pixels[..., 3].astype(np.float32)
        alpha[alpha < ALPHA_FLOOR] = 0.0
        rows, cols = np.flatnonzero(alpha.any(axis=1)), np.flatnonzero(alpha.any(axis=0))
        if len(rows) == 0:
            raise InputError(f"{self.path(entry)}: the cutout is fully transparent")
        y0, y1, x0, x1 = rows[0], rows[-1] + 1, cols[0], cols[-1] + 1
        alpha = alpha[y0:y1, x0:x1] / 255.0
        texture = np.empty((y1 - y0, x1 - x0, 4), np.float32)
        texture[..., :3] = pixels[y0:y1, x0:x1, :3].astype(np.float32) * alpha[..., None]
        texture[..., 3] = alpha
        texture.setflags(write=False)
        self._cutouts[entry.file] = texture
        return texture

    def video_frames(self, entry: DataFile, start: int, count: int) -> list[np.ndarray]:
        """``count`` consecutive frames from ``start``; a clip longer than what is left of the
        video plays it backwards from the end (a camera that turns back), and so on."""
        capture = cv2.VideoCapture(str(self.path(entry)))
        read: list[np.ndarray] = []
        try:
            if not capture.isOpened():
                raise InputError(f"{self.path(entry)}: cannot open the video; {FETCH_HINT}")
            if start > 0:
                capture.set(cv2.CAP_PROP_POS_FRAMES, start)
            while len(read) < count:
                ok, frame = capture.read()
                if not ok:
                    break
                read.append(frame)
        finally:
            capture.release()
        if not read:
            raise InputError(f"{self.path(entry)}: no frame read from {start}")
        if len(read) == count:
            return read
        period = max(2 * len(read) - 2, 1)
        order = [t % period for t in range(count)]
        return [read[i if i < len(read) else period - i] for i in order]

    def lookalikes(self, entry: DataFile) -> list[DataFile]:
        """Other cutouts from the same folder of the same package (cats, cars, ...)."""
        return [c for c in self.cutouts
                if c.category == entry.category and c.package == entry.package
                and c.file != entry.file]


def open_library(data_dir: str | os.PathLike[str] | None, split: str,
                 verify: bool = False, left_out: Collection[str] = ()) -> SourceLibrary:
    """The split ``split`` of the data folder (default ``$MTT_HOME/data``), without the files
    of the packages named in ``left_out``.

    Raises a one-line InputError that says to run ``make data`` when the manifest or a file is
    missing; with ``verify``, also when a file's SHA-256 is not the manifest's.
    """
    root = Path(data_dir) if data_dir is not None else default_data_dir()
    manifest = read_manifest(root)
    files = [f for f in files_of_split(manifest.files, split) if f.package not in left_out]
    for entry in files:
        path = root / entry.file
        if not path.is_file() or path.stat().st_size != entry.size:
            raise InputError(f"{path}: missing or changed since the manifest was written; "
                             f"{FETCH_HINT}")
        if verify and sha256_file(path) != entry.sha256:
            raise InputError(f"{path}: SHA-256 differs from the manifest's; {FETCH_HINT}")
    return SourceLibrary(
        root,
        split,
        images=[f for f in files if f.kind == IMAGE],
        videos=[f for f in files if f.kind == VIDEO],
        cutouts=[f for f in files if f.kind == CUTOUT],
    )

"""Cut the marked sequences out of make data's videos: ``python -m benchmarks.marked.cut SRC OUT``.

``benchmarks/marked/cuts.txt`` has one ``name,video,first frame,last frame`` line a sequence
(frames numbered from 0 in the video, both ends kept); each cut is written to
``OUT/<name>.avi`` (MJPG, the source's frame rate), beside which its ground truth, key frames
and absences are copied, so that OUT is a ``--layout video`` dataset. SRC is the folder
holding the videos (make data's ``opencv-doc/usr/share/doc/opencv-doc/examples/data``).
"""

from __future__ import annotations

import shutil
import sys
from dataclasses import dataclass
from pathlib import Path

from mtt_runtime.errors import InputError
from mtt_runtime.frontends.video import open_source, open_writer

MARKED_DIR = Path(__file__).resolve().parent
CUTS_FILE = MARKED_DIR / "cuts.txt"
# What lies beside each cut: its ground truth, the frames marked on it, its absences' kinds.
SIDE_FILES = ("{name}.avi.gt.txt", "{name}.keyframes.txt", "{name}.absences.txt")


@dataclass(frozen=True)
class Cut:
    """Frames ``first`` to ``last`` (both kept) of ``video``, written as sequence ``name``."""

    name: str
    video: str
    first: int
    last: int

    @property
    def frames(self) -> int:
        return self.last - self.first + 1


def read_cuts(path: Path = CUTS_FILE) -> list[Cut]:
    """The cuts file; a malformed line is a one-line InputError."""
    cuts = []
    for number, line in enumerate(path.read_text("utf-8").splitlines(), start=1):
        if not line.strip():
            continue
        fields = [f.strip() for f in line.split(",")]
        try:
            name, video, first, last = fields[0], fields[1], int(fields[2]), int(fields[3])
        except (IndexError, ValueError):
            raise InputError(f"{path}:{number}: expected name,video,first,last, got "
                             f"{line.strip()!r}") from None
        if not 0 <= first <= last:
            raise InputError(f"{path}:{number}: frames {first}..{last} are not a range")
        cuts.append(Cut(name, video, first, last))
    return cuts


def write_cut(cut: Cut, source_dir: Path, out_dir: Path) -> Path:
    """``out_dir/<name>.avi``: the cut's frames of ``source_dir/<video>``."""
    target = out_dir / f"{cut.name}.avi"
    with open_source(source_dir / cut.video) as source:
        size = source.first_frame().image.shape[1::-1]
        with open_writer(target, source.fps, size) as writer:
            for frame in source:
                if frame.index > cut.last:
                    break
                if frame.index >= cut.first:
                    writer.write(frame.image)
    if writer.frames_written != cut.frames:
        raise InputError(f"{source_dir / cut.video}: {writer.frames_written} frames for the "
                         f"{cut.frames} of {cut.name} ({cut.first}..{cut.last})")
    return target


def main(argv: list[str] | None = None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 2:
        print("usage: python -m benchmarks.marked.cut SOURCE_DIR OUT_DIR", file=sys.stderr)
        return 2
    source_dir, out_dir = Path(args[0]), Path(args[1])
    try:
        out_dir.mkdir(parents=True, exist_ok=True)
        for cut in read_cuts():
            write_cut(cut, source_dir, out_dir)
            for pattern in SIDE_FILES:
                shutil.copy(MARKED_DIR / pattern.format(name=cut.name), out_dir)
    except (InputError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())

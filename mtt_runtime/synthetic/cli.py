"""``mtt-clip``: write a generated UAV-like clip with exact ground truth (for demos and tests)."""

from __future__ import annotations

from pathlib import Path

import click

from mtt_runtime.atomic_output import OutputError, check_writable, staged_folder, write_text
from mtt_runtime.errors import InputError, MttError
from mtt_runtime.frontends.cli_support import MttCommand, user_errors
from mtt_runtime.frontends.video import VIDEO_FOURCC
from mtt_runtime.synthetic.clips import (
    Clip,
    ClipSpec,
    generate_clip,
    write_otb_sequence,
    write_video,
)


def _check_otb_destination(out: Path) -> None:
    """A new folder, or an empty one: the sequence is the whole folder, so nothing of another
    one is mixed in or replaced."""
    if out.exists() and not out.is_dir():
        raise InputError(f"{out}: exists and is not a folder")
    if out.is_dir() and any(out.iterdir()):
        raise InputError(f"{out}: folder is not empty; choose a new or empty folder")
    if not out.parent.is_dir():
        raise InputError(f"folder does not exist: {out.parent}")


def _check_video_destination(out: Path) -> None:
    """A video file name the writer takes, in a folder that exists, and a ground-truth file
    beside it that can be written too: refused before the clip is generated."""
    if out.suffix.lower() not in VIDEO_FOURCC:
        raise InputError(f"{out}: unsupported video extension {out.suffix or '(none)'!r}; use "
                         f"{' or '.join(VIDEO_FOURCC)} (or --otb for a folder of frames)")
    if not out.parent.is_dir():
        raise InputError(f"folder does not exist: {out.parent}")
    check_writable(out)
    check_writable(out.with_name(out.name + ".gt.txt"))


def _write_otb(clip: Clip, out: Path) -> None:
    """The OTB folder built beside ``out`` and renamed onto it when complete: a failure (a full
    disk) leaves no part of it, and ``out`` as it was."""
    work: Path | None = None
    try:
        with staged_folder(out) as work:
            write_otb_sequence(clip, work)
    except OSError as exc:
        raise OutputError(f"{out}: cannot write ({exc.strerror or exc})") from None
    except MttError as exc:
        if work is None:
            raise
        # The failing file's name as it would have been under OUT, not in the removed staging.
        raise type(exc)(str(exc).replace(str(work), str(out))) from None


@click.command("mtt-clip", cls=MttCommand)
@click.argument("out", type=click.Path(path_type=Path))
@click.option("--frames", default=120, show_default=True, help="Number of frames.")
@click.option("--seed", default=0, show_default=True, help="Seed: the same seed, the same clip.")
@click.option("--scale-change", default=0.3, show_default=True,
              help="Relative size change of the target over the clip.")
@click.option("--distractor/--no-distractor", default=True, show_default=True,
              help="Add a similar-looking object.")
@click.option("--otb", is_flag=True, help="Write an OTB sequence folder instead of a video.")
@user_errors("mtt-clip")
def clip_main(out: Path, frames: int, seed: int, scale_change: float, distractor: bool,
              otb: bool) -> None:
    """Write a seeded synthetic clip to OUT (.mp4/.avi, or with --otb a new or empty OTB folder).

    Beside a video it writes OUT.gt.txt (one x,y,w,h line per frame) and prints the first
    frame's box, ready for --init.

    \b
    Example:
      mtt-clip clip.mp4 --frames 120 --seed 5
      mtt-run clip.mp4 --init "$(head -1 clip.mp4.gt.txt)" --gt clip.mp4.gt.txt
    """
    if frames < 2:
        raise InputError("--frames must be at least 2")
    if otb:
        _check_otb_destination(out)
    else:
        _check_video_destination(out)
    clip = generate_clip(ClipSpec(frames=frames, seed=seed, scale_change=scale_change,
                                  distractor=distractor))
    if otb:
        _write_otb(clip, out)
    else:
        write_video(clip, out)
        write_text(out.with_name(out.name + ".gt.txt"),
                   "".join(",".join(f"{v:.3f}" for v in box) + "\n" for box in clip.boxes))
    click.echo(",".join(f"{v:.3f}" for v in clip.boxes[0]))

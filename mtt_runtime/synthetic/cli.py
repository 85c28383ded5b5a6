"""``mtt-clip``: write a generated UAV-like clip with exact ground truth (for demos and tests)."""

from __future__ import annotations

from pathlib import Path

import click

from mtt_runtime.atomic_output import write_text
from mtt_runtime.errors import InputError
from mtt_runtime.frontends.cli_support import MttCommand, user_errors
from mtt_runtime.synthetic.clips import ClipSpec, generate_clip, write_otb_sequence, write_video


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
    """Write a seeded synthetic clip to OUT (.mp4/.avi, or an OTB folder with --otb).

    Beside a video it writes OUT.gt.txt (one x,y,w,h line per frame) and prints the first
    frame's box, ready for --init.

    \b
    Example:
      mtt-clip clip.mp4 --frames 120 --seed 5
      mtt-run clip.mp4 --init "$(head -1 clip.mp4.gt.txt)" --gt clip.mp4.gt.txt
    """
    if frames < 2:
        raise InputError("--frames must be at least 2")
    clip = generate_clip(ClipSpec(frames=frames, seed=seed, scale_change=scale_change,
                                  distractor=distractor))
    if otb:
        write_otb_sequence(clip, out)
    else:
        if not out.parent.is_dir():
            raise InputError(f"folder does not exist: {out.parent}")
        write_video(clip, out)
        write_text(out.with_name(out.name + ".gt.txt"),
                   "".join(",".join(f"{v:.3f}" for v in box) + "\n" for box in clip.boxes))
    click.echo(",".join(f"{v:.3f}" for v in clip.boxes[0]))

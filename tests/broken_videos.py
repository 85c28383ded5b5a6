"""Damaged videos for the tests of what the tools do with frames that cannot be decoded."""

from __future__ import annotations

from pathlib import Path

from mtt_runtime.synthetic.clips import Clip, write_video


def truncated_avi(clip: Clip, path: Path, keep: int) -> Path:
    """An MJPG .avi of ``clip`` cut off inside frame ``keep`` (its header still counts all)."""
    write_video(clip, path)
    data = path.read_bytes()
    chunks, start = [], 0
    while (pos := data.find(b"00dc", start)) >= 0:
        if data[pos + 8 : pos + 10] == b"\xff\xd8":
            chunks.append(pos)
        start = pos + 4
    path.write_bytes(data[: chunks[keep] + 100])
    return path

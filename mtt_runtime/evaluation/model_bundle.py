"""A model folder as one value that can travel (Ray's object store) and be laid out again.

The driver packs the exported model once (:func:`pack_folder`); each node that runs a task lays
it out once (:func:`materialise`) under a folder named by its digest, shared by the node's
workers and reused by later runs of the same model. So nothing needs a shared file system
for the model, and a copy can never be stale: other bytes, another folder.
"""

from __future__ import annotations

import hashlib
import os
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from mtt_runtime.atomic_output import staged_folder
from mtt_runtime.errors import InputError

CACHE_DIR_NAME = "mtt-models"


@dataclass(frozen=True)
class FolderBundle:
    """Every regular file under a folder: (path relative to it, bytes), sorted by path."""

    digest: str
    files: tuple[tuple[str, bytes], ...]

    @property
    def size(self) -> int:
        return sum(len(data) for _, data in self.files)


def _digest(files: tuple[tuple[str, bytes], ...]) -> str:
    digest = hashlib.sha256()
    for relative, data in files:
        digest.update(f"{relative}\0{len(data)}\0".encode())
        digest.update(data)
    return digest.hexdigest()[:16]


def pack_folder(folder: str | os.PathLike[str]) -> FolderBundle:
    """Read every file under ``folder``; one-line InputError if it cannot."""
    root = Path(folder)
    try:
        paths = sorted(p for p in root.rglob("*") if p.is_file())
        files = tuple((p.relative_to(root).as_posix(), p.read_bytes()) for p in paths)
    except OSError as exc:
        raise InputError(f"{root}: cannot read model folder ({exc.strerror or exc})") from None
    if not files:
        raise InputError(f"{root}: empty model folder")
    return FolderBundle(_digest(files), files)


def default_cache_dir() -> Path:
    """Where a node lays out the models it was sent (its temp folder)."""
    return Path(tempfile.gettempdir()) / CACHE_DIR_NAME


def materialise(digest: str, fetch: Callable[[], FolderBundle],
                cache_dir: Path | None = None) -> Path:
    """The folder of the bundle ``digest`` on this node, written from ``fetch()`` unless a
    copy is there already (staged and renamed whole, so a second worker at once either finds
    the finished copy or writes its own and keeps the first)."""
    target = (cache_dir or default_cache_dir()) / digest
    if target.is_dir():
        return target
    bundle = fetch()
    if bundle.digest != digest:
        raise ValueError(f"model bundle {bundle.digest} sent for {digest}")
    target.parent.mkdir(parents=True, exist_ok=True)
    with staged_folder(target, replace_existing=False) as work:
        for relative, data in bundle.files:
            path = work / relative
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_bytes(data)
    return target

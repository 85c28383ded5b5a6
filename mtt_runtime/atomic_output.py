"""Every file the toolkit writes goes through here: checked before any work, written under a
unique temporary name beside its target, flushed to disk, then renamed onto it.

So a failed or interrupted write never leaves a half-written file under the user's name, and
never removes what was there before. A symlink is written through (its target is replaced, the
link stays); a device, FIFO or socket is refused rather than replaced by a regular file. Folders
(a model export, a rendered suite) are staged the same way by :func:`staged_folder`.
"""

from __future__ import annotations

import contextlib
import glob
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import IO, Any

from .errors import InputError, MttError


class OutputError(MttError):
    """An output that could not be written (full disk, permissions); one line, names the file."""


def _label(what: str, path: Path) -> str:
    return f"{what} {path}" if what else str(path)


def output_target(path: str | os.PathLike[str], what: str = "") -> Path:
    """The regular file a write to ``path`` replaces: a symlink's target, else ``path``.

    Refuses (one-line :class:`InputError`) a folder, a device, a FIFO or a socket: renaming a
    file onto those would destroy them, and writing into them is not what an output means.
    """
    path = Path(path).expanduser()
    target = Path(os.path.realpath(path)) if path.is_symlink() else path
    try:
        mode = target.stat().st_mode
    except FileNotFoundError:
        return target
    except OSError as exc:
        raise InputError(f"{_label(what, path)}: {exc.strerror or exc}") from None
    if stat.S_ISDIR(mode):
        raise InputError(f"{_label(what, path)}: is a folder, not a file name")
    if not stat.S_ISREG(mode):
        raise InputError(f"{_label(what, path)}: is a device, FIFO or socket, not a file")
    return target


def check_writable(path: str | os.PathLike[str], what: str = "") -> Path:
    """One-line :class:`InputError` unless ``path`` can be created or replaced; nothing is
    written. Returns the file a write will replace (see :func:`output_target`)."""
    label = _label(what, Path(path))
    target = output_target(path, what)
    parent = target.parent
    if not parent.is_dir():
        raise InputError(f"{label}: folder {parent} does not exist")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{label}: cannot write in folder {parent} (permission denied)")
    if target.exists() and not os.access(target, os.W_OK):
        raise InputError(f"{label}: file is read-only")
    return target


def _umask() -> int:
    umask = os.umask(0)
    os.umask(umask)
    return umask


def _mode_of_new_file() -> int:
    # mkstemp makes its file private (0600); an output is an ordinary file, as open() makes it.
    return 0o666 & ~_umask()


def _staged_name(target: Path, keep_suffix: bool) -> tuple[str, str]:
    """What a staged file's name for ``target`` starts (after the dot) and ends with."""
    if keep_suffix:
        return target.stem, ".tmp" + target.suffix
    return target.name, ".tmp"


def stale_files(target: Path, keep_suffix: bool = False) -> list[Path]:
    """Staged files for ``target`` whose writer has died (killed before it could remove them);
    those of a live writer, such as a second run at once, stay."""
    stem, suffix = _staged_name(target, keep_suffix)
    named = re.compile(rf"\.{re.escape(stem)}\.(\d+)-[a-z0-9_]+{re.escape(suffix)}")
    stale = []
    for path in target.parent.glob(f".{glob.escape(stem)}.*{glob.escape(suffix)}"):
        found = named.fullmatch(path.name)
        if found and not _alive(int(found[1])) and path.is_file() and not path.is_symlink():
            stale.append(path)
    return sorted(stale)


class StagedFile:
    """One output under a unique temporary name beside its target until :meth:`commit`; the
    name carries the writer's process id, so that staged files a killed writer left behind are
    removed by the next writer of the same target.

    ``keep_suffix`` puts the target's extension last on the temporary name, for writers that
    choose a format from it (OpenCV's video writer). A target that exists keeps its permissions.
    """

    def __init__(self, path: str | os.PathLike[str], what: str = "",
                 keep_suffix: bool = False) -> None:
        self.path = Path(path).expanduser()
        self.what = what
        self.target = check_writable(self.path, what)
        stem, suffix = _staged_name(self.target, keep_suffix)
        for stale in stale_files(self.target, keep_suffix):
            stale.unlink(missing_ok=True)
        try:
            fd, name = tempfile.mkstemp(dir=self.target.parent,
                                        prefix=f".{stem}.{os.getpid()}-", suffix=suffix)
        except OSError as exc:
            raise self.error(exc) from None
        os.close(fd)
        self.tmp = Path(name)
        with contextlib.suppress(OSError):
            mode = (stat.S_IMODE(self.target.stat().st_mode) if self.target.exists()
                    else _mode_of_new_file())
            os.chmod(self.tmp, mode)

    def error(self, exc: OSError) -> OutputError:
        return OutputError(f"{_label(self.what, self.path)}: cannot write "
                           f"({exc.strerror or exc})")

    def open(self, mode: str = "w") -> IO[Any]:
        """The temporary file opened for writing (text ``"w"`` in UTF-8, or ``"wb"``)."""
        try:
            if "b" in mode:
                return open(self.tmp, mode)  # noqa: SIM115 - the caller closes it
            return open(self.tmp, mode, encoding="utf-8")  # noqa: SIM115
        except OSError as exc:
            raise self.error(exc) from None

    def sync(self) -> None:
        """Flush the temporary file's data to disk (before any rename makes it visible)."""
        try:
            fd = os.open(self.tmp, os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        except OSError as exc:
            raise self.error(exc) from None

    def commit(self) -> Path:
        """Sync and rename onto the target; returns the path the user named."""
        self.sync()
        try:
            os.replace(self.tmp, self.target)
        except OSError as exc:
            raise self.error(exc) from None
        return self.path

    def discard(self) -> None:
        self.tmp.unlink(missing_ok=True)


def commit_all(files: Sequence[StagedFile]) -> None:
    """Sync every staged file first, then rename them all: a file that cannot be completed
    leaves every target as it was (the renames themselves do not fail on a full disk)."""
    try:
        for staged in files:
            staged.sync()
    except BaseException:
        for staged in files:
            staged.discard()
        raise
    for staged in files:
        staged.commit()


@contextlib.contextmanager
def atomic_open(path: str | os.PathLike[str], what: str = "", mode: str = "w",
                keep_suffix: bool = False) -> Iterator[IO[Any]]:
    """``with atomic_open(p) as f: f.write(...)``: the target is replaced only if the block
    completes; any error removes the temporary file and the target is untouched."""
    staged = StagedFile(path, what, keep_suffix)
    try:
        with staged.open(mode) as handle:
            yield handle
        staged.commit()
    except OSError as exc:
        staged.discard()
        raise staged.error(exc) from None
    except BaseException:
        staged.discard()
        raise


def write_text(path: str | os.PathLike[str], text: str, what: str = "") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; returns ``path``."""
    with atomic_open(path, what, "w") as handle:
        handle.write(text)
    return Path(path)


def write_bytes(path: str | os.PathLike[str], data: bytes, what: str = "") -> Path:
    """Write ``data`` to ``path`` atomically; returns ``path``."""
    with atomic_open(path, what, "wb") as handle:
        handle.write(data)
    return Path(path)


def write_all(files: Sequence[tuple[str | os.PathLike[str], str | bytes]],
              what: str = "") -> list[Path]:
    """Write several files as one output (text as UTF-8): every one is complete on disk before
    any replaces its target, so a failure (a full disk) leaves all of them as they were."""
    staged: list[StagedFile] = []
    try:
        for path, data in files:
            staged.append(StagedFile(path, what))
            try:
                with staged[-1].open("wb") as handle:
                    handle.write(data.encode("utf-8") if isinstance(data, str) else data)
            except OSError as exc:
                raise staged[-1].error(exc) from None
        commit_all(staged)
    except BaseException:
        for done in staged:
            done.discard()
        raise
    return [Path(path) for path, _ in files]


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def stale_staging(target: Path, tag: str) -> list[Path]:
    """Staging folders for ``target`` whose writer has died (killed during a
    :func:`staged_folder`); folders of a live writer, such as a second run at once, stay."""
    parent = target.parent if str(target.parent) else Path(".")
    stale = []
    for folder in parent.glob(f".{target.name}.{tag}-*"):
        pid = folder.name[len(f".{target.name}.{tag}-"):].split("-", 1)[0]
        if pid.isdigit() and not _alive(int(pid)):
            stale.append(folder)
    return sorted(stale)


@contextlib.contextmanager
def staged_folder(target: str | os.PathLike[str], tag: str = "partial",
                  replace_existing: bool = True) -> Iterator[Path]:
    """A fresh folder beside ``target`` to build a folder output in; when the block completes
    it replaces ``target`` (an existing folder is moved aside first, then removed; with
    ``replace_existing`` False an existing ``target`` wins and the new folder is dropped),
    otherwise it is removed and ``target`` is untouched. Staging folders left by a killed
    earlier run for the same target are removed first. The current folder, or one holding
    it, is refused (one-line :class:`InputError`): it cannot be renamed away from under the
    process."""
    target = Path(target)
    here = Path.cwd().resolve()
    if target.resolve() == here or target.resolve() in here.parents:
        raise InputError(f"{target}: is the current folder or holds it; name another folder")
    parent = target.parent if str(target.parent) else Path(".")
    for stale in stale_staging(target, tag):
        shutil.rmtree(stale, ignore_errors=True)
    work = Path(tempfile.mkdtemp(dir=parent, prefix=f".{target.name}.{tag}-{os.getpid()}-"))
    os.chmod(work, 0o777 & ~_umask())  # mkdtemp makes it private; an output is an ordinary folder
    try:
        yield work
        if target.exists() and not replace_existing:
            shutil.rmtree(work, ignore_errors=True)
        elif target.is_dir():
            old = Path(tempfile.mkdtemp(dir=parent,
                                        prefix=f".{target.name}.{tag}-{os.getpid()}-old-"))
            try:
                os.replace(target, old)
            except BaseException:
                old.rmdir()  # still the empty folder mkdtemp made
                raise
            try:
                os.replace(work, target)
            except BaseException:
                os.replace(old, target)  # the old folder back under its name
                raise
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(work, target)
    except BaseException:
        shutil.rmtree(work, ignore_errors=True)
        raise

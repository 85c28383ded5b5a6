"""``make data``: download the chosen packages, extract their imagery, write the manifest.

Layout under ``$MTT_HOME`` (``~/.cache/mtt``)::

    cache/debs/<package>_<version>_<arch>.deb      what apt-get downloaded, kept
    data/<package>/<path inside the package>       the files taken (a .gz stored decompressed)
    data/manifest.json                             see mtt_runtime.realdata.manifest

Idempotent: a package whose .deb is cached with the archive's digest is not downloaded again;
one whose files in the data folder still match the manifest is not extracted again; no file
is rewritten when its bytes would not change. Every error is one line (:class:`FetchError`),
and the manifest is written last, atomically, so a failed run leaves the previous one intact.
"""

from __future__ import annotations

import gzip
import hashlib
import os
import shutil
import subprocess
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import cv2
import numpy as np

from mtt_runtime.atomic_output import write_bytes
from mtt_runtime.defaults import mtt_home
from mtt_runtime.errors import MttError

from .licenses import license_for, parse_copyright
from .manifest import (
    DATA_DIR_NAME,
    DataFile,
    DataManifest,
    PackageRecord,
    read_manifest,
    write_manifest,
)
from .packages import (
    CUTOUT,
    IMAGE,
    IMAGE_SUFFIXES,
    VIDEO,
    VIDEO_SUFFIXES,
    PackageSource,
    is_held_out,
    looks_photographic,
)

DEBS_DIR = Path("cache") / "debs"
# Part of each package's selection record: raise it when describe_file changes what it writes
# (a package is then extracted again even though its .deb and rule are the same).
DESCRIBE_VERSION = 2
# A PNG counts as a cutout when this share of its pixels is mostly transparent.
CUTOUT_TRANSPARENT_SHARE = 0.01

Progress = Callable[[str], None]


class FetchError(MttError):
    """A package could not be found, downloaded, checked or extracted (one line)."""


@dataclass(frozen=True)
class DebInfo:
    """What the archive says of a package's candidate version."""

    name: str
    version: str
    filename: str  # the .deb's base name in the archive
    sha256: str


class DebResolver(Protocol):
    def candidate(self, name: str) -> DebInfo | None: ...

    def download(self, info: DebInfo, folder: Path) -> Path: ...


def _run(command: list[str], what: str, cwd: Path | None = None) -> str:
    try:
        done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, check=False)
    except FileNotFoundError:
        raise FetchError(f"{what}: {command[0]} not found (a Debian system is needed)") from None
    if done.returncode != 0:
        lines = [line for line in done.stderr.splitlines() if line.strip()]
        errors = [line for line in lines if line.startswith("E:")] or lines
        raise FetchError(f"{what} failed: {errors[-1].strip() if errors else done.returncode}")
    return done.stdout


class AptResolver:
    """The archive as apt knows it: ``apt-cache show`` (local lists) and ``apt-get download``."""

    def candidate(self, name: str) -> DebInfo | None:
        try:
            text = _run(["apt-cache", "show", "--no-all-versions", name], f"apt-cache show {name}")
        except FetchError:
            return None
        fields: dict[str, str] = {}
        for line in text.splitlines():
            if not line.strip():
                break  # first record only
            key, sep, value = line.partition(":")
            if sep and not line.startswith(" "):
                fields[key] = value.strip()
        if not {"Version", "Filename", "SHA256"} <= fields.keys():
            return None
        return DebInfo(name, fields["Version"], Path(fields["Filename"]).name, fields["SHA256"])

    def download(self, info: DebInfo, folder: Path) -> Path:
        _run(["apt-get", "download", f"{info.name}={info.version}"],
             f"apt-get download {info.name}", cwd=folder)
        found = sorted(folder.glob(f"{info.name}_*.deb"))
        if not found:
            raise FetchError(f"apt-get download {info.name}: no .deb appeared in {folder}")
        return found[0]


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with path.open("rb") as stream:
        for block in iter(lambda: stream.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def _mkdir(folder: Path) -> None:
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise FetchError(f"{folder}: cannot create folder ({exc.strerror or exc})") from None


def cached_deb(source: PackageSource, debs: Path, resolver: DebResolver,
               progress: Progress) -> tuple[Path, DebInfo]:
    """The package's .deb in ``debs``, downloaded only when no copy with the archive's digest
    is there. Without the archive's word (no apt lists), a cached copy is used as it is."""
    info = resolver.candidate(source.name)
    if info is None:
        cached = sorted(debs.glob(f"{source.name}_*.deb"))
        if not cached:
            raise FetchError(f"package {source.name} not known to apt and not in {debs} "
                             "(run 'apt-get update' first)")
        path = cached[-1]
        version = path.name.split("_")[1] if path.name.count("_") >= 2 else "unknown"
        progress(f"{source.name}: apt does not know it; using the cached {path.name}")
        return path, DebInfo(source.name, version, path.name, sha256_file(path))
    path = debs / info.filename
    if path.is_file() and sha256_file(path) == info.sha256:
        return path, info
    progress(f"{source.name} {info.version}: downloading")
    work = debs / f".download-{source.name}-{os.getpid()}"
    shutil.rmtree(work, ignore_errors=True)
    _mkdir(work)
    try:
        got = resolver.download(info, work)
        if sha256_file(got) != info.sha256:
            raise FetchError(f"{source.name}: downloaded .deb does not match the archive's "
                             "SHA256")
        os.replace(got, path)
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return path, info


def _inside(root: Path, path: Path) -> Path:
    """``path`` with symlinks followed inside the extracted tree (an absolute link points
    into the package, not into this machine's root)."""
    for _ in range(16):
        if not path.is_symlink():
            return path
        target = Path(os.readlink(path))
        path = root / target.relative_to("/") if target.is_absolute() else path.parent / target
    raise FetchError(f"{path}: symlink loop in the package")


def describe_file(path: Path) -> tuple[str, int, int, int, np.ndarray | None] | None:
    """(kind, width, height, frames, BGRA pixels of a cutout) of a stored file, or None when
    it is no image or video OpenCV can read."""
    name = path.name.lower()
    if name.endswith(VIDEO_SUFFIXES):
        capture = cv2.VideoCapture(str(path))
        try:
            if not capture.isOpened():
                return None
            ok, frame = capture.read()
            # Counted by decoding: a container's frame count can be wrong (opencv-doc's
            # tree.avi says 444, and 68 decode).
            frames = int(ok)
            while ok and capture.grab():
                frames += 1
        finally:
            capture.release()
        if not ok or frames < 2:
            return None
        return VIDEO, frame.shape[1], frame.shape[0], frames, None
    if not name.endswith(IMAGE_SUFFIXES):
        return None
    pixels = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if pixels is None or pixels.dtype != np.uint8:
        return None
    height, width = pixels.shape[:2]
    if pixels.ndim == 2:  # a grey photograph: read as colour where it is used
        return IMAGE, width, height, 0, None
    if pixels.shape[2] == 4 and (pixels[..., 3] < 128).mean() >= CUTOUT_TRANSPARENT_SHARE:
        return CUTOUT, width, height, 0, pixels
    return IMAGE, width, height, 0, None


def _store(data: bytes, target: Path) -> None:
    """Write ``data`` to ``target`` unless it already holds exactly that (temp + rename)."""
    if target.is_file() and target.stat().st_size == len(data):
        if hashlib.sha256(data).hexdigest() == sha256_file(target):
            return
    _mkdir(target.parent)
    write_bytes(target, data)


def extract_package(source: PackageSource, deb: Path, info: DebInfo, data_dir: Path,
                    work_dir: Path, progress: Progress) -> list[DataFile]:
    """Extract ``deb`` (``dpkg-deb -x``) into ``work_dir`` and store the files ``source``
    takes under ``data_dir/<package>/``; the extracted tree is removed afterwards."""
    progress(f"{source.name} {info.version}: extracting")
    shutil.rmtree(work_dir, ignore_errors=True)
    _mkdir(work_dir)
    try:
        _run(["dpkg-deb", "-x", str(deb), str(work_dir)], f"dpkg-deb -x {deb.name}")
        copyright_file = work_dir / source.copyright_path
        if not copyright_file.is_file():
            raise FetchError(f"{source.name}: no {source.copyright_path} in the package")
        rights = parse_copyright(copyright_file.read_text(encoding="utf-8", errors="replace"))
        taken = []
        for member in sorted(p for p in work_dir.rglob("*") if p.is_file() or p.is_symlink()):
            path = member.relative_to(work_dir).as_posix()
            if not source.takes(path):
                continue
            data = _inside(work_dir, member).read_bytes()
            stored_path = path[:-3] if path.endswith(".gz") else path
            if path.endswith(".gz"):
                data = gzip.decompress(data)
            target = data_dir / source.name / stored_path
            _store(data, target)
            described = describe_file(target)
            kind = described[0] if described else None
            keep = described is not None and kind in source.kinds
            if keep and kind == CUTOUT and source.photographic_cutouts:
                keep = looks_photographic(described[4])  # type: ignore[index, arg-type]
            if not keep:
                target.unlink()
                continue
            assert described is not None
            _, width, height, frames, _ = described
            taken.append(DataFile(
                file=f"{source.name}/{stored_path}",
                package=source.name,
                version=info.version,
                path=path,
                license=license_for(rights, source.upstream_path(path), source.name),
                sha256=hashlib.sha256(data).hexdigest(),
                kind=kind,  # type: ignore[arg-type]
                size=len(data),
                width=width,
                height=height,
                frames=frames,
                category=str(Path(path).parent.as_posix()),
            ))
    finally:
        shutil.rmtree(work_dir, ignore_errors=True)
    if not taken:
        raise FetchError(f"{source.name} {info.version}: none of its files is taken "
                         "(has the package changed?)")
    return taken


def _still_stored(files: Iterable[DataFile], data_dir: Path) -> bool:
    for f in files:
        path = data_dir / f.file
        if not path.is_file() or path.stat().st_size != f.size or sha256_file(path) != f.sha256:
            return False
    return True


@dataclass(frozen=True)
class FetchReport:
    manifest: DataManifest
    data_dir: Path
    downloaded: tuple[str, ...]
    extracted: tuple[str, ...]
    manifest_written: bool


def fetch(
    sources: Iterable[PackageSource],
    home: Path | None = None,
    resolver: DebResolver | None = None,
    progress: Progress | None = None,
) -> FetchReport:
    """Fetch ``sources`` into ``home`` (default ``$MTT_HOME``): see the module docstring."""
    home = Path(home) if home is not None else mtt_home()
    resolver = resolver or AptResolver()
    say: Progress = progress or (lambda _message: None)
    sources = list(sources)
    for source in sources:
        if is_held_out(source.name):
            raise FetchError(f"{source.name} is held out for checks from outside; never fetched")
    debs, data_dir = home / DEBS_DIR, home / DATA_DIR_NAME
    _mkdir(debs)
    _mkdir(data_dir)
    try:
        old = read_manifest(data_dir)
    except MttError:
        old = DataManifest()
    manifest = DataManifest()
    downloaded, extracted = [], []
    for source in sources:
        before = {p.name for p in debs.glob("*.deb")}
        deb, info = cached_deb(source, debs, resolver, say)
        if deb.name not in before:
            downloaded.append(source.name)
        record = PackageRecord(info.version, deb.name, info.sha256, source.reason,
                               source.copyright_path,
                               f"{source.selection_digest()}-{DESCRIBE_VERSION}")
        previous = old.packages.get(source.name)
        files = [f for f in old.files if f.package == source.name]
        same = previous is not None and (previous.deb_sha256, previous.selection) == (
            record.deb_sha256, record.selection)
        if not same or not files or not _still_stored(files, data_dir):
            work = home / "cache" / f".extract-{source.name}-{os.getpid()}"
            files = extract_package(source, deb, info, data_dir, work, say)
            extracted.append(source.name)
        manifest.packages[source.name] = record
        manifest.files.extend(files)
        counts = {k: sum(f.kind == k for f in files) for k in (IMAGE, VIDEO, CUTOUT)}
        say(f"{source.name} {info.version}: "
            + ", ".join(f"{n} {k}{'s' * (n != 1)}" for k, n in counts.items() if n))
    kept = {f.file for f in manifest.files}
    for stale in old.files:
        if stale.file not in kept:
            (data_dir / stale.file).unlink(missing_ok=True)
    try:
        written = write_manifest(manifest, data_dir)
    except OSError as exc:
        raise FetchError(f"{data_dir}: cannot write the manifest ({exc.strerror or exc})") from None
    return FetchReport(manifest, data_dir, tuple(downloaded), tuple(extracted), written)

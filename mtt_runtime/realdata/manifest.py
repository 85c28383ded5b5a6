"""The data manifest: every fetched file with its package, licence, digest and kind.

``$MTT_HOME/data/manifest.json`` (written by ``mtt-data fetch``, i.e. ``make data``)::

    {"format": 1,
     "packages": {NAME: {"version", "deb", "deb_sha256", "reason", "copyright", "selection"}},
     "files": [{"file", "package", "version", "path", "license", "sha256", "kind", "size",
                "width", "height", "frames", "category"}, ...]}

``file`` is the path under the data folder, ``path`` the path inside the package (a ``.gz``
there is stored decompressed), ``size`` and ``sha256`` are the stored file's, ``frames`` is 0
for images, ``category`` the folder the file sits in inside the package (stamps of one
folder, e.g. ``.../animals/mammals/cats``, are look-alikes). Nothing in it depends on the
time of the run, so fetching twice gives the same bytes.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path

from mtt_runtime.atomic_output import write_text
from mtt_runtime.defaults import mtt_home
from mtt_runtime.errors import InputError

from .packages import KINDS

MANIFEST_NAME = "manifest.json"
DATA_DIR_NAME = "data"
FORMAT = 1
FETCH_HINT = "run 'make data' (mtt-data fetch) first"


def default_data_dir() -> Path:
    """``$MTT_HOME/data`` (``~/.cache/mtt/data``)."""
    return mtt_home() / DATA_DIR_NAME


@dataclass(frozen=True)
class DataFile:
    file: str
    package: str
    version: str
    path: str
    license: str
    sha256: str
    kind: str
    size: int
    width: int
    height: int
    frames: int
    category: str


@dataclass(frozen=True)
class PackageRecord:
    version: str
    deb: str
    deb_sha256: str
    reason: str
    copyright: str
    selection: str  # PackageSource.selection_digest() of the rule the files were taken by


@dataclass
class DataManifest:
    packages: dict[str, PackageRecord] = field(default_factory=dict)
    files: list[DataFile] = field(default_factory=list)

    def to_json(self) -> str:
        document = {
            "format": FORMAT,
            "packages": {name: asdict(r) for name, r in sorted(self.packages.items())},
            "files": [asdict(f) for f in sorted(self.files, key=lambda f: f.file)],
        }
        return json.dumps(document, indent=1, sort_keys=False) + "\n"

    def of_kind(self, kind: str) -> list[DataFile]:
        return [f for f in self.files if f.kind == kind]


def manifest_path(data_dir: str | os.PathLike[str] | None = None) -> Path:
    return Path(data_dir if data_dir is not None else default_data_dir()) / MANIFEST_NAME


def read_manifest(data_dir: str | os.PathLike[str] | None = None) -> DataManifest:
    """The manifest in ``data_dir`` (default ``$MTT_HOME/data``); a one-line InputError that
    says to run ``make data`` when there is none."""
    path = manifest_path(data_dir)
    if not path.is_file():
        raise InputError(f"no real imagery in {path.parent} (no {MANIFEST_NAME}): {FETCH_HINT}")
    try:
        document = json.loads(path.read_text(encoding="utf-8"))
        if document.get("format") != FORMAT:
            raise ValueError(f"format {document.get('format')!r}, expected {FORMAT}")
        packages = {n: PackageRecord(**r) for n, r in document["packages"].items()}
        files = [DataFile(**f) for f in document["files"]]
    except (OSError, ValueError, KeyError, TypeError) as exc:
        raise InputError(f"{path}: unreadable data manifest ({exc}); {FETCH_HINT}") from None
    for f in files:
        if f.kind not in KINDS:
            raise InputError(f"{path}: {f.file} has unknown kind {f.kind!r}; {FETCH_HINT}")
    return DataManifest(packages, files)


def write_manifest(manifest: DataManifest, data_dir: str | os.PathLike[str]) -> bool:
    """Write the manifest atomically (a temporary file beside it, then a rename); leave the
    file untouched when its bytes would not change. Returns whether it was written."""
    path = manifest_path(data_dir)
    text = manifest.to_json()
    if path.is_file() and path.read_text(encoding="utf-8") == text:
        return False
    write_text(path, text)
    return True

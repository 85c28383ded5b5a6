"""The licence of a file, read from its package's machine-readable copyright file (DEP-5).

A DEP-5 file is a list of paragraphs; each ``Files:`` paragraph names upstream paths with glob
patterns (``*`` matches any run of characters, ``/`` included; ``?`` one character) and gives a
``License:`` whose first line is a short name. The last paragraph that matches a path wins.
"""

from __future__ import annotations

import fnmatch
from dataclasses import dataclass


@dataclass(frozen=True)
class FilesParagraph:
    patterns: tuple[str, ...]
    license: str


@dataclass(frozen=True)
class CopyrightFile:
    """The ``Files:`` paragraphs of a copyright file, in order; ``machine_readable`` is false
    for a free-text file, where no path can be matched."""

    paragraphs: tuple[FilesParagraph, ...]
    machine_readable: bool


def _fields(paragraph: str) -> dict[str, str]:
    """Field name -> value (continuation lines joined with newlines, first line first)."""
    fields: dict[str, str] = {}
    name = None
    for line in paragraph.splitlines():
        if line.startswith("#"):
            continue
        if line[:1] in (" ", "\t") and name is not None:
            fields[name] += "\n" + line.strip()
        elif ":" in line:
            name, _, value = line.partition(":")
            name = name.strip().lower()
            fields[name] = value.strip()
    return fields


def parse_copyright(text: str) -> CopyrightFile:
    paragraphs = [p for p in text.replace("\r\n", "\n").split("\n\n") if p.strip()]
    header = _fields(paragraphs[0]) if paragraphs else {}
    machine_readable = "format" in header
    files = []
    for paragraph in paragraphs:
        fields = _fields(paragraph)
        if "files" in fields and "license" in fields:
            patterns = tuple(fields["files"].split())
            files.append(FilesParagraph(patterns, fields["license"].split("\n", 1)[0].strip()))
    return CopyrightFile(tuple(files), machine_readable)


def license_for(copyright_file: CopyrightFile, upstream_path: str, package: str) -> str:
    """The short licence name of ``upstream_path``. A paragraph whose licence has no short
    name (free text only) and a copyright file that is not machine-readable give an SPDX-style
    ``LicenseRef-<package>``: the copyright file itself is then the licence to read."""
    found = None
    for paragraph in copyright_file.paragraphs:
        if any(fnmatch.fnmatchcase(upstream_path, p) for p in paragraph.patterns):
            found = paragraph.license
    return found or f"LicenseRef-{package}"

"""Real imagery: the fetcher and its manifest on a tiny .deb made here, the split by source
file, the composed clips' ground truth, still pairs under their transform, and the suites'
error without data. Nothing here downloads anything."""

from __future__ import annotations

import hashlib
import json
import os
import random
import shutil
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import cv2
import numpy as np
import pytest
from click.testing import CliRunner

from mtt_runtime.errors import InputError
from mtt_runtime.realdata.cli import data_main
from mtt_runtime.realdata.compose import RealClipSpec, compose
from mtt_runtime.realdata.fetch import DebInfo, FetchError, fetch
from mtt_runtime.realdata.library import SourceLibrary
from mtt_runtime.realdata.licenses import license_for, parse_copyright
from mtt_runtime.realdata.manifest import DataFile, read_manifest
from mtt_runtime.realdata.packages import (
    CHOSEN_PACKAGES,
    TRAIN_ONLY_PACKAGES,
    PackageSource,
    is_held_out,
)
from mtt_runtime.realdata.split import SPLITS, assign_splits, files_of_split, split_by_hash
from mtt_runtime.realdata.stills import still_pair_from_photo

PACKAGE = "fake-imagery"
VERSION = "1.0-1"
COPYRIGHT = """Format: https://www.debian.org/doc/packaging-manuals/copyright-format/1.0/
Upstream-Name: fake

Files: *
Copyright: 2024 Somebody
License: GPL-2+

Files: stamps/*
Copyright: 2024 Somebody Else
License: CC0-1.0
 Free text of the licence.
"""


def _photo_png(seed: int, width: int = 64, height: int = 48) -> bytes:
    rng = np.random.default_rng(seed)
    image = rng.integers(0, 256, size=(height, width, 3), dtype=np.uint8)
    return cv2.imencode(".png", image)[1].tobytes()


def _stamp_png(seed: int, flat: bool = False) -> bytes:
    """A 60x50 BGRA image: an opaque disc of photo-like noise (or one flat colour) on a
    transparent surround."""
    rng = np.random.default_rng(seed)
    image = np.zeros((50, 60, 4), np.uint8)
    if flat:
        image[..., :3] = (30, 160, 220)
    else:
        image[..., :3] = rng.integers(40, 220, size=(50, 60, 3), dtype=np.uint8)
    alpha = np.zeros((50, 60), np.uint8)
    cv2.circle(alpha, (30, 25), 22, 255, -1)
    image[..., 3] = alpha
    return cv2.imencode(".png", image)[1].tobytes()


@pytest.fixture(scope="module")
def fake_deb(tmp_path_factory) -> tuple[Path, dict[str, bytes]]:
    """A real .deb (dpkg-deb -b) with two photographs' worth of files: one image, one
    photographic cutout, one flat clip-art cutout (to be left out), a text file, and a
    machine-readable copyright file."""
    if shutil.which("dpkg-deb") is None:
        pytest.skip("dpkg-deb is not installed")
    root = tmp_path_factory.mktemp("deb") / "pkg"
    files = {
        "usr/share/fake/photos/street.png": _photo_png(1),
        "usr/share/fake/stamps/animals/cat.png": _stamp_png(2),
        "usr/share/fake/stamps/animals/drawing.png": _stamp_png(3, flat=True),
        "usr/share/fake/notes.txt": b"not an image\n",
    }
    for path, data in files.items():
        (root / path).parent.mkdir(parents=True, exist_ok=True)
        (root / path).write_bytes(data)
    doc = root / "usr/share/doc" / PACKAGE
    doc.mkdir(parents=True)
    (doc / "copyright").write_text(COPYRIGHT)
    (root / "DEBIAN").mkdir()
    (root / "DEBIAN/control").write_text(
        f"Package: {PACKAGE}\nVersion: {VERSION}\nArchitecture: all\n"
        "Maintainer: Nobody <nobody@example.invalid>\nDescription: test imagery\n")
    deb = root.parent / f"{PACKAGE}_{VERSION}_all.deb"
    subprocess.run(["dpkg-deb", "--root-owner-group", "-b", str(root), str(deb)], check=True,
                   capture_output=True)
    return deb, files


class FakeResolver:
    """The archive, as far as the test needs it: one package, downloads counted."""

    def __init__(self, deb: Path, known: bool = True) -> None:
        self.deb, self.known, self.downloads = deb, known, 0

    def candidate(self, name: str) -> DebInfo | None:
        if not self.known or name != PACKAGE:
            return None
        digest = hashlib.sha256(self.deb.read_bytes()).hexdigest()
        return DebInfo(name, VERSION, self.deb.name, digest)

    def download(self, info: DebInfo, folder: Path) -> Path:
        self.downloads += 1
        return Path(shutil.copy(self.deb, folder / "fake-imagery_1.0-1_all.deb"))


FAKE_SOURCE = PackageSource(
    PACKAGE, "test imagery", members=("usr/share/fake/*",), photographic_cutouts=True,
    source_paths=(("usr/share/fake/", ""),),
)


def _stat(path: Path) -> tuple[int, int]:
    st = path.stat()
    return st.st_mtime_ns, st.st_ino


# -- fetch and manifest -----------------------------------------------------------------------


def test_manifest_lists_each_taken_file_with_its_facts(fake_deb, tmp_path: Path) -> None:
    deb, files = fake_deb
    home = tmp_path / "fresh" / "home"  # nothing exists yet: parents are made
    fetch([FAKE_SOURCE], home, FakeResolver(deb))
    document = json.loads((home / "data" / "manifest.json").read_text())
    entries = {f["path"]: f for f in document["files"]}
    # The flat drawing, the text file and the copyright file are not taken.
    assert sorted(entries) == ["usr/share/fake/photos/street.png",
                               "usr/share/fake/stamps/animals/cat.png"]
    street = entries["usr/share/fake/photos/street.png"]
    cat = entries["usr/share/fake/stamps/animals/cat.png"]
    for entry in (street, cat):
        data = files[entry["path"]]
        assert entry["package"] == PACKAGE and entry["version"] == VERSION
        assert entry["sha256"] == hashlib.sha256(data).hexdigest()
        assert entry["size"] == len(data)
        stored = home / "data" / entry["file"]
        assert stored.read_bytes() == data
    assert (street["kind"], street["width"], street["height"]) == ("image", 64, 48)
    assert (cat["kind"], cat["width"], cat["height"]) == ("cutout", 60, 50)
    assert street["license"] == "GPL-2+"  # Files: *
    assert cat["license"] == "CC0-1.0"  # Files: stamps/*, the later paragraph
    assert cat["category"] == "usr/share/fake/stamps/animals"
    package = document["packages"][PACKAGE]
    assert package["version"] == VERSION and package["deb"] == deb.name
    assert (home / "cache" / "debs" / deb.name).is_file()


def test_second_fetch_downloads_and_rewrites_nothing(fake_deb, tmp_path: Path) -> None:
    deb, _ = fake_deb
    resolver = FakeResolver(deb)
    first = fetch([FAKE_SOURCE], tmp_path, resolver)
    manifest = tmp_path / "data" / "manifest.json"
    stored = [tmp_path / "data" / f.file for f in first.manifest.files]
    before = [_stat(p) for p in [manifest, *stored]]
    text = manifest.read_text()
    second = fetch([FAKE_SOURCE], tmp_path, resolver)
    assert resolver.downloads == 1
    assert (first.downloaded, second.downloaded, second.extracted) == ((PACKAGE,), (), ())
    assert not second.manifest_written
    assert [_stat(p) for p in [manifest, *stored]] == before
    assert manifest.read_text() == text
    # A stored file changed by hand is noticed and restored from the cached .deb.
    stored[0].write_bytes(b"broken")
    third = fetch([FAKE_SOURCE], tmp_path, resolver)
    assert third.extracted == (PACKAGE,) and resolver.downloads == 1
    assert stored[0].read_bytes() != b"broken"


def test_failed_fetch_is_one_line_and_keeps_the_manifest(fake_deb, tmp_path: Path) -> None:
    deb, _ = fake_deb
    fetch([FAKE_SOURCE], tmp_path, FakeResolver(deb))
    manifest = tmp_path / "data" / "manifest.json"
    text = manifest.read_text()
    missing = PackageSource("no-such-package", "x", members=("*",))
    with pytest.raises(FetchError, match="no-such-package") as info:
        fetch([FAKE_SOURCE, missing], tmp_path, FakeResolver(deb))
    assert "\n" not in str(info.value)
    assert manifest.read_text() == text
    assert not list((tmp_path / "data").glob(".*.tmp"))
    with pytest.raises(FetchError, match="held out"):
        fetch([PackageSource("python3-skimage", "x", members=("*",))], tmp_path,
              FakeResolver(deb))


def test_mtt_data_errors_are_one_line_exit_2(tmp_path: Path) -> None:
    result = CliRunner().invoke(data_main, ["fetch", "--home", str(tmp_path),
                                            "--only", "gnome-backgrounds"])
    assert result.exit_code == 2
    assert result.output.count("\n") == 1 and "mtt-data: error:" in result.output
    assert "Traceback" not in result.output
    result = CliRunner().invoke(data_main, ["summary", "--home", str(tmp_path)])
    assert result.exit_code == 2 and "make data" in result.output


def test_chosen_packages_hold_no_held_out_source() -> None:
    assert CHOSEN_PACKAGES
    for source in CHOSEN_PACKAGES:
        assert not is_held_out(source.name)
        assert source.reason and "\n" not in source.reason
        assert not any(is_held_out(p) for p in source.members), source.name
    assert is_held_out("python3-skimage") and is_held_out("python3-skvideo")


def test_license_is_the_last_matching_paragraph() -> None:
    rights = parse_copyright(COPYRIGHT + "\nFiles: stamps/odd/*\nCopyright: x\nLicense:\n text\n")
    assert license_for(rights, "photos/a.png", "p") == "GPL-2+"
    assert license_for(rights, "stamps/a/b.png", "p") == "CC0-1.0"
    # A licence given as free text only has no short name: the copyright file is the licence.
    assert license_for(rights, "stamps/odd/c.png", "p") == "LicenseRef-p"
    assert license_for(parse_copyright("Just some words.\n"), "a.png", "q") == "LicenseRef-q"


# -- the split ----------------------------------------------------------------------------------


def _entry(package: str, path: str, kind: str = "image", version: str = "1") -> DataFile:
    return DataFile(file=f"{package}/{path}", package=package, version=version, path=path,
                    license="x", sha256="0" * 64, kind=kind, size=1, width=1, height=1,
                    frames=10 if kind == "video" else 0, category="c")


def test_split_by_source_is_a_fixed_partition() -> None:
    files = [_entry(f"pkg{i % 3}", f"usr/share/img/{i}.jpg") for i in range(600)]
    files += [_entry("vids", f"v{i}.avi", "video") for i in range(4)]
    splits = assign_splits(files)
    parts = {s: {f.file for f in files_of_split(files, s)} for s in SPLITS}
    assert set().union(*parts.values()) == {f.file for f in files}
    assert sum(len(p) for p in parts.values()) == len(files)  # no file in two splits
    shuffled = files[:]
    random.Random(0).shuffle(shuffled)
    assert assign_splits(shuffled) == splits  # not the order of the list
    # The rule, written out: SHA-256 of package/path, first 8 hex digits, thresholds.
    for f in files[:50]:
        u = int(hashlib.sha256(f"{f.package}/{f.path}".encode()).hexdigest()[:8], 16) / 16**8
        assert splits[f.file] == ("test" if u < 0.15 else "val" if u < 0.30 else "train")
    counts = {s: sum(1 for f in files[:600] if splits[f.file] == s) for s in SPLITS}
    assert 60 <= counts["test"] <= 120 and 60 <= counts["val"] <= 120
    # Every split gets one of the four videos, and whole files only.
    video_splits = sorted(splits[f.file] for f in files if f.kind == "video")
    assert video_splits == ["test", "train", "train", "val"]
    # Another version, or more files, moves no image.
    more = [_entry("newpkg", f"{i}.jpg") for i in range(50)]
    bumped = [_entry(f.package, f.path, f.kind, version="2") for f in files]
    again = assign_splits(bumped + more)
    assert all(again[f.file] == splits[f.file] for f in files if f.kind != "video")


def test_train_only_package_adds_to_train_and_moves_nothing_else() -> None:
    files = [_entry(f"pkg{i % 3}", f"usr/share/img/{i}.jpg") for i in range(300)]
    files += [_entry("vids", f"v{i}.avi", "video") for i in range(4)]
    before = assign_splits(files, train_only=())
    extra = [_entry("extra", f"{i}.jpg") for i in range(100)]
    extra += [_entry("extra", f"clip{i}.mp4", "video") for i in range(3)]
    after = assign_splits(files + extra, train_only={"extra"})
    assert all(after[f.file] == "train" for f in extra)
    assert all(after[f.file] == before[f.file] for f in files)  # videos' ranks included
    # Without the flag the same package would reach val and test.
    plain = assign_splits(files + extra, train_only=())
    assert {plain[f.file] for f in extra} == {"train", "val", "test"}


def test_packages_added_after_the_suites_were_fixed_are_train_only() -> None:
    # Dropping the flag would put some of their photographs in real-val and real.
    assert {"lomiri-wallpapers-16.04", "lomiri-wallpapers-20.04"} <= TRAIN_ONLY_PACKAGES


# -- composed clips -----------------------------------------------------------------------------

GREY = 90.0
MAGENTA = (255, 0, 255)


def _coverage(frame: np.ndarray) -> np.ndarray:
    """Per pixel, how much of it is the magenta target on the uniform grey ground (0..1)."""
    return np.clip((frame[..., 0].astype(np.float64) - GREY) / (255.0 - GREY), 0.0, 1.0)


def _measured_box(coverage: np.ndarray) -> np.ndarray:
    """x, y, w, h of a rectangle from its coverage: centre from the centroid, width from the
    fullest row, height from the fullest column (pixel i spans [i, i+1))."""
    area = coverage.sum()
    ys, xs = np.indices(coverage.shape)
    cx = float((coverage * (xs + 0.5)).sum() / area)
    cy = float((coverage * (ys + 0.5)).sum() / area)
    w, h = float(coverage.sum(axis=1).max()), float(coverage.sum(axis=0).max())
    return np.array([cx - w / 2, cy - h / 2, w, h])


def _library(tmp_path: Path, other: bool = True) -> SourceLibrary:
    """A grey photograph and a magenta rectangle stamp with transparent margins (the stamp's
    box is its opaque part, 40x24, not its canvas, 60x40); with ``other``, a green square stamp
    of another folder too."""
    grey = np.full((300, 400, 3), GREY, np.uint8)
    cv2.imwrite(str(tmp_path / "ground.png"), grey)
    stamp = np.zeros((40, 60, 4), np.uint8)
    stamp[8:32, 10:50] = (*MAGENTA, 255)
    cv2.imwrite(str(tmp_path / "stamp.png"), stamp)
    square = np.zeros((30, 30, 4), np.uint8)
    square[5:25, 5:25] = (0, 200, 0, 255)
    cv2.imwrite(str(tmp_path / "other.png"), square)

    def entry(name: str, kind: str, category: str) -> DataFile:
        image = cv2.imread(str(tmp_path / name), cv2.IMREAD_UNCHANGED)
        return DataFile(file=name, package="p", version="1", path=name, license="x",
                        sha256="0" * 64, kind=kind, size=(tmp_path / name).stat().st_size,
                        width=image.shape[1], height=image.shape[0], frames=0,
                        category=category)

    cutouts = [entry("stamp.png", "cutout", "a")]
    if other:
        cutouts.append(entry("other.png", "cutout", "b"))
    return SourceLibrary(tmp_path, "test", images=[entry("ground.png", "image", "g")],
                         videos=[], cutouts=cutouts)


@pytest.mark.parametrize("changes", [
    {"camera_pan": 60.0, "camera_jitter": 1.5, "camera_zoom": 0.4, "scale_change": 0.3},
    {"motion": "fast", "aspect_change": 0.5, "camera_zoom": -0.3, "target_side": 12.0},
    {"width": 176, "height": 144, "target_side": 90.0},
])
def test_pasted_target_is_where_the_ground_truth_says(tmp_path: Path, changes) -> None:
    library = _library(tmp_path, other=False)
    spec = replace(RealClipSpec(frames=24, width=320, height=240, target_side=30.0, seed=7),
                   **changes)
    composition = compose(spec, library)
    clip = composition.clip
    assert composition.sources["target"] == "stamp.png"
    assert clip.boxes.shape == (24, 4) and np.isfinite(clip.boxes).all()
    assert np.array_equal(clip.boxes, clip.drawn_boxes)
    for frame, box in zip(clip.frames, clip.boxes, strict=True):
        assert frame.shape == (spec.height, spec.width, 3)
        assert np.abs(_measured_box(_coverage(frame)) - box).max() < 0.5, box
    sizes = clip.boxes[:, 2:]
    if "camera_zoom" in changes and changes["camera_zoom"] > 0:
        assert sizes[-1, 0] > 1.2 * sizes[0, 0]  # the zoom is in the boxes
    if spec.width == 176:  # a large target: about a third of the small frame
        area = sizes[0, 0] * sizes[0, 1] / (176 * 144)
        assert 0.25 < area < 0.45


def test_lookalike_and_occluder_are_other_real_cutouts(tmp_path: Path) -> None:
    library = _library(tmp_path)
    colours = {"stamp.png": MAGENTA, "other.png": (0, 200, 0)}
    for seed in range(3):
        spec = RealClipSpec(frames=30, width=320, height=240, target_side=30.0, seed=seed,
                            distractor=True, occlusion=True)
        composition = compose(spec, library)
        clip, sources = composition.clip, composition.sources
        # Each stamp is alone in its folder: the look-alike is the target itself (mirrored),
        # the occluder the other folder's stamp.
        assert sources["distractor"] == sources["target"]
        assert sources["occluder"] != sources["target"]
        assert "Similar Object" in clip.attributes and "Partial Occlusion" in clip.attributes
        target_colour = np.array(colours[sources["target"]])
        occluder_colour = np.array(colours[sources["occluder"]])
        # The look-alike is drawn on the first frame, where it starts clear of the target.
        d = clip.distractor_boxes[0]
        centre = clip.frames[0][int(d[1] + d[3] / 2), int(d[0] + d[2] / 2)]
        assert np.abs(centre.astype(int) - target_colour).max() < 10
        # Mid-clip the occluder covers part of the target's box, never all of it.
        x, y, w, h = (int(round(v)) for v in clip.boxes[15])
        inside = clip.frames[15][y + 1:y + h - 1, x + 1:x + w - 1].astype(int)
        covered = (np.abs(inside - occluder_colour).max(axis=-1) < 10).mean()
        assert 0 < covered < 1, seed


def test_same_spec_same_clip_and_dark_frames_are_dark(tmp_path: Path) -> None:
    library = _library(tmp_path)
    spec = RealClipSpec(frames=8, width=160, height=120, seed=5, darkness=0.6,
                        camera_pan=20.0)
    a, b = compose(spec, library).clip, compose(spec, library).clip
    assert all(np.array_equal(x, y) for x, y in zip(a.frames, b.frames, strict=True))
    assert np.array_equal(a.boxes, b.boxes)
    assert "Low Illumination" in a.attributes
    assert abs(float(a.frames[3].mean()) - 0.4 * GREY) < 6  # 40 % of the light, plus noise


def _inner_mean(frame: np.ndarray, box: np.ndarray) -> np.ndarray:
    """The mean colour of the pixels fully inside ``box``."""
    x0, y0 = int(np.ceil(box[0])), int(np.ceil(box[1]))
    x1, y1 = int(np.floor(box[0] + box[2])), int(np.floor(box[1] + box[3]))
    return frame[y0:y1, x0:x1].reshape(-1, 3).mean(axis=0)


def test_recolour_changes_colours_only_and_by_the_drawn_gains(tmp_path: Path) -> None:
    library = _library(tmp_path, other=False)
    spec = RealClipSpec(frames=6, width=160, height=120, target_side=30.0, seed=3,
                        camera_pan=10.0, distractor=True)
    plain = compose(spec, library).clip
    toned = compose(replace(spec, recolour=0.3), library).clip
    # The geometry, the look-alike's path and the frame count are the plain clip's.
    assert np.array_equal(plain.boxes, toned.boxes)
    assert np.array_equal(plain.distractor_boxes, toned.distractor_boxes)
    tone = np.random.default_rng(np.random.SeedSequence(3).spawn(8)[7])
    target_gains = np.exp(tone.uniform(-0.3, 0.3, 3))
    ground_gains = np.exp(tone.uniform(-0.3, 0.3, 3))
    for t in (0, 5):
        ground = toned.frames[t][:4, :4].reshape(-1, 3).mean(axis=0)
        assert np.abs(ground - np.clip(GREY * ground_gains, 0, 255)).max() < 1.0
        inside = _inner_mean(toned.frames[t], toned.boxes[t])
        assert np.abs(inside - np.clip(np.array(MAGENTA) * target_gains, 0, 255)).max() < 1.0
        # The look-alike takes the target's colour: it still looks alike.
        alike = _inner_mean(toned.frames[t], toned.distractor_boxes[t])
        assert np.abs(alike - inside).max() < 1.0


def test_camouflage_moves_the_target_colour_toward_its_ground(tmp_path: Path) -> None:
    library = _library(tmp_path, other=False)
    spec = RealClipSpec(frames=4, width=160, height=120, target_side=30.0, seed=4)
    for share in (0.5, 1.0):
        clip = compose(replace(spec, camouflage=share), library).clip
        inside = _inner_mean(clip.frames[0], clip.boxes[0])
        expected = np.array(MAGENTA) + share * (GREY - np.array(MAGENTA))
        assert np.abs(inside - expected).max() < 1.0, share
        # The ground truth still holds: the ground is untouched, the box where it was.
        assert np.array_equal(clip.boxes, compose(spec, library).clip.boxes)
        assert np.abs(clip.frames[0][:4, :4].astype(float) - GREY).max() < 1.0
    with pytest.raises(InputError, match="camouflage"):
        replace(spec, camouflage=1.5)
    with pytest.raises(InputError, match="recolour"):
        replace(spec, recolour=float("nan"))


def test_training_clip_fits_the_training_sampler(tmp_path: Path) -> None:
    pytest.importorskip("torch")
    from mtt_export.train_data import _pick_frames

    library = _library(tmp_path)
    clip = compose(RealClipSpec(frames=12, width=320, height=240, seed=1), library).clip
    picked = _pick_frames(clip, 5, 100, np.random.default_rng(0))
    assert picked is not None


# -- still pairs --------------------------------------------------------------------------------


@pytest.mark.parametrize("seed", range(5))
def test_still_pair_box_follows_its_transform(seed: int) -> None:
    photo = np.full((360, 480, 3), 20, np.uint8)
    photo[80:120, 100:164] = 230  # the object, x 100..164, y 80..120
    pair = still_pair_from_photo(photo, np.random.default_rng(seed), (320, 240),
                                 object_box=(100.0, 80.0, 64.0, 40.0), photometric=False)

    def coverage(frame: np.ndarray) -> np.ndarray:
        # Beyond the photograph the frame shows its mean (23.1): not the object.
        c = np.clip((frame[..., 1].astype(np.float64) - 20) / 210, 0, 1)
        return np.where(c < 0.03, 0.0, c)

    template = coverage(pair.template)
    assert np.abs(_measured_box(template) - pair.template_box).max() < 0.5
    search = coverage(pair.search)
    ys, xs = np.indices(search.shape)
    area = search.sum()
    centroid = np.array([(search * (xs + 0.5)).sum(), (search * (ys + 0.5)).sum()]) / area
    box = pair.search_box
    assert np.abs(centroid - (box[:2] + box[2:] / 2)).max() < 0.5
    # The transform takes the template's measured centre to the search frame's.
    measured = _measured_box(template)
    mapped = pair.transform[:, :2] @ (measured[:2] + measured[2:] / 2) + pair.transform[:, 2]
    assert np.abs(mapped - centroid).max() < 0.5
    # Area scales by the transform's determinant; the box bounds what is seen, to 1 px.
    det = float(np.linalg.det(pair.transform[:, :2]))
    expected = pair.template_box[2] * pair.template_box[3] * det
    assert abs(area - expected) / expected < 0.03
    seen_y, seen_x = np.nonzero(search > 0.5)
    seen = np.array([seen_x.min(), seen_y.min(), seen_x.max() + 1, seen_y.max() + 1])
    assert np.abs(seen - np.r_[box[:2], box[:2] + box[2:]]).max() <= 1.0
    assert pair.to_clip().boxes.shape == (2, 4)


def test_still_pair_photometric_change_alters_the_search_only() -> None:
    photo = np.random.default_rng(0).integers(0, 256, size=(300, 400, 3), dtype=np.uint8)
    plain = still_pair_from_photo(photo, np.random.default_rng(1), (200, 150),
                                  photometric=False)
    changed = still_pair_from_photo(photo, np.random.default_rng(1), (200, 150))
    assert np.array_equal(plain.template, changed.template)
    assert np.array_equal(plain.search_box, changed.search_box)
    assert not np.array_equal(plain.search, changed.search)


# -- suites -------------------------------------------------------------------------------------


def test_real_suites_are_listed_and_say_make_data_without_data(tmp_path: Path,
                                                               monkeypatch) -> None:
    from mtt_runtime.evaluation.suite import ensure_suite, suite_names
    from mtt_runtime.realdata.suites import REAL_SUITES

    assert {"real", "real-val"} <= set(suite_names())
    for name in ("real", "real-val"):
        entries = REAL_SUITES[name][1]
        assert 24 <= len(entries) <= 36
        assert all(80 <= e.spec.frames <= 150 for e in entries)
    monkeypatch.setenv("MTT_HOME", str(tmp_path / "empty-home"))
    with pytest.raises(InputError, match="make data"):
        ensure_suite("real-val", tmp_path / "suites")
    assert not (tmp_path / "suites").exists()
    env = {**os.environ, "MTT_HOME": str(tmp_path / "empty-home")}
    done = subprocess.run(
        [sys.executable, "-m", "mtt_runtime.evaluation.cli", "--suite", "real", "--no-plots"],
        capture_output=True, text=True, env=env, timeout=120)
    assert done.returncode == 2
    assert done.stderr.count("\n") == 1 and "make data" in done.stderr
    assert "Traceback" not in done.stderr


def test_real_suites_draw_their_own_seeds_below_trainings() -> None:
    from mtt_runtime.realdata.split import TEST, VAL
    from mtt_runtime.realdata.suites import REAL_SUITES
    from mtt_runtime.realdata.training import REAL_TRAIN_SEEDS

    seeds = {name: {e.spec.seed for e in entries} for name, (_, entries) in REAL_SUITES.items()}
    assert all(max(s) < REAL_TRAIN_SEEDS.start for s in seeds.values())
    assert not seeds["real-96"] & seeds["real-val-96"]
    # The wide suites hold their 32-sequence suites whole, and each of their draws once.
    for narrow, wide in (("real-val", "real-val-96"), ("real", "real-96")):
        assert seeds[narrow] < seeds[wide]
        assert len(REAL_SUITES[wide][1]) == 3 * len(REAL_SUITES[narrow][1]) == 96
    assert REAL_SUITES["real"][0] == REAL_SUITES["real-96"][0] == TEST
    assert REAL_SUITES["real-val"][0] == REAL_SUITES["real-val-96"][0] == VAL


def test_real_val_hold_draws_the_hold_conditions_apart_from_every_other_suite() -> None:
    from mtt_runtime.realdata.split import VAL
    from mtt_runtime.realdata.suites import HOLD_CONDITIONS, REAL_SUITES

    split, entries = REAL_SUITES["real-val-hold"]
    assert split == VAL and len(entries) == 12 * len(HOLD_CONDITIONS) == 96
    assert {e.name.rsplit("_", 1)[0] for e in entries} == set(HOLD_CONDITIONS)
    seeds = {e.spec.seed for e in entries}
    assert len(seeds) == len(entries)
    others = {e.spec.seed for name, (_, rest) in REAL_SUITES.items() if name != "real-val-hold"
              for e in rest}
    assert not seeds & others


def test_real_val_shake_turn_draws_its_two_conditions_apart_from_every_other_suite() -> None:
    from mtt_runtime.realdata.split import VAL
    from mtt_runtime.realdata.suites import REAL_SUITES, SHAKE_TURN_CONDITIONS

    split, entries = REAL_SUITES["real-val-shake-turn"]
    assert split == VAL and len(entries) == 48 * len(SHAKE_TURN_CONDITIONS) == 96
    assert {e.name.rsplit("_", 1)[0] for e in entries} == {"pan_shake", "turn_grow"}
    seeds = {e.spec.seed for e in entries}
    assert len(seeds) == len(entries)
    others = {e.spec.seed for name, (_, rest) in REAL_SUITES.items()
              if name != "real-val-shake-turn" for e in rest}
    assert not seeds & others


def test_split_reads_the_manifest_or_says_make_data(tmp_path: Path) -> None:
    with pytest.raises(InputError, match="make data"):
        read_manifest(tmp_path)


def test_training_draws_train_only_packages_only_when_asked(tmp_path: Path) -> None:
    from mtt_runtime.realdata.manifest import DataManifest, write_manifest
    from mtt_runtime.realdata.training import training_library

    def photo(package: str, name: str) -> DataFile:
        path = tmp_path / package / name
        path.parent.mkdir(exist_ok=True)
        cv2.imwrite(str(path), np.full((40, 60, 3), 90, np.uint8))
        return DataFile(file=f"{package}/{name}", package=package, version="1", path=name,
                        license="x", sha256="0" * 64, kind="image", size=path.stat().st_size,
                        width=60, height=40, frames=0, category="c")

    wide_only = sorted(TRAIN_ONLY_PACKAGES)[0]
    # Paths whose hash puts them in train, so that both libraries hold the plain one.
    plain = next(photo("plain", f"{i}.png") for i in range(100)
                 if split_by_hash("plain", f"{i}.png") == "train")
    extra = photo(wide_only, "x.png")
    write_manifest(DataManifest({}, [plain, extra]), tmp_path)
    assert [f.file for f in training_library(tmp_path).images] == [plain.file]
    assert ({f.file for f in training_library(tmp_path, wide=True).images}
            == {plain.file, extra.file})


def test_summary_marks_train_only_packages_and_counts_them_in_train() -> None:
    from mtt_runtime.realdata.cli import summary_markdown
    from mtt_runtime.realdata.manifest import DataManifest

    name = sorted(TRAIN_ONLY_PACKAGES)[0]
    # Paths that the hash alone would put in val or test.
    paths = [f"{i}.jpg" for i in range(200) if split_by_hash(name, f"{i}.jpg") != "train"][:5]
    table = summary_markdown(DataManifest({}, [_entry(name, p) for p in paths]))
    assert f"| {name} (train only) |" in table
    assert "| train | 5 | 0 | 0 |" in table and "| val | 0 | 0 | 0 |" in table

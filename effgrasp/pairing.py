"""Input pairing of `effgrasp-predict`'s folder / glob mode: which files are RGB, which depth, which go together.

``rgb`` and/or ``depth`` is a directory (its files, not recursive) or a glob pattern (``*``, ``?``, ``[``;
``**`` recursive). `pair_inputs` returns ``(output stem, rgb file or None, depth file or None)`` per frame,
sorted by pairing key; `split_role` gives one file's role and key. Bad input is one-line `InputError`.

Pairing rule:

- RGB files: ``.png``/``.jpg``/``.jpeg``; depth files: ``.tiff``/``.tif``/``.npy``, or a ``.png`` whose
  name ends in a depth tag. When ``rgb`` and ``depth`` name the same folder or pattern, a file's role comes
  from its name; otherwise every image file ``depth`` matches is a depth image. Files named
  ``*_mask``, ``*_grasps`` and ``*_maps`` are ignored.
- The pairing key of a file is its name without extension and without one role tag at its end
  (case-insensitive): RGB tags ``_rgb -rgb _color _colour _image``, depth tags ``_perfect_depth
  _stereo_depth _depth -depth``; Cornell's ``pcdNNNNr`` / ``pcdNNNNd`` pair on ``pcdNNNN``. An RGB file and a
  depth file pair when their keys are equal; each RGB file needs exactly one depth partner (when depth is
  given), and two files of one role with the same key are refused (pick one with a glob, e.g.
  ``depth='scenes/*/*_perfect_depth.tiff'``). Outputs are named after the RGB file (the depth file without RGB).
"""

from __future__ import annotations

import glob
import re
from pathlib import Path

from effgrasp.errors import InputError

RGB_SUFFIXES = (".png", ".jpg", ".jpeg")
DEPTH_SUFFIXES = (".tiff", ".tif", ".npy")
RGB_TAGS = ("_rgb", "-rgb", "_color", "_colour", "_image")
DEPTH_TAGS = ("_perfect_depth", "_stereo_depth", "_depth", "-depth")
IGNORED_TAGS = ("_mask", "_grasps", "_maps")
CORNELL_NAME = re.compile(r"^(pcd\d+)([rd])$", re.IGNORECASE)


def is_pattern(value: str) -> bool:
    """True when ``value`` is a glob pattern (holds ``*``, ``?`` or ``[``)."""
    return any(ch in value for ch in "*?[")


def is_many(value: str | None) -> bool:
    """True when ``value`` names several images: a directory or a glob pattern."""
    return bool(value) and (is_pattern(str(value)) or Path(str(value)).is_dir())


def list_files(source: str) -> list[Path]:
    """The files a directory holds (not recursive) or a glob pattern matches (``**`` recursive), sorted."""
    if is_pattern(source):
        found = [Path(p) for p in glob.glob(source, recursive=True)]
    else:
        found = list(Path(source).iterdir())
    return sorted(p for p in found if p.is_file())


def split_role(path: Path) -> tuple[str | None, str]:
    """``(role, key)`` of an image file by its name: role ``"rgb"``, ``"depth"`` or None (not an input)."""
    stem, suffix = path.stem, path.suffix.lower()
    lower = stem.lower()
    if suffix not in RGB_SUFFIXES + DEPTH_SUFFIXES or lower.endswith(IGNORED_TAGS):
        return None, stem
    cornell = CORNELL_NAME.match(stem)
    if cornell:
        return ("rgb" if cornell.group(2).lower() == "r" else "depth"), cornell.group(1)
    for tag in DEPTH_TAGS:
        if lower.endswith(tag):
            return "depth", stem[:-len(tag)]
    if suffix in DEPTH_SUFFIXES:
        return "depth", stem
    for tag in RGB_TAGS:
        if lower.endswith(tag):
            return "rgb", stem[:-len(tag)]
    return "rgb", stem


def pair_inputs(rgb: str | None, depth: str | None) -> list[tuple[str, Path | None, Path | None]]:
    """``(output stem, rgb file or None, depth file or None)`` for a folder / glob input (the rule: module doc)."""
    same = bool(rgb) and bool(depth) and str(rgb) == str(depth)
    by_role: dict[str, dict[str, Path]] = {"rgb": {}, "depth": {}}
    for role, source in (("rgb", rgb), ("depth", depth)):
        if not source:
            continue
        if not is_many(str(source)):
            raise InputError(f"{source}: give both rgb and depth as folders or globs, or both as files")
        for path in list_files(str(source)):
            found, key = split_role(path)
            if found is None or (role == "rgb" and found != "rgb") or (same and found != role):
                continue
            if key in by_role[role]:
                raise InputError(f"{path}: pairs like {by_role[role][key]} (key {key!r}); "
                                 f"select one {role} file per image with a glob")
            by_role[role][key] = path
    rgbs, depths = by_role["rgb"], by_role["depth"]
    if rgb and not rgbs:
        raise InputError(f"{rgb}: no RGB image (.png/.jpg) found")
    if depth and not depths:
        raise InputError(f"{depth}: no depth image (.tiff/.npy or *_depth.png) found")
    if rgb and depth:
        unpaired = sorted(set(rgbs) - set(depths))
        if unpaired:
            raise InputError(f"{rgbs[unpaired[0]]}: no depth file pairs with it (key {unpaired[0]!r}; "
                             f"{len(unpaired)} RGB files unpaired); see the pairing rule in `effgrasp.pairing`'s doc")
        keys = sorted(rgbs)
        return [(rgbs[key].stem, rgbs[key], depths[key]) for key in keys]
    if rgb:
        return [(path.stem, path, None) for _, path in sorted(rgbs.items())]
    return [(path.stem, None, path) for _, path in sorted(depths.items())]

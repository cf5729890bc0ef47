"""Imported metadata is untrusted input: paths confined to the source folder, templates filled by our formatter.

A foreign dataset names its own files (LeRobot's `data_path`/`video_path` templates and episode
rows, a folder of HDF5 episodes). Every such path must resolve inside the folder the user gave
(`inside`: no absolute path, no `..`, no symlink leading out), every number read from the metadata
must be a plain integer in [0, MAX_INDEX] (`index`), and a template is filled by `fill`, which
knows only LeRobot's documented fields (v2.x: episode_chunk, episode_index; v3.x: chunk_index,
file_index; both: video_key) with an optional integer format spec such as `:03d`: no attribute
access, indexing, conversion flag or other name is evaluated (str.format would evaluate them).
"""
from __future__ import annotations

import math
import re
import string
from pathlib import Path, PurePosixPath, PureWindowsPath

MAX_INDEX = 10**9  # episode, chunk and file numbers, frame counts: far above any real dataset
INT_FIELDS = ("episode_chunk", "episode_index", "chunk_index", "file_index")
STR_FIELDS = ("video_key",)  # only in video_path
INT_SPEC = re.compile(r"0?[1-9]?\d?d?")  # '', 'd', '03d', '06', '6d': zero-padded width, at most 99


def inside(root, rel, what: str) -> Path:
    """The resolved path of `rel` (a relative POSIX path from imported metadata), refused unless inside `root`."""
    if not isinstance(rel, str) or not rel or "\x00" in rel:
        raise ValueError(f"{what} {rel!r}: expected a relative path inside {root}")
    parts = PurePosixPath(rel).parts
    if PurePosixPath(rel).is_absolute() or PureWindowsPath(rel).anchor or ".." in parts or "\\" in rel:
        raise ValueError(f"{what} {rel!r}: only relative paths inside {root} are read (no absolute path, "
                         "no '..', no backslash)")
    base = Path(root).resolve()
    path = (base / rel).resolve()  # follows every symlink on the way
    if not path.is_relative_to(base):
        raise ValueError(f"{what} {rel!r} resolves to {path}, outside {base} (a symlink leading out); "
                         "only files inside the dataset folder are read")
    return path


def confined(root, path: Path, what: str) -> Path:
    """`path` (found by listing `root`) resolved, refused if a symlink leads it out of `root`."""
    return inside(root, Path(path).relative_to(root).as_posix(), what)


def index(value, name: str, where, lo: int = 0) -> int:
    """`value` as an int in [lo, MAX_INDEX], or one line naming it (bools, floats, huge numbers refused)."""
    if isinstance(value, bool) or not isinstance(value, int) and not (hasattr(value, "dtype") and value.dtype.kind in "iu"):
        raise ValueError(f"{where}: {name} {value!r} is not an integer (expected one in [{lo}, {MAX_INDEX}])")
    if not lo <= int(value) <= MAX_INDEX:
        raise ValueError(f"{where}: {name} {int(value)} is outside [{lo}, {MAX_INDEX}]")
    return int(value)


def seconds(value, name: str, where) -> float:
    """A timestamp from imported metadata: a finite number >= 0, or one line naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, float)) and not hasattr(value, "dtype"):
        raise ValueError(f"{where}: {name} {value!r} is not a number (expected seconds >= 0)")
    if not (math.isfinite(float(value)) and 0 <= float(value) <= MAX_INDEX):
        raise ValueError(f"{where}: {name} {float(value)!r} is not a finite time in [0, {MAX_INDEX}] s")
    return float(value)


def fill(template, values: dict, where) -> str:
    """`template` with its {field[:spec]} replaced by `values`, accepting only the documented fields."""
    allowed = [k for k in INT_FIELDS + STR_FIELDS if k in values]
    rule = f"fields {{{'}, {'.join(allowed)}}} with an optional integer format like :03d"
    if not isinstance(template, str):
        raise ValueError(f"{where}: path template {template!r} is not a string (allowed: {rule})")
    try:
        pieces = list(string.Formatter().parse(template))
    except ValueError as e:
        raise ValueError(f"{where}: path template {template!r} is malformed ({e}); allowed: {rule}") from None
    out = []
    for literal, field, spec, conversion in pieces:
        out.append(literal)
        if field is None:
            continue
        if field not in allowed or conversion is not None:
            shown = "{" + field + ("!" + conversion if conversion else "") + (":" + spec if spec else "") + "}"
            raise ValueError(f"{where}: path template {template!r} uses {shown}; allowed: {rule} (nothing else)")
        if field in STR_FIELDS:
            if spec:
                raise ValueError(f"{where}: path template {template!r}: {{{field}:{spec}}} takes no format spec")
            out.append(str(values[field]))
            continue
        if not INT_SPEC.fullmatch(spec):
            raise ValueError(f"{where}: path template {template!r}: {{{field}:{spec}}}; allowed: {rule}")
        out.append(format(index(values[field], field, where), spec or "d"))
    return "".join(out)

"""Atomic writes of results: JSON and CSV (temp file in the same folder, then rename)."""
from __future__ import annotations

import csv
import json
import os
import tempfile
from pathlib import Path


def atomic_write(path: str | os.PathLike, write, binary: bool = False) -> Path:
    """Call write(file) on a temp file next to path, fsync, then rename it over path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "wb" if binary else "w", **({} if binary else {"newline": ""})) as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    return path


def write_json(path, obj) -> Path:
    """Write obj as indented JSON, atomically."""
    return atomic_write(path, lambda f: json.dump(obj, f, indent=2, default=_default))


def write_csv(path, rows: list[dict]) -> Path:
    """Write a list of flat dicts as CSV (header from the first row), atomically."""
    def write(f):
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return atomic_write(path, write)


def _default(x):
    """JSON for numpy scalars/arrays and dataclasses."""
    import dataclasses
    import numpy as np
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    if dataclasses.is_dataclass(x):
        return dataclasses.asdict(x)
    return str(x)

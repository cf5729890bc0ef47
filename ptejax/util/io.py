"""Atomic writes of results (JSON, CSV, figures: temp file in the same folder, then rename) and their statistics."""
from __future__ import annotations

import csv
import glob
import json
import math
import os
import secrets
from pathlib import Path


def atomic_write(path: str | os.PathLike, write, binary: bool = False) -> Path:
    """Call write(file) on a temp file next to path, fsync, then rename it over path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = _create_tmp(path)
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


def _create_tmp(path: Path) -> tuple[int, str]:
    """A new temp file `.<name>.<random>.tmp` beside path, opened with mode 0666 less the umask (mkstemp's is 0600)."""
    while True:
        tmp = str(path.parent / f".{path.name}.{secrets.token_hex(6)}.tmp")
        try:
            return os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_EXCL | getattr(os, "O_BINARY", 0), 0o666), tmp
        except FileExistsError:
            continue


def remove_stale_tmp(path) -> list[Path]:
    """Delete the temp files an interrupted atomic_write of `path` left behind (a SIGKILL skips cleanup)."""
    path = Path(path)
    stale = sorted(path.parent.glob(f".{glob.escape(path.name)}.*.tmp")) if path.parent.is_dir() else []
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale


def write_json(path, obj) -> Path:
    """Write obj as indented, strict JSON (NaN and inf become null), atomically."""
    clean = strict(json.loads(json.dumps(obj, default=_default)))
    return atomic_write(path, lambda f: json.dump(clean, f, indent=2, allow_nan=False))


def strict(obj):
    """obj with every non-finite float replaced by None, so strict JSON parsers accept it."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: strict(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [strict(v) for v in obj]
    return obj


def write_csv(path, rows: list[dict]) -> Path:
    """Write a list of flat dicts as CSV (header from the first row), atomically."""
    def write(f):
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)
    return atomic_write(path, write)


def save_figure(fig, path, dpi: int = 120) -> Path:
    """Save a matplotlib figure atomically (the format follows path's suffix)."""
    path = Path(path)
    return atomic_write(path, lambda f: fig.savefig(f, dpi=dpi, format=path.suffix.lstrip(".") or "png"),
                        binary=True)


def wilson(k: int, n: int, z: float = 1.96) -> tuple[float, float]:
    """95 % Wilson score interval of a success rate k / n."""
    if n == 0:
        return 0.0, 1.0
    p = k / n
    c = (p + z * z / (2 * n)) / (1 + z * z / n)
    h = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    return max(0.0, c - h), min(1.0, c + h)


def binomial_p(k: int, n: int, p: float = 0.5) -> float:
    """Exact two-sided binomial test: the chance of an outcome no likelier than k of n under rate p."""
    if not 0 <= k <= n or not 0 < p < 1:
        raise ValueError(f"binomial_p: need 0 <= k <= n and 0 < p < 1, got k={k}, n={n}, p={p}")
    pmf = [math.comb(n, i) * p ** i * (1 - p) ** (n - i) for i in range(n + 1)]
    return min(1.0, sum(q for q in pmf if q <= pmf[k] * (1 + 1e-9)))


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

"""Atomic output folders, and imported episodes written as a ptejax dataset.

An export or import builds its whole output in a hidden temporary folder beside the destination
and renames it into place only when complete, so a crash, an error or Ctrl-C mid-way never leaves
a folder that looks like a finished dataset (the temporary one is removed).
"""
from __future__ import annotations

import contextlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ptejax.data import datasets

SHARD_EPISODES = 64  # imported episodes per shard (one DatasetWriter.add each)


@contextlib.contextmanager
def staged(dest):
    """Yield a temporary folder that becomes `dest` on success and vanishes on any exception."""
    dest = Path(dest)
    if dest.exists():
        raise FileExistsError(f"{dest} exists: will not write over it")
    dest.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=dest.parent, prefix=f".{dest.name}.partial-"))
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o777 & ~umask)  # as mkdir would make it (mkdtemp's is private)
    try:
        yield tmp
        os.rename(tmp, dest)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise


def pad_episodes(episodes: list[dict]) -> tuple[dict, np.ndarray]:
    """[{key: (T_e, ...)}] -> ({key: (B, T_max, ...)} repeating each episode's last step, lengths (B,))."""
    lengths = np.array([len(e["pose"]) for e in episodes], np.int64)
    t_max = int(lengths.max())
    out = {}
    for k in episodes[0]:
        out[k] = np.stack([np.concatenate([e[k], np.repeat(e[k][-1:], t_max - len(e[k]), 0)]) for e in episodes])
    return out, lengths


def check_finite(arrays: dict, e: int) -> None:
    """Refuse an imported episode with NaN or inf in its numbers (they would poison the normalisation)."""
    for k, x in arrays.items():
        if x.dtype.kind == "f" and not np.isfinite(x).all():
            raise ValueError(f"imported episode {e}: {k!r} has {int((~np.isfinite(x)).sum())} non-finite values; "
                             "only finite numbers import")


def write_dataset(dest, config: dict, episodes, total: int | None = None, progress: bool = False) -> dict:
    """Write an iterable of (arrays {key: (T, ...)}, seed) episodes as a ptejax dataset, atomically."""
    with staged(dest) as tmp:
        writer = datasets.DatasetWriter(tmp, config)
        batch, seeds = [], []
        for e, (arrays, seed) in enumerate(tqdm(episodes, total=total, desc="import", unit="episode",
                                                disable=not progress)):
            check_finite(arrays, e)
            batch.append(arrays)
            seeds.append(seed)
            if len(batch) == SHARD_EPISODES:
                writer.add(*pad_episodes(batch), seeds)
                batch, seeds = [], []
        if batch:
            writer.add(*pad_episodes(batch), seeds)
        return writer.close()

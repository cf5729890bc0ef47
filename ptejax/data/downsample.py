"""Faster demonstrations by dropping frames: uniform (x2, x3) and entropy-guided (after DemoSpeedup).

Frames s_0 < s_1 < ... of an episode of T steps are kept, s_{i+1} = s_i + rate[s_i] (uniform: every
r-th frame). The observations (pose, state, images, qpos) are those of the kept frames.

The relabel. An action here is an ABSOLUTE pose target: the demonstrator's action a_t at frame t is
the pose it commands for the control period t -> t+1. In the faster episode one control period
spans the original periods s_i .. s_{i+1} - 1, so the target at kept frame i is the command that
ends that span, a'_i = a_{s_{i+1} - 1} (uniform: a_{r i + r - 1}), the last frame's a_{T-1} at the
end. Keeping a_{s_i} (the action "of" the kept frame) would be wrong: it is where the demonstrator
went in ONE original period, so the policy would learn to command 1/r of the motion per step while
its observations advance r steps per step; with absolute targets the span's last command is the
pose the faster robot must reach by the next kept observation. Grip commands are absolute targets
too and relabel the same way (a grip change inside a span lands at that span's kept frame).

With `starts` (e.g. 0..r-1) each demonstration gives one faster episode per start frame, so a
x r dataset keeps as many frames as the original (and never mixes two phases in one episode).
"""
from __future__ import annotations

import numpy as np

from ptejax.data import datasets

OBS_KEYS = ("pose", "state", "images", "qpos")


def kept(rates: np.ndarray, start: int = 0) -> np.ndarray:
    """Frames kept from an episode whose per-frame rates (T,) ints >= 1 are given: s_{i+1} = s_i + rates[s_i]."""
    rates = np.asarray(rates)
    if rates.ndim != 1 or not len(rates) or rates.min() < 1:
        raise ValueError(f"rates {rates.tolist()[:8]}...: need a non-empty (T,) array of ints >= 1")
    if not 0 <= start < len(rates):
        raise ValueError(f"start {start}: allowed [0, {len(rates)}) (the episode's frames)")
    out, s = [], start
    while s < len(rates):
        out.append(s)
        s += int(rates[s])
    return np.asarray(out, np.int64)


def relabel_index(rates: np.ndarray, frames: np.ndarray) -> np.ndarray:
    """Original frame whose action becomes each kept frame's: s_i + rate[s_i] - 1, at most T - 1."""
    return np.minimum(frames + np.asarray(rates)[frames] - 1, len(rates) - 1)


def episode(arrays: dict, rates: np.ndarray, start: int = 0) -> dict:
    """One episode's arrays {key: (T, ...)} -> the faster episode {key: (T', ...)} (see the module doc)."""
    frames = kept(rates, start)
    out = {k: v[frames] for k, v in arrays.items() if k in OBS_KEYS}
    out["action"] = arrays["action"][relabel_index(rates, frames)]
    return out


def uniform_rates(length: int, r: int) -> np.ndarray:
    """Every r-th frame: rates (T,) all r."""
    if int(r) < 1:
        raise ValueError(f"rate r={r}: must be an int >= 1")
    return np.full(length, int(r), np.int64)


def mask_rates(precise_mask: np.ndarray, precise: int, casual: int) -> np.ndarray:
    """DemoSpeedup's rule: precise frames (low entropy, ptejax.studies.entropy.precise) at rate `precise`, the rest `casual`."""
    if int(precise) < 1 or int(casual) < 1:
        raise ValueError(f"rates precise={precise}, casual={casual}: must be ints >= 1")
    return np.where(np.asarray(precise_mask, bool), int(precise), int(casual)).astype(np.int64)


def episodes_of(ds: datasets.Dataset):
    """(arrays {key: (T, ...)}, seed) of each episode of a loaded dataset."""
    for s, n, seed in zip(ds.starts, ds.lengths, ds.seeds):
        yield {k: v[s:s + n] for k, v in ds.arrays.items()}, int(seed)


def transform(ds: datasets.Dataset, rates_of, starts=(0,)) -> tuple[dict, np.ndarray, np.ndarray]:
    """The faster dataset as padded episodes: ({key: (E', T', ...)}, lengths (E',), seeds (E',)).

    rates_of(i, arrays) -> (T,) rates of episode i; each episode gives one faster episode per start
    in `starts` that lies inside it.
    """
    eps, seeds = [], []
    for i, (arrays, seed) in enumerate(episodes_of(ds)):
        rates = rates_of(i, arrays)
        for st in starts:
            if st < len(rates):
                eps.append(episode(arrays, rates, st))
                seeds.append(seed)
    lengths = np.array([len(e["action"]) for e in eps], np.int64)
    t_max = int(lengths.max())
    pad = lambda x: np.concatenate([x, np.repeat(x[-1:], t_max - len(x), axis=0)])
    padded = {k: np.stack([pad(e[k]) for e in eps]) for k in eps[0]}
    return padded, lengths, np.asarray(seeds, np.int64)


def write(out_dir, padded: dict, lengths, seeds, config: dict, batch: int = 256) -> dict:
    """Write a transformed dataset (ptejax.data.datasets format, shards of `batch` episodes); returns the manifest."""
    writer = datasets.DatasetWriter(out_dir, config)
    for i in range(0, len(lengths), batch):
        part = slice(i, i + batch)
        n = int(np.max(lengths[part]))
        writer.add({k: v[part, :n] for k, v in padded.items()}, lengths[part], seeds[part])
    return writer.close()

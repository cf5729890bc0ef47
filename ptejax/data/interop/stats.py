"""Feature statistics as LeRobot records them: min/max/mean/std/count, images per channel in [0, 1].

Computed per episode (meta/episodes' stats/<key>/<stat> columns) and aggregated over episodes
(meta/stats.json) with count weights and the parallel variance formula, as LeRobot's
aggregate_stats does; image stats have shape (3, 1, 1) and count frames, not pixels.
"""
from __future__ import annotations

import numpy as np


def vector_stats(x: np.ndarray) -> dict:
    """min/max/mean/std/count over the frames (n, D) of one feature."""
    x = x.astype(np.float64)
    return {"min": x.min(0), "max": x.max(0), "mean": x.mean(0), "std": x.std(0), "count": np.array([len(x)])}


def image_stats(frames: np.ndarray, block: int = 16) -> dict:
    """Per-channel stats of uint8 frames (n, H, W, 3), in [0, 1], shaped (3, 1, 1) as LeRobot's."""
    parts = [vector_stats(frames[i:i + block].reshape(-1, 3) / 255.0) for i in range(0, len(frames), block)]
    s = aggregate_stats(parts)  # block by block: bounded memory at any resolution
    return {k: v.reshape(3, 1, 1) for k, v in s.items() if k != "count"} | {"count": np.array([len(frames)])}


def aggregate_stats(parts: list[dict]) -> dict:
    """Stats of the union of disjoint parts (count-weighted means, parallel variance formula)."""
    n = np.array([p["count"][0] for p in parts], np.float64)
    w = (n / n.sum()).reshape((-1,) + (1,) * parts[0]["mean"].ndim)
    mean = (w * np.stack([p["mean"] for p in parts])).sum(0)
    var = (w * (np.stack([p["std"] for p in parts]) ** 2 + (np.stack([p["mean"] for p in parts]) - mean) ** 2)).sum(0)
    return {"min": np.min([p["min"] for p in parts], 0), "max": np.max([p["max"] for p in parts], 0),
            "mean": mean, "std": np.sqrt(var), "count": np.array([int(n.sum())])}


def to_lists(stats: dict) -> dict:
    """{feature: {stat: array}} -> nested lists for JSON/parquet."""
    return {k: {s: np.asarray(v).tolist() for s, v in st.items()} for k, st in stats.items()}

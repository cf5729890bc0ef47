"""Outcome agreement: do the same episodes end the same way in two runs (another batch, device or flag)?

An episode is keyed by (variant, f, episode index): its reset comes from keys.episode("eval", seed,
index) whatever the batch, so two runs of one seed hold the same resets on their common indices, and
any disagreement is the run's doing (batch-dependent reductions, non-deterministic GPU kernels, float
noise the contacts amplify), not the episode's.
"""
from __future__ import annotations

import numpy as np


def by_episode(rows: list[dict]) -> dict:
    """{(variant, f, episode): success} of episodes.csv rows (strings or values)."""
    truth = lambda v: v if isinstance(v, (bool, np.bool_)) else str(v) == "True"
    return {(r["variant"], int(r["f"]), int(r["episode"])): truth(r["success"]) for r in rows}


def agreement(rows_a: list[dict], rows_b: list[dict]) -> dict:
    """Agreement of two runs over their common episodes: counts, the fraction agreeing, each run's successes."""
    a, b = by_episode(rows_a), by_episode(rows_b)
    common = sorted(set(a) & set(b))
    if not common:
        raise ValueError("the two runs share no (variant, f, episode): expected runs of the same seed and f")
    same = sum(a[k] == b[k] for k in common)
    return {"episodes": len(common), "agree": same, "agree_frac": same / len(common),
            "success_a": sum(a[k] for k in common), "success_b": sum(b[k] for k in common),
            "only_a": sum(a[k] and not b[k] for k in common), "only_b": sum(b[k] and not a[k] for k in common)}


def success_times(rows: list[dict], f: str) -> dict:
    """{episode: success time, inf where it failed} of the episodes.csv rows whose f column is `f` ("expert":
    four_block.py's demonstrator rows)."""
    return {int(r["episode"]): float(r["success_time"]) if str(r["success"]) == "True" else np.inf
            for r in rows if str(r["f"]) == f}


def paired_speedup(ref: dict, row: dict) -> dict:
    """A row's times against a reference's (success_times of the same seed) over the episodes both succeed:
    the row's success, their count, each mean time over them and the ratio ref / row (> 1: the row is faster)."""
    if not ref or not row:
        raise ValueError(f"no episodes to pair ({len(ref)} in the reference, {len(row)} in the row)")
    both = sorted(e for e in ref.keys() & row.keys() if np.isfinite(ref[e]) and np.isfinite(row[e]))
    t_ref = float(np.mean([ref[e] for e in both])) if both else float("nan")
    t_row = float(np.mean([row[e] for e in both])) if both else float("nan")
    return {"episodes": len(row), "success": float(np.isfinite(list(row.values())).mean()),
            "both_succeed": len(both), "ref_time_s": t_ref, "row_time_s": t_row,
            "speedup": t_ref / t_row if both else float("nan")}

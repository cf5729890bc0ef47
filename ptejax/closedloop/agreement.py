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

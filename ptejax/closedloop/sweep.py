"""The f-sweep's bookkeeping: the lane layout of (variant, f, episode), episode keys, padding, tables.

A sweep is ONE call of rollout.policy_episodes over a flat batch of lanes. Episode e has key
keys.episode("eval", seed, e) (ptejax/util/keys.py) and (for condition "all") condition e % 4 in every variant and f, so
the settings are compared on the same episodes (paired). `table` turns the per-episode results
into the paper's Table 1 rows: the time of SUCCESSFUL episodes, success and `placed` with 95 %
Wilson intervals, the speed-up over the first f, and the failure kinds by name.
"""
from __future__ import annotations

import sys

import jax
import numpy as np

from ptejax.util import distributed, io, keys
from ptejax.sim import env
from ptejax.pte import executor

VARIANTS = ("pte", "grip_now")  # grip_now (extension): the grippers follow the f = 0 ensemble, the poses f ahead


PURPOSES = ("eval", "select")  # evaluation tables, or choosing among candidates (rounds, checkpoints)


def episode_keys(seed: int, episodes, purpose: str = "eval") -> jax.Array:
    """(E, 2) keys: episode e gets keys.episode(purpose, seed, e), in every sweep, video and table."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose {purpose!r}: allowed {list(PURPOSES)}")
    return keys.episodes(purpose, seed, episodes)


def conditions(episodes: np.ndarray, condition: str) -> np.ndarray:
    """Per-lane condition index: e % 4 for "all", else the named condition for every lane."""
    if condition == "all":
        return np.asarray(episodes) % len(env.CONDITIONS)
    if condition not in env.CONDITIONS:
        raise ValueError(f"condition {condition!r}: allowed {list(env.CONDITIONS) + ['all']}")
    return np.full(len(episodes), env.CONDITIONS.index(condition))


def validate(fs, m: float, episodes: int, chunk: int) -> None:
    """Refuse sweep settings that would give no meaningful result, naming the value and what is allowed."""
    if not np.isfinite(m):
        raise ValueError(f"m = {m}: the ensemble weight slope must be a finite number (paper: 0.05)")
    if episodes < 1:
        raise ValueError(f"episodes = {episodes}: must be at least 1")
    bad = [f for f in fs if not 0 <= f < chunk]
    if bad or not len(fs):
        raise ValueError(f"f = {bad or list(fs)}: allowed integers in [0, {chunk}) (the policy's chunk length)")


def layout(variants, fs, episodes: int, n_devices: int | None = None) -> dict:
    """Host arrays of the flat lane batch, variant-major then f then episode, padded to the devices.

    Returns {"variant", "f", "episode"} (B + pad,) and "n" (the real lanes; the pad repeats f[0]).
    """
    for v in variants:
        if v not in VARIANTS:
            raise ValueError(f"variant {v!r}: allowed {list(VARIANTS)}")
    if episodes < 1 or not len(fs):
        raise ValueError(f"episodes={episodes}, f={list(fs)}: need at least one episode and one f")
    n = len(variants) * len(fs) * episodes
    pad = distributed.pad_to_devices(n, n_devices)  # lanes that only fill the last device
    var = np.repeat([VARIANTS.index(v) for v in variants], len(fs) * episodes)
    f = np.tile(np.repeat(np.asarray(fs, int), episodes), len(variants))
    ep = np.tile(np.arange(episodes), len(fs) * len(variants))
    return {"variant": np.concatenate([var, np.zeros(pad, int)]), "f": np.concatenate([f, np.full(pad, fs[0])]),
            "episode": np.concatenate([ep, np.arange(pad) % episodes]), "n": n}


def lanes(lay: dict, m: float) -> executor.Lane:
    """The executor lanes of a layout: grip_now lanes take their grip offset 0."""
    grip = np.where(lay["variant"] == VARIANTS.index("grip_now"), 0, lay["f"])
    return executor.lanes(np.stack([lay["f"], grip], axis=1), np.full(len(lay["f"]), m, np.float32))


def _mean_std(t: np.ndarray) -> tuple:
    return (float(t.mean()), float(t.std())) if len(t) else (None, None)


def table(out: dict, fs, variant: str = "pte") -> list[dict]:
    """Per-f rows of one variant. Times are over successful episodes only (None where none succeeded)."""
    rows = []
    for f in fs:
        sel = (out["f"] == f) & (out["variant"] == VARIANTS.index(variant))
        n, ok = int(sel.sum()), out["success"][sel]
        t_mean, t_std = _mean_std(out["success_time"][sel][ok])
        lo, hi = io.wilson(int(ok.sum()), n)
        row = {"variant": variant, "f": int(f), "episodes": n, "successes": int(ok.sum()),
               "time_mean_s": t_mean, "time_std_s": t_std,
               "success": float(ok.mean()) if n else None, "success_lo": lo, "success_hi": hi}
        if "placed" in out:
            pl = out["placed"][sel]
            plo, phi = io.wilson(int(pl.sum()), n)
            row |= {"placed": float(pl.mean()) if n else None, "placed_lo": plo, "placed_hi": phi}
        row |= {f"fail_{k}": int((out["failure"][sel] == i).sum()) for i, k in enumerate(env.FAILURES) if i}
        row |= {"bad_action": bad_action_lanes(out, sel), "ensemble_not_ok": int((~out["ensemble_ok"][sel]).sum())}
        rows.append(row)
    base = rows[0]["time_mean_s"]
    for r in rows:
        r["speedup"] = base / r["time_mean_s"] if base and r["time_mean_s"] else None
    return rows


def bad_action_lanes(out: dict, sel=None) -> int:
    """Lanes (of the selection) whose policy emitted a non-finite action (env.State.bad_action): a failed run, not a result."""
    bad = np.asarray(out["bad_action"], bool)
    return int((bad if sel is None else bad[sel]).sum())


def bad_action_error(rows: list[dict]) -> str | None:
    """One line saying how many lanes emitted non-finite actions, at which f; None if no row's did."""
    bad = [r for r in rows if r.get("bad_action")]
    if not bad:
        return None
    where = ", ".join(f"{r['variant'] + ' ' if 'variant' in r else ''}f={r['f']}: {r['bad_action']} of {r['episodes']}"
                      for r in bad)
    return (f"{sum(r['bad_action'] for r in bad)} lane(s) emitted non-finite actions ({where}): the policy failed "
            "there, so these rows are no result (--allow-bad-actions to carry on)")


def bad_action_exit(rows: list[dict], allow: bool, prog: str) -> int:
    """A command's exit status for its rows: 3 (and the error line on stderr) if a lane emitted non-finite
    actions, 0 otherwise; with allow, the same line as a warning and 0."""
    if (bad := bad_action_error(rows)) is None:
        return 0
    print(f"{prog}: {'warning' if allow else 'error'}: {bad}", file=sys.stderr)
    return 0 if allow else 3


def episode_rows(out: dict) -> list[dict]:
    """One CSV row per lane: variant, f, episode, condition, outcome, failure name and the validity flags."""
    rows = []
    for i in range(len(out["f"])):
        t = float(out["success_time"][i])
        rows.append({"variant": VARIANTS[int(out["variant"][i])], "f": int(out["f"][i]),
                     "episode": int(out["episode"][i]), "condition": env.CONDITIONS[int(out["condition"][i])],
                     "success": bool(out["success"][i]), "placed": bool(out["placed"][i]) if "placed" in out else None,
                     "time_s": t if np.isfinite(t) else None, "failure": env.FAILURES[int(out["failure"][i])],
                     "bad_action": bool(out["bad_action"][i]), "ensemble_ok": bool(out["ensemble_ok"][i])})
    return rows


def fmt(x, spec: str, none: str = "-") -> str:
    """Format a number, or `none` for a missing one (no 'nan' in tables)."""
    return none if x is None else format(x, spec)

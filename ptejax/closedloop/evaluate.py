"""Closed-loop evaluation of a policy's parameters: success over the four conditions, one jitted rollout.

Used during training to pick checkpoints by what matters (success), not by the L1 loss. Every call
with the same seed runs the same episodes (keys.episode("select", seed, i), condition i % 4), so
successive evaluations of a run are paired comparisons; selection episodes are never evaluation ones.
`check_policy` refuses, before any simulation, a policy trained on the evaluation resets of a seed.
"""
from __future__ import annotations

import numpy as np

from ptejax.util import checkpoint, io, keys
from ptejax.sim import env
from ptejax.pte import executor
from ptejax.policies import act_policy, saved
from ptejax.closedloop import rollout, sweep


def closed_loop(world, spec, params, norm, episodes: int, seed: int, steps: int, f: int = 0, m: float = 0.05) -> dict:
    """Run `episodes` (a multiple of 4) episodes at offset f; success rate, its Wilson interval, per condition.

    Returns {"episodes", "successes", "success", "success_lo", "success_hi", "success_time_s" (mean
    of the successful episodes, NaN if none), "success_<condition>" for each condition}.
    """
    if episodes < 4 or episodes % 4:
        raise ValueError(f"episodes={episodes}: expected a positive multiple of 4 (the four conditions in equal shares)")
    ids = np.arange(episodes)
    conds = sweep.conditions(ids, "all")
    out = rollout.policy_episodes(world, spec, params, norm, keys.episodes("select", seed, ids), conds,
                                  executor.lanes(np.full(episodes, f), m), steps)
    ok = np.asarray(out["success"]).astype(bool)
    times = np.asarray(out["success_time"])[ok]
    lo, hi = io.wilson(int(ok.sum()), episodes)
    res = {"episodes": episodes, "successes": int(ok.sum()), "success": float(ok.mean()),
           "success_lo": lo, "success_hi": hi, "success_time_s": float(times.mean()) if ok.any() else float("nan")}
    for c, name in enumerate(env.CONDITIONS):
        res[f"success_{name}"] = float(ok[conds == c].mean())
    return res


def make_eval_fn(task: str, act_cfg, episodes: int, seed: int = 0, max_seconds: float | None = None):
    """An eval_fn for train.fit: eval_fn(params, cfg, norm, step) -> closed_loop(...) at f = 0.

    The env is built once; the rollout compiles on the first call and is reused (same shapes).
    """
    ecfg = env.EnvConfig(task=task, **act_cfg.env_images, max_seconds=max_seconds)
    if act_cfg.use_state and act_cfg.state_dim != ecfg.state_dim:
        raise ValueError(f"the model reads a state of {act_cfg.state_dim} numbers; task {task!r} gives {ecfg.state_dim}")
    world = env.make(ecfg)
    spec = act_policy.ACTPolicy(act_cfg)

    def eval_fn(params, cfg, norm, step):
        if cfg != act_cfg:
            raise ValueError(f"eval_fn was built for another model config than the one at step {step}")
        return closed_loop(world, spec, params, norm, episodes, seed, world.cfg.max_steps)

    return eval_fn


def training_resets(meta: dict) -> list[dict]:
    """The key records (keys.record) of what a saved policy was trained on: its dataset's and, for a composed
    camera policy, its estimator's; an UNKNOWN record for each part saved before key namespaces."""
    out = keys.recorded(meta.get("data", {}).get("config"))
    if "composed" in meta:
        out += keys.recorded(meta["composed"].get("estimator_report", {}))
    return out


def check_policy(path, seed: int, warn=None) -> None:
    """Refuse (ValueError) to evaluate the policy at `path` on `seed` if it was trained on that seed's
    evaluation resets; one warning line if it does not record what it was trained on (no simulation)."""
    file = saved.resolve(path)
    keys.check_disjoint(training_resets(checkpoint.read(file)[1]), seed, where=str(path), warn=warn)

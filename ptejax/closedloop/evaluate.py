"""Closed-loop evaluation of a policy's parameters: success over the four conditions, one jitted rollout.

Used during training to pick checkpoints by what matters (success), not by the L1 loss. Every call
with the same seed runs the same episodes (keys fold_in(PRNGKey(seed), i), condition i % 4), so
successive evaluations of a run are paired comparisons.
"""
from __future__ import annotations

import numpy as np

from ptejax.util import io
from ptejax.sim import env
from ptejax.pte import executor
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
    out = rollout.policy_episodes(world, spec, params, norm, sweep.episode_keys(seed, ids), conds,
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
    spec = rollout.PolicySpec(act_cfg=act_cfg)

    def eval_fn(params, cfg, norm, step):
        if cfg != act_cfg:
            raise ValueError(f"eval_fn was built for another model config than the one at step {step}")
        return closed_loop(world, spec, params, norm, episodes, seed, world.cfg.max_steps)

    return eval_fn

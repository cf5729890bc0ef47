"""Demonstrator success per task and condition, in one vmapped rollout per task.

    python experiments/eval_expert.py --episodes 256 --tasks single four --out runs/expert
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax import env, expert, io, rollout


def evaluate(task: str, per_condition: int, seed: int) -> dict:
    """Run per_condition episodes of each condition; return a summary table."""
    sys = env.make(env.EnvConfig(task=task))
    n = 4 * per_condition
    keys = jax.random.split(jax.random.PRNGKey(seed), n)
    conds = jnp.arange(n) % 4
    t0 = time.time()
    final, _ = rollout.expert_episodes(sys, keys, conds, sys.cfg.max_steps, expert.ExpertConfig.for_task(task))
    jax.block_until_ready(final.success)
    wall = time.time() - t0
    succ, fail = np.asarray(final.success), np.asarray(final.failure)
    times = np.asarray(final.success_time)
    rows = {}
    for c, name in enumerate(env.CONDITIONS):
        sel = np.asarray(conds) == c
        rows[name] = {"episodes": int(sel.sum()), "success": float(succ[sel].mean()),
                      "mean_time_s": float(times[sel & succ].mean()) if (sel & succ).any() else None,
                      "failures": {k: int((fail[sel] == i).sum()) for i, k in enumerate(env.FAILURES) if i}}
    return {"task": task, "episodes": n, "success": float(succ.mean()),
            "mean_time_s": float(times[succ].mean()) if succ.any() else None,
            "std_time_s": float(times[succ].std()) if succ.any() else None,
            "bad_action": int(np.asarray(final.bad_action).sum()),
            "wall_s_incl_compile": wall, "conditions": rows,
            "device": str(jax.devices()[0].device_kind)}


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--episodes", type=int, default=256, help="episodes per condition")
    p.add_argument("--tasks", nargs="+", default=["single", "four"], choices=sorted(env.TASKS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="runs/expert")
    args = p.parse_args()
    results = [evaluate(t, args.episodes, args.seed) for t in args.tasks]
    for r in results:
        print(f"{r['task']:7s} success {100 * r['success']:.1f}% over {r['episodes']} episodes, "
              f"mean time {r['mean_time_s']} s (± {r['std_time_s']})")
        for c, row in r["conditions"].items():
            print(f"   {c:11s} {100 * row['success']:5.1f}%  time {row['mean_time_s']}  failures {row['failures']}")
    io.write_json(Path(args.out) / "expert_eval.json", {"config": vars(args), "results": results})


if __name__ == "__main__":
    main()

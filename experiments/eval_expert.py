"""Demonstrator success per task and condition, in one vmapped rollout per task.

    python experiments/eval_expert.py --episodes 256 --tasks single four --out runs/expert
    python experiments/eval_expert.py --merge runs/e_s*/expert_eval.json --out runs/expert_all

--merge pools earlier runs (different --seed values give disjoint episodes) per task and condition.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax import env, expert, io, rollout


def evaluate(task: str, per_condition: int, seed: int, **env_kw) -> dict:
    """Run per_condition episodes of each condition (env_kw: other EnvConfig fields); return a summary table."""
    sys = env.make(env.EnvConfig(task=task, **env_kw))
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


def pool(rows: list) -> dict:
    """One summary from several runs' summaries of the same task (success-weighted mean times)."""
    n = sum(r["episodes"] for r in rows)
    ok = [round(r["success"] * r["episodes"]) for r in rows]
    mean = sum(k * (r["mean_time_s"] or 0.0) for k, r in zip(ok, rows)) / max(sum(ok), 1)
    out = {"episodes": n, "success": sum(ok) / n, "successes": sum(ok), "mean_time_s": mean,
           "failures": {k: sum(r["failures"][k] for r in rows) for k in rows[0]["failures"]}}
    if all("std_time_s" in r for r in rows):  # pooled: within-run variance + spread of run means
        var = sum(k * ((r["std_time_s"] or 0.0) ** 2 + ((r["mean_time_s"] or 0.0) - mean) ** 2)
                  for k, r in zip(ok, rows)) / max(sum(ok), 1)
        out["std_time_s"] = var ** 0.5
    return out


def merge(paths: list) -> list:
    """Pool expert_eval.json files per task and condition."""
    by_task = {}
    for path in paths:
        for r in json.loads(Path(path).read_text())["results"]:
            by_task.setdefault(r["task"], []).append(r)
    results = []
    for task, rs in by_task.items():
        total = pool([{**r, "failures": {k: sum(c["failures"][k] for c in r["conditions"].values())
                                         for k in next(iter(r["conditions"].values()))["failures"]}}
                      for r in rs])
        conds = {c: pool([r["conditions"][c] for r in rs]) for c in rs[0]["conditions"]}
        results.append({"task": task, **total, "runs": len(rs), "conditions": conds,
                        "bad_action": sum(r["bad_action"] for r in rs),
                        "wall_s_incl_compile": sum(r["wall_s_incl_compile"] for r in rs),
                        "device": sorted({r["device"] for r in rs})})
    return results


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--episodes", type=int, default=256, help="episodes per condition")
    p.add_argument("--tasks", nargs="+", default=["single", "four"], choices=sorted(env.TASKS))
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--merge", nargs="+", default=None, help="pool these expert_eval.json files instead")
    p.add_argument("--iterations", type=int, default=None, help="solver iterations (default: the scene's 5)")
    p.add_argument("--ls-iterations", type=int, default=None, help="line-search iterations (default: the scene's 3)")
    p.add_argument("--max-geom-pairs", type=env.count_arg, default="auto",
                   help="MJX broadphase: collide the k nearest contact pairs, 'all', or 'auto' (env.BROADPHASE_PAIRS)")
    p.add_argument("--max-contact-points", type=env.count_arg, default="auto",
                   help="MJX keeps the n deepest contacts: an int, 'all' (the scene's 64) or 'auto' (env.CONTACT_POINTS)")
    p.add_argument("--out", default="runs/expert")
    args = p.parse_args()
    env_kw = dict(solver_iterations=args.iterations, ls_iterations=args.ls_iterations,
                  max_geom_pairs=args.max_geom_pairs, max_contact_points=args.max_contact_points)
    results = merge(args.merge) if args.merge else [evaluate(t, args.episodes, args.seed, **env_kw)
                                                    for t in args.tasks]
    for r in results:
        print(f"{r['task']:7s} success {100 * r['success']:.1f}% over {r['episodes']} episodes, "
              f"mean time {r['mean_time_s']} s (± {r['std_time_s']})")
        for c, row in r["conditions"].items():
            print(f"   {c:11s} {100 * row['success']:5.1f}%  time {row['mean_time_s']}  failures {row['failures']}")
    io.write_json(Path(args.out) / "expert_eval.json", {"config": vars(args), "results": results})


if __name__ == "__main__":
    main()

"""Demonstrator success per task and condition, in vmapped rollouts of --batch episodes.

    python experiments/eval_expert.py --episodes 256 --tasks single four --out runs/expert
    python experiments/eval_expert.py --episodes 32 --tasks single --batch 16 --demonstrator classic
    python experiments/eval_expert.py --merge runs/e_s*/expert_eval.json --out runs/expert_all

--episodes counts episodes per condition. --merge pools earlier runs (different --seed values give
disjoint episodes) per task and condition. Rows report success (every block sorted), placed (every
block set down in its box and still, ptejax.sim.tasks) and their mean times.
"""
from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, determinism, io
from ptejax.sim import env, expert, metrics
from ptejax.closedloop import rollout, sweep


def evaluate(task: str, per_condition: int, seed: int, ecfg: expert.ExpertConfig | None = None,
             batch: int | None = None, **env_kw) -> dict:
    """Run per_condition episodes of each condition (env_kw: other EnvConfig fields); return a summary table."""
    world = env.make(env.EnvConfig(task=task, **env_kw))
    ecfg = ecfg or expert.ExpertConfig.for_task(task)
    n = 4 * per_condition
    batch = batch or n
    keys = sweep.episode_keys(seed, range(n))  # the policies' evaluation episodes: paired comparisons
    conds = jnp.arange(n) % 4
    t0 = time.time()
    outs = []
    for i in range(0, n, batch):  # the same episodes whatever the batch: one key each
        final, _ = rollout.expert_episodes(world, keys[i:i + batch], conds[i:i + batch], world.cfg.max_steps, ecfg)
        outs.append(jax.device_get({k: getattr(final, k) for k in
                                    ("success", "success_time", "failure", "placed", "placed_time", "bad_action")}))
    out = {k: np.concatenate([o[k] for o in outs]) for k in outs[0]}
    wall = time.time() - t0
    rows = {name: metrics.outcome_row(out, np.asarray(conds) == c) for c, name in enumerate(env.CONDITIONS)}
    return {"task": task, **metrics.outcome_row(out), "bad_action": int(out["bad_action"].sum()),
            "wall_s_incl_compile": wall, "conditions": rows, "expert": repr(ecfg),
            "device": str(jax.devices()[0].device_kind)}


def merge(paths: list) -> list:
    """Pool expert_eval.json files per task and condition."""
    return metrics.merge_results([r for path in paths for r in json.loads(Path(path).read_text())["results"]])


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    determinism.deterministic_gpu_ops()  # outcomes that do not depend on the batch (ptejax/util/determinism.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=cli.int_at_least(1), default=256, help="episodes per condition")
    p.add_argument("--batch", type=cli.int_at_least(1), default=None, help="episodes per jitted rollout (default: all at once)")
    p.add_argument("--tasks", nargs="+", default=["single", "four"], choices=sorted(env.TASKS))
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--merge", nargs="+", default=None, help="pool these expert_eval.json files instead")
    cli.add_physics_arguments(p)
    p.add_argument("--out", default="runs/expert")
    expert.add_arguments(p)
    args = p.parse_args()
    if args.episodes < 1 or (args.batch is not None and not (1 <= args.batch and 4 * args.episodes % args.batch == 0)):
        p.error(f"--episodes {args.episodes}, --batch {args.batch}: allowed --episodes >= 1 and a --batch >= 1 "
                "that divides 4 x --episodes (one compile per batch size)")
    env_kw = cli.physics_kwargs(args)
    try:
        ecfgs = {t: expert.from_arguments(t, args) for t in args.tasks}
        env.EnvConfig(**env_kw)
    except ValueError as e:
        p.error(str(e))
    results = merge(args.merge) if args.merge else [evaluate(t, args.episodes, args.seed, ecfgs[t], args.batch,
                                                             **env_kw) for t in args.tasks]
    for r in results:
        print(f"{r['task']:7s} success {100 * r['success']:.1f}% over {r['episodes']} episodes, "
              f"mean time {r['mean_time_s']} s (± {r.get('std_time_s')}); placed {r.get('placed')}, "
              f"mean time {r.get('mean_placed_time_s')} s")
        for c, row in r["conditions"].items():
            print(f"   {c:11s} {100 * row['success']:5.1f}%  time {row['mean_time_s']}  placed {row.get('placed')}"
                  f"  failures {row['failures']}")
    io.write_json(Path(args.out) / "expert_eval.json", {"config": vars(args), "results": results})


if __name__ == "__main__":
    main()

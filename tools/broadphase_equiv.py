"""Demonstrator episodes with and without MJX's broadphase (max_geom_pairs): the same outcomes?"""
import argparse
import jax, jax.numpy as jnp, numpy as np
from ptejax.util import cpu
from ptejax.sim import env, expert
cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
from ptejax.closedloop import rollout
from ptejax.util import cli
_p = argparse.ArgumentParser(description=__doc__)
_p.add_argument("task", choices=sorted(env.TASKS))
_p.add_argument("batch", type=cli.int_at_least(1), help="episodes")
_p.add_argument("k", type=cli.int_at_least(1), help="max_geom_pairs compared with all pairs")
task, B, k = (lambda a: (a.task, a.batch, a.k))(_p.parse_args())
res = {}
for name, mgp in (("all", None), (f"k{k}", k)):
    world = env.make(env.EnvConfig(task=task, max_geom_pairs=mgp))
    keys = jax.random.split(jax.random.PRNGKey(7), B); conds = jnp.arange(B) % 4
    fin, recs = rollout.expert_episodes(world, keys, conds, world.cfg.max_steps, expert.ExpertConfig.for_task(task))
    pos = np.asarray(recs["obs"]["state"])  # (B, T, D)
    res[name] = dict(success=np.asarray(fin.success), t=np.asarray(fin.success_t) if hasattr(fin, "success_t") else None, state=pos)
    print(name, "success", res[name]["success"].mean(), flush=True)
a, b = res["all"], res[f"k{k}"]
d = np.abs(a["state"] - b["state"]).max(axis=(0, 2))  # per step max over batch and features
print("same outcome", float(np.mean(a["success"] == b["success"])), "max |state diff| at steps 20,100,200,end:",
      [float(d[min(i, len(d) - 1)]) for i in (20, 100, 200, len(d) - 1)], "first step > 1e-3:", int(np.argmax(d > 1e-3)) if (d > 1e-3).any() else None)

"""Stress test: a batch of envs driven by random in-range actions; counts non-finite states.

    python tools/random_actions.py --task single --batch 64 --steps 160 --out runs/random_single.json

Every control step draws a fresh random target per arm (position anywhere in control.WORKSPACE,
random rotation, random grip), so the arms whip around at their speed limits and hit blocks,
table and each other: the physics must stay finite throughout (one jitted `lax.scan`).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, io
from ptejax.sim import control, env


def make_runner(world: env.World, batch: int, steps: int):
    """Jitted key -> (final states, per-step count of envs with a non-finite qpos/qvel)."""
    def body(states, key):
        actions = jax.vmap(control.random_action)(jax.random.split(key, batch))  # (B, 26)
        states = jax.vmap(lambda s, a: env.step(world, s, a))(states, actions)
        finite = jnp.isfinite(states.data.qpos).all(-1) & jnp.isfinite(states.data.qvel).all(-1)  # (B,)
        return states, jnp.sum(~finite)

    @jax.jit
    def run(key):
        k_reset, k_steps = jax.random.split(key)
        conds = jnp.arange(batch) % len(env.CONDITIONS)
        states = jax.vmap(lambda k, c: env.reset(world, k, c))(jax.random.split(k_reset, batch), conds)
        return jax.lax.scan(body, states, jax.random.split(k_steps, steps))
    return run


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--batch", type=cli.int_at_least(1), default=64)
    p.add_argument("--steps", type=cli.int_at_least(1), default=160)
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--out", default="runs/random_actions.json")
    args = p.parse_args()
    world = env.make(env.EnvConfig(task=args.task))
    t0 = time.time()
    final, bad = make_runner(world, args.batch, args.steps)(jax.random.PRNGKey(args.seed))
    bad = np.asarray(bad)
    wall = time.time() - t0
    res = {"config": vars(args), "batched_steps": args.batch * args.steps, "nonfinite_env_steps": int(bad.sum()),
           "bad_action_envs": int(np.asarray(final.bad_action).sum()),
           "max_abs_qvel": float(np.abs(np.asarray(final.data.qvel)).max()),
           "wall_s_incl_compile": wall, "device": jax.devices()[0].device_kind}
    print(f"{args.task}: {res['batched_steps']} batched steps ({args.batch} envs x {args.steps}) of random actions: "
          f"{res['nonfinite_env_steps']} non-finite env-steps, {res['bad_action_envs']} flagged actions, "
          f"final max |qvel| {res['max_abs_qvel']:.2f}; {wall:.0f} s incl. compile on {res['device']}")
    io.write_json(Path(args.out), res)


if __name__ == "__main__":
    cli.run(main)

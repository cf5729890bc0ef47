"""Control steps per second of the state-only environment (10 physics substeps each), and contacts.

    python benchmarks/bench_env.py --batches 1024 4096 64 1 --task single
    python benchmarks/bench_env.py --breakdown 64 --steps 20      # bare physics vs the whole env.step
    python benchmarks/bench_env.py --batches 4096 --iterations 2 --ls-iterations 4   # faster, other physics

Each batch runs whole demonstrator episodes (so grasps and contacts happen) through
`rollout.expert_episodes`, the same jitted program `eval_expert.py` and `collect_demos.py`
run: with a persistent compilation cache (JAX_COMPILATION_CACHE_DIR), a batch of 4 x 256
compiled here is reused by `eval_expert.py --episodes 256`. The first call (compile) is
timed apart; each row prints as soon as it is measured.
"""
from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util.quiet import mjx

from ptejax.util import cli, cpu, io
from ptejax.sim import env, expert
from ptejax.closedloop import rollout


def bench(world: env.World, batch: int, steps: int, repeats: int) -> dict:
    """Time one batch size; returns a result row."""
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    conds = jnp.arange(batch) % len(env.CONDITIONS)
    ecfg = expert.ExpertConfig.for_task(world.cfg.task)
    run = lambda: rollout.expert_episodes(world, keys, conds, steps, ecfg)[0]
    t0 = time.perf_counter()
    out = jax.block_until_ready(run())
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = jax.block_until_ready(run())
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    contact = out.data._impl.contact
    return {"task": world.cfg.task, "batch": batch, "steps": steps, "ctrl_steps_per_s": batch * steps / dt,
            "physics_steps_per_s": batch * steps * world.cfg.substeps / dt, "median_s": dt,
            "first_call_s": compile_s, "contact_slots": int(contact.dist.shape[-1]),
            "active_contacts_final_mean": float(np.mean(np.sum(np.asarray(contact.dist) < 0, -1))),
            "success": float(np.mean(np.asarray(out.success))), "device": jax.devices()[0].device_kind}


def breakdown(world: env.World, batch: int, steps: int) -> dict:
    """Control steps/s of bare physics (substeps x mjx.step) against the whole env.step, arms holding still."""
    states = jax.vmap(lambda k: env.reset(world, k, 0))(jax.random.split(jax.random.PRNGKey(0), batch))
    repeat = lambda f, x, n: jax.lax.scan(lambda x, _: (f(x), None), x, None, length=n)[0]
    bare = lambda d: repeat(lambda d: mjx.step(world.model, d), d, world.cfg.substeps)  # one control period
    full = lambda s: env.step(world, s, s.target)
    out = {"batch": batch, "steps": steps, "device": jax.devices()[0].device_kind}
    for name, f, x in (("physics", bare, states.data), ("env_step", full, states)):
        run = jax.jit(lambda x: repeat(jax.vmap(f), x, steps))
        jax.block_until_ready(run(x))
        t0 = time.perf_counter()
        jax.block_until_ready(run(x))
        out[f"{name}_ctrl_steps_per_s"] = batch * steps / (time.perf_counter() - t0)
    return out


def row_text(r: dict) -> str:
    """One printed row."""
    return (f"{r['task']:7s} {r['batch']:6d} {r['ctrl_steps_per_s']:13.0f} {r['physics_steps_per_s']:11.0f} "
            f"{r['first_call_s']:9.1f} {r['contact_slots']:6d} {r['active_contacts_final_mean']:6.1f}")


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batches", type=cli.int_at_least(1), nargs="+", default=[1024, 4096, 64, 1])
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--steps", type=cli.int_at_least(1), default=None, help="control steps (default: a whole episode)")
    p.add_argument("--repeats", type=cli.int_at_least(1), default=3)
    p.add_argument("--breakdown", type=cli.int_at_least(0), default=0, metavar="B",
                   help="instead: bare physics vs the whole env.step at batch B (where the time goes)")
    cli.add_physics_arguments(p)
    p.add_argument("--unroll", type=cli.int_at_least(1), default=1, help="substep scan unroll (the same physics)")
    p.add_argument("--out", default="runs/bench_env.json")
    args = p.parse_args()
    world = env.make(env.EnvConfig(task=args.task, substep_unroll=args.unroll, **cli.physics_kwargs(args)))
    steps = args.steps or world.cfg.max_steps
    if args.breakdown:
        r = breakdown(world, args.breakdown, args.steps or 20)
        print(r)
        return io.write_json(Path(args.out), {"config": vars(args), "breakdown": r})
    print(f"{'task':7s} {'batch':>6s} {'ctrl steps/s':>13s} {'physics/s':>11s} {'compile s':>9s} "
          f"{'slots':>6s} {'active':>6s}   ({jax.devices()[0].device_kind}, {steps} steps)", flush=True)
    rows, extra = [], {"xla_flags": os.environ.get("XLA_FLAGS", "")}
    for b in args.batches:
        rows.append(bench(world, b, steps, args.repeats))
        print(row_text(rows[-1]), flush=True)
        io.write_json(Path(args.out), {"config": vars(args) | {"steps": steps} | extra, "rows": rows})


if __name__ == "__main__":
    cli.run(main)

"""Control steps per second of the state-only environment (10 physics substeps each), and contacts.

    python experiments/bench_env.py --batches 1 64 1024 4096 --task single --steps 50

Each batch runs the scripted demonstrator (so grasps and contacts happen) in one jitted
`lax.scan` of `--steps` control steps; compile time is excluded (one warm-up call).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax import env, expert, io


def make_runner(sys: env.Sys, steps: int):
    """Jitted (states, plans) -> (states, active contacts per step) over `steps` control steps."""
    def one(state, plan):
        def body(s, _):
            s = env.step(sys, s, expert.act(sys, plan, s))
            return s, jnp.sum(s.data._impl.contact.dist < 0)
        return jax.lax.scan(body, state, None, length=steps)
    return jax.jit(jax.vmap(one))


def bench(task: str, batch: int, steps: int, repeats: int) -> dict:
    """Time one batch size; returns a result row."""
    sys = env.make(env.EnvConfig(task=task))
    keys = jax.random.split(jax.random.PRNGKey(0), batch)
    states = jax.vmap(lambda k: env.reset(sys, k, 0))(keys)
    plans = jax.vmap(lambda s, k: expert.plan(sys, s, k))(states, keys)
    run = make_runner(sys, steps)
    t0 = time.perf_counter()
    out, ncon = run(states, plans)
    jax.block_until_ready(out.t)
    compile_s = time.perf_counter() - t0
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out, ncon = run(states, plans)
        jax.block_until_ready(out.t)
        times.append(time.perf_counter() - t0)
    dt = float(np.median(times))
    return {"task": task, "batch": batch, "steps": steps, "ctrl_steps_per_s": batch * steps / dt,
            "physics_steps_per_s": batch * steps * sys.cfg.substeps / dt, "median_s": dt,
            "first_call_s": compile_s, "contact_slots": int(out.data._impl.contact.dist.shape[-1]),
            "active_contacts_mean": float(np.mean(ncon)), "active_contacts_max": int(np.max(ncon)),
            "device": jax.devices()[0].device_kind}


def main():
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--batches", type=int, nargs="+", default=[1, 64, 1024, 4096])
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--steps", type=int, default=50)
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--out", default="runs/bench_env.json")
    args = p.parse_args()
    rows = [bench(args.task, b, args.steps, args.repeats) for b in args.batches]
    print(f"{'task':7s} {'batch':>6s} {'ctrl steps/s':>13s} {'physics/s':>11s} {'contacts (slots/mean/max)':>26s}")
    for r in rows:
        print(f"{r['task']:7s} {r['batch']:6d} {r['ctrl_steps_per_s']:13.0f} {r['physics_steps_per_s']:11.0f} "
              f"{r['contact_slots']:>10d}/{r['active_contacts_mean']:.1f}/{r['active_contacts_max']}")
    io.write_json(Path(args.out), {"config": vars(args), "rows": rows})


if __name__ == "__main__":
    main()

"""Where a batched env step spends its device time: a JAX profiler trace, summed by source file.

    python benchmarks/profile_env.py --batch 4096 --steps 50 --out runs/profile_env

Runs the same jitted demonstrator episodes as bench_env.py (so grasps and contacts happen), traces one
warm call, and sums the device time of every kernel by the source file of its HLO op (collision_*.py,
solver.py, smooth.py, constraint.py, ptejax's control.py, ...), by op, and the host<->device copies.
The busy fraction (union of kernel time / wall time) says whether the card is working or waiting:
a low one means launch or synchronisation overhead (e.g. a while loop's predicate read back each
iteration), not arithmetic. Writes profile.json; the raw trace stays under --out/trace.
"""
from __future__ import annotations

import argparse
import contextlib
import glob
import os
import time
import types
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, io, profiling
from ptejax.sim import env, expert
from ptejax.closedloop import rollout

@contextlib.contextmanager
def newton_as_scan(iterations: int):
    """While tracing, run MJX's Newton loop as a scan of `iterations` masked steps.

    The result is the same (a finished lane stops changing, as under a batched while_loop); what
    goes is the loop predicate that the GPU hands back to the host on every iteration.
    """
    from mujoco.mjx._src import solver

    def while_loop(cond, body, init):
        step = lambda c, _: (jax.lax.cond(cond(c), body, lambda x: x, c), None)
        return jax.lax.scan(step, init, None, length=iterations)[0]

    # the solver module gets its own `jax` whose lax.while_loop is the scan; nothing else sees it
    public = lambda mod: {k: getattr(mod, k) for k in dir(mod) if not k.startswith("__")}
    old = solver.jax
    solver.jax = types.SimpleNamespace(**public(jax))
    solver.jax.lax = types.SimpleNamespace(**public(jax.lax) | {"while_loop": while_loop})
    try:
        yield
    finally:
        solver.jax = old


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--batch", type=cli.int_at_least(1), default=4096)
    p.add_argument("--steps", type=cli.int_at_least(1), default=50, help="control steps from reset (the trace grows with it)")
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--max-geom-pairs", type=cli.count_arg, default="auto",
                   help="MJX broadphase: collide the k nearest contact pairs, 'all', or 'auto' (the task's Task.geom_pairs)")
    p.add_argument("--max-contact-points", type=cli.count_arg, default="auto",
                   help="MJX keeps the n deepest contacts: an int, 'all' (the scene's 64) or 'auto' (the task's Task.contact_points)")
    p.add_argument("--unroll", type=cli.int_at_least(1), default=1, help="substep scan unroll (EnvConfig.substep_unroll)")
    p.add_argument("--iterations", type=cli.int_at_least(1), default=None, help="Newton iterations (default: the scene's 5)")
    p.add_argument("--ls-iterations", type=cli.int_at_least(1), default=None, help="line-search iterations (default: the scene's 3)")
    p.add_argument("--newton-scan", action="store_true", help="MJX's Newton loop as a fixed-length scan")
    p.add_argument("--no-trace", action="store_true", help="only time it (a long trace takes a while to parse)")
    p.add_argument("--out", default="runs/profile_env")
    args = p.parse_args()
    out = Path(args.out)
    world = env.make(env.EnvConfig(task=args.task, substep_unroll=args.unroll, max_geom_pairs=args.max_geom_pairs,
                                 max_contact_points=args.max_contact_points, solver_iterations=args.iterations,
                                 ls_iterations=args.ls_iterations))
    keys = jax.random.split(jax.random.PRNGKey(0), args.batch)
    conds = jnp.arange(args.batch) % len(env.CONDITIONS)
    ecfg = expert.ExpertConfig.for_task(args.task)
    run = lambda: rollout.expert_episodes(world, keys, conds, args.steps, ecfg)[0]
    with newton_as_scan(int(world.model.opt.iterations)) if args.newton_scan else contextlib.nullcontext():
        jax.block_until_ready(run())  # compile (and trace: the patch is needed only here)
    with newton_as_scan(int(world.model.opt.iterations)) if args.newton_scan else contextlib.nullcontext():
        hlo = rollout.expert_episodes.lower(world, keys, conds, args.steps, ecfg).compile().as_text()
    t0 = time.perf_counter()
    final = jax.block_until_ready(run())
    untraced = time.perf_counter() - t0
    qpos = np.asarray(final.data.qpos, np.float64)
    summary = {"untraced_s": untraced, "ctrl_steps_per_s_untraced": args.batch * args.steps / untraced,
               "device": jax.devices()[0].device_kind, "xla_flags": os.environ.get("XLA_FLAGS", ""),
               "success": float(np.mean(np.asarray(final.success))), "qpos_checksum": float(np.abs(qpos).sum()),
               "block_z_mean": float(qpos[:, np.array(world.idx.block_qpos) + 2].mean())}
    if args.no_trace:
        print(summary)
        return io.write_json(out / "profile.json", {"config": vars(args), "profile": summary})
    with jax.profiler.trace(str(out / "trace")):
        t0 = time.perf_counter()
        jax.block_until_ready(run())
        wall = time.perf_counter() - t0
    xplane = sorted(glob.glob(str(out / "trace" / "**" / "*.xplane.pb"), recursive=True))[-1]
    summary |= profiling.summarize(profiling.device_events(xplane), profiling.hlo_sources(hlo), wall, args.steps)
    io.write_json(out / "profile.json", {"config": vars(args), "profile": summary})
    print({k: v for k, v in summary.items() if not k.startswith("top_ops")})


if __name__ == "__main__":
    cli.run(main)

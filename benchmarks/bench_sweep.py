"""Closed-loop control steps per second of the whole f-sweep against the C-simulator loop, on 1 and N processes.

    python benchmarks/bench_sweep.py --policy assets/policy --lanes 1000 --steps 300 --seq-steps 300 \
        --out runs/bench_sweep_state.json
    python benchmarks/bench_sweep.py --preset small --images --lanes 1000 --steps 300 --seq-steps 300 \
        --out runs/bench_sweep_images.json  # random weights: the speed of a camera policy, not its success

On a GPU host (one card, no JAX_COMPILATION_CACHE_DIR set) these two commands give the four ratios of
the state and of the image policy; `--procs N` sets the process count (default: os.cpu_count(), as many
processes as the host has cores). CPU smoke: `--lanes 4 --steps 5 --seq-steps 5 --procs 2`.

The sweep is rollout.policy_episodes: ONE jitted program over (f, episode) lanes, sharded over the
local devices. It is set against the "C simulator" loop (how ACT's own evaluation runs, how a user
without a batched simulator runs ours): MuJoCo's C simulator on the CPU with the pose controller in
NumPy (ptejax.closedloop.cpu_sim.run_policy), one episode at a time in a Python loop, the policy and
ensembler called on the device each step and the action brought back to the host. For an image policy
the C loop's images are drawn by ptejax's own renderer (ptejax.sim.render via cpu_sim.render_images) with JAX on
the host CPU from the C simulator's kinematics; MuJoCo's own renderer is not used.

The C loop runs (1) in one process and (2) in --procs processes at once (multiprocessing "spawn", each
with XLA_PYTHON_CLIENT_PREALLOCATE=false so that they and this one share the card), each on its own
episode, all released together by a barrier: the aggregate rate is all processes' steps over the
slowest one's wall time. Each process times a first call (compile + run) and a second one (run);
its compile is the difference. Four ratios, each for the sweep's own job (lanes x steps closed-loop
steps): run only = sweep steps/s over the C loop's warm steps/s; with compile = (the slowest
process's compile + the job at the C loop's warm rate) over the sweep's first call (compile + run).
A third, smaller baseline, "MJX batch 1", is the same Python loop with the env in MJX on the device.
With a persistent compilation cache the compiles may be cache hits: the JSON records JAX_COMPILATION_CACHE_DIR.
"""
from __future__ import annotations

import argparse
import multiprocessing
import os
import queue
import time
import traceback
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, distributed, io
from ptejax.sim import env
from ptejax.pte import executor
from ptejax.policies import act, act_policy, base, saved
from ptejax.closedloop import cpu_sim, rollout

RENDERED_BY = "ptejax.sim.render (cpu_sim.render_images) with JAX on the host CPU, from the C simulator's kinematics"


def load(args):
    """(params, act_cfg, norm): a trained policy, or a random one of a preset."""
    if args.policy:
        return saved.load(args.policy)
    sdim = env.EnvConfig(task=args.task).state_dim
    cfg = act.preset(args.preset, use_images=args.images, use_state=not args.images, state_dim=sdim)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in (("pose", 26), ("state", sdim), ("action", 26))}
    return act.init(jax.random.PRNGKey(0), cfg), cfg, norm


def setup(args):
    """(world, spec, params, norm) of the benchmark's policy, its env rendering what the policy reads."""
    params, cfg, norm = load(args)
    return env.make(env.EnvConfig(task=args.task, **cfg.env_images)), act_policy.ACTPolicy(cfg), params, norm


def time_sweep(world, spec, params, norm, lanes: int, steps: int) -> dict:
    """Two calls of the whole sweep: (first = compile + run, second = run)."""
    fs = np.arange(lanes) % 5 * 5  # f in {0, 5, 10, 15, 20}
    keys = jax.random.split(jax.random.PRNGKey(0), lanes)
    run = lambda: rollout.policy_episodes(world, spec, params, norm, keys, np.arange(lanes) % 4,
                                          executor.lanes(fs, 0.05), steps)
    t0 = time.perf_counter()
    jax.block_until_ready(run())
    first = time.perf_counter() - t0
    t0 = time.perf_counter()
    out = jax.block_until_ready(run())
    dt = time.perf_counter() - t0
    return {"lanes": lanes, "steps": steps, "first_call_s": first, "run_s": dt,
            "closed_loop_steps_per_s": lanes * steps / dt, "success": float(np.mean(out["success"]))}


def _lane(f: int = 10):
    return jax.tree.map(lambda x: x[0], executor.lanes([f], 0.05))


def time_mjx_loop(world, spec, params, norm, steps: int) -> dict:
    """One episode, a Python loop over steps with per-step jitted calls, the env MJX with batch 1."""
    lane = _lane()
    select = jax.jit(lambda ens, ps, prev, cur, key: cpu_sim.policy_action(spec, params, norm, lane, ens, ps, prev, cur, key))
    env_step = jax.jit(lambda s, a: env.step(world, s, a))
    carry = jax.jit(lambda k: rollout.init(world, spec, k, 0))(jax.random.PRNGKey(0))
    state, ens, ps, prev = carry.state, carry.sel, carry.policy, carry.prev

    def loop(n, state, ens, ps, prev):
        for _ in range(n):
            cur = base.view(state.obs, spec.reads)
            ens, ps, a, _ = select(ens, ps, prev, cur, carry.key)
            state, prev = env_step(state, np.asarray(a)), cur  # a host round trip, as a robot loop has
        jax.block_until_ready(state.t)
        return state, ens, ps, prev
    state, ens, ps, prev = loop(3, state, ens, ps, prev)  # compile
    t0 = time.perf_counter()
    loop(steps, state, ens, ps, prev)
    dt = time.perf_counter() - t0
    return {"steps": steps, "run_s": dt, "closed_loop_steps_per_s": steps / dt}


def time_c_sim(world, spec, params, norm, start, steps: int, barrier=None) -> dict:
    """One C-simulator episode from `start` (a NumPy env.State), timed twice: (first = compile + run, second = run)."""
    model, idx = cpu_sim.make(world.cfg)
    render = cpu_sim.cpu_world(world) if "images" in spec.reads else None
    run = lambda: cpu_sim.run_policy(cpu_sim.from_state(model, idx, world.cfg, start), spec, params, norm, _lane(),
                                     steps, render=render)
    times = []
    for _ in range(2):
        if barrier is not None:
            barrier.wait()  # every process starts each phase together: the aggregate is a concurrent one
        t0 = time.perf_counter()
        run()
        times.append(time.perf_counter() - t0)
    first, dt = times
    return {"steps": steps, "first_call_s": first, "run_s": dt, "compile_s": max(first - dt, 0.0),
            "closed_loop_steps_per_s": steps / dt}


def c_sim_process(args, start, cpus, barrier, results, i: int) -> None:
    """One process of the N-process baseline: its own JAX (GPU memory on demand), policy, env and C simulator."""
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"  # before this process's JAX starts its backend
    try:
        if cpus and hasattr(os, "sched_setaffinity"):
            os.sched_setaffinity(0, cpus)  # undo the parent's CPU-only pinning (ptejax/util/cpu.py)
        results.put((i, time_c_sim(*setup(args), start, args.seq_steps, barrier)))
    except BaseException:
        barrier.abort()  # the others stop waiting for this one
        results.put((i, traceback.format_exc()))


def c_sim_procs(args, starts: list, n: int, timeout_s: float = 1800.0) -> dict:
    """The C-simulator loop in n spawned processes at once, process i on episode starts[i]: per process and aggregate."""
    ctx = multiprocessing.get_context("spawn")
    barrier, results = ctx.Barrier(n, timeout=timeout_s), ctx.Queue()
    cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    cpus = getattr(args, "host_cpus", None) or cpus
    procs = [ctx.Process(target=c_sim_process, args=(args, starts[i], cpus, barrier, results, i)) for i in range(n)]
    for p in procs:
        p.start()
    got, deadline = {}, time.monotonic() + timeout_s
    while len(got) < n:
        try:
            i, r = results.get(timeout=5.0)
            got[i] = r
        except queue.Empty:
            dead = [p.exitcode for p in procs if p.exitcode not in (None, 0)]
            if dead or time.monotonic() > deadline:
                raise RuntimeError(f"C-simulator processes failed (exit codes {dead}) or ran past {timeout_s} s")
    for p in procs:
        p.join()
    errors = [r for r in got.values() if isinstance(r, str)]
    if errors:
        raise RuntimeError("a C-simulator process failed:\n" + errors[0])
    per = [got[i] for i in range(n)]
    steps = sum(r["steps"] for r in per)
    return {"procs": n, "per_process": per, "total_steps": steps,
            "closed_loop_steps_per_s": steps / max(r["run_s"] for r in per),  # over the slowest process's wall
            "first_call_steps_per_s": steps / max(r["first_call_s"] for r in per),
            "compile_s": max(r["compile_s"] for r in per)}


def ratios(sweep: dict, c1: dict, cn: dict, host: str) -> tuple[dict, dict]:
    """The four ratios of the sweep against the C loop, each for the sweep's job, and what each one is."""
    job = sweep["lanes"] * sweep["steps"]
    out, say = {}, {}
    many = f"{cn['procs']} C-simulator processes at once on {host}"
    for tag, c, who in (("1proc", c1, "one C-simulator process"), ("Nproc", cn, many)):
        out[f"ratio_vs_c_sim_{tag}_run_only"] = sweep["closed_loop_steps_per_s"] / c["closed_loop_steps_per_s"]
        out[f"ratio_vs_c_sim_{tag}_with_compile"] = (c["compile_s"] + job / c["closed_loop_steps_per_s"]) / sweep["first_call_s"]
        say[f"ratio_vs_c_sim_{tag}_run_only"] = f"sweep warm steps/s over the warm (aggregate) steps/s of {who}; no compile"
        say[f"ratio_vs_c_sim_{tag}_with_compile"] = (f"time of the sweep's job ({job} closed-loop steps) on {who} "
                                                     "(slowest compile + job at the warm rate) over the sweep's first "
                                                     "call (compile + run)")
    return out, say


def episode_starts(world, n: int) -> list:
    """n reset states (NumPy, one per C-simulator process): episode i is key i of PRNGKey(0), condition i % 4."""
    keys = jax.random.split(jax.random.PRNGKey(0), n)
    states = jax.jit(jax.vmap(lambda k, c: env.reset(world, k, c)))(keys, jnp.arange(n) % 4)
    return [jax.tree.map(lambda x: np.asarray(x[i]), states) for i in range(n)]


def main():
    host_cpus = sorted(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else None
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    os.environ["XLA_PYTHON_CLIENT_PREALLOCATE"] = "false"  # this process and the C-loop processes share the card
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=None, help="checkpoint folder; default: a random --preset policy")
    p.add_argument("--preset", default="small", choices=sorted(act.PRESETS))
    p.add_argument("--images", action="store_true", help="random policy on pose + images (else pose + state)")
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--lanes", type=cli.int_at_least(1), default=1000, help="(f, episode) lanes of the sweep")
    p.add_argument("--steps", type=cli.int_at_least(1), default=300, help="control steps per episode")
    p.add_argument("--seq-steps", type=cli.int_at_least(1), default=100, help="steps timed in each sequential loop")
    p.add_argument("--procs", type=cli.int_at_least(1), default=os.cpu_count(),
                   help="C-simulator processes at once (default: os.cpu_count(), the host's cores)")
    p.add_argument("--no-mjx-loop", action="store_true", help="skip the MJX batch-1 loop")
    p.add_argument("--out", default="runs/bench_sweep.json")
    p.add_argument("--devices", type=cli.int_at_least(1), default=None, help="run on the first N devices only (default: all)")
    p.add_argument("--per-device", action="store_true", help="--lanes is per device (total = lanes x devices)")
    args = p.parse_args()
    args.host_cpus = host_cpus
    distributed.limit_devices(args.devices)  # before JAX starts: the other devices stay out of it
    if args.devices is not None and len(jax.devices()) != args.devices:
        p.error(f"--devices {args.devices}: this machine has {len(jax.devices())}")
    if args.per_device:
        args.lanes *= len(jax.devices())
    world, spec, params, norm = setup(args)
    starts = episode_starts(world, args.procs)
    sweep = time_sweep(world, spec, params, norm, args.lanes, args.steps)
    c1 = c_sim_procs(args, starts[:1], 1)
    cn = c_sim_procs(args, starts, args.procs)
    host = f"a {os.cpu_count()}-core host"
    r, say = ratios(sweep, c1, cn, host)
    mjx = None if args.no_mjx_loop else time_mjx_loop(world, spec, params, norm, args.seq_steps)
    if mjx:
        r["ratio_vs_mjx_batch1_run_only"] = sweep["closed_loop_steps_per_s"] / mjx["closed_loop_steps_per_s"]
        say["ratio_vs_mjx_batch1_run_only"] = "sweep warm steps/s over the warm steps/s of one MJX batch-1 Python loop; no compile"
    images = "images" in spec.reads
    dev = f"{jax.devices()[0].device_kind} x {len(jax.devices())}"
    print(f"policy: {'trained ' + args.policy if args.policy else 'random ' + args.preset}, images={images}; {dev}; {host}")
    print(f"sweep   : {sweep['lanes']} lanes x {sweep['steps']} steps in {sweep['run_s']:.2f} s "
          f"(first call {sweep['first_call_s']:.1f} s) -> {sweep['closed_loop_steps_per_s']:,.0f} closed-loop steps/s")
    for name, c in (("C sim x1", c1), (f"C sim x{cn['procs']}", cn)):
        print(f"{name:8s}: {c['closed_loop_steps_per_s']:,.1f} closed-loop steps/s warm, compile {c['compile_s']:.1f} s")
    for k, v in r.items():
        print(f"{k}: {v:,.3g}x")
    io.write_json(Path(args.out), {
        "config": vars(args), "device": dev, "host_cpu_count": os.cpu_count(), "images": images,
        "jax_compilation_cache": os.environ.get("JAX_COMPILATION_CACHE_DIR"),  # set: compiles may be cache hits
        "c_sim_images_rendered_by": RENDERED_BY if images else None, "sweep": sweep,
        "baselines": {"c_sim_1proc": c1, "c_sim_Nproc": cn, "mjx_batch1": mjx}, "ratios": r, "ratio_definitions": say})


if __name__ == "__main__":
    cli.run(main)

"""Closed-loop control steps per second of the whole f-sweep, beside two sequential baselines.

    python benchmarks/bench_sweep.py --policy assets/policy --lanes 1000 --steps 300
    python benchmarks/bench_sweep.py --preset small --images --lanes 1000   # random weights, with images

The sweep is rollout.policy_episodes: ONE jitted program over (f, episode) lanes, sharded over the
local devices. Baselines, one episode at a time in a Python loop:
  - "C simulator" (the honest one, how ACT's own evaluation runs): MuJoCo's C simulator on the CPU
    with the pose controller in NumPy (ptejax.closedloop.cpu_sim), the policy and ensembler called on the
    device each step, the action brought back to the host. State policies only (no images rendered).
  - "MJX batch 1": the same loop, but the env is MJX with a batch of one on the device.
Compile time is reported apart (the first call).
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, distributed, io
from ptejax.sim import env
from ptejax.pte import executor
from ptejax.policies import act, act_policy, base, saved
from ptejax.closedloop import cpu_sim, rollout


def load(args):
    """(params, act_cfg, norm): a trained policy, or a random one of a preset."""
    if args.policy:
        return saved.load(args.policy)
    sdim = env.EnvConfig(task=args.task).state_dim
    cfg = act.preset(args.preset, use_images=args.images, use_state=not args.images, state_dim=sdim)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in (("pose", 26), ("state", sdim), ("action", 26))}
    return act.init(jax.random.PRNGKey(0), cfg), cfg, norm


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


def time_c_sim(world, spec, params, norm, steps: int) -> dict:
    """One episode on MuJoCo's C simulator (CPU) with the policy on the device: cpu_sim.run_policy."""
    model, idx = cpu_sim.make(world.cfg)
    start = jax.jit(lambda k: env.reset(world, k, 0))(jax.random.PRNGKey(0))
    cpu_sim.run_policy(cpu_sim.from_state(model, idx, world.cfg, start), spec, params, norm, _lane(), 3)  # compile
    sim = cpu_sim.from_state(model, idx, world.cfg, start)
    t0 = time.perf_counter()
    cpu_sim.run_policy(sim, spec, params, norm, _lane(), steps)
    dt = time.perf_counter() - t0
    return {"steps": steps, "run_s": dt, "closed_loop_steps_per_s": steps / dt}


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=None, help="checkpoint folder; default: a random --preset policy")
    p.add_argument("--preset", default="small", choices=sorted(act.PRESETS))
    p.add_argument("--images", action="store_true", help="random policy on pose + images (else pose + state)")
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--lanes", type=cli.int_at_least(1), default=1000, help="(f, episode) lanes of the sweep")
    p.add_argument("--steps", type=cli.int_at_least(1), default=300, help="control steps per episode")
    p.add_argument("--seq-steps", type=cli.int_at_least(1), default=100, help="steps timed in the sequential loop")
    p.add_argument("--out", default="runs/bench_sweep.json")
    p.add_argument("--devices", type=cli.int_at_least(1), default=None, help="run on the first N devices only (default: all)")
    p.add_argument("--per-device", action="store_true", help="--lanes is per device (total = lanes x devices)")
    args = p.parse_args()
    distributed.limit_devices(args.devices)  # before JAX starts: the other devices stay out of it
    if args.devices is not None and len(jax.devices()) != args.devices:
        p.error(f"--devices {args.devices}: this machine has {len(jax.devices())}")
    if args.per_device:
        args.lanes *= len(jax.devices())
    params, cfg, norm = load(args)
    world = env.make(env.EnvConfig(task=args.task, image_hw=cfg.image_hw if cfg.use_images else None))
    spec = act_policy.ACTPolicy(cfg)
    sweep = time_sweep(world, spec, params, norm, args.lanes, args.steps)
    base = {"mjx_batch1": time_mjx_loop(world, spec, params, norm, args.seq_steps)}
    if not cfg.use_images:
        base["c_simulator"] = time_c_sim(world, spec, params, norm, args.seq_steps)
    ratios = {k: sweep["closed_loop_steps_per_s"] / v["closed_loop_steps_per_s"] for k, v in base.items()}
    dev = f"{jax.devices()[0].device_kind} x {len(jax.devices())}"
    print(f"policy: {'trained ' + args.policy if args.policy else 'random ' + args.preset}, images={cfg.use_images}; {dev}")
    print(f"sweep      : {sweep['lanes']} lanes x {sweep['steps']} steps in {sweep['run_s']:.2f} s "
          f"(first call {sweep['first_call_s']:.1f} s) -> {sweep['closed_loop_steps_per_s']:,.0f} closed-loop steps/s")
    for k, v in base.items():
        print(f"{k:11s}: {v['closed_loop_steps_per_s']:,.1f} closed-loop steps/s; sweep / {k} = {ratios[k]:,.0f}x")
    io.write_json(Path(args.out), {"config": vars(args), "device": dev, "images": cfg.use_images,
                                    "sweep": sweep, "baselines": base, "ratios": ratios})


if __name__ == "__main__":
    cli.run(main)

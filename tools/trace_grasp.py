"""Where PTE's grasp goes wrong: per-step traces of the grasping arm for a few episodes at several f.

    python tools/trace_grasp.py --f 0 10 --episodes 4 --out runs/trace_grasp

For each (f, variant, episode) it runs the sweep's own closed-loop step with ptejax.studies.grasp_trace's
hook, which records the commanded and measured grip, the measured and commanded TCP height above the grasp
height, the TCP's horizontal distance to the block, the block's height and the TCP position. It reports, per episode,
the TCP height and distance at the moment the grip command first passes 0.5 (the fingers start to
close), whether the block was ever lifted, and the outcome; the traces go to traces.npz.
"""
from __future__ import annotations

import argparse
from pathlib import Path

import jax
import numpy as np

from ptejax.util import cli, cpu, io
from ptejax.sim import env
from ptejax.pte import executor
from ptejax.policies import act_policy, fit, saved
from ptejax.closedloop import rollout, sweep
from ptejax.studies import grasp_trace

def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=str(Path(__file__).resolve().parent.parent / "assets" / "policy"))
    p.add_argument("--f", type=cli.int_at_least(0), nargs="+", default=[0, 5, 10])
    p.add_argument("--variants", nargs="+", default=["pte", "grip_now"], choices=["pte", "grip_now"])
    p.add_argument("--episodes", type=cli.int_at_least(1), default=4)
    p.add_argument("--steps", type=cli.int_at_least(1), default=200)
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--task", default="single", choices=["single", "four"], help="four: the trace follows block 0, the first sorted")
    p.add_argument("--out", default="runs/trace_grasp")
    args = p.parse_args()
    fit.check_saved(args.policy, args.task)
    params, act_cfg, norm = saved.load(args.policy)
    if args.episodes < 1 or args.steps < 1:
        p.error(f"--episodes {args.episodes} / --steps {args.steps}: both must be at least 1")
    bad = [f for f in args.f if not 0 <= f < act_cfg.chunk]
    if bad:
        p.error(f"--f {bad}: allowed [0, {act_cfg.chunk}) (the policy's chunk)")
    world = env.make(env.EnvConfig(task=args.task, **act_cfg.env_images))
    lanes = [(v, f, e) for v in args.variants for f in args.f for e in range(args.episodes)]
    fs = np.array([[f, 0 if v == "grip_now" else f] for v, f, _ in lanes])
    keys = sweep.episode_keys(args.seed, np.array([e for *_, e in lanes]))
    out = rollout.policy_episodes(world, act_policy.ACTPolicy(act_cfg), params, norm, keys, np.zeros(len(lanes), int),
                                  executor.lanes(fs, 0.05), args.steps, hook=grasp_trace.GraspTrace())
    recs = jax.tree.map(np.asarray, out["trace"])
    rows = [{"variant": v, "f": f, "episode": e, **grasp_trace.summarise(jax.tree.map(lambda x: x[i], recs), world.cfg.ctrl_dt)}
            for i, (v, f, e) in enumerate(lanes)]
    print(f"{'variant':8s} {'f':>3s} {'ep':>3s} {'close cmd t':>11s} {'TCP above grasp':>15s} "
          f"{'target above':>12s} {'TCP xy off':>10s} {'peak v':>8s} {'lifted':>6s} {'success':>7s}")
    for r in rows:
        fmt = lambda x, s: "-" if x is None else s.format(x)
        print(f"{r['variant']:8s} {r['f']:3d} {r['episode']:3d} {fmt(r['close_cmd_t_s'], '{:.2f} s'):>11s} "
              f"{fmt(r['tcp_height_at_close_cmd_m'], '{:.3f} m'):>15s} {fmt(r['target_height_at_close_cmd_m'], '{:.3f} m'):>12s} "
              f"{fmt(r['tcp_xy_dist_at_close_cmd_m'], '{:.3f} m'):>10s} {fmt(r['peak_tcp_speed_before_close_m_s'], '{:.2f}'):>8s} "
              f"{str(r['block_lifted']):>6s} {str(r['success']):>7s}")
    out = Path(args.out)
    io.write_json(out / "grasp.json", {"config": vars(args), "episodes": rows})
    io.write_csv(out / "grasp.csv", rows)
    io.atomic_write(out / "traces.npz", lambda fh: np.savez(fh, **recs, lanes=np.array([f"{v}:{f}:{e}" for v, f, e in lanes])),
                    binary=True)


if __name__ == "__main__":
    cli.run(main)

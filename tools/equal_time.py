"""The move speed that gives each grasp/release dwell the same mean task time (ptejax/sim/pacing.py).

    python tools/equal_time.py --task single --dwells 0 0.35 0.7 1.0 --out results/slack/h100_dwells_equal_time_2026-12-24/equal_time_single.json

The target is the reference demonstrator's mean release time (the teleoperator-like default) over the
first --resets demonstration layouts of --seed; each dwell (grasp and release medians alike, the
reference's log-std) gets the speed at which its plans release at that time on the same layouts.
Writes the speeds with the times they give, and the classic demonstrator's time for comparison.
"""
import argparse
import dataclasses
import json
import sys
import time

from ptejax.util import cli, cpu, io
from ptejax.sim import env, expert, pacing


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--dwells", type=cli.nonneg(), nargs="+", default=[0.0, 0.35, 0.7, 1.0], help="median dwells (s)")
    p.add_argument("--resets", type=cli.int_at_least(1), default=256)
    p.add_argument("--seed", type=cli.seed(), default=0, help="demonstration seed whose first layouts are used")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    cpu.pin_if_cpu_only()
    t0 = time.time()
    world = env.make(env.EnvConfig(task=args.task))
    states, plan_keys = pacing.layouts(world, args.resets, args.seed)
    ref = expert.ExpertConfig.for_task(args.task)
    target = pacing.mean_release_time(world, ref, states, plan_keys)
    rows = []
    for d in args.dwells:
        e = dataclasses.replace(ref, grasp_dwell=d, release_dwell=d)
        try:
            v = pacing.speed_for_time(world, e, target, states, plan_keys)
        except ValueError as err:
            print(f"equal_time.py: dwell {d}: {err}", file=sys.stderr)
            return 1
        t = pacing.mean_release_time(world, dataclasses.replace(e, speed=v), states, plan_keys)
        rows.append({"dwell_s": d, "speed": round(v, 5), "release_s": round(t, 4)})
        print(f"dwell {d:.2f} s: speed {v:.4f} m/s -> mean release {t:.3f} s")
    classic = pacing.mean_release_time(world, expert.ExpertConfig.classic(args.task), states, plan_keys)
    out = {"task": args.task, "resets": args.resets, "seed": args.seed, "reference": dataclasses.asdict(ref),
           "target_release_s": round(target, 4), "classic_release_s": round(classic, 4), "dwells": rows,
           "wall_s": round(time.time() - t0, 1)}
    io.write_json(args.out, out)
    print(f"target {target:.3f} s (classic {classic:.3f} s); wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())

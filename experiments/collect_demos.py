"""Collect scripted demonstrations in the batched env and write a ptejax dataset (ptejax/closedloop/collect.py).

    python experiments/collect_demos.py --task single --episodes 1000 --out runs/demos_single
    python experiments/collect_demos.py --task single --episodes 64 --batch 16 --state-only --out /tmp/d
    python experiments/collect_demos.py --task single --episodes 1000 --render-state --out runs/demos_single_rs
    python experiments/collect_demos.py --task four --episodes 240 --batch 120 --seconds 55 --out runs/demos_four
    python experiments/collect_demos.py --task single --demonstrator classic --out runs/demos_single_classic
    python experiments/collect_demos.py --task single --dart-pos 0.01 --dart-rot 0.05 --out runs/demos_single_dart

Conditions (basic, boxes swapped, lights off, both) come in equal shares. Each batch of
episodes is one jitted rollout; only successful demonstrations are kept, cut at the end of the
demonstrator's plan (it returns home after the release). Images are rendered at the training
resolution and stored as uint8 (see README: "Data" for the size trade-off). The demonstrator is
the teleoperator-like one (random dwells at grasps and releases) unless --demonstrator classic;
with --dart-pos / --dart-rot it executes noisy actions and the data keeps the clean ones.
With --render-state no images are rendered or stored: each step keeps its render record (joint positions,
block colours, lights; ptejax/sim/rerender.py) and training renders it at the model's resolution.
"""
from __future__ import annotations

import argparse
import time

import numpy as np

from ptejax.util import cli, cpu
from ptejax.sim import env, expert, starts
from ptejax.closedloop import collect


def parse_hw(s: str) -> tuple[int, int]:
    """'64x48' (W x H per eye) -> (H, W)."""
    w, h = (int(v) for v in s.lower().split("x"))
    return h, w


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--episodes", type=cli.int_at_least(1), default=1000)
    p.add_argument("--batch", type=cli.int_at_least(1), default=256, help="episodes per jitted rollout (and per shard)")
    p.add_argument("--image-size", type=cli.Size(), default="64x48", help="per-eye W x H of the stored images")
    p.add_argument("--state-only", action="store_true", help="store no images")
    p.add_argument("--render-state", action="store_true",
                   help="store each step's render record instead of images (the train step renders them; "
                        "--image-size is then ignored, --supersample kept for the training renders)")
    p.add_argument("--supersample", type=cli.int_at_least(1), default=1,
                   help="rays per pixel side, averaged (area sampling: sub-pixel edges show as blends)")
    p.add_argument("--seconds", type=cli.positive(), default=None,
                   help="episode horizon (default: the env's, 15 s single / 75 s four); the demonstrator's "
                        "episodes that do not finish inside it are dropped, and a shorter one renders less")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--block-order", default="visual", choices=starts.BLOCK_ORDERS,
                   help="how the four blocks are numbered, i.e. sorted (random: the order before 2026-12-22)")
    p.add_argument("--out", required=True)
    expert.add_arguments(p)
    args = p.parse_args()
    if args.state_only and args.render_state:
        p.error("--state-only and --render-state: pick one (render records are a way of storing images)")
    t0 = time.time()
    try:
        ecfg = expert.from_arguments(args.task, args)
        manifest = collect.collect(args.out, args.task, args.episodes, args.seed, args.batch,
                                   None if args.state_only else parse_hw(args.image_size), ecfg,
                                   args.seconds, extra_config={"collector_cli": vars(args)}, supersample=args.supersample,
                                   block_order=args.block_order, render_state=args.render_state)
    except ValueError as e:
        p.error(str(e))
    stats = manifest["config"]["stats"]
    kb = sum((np.prod(s["shape"]) * np.dtype(s["dtype"]).itemsize) for s in manifest["keys"].values()) / 1e3
    print(f"kept {stats['kept']} demonstrations, dropped {stats['dropped']} unsuccessful "
          f"({100 * stats['dropped'] / args.episodes:.1f}%); {manifest['n_steps']} steps, {kb:.1f} kB per step, "
          f"{time.time() - t0:.0f} s -> {args.out}")


if __name__ == "__main__":
    cli.run(main)

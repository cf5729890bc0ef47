"""Record a policy's own closed-loop episodes (camera frames, true state, its actions) as a dataset.

    python experiments/collect_onpolicy.py --policy runs/estimator/policy --episodes 256 --out runs/onpolicy_0
    python experiments/collect_onpolicy.py --policy assets/policy --image-size 64x48 --episodes 256 --out runs/onpolicy_state

What a camera state estimator meets when a policy acts on it (ptejax/training/onpolicy.py): pass the folders to
train_estimator.py --data beside the demonstrations (DAgger for the estimator). Episode i: key
keys.episode("onpolicy", seed, i) (recorded in the manifest), condition i % 4; each cut --tail steps
after its first success.
"""
from __future__ import annotations

import argparse

from ptejax.util import cli, cpu
from ptejax.training import onpolicy


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="a policy folder or checkpoint")
    p.add_argument("--episodes", type=cli.int_at_least(1), default=256)
    p.add_argument("--batch", type=cli.int_at_least(1), default=128, help="episodes per jitted rollout (and per shard)")
    p.add_argument("--image-size", type=cli.Size(), default=None, help="per-eye W x H for a policy that reads no images (e.g. 64x48)")
    p.add_argument("--supersample", type=cli.int_at_least(1), default=1)
    p.add_argument("--f", type=cli.int_at_least(0), default=0, help="the proleptic variable of the episodes")
    p.add_argument("--tail", type=cli.int_at_least(0), default=10, help="steps kept after the first success")
    p.add_argument("--every", type=cli.int_at_least(1), default=1, help="keep every EVERY-th step (long four-block episodes)")
    p.add_argument("--seconds", type=cli.positive(), default=None, help="episode horizon (default: the env's)")
    p.add_argument("--seed", type=cli.seed(), default=100)
    p.add_argument("--out", required=True)
    args = p.parse_args()
    hw = None if args.image_size is None else tuple(int(v) for v in args.image_size.lower().split("x"))[::-1]
    try:
        m = onpolicy.collect(args.out, args.policy, args.episodes, args.seed, args.batch, hw, args.supersample,
                             args.f, args.tail, args.every, args.seconds)
    except ValueError as e:
        p.error(str(e))
    s = m["config"]["stats"]
    print(f"{s['episodes']} episodes, {s['succeeded']} succeeded; {m['n_steps']} frames in {s['seconds']:.0f} s -> {args.out}")


if __name__ == "__main__":
    main()

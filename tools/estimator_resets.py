"""A saved camera state estimator on fresh reset frames, block by block, with the normalisation it reads out in.

    python tools/estimator_resets.py --estimator runs/dagger_four/est_0.npz --resets 256 --out runs/est_resets.json

At a reset every block rests in its start slot, in full view: the easiest frame there is. Reports each
block's position error (mm; median, mean), the error under the best renumbering of the blocks (whether the
estimate finds the blocks but numbers them wrongly), and the estimator's state normalisation (its std per
block position: a std of metres says fallen blocks were in its labels, ptejax.estimator.on_table).
"""
from __future__ import annotations

import argparse
import itertools

import jax
import numpy as np

from ptejax import cli, env, estimator, io, probe


def parse():
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", required=True, help="a saved estimator (estimator.npz)")
    p.add_argument("--resets", type=int, default=256)
    p.add_argument("--block-order", default="visual", choices=env.BLOCK_ORDERS)
    p.add_argument("--seed", type=int, default=777)
    p.add_argument("--out", required=True, help="the JSON report")
    return p.parse_args()


def main():
    args = parse()
    params, cfg, norm, _ = estimator.load(args.estimator)
    n = (cfg.state_dim - 2) // env.BLOCK_FEATURES
    task = next(name for name, k in env.TASKS.items() if k == n)
    sys_ = env.make(env.EnvConfig(task=task, image_hw=cfg.image_hw, image_supersample=cfg.image_supersample,
                                  block_order=args.block_order))
    images, state = probe.frames(sys_, jax.random.split(jax.random.PRNGKey(args.seed), args.resets), batch=64)
    pos = lambda s: s[:, :n * env.BLOCK_FEATURES].reshape(len(s), n, env.BLOCK_FEATURES)[..., :3]
    p, t = pos(estimator.predict(params, cfg, norm, images)), pos(state)
    err = np.linalg.norm(p - t, axis=-1) * 1000.0  # (N, n) mm
    renumbered = np.min([np.linalg.norm(p[:, list(q)] - t, axis=-1).mean(1) * 1000.0
                         for q in itertools.permutations(range(n))], axis=0)  # (N,) best renumbering
    std = np.asarray(norm["std"])[:n * env.BLOCK_FEATURES].reshape(n, env.BLOCK_FEATURES)[:, :3]
    report = {"config": vars(args), "frames": len(p),
              "per_block": [{"block": i, "median_mm": float(np.median(err[:, i])), "mean_mm": float(err[:, i].mean()),
                             "norm_std_xyz_m": std[i].tolist()} for i in range(n)],
              "median_mm": float(np.median(err)), "best_renumbering_mean_mm_median": float(np.median(renumbered))}
    io.write_json(args.out, report)
    for b in report["per_block"]:
        print(f"block {b['block']}: {b['median_mm']:.1f} mm median, {b['mean_mm']:.1f} mean; "
              f"normalisation std {np.round(b['norm_std_xyz_m'], 3).tolist()} m")
    print(f"all: {report['median_mm']:.1f} mm median; best renumbering {report['best_renumbering_mean_mm_median']:.1f} "
          f"mm -> {args.out}")


if __name__ == "__main__":
    cli.run(main)

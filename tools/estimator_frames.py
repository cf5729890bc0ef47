"""Where along episodes a saved camera state estimator errs: each block's position error grouped by what the block
is doing in that frame.

    python tools/estimator_frames.py --estimator runs/dagger_four/est_0.npz --data runs/onpolicy_fresh --out runs/f.json

Every frame of every episode of --data (a dataset with images: collect_onpolicy.py --image-size or
collect_demos.py; frames with a block off the table left out, as training leaves them out), every block,
in one group by what it does in that frame (the simulator's state; estimator.frame_groups): at its start,
near a gripper (grasped, carried), lifted with no gripper near (dropped, stacked), moved and set down (a box),
and, apart, any frame with a gripper within 8 cm (an arm in front of it in the cameras) and the untouched
blocks with no gripper that near (the arms elsewhere in view).
Reports each group's frame count and median / mean / p90 error (mm). The episodes must be ones the estimator
did not train on (a fresh collect_onpolicy.py seed) for the figures to say how it reads new episodes.
"""
from __future__ import annotations

import argparse

import numpy as np

from ptejax.util import cli, cpu, io
from ptejax.sim import env
from ptejax.data import datasets
from ptejax.policies import estimator


def parse():
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", required=True, help="a saved estimator (estimator.npz)")
    p.add_argument("--data", required=True, help="a dataset with images, of episodes the estimator did not see")
    p.add_argument("--out", required=True, help="the JSON report")
    return p.parse_args()


def stats(e: np.ndarray) -> dict:
    """Frame count and median / mean / p90 (mm) of errors e."""
    if not e.size:
        return {"frames": 0}
    return {"frames": int(e.size), "median_mm": float(np.median(e)), "mean_mm": float(e.mean()),
            "p90_mm": float(np.percentile(e, 90))}


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    args = parse()
    params, cfg, norm, _ = estimator.load(args.estimator)
    n = (cfg.state_dim - 2) // env.BLOCK_FEATURES
    ds = datasets.load(args.data, keys=["images", "state", "pose"])
    state, pose = ds.arrays["state"], ds.arrays["pose"]
    if state.shape[1] != cfg.state_dim:
        raise ValueError(f"--data {args.data}: states of {state.shape[1]} values, the estimator reads {cfg.state_dim}")
    pred = estimator.predict(params, cfg, norm, ds.arrays["images"])
    keep = estimator.on_table(state, n)  # (N,)
    blocks = lambda s: s[:, :n * env.BLOCK_FEATURES].reshape(len(s), n, env.BLOCK_FEATURES)[..., :3]
    err = np.linalg.norm(blocks(pred) - blocks(state), axis=-1) * 1000.0  # (N, n) mm
    g = estimator.frame_groups(state, pose, ds.starts, ds.lengths, n)
    report = {"config": vars(args), "episodes": len(ds.lengths), "frames": int(keep.sum()),
              "frames_left_out": int((~keep).sum()), "all": stats(err[keep]),
              "groups": {k: stats(err[keep][m[keep]]) for k, m in g.items()}}
    io.write_json(args.out, report)
    print(f"{report['episodes']} episodes, {report['frames']} frames: {report['all']['median_mm']:.1f} mm median")
    for k, s in report["groups"].items():
        print(f"  {k:15s} {s['frames']:7d} block-frames" + (f"  {s['median_mm']:6.1f} mm median, {s['mean_mm']:6.1f} "
                                                            f"mean, {s['p90_mm']:6.1f} p90" if s["frames"] else ""))
    print(f"-> {args.out}")


if __name__ == "__main__":
    cli.run(main)

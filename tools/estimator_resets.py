"""A saved camera state estimator on fresh reset frames, block by block, with the normalisation it reads out in.

    python tools/estimator_resets.py --estimator runs/dagger_four/est_0.npz --resets 256 --out runs/est_resets.json

At a reset every block rests in its start slot, in full view: the easiest frame there is. Reports each
block's position error (mm; median, mean), the error under the best renumbering of the blocks (whether the
estimate finds the blocks but numbers them wrongly), and the estimator's state normalisation (its std per
block position: a std of metres says fallen blocks were in its labels, ptejax.policies.estimator.on_table).
The reported resets are keys.episode("probe", --seed, i); a --fit trains on "estimator" resets, never those.

With --fit STEPS instead of --estimator: first train a fresh estimator (`small` layout, backbone from the
perception probe) on --train-resets other resets alone, clean labels by construction, for at most
--max-seconds; then the same report. It asks whether the readout can place the blocks at rest at all.
--stages 3 keeps the probe's first three stages only: the readout sees a 6 x 16 grid a pair, not 3 x 8.
--arm-jitter RAD trains on resets with the arms posed at random about home (clean labels, arms in view);
--save keeps the fitted estimator (for tools/estimator_frames.py). --init-from EST starts the fit from a saved
estimator (its layout, params and normalisation) instead: a reset specialist for a reader that reads the
reset frame alone (the track).

    python tools/estimator_resets.py --fit 6000 --task four --train-resets 4096 --max-seconds 1500 --out runs/fit.json
"""
from __future__ import annotations

import argparse
import dataclasses
import itertools
import time

import numpy as np

from ptejax.util import cli, cpu, io, keys
from ptejax.sim import env, starts
from ptejax.policies import act, estimator, probe


def parse():
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--estimator", default=None, help="a saved estimator (estimator.npz)")
    p.add_argument("--fit", type=cli.int_at_least(1), default=None, metavar="STEPS", help="train a fresh one on resets instead")
    p.add_argument("--task", default="four", choices=sorted(env.TASKS), help="with --fit")
    p.add_argument("--train-resets", type=cli.int_at_least(1), default=4096, help="with --fit")
    p.add_argument("--hidden", type=cli.int_at_least(0), default=0, help="with --fit: the readout's hidden units (0: linear)")
    p.add_argument("--keypoints", type=cli.int_at_least(0), default=0, metavar="K",
                   help="with --fit: K spatial-softmax keypoints an eye instead of the flattened grid (act.ACTConfig.estimator_keypoints)")
    p.add_argument("--position-std", type=cli.positive(), default=None, help="with --fit: one scale (m) for block positions")
    p.add_argument("--max-seconds", type=cli.positive(), default=None, help="with --fit: the training's wall-time budget")
    p.add_argument("--probe", default="assets/probe_small/probe.npz", help="with --fit: the backbone's start")
    p.add_argument("--stages", type=int, default=4, choices=(2, 3, 4),
                   help="with --fit: the backbone's first STAGES stages of the probe's four (3: a feature grid twice as fine)")
    p.add_argument("--arm-jitter", type=cli.nonneg(), default=0.0, metavar="RAD",
                   help="with --fit: its training resets with each arm joint posed within RAD of home (arms in view)")
    p.add_argument("--train-posed", type=cli.int_at_least(0), default=0, metavar="N",
                   help="with --fit: N more training resets with the arms posed within 0.35 rad (or --arm-jitter)")
    p.add_argument("--init-from", default=None, metavar="EST", help="with --fit: start from this saved estimator")
    p.add_argument("--batch", type=cli.int_at_least(1), default=32, help="with --fit: frames a step")
    p.add_argument("--lr", type=cli.positive(), default=5e-4, help="with --fit: the peak learning rate")
    p.add_argument("--frames-batch", type=cli.int_at_least(1), default=64, help="resets rendered at once")
    p.add_argument("--save", default=None, help="with --fit: write the trained estimator here (estimator.npz)")
    p.add_argument("--resets", type=cli.int_at_least(1), default=256)
    p.add_argument("--block-order", default="visual", choices=starts.BLOCK_ORDERS)
    p.add_argument("--seed", type=cli.seed(), default=777)
    p.add_argument("--out", required=True, help="the JSON report")
    return p.parse_args()


def fit(args, sys_) -> tuple:
    """(params, cfg, norm, training report) of a fresh estimator trained on resets alone."""
    t0 = time.time()
    images, state = probe.frames(sys_, keys.episodes("estimator", args.seed, range(args.train_resets)),
                                 batch=args.frames_batch, arm_jitter=args.arm_jitter)
    resets = [keys.record("estimator", args.seed, args.train_resets)]
    if args.train_posed:
        posed = keys.episodes("estimator_posed", args.seed, range(args.train_posed))
        resets.append(keys.record("estimator_posed", args.seed, args.train_posed))
        p_img, p_state = probe.frames(sys_, posed, batch=args.frames_batch, arm_jitter=args.arm_jitter or 0.35)
        images, state = np.concatenate([images, p_img]), np.concatenate([state, p_state])
    print(f"{len(images)} training resets rendered in {time.time() - t0:.0f} s", flush=True)
    if args.init_from:
        start, cfg, norm, imeta = estimator.load(args.init_from)
        resets += keys.recorded(imeta.get("report", {}))  # what the start was trained on counts too
    else:
        like = act.preset("small", image_hw=sys_.cfg.image_hw, state_dim=sys_.cfg.state_dim,
                          estimator_hidden=args.hidden, estimator_keypoints=args.keypoints)  # the probe's layout
        cfg = dataclasses.replace(like, cnn_channels=like.cnn_channels[:args.stages])
        backbone = probe.backbone_params(args.probe, like)
        start = {"backbone": {"stages": backbone["stages"][:args.stages]}}  # a stage fewer: stride 8, a grid twice as fine
        norm = estimator.state_norm(state, sys_.cfg.n_blocks, args.position_std)
    ecfg = estimator.EstimatorConfig(steps=args.fit, batch=args.batch, lr=args.lr)
    deadline = None if args.max_seconds is None else time.time() + args.max_seconds
    res = estimator.fit(keys.stream("fit_estimator", args.seed), cfg, ecfg, images, state, norm, deadline=deadline,
                        start=start)
    return res["params"], cfg, norm, {"steps": res["steps"], "diverged_at": res["diverged_at"], "final_loss": float(res["loss"][-1]),
                                       "seconds": round(time.time() - t0, 1), keys.FIELD: resets}


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    args = parse()
    if (args.estimator is None) == (args.fit is None):
        raise ValueError(f"--estimator {args.estimator} / --fit {args.fit}: give exactly one")
    if args.init_from and args.fit is None:
        raise ValueError(f"--init-from {args.init_from}: only with --fit")
    if args.init_from:  # the image layout is the saved estimator's
        _, icfg, _, _ = estimator.load(args.init_from)
        args.task = next(name for name, k in env.TASKS.items() if k == (icfg.state_dim - 2) // env.BLOCK_FEATURES)
    if args.fit is None:
        params, cfg, norm, _ = estimator.load(args.estimator)
        n, trained = (cfg.state_dim - 2) // env.BLOCK_FEATURES, None
    else:
        n = env.TASKS[args.task]
    task = next(name for name, k in env.TASKS.items() if k == n)
    hw, ss = ((cfg.image_hw, cfg.image_supersample) if args.fit is None else ((48, 64), 1))
    if args.init_from:
        hw, ss = icfg.image_hw, icfg.image_supersample
    sys_ = env.make(env.EnvConfig(task=task, image_hw=hw, image_supersample=ss, block_order=args.block_order))
    if args.fit is not None:
        params, cfg, norm, trained = fit(args, sys_)
        if args.save:
            estimator.save(args.save, params, cfg, norm, {"trained_on_resets": trained, "config": vars(args),
                                                          keys.FIELD: trained[keys.FIELD]})
    images, state = probe.frames(sys_, keys.episodes("probe", args.seed, range(args.resets)), batch=args.frames_batch)
    blocks = lambda s: s[:, :n * env.BLOCK_FEATURES].reshape(len(s), n, env.BLOCK_FEATURES)
    pred = blocks(estimator.predict(params, cfg, norm, images))
    p, t = pred[..., :3], blocks(state)[..., :3]
    err = np.linalg.norm(p - t, axis=-1) * 1000.0  # (N, n) mm
    dyaw = estimator.yaw_error_deg(pred, blocks(state))  # (N, n)
    renumbered = np.min([np.linalg.norm(p[:, list(q)] - t, axis=-1).mean(1) * 1000.0
                         for q in itertools.permutations(range(n))], axis=0)  # (N,) best renumbering
    std = np.asarray(norm["std"])[:n * env.BLOCK_FEATURES].reshape(n, env.BLOCK_FEATURES)[:, :3]
    report = {"config": vars(args), "frames": len(p), "trained": trained,
              "per_block": [{"block": i, "median_mm": float(np.median(err[:, i])), "mean_mm": float(err[:, i].mean()),
                             "norm_std_xyz_m": std[i].tolist()} for i in range(n)],
              "median_mm": float(np.median(err)), "p90_mm": float(np.percentile(err, 90)),
              "best_renumbering_mean_mm_median": float(np.median(renumbered)),
              "yaw_deg": {"median": float(np.median(dyaw)), "p90": float(np.percentile(dyaw, 90)),
                          "over_10": float((dyaw > 10).mean()), "over_15": float((dyaw > 15).mean()),
                          "resets_any_over_15": float((dyaw > 15).any(1).mean())}}
    io.write_json(args.out, report)
    for b in report["per_block"]:
        print(f"block {b['block']}: {b['median_mm']:.1f} mm median, {b['mean_mm']:.1f} mean; "
              f"normalisation std {np.round(b['norm_std_xyz_m'], 3).tolist()} m")
    y = report["yaw_deg"]
    print(f"yaw: {y['median']:.1f} deg median, {y['p90']:.1f} p90; {100 * y['resets_any_over_15']:.0f} % of resets "
          f"have a block > 15 deg off")
    print(f"all: {report['median_mm']:.1f} mm median, {report['p90_mm']:.1f} p90; best renumbering {report['best_renumbering_mean_mm_median']:.1f} "
          f"mm -> {args.out}")


if __name__ == "__main__":
    cli.run(main)

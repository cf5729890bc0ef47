"""Train the camera state estimator (ptejax/policies/estimator.py) and put it in front of a state policy.

    python experiments/train_estimator.py --data runs/demos_single --resets 4096 --steps 20000 \\
        --out runs/estimator --compose assets/policy

Trains on every frame of --data's demonstrations (one dataset or several of one image layout) but the
last dataset's last --held episodes (plus --resets fresh resets of the data's task, keys.episode("estimator",
--seed, i): more layouts for one render each; --every K keeps every K-th frame), reports the estimate's
errors on the held episodes (block position in mm with the block still, as during the approach, and
moved; yaw; colour and flags), and writes OUT/estimator.npz (its report records every set of episodes
and resets it trained on: keys.record), OUT/errors.json, OUT/loss.csv, OUT/config.json. With
--compose POLICY it also writes OUT/policy/ckpt.npz: that state policy reading the estimate instead of
the simulator's state (saved.compose; --half stores float16), a camera policy that sweep_f.py runs.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from ptejax.util import cli, cpu, io, keys
from ptejax.sim import env
from ptejax.data import datasets
from ptejax.policies import act, estimator, saved, probe


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, nargs="+", help="demonstration datasets with images")
    p.add_argument("--held", type=cli.int_at_least(1), default=8, help="the last dataset's last HELD episodes are held out")
    p.add_argument("--resets", type=cli.int_at_least(0), default=0, help="fresh resets added to the training frames")
    p.add_argument("--posed-resets", type=cli.int_at_least(0), default=0,
                   help="more fresh resets, with each arm joint posed within --arm-jitter of home (arms in view)")
    p.add_argument("--arm-jitter", type=cli.nonneg(), default=0.35, metavar="RAD", help="with --posed-resets")
    p.add_argument("--every", type=cli.int_at_least(1), default=1,
                   help="keep every EVERY-th control step of each episode (long four-block episodes; held-out ones too; "
                        "a set recorded with collect_onpolicy.py --every is strided only by what is left)")
    p.add_argument("--like", default="small", choices=sorted(act.PRESETS), help="the backbone layout of this preset")
    p.add_argument("--hidden", type=cli.int_at_least(0), default=0,
                   help="the readout's hidden GELU units (0: linear; act.ACTConfig.estimator_hidden)")
    p.add_argument("--keypoints", type=cli.int_at_least(0), default=0, metavar="K",
                   help="K spatial-softmax keypoints an eye instead of the flattened grid (act.ACTConfig.estimator_keypoints)")
    p.add_argument("--position-std", type=cli.positive(), default=None, metavar="M",
                   help="one normalisation scale (m) for every block position coordinate (default: each its std)")
    p.add_argument("--init-backbone", default=None, metavar="PROBE", help="start the backbone from a saved probe")
    p.add_argument("--init-from", default=None, metavar="ESTIMATOR",
                   help="start from a saved estimator (all its params and its normalisation; a longer run)")
    p.add_argument("--steps", type=cli.int_at_least(1), default=estimator.EstimatorConfig.steps)
    p.add_argument("--batch", type=cli.int_at_least(1), default=estimator.EstimatorConfig.batch)
    p.add_argument("--lr", type=cli.positive(), default=estimator.EstimatorConfig.lr)
    p.add_argument("--steps-per-call", type=cli.int_at_least(1), default=estimator.EstimatorConfig.steps_per_call)
    p.add_argument("--max-seconds", type=cli.positive(), default=None, help="stop training after this wall time")
    p.add_argument("--compose", default=None, metavar="POLICY", help="a state policy to feed the estimate")
    p.add_argument("--half", action="store_true", help="the composed policy in float16")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--out", default="runs/estimator")
    args = p.parse_args(argv)
    try:
        ecfg = estimator.EstimatorConfig(steps=args.steps, batch=args.batch, lr=args.lr,
                                         steps_per_call=args.steps_per_call)
    except ValueError as e:
        p.error(str(e))
    if args.held < 1 or args.resets < 0 or args.posed_resets < 0 or args.every < 1:
        p.error(f"--held {args.held} / --resets {args.resets} / --posed-resets {args.posed_resets} / --every {args.every}: "
                "need held >= 1, resets >= 0, posed resets >= 0, every >= 1")
    return args, ecfg


def stride(path, every: int) -> int:
    """The load stride that leaves `path` at every `every`-th control step (a set recorded strided keeps its own)."""
    recorded = int(datasets.read_manifest(Path(path))["config"].get("collector", {}).get("every", 1))
    return max(1, every // recorded)


def main(argv=None):
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    args, ecfg = parse(argv)
    t0 = time.time()
    deadline = None if args.max_seconds is None else t0 + args.max_seconds
    *train_sets, ds = [datasets.load(d, keys=["state", "images"], every=stride(d, args.every)) for d in args.data]
    seeds = [o.manifest["config"]["collector"]["seed"] for o in train_sets + [ds]]
    resets = [r for o in train_sets + [ds] for r in keys.recorded(o.manifest["config"])]  # for the report
    # Datasets written before the env numbered blocks visually record no order: theirs was random.
    labels = estimator.label_order(o.manifest["config"].get("block_order", "random") for o in train_sets + [ds])
    m = ds.manifest["config"]
    if len(ds.lengths) < args.held or (len(ds.lengths) == args.held and not train_sets):
        raise ValueError(f"--held {args.held}: {args.data[-1]} has {len(ds.lengths)} episodes and nothing else is "
                         "left to train on")
    layout = lambda c: (tuple(c["image_hw"]), int(c.get("image_supersample", 1)), c["state_dim"])
    for d, other in zip(args.data, train_sets):
        if layout(other.manifest["config"]) != layout(m):
            raise ValueError(f"--data {d}: images/state {layout(other.manifest['config'])}, {args.data[-1]}'s are {layout(m)}")
    hw, ss, _ = layout(m)
    n_blocks = (m["state_dim"] - 2) // env.BLOCK_FEATURES
    cfg = act.preset(args.like, image_hw=hw, image_supersample=ss, state_dim=m["state_dim"],
                     estimator_hidden=args.hidden, estimator_keypoints=args.keypoints)
    cut = int(ds.starts[-args.held])  # the held episodes' first frame
    images = np.concatenate([o.arrays["images"] for o in train_sets] + [ds.arrays["images"][:cut]])
    state = np.concatenate([o.arrays["state"] for o in train_sets] + [ds.arrays["state"][:cut]])
    n_eps = sum(len(o.lengths) for o in train_sets) + len(ds.lengths) - args.held
    held_images, held_state = ds.arrays["images"][cut:].copy(), ds.arrays["state"][cut:].copy()
    del train_sets, ds.arrays  # the frames live on in the concatenation (and on the device): no third copy
    task = next(name for name, n in env.TASKS.items() if n == n_blocks)
    for n, jitter, purpose in ((args.resets, 0.0, "estimator"), (args.posed_resets, args.arm_jitter, "estimator_posed")):
        if n:
            world = env.make(env.EnvConfig(task=task, image_hw=hw, image_supersample=ss))
            r_img, r_state = probe.frames(world, keys.episodes(purpose, args.seed, range(n)), batch=256, arm_jitter=jitter)
            resets.append(keys.record(purpose, args.seed, n))
            images, state = np.concatenate([images, r_img]), np.concatenate([state, r_state])
    if labels == "canonical":
        state, held_state = estimator.canonical(state, n_blocks), estimator.canonical(held_state, n_blocks)
    seen = estimator.on_table(state, n_blocks)  # a block fallen off the table is in no image: its frames go
    n_off = int((~seen).sum())
    if n_off:
        images, state = images[seen], state[seen]
    print(f"{len(images)} training frames ({n_eps} episodes, {args.resets} resets, {args.posed_resets} posed; {n_off} with a block off the "
          f"table left out), blocks labelled in {labels} order, "
          f"{len(held_state)} held ({args.held} episodes); {time.time() - t0:.0f} s", flush=True)
    norm = estimator.state_norm(state, n_blocks, args.position_std)
    init = None if args.init_backbone is None else {"backbone": probe.backbone_params(args.init_backbone, cfg)}
    if args.init_from:
        init, icfg, norm, imeta = estimator.load(args.init_from)
        resets += keys.recorded(imeta.get("report", {}))  # what the start was trained on counts too
        if any(getattr(icfg, k) != getattr(cfg, k) for k in estimator.LAYOUT):
            raise ValueError(f"--init-from {args.init_from}: its layout is not this data's and --like's")
    res = estimator.fit(keys.stream("fit_estimator", args.seed), cfg, ecfg, images, state, norm,
                        deadline=deadline, start=init)
    t_done = time.time() - t0
    pred = estimator.predict(res["params"], cfg, norm, held_images)
    errs = estimator.errors(pred, held_state, ds.starts[-args.held:] - cut, ds.lengths[-args.held:], n_blocks,
                            keep=estimator.on_table(held_state, n_blocks))
    out = Path(args.out)
    report = {"held_episodes": args.held, "train_episodes": n_eps, "train_resets": args.resets, "train_posed_resets": args.posed_resets,
              "train_frames": len(images), "train_frames_off_table": n_off, "steps": res["steps"], "diverged_at": res["diverged_at"],
              "block_labels": labels, keys.FIELD: resets, **errs}
    estimator.save(out / "estimator.npz", res["params"], cfg, norm, report)
    io.write_json(out / "errors.json", report)
    io.write_csv(out / "loss.csv", [{"step": (i + 1) * ecfg.steps_per_call, "loss": v} for i, v in enumerate(res["loss"])])
    io.write_json(out / "config.json", {"args": vars(args), "estimator": ecfg.__dict__, "model": cfg.to_dict(),
                                        "elapsed_s": round(t_done, 1), "data_seeds": seeds})
    p = errs["position_mm"]
    print(f"held-out: position {p['mean']:.1f} mm mean, {p['median']:.1f} median, {100 * p['within_5mm']:.0f} % within "
          f"5 mm (block still {errs['position_mm_block_still'].get('mean', float('nan')):.1f} mm, moved "
          f"{errs['position_mm_block_moved'].get('mean', float('nan')):.1f} mm); yaw {errs['yaw_deg_mean']:.1f} deg; "
          f"colour {100 * errs['colour_accuracy']:.0f} %, flags {[round(100 * a) for a in errs['flag_accuracy']]} %; "
          f"{res['steps']} steps, {t_done:.0f} s in all", flush=True)
    if args.compose:
        saved.compose(args.compose, out / "estimator.npz", out / "policy" / "ckpt.npz", half=args.half)
        print(f"composed: {out / 'policy'} ({args.compose} reading the estimate)")


if __name__ == "__main__":
    cli.run(main)

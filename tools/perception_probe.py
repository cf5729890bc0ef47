"""How precisely do our cameras show the block at rest? A CNN probe per image setting (ptejax/policies/probe.py).

    python tools/perception_probe.py --settings 64x48:1 64x48:4 128x96:1 --out runs/probe

Each setting is per-eye W x H and the supersampling (rays per pixel side, averaged). Every setting
renders the same fresh single-block resets (keys.episode("probe", --seed, i); conditions in turn), trains the same
probe on --resets of them for --steps and reports its error on --held others (mm), beside the error
of a probe that sees nothing (the training mean). Writes probe.json and probe.csv.

A pretrained image backbone for a policy: with --like PRESET the probe takes that ACT preset's layout,
and --save PATH (one setting) writes it for `train_act.py --init-backbone PATH`:

    python tools/perception_probe.py --settings 64x48:1 --like small --resets 4096 --steps 6000 --save runs/probe_small.npz

A saved probe over a demonstration set's frames (error with the block still, as during the approach,
and moved; the dataset's images must be the probe's size): writes OUT/demo_errors.json.

    python tools/perception_probe.py --eval runs/probe_small.npz --demos runs/held --out runs/probe_eval
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

from ptejax.util import cli, cpu, io, keys
from ptejax.sim import env
from ptejax.policies import act, probe


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--settings", nargs="+", default=["64x48:1", "64x48:4"])
    p.add_argument("--resets", type=cli.int_at_least(1), default=1024, help="training resets")
    p.add_argument("--held", type=cli.int_at_least(1), default=256, help="held-out resets")
    p.add_argument("--steps", type=cli.int_at_least(1), default=probe.ProbeConfig.steps)
    p.add_argument("--batch", type=cli.int_at_least(1), default=probe.ProbeConfig.batch)
    p.add_argument("--lr", type=cli.positive(), default=probe.ProbeConfig.lr)
    p.add_argument("--like", default=None, choices=sorted(act.PRESETS),
                   help="the probe takes this ACT preset's cnn layout (default: a thinner one)")
    p.add_argument("--save", default=None, metavar="PATH", help="write the trained probe (one setting only)")
    p.add_argument("--eval", default=None, metavar="PROBE", help="evaluate this saved probe on --demos instead")
    p.add_argument("--demos", default=None, help="a dataset with images (with --eval)")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--out", default="runs/probe")
    args = p.parse_args()
    if args.eval:
        return evaluate(p, args)
    try:
        settings = [probe.parse_setting(s) for s in args.settings]
        layout = {} if args.like is None else {"preset": args.like, "cnn_channels": None}
        pcfg = probe.ProbeConfig(steps=args.steps, batch=args.batch, lr=args.lr, **layout)
    except ValueError as e:
        p.error(str(e))
    if args.save and len(settings) != 1:
        p.error(f"--save takes one setting, got {len(settings)}: {args.settings}")
    if args.resets < args.batch or args.held < 1:
        p.error(f"--resets {args.resets} / --held {args.held}: need resets >= batch ({args.batch}) and held >= 1")
    resets = keys.episodes("probe", args.seed, range(args.resets + args.held))  # never evaluation resets
    rows, curves = [], {}
    for text, (hw, s) in zip(args.settings, settings):
        t0 = time.time()
        world = env.make(env.EnvConfig(task="single", image_hw=hw, image_supersample=s))
        images, state = probe.frames(world, resets)
        xy = state[:, :2]
        t_render = time.time() - t0
        res = probe.fit(keys.stream("fit_probe", args.seed), pcfg, images[:args.resets], xy[:args.resets],
                        images[args.resets:], xy[args.resets:], supersample=s)
        if args.save:
            probe.save(args.save, {**res, keys.FIELD: [keys.record("probe", args.seed, args.resets)]})
        row = {"setting": text, "height": hw[0], "width": hw[1], "supersample": s, **{f"held_{k}": v for k, v in
               res["held_mm"].items()}, "prior_mm_mean": res["prior_mm_mean"], "final_loss": res["loss"][-1],
               "render_s": round(t_render, 1), "train_s": round(time.time() - t0 - t_render, 1)}
        row["head_px_per_5mm"] = float(probe.head_px_per_5mm(hw[0], xy[args.resets:]).mean())
        rows.append(row)
        curves[text] = res["loss"][::50]  # the training loss (normalised L1), every 50th step
        print(f"{text:>10s}: held-out {row['held_mean']:6.1f} mm mean, {row['held_median']:6.1f} median, "
              f"{100 * row['held_within_5mm']:5.1f} % within 5 mm (a blind probe: {row['prior_mm_mean']:.0f} mm); "
              f"render {row['render_s']} s, train {row['train_s']} s", flush=True)
    out = Path(args.out)
    io.write_json(out / "probe.json", {"config": vars(args), "probe": pcfg.__dict__, "rows": rows,
                                       "loss_every_50": curves})
    io.write_csv(out / "probe.csv", rows)


def evaluate(p, args):
    """--eval: a saved probe's error over --demos' frames."""
    from ptejax.data import datasets
    if not args.demos:
        p.error("--eval needs --demos DIR (a dataset with images)")
    params, cfg, norm = probe.load(args.eval)
    if norm is None:
        p.error(f"--eval {args.eval}: saved without its readout's normalisation (xy_norm); retrain it")
    ds = datasets.load(args.demos, keys=["state", "images"])
    if tuple(ds.arrays["images"].shape[2:4]) != (cfg.image_hw[0], 2 * cfg.image_hw[1]):
        p.error(f"--demos {args.demos}: images {ds.arrays['images'].shape[2:4]}, the probe's are "
                f"{cfg.image_hw[0]} x {2 * cfg.image_hw[1]} (H x 2W)")
    res = probe.demo_errors(params, cfg, norm, ds)
    io.write_json(Path(args.out) / "demo_errors.json", {"config": vars(args), **res})
    for k, v in res.items():
        print(f"{k:>14s}: {v['frames']:5d} frames" + (f", {v['mean']:6.1f} mm mean, {v['median']:6.1f} median, "
              f"{100 * v['within_5mm']:5.1f} % within 5 mm" if v["frames"] else ""))


if __name__ == "__main__":
    cli.run(main)

"""Objects the policy never saw, and which box it puts each one in.

    python experiments/unseen_objects.py --policy runs/act_four_img/ckpt        # 50 episodes per object, f = 0
    python experiments/unseen_objects.py --policy P --objects purple_2stud blue_2stud --episodes 100 --f 0 10
    python experiments/unseen_objects.py --policy assets/policy_four_camera --task four --seconds 60 --full

The paper (Sec. 4.5): blue 4-stud and purple 2-stud blocks went to the blue box, green 3-stud and
yellow-green odd-shaped blocks to the yellow box. Here each episode holds ONE object on the table,
at a random four-block slot with a random yaw, in one of the four conditions in turn; the policy
(trained on yellow and blue 2-stud blocks) runs closed loop and the box the object first settles
in (env metrics, frozen at done) is counted, with the failure class (ptejax.sim.metrics) otherwise.
--task four puts the object among three bricks instead, for a four-block policy (unseen.among_bricks): the
bricks two yellow and a blue in half the episodes, a yellow and two blue in the other half, so a policy that
sorts by filling two of each colour sends the object to the box they leave (`leftover`, p_leftover), one that
reads its colour sends it by its colour whatever the bricks (p_colour); bricks_wrong counts episodes with a
brick in the other colour's box.
Only an image policy without the privileged state can be asked this: obs["state"] holds an is_blue
flag, not the colour, so a state policy is refused. Objects of the same shape share one compiled
program. Writes results.json, table.csv, episodes.csv, unseen_objects.png and --videos videos.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import jax
import numpy as np

from ptejax.util import cli, cpu, determinism, io
from ptejax.sim import env, metrics, unseen, scene, tasks
from ptejax.pte import executor
from ptejax.policies import fit, saved
from ptejax.closedloop import rollout, rollout_metrics, sweep

def run_object(name: str, loaded, cfg: env.EnvConfig, args, mcfg) -> dict:
    """All episodes of one object, in fixed-size batches: host dict of per-episode arrays."""
    params, act_cfg, norm = loaded
    shape, color, _ = unseen.OBJECTS[name]
    sys_ = unseen.object_sys(cfg, shape, color)
    spec = saved.spec(args.policy, act_cfg)
    lanes = np.arange(len(args.f) * args.episodes_run)
    f_lane, ep = np.repeat(args.f, args.episodes_run), lanes % args.episodes_run
    keys = sweep.episode_keys(args.seed, ep)
    layout = starts_of(args, args.episodes_run, shape.half[2])
    outs = []
    for s in range(0, len(lanes), args.batch_run):
        idx = np.minimum(np.arange(s, s + args.batch_run), len(lanes) - 1)
        e = ep[idx]
        outs.append(jax.device_get(rollout_metrics.policy_episodes(
            sys_, spec, params, norm, np.asarray(keys)[idx], e % 4, executor.lanes(f_lane[idx], args.m),
            sys_.cfg.max_steps, mcfg, starts=tuple(np.asarray(a)[e] for a in layout))))
    out = {k: np.concatenate([o[k] for o in outs])[:len(lanes)] for k in outs[0]}
    x0 = np.asarray(layout[0])[ep, 0, 0]
    boxes = np.stack([unseen.box_colour(out["box"][:, j], out["swapped"]) for j in range(out["box"].shape[1])], 1)
    colours = np.where(out["block_color"] == tasks.BLUE, "blue", "yellow")  # (B, N) the design's, block 0's: the leftover
    return out | {"episode": ep, "f": f_lane, "object": np.full(len(lanes), name),  # f: out's is [arm, grip]
                  "box_colour": boxes[:, 0], "x0": x0, "near_box": unseen.near_box(out["box"][:, 0], x0),
                  "leftover": colours[:, 0] if args.task == "four" else np.full(len(lanes), "none"),
                  "bricks_wrong": ((boxes[:, 1:] != "none") & (boxes[:, 1:] != colours[:, 1:])).sum(1)}


def starts_of(args, n: int, half_z: float) -> tuple:
    """The episodes' block starts: the object alone (--layout), or among three bricks (--task four)."""
    key = jax.random.PRNGKey(args.seed + 1)
    return unseen.among_bricks(key, n, half_z) if args.task == "four" else unseen.layouts(key, n, half_z, args.layout)


def table(results: dict, fs: list[int]) -> list[dict]:
    """Counts of the box each object went to, per f, beside the paper's choice; two exact binomial tests
    over the episodes that reached a box: the colour of the box (p_colour, against 1/2) and whether it
    was the box on the object's own side of the table (p_side: a policy that sorts by where, not what); among
    bricks, a third, whether it was the box the bricks left (p_leftover), and the episodes boxed in each design."""
    rows = []
    for name, out in results.items():
        for f in fs:
            sel = out["f"] == f
            counts = {b: int((out["box_colour"][sel] == b).sum()) for b in unseen.BOXES}
            fails = metrics.counts(out["class"][sel & (out["box_colour"] == "none")])
            boxed, near = counts["yellow"] + counts["blue"], int(out["near_box"][sel].sum())
            left = int((sel & (out["box_colour"] == out["leftover"])).sum())
            rows.append({"object": name, "colour": unseen.OBJECTS[name][1], "studs": unseen.OBJECTS[name][0].studs, "f": f,
                         "episodes": int(sel.sum()), **{f"{b}_box": c for b, c in counts.items()},
                         "paper_box": unseen.OBJECTS[name][2],
                         "p_colour": io.binomial_p(counts["yellow"], boxed) if boxed else None,
                         "near_box": near, "p_side": io.binomial_p(near, boxed) if boxed else None,
                         "leftover_box": left, "p_leftover": io.binomial_p(left, boxed) if boxed else None,
                         **{f"boxed_leftover_{c}": int((sel & (out["leftover"] == c) & (out["box_colour"] != "none")).sum())
                            for c in ("yellow", "blue")},
                         "bricks_wrong": int((out["bricks_wrong"][sel] > 0).sum()),
                         **{f"none_{k}": v for k, v in fails.items() if k != "success"}})
    return rows


def print_table(rows: list[dict], task: str = "single") -> None:
    """One line per (object, f); among bricks (task four) also the box the bricks left and bricks mis-sorted."""
    four = task == "four"
    print(f"{'object':>20} {'f':>3} | {'yellow box':>10} {'blue box':>9} {'neither':>8} {'p colour':>8} | "
          f"{'own side':>8} {'p side':>7} | " + (f"{'leftover':>8} {'p left':>7} {'boxed (left Y/B)':>16} {'bricks wrong':>12} | " if four else "") + "paper")
    for r in rows:
        print(f"{r['object']:>20} {r['f']:>3} | {r['yellow_box']:>10} {r['blue_box']:>9} {r['none_box']:>8} "
              f"{sweep.fmt(r['p_colour'], '.3g'):>8} | {r['near_box']:>8} {sweep.fmt(r['p_side'], '.3g'):>7} | "
              + (f"{r['leftover_box']:>8} {sweep.fmt(r['p_leftover'], '.3g'):>7} "
                 f"{str(r['boxed_leftover_yellow']) + ' / ' + str(r['boxed_leftover_blue']):>16} {r['bricks_wrong']:>12} | " if four else "")
              + f"{r['paper_box']} box")


def plot(rows: list[dict], path: Path) -> None:
    """Stacked bars: share of episodes per box, per object (first f)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    rows = [r for r in rows if r["f"] == rows[0]["f"]]
    fig, ax = plt.subplots(figsize=(8, 4))
    names = [f"{r['object']}\n(paper: {r['paper_box']})" for r in rows]
    bottom = np.zeros(len(rows))
    for b, colour in zip(unseen.BOXES, ("gold", "royalblue", "lightgray")):
        v = np.array([100 * r[f"{b}_box"] / max(r["episodes"], 1) for r in rows])
        ax.bar(names, v, bottom=bottom, color=colour, label=f"{b} box" if b != "none" else "neither box")
        bottom += v
    ax.set_ylabel(f"episodes (%), f = {rows[0]['f']}")
    ax.tick_params(axis="x", labelsize=7)
    ax.legend(fontsize=8)
    fig.tight_layout()
    io.save_figure(fig, path)


def object_video(name: str, loaded, cfg: env.EnvConfig, args, out: Path) -> None:
    """Episode 0 of one object at the first f, as an MP4 (ptejax.studies.video's writer and policy step)."""
    from ptejax.studies import video
    params, act_cfg, norm = loaded
    shape, color, _ = unseen.OBJECTS[name]
    sys_ = unseen.object_sys(cfg, shape, color)
    key = sweep.episode_keys(args.seed, [0])[0]
    start = tuple(a[0] for a in starts_of(args, 1, shape.half[2]))
    spec = saved.spec(args.policy, act_cfg)
    carry = jax.jit(lambda k, s: rollout.init(sys_, spec, k, 0, s))(key, start)
    aux = (params, norm, jax.tree.map(lambda x: x[0], executor.lanes([args.f[0]], args.m)))
    label = f"{name} | basic | PTE f={args.f[0]}"
    video.write(out, sys_, video.PolicyStep(spec), aux, carry, carry.state, label, sys_.cfg.max_steps,
                video.VideoConfig())


def parse():
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", required=True, help="an image policy without state (train_act.py --images --no-state)")
    p.add_argument("--objects", nargs="+", default=list(unseen.OBJECTS), choices=list(unseen.OBJECTS))
    p.add_argument("--episodes", type=cli.int_at_least(1), default=50, help="episodes per object and f")
    p.add_argument("--f", type=cli.int_at_least(0), nargs="+", default=[0])
    p.add_argument("--m", type=cli.finite(), default=0.05)
    p.add_argument("--seconds", type=cli.positive(), default=30.0, help="episode length (s)")
    p.add_argument("--batch", type=cli.int_at_least(1), default=256, help="lanes per jitted batch (a multiple of the device count)")
    p.add_argument("--task", default="single", choices=("single", "four"),
                   help="the scene: the object alone (a single-block policy), or among three bricks (a four-block policy)")
    p.add_argument("--layout", default="four", choices=unseen.LAYOUTS,
                   help="with --task single, where the object starts: four-block slots (the paper's scene) or a single block's region")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--videos", type=cli.int_at_least(0), default=len(unseen.OBJECTS), help="videos of the first N objects (0: none)")
    p.add_argument("--full", action="store_true", help="on a CPU, run the whole configuration anyway")
    p.add_argument("--out", default="runs/unseen_objects")
    return p.parse_args()


def check_policy(path: str, act_cfg) -> None:
    """Refuse a policy that reads the privileged state or no images."""
    if not act_cfg.reads_images or act_cfg.reads_state:
        raise SystemExit(f"{path}: reads images {act_cfg.reads_images}, reads the privileged state {act_cfg.reads_state}. "
                         "Unseen colours test what a policy reads from its cameras; one that reads the privileged "
                         "state (its is_blue flag) cannot be asked. Train one with train_act.py --images --no-state.")


def sizes(args) -> None:
    """Set args.episodes_run (2 on a CPU unless --full) and args.batch_run (a multiple of the device count)."""
    small = jax.default_backend() == "cpu" and not args.full
    args.episodes_run = min(args.episodes, 2) if small else args.episodes
    n_dev, lanes = len(jax.devices()), len(args.f) * args.episodes_run
    args.batch_run = min(max(n_dev, args.batch - args.batch % n_dev), -(-lanes // n_dev) * n_dev)
    if small:
        print(f"CPU backend: {args.episodes_run} episodes per object (not {args.episodes}); --full for all of it")


def write(outdir: Path, args, results: dict, rows: list[dict], walls: dict) -> None:
    """results.json, table.csv, episodes.csv and the plot."""
    spec = {k: {"shape": v[0], "colour": v[1], "rgba": scene.COLORS[v[1]], "paper_box": v[2]}
            for k, v in unseen.OBJECTS.items() if k in args.objects}
    config = {**vars(args), "device": jax.devices()[0].device_kind, "n_devices": len(jax.devices()),
              "wall_s": walls, "objects_spec": spec}
    io.write_json(outdir / "results.json", {"config": config, "table": rows})
    io.write_csv(outdir / "table.csv", rows)
    eps = [{"object": str(o["object"][i]), "f": int(o["f"][i]), "episode": int(o["episode"][i]),
            "condition": int(o["condition"][i]), "box": str(o["box_colour"][i]), "x0": float(o["x0"][i]),
            "near_box": bool(o["near_box"][i]), "leftover": str(o["leftover"][i]), "bricks_wrong": int(o["bricks_wrong"][i]),
            "class": metrics.CLASSES[int(o["class"][i])], "stalled": bool(o["stalled"][i]),
            "grasp_drop": bool(o["grasp_drop"][i]), "off_table": bool(o["off_table"][i]),
            "ejected": bool(o["ejected"][i]), "blowup": bool(o["blowup"][i])}
           for o in results.values() for i in range(len(o["f"]))]
    io.write_csv(outdir / "episodes.csv", eps)
    plot(rows, outdir / "unseen_objects.png")


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    determinism.deterministic_gpu_ops()  # outcomes that do not depend on the batch (ptejax/util/determinism.py)
    args = parse()
    fit.check_saved(args.policy, args.task)
    loaded = saved.load(args.policy)
    check_policy(args.policy, loaded[1])
    sizes(args)
    cfg = env.EnvConfig(task=args.task, **loaded[1].env_images, max_seconds=args.seconds)
    results, walls, outdir = {}, {}, Path(args.out)
    for name in args.objects:
        t0 = time.time()
        results[name] = run_object(name, loaded, cfg, args, metrics.MetricsConfig())
        walls[name] = time.time() - t0
        print(f"{name}: {len(args.f) * args.episodes_run} episodes in {walls[name]:.0f} s incl. compile", flush=True)
        rows = table(results, args.f)
        write(outdir, args, results, rows, walls)  # after each object: a cut-short run keeps what it did
    print_table(rows, args.task)
    for name in args.objects[:args.videos]:
        object_video(name, loaded, cfg, args, outdir / f"{name}.mp4")
    print(f"wrote {outdir}/results.json, table.csv, episodes.csv, unseen_objects.png"
          + (f" and {min(args.videos, len(args.objects))} videos" if args.videos else ""))


if __name__ == "__main__":
    cli.run(main)

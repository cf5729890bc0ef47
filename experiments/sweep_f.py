"""Reproduce the paper's Table 1: a sweep over the proleptic variable f as ONE vmapped rollout.

    python experiments/sweep_f.py                       # shipped camera policy, f = 0 5 10 15 20, 100 episodes each
    python experiments/sweep_f.py --policy assets/policy  # the state-only policy (reads the simulator's state): fast
    python experiments/sweep_f.py --f 0 10 --episodes 8 --policy runs/act_small/ckpt

Every (f, episode) pair is one lane of a single jitted, device-sharded program
(render -> ACT -> PTE ensembler -> physics, `lax.scan` over control steps). Writes
results.json (config + per-f table), episodes.csv, table.csv, sweep.png and one video per f.
On a CPU, without --full, it runs a small version and says how long the default would take.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import numpy as np

from ptejax.util import cli, cpu, determinism, distributed, io
from ptejax.sim import env
from ptejax.policies import fit, saved
from ptejax.closedloop import evaluate, rollout, sweep

DEFAULT_POLICY = Path(__file__).resolve().parent.parent / "assets" / "policy_e2e"  # ACT on its cameras + arm pose
PAPER = {0: (7.274, 100), 5: (5.480, 100), 10: (4.024, 100), 15: (3.214, 95), 20: (2.418, 75)}


def run(policy_path: str, fs: list[int], episodes: int, task: str, condition: str, m: float, seed: int,
        variants=("pte",), purpose: str = "eval"):
    """Run the whole sweep (variant x f x episode lanes) as one program; returns (per-episode arrays, wall s, world)."""
    params, act_cfg, norm = saved.load(policy_path)
    world = env.make(env.EnvConfig(task=task, **act_cfg.env_images))
    lay = sweep.layout(variants, fs, episodes)
    t0 = time.time()
    out = rollout.policy_episodes(world, saved.spec(policy_path, act_cfg), params, norm,
                                  sweep.episode_keys(seed, lay["episode"], purpose), sweep.conditions(lay["episode"], condition),
                                  sweep.lanes(lay, m), world.cfg.max_steps)
    out = jax.tree.map(lambda x: np.asarray(x)[:lay["n"]], out)
    out["f"], out["variant"], out["episode"] = (lay[k][:lay["n"]] for k in ("f", "variant", "episode"))
    return out, time.time() - t0, world


def print_table(rows: list[dict]) -> None:
    """Table 1 layout, with the paper's numbers beside ours."""
    print(f"{'f':>3} | {'elapsed time (s)':>17} | {'success (95% CI)':>22} | {'speed-up':>8} | paper: time, success")
    for r in rows:
        paper = PAPER.get(r["f"])
        ps = f"{paper[0]:.3f} s, {paper[1]} %" if paper else "-"
        t = f"{sweep.fmt(r['time_mean_s'], '7.3f', '      -')} ± {sweep.fmt(r['time_std_s'], '5.3f', '    -')}"
        placed = f" placed {100 * r['placed']:5.1f} %" if r.get("placed") is not None else ""
        bad = f" | NON-FINITE ACTIONS in {r['bad_action']} of {r['episodes']} lanes" if r.get("bad_action") else ""
        print(f"{r['f']:>3} | {t}   | {100 * r['success']:5.1f} % [{100 * r['success_lo']:4.1f}, "
              f"{100 * r['success_hi']:5.1f}]{placed} | {sweep.fmt(r['speedup'], '7.2f', '      -')}x | {ps}{bad}")
    print("times are over successful episodes only")


def plot(rows: list[dict], path: Path) -> None:
    """Elapsed time and success rate against f, one line per variant."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(6, 4.6))
    ax2 = ax.twinx()
    for v in dict.fromkeys(r["variant"] for r in rows):
        rs = [r for r in rows if r["variant"] == v]
        f = [r["f"] for r in rs]
        nan = lambda x: float("nan") if x is None else x
        ax.errorbar(f, [nan(r["time_mean_s"]) for r in rs], yerr=[nan(r["time_std_s"]) or 0 for r in rs],
                    marker="o", label=f"sim {v}: time (successes)")
        s = np.array([100 * r["success"] for r in rs])
        err = np.array([[100 * (r["success"] - r["success_lo"]), 100 * (r["success_hi"] - r["success"])] for r in rs]).T
        ax2.errorbar(f, s, yerr=err, ls=":", marker="s", capsize=3, label=f"sim {v}: success (95 % CI)")
    ax.plot(list(PAPER), [p[0] for p in PAPER.values()], "k--", marker="x", label="paper: time")
    ax2.plot(list(PAPER), [p[1] for p in PAPER.values()], "k:", marker="+", label="paper: success")
    ax.set_xlabel("proleptic variable f (steps)")
    ax.set_ylabel("elapsed time of successful episodes (s)")
    ax2.set_ylabel("success (%)")
    ax2.set_ylim(0, 105)
    fig.tight_layout(rect=(0, 0.16, 1, 1))
    fig.legend(loc="lower center", ncol=3, fontsize=7)
    io.save_figure(fig, path)


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    determinism.deterministic_gpu_ops()  # outcomes that do not depend on the batch (ptejax/util/determinism.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=str(DEFAULT_POLICY), help="checkpoint folder (default: the shipped camera policy; assets/policy: state-only)")
    p.add_argument("--f", type=cli.int_at_least(0), nargs="+", default=[0, 5, 10, 15, 20])
    p.add_argument("--episodes", type=cli.int_at_least(1), default=100, help="episodes per f")
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--condition", default="basic", choices=list(env.CONDITIONS) + ["all"])
    p.add_argument("--m", type=cli.finite(), default=0.05, help="ensemble weight slope (paper: 0.05)")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--purpose", default="eval", choices=sweep.PURPOSES,
                   help="whose resets: eval (tables) or select (choosing among candidates, apart from every eval seed)")
    p.add_argument("--videos", type=cli.int_at_least(0), default=1, help="videos per f (0: none)")
    p.add_argument("--variants", nargs="+", default=["pte"], choices=sweep.VARIANTS,
                   help="pte (the paper) and/or grip_now (extension: grippers follow the f = 0 ensemble while "
                        "the poses look f steps ahead); all variants run in the same program")
    p.add_argument("--grip-now", action="store_true", help="shorthand for --variants grip_now")
    p.add_argument("--full", action="store_true", help="on a CPU, run the full default anyway")
    p.add_argument("--allow-bad-actions", action="store_true",
                   help="exit 0 even if a lane's policy emitted non-finite actions (by default: exit status 3)")
    p.add_argument("--out", default="runs/sweep_f")
    args = p.parse_args()
    distributed.initialize()  # several hosts (docs/multihost.md): all run the sweep's lanes, process 0 writes
    say = print if distributed.is_main() else (lambda *a, **k: None)
    if args.grip_now:
        args.variants = ["grip_now"]
    if args.videos < 0:
        p.error(f"--videos {args.videos}: must be >= 0")
    if not Path(args.policy).exists():
        p.error(f"--policy {args.policy}: no such file or folder")
    try:
        fit.check_saved(args.policy, args.task)
        _, act_cfg, _ = saved.load(args.policy)
        sweep.validate(args.f, args.m, args.episodes, act_cfg.chunk)
        if args.purpose == "eval":
            evaluate.check_policy(args.policy, args.seed)  # never on resets it was trained on
    except ValueError as e:
        p.error(str(e))
    on_cpu = jax.default_backend() == "cpu"
    small = on_cpu and not args.full and args.episodes * len(args.f) * len(args.variants) > 16
    episodes = 2 if small else args.episodes
    if small:
        say(f"CPU backend: running a small sweep ({len(args.f)} f x {episodes} episodes) instead of "
            f"{len(args.f)} x {args.episodes}; pass --full for the whole default.")
    out, wall, world = run(args.policy, args.f, episodes, args.task, args.condition, args.m, args.seed,
                           args.variants, args.purpose)
    lanes = len(args.variants) * len(args.f) * episodes
    steps = lanes * world.cfg.max_steps
    say(f"{lanes} episodes x {world.cfg.max_steps} steps in {wall:.1f} s incl. compile "
        f"on {jax.devices()[0].device_kind} x {len(jax.devices())} ({jax.process_count()} process(es))")
    if not distributed.is_main():
        return
    if small:
        full_s = wall * args.episodes / episodes
        print(f"the full default on this machine: at most ~{full_s / 60:.0f} min (an upper bound: it scales this run's time, compile included)")
    rows = [r for v in args.variants for r in sweep.table(out, args.f, v)]
    for v in args.variants:
        print(f"variant {v}:")
        print_table([r for r in rows if r["variant"] == v])
    outdir = Path(args.out)
    config = {**vars(args), "episodes_run": episodes, "device": jax.devices()[0].device_kind,
              "n_devices": len(jax.devices()), "n_processes": jax.process_count(), "wall_s": wall,
              "closed_loop_steps": steps, "bad_action_lanes": sweep.bad_action_lanes(out),
              "max_steps": world.cfg.max_steps, "ctrl_hz": world.cfg.ctrl_hz}
    io.write_json(outdir / "results.json", {"config": config, "table": rows, "paper": PAPER})
    io.write_csv(outdir / "table.csv", rows)
    io.write_csv(outdir / "episodes.csv", sweep.episode_rows(out))
    plot(rows, outdir / "sweep.png")
    if (code := sweep.bad_action_exit(rows, args.allow_bad_actions, "sweep_f.py")):  # NaN/inf actions failed the run
        sys.exit(code)
    if args.videos and args.purpose == "eval":  # videos replay evaluation episodes
        from ptejax.studies import video
        for f in args.f:
            video.policy_video(args.policy, args.task, args.condition, f, args.m, args.seed,
                               outdir / f"episode_f{f:02d}.mp4")
    print(f"wrote {outdir}/results.json, table.csv, episodes.csv, sweep.png" + (", videos" if args.videos else ""))


if __name__ == "__main__":
    cli.run(main)

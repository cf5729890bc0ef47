"""Faster than the demonstrator, compared: adaptive PTE and rival speed-up methods on the same episodes.

    python experiments/compare_speedups.py                          # shipped policy, the full default set, 100 episodes
    python experiments/compare_speedups.py --preset cpu --episodes 8
    python experiments/compare_speedups.py --methods pte:f=0 pte:f=10 adaptive:caps=grip,fmax=20 naive:r=2
    python experiments/compare_speedups.py --control v_max=2,w_max=6,qd_max=6.28 --control-methods pte:f=0 pte:f=10
    python experiments/compare_speedups.py --methods pte:f=0 --policies runs/ds2/ckpt runs/ds3/ckpt --policy-methods pte:f=0 pte:f=5
    python experiments/compare_speedups.py --merge runs/a runs/b --out runs/ab  # runs split across processes, one table

Settings are `METHOD:key=value,...` (ptejax/studies/speedups.py): pte, grip_now, adaptive (ptejax/pte/schedules.py),
chunked, naive. All settings of one (policy, env) run as ONE program; every policy and env sees the
same episode keys (those of sweep_f), so the rows are paired. Writes results.json (config + table),
table.csv, episodes.csv, pareto.png (speed-up against success, 95 % intervals) and, with --videos,
one video of the fastest successful setting of each method.
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from pathlib import Path

import jax

from ptejax.util import cli, cpu, determinism, io
from ptejax.sim import control, env
from ptejax.policies import fit, saved
from ptejax.studies import speedups

DEFAULT_POLICY = Path(__file__).resolve().parent.parent / "assets" / "policy"
PRESETS = {  # adaptive parameters after small CPU runs (docs/speedups.md); rise = 1 unless given
    "gpu": ["pte:f=0", "pte:f=3", "pte:f=5", "pte:f=10", "pte:f=15", "pte:f=20", "grip_now:f=5", "grip_now:f=10",
            "adaptive:caps=grip,fmax=10", "adaptive:caps=grip,fmax=15", "adaptive:caps=grip,fmax=20",
            "adaptive:caps=grip,fmax=24,margin=6", "adaptive:caps=grip,fmax=20,fmin=3",
            "adaptive:caps=grip,fmax=20,rise=3", "adaptive:caps=grip,fmax=15,grip=0",
            "adaptive:caps=speed,fmax=20,speed=0.5", "adaptive:caps=speed,fmax=20,speed=0.7",
            "adaptive:caps=speed,fmax=24,speed=1.0",
            "adaptive:caps=grip+speed,fmax=24,margin=6,speed=0.7", "adaptive:caps=grip+speed,fmax=20,speed=0.5",
            "adaptive:caps=spread,fmax=20,spread=0.03", "adaptive:caps=spread,fmax=20,spread=0.05",
            "adaptive:caps=calm,fmax=20,calm=0.03", "adaptive:caps=calm,fmax=20,calm=0.02,rise=3",
            "adaptive:caps=grip+calm,fmax=24,fmin=2,calm=0.03",
            "chunked:n=25", "chunked:n=10", "chunked:n=5", "naive:r=2", "naive:r=3", "naive:r=2,n=5", "naive:r=3,n=4"],
    "cpu": ["pte:f=0", "pte:f=5", "pte:f=10", "grip_now:f=10", "adaptive:caps=grip,fmax=10",
            "adaptive:caps=speed,fmax=20,speed=0.5", "adaptive:caps=grip+speed,fmax=24,margin=6,speed=0.7",
            "adaptive:caps=calm,fmax=20,calm=0.03", "adaptive:caps=spread,fmax=20,spread=0.03",
            "chunked:n=25", "naive:r=2"],
}
CONTROL_METHODS = ["pte:f=0", "pte:f=5", "pte:f=10", "pte:f=20", "adaptive:caps=grip,fmax=20",
                   "adaptive:caps=speed,fmax=20,speed=1.0", "naive:r=2"]


def parse_control(text: str) -> control.ControlConfig:
    """'v_max=2,w_max=6,qd_max=6.28' -> ControlConfig with those limits raised."""
    allowed = ("v_max", "w_max", "qd_max")
    kw = {}
    for item in filter(None, text.split(",")):
        key, _, val = item.partition("=")
        if key not in allowed:
            raise ValueError(f"--control {text!r}: {key!r}; allowed keys {list(allowed)}")
        kw[key] = float(val)
        if not kw[key] > 0:
            raise ValueError(f"--control {key}={val}: must be > 0")
    return control.ControlConfig(**kw)


def run_block(world, pol, path, settings, args, tags) -> tuple[list, list, float]:
    """One (policy at `path`, env): its settings as one program -> (table rows, episode rows, wall s)."""
    params, act_cfg, norm = pol
    t0 = time.time()
    out = speedups.run(world, saved.spec(path, act_cfg), params, norm, settings, args.episodes,
                       args.seed, args.condition)
    wall = time.time() - t0
    print(f"{tags}: {len(settings)} settings x {args.episodes} episodes in {wall:.1f} s incl. compile")
    return speedups.rows(out, settings, **tags), speedups.episode_rows(out, settings, **tags), wall


def print_table(table: list[dict]) -> None:
    """The comparison, one row per (policy, control, setting)."""
    f = lambda x, s, none="-": none if x is None else format(x, s)
    print(f"{'policy':<14} {'control':<9} {'setting':<50} {'time (s)':>13} {'speed-up':>8} {'success (95% CI)':>21}"
          f" {'f mean':>6}  failures")
    for r in table:
        fails = ", ".join(f"{k[5:]} {v}" for k, v in r.items() if k.startswith("fail_") and v)
        print(f"{r['policy'][:14]:<14} {r['control'][:9]:<9} {r['setting'][:50]:<50} "
              f"{f(r['time_mean_s'], '6.2f'):>6} ± {f(r['time_std_s'], '4.2f'):>4} {f(r['speedup'], '7.2f'):>7}x "
              f"{100 * r['success']:5.1f} % [{100 * r['success_lo']:4.1f}, {100 * r['success_hi']:5.1f}]"
              f" {f(r['f_mean'], '6.1f'):>6}  {fails}")
    print("times and f mean are over successful episodes only")


def plot(table: list[dict], path: Path) -> None:
    """Speed-up against success, one point per setting, 95 % Wilson bars; colour = method."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 6))
    methods = list(dict.fromkeys(r["method"] for r in table))
    groups = list(dict.fromkeys((r["policy"], r["control"]) for r in table))
    colours = plt.get_cmap("tab10")
    for r in table:
        if r["speedup"] is None:
            continue
        s = 100 * r["success"]
        err = [[s - 100 * r["success_lo"]], [100 * r["success_hi"] - s]]
        ax.errorbar(s, r["speedup"], xerr=err, fmt="osD^v<>"[groups.index((r["policy"], r["control"])) % 7],
                    color=colours(methods.index(r["method"]) % 10), capsize=2, ms=5, alpha=0.8)
        ax.annotate(r["setting"].split(":", 1)[-1][:28], (s, r["speedup"]), fontsize=5, alpha=0.7,
                    xytext=(3, 2), textcoords="offset points")
    for i, m in enumerate(methods):
        ax.plot([], [], "o", color=colours(i % 10), label=m)
    for j, g in enumerate(groups):
        ax.plot([], [], "osD^v<>"[j % 7], color="grey", label=f"{g[0]} / {g[1]}")
    ax.axhline(3.0, color="k", ls=":", lw=0.8)
    ax.set(xlabel="success (%), 95 % Wilson interval", ylabel="speed-up vs PTE f = 0 (time of successes)",
           xlim=(-3, 103))
    ax.legend(fontsize=7, loc="upper right")
    ax.grid(alpha=0.3)
    fig.tight_layout()
    io.save_figure(fig, path)


def videos(table, blocks, args, outdir: Path) -> None:
    """The fastest successful setting of each method: its first successful episode."""
    from ptejax.studies import video
    for r in speedups.fastest(table):
        world, path, settings, eps = blocks[(r["policy"], r["control"])]
        params, act_cfg, norm = saved.load(path)
        s = next(s for s in settings if s.text == r["setting"])
        ep = next(e["episode"] for e in eps if e["setting"] == s.text and e["success"])
        name = f"{r['policy']}_{r['control']}_{s.text}".replace(":", "_").replace(",", "_").replace("=", "")
        video.policy_video_of(world, params, act_cfg, norm, args.condition, 0, 0.05, args.seed,
                              outdir / f"{name[:120]}.mp4", episode=ep, lane=speedups.one_lane(s, act_cfg.chunk),
                              label=f"{r['policy']} {r['control']} {s.text}", spec=saved.spec(path, act_cfg))


def merge(p, runs: list[str], outdir: Path) -> None:
    """One table, episodes.csv and Pareto plot from runs that share their reference setting and episodes."""
    results = []
    for run in runs:
        try:
            results.append(json.loads((Path(run) / "results.json").read_text()))
        except (OSError, ValueError) as e:
            p.error(f"--merge {run}: {e}")
    try:
        table = speedups.merge_tables([r["table"] for r in results])
    except ValueError as e:
        p.error(f"--merge: {e}")
    seen, episodes = set(), []
    for run in runs:
        with open(Path(run) / "episodes.csv", newline="") as f:
            rows = list(csv.DictReader(f))
        for e in rows:
            if (k := (e["policy"], e["control"], e["setting"], e["episode"])) not in seen:
                seen.add(k)
                episodes.append(e)
    io.write_json(outdir / "results.json", {"config": {"merged_from": runs, "configs": [r["config"] for r in results]},
                                            "table": table})
    io.write_csv(outdir / "table.csv", table)
    io.write_csv(outdir / "episodes.csv", episodes)
    plot(table, outdir / "pareto.png")
    print_table(table)
    print(f"wrote {outdir}/results.json, table.csv, episodes.csv, pareto.png (merged from {len(runs)} runs)")


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    determinism.deterministic_gpu_ops()  # outcomes that do not depend on the batch (ptejax/util/determinism.py)
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", default=str(DEFAULT_POLICY), help="the policy whose PTE f = 0 is the reference")
    p.add_argument("--preset", default="gpu", choices=sorted(PRESETS), help="the settings when --methods is not given")
    p.add_argument("--methods", nargs="+", default=None, help="settings METHOD:key=value,... (default: --preset)")
    p.add_argument("--control", default=None, help="raised controller limits, e.g. v_max=2,w_max=6,qd_max=6.28")
    p.add_argument("--control-methods", nargs="+", default=CONTROL_METHODS, help="settings run with --control")
    p.add_argument("--policies", nargs="*", default=[], help="more policies (e.g. retrained on downsampled demos)")
    p.add_argument("--policy-methods", nargs="+", default=["pte:f=0"], help="settings run with each of --policies")
    p.add_argument("--episodes", type=cli.int_at_least(1), default=100, help="episodes per setting")
    p.add_argument("--task", default="single", choices=sorted(env.TASKS))
    p.add_argument("--condition", default="basic", choices=list(env.CONDITIONS) + ["all"])
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--seconds", type=cli.positive(), default=None, help="episode horizon (default: the env's, 15 s single)")
    p.add_argument("--videos", action="store_true", help="a video of the fastest successful setting of each method")
    p.add_argument("--out", default="runs/compare_speedups")
    p.add_argument("--merge", nargs="+", default=None, metavar="RUN",
                   help="no rollouts: merge the results of runs on the same episodes (split across processes) into --out")
    args = p.parse_args()
    if args.merge:
        return merge(p, args.merge, Path(args.out))
    if args.episodes < 1 or (args.seconds is not None and not args.seconds > 0):
        p.error(f"--episodes {args.episodes} must be >= 1 and --seconds {args.seconds} > 0")
    policies = {}
    for path in [args.policy] + args.policies:
        if not Path(path).exists():
            p.error(f"policy {path}: no such file or folder")
        try:
            fit.check_saved(path, args.task)
            policies[path] = saved.load(path)
        except ValueError as e:
            p.error(f"policy {path}: {e}")
    base = policies[args.policy]
    k = base[1].chunk
    try:
        parse = lambda texts, kk: [speedups.parse(t, kk) for t in texts]
        settings = parse(["pte:f=0"] + [m for m in args.methods or PRESETS[args.preset] if m != "pte:f=0"], k)
        ctrl = parse_control(args.control) if args.control else None
        ctrl_settings = parse(args.control_methods, k) if ctrl else []
        extra = {path: parse(args.policy_methods, policies[path][1].chunk) for path in args.policies}
    except ValueError as e:
        p.error(str(e))
    make = lambda pol, c=control.ControlConfig(): env.make(env.EnvConfig(task=args.task, **pol[1].env_images, control=c,
                                                                     max_seconds=args.seconds))
    name = lambda path: Path(path).stem if Path(path).name != "ckpt" else Path(path).parent.name
    jobs = [(make(base), args.policy, settings, {"policy": name(args.policy), "control": "default"})]
    if ctrl:
        jobs.append((make(base, ctrl), args.policy, ctrl_settings, {"policy": name(args.policy), "control": "raised"}))
    jobs += [(make(policies[path]), path, extra[path], {"policy": name(path), "control": "default"})
             for path in args.policies]
    outdir = Path(args.out)
    table, episodes, blocks, walls = [], [], {}, []
    for i, (world, path, ss, tags) in enumerate(jobs):
        rows, eps, wall = run_block(world, policies[path], path, ss, args, tags)
        table, episodes = speedups.add_speedup(table + rows, (table + rows)[0]), episodes + eps
        walls.append(wall)
        blocks[(tags["policy"], tags["control"])] = (world, path, ss, eps)
        config = {**vars(args), "settings": [s.text for s in settings], "control_limits": repr(ctrl),
                  "readers": {path: saved.reader(saved.spec(path, pol[1])) for path, pol in policies.items()},
                  "device": jax.devices()[0].device_kind, "n_devices": len(jax.devices()), "wall_s": walls,
                  "reference": table[0]["setting"], "max_steps": jobs[0][0].cfg.max_steps,
                  "blocks_done": f"{i + 1} of {len(jobs)}"}  # written after each program: a cut job keeps its rows
        io.write_json(outdir / "results.json", {"config": config, "table": table})
        io.write_csv(outdir / "table.csv", table)
        io.write_csv(outdir / "episodes.csv", episodes)
    print_table(table)
    plot(table, outdir / "pareto.png")
    if args.videos:
        videos(table, blocks, args, outdir)
    print(f"wrote {outdir}/results.json, table.csv, episodes.csv, pareto.png" + (", videos" if args.videos else ""))


if __name__ == "__main__":
    main()

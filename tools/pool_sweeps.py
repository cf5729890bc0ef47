"""Pool sweep_f runs of several evaluation seeds into one Table 1 (ptejax/studies/pooled.py), with a plot.

    python tools/pool_sweeps.py results/X/teleop_s0 results/X/teleop_s1 --out results/X/pooled

Each RUN is a sweep_f output folder (episodes.csv, results.json); runs of one seed may hold other f values
(an episode given twice is refused). Writes OUT/table.csv (per variant and f:
episodes, success and placed with 95 % Wilson intervals, time over successes and over all episodes, a
failure charged the horizon, speed-ups both ways), OUT/table.md (beside the paper's row) and OUT/table1.png.
"""
import argparse
import csv
import json
import sys
from pathlib import Path

from ptejax.util import io
from ptejax.studies import pooled


def plot(rows, paper, path):
    """Success with intervals and both times against f, the paper's beside."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for v in sorted({r["variant"] for r in rows}):
        rs = [r for r in rows if r["variant"] == v]
        f = [r["f"] for r in rs]
        pooled.errorbar_success(a1, rs, f"ours ({v})")
        a2.plot(f, [r["time_success_s"] or float("nan") for r in rs], marker="o", label=f"ours ({v}), successes")
        a2.plot(f, [r["time_all_s"] for r in rs], marker="x", ls="--", label=f"ours ({v}), all episodes")
    if paper:
        pf = sorted(int(k) for k in paper)
        a1.plot(pf, [paper[str(k)][1] for k in pf], "k^:", label="paper")
        a2.plot(pf, [paper[str(k)][0] for k in pf], "k^:", label="paper")
    a2.set(xlabel="proleptic variable f (steps)", ylabel="elapsed time (s)")
    pooled.finish(fig, (a1, a2), path)


def markdown(rows, paper) -> str:
    """The pooled table beside the paper's row."""
    pct = lambda x: f"{100 * x:.1f}"
    out = ["| f | episodes (seeds) | success % [95 % CI] | placed % | time, successes (s) | time, all (s) | speed-up | paper: time, success |",
           "|---:|---|---|---:|---:|---:|---:|---|"]
    for r in rows:
        p = paper.get(str(r["f"]))
        t = f"{r['time_success_s']:.2f} ± {r['time_success_std_s']:.2f}" if r["time_success_s"] else "-"
        out.append(f"| {r['f']} | {r['episodes']} ({r['seeds']}) | {pct(r['success'])} [{pct(r['success_lo'])}, "
                   f"{pct(r['success_hi'])}] | {pct(r['placed'])} | {t} | {r['time_all_s']:.2f} | "
                   f"{r['speedup']:.2f}x | {f'{p[0]} s, {p[1]} %' if p else '-'} |" if r["speedup"] else
                   f"| {r['f']} | {r['episodes']} ({r['seeds']}) | {pct(r['success'])} | {pct(r['placed'])} | - | "
                   f"{r['time_all_s']:.2f} | - | {f'{p[0]} s, {p[1]} %' if p else '-'} |")
    return "\n".join(out) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="sweep_f output folders, one per evaluation seed")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)
    runs, horizon, paper = {}, None, {}
    for run in args.runs:
        try:
            res = json.loads((Path(run) / "results.json").read_text())
            with open(Path(run) / "episodes.csv", newline="") as f:
                rows = list(csv.DictReader(f))
        except (OSError, json.JSONDecodeError) as e:
            print(f"pool_sweeps.py: {run}: {e}; expected a sweep_f output folder", file=sys.stderr)
            return 1
        cfg = res["config"]
        h = cfg["max_steps"] / cfg["ctrl_hz"]
        if horizon not in (None, h):
            print(f"pool_sweeps.py: {run}: horizon {h} s differs from {horizon} s", file=sys.stderr)
            return 1
        runs.setdefault(cfg["seed"], []).extend(rows)  # one seed's f values may come from several runs
        horizon, paper = h, res.get("paper", {})
    try:
        table = pooled.pool(runs, horizon)
    except ValueError as e:  # an episode given twice: the same (seed, variant, f) in two runs
        print(f"pool_sweeps.py: {e}", file=sys.stderr)
        return 1
    out = Path(args.out)
    io.write_csv(out / "table.csv", table)
    io.atomic_write(out / "table.md", lambda f: f.write(markdown(table, paper)))
    plot(table, paper, out / "table1.png")
    print(markdown(table, paper), end="")
    print(f"wrote {out}/table.csv, table.md, table1.png (horizon {horizon:g} s charged to failures in 'time, all')")
    return 0


if __name__ == "__main__":
    sys.exit(main())

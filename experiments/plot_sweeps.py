"""Several f-sweeps in one figure and one table: success and elapsed time against f, one curve per run.

    python experiments/plot_sweeps.py --runs results/sweep_f/h200_100ep_2026-12-13="dwell 0 s" \
        results/sweep_f/cpu_100ep_grasp_pause_2026-12-13="dwell 0.5 s" --variant pte --out runs/dwell

Each RUN is a sweep_f output folder (its table.csv); LABEL names its curve (runs with one label, e.g.
a sweep split by f across processes, make one curve). Writes OUT/table.csv
(label, run, f, episodes, success with its 95 % Wilson interval, time of successes, speed-up over
the smallest f of its label) and OUT/sweeps.png (success with intervals, time of successes).
"""
from __future__ import annotations

import argparse
import csv
from pathlib import Path

from ptejax.util import io
from ptejax.studies import pooled


def read(run: str, variant: str) -> list[dict]:
    """The sweep's rows of one variant, numbers parsed."""
    with open(Path(run) / "table.csv", newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["variant"] == variant]
    num = lambda x: float(x) if x not in ("", "None", "nan") else None
    return [{"f": int(r["f"]), "episodes": int(r["episodes"]), **{k: num(r[k]) for k in
             ("success", "success_lo", "success_hi", "time_mean_s", "time_std_s", "speedup")}} for r in rows]


def plot(curves: dict[str, list[dict]], path: Path) -> None:
    """Success (95 % intervals) and time of successes against f, a colour per curve."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(10, 4))
    for label, rows in curves.items():
        pooled.errorbar_success(a1, rows, label)
        t = [r["time_mean_s"] if r["time_mean_s"] is not None else float("nan") for r in rows]
        a2.plot([r["f"] for r in rows], t, marker="o", label=label)
    a2.set(xlabel="proleptic variable f (steps)", ylabel="elapsed time of successful episodes (s)")
    pooled.finish(fig, (a1, a2), path)


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--runs", nargs="+", required=True, metavar="RUN=LABEL", help="sweep_f output folders and labels")
    p.add_argument("--variant", default="pte", help="the variant plotted (pte or grip_now)")
    p.add_argument("--out", required=True)
    args = p.parse_args()
    curves, table = {}, []
    for item in args.runs:
        run, _, label = item.partition("=")
        try:
            rows = read(run, args.variant)
        except (OSError, KeyError, ValueError) as e:
            p.error(f"--runs {run}: {e!r}; expected a sweep_f output folder with table.csv")
        if not rows:
            p.error(f"--runs {run}: no rows of variant {args.variant!r}")
        curves[label or run] = sorted(curves.get(label or run, []) + rows, key=lambda r: r["f"])  # a label may span runs
        table += [{"label": label or run, "run": run, **r} for r in rows]
    for row in table:  # the speed-up over the curve's smallest f, which may come from another run of its label
        first = curves[row["label"]][0]["time_mean_s"]
        row["speedup"] = first / row["time_mean_s"] if first and row["time_mean_s"] else None
    out = Path(args.out)
    io.write_csv(out / "table.csv", table)
    plot(curves, out / "sweeps.png")
    print(f"wrote {out}/table.csv, sweeps.png ({len(curves)} curves)")


if __name__ == "__main__":
    main()

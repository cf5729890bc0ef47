"""Pool compare_speedups runs made on different episode seeds into one table (success, time, speed-up).

    python tools/pool_runs.py RUN_SEED0 RUN_SEED1 RUN_SEED2 --out pooled.csv

Each RUN is a compare_speedups output folder (its episodes.csv). Rows are (policy, setting) pairs
present in every run; success is pooled over all episodes (95 % Wilson interval), time is the mean
over the successful ones, and the speed-up and success ratio are against the first row's setting
(the reference, as in compare_speedups), whose episodes are the same as every other row's.
"""

import argparse
import csv
from pathlib import Path

import numpy as np

from ptejax.util import io


def read(run: str) -> dict:
    """{(policy, setting): (success bool array, time array)} of one run's episodes.csv."""
    path = Path(run) / "episodes.csv"
    if not path.exists():
        raise SystemExit(f"{path}: missing; expected a compare_speedups output folder")
    rows = {}
    for r in csv.DictReader(path.open()):
        rows.setdefault((r["policy"], r["setting"]), []).append((r["success"] == "True", float(r["time_s"] or "nan")))
    return {k: (np.array([s for s, _ in v]), np.array([t for _, t in v])) for k, v in rows.items()}


def pool(runs: list[dict]) -> list[dict]:
    """One row per (policy, setting) in every run, in the first run's order, against the first row."""
    keys = [k for k in runs[0] if all(k in r for r in runs)]
    out = []
    for key in keys:
        ok = np.concatenate([r[key][0] for r in runs])
        t = np.concatenate([r[key][1] for r in runs])[ok]
        lo, hi = io.wilson(int(ok.sum()), len(ok))
        out.append({"policy": key[0], "setting": key[1], "episodes": len(ok), "successes": int(ok.sum()),
                    "success": ok.mean(), "success_lo": lo, "success_hi": hi,
                    "time_mean_s": t.mean() if len(t) else float("nan")})
    ref = out[0]
    for row in out:
        row["speedup"] = ref["time_mean_s"] / row["time_mean_s"]
        row["success_vs_ref"] = row["success"] / ref["success"]
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="compare_speedups output folders (different --seed)")
    p.add_argument("--out", required=True, help="the pooled table (CSV)")
    args = p.parse_args()
    rows = pool([read(r) for r in args.runs])
    if not rows:
        raise SystemExit("no (policy, setting) is in every run")
    io.write_csv(args.out, rows)
    for r in rows:
        print(f"{r['policy']:12s} {r['setting']:32s} {r['successes']:4d}/{r['episodes']} "
              f"{100 * r['success']:5.1f} % [{100 * r['success_lo']:.1f}, {100 * r['success_hi']:.1f}]  "
              f"{r['time_mean_s']:.2f} s  {r['speedup']:.2f}x  {100 * r['success_vs_ref']:.1f} % of the reference")


if __name__ == "__main__":
    main()

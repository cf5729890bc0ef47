"""Training runs side by side against wall time: loss and closed-loop success (from loss.csv and eval.csv).

    python tools/compare_runs.py RUN_NEW RUN_OLD --labels new old --out compare.png

Wall time is each run's own (one leg: elapsed_s restarts on --resume) less its evaluations (eval_s), so
runs whose evaluation programs came from a warm compilation cache compare fairly. Also prints, for each
run, the step, loss and last success reached by the shorter run's training time.
"""

import argparse
import json

import numpy as np

from ptejax.util import runlog


def at_time(run, t) -> dict:
    """The last loss row and evaluation of `run` at or before training time t (s)."""
    rows, evals = runlog.read_rows(f"{run}/loss.csv"), runlog.read_rows(f"{run}/eval.csv")
    lt, et = runlog.train_time(rows, evals)
    r = rows[int(np.searchsorted(lt, t, side="right")) - 1]
    done = [e for e, s in zip(evals, et) if s <= t]
    out = {"train_s": round(float(t), 1), "step": int(r["step"]), "loss": r["loss"], "l1": r["l1"]}
    if done:
        out |= {"eval_step": int(done[-1]["step"]), "successes": int(done[-1]["successes"]),
                "episodes": int(done[-1]["episodes"]), "best_successes": int(max(e["successes"] for e in done))}
    return out


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="run folders (train_act.py --out)")
    p.add_argument("--labels", nargs="+", default=None)
    p.add_argument("--out", required=True, help="the plot (.png)")
    args = p.parse_args(argv)
    labels = args.labels or args.runs
    if len(labels) != len(args.runs):
        p.error(f"--labels: {len(labels)} labels for {len(args.runs)} runs")
    runlog.plot_runs(dict(zip(labels, args.runs)), args.out)
    ends = [runlog.train_time(runlog.read_rows(f"{r}/loss.csv"), runlog.read_rows(f"{r}/eval.csv"))[0][-1]
            for r in args.runs]
    print(json.dumps({lab: at_time(r, min(ends)) for lab, r in zip(labels, args.runs)}, indent=1))


if __name__ == "__main__":
    main()

"""Do K policies trained as replicas of one program learn as K separate runs would? Loss curves side by side.

    python tools/replica_match.py REP_DIR SINGLE_0 SINGLE_1 ... --out results/replicas/match.json

REP_DIR holds replica0 .. replica{K-1} (train_act.py --replicas K, replica r on seed r); SINGLE_s is a separate
run of the same recipe on seed s. For each replica with a twin (the single run of its seed) it reports the
largest and the mean relative gap between the two loss curves at the logged steps; against it, the seed spread:
the same gaps between separate runs of different seeds, and the standard deviation over seeds of the final loss
(the mean of the last --tail logged rows). A replica matches when its gap to its twin is below the seed spread.
Writes the JSON and, beside it, a plot of every curve.
"""

import argparse
import itertools
import json
from pathlib import Path

import numpy as np

from ptejax.util import cli, io, runlog


def curve(run) -> tuple:
    """(steps, losses) of a run's loss.csv; a missing or empty log is an error naming the run."""
    rows = runlog.read_rows(Path(run) / "loss.csv")
    if not rows:
        raise SystemExit(f"{run}: no loss.csv rows (expected a train_act.py run directory)")
    return np.array([r["step"] for r in rows]), np.array([r["loss"] for r in rows])


def final(c, tail: int) -> float:
    """Mean loss of the last `tail` logged rows."""
    return float(c[1][-tail:].mean())


def seed_of(run) -> int:
    """The seed a run trained with (its config.json)."""
    path = Path(run) / "config.json"
    try:
        return int(json.loads(path.read_text())["config"]["train"]["seed"])
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"{path}: no config.train.seed ({e!r}); expected a train_act.py run directory")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("replicas", help="train_act.py --replicas K output folder (replica0, replica1, ...)")
    p.add_argument("singles", nargs="+", help="separate runs of the same recipe")
    p.add_argument("--tail", type=cli.int_at_least(1), default=5, help="logged rows averaged for the final loss")
    p.add_argument("--out", required=True, help="JSON path (a PNG beside it)")
    args = p.parse_args(argv)
    reps = sorted(Path(args.replicas).glob("replica[0-9]*"), key=lambda d: int(d.name[len("replica"):]))
    if not reps:
        raise SystemExit(f"{args.replicas}: no replica* folders")
    rc = {seed_of(d): curve(d) for d in reps}
    sc = {seed_of(d): curve(d) for d in args.singles}
    twins = {s: runlog.curve_gap(rc[s], sc[s]) for s in sorted(rc) if s in sc}
    cross = [runlog.curve_gap(sc[a], sc[b]) for a, b in itertools.combinations(sorted(sc), 2)]
    finals_r, finals_s = {s: final(c, args.tail) for s, c in rc.items()}, {s: final(c, args.tail) for s, c in sc.items()}
    spread = float(np.std(list(finals_r.values()), ddof=1)) if len(finals_r) > 1 else None
    out = {
        "replicas": str(args.replicas), "singles": list(args.singles), "tail_rows": args.tail,
        "twin_gap": twins,
        "seed_gap": {"max_rel_median": float(np.median([g["max_rel"] for g in cross])) if cross else None,
                     "mean_rel_median": float(np.median([g["mean_rel"] for g in cross])) if cross else None,
                     "pairs": len(cross)},
        "final_loss_replicas": finals_r, "final_loss_singles": finals_s,
        "final_loss_sd_over_replica_seeds": spread,
        "final_twin_diff": {s: finals_r[s] - finals_s[s] for s in twins},
    }
    if cross:
        lim = out["seed_gap"]["mean_rel_median"]
        out["replicas_within_seed_spread"] = {s: g["mean_rel"] < lim for s, g in twins.items()}
    io.write_json(Path(args.out), out)
    print(json.dumps(out, indent=1))
    plot(rc, sc, Path(args.out).with_suffix(".png"))


def plot(rc, sc, png):
    """Every replica's curve (solid) over its twin's (dashed), log loss against step."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4))
    for s, (st, lo) in sorted(rc.items()):
        line, = ax.plot(st, lo, lw=1, label=f"replica, seed {s}")
        if s in sc:
            ax.plot(*sc[s], "--", lw=1, color=line.get_color(), label=f"separate run, seed {s}")
    ax.set(xlabel="step", ylabel="loss", yscale="log", title="replicas of one program against separate runs")
    ax.legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(png, dpi=120)
    print(f"wrote {png}")


if __name__ == "__main__":
    main()

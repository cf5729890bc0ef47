"""Table 1 pooled over sweeps of several evaluation seeds: success, placement and times per (variant, f).

Each sweep_f run writes one row per episode (episodes.csv). Pooling them puts every episode of every
seed into one count per (variant, f): success and `placed` with 95 % Wilson intervals, the elapsed time
over the successful episodes (the paper's figure) and over all episodes, a failed one charged the
episode's horizon (what a user waits for before the episode is given up), and the speed-up of each f
over the smallest f of its variant, both ways. Rows where a run's (variant, f) episodes repeat another
run's (the same seed given twice) are refused: they would be counted twice.
"""
from __future__ import annotations

import numpy as np

from ptejax.util import io


def truthy(x) -> bool:
    """A CSV boolean ("True"/"False", "1"/"0")."""
    return str(x).strip().lower() in ("true", "1")


def pool(runs: dict, horizon_s: float) -> list[dict]:
    """runs: {seed: episodes.csv rows}; one pooled row per (variant, f), f ascending within each variant."""
    if not np.isfinite(horizon_s) or horizon_s <= 0:
        raise ValueError(f"horizon_s={horizon_s!r}: allowed a finite time > 0 s")
    cells, seen = {}, set()
    for seed, rows in runs.items():
        for r in rows:
            key = (r["variant"], int(r["f"]))
            ep = (seed, *key, int(r["episode"]))
            if ep in seen:
                raise ValueError(f"episode {r['episode']} of seed {seed} at {key} appears twice")
            seen.add(ep)
            ok = truthy(r["success"])
            t = float(r["time_s"]) if ok and r["time_s"] not in ("", "None", "nan") else None
            c = cells.setdefault(key, {"success": [], "placed": [], "time": [], "seeds": set()})
            c["success"].append(ok)
            c["placed"].append(truthy(r["placed"]))
            c["time"].append(t)
            c["seeds"].add(seed)
    out = []
    for (variant, f) in sorted(cells, key=lambda k: (k[0], k[1])):
        c = cells[(variant, f)]
        n, k, kp = len(c["success"]), int(sum(c["success"])), int(sum(c["placed"]))
        ts = np.array([t for t in c["time"] if t is not None])
        t_all = np.array([horizon_s if t is None else t for t in c["time"]])
        (lo, hi), (plo, phi) = io.wilson(k, n), io.wilson(kp, n)
        out.append({"variant": variant, "f": f, "seeds": " ".join(str(s) for s in sorted(c["seeds"])), "episodes": n,
                    "successes": k, "success": k / n, "success_lo": lo, "success_hi": hi,
                    "placed": kp / n, "placed_lo": plo, "placed_hi": phi,
                    "time_success_s": float(ts.mean()) if ts.size else None,
                    "time_success_std_s": float(ts.std()) if ts.size else None,
                    "time_all_s": float(t_all.mean())})
    for r in out:
        first = next(x for x in out if x["variant"] == r["variant"])  # the variant's smallest f
        r["speedup"] = first["time_success_s"] / r["time_success_s"] if first["time_success_s"] and r["time_success_s"] else None
        r["speedup_all"] = first["time_all_s"] / r["time_all_s"]
    return out


def errorbar_success(ax, rows: list[dict], label: str) -> None:
    """Success (%) against f with its 95 % Wilson interval, rows with f, success, success_lo and success_hi."""
    f, s = [r["f"] for r in rows], [100 * r["success"] for r in rows]
    err = [[100 * (r["success"] - r["success_lo"]) for r in rows], [100 * (r["success_hi"] - r["success"]) for r in rows]]
    ax.errorbar(f, s, yerr=err, marker="o", capsize=3, label=label)
    ax.set(xlabel="proleptic variable f (steps)", ylabel="success (%), 95 % Wilson interval", ylim=(0, 105))


def finish(fig, axes, path) -> None:
    """Grid and legend on every axis, then the figure written atomically."""
    for a in axes:
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    io.save_figure(fig, path)

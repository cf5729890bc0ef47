"""A training run's logs: per-step CSVs (loss.csv, eval.csv) that survive a resume, and their plot."""

import csv
import math
from pathlib import Path

import jax
import numpy as np

from ptejax.util import io

LOG_FIELDS = ("step", "loss", "l1", "kl", "grad_norm", "lr", "elapsed_s")


class StepLog:
    """A CSV with one row per step (loss.csv, eval.csv); on resume, rows past the checkpoint are dropped."""

    def __init__(self, path, start_step, fields=None):
        """Start the CSV at `path` afresh, or keep its rows up to `start_step`; fields default to its header."""
        self.path, self.fields, self.rows = Path(path), fields, []
        if start_step > 0 and self.path.exists():
            with open(self.path) as f:
                reader = csv.DictReader(f)
                self.rows = [r for r in reader if int(r["step"]) <= start_step]
                self.fields = self.fields or reader.fieldnames
        self.path.unlink(missing_ok=True)
        if self.fields:
            self.rewrite()

    def rewrite(self):
        """Write the header and all rows, atomically."""
        def write(f):
            w = csv.DictWriter(f, self.fields)
            w.writeheader()
            w.writerows(self.rows)
        io.atomic_write(self.path, write)

    def write(self, rows):
        """Append rows (dicts; the first row of a new file fixes the header)."""
        self.rows += rows
        if self.fields is None:
            self.fields = list(rows[0])
            return self.rewrite()
        with open(self.path, "a", newline="") as f:
            csv.DictWriter(f, self.fields).writerows(rows)


def read_rows(path) -> list:
    """Rows of a CSV as dicts of floats ([] if there is no file)."""
    if not Path(path).exists():
        return []
    with open(path) as f:
        return [{k: float(v) for k, v in r.items()} for r in csv.DictReader(f)]


def curve_gap(a, b) -> dict:
    """Largest and mean |a - b| / |b| of two (steps, values) curves over the steps both logged."""
    steps = np.intersect1d(a[0], b[0])
    if not len(steps):
        raise ValueError("the two curves share no logged step (trained with different --log-every?)")
    x, y = (np.asarray(c[1])[np.searchsorted(c[0], steps)] for c in (a, b))
    rel = np.abs(x - y) / np.maximum(np.abs(y), 1e-12)
    return {"max_rel": float(rel.max()), "mean_rel": float(rel.mean()), "steps": int(len(steps))}


def plot_run(out_dir, png_name="loss.png"):
    """Loss, L1 and KL against step (log scale) and, if evaluated, success with 95 % Wilson intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    out = Path(out_dir)
    rows, evals = read_rows(out / "loss.csv"), read_rows(out / "eval.csv")
    if not rows:
        return
    fig, ax = plt.subplots(figsize=(7, 4))
    for name in ("loss", "l1", "kl"):
        ax.plot([r["step"] for r in rows], [max(r[name], 1e-12) for r in rows], label=name, lw=1)
    ax.set(xlabel="step", ylabel="loss", yscale="log", title="ACT training")
    ax.grid(alpha=0.3)
    handles = ax.get_legend_handles_labels()
    if evals and "successes" in evals[0]:
        ax2 = ax.twinx()
        steps = [r["step"] for r in evals]
        rate = np.array([r["successes"] / max(r["episodes"], 1) for r in evals])
        lo, hi = np.array([io.wilson(int(r["successes"]), int(r["episodes"])) for r in evals]).T
        ax2.errorbar(steps, 100 * rate, yerr=100 * np.stack([rate - lo, hi - rate]), color="k", marker="o",
                     ms=3, capsize=2, label="closed-loop success (95 % Wilson)")
        ax2.set(ylabel="success (%)", ylim=(0, 105))
        handles = [a + b for a, b in zip(handles, ax2.get_legend_handles_labels())]
    ax.legend(*handles, fontsize=8, loc="upper right")
    fig.tight_layout()
    io.save_figure(fig, out / png_name)
    plt.close(fig)


def flush_metrics(pending, elapsed) -> list:
    """Fetch buffered metrics ((first step, metrics of shape () or (n,)) pairs) as CSV rows, in step order."""
    rows = []
    for (first, _), m in zip(pending, jax.device_get([m for _, m in pending])):
        m = {k: np.atleast_1d(v) for k, v in m.items()}
        for i in range(len(m["loss"])):
            rows.append({"step": first + i, **{k: float(v[i]) for k, v in m.items()}, "elapsed_s": round(elapsed, 3)})
    return rows


def first_non_finite(rows):
    """The first row whose loss or gradient norm is not finite, or None."""
    return next((r for r in rows if not (math.isfinite(r["loss"]) and math.isfinite(r["grad_norm"]))), None)


def train_time(rows, evals) -> tuple:
    """(loss rows' s, eval rows' s) of training alone: elapsed_s less the evaluations run before, legs summed.

    elapsed_s restarts with each --resume leg (a row whose elapsed_s falls starts a new one); each leg is
    offset by the legs before it, their length the last time either log reached."""
    ev_step = np.array([e["step"] for e in evals], float)
    ev_s = np.array([e.get("eval_s", 0.0) for e in evals], float)
    el = np.array([r["elapsed_s"] for r in rows], float)
    leg = np.concatenate([[0], np.cumsum(np.diff(el) < 0)]).astype(int) if len(rows) else np.zeros(0, int)
    steps = np.array([r["step"] for r in rows], float)
    ev_leg = leg[np.maximum(np.searchsorted(steps, ev_step, side="right") - 1, 0)] if len(rows) else ev_step.astype(int)
    ends = [max([el[leg == i].max()] + [e["elapsed_s"] for e, j in zip(evals, ev_leg) if j == i])
            for i in range(leg.max() + 1 if len(rows) else 0)]
    offset = np.concatenate([[0.0], np.cumsum(ends)])
    loss_t = [offset[g] + r["elapsed_s"] - ev_s[ev_step < r["step"]].sum() for r, g in zip(rows, leg)]
    eval_t = [offset[g] + e["elapsed_s"] - ev_s[ev_step <= e["step"]].sum() for e, g in zip(evals, ev_leg)]
    return np.array(loss_t), np.array(eval_t)


def plot_runs(runs: dict, path):
    """Runs side by side against training wall time: loss (log) and closed-loop success with 95 % intervals."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax, ax2) = plt.subplots(1, 2, figsize=(11, 4))
    for label, run in runs.items():
        rows, evals = read_rows(Path(run) / "loss.csv"), read_rows(Path(run) / "eval.csv")
        if evals and "elapsed_s" not in evals[0]:
            raise ValueError(f"{run}/eval.csv has no elapsed_s column (written before it was logged)")
        lt, et = train_time(rows, evals)
        line, = ax.plot(lt / 60, [r["loss"] for r in rows], lw=1, label=f"{label} ({int(rows[-1]['step'])} steps)")
        if evals:
            rate = np.array([e["successes"] / max(e["episodes"], 1) for e in evals])
            lo, hi = np.array([io.wilson(int(e["successes"]), int(e["episodes"])) for e in evals]).T
            ax2.errorbar(et / 60, 100 * rate, yerr=100 * np.stack([rate - lo, hi - rate]), color=line.get_color(),
                         marker="o", ms=3, capsize=2, label=label)
    ax.set(xlabel="training wall time (min, evaluations excluded)", ylabel="loss", yscale="log")
    ax2.set(xlabel="training wall time (min, evaluations excluded)", ylabel="closed-loop success at f = 0 (%)",
            ylim=(0, 105))
    for a in (ax, ax2):
        a.grid(alpha=0.3)
        a.legend(fontsize=8)
    fig.tight_layout()
    io.save_figure(fig, path)
    plt.close(fig)

"""Four-block results: the per-f table (success, time, the paper's failure breakdown, progress), its plot
and its CSV round trip. Times are over successful episodes only.
"""
from __future__ import annotations

from pathlib import Path

import time

import jax
import numpy as np

from ptejax.util import io
from ptejax.sim import env, metrics
from ptejax.pte import executor
from ptejax.policies import perceive
from ptejax.closedloop import rollout_metrics, sweep


PAPER = {"f0": {"episodes": 60, "success": 0.65, "colour_error": 0.12, "covariate_shift": 0.18,
                "dropped_while_grasping": 0.05},
         "teleoperator_s": 34.0, "act_f0_s": 41.0, "act_f0_s_one_run": 37.0, "pte_f": 19, "pte_s": [12.0, 13.0]}


FAILS = metrics.CLASSES[1:]


def batched(run, n: int, batch: int, *lanes) -> dict:
    """Call run(*lanes[i:i + batch]) over fixed-size batches (the last one padded); concatenated host dicts."""
    outs = []
    for s in range(0, n, batch):
        idx = np.minimum(np.arange(s, s + batch), n - 1)  # pad by repeating the last lane
        outs.append(jax.device_get(run(*[np.asarray(x)[idx] for x in lanes])))
    return {k: np.concatenate([o[k] for o in outs])[:n] for k in outs[0]}


def run_policy(loaded, fs: list[int], episodes: int, m: float, seed: int, batch: int,
               mcfg: metrics.MetricsConfig, seconds: float | None = None,
               block_order: str = "visual", hold: float = 0.0, track=None) -> tuple[dict, float, env.World]:
    """Every (f, episode) lane of a loaded policy (params, act_cfg, norm) on four blocks: per-lane arrays,
    wall seconds and the env. Episode e has condition e % 4 and key sweep.episode_keys(seed, [e]) for every f; hold, track: perceive.policy's."""
    params, act_cfg, norm = loaded
    sys_ = env.make(env.EnvConfig(task="four", **act_cfg.env_images, max_seconds=seconds, block_order=block_order))
    spec = perceive.policy(act_cfg, hold, track)
    f_lane = np.repeat(fs, episodes)
    ep = np.tile(np.arange(episodes), len(fs))
    keys = np.asarray(sweep.episode_keys(seed, ep))
    run = lambda k, c, f: rollout_metrics.policy_episodes(sys_, spec, params, norm, k, c, executor.lanes(f, m),
                                                          sys_.cfg.max_steps, mcfg)
    t0 = time.time()
    out = batched(run, len(f_lane), batch, keys, ep % 4, f_lane)
    return out | {"episode": ep, "f": f_lane}, time.time() - t0, sys_  # f: the lane's (out's is [arm, grip])


def summarise(out: dict, sel: np.ndarray) -> dict:
    """Success (95 % CI), time of successful episodes and the failure breakdown of the selected episodes."""
    n, ok = int(sel.sum()), out["success"][sel]
    t = out["success_time"][sel][ok]
    lo, hi = io.wilson(int(ok.sum()), n)
    counts = metrics.counts(out["class"][sel])
    return {"episodes": n, "success": float(ok.mean()) if n else float("nan"), "success_lo": lo, "success_hi": hi,
            "time_mean_s": float(t.mean()) if len(t) else float("nan"),
            "time_std_s": float(t.std()) if len(t) else float("nan"),
            **{k: counts[k] / max(n, 1) for k in FAILS}, **{f"n_{k}": counts[k] for k in metrics.CLASSES},
            "stalled": int(out["stalled"][sel].sum()), "conflict": int(out["conflict"][sel].sum()),
            "grasp_drop": int(out["grasp_drop"][sel].sum()), "off_table": int(out["off_table"][sel].sum()),
            **progress(out, sel), **placed(out, sel),
            **({"bad_action": sweep.bad_action_lanes(out, sel)} if "bad_action" in out else {})}


def placed(out: dict, sel: np.ndarray) -> dict:
    """Share (95 % CI) of the selected episodes whose four blocks were all set down in their boxes and at
    rest (env.State.placed); {} for runs recorded before it was kept."""
    if "placed" not in out:
        return {}
    ok = np.asarray(out["placed"], bool)[sel]
    lo, hi = io.wilson(int(ok.sum()), len(ok))
    return {"placed": float(ok.mean()) if len(ok) else float("nan"), "placed_lo": lo, "placed_hi": hi}


def progress(out: dict, sel: np.ndarray) -> dict:
    """Partial progress of the selected episodes: blocks sorted and lifted per episode (a weak policy's yardstick)."""
    n_sorted, n_lifted = out["n_sorted"][sel], out["n_lifted"][sel]
    mean = lambda x: float(x.mean()) if len(x) else float("nan")
    return {"sorted_mean": mean(n_sorted), "lifted_mean": mean(n_lifted),
            "any_sorted": mean(n_sorted >= 1), "two_sorted": mean(n_sorted >= 2)}


def table(out: dict, fs: list[int]) -> list[dict]:
    """One row per f, with the speed-up over f = fs[0]."""
    rows = [{"f": f, **summarise(out, out["f"] == f)} for f in fs]
    for r in rows:
        r["speedup"] = rows[0]["time_mean_s"] / r["time_mean_s"] if r["time_mean_s"] > 0 else float("nan")
    return rows


def print_table(rows: list[dict], demo: dict | None) -> None:
    """Success, time and failure breakdown per f, the demonstrator and the paper."""
    head = f"{'':>10} | {'success (95% CI)':>21} | {'time (s)':>13} | " + " | ".join(f"{k[:14]:>14}" for k in FAILS)
    print(head + " | sorted/episode | placed")
    line = lambda name, r: print(f"{name:>10} | {100 * r['success']:5.1f} % [{100 * r['success_lo']:4.1f}, "
                                 f"{100 * r['success_hi']:5.1f}] | {r['time_mean_s']:5.1f} ± {r['time_std_s']:4.1f} | "
                                 + " | ".join(f"{100 * r[k]:12.1f} %" for k in FAILS)
                                 + f" | {r.get('sorted_mean', float('nan')):14.2f}"
                                 + f" | {100 * r.get('placed', float('nan')):5.1f} %"
                                 + (f" | NON-FINITE ACTIONS in {r['bad_action']} of {r['episodes']} lanes"
                                    if r.get("bad_action") else ""))
    for r in rows:
        line(f"f={r['f']}", r)
    if demo:
        line("expert", demo)
    p = PAPER["f0"]
    print(f"{'paper f=0':>10} | {100 * p['success']:5.1f} % ({p['episodes']} runs)   | "
          f"{PAPER['act_f0_s']:5.1f}         | " + " | ".join(f"{100 * p[k]:12.1f} %" if k in p else f"{'-':>14}"
                                                             for k in FAILS))
    print(f"paper: teleoperator {PAPER['teleoperator_s']} s, ACT {PAPER['act_f0_s']} s, "
          f"PTE-ACT (f={PAPER['pte_f']}) {PAPER['pte_s'][0]:g}-{PAPER['pte_s'][1]:g} s")


def plot(rows: list[dict], demo: dict | None, path: Path) -> None:
    """Left: outcome shares per f (and the demonstrator, the paper's f = 0); right: time against f."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4))
    cols = [(f"f={r['f']}", r) for r in rows] + ([("expert", demo)] if demo else [])
    cols.append(("paper f=0", {"success": PAPER["f0"]["success"], **{k: PAPER["f0"].get(k, 0.0) for k in FAILS}}))
    bottom = np.zeros(len(cols))
    for name in metrics.CLASSES:
        v = np.array([100 * (c["success"] if name == "success" else c[name]) for _, c in cols])
        ax.bar([c for c, _ in cols], v, bottom=bottom, label=name)
        bottom += v
    ax.set_ylabel("episodes (%)")
    ax.legend(fontsize=7)
    f = [r["f"] for r in rows]
    bx.errorbar(f, [r["time_mean_s"] for r in rows], yerr=[r["time_std_s"] for r in rows], marker="o",
                label="ptejax policy (successful episodes)")
    if demo:
        bx.axhline(demo["time_mean_s"], color="gray", ls=":", label="ptejax demonstrator")
    bx.axhline(PAPER["teleoperator_s"], color="k", ls=":", label="paper: teleoperator")
    bx.plot([0], [PAPER["act_f0_s"]], "kx", label="paper: ACT (f=0)")
    bx.plot([PAPER["pte_f"]] * 2, PAPER["pte_s"], "k+-", label="paper: PTE-ACT")
    bx.set_xlabel("proleptic variable f")
    bx.set_ylabel("time to sort four blocks (s)")
    bx.legend(fontsize=7)
    fig.tight_layout()
    io.save_figure(fig, path)


def episode_rows(out: dict, dt: float) -> list[dict]:
    """One CSV row per episode."""
    keys = ("f", "episode", "condition", "success", "success_time", "stalled", "conflict", "grasp_drop",
            "off_table", "colour_error", "ejected", "blowup", "stall_s", "conflict_s", "drop_s", "wrong_s",
            "eject_s", "blowup_s",
            "last_progress_s",
            "n_lifted", "n_sorted", "n_wrong", "placed", "placed_time", "bad_action")
    rows = []
    for i in range(len(out["class"])):
        row = {k: out[k][i].item() for k in keys if k in out}
        rows.append(row | {"class": metrics.CLASSES[int(out["class"][i])]})
    return rows


def read_episodes(path: Path) -> tuple[dict, dict | None]:
    """episodes.csv back into per-lane arrays (policy lanes, demonstrator lanes or None), as `write` saved them."""
    import csv
    with open(path, newline="") as fh:
        rows = list(csv.DictReader(fh))
    if not rows:
        raise ValueError(f"{path}: no episodes")
    num = lambda v: {"True": True, "False": False}.get(v, None) if v in ("True", "False") else float(v)

    def arrays(rs):
        out = {k: np.array([num(r[k]) for r in rs]) for k in rs[0] if k not in ("f", "class")}
        out["class"] = np.array([metrics.CLASSES.index(r["class"]) for r in rs])
        return out
    pol, demo = [r for r in rows if r["f"] != "expert"], [r for r in rows if r["f"] == "expert"]
    out = arrays(pol) | {"f": np.array([int(r["f"]) for r in pol])}
    return out, (arrays(demo) if demo else None)


def retable(src: Path, outdir: Path) -> list[dict]:
    """Rebuild table.csv and the plot from a saved episodes.csv (no simulation): new columns for old runs."""
    out, demo_out = read_episodes(src / "episodes.csv")
    fs = list(dict.fromkeys(out["f"].tolist()))
    rows = table(out, fs)
    demo = summarise(demo_out, np.ones(len(demo_out["class"]), bool)) if demo_out is not None else None
    print_table(rows, demo)
    demo_row = [{k: "expert" if k == "f" else demo.get(k, float("nan")) for k in rows[0]}] if demo else []
    io.write_csv(outdir / "table.csv", rows + demo_row)
    plot(rows, demo, outdir / "four_block.png")
    return rows


def write(outdir: Path, config: dict, rows: list[dict], demo, out: dict, demo_out, dt: float) -> None:
    """results.json, table.csv, episodes.csv and the plot."""
    io.write_json(outdir / "results.json", {"config": config, "table": rows, "expert": demo, "paper": PAPER})
    demo_row = [{k: "expert" if k == "f" else demo.get(k, float("nan")) for k in rows[0]}] if demo else []
    io.write_csv(outdir / "table.csv", rows + demo_row)
    demo_eps = [{"f": "expert", **r} for r in episode_rows(demo_out, dt)] if demo else []
    io.write_csv(outdir / "episodes.csv", episode_rows(out, dt) + demo_eps)
    plot(rows, demo, outdir / "four_block.png")

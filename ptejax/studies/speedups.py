"""Speed-up methods side by side: settings as text, one program per (policy, env), paired tables.

A *setting* is one method with its parameters, written `METHOD:key=value,...`:

    pte:f=10                 the paper's PTE with fixed f (m=0.05 unless given)
    pte:f=10,g=5             the grippers at their own offset g (default f): their commands lag the
                             arm's by f - g steps (g = 0 is grip_now)
    grip_now:f=10            PTE, the grippers at f = 0
    adaptive:caps=grip+speed,fmax=20,fmin=0,margin=2,hold=3,speed=1.0   adaptive f (ptejax.pte.schedules);
                             grip=G caps the grip offset (default fmax; 0: grip_now)
    chunked:n=25             ACT without ensembling: a query every n steps, the chunk open loop
    naive:r=2                chunked, every r-th action of the chunk (n defaults to the whole chunk)
    pte:f=0,sigma=0.005      any method with sigma=S: a state-reading policy sees each block's position
                             off by a per-episode N(0, S^2) error per axis (metres; rollout.perception_bias)

Every setting of one (policy, env) is a block of lanes of ONE rollout.policy_episodes call; episode e
has key sweep.episode_keys(seed, [e]) (as in sweep_f) in every setting, policy and env, so all rows are
paired. `table` gives per-setting rows: time of successful episodes, speed-up against a reference
row (PTE f = 0), success with 95 % Wilson intervals, mean f, failure kinds.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import distributed, io
from ptejax.sim import env
from ptejax.pte import executor, schedules
from ptejax.policies import base
from ptejax.closedloop import rollout, sweep

METHODS = ("pte", "grip_now", "adaptive", "chunked", "naive")
KEYS = {"pte": {"f", "g", "m"}, "grip_now": {"f", "m"}, "chunked": {"n", "r"}, "naive": {"n", "r"},
        "adaptive": {"caps", "fmax", "fmin", "grip", "m"} | set(schedules.PARAMS)}
KEYS = {m: keys | {"sigma"} for m, keys in KEYS.items()}  # every method: the perception error
INTS = {"f", "g", "fmax", "fmin", "grip", "n", "r"}


@dataclasses.dataclass(frozen=True)
class Setting:
    """One method with its parameters (as parsed; the text it came from is `text`)."""

    method: str
    params: tuple  # ((key, value), ...) in the order given
    text: str

    def get(self, key, default=None):
        return dict(self.params).get(key, default)

    @property
    def label(self) -> str:
        """The method's name in tables and plots, e.g. 'adaptive grip+speed'."""
        return f"adaptive {self.get('caps', 'none')}" if self.method == "adaptive" else self.method


def parse(text: str, k: int) -> Setting:
    """A Setting from `METHOD:key=value,...`; a ValueError names what is wrong and what is allowed."""
    method, _, rest = text.partition(":")
    if method not in METHODS:
        raise ValueError(f"setting {text!r}: method {method!r}, allowed {list(METHODS)}")
    params = []
    for item in filter(None, rest.split(",")):
        key, eq, val = item.partition("=")
        if not eq or key not in KEYS[method]:
            raise ValueError(f"setting {text!r}: {item!r}; {method} takes key=value with keys {sorted(KEYS[method])}")
        if key == "caps":
            bad = [c for c in val.split("+") if c not in schedules.NAMES]
            if bad:
                raise ValueError(f"setting {text!r}: caps {bad}, allowed '+'-joined {list(schedules.NAMES)}")
            params.append((key, val))
            continue
        try:
            params.append((key, int(val) if key in INTS else float(val)))
        except ValueError:
            raise ValueError(f"setting {text!r}: {key}={val!r} is not {'an int' if key in INTS else 'a number'}") from None
    s = Setting(method, tuple(params), text)
    if not (np.isfinite(s.get("sigma", 0.0)) and s.get("sigma", 0.0) >= 0):
        raise ValueError(f"setting {text!r}: sigma={s.get('sigma')!r}; allowed a finite number of metres >= 0")
    executor.check(lane_batch([s], k), k)  # refuse out-of-range values now, with the executor's message
    return s


def lane_kwargs(s: Setting, k: int) -> dict:
    """executor.lanes arguments of one setting (scalars)."""
    m = s.get("m", 0.05)
    if s.method in ("pte", "grip_now"):
        f = s.get("f", 0)
        return dict(fs=[f, 0 if s.method == "grip_now" else s.get("g", f)], m=m)
    if s.method == "adaptive":
        fmax = s.get("fmax", k - 1)
        sched = sum(schedules.NAMES[c] for c in set(s.get("caps", "grip").split("+")))
        params = {p: s.get(p) for p in schedules.PARAMS if s.get(p) is not None}
        return dict(fs=[fmax, s.get("grip", fmax)], m=m, sched=sched, fmin=s.get("fmin", 0), params=params)
    r = s.get("r", 1)
    return dict(fs=[0, 0], m=m, mode=executor.CHUNKED, r=r, n=s.get("n", (k - 1) // r + 1))


def lane_batch(settings, k: int) -> executor.Lane:
    """The lanes of a list of settings, one each."""
    kws = [lane_kwargs(s, k) for s in settings]
    col = lambda name, default: np.array([kw.get(name, default) for kw in kws])
    params = {p: np.array([kw.get("params", {}).get(p, schedules.DEFAULTS[p]) for kw in kws], np.float32)
              for p in schedules.PARAMS}
    return executor.lanes(col("fs", None).astype(np.int32), col("m", 0.05), sched=col("sched", 0),
                          fmin=col("fmin", 0), params=params, mode=col("mode", executor.PTE), n=col("n", 1),
                          r=col("r", 1))


def one_lane(s: Setting, k: int) -> executor.Lane:
    """The single (unbatched) lane of a setting, e.g. for a video."""
    return jax.tree.map(lambda x: x[0], lane_batch([s], k))


@dataclasses.dataclass(frozen=True)
class OffsetStats(rollout.Hook):
    """rollout.Hook: the mean offsets [pose, grip] an episode used before it was done (Selection.f)."""

    def init(self, world, carry):
        return jnp.zeros(2, jnp.float32), jnp.zeros((), jnp.int32), carry.state.done

    def update(self, world, h, carry):
        total, count, done = h
        live = ~done  # this step was taken before the episode was done
        return (total + jnp.where(live, carry.sel.f, 0), count + live, carry.state.done), None

    def finish(self, world, h, carry):
        total, count, _ = h
        mean = total / jnp.maximum(count, 1)
        return {"f_mean": mean[0], "f_grip_mean": mean[1], "live_steps": count}


def run(world: env.World, spec: base.Policy, params, norm, settings, episodes: int, seed: int = 0,
        condition: str = "basic", steps: int | None = None) -> dict:
    """Every setting on episodes 0..episodes-1 as ONE program: per-lane host arrays plus "setting", "episode"."""
    n = len(settings) * episodes
    pad = distributed.pad_to_devices(n)
    ep = np.concatenate([np.tile(np.arange(episodes), len(settings)), np.arange(pad) % episodes])
    per_lane = [s for s in settings for _ in range(episodes)] + [settings[0]] * pad
    lanes, keys = lane_batch(per_lane, spec.chunk), sweep.episode_keys(seed, ep)
    sigmas = np.array([s.get("sigma", 0.0) for s in per_lane])
    if sigmas.any() and "state" not in spec.reads:
        raise ValueError(f"sigma={sigmas.max()}: a perception error needs a policy that reads the block state; "
                         "this one reads images only")
    biases = rollout.perception_bias(keys, sigmas, world.cfg.n_blocks) if sigmas.any() else None
    out = rollout.policy_episodes(world, spec, params, norm, keys, sweep.conditions(ep, condition), lanes,
                                  steps or world.cfg.max_steps, hook=OffsetStats(), biases=biases)
    out = {k: np.asarray(v)[:n] for k, v in out.items()}
    out["setting"] = np.repeat(np.arange(len(settings)), episodes)
    out["episode"] = ep[:n]
    return out


def rows(out: dict, settings, **tags) -> list[dict]:
    """Per-setting rows of one run (times over successful episodes); `tags` (policy, control) go in each row."""
    res = []
    for i, s in enumerate(settings):
        sel = out["setting"] == i
        n, ok = int(sel.sum()), out["success"][sel]
        t = out["success_time"][sel][ok]
        lo, hi = io.wilson(int(ok.sum()), n)
        row = {**tags, "method": s.label, "setting": s.text, "episodes": n, "successes": int(ok.sum()),
               "time_mean_s": float(t.mean()) if len(t) else None, "time_std_s": float(t.std()) if len(t) else None,
               "success": float(ok.mean()), "success_lo": lo, "success_hi": hi,
               "f_mean": float(out["f_mean"][sel][ok].mean()) if len(t) else None,
               "f_mean_all": float(out["f_mean"][sel].mean())}
        if "placed" in out:
            pl = out["placed"][sel]
            plo, phi = io.wilson(int(pl.sum()), n)
            row |= {"placed": float(pl.mean()), "placed_lo": plo, "placed_hi": phi}
        row |= {f"fail_{name}": int((out["failure"][sel] == j).sum()) for j, name in enumerate(env.FAILURES) if j}
        row |= {"bad_action": int(out["bad_action"][sel].sum()), "ensemble_not_ok": int((~out["ensemble_ok"][sel]).sum())}
        res.append(row)
    return res


def add_speedup(table: list[dict], ref: dict) -> list[dict]:
    """Each row's speed-up over the reference row's time (None where either has no success)."""
    base = ref["time_mean_s"]
    return [r | {"speedup": base / r["time_mean_s"] if base and r["time_mean_s"] else None,
                 "success_vs_ref": r["success"] / ref["success"] if ref["success"] else None} for r in table]


def episode_rows(out: dict, settings, **tags) -> list[dict]:
    """One CSV row per lane: setting, episode, outcome, mean offsets, failure name."""
    res = []
    for i in range(len(out["setting"])):
        t = float(out["success_time"][i])
        res.append({**tags, "setting": settings[int(out["setting"][i])].text, "episode": int(out["episode"][i]),
                    "success": bool(out["success"][i]), "time_s": t if np.isfinite(t) else None,
                    "placed": bool(out["placed"][i]) if "placed" in out else None,
                    "f_mean": float(out["f_mean"][i]), "f_grip_mean": float(out["f_grip_mean"][i]),
                    "failure": env.FAILURES[int(out["failure"][i])]})
    return res


def fastest(table: list[dict]) -> list[dict]:
    """Per method (and policy, control), the row with the shortest mean time among those with a success."""
    best = {}
    for r in table:
        key = (r["method"], r.get("policy"), r.get("control"))
        if r["time_mean_s"] is not None and (key not in best or r["time_mean_s"] < best[key]["time_mean_s"]):
            best[key] = r
    return list(best.values())


def merge_tables(tables: list[list[dict]]) -> list[dict]:
    """Tables of runs on the same episodes as one: the first's reference row, then every setting once.

    Runs split across processes or jobs pair only if their reference rows (row 0, the same setting on
    the same episodes) agree; otherwise a ValueError names the mismatch.
    """
    if not tables or not all(tables):
        raise ValueError("merge_tables: expected one or more non-empty tables")
    ref, key = tables[0][0], lambda r: (r.get("policy"), r.get("control"), r["setting"])
    for i, t in enumerate(tables[1:], 1):
        same = [a == b or (isinstance(a, float) and isinstance(b, float) and abs(a - b) < 1e-9)
                for a, b in ((t[0].get(k), ref.get(k)) for k in ("setting", "episodes", "successes", "time_mean_s"))]
        if not all(same) or key(t[0]) != key(ref):
            raise ValueError(f"table {i}: reference row {key(t[0])} ({t[0]['successes']}/{t[0]['episodes']}) "
                             f"does not match table 0's {key(ref)} ({ref['successes']}/{ref['episodes']}): not paired")
    rows = {}
    for t in tables:
        for r in t:
            rows.setdefault(key(r), r)
    return add_speedup(list(rows.values()), ref)

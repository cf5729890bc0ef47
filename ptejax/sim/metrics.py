"""Why an episode failed, from the simulation state: a small carry updated after every env step.

The paper sorts its four-block failures into colour errors (a block in the wrong box), covariate
shift (the robot stalls or loops, or both arms go for the same spot in the centre) and blocks
ejected or dropped while grasping. `update` tracks, per step and per episode,

    progress   a block lifted by an arm that had not lifted it before, or more blocks sorted than ever
               (a loop that hands the same block back and forth makes no progress)
    stall      no progress for `stall_s`
    conflict   both TCPs within `conflict_dist` of each other near the centre for `conflict_s`
    drop       a block in the air (above `lift_z`) that no gripper holds, outside the boxes, a
               block off the table (a knocked-off block counts as ejected), or an ejection
    eject      a block faster than `blowup_speed` that was within `eject_dist` of a TCP in the last
               `eject_recent_s`: squeezed out of the fingers (the paper's "ejected while grasping")
    wrong      since when each block rests in the other colour's box
    blow-up    non-finite physics, or a block faster than `blowup_speed` (no arm, fall or throw here
               comes near it), unless within `eject_window_s` of an ejection (the thrown block and what it
               hits): the simulator failed, whatever the policy did

and freezes with the env's own outcome (`state.done`). What counts as held, in a box or sorted is
the task's rule (ptejax.sim.tasks, with the env's thresholds), not re-derived here. `classify` names a
blow-up `sim_error` (the rest of the record is then not to be trusted), else the first failure in
time when the episode did not succeed, and `timeout` when none happened (slow but still
progressing). The table helpers at the end (host side) summarise per-episode outcomes.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.sim import env, judge, tasks

CLASSES = ("success", "colour_error", "covariate_shift", "dropped_while_grasping", "timeout", "sim_error")
NEVER = 2**30  # step index of an event that has not happened


@dataclasses.dataclass(frozen=True)
class MetricsConfig:
    """Thresholds of the failure detectors (static)."""

    lift_z: float = 0.05  # a block centre above this (m) is lifted / in the air
    stall_s: float = 10.0  # no progress for this long: stalled
    conflict_dist: float = 0.10  # TCPs closer than this ...
    centre_half: float = 0.15  # ... with their midpoint within |x| < this ...
    conflict_s: float = 1.0  # ... for longer than this: the arms conflict
    box_margin: float = 0.01  # a box's footprint: its inner half width plus this
    blowup_speed: float = 3.0  # m/s; a block dropped from 0.3 m lands at 2.4 m/s, the TCP moves at <= 1 m/s
    eject_dist: float = 0.08  # a fast block this close to a TCP ...
    eject_recent_s: float = 0.25  # ... this recently was ejected by it ...
    eject_window_s: float = 0.5  # ... and fast blocks are no blow-up for this long after (it flies, hits, bounces)

    def __post_init__(self):
        if min(self.lift_z, self.stall_s, self.conflict_dist, self.conflict_s, self.blowup_speed,
               self.eject_dist, self.eject_recent_s, self.eject_window_s) <= 0:
            raise ValueError(f"{self}: thresholds must be > 0")


@functools.partial(jax.tree_util.register_dataclass, data_fields=[
    "lifted_by", "best_sorted", "last_progress", "conflict_run", "stall_t", "conflict_t", "drop_t",
    "grasp_drop", "off_table", "wrong_since", "near_t", "eject_t", "blowup_t", "frozen"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class MetricsState:
    """Failure detectors of one episode; times are control steps (NEVER: not yet)."""

    lifted_by: jax.Array  # (N, 2) bool: block i has been lifted by arm k
    best_sorted: jax.Array  # () most blocks sorted at one time
    last_progress: jax.Array  # () step of the last progress
    conflict_run: jax.Array  # () consecutive steps of arm conflict
    stall_t: jax.Array  # () first step of a stall
    conflict_t: jax.Array  # () first step of a conflict
    drop_t: jax.Array  # () first step a block was in free air or off the table
    grasp_drop: jax.Array  # (N,) bool: block i was in free air outside the boxes
    off_table: jax.Array  # (N,) bool: block i left the table
    wrong_since: jax.Array  # (N,) step since which block i rests in the wrong box
    near_t: jax.Array  # (N,) last step block i was within eject_dist of a TCP
    eject_t: jax.Array  # (N,) first step block i was ejected from a gripper
    blowup_t: jax.Array  # () first step of non-finite physics or an impossibly fast block
    frozen: jax.Array  # () bool: the env's outcome is final; no more updates

    def replace(self, **kw) -> "MetricsState":
        return dataclasses.replace(self, **kw)


def init(n_blocks: int) -> MetricsState:
    """Detectors at the start of an episode."""
    never = jnp.array(NEVER, jnp.int32)
    zero = jnp.zeros((), jnp.int32)
    return MetricsState(
        lifted_by=jnp.zeros((n_blocks, 2), bool), best_sorted=zero, last_progress=zero, conflict_run=zero,
        stall_t=never, conflict_t=never, drop_t=never, grasp_drop=jnp.zeros(n_blocks, bool),
        off_table=jnp.zeros(n_blocks, bool), wrong_since=jnp.full(n_blocks, NEVER, jnp.int32),
        near_t=jnp.full(n_blocks, NEVER, jnp.int32), eject_t=jnp.full(n_blocks, NEVER, jnp.int32),
        blowup_t=never, frozen=jnp.array(False))


def arms_conflict(mcfg: MetricsConfig, world: env.World, data) -> jax.Array:
    """() bool: both TCPs close together near the centre of the table."""
    tcp = data.site_xpos[jnp.array(world.idx.tcp_site)]  # (2, 3)
    close = jnp.linalg.norm(tcp[0] - tcp[1]) < mcfg.conflict_dist
    return close & (jnp.abs(0.5 * (tcp[0, 0] + tcp[1, 0])) < mcfg.centre_half)


def too_fast(mcfg: MetricsConfig, world: env.World, data) -> tuple[jax.Array, jax.Array]:
    """() bool: the physics state is finite; (N,) bool: block i moves faster than anything here can throw it."""
    vel, _ = judge.block_velocities(world, data)  # (N, 3) linear
    finite = jnp.all(jnp.isfinite(data.qpos)) & jnp.all(jnp.isfinite(data.qvel))
    return finite, jnp.linalg.norm(vel, axis=1) > mcfg.blowup_speed


def _ejections(mcfg: MetricsConfig, world: env.World, m: MetricsState, data, pos: jax.Array, t, dt):
    """New near_t, eject_t, this step's ejections (N,) and whether the physics blew up ()."""
    tcp = data.site_xpos[jnp.array(world.idx.tcp_site)]  # (2, 3)
    near = jnp.any(jnp.linalg.norm(pos[:, None, :] - tcp[None], axis=-1) < mcfg.eject_dist, axis=1)  # (N,)
    near_t = jnp.where(near, t, m.near_t)
    recent = (near_t < NEVER) & ((t - near_t) * dt <= mcfg.eject_recent_s)
    finite, fast = too_fast(mcfg, world, data)
    now = fast & recent & finite & (m.eject_t == NEVER)
    eject_t = jnp.where(now, t, m.eject_t)
    latest = jnp.max(jnp.where(eject_t < NEVER, eject_t, -1))  # the last ejection, -1: none
    excused = (latest >= 0) & ((t - latest) * dt <= mcfg.eject_window_s)
    return near_t, eject_t, now, ~finite | (jnp.any(fast) & ~excused)


def _first(t_old: jax.Array, now: jax.Array, t: jax.Array) -> jax.Array:
    """Latch the first step at which `now` held."""
    return jnp.where(now & (t_old == NEVER), t, t_old)


def _progress(mcfg: MetricsConfig, m: MetricsState, held: jax.Array, pos: jax.Array, srt, t):
    """New lifted_by, best_sorted and last_progress."""
    lifted_by = m.lifted_by | (held & (pos[:, 2:3] > mcfg.lift_z))
    best = jnp.maximum(m.best_sorted, jnp.sum(srt).astype(jnp.int32))
    gained = jnp.any(lifted_by & ~m.lifted_by) | (best > m.best_sorted)
    return lifted_by, best, jnp.where(gained, t, m.last_progress)


def _update(mcfg: MetricsConfig, world: env.World, m: MetricsState, state: env.State) -> MetricsState:
    """All detectors, one step."""
    t = state.t.astype(jnp.int32)
    pos, _ = judge.block_poses(world, state.data)
    held = judge.held_by(world, state.data)  # (N, 2)
    srt, wrong, off = judge.block_status(world, state)
    lifted_by, best, last = _progress(mcfg, m, held, pos, srt, t)
    free_air = (pos[:, 2] > mcfg.lift_z) & ~jnp.any(held, 1) & ~jnp.any(tasks.in_box(pos, mcfg.box_margin), 1)
    grasp_drop, off_table = m.grasp_drop | free_air, m.off_table | off
    run = jnp.where(arms_conflict(mcfg, world, state.data), m.conflict_run + 1, 0)
    dt = world.cfg.ctrl_dt
    near_t, eject_t, ejected, blown = _ejections(mcfg, world, m, state.data, pos, t, dt)
    blown = blown | state.sim_error  # env.physics kept the last finite state
    return m.replace(
        lifted_by=lifted_by, best_sorted=best, last_progress=last, conflict_run=run,
        stall_t=_first(m.stall_t, (t - last) * dt > mcfg.stall_s, t),
        conflict_t=_first(m.conflict_t, run * dt > mcfg.conflict_s, t),
        drop_t=_first(m.drop_t, jnp.any(free_air | off | ejected), t),
        grasp_drop=grasp_drop | ejected, off_table=off_table,
        wrong_since=jnp.where(wrong, jnp.minimum(m.wrong_since, t), NEVER),
        near_t=near_t, eject_t=eject_t, blowup_t=_first(m.blowup_t, blown, t))


def update(mcfg: MetricsConfig, world: env.World, m: MetricsState, state: env.State) -> MetricsState:
    """Detectors after an env step; frozen from the step at which the env's outcome became final."""
    new = _update(mcfg, world, m, state)
    new = jax.tree.map(lambda old, x: jnp.where(m.frozen, old, x), m, new)
    return new.replace(frozen=m.frozen | state.done)


def classify(m: MetricsState, success: jax.Array) -> jax.Array:
    """Index into CLASSES: success, else sim_error after a blow-up, else the first failure in time, else timeout."""
    times = jnp.stack([jnp.min(m.wrong_since), jnp.minimum(m.stall_t, m.conflict_t), m.drop_t])  # (3,)
    first = 1 + jnp.argmin(times)  # ties: colour error before covariate shift before drop
    cls = jnp.where(m.blowup_t < NEVER, 5, jnp.where(jnp.min(times) < NEVER, first, 4))
    return jnp.where(success, 0, cls).astype(jnp.int32)


def summary(m: MetricsState, state: env.State, dt: float) -> dict:
    """Per-episode failure record (arrays; vmap-friendly): class, flags and event times in seconds."""
    sec = lambda t: jnp.where(t < NEVER, t * dt, jnp.inf).astype(jnp.float32)
    return {"class": classify(m, state.success), "stalled": m.stall_t < NEVER,
            "conflict": m.conflict_t < NEVER, "grasp_drop": jnp.any(m.grasp_drop),
            "off_table": jnp.any(m.off_table), "colour_error": jnp.any(m.wrong_since < NEVER),
            "ejected": jnp.any(m.eject_t < NEVER), "eject_s": sec(jnp.min(m.eject_t)),
            "blowup": m.blowup_t < NEVER, "blowup_s": sec(m.blowup_t),
            "stall_s": sec(m.stall_t), "conflict_s": sec(m.conflict_t), "drop_s": sec(m.drop_t),
            "wrong_s": sec(jnp.min(m.wrong_since)), "last_progress_s": sec(m.last_progress),
            "n_lifted": jnp.sum(jnp.any(m.lifted_by, 1)).astype(jnp.int32),
            "n_sorted": jnp.sum(state.sorted).astype(jnp.int32), "n_wrong": jnp.sum(state.wrong).astype(jnp.int32),
            "placed": state.placed, "placed_time": state.placed_time}


# ----------------------------------------------------------------------------- tables (host side)

def counts(classes, n_classes: int = len(CLASSES)) -> dict:
    """{class name: count} of a 1-D array of class indices."""
    c = np.bincount(np.asarray(classes).ravel(), minlength=n_classes)
    return {name: int(c[i]) for i, name in enumerate(CLASSES)}


def _mean_std(x: np.ndarray) -> tuple[float | None, float | None]:
    return (float(x.mean()), float(x.std())) if x.size else (None, None)


def outcome_row(out: dict, sel=None) -> dict:
    """Table row of per-episode outcomes (arrays success, success_time, failure and, where present, placed,
    placed_time; sel: an optional (B,) mask): rates, mean ± std times of the successes, failure counts."""
    n = len(np.asarray(out["success"]))
    sel = np.ones(n, bool) if sel is None else np.asarray(sel, bool)
    ok = np.asarray(out["success"], bool)[sel]
    fail = np.asarray(out["failure"])[sel]
    mean, std = _mean_std(np.asarray(out["success_time"])[sel][ok])
    row = {"episodes": int(sel.sum()), "success": float(ok.mean()) if ok.size else None,
           "mean_time_s": mean, "std_time_s": std,
           "failures": {k: int((fail == i).sum()) for i, k in enumerate(tasks.FAILURES) if i}}
    if "placed" in out:
        placed = np.asarray(out["placed"], bool)[sel]
        pmean, pstd = _mean_std(np.asarray(out["placed_time"])[sel][placed])
        row |= {"placed": float(placed.mean()) if placed.size else None, "mean_placed_time_s": pmean,
                "std_placed_time_s": pstd}
    return row


def _pooled_time(rows: list, weights: list, mean_key: str, std_key: str) -> dict:
    """Weighted mean of the rows' mean times and (where every row has one) the pooled std."""
    w = max(sum(weights), 1)
    mean = sum(k * (r[mean_key] or 0.0) for k, r in zip(weights, rows)) / w
    out = {mean_key: mean}
    if all(r.get(std_key) is not None or k == 0 for k, r in zip(weights, rows)):
        # within-row variance plus the spread of the row means
        var = sum(k * ((r.get(std_key) or 0.0) ** 2 + ((r[mean_key] or 0.0) - mean) ** 2)
                  for k, r in zip(weights, rows)) / w
        out[std_key] = var ** 0.5
    return out


def pool_rows(rows: list) -> dict:
    """One row from outcome rows of disjoint episode sets (other runs' seeds): as if their episodes were one set."""
    n = sum(r["episodes"] for r in rows)
    ok = [round(r["success"] * r["episodes"]) for r in rows]
    out = {"episodes": n, "success": sum(ok) / n, "successes": sum(ok),
           **_pooled_time(rows, ok, "mean_time_s", "std_time_s"),
           "failures": {k: sum(r["failures"][k] for r in rows) for k in rows[0]["failures"]}}
    if all("placed" in r for r in rows):
        placed = [round(r["placed"] * r["episodes"]) for r in rows]
        out |= {"placed": sum(placed) / n, "n_placed": sum(placed),
                **_pooled_time(rows, placed, "mean_placed_time_s", "std_placed_time_s")}
    return out


def merge_results(results: list) -> list:
    """Pool result dicts (task, episodes, ..., conditions: {name: row}) of several runs per task and condition."""
    by_task = {}
    for r in results:
        by_task.setdefault(r["task"], []).append(r)
    merged = []
    for task, rs in by_task.items():
        whole = [{**r, "failures": {k: sum(c["failures"][k] for c in r["conditions"].values())
                                    for k in next(iter(r["conditions"].values()))["failures"]}} for r in rs]
        merged.append({"task": task, **pool_rows(whole), "runs": len(rs),
                       "conditions": {c: pool_rows([r["conditions"][c] for r in rs]) for c in rs[0]["conditions"]},
                       "bad_action": sum(r["bad_action"] for r in rs),
                       "wall_s_incl_compile": sum(r["wall_s_incl_compile"] for r in rs),
                       "device": sorted({r["device"] for r in rs})})
    return merged

"""How a chunking policy's predictions become this step's action: PTE (fixed or adaptive f) or chunked execution.

Every closed-loop rollout (the f-sweep, the speed-up comparison, videos, traces, detectors) selects
its action here, so a new way of executing chunks is one change in one place. A lane's settings are
traced values (`Lane`), so lanes of different methods and settings run side by side in one vmapped
program; the per-lane selection state is a `Selection` (opaque to the rollout).

mode 0, PTE (the paper, eqs. 2-4): push the chunk predicted at step t into the ensembler and execute
the weighted mean of the predictions for step t + f. `Lane.f` is a pair [f for the poses, f for the
two grip channels]: [f, f] is the paper's PTE, [f, 0] is `grip_now` (the arms move f steps ahead
while the grippers follow the present's ensemble). With `sched` != 0 the pose offset is chosen at
every step by ptejax.pte.schedules in [fmin, f[0]], and the grip offset is min(that, f[1]).

mode 1, chunked execution (ACT without temporal ensembling): query the policy every n steps and run
the chunk open loop; with stride r > 1 execute every r-th action of it (the naive speed-up:
actions 0, r, 2r, ..., so r (n - 1) < k).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.pte import ensemble, schedules
from ptejax.sim.control import ACTION_DIM

GRIPS = schedules.GRIPS  # the two grip channels of an action
PTE, CHUNKED = 0, 1


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Lane:
    """Per-lane (traced) settings of the action selection; leading batch dims under vmap."""

    f: jax.Array  # (2,) int32: proleptic offset of the poses, of the grippers (adaptive: their maxima)
    m: jax.Array  # () float32: the ensemble's weight slope (paper: 0.05)
    sched: jax.Array  # () int32: adaptive caps on f (bits schedules.GRIP, SPREAD, SPEED, CALM); 0: fixed f
    fmin: jax.Array  # () int32: the smallest adaptive pose offset
    params: jax.Array  # (len(schedules.PARAMS),) float32: the schedule's parameters
    mode: jax.Array  # () int32: PTE or CHUNKED
    query_every: jax.Array  # () int32: chunked: steps between policy queries
    stride: jax.Array  # () int32: chunked: stride through the chunk (1: plain chunked execution)


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Selection:
    """The action selection's state of one lane."""

    ens: ensemble.EnsembleState  # the k latest chunks (PTE)
    held: jax.Array  # (k, D) the chunk being executed open loop (chunked)
    age: jax.Array  # () int32 steps taken (chunked: a query every n of them)
    f: jax.Array  # (2,) int32 the offsets used at the last step (chunked: the lead (r - 1) i of action r i)
    since: jax.Array  # () int32 steps since a grip event was last imminent (schedules.GRIP)


def _column(x, b: int, dtype) -> np.ndarray:
    """x broadcast to (b,) of dtype."""
    return np.array(np.broadcast_to(np.asarray(x, dtype), (b,)))


def lanes(fs, ms, grip_fs=None, *, sched=0, fmin=0, params=None, mode=PTE, n=1, r=1) -> Lane:
    """A batch of lanes from host arrays: fs (B,) or (B, 2) [pose, grip] ints, ms (B,) or scalar.

    grip_fs (B,) overrides the grip offsets (e.g. zeros for grip_now). sched, fmin, mode, n, r:
    scalars or (B,); params: {name in schedules.PARAMS: scalar or (B,)}, the rest take
    schedules.DEFAULTS. The defaults give the paper's PTE with fixed f.
    """
    fs = np.asarray(fs)
    if fs.ndim == 1:
        fs = np.stack([fs, fs], axis=1)
    if fs.ndim != 2 or fs.shape[1] != 2:
        raise ValueError(f"fs has shape {fs.shape}; expected (B,) or (B, 2) [pose offset, grip offset]")
    if not np.issubdtype(fs.dtype, np.integer):
        raise ValueError(f"f values must be integers, got dtype {fs.dtype}")
    b = len(fs)
    if grip_fs is not None:
        fs = np.stack([fs[:, 0], np.broadcast_to(np.asarray(grip_fs), (b,))], axis=1)
    params = dict(params or {})
    unknown = sorted(set(params) - set(schedules.PARAMS))
    if unknown:
        raise ValueError(f"schedule parameters {unknown}: allowed {list(schedules.PARAMS)}")
    p = np.stack([_column(params.get(k, schedules.DEFAULTS[k]), b, np.float32) for k in schedules.PARAMS], axis=1)
    i32 = lambda x: _column(x, b, np.int32)
    return Lane(f=fs.astype(np.int32), m=_column(ms, b, np.float32), sched=i32(sched), fmin=i32(fmin), params=p,
                mode=i32(mode), query_every=i32(n), stride=i32(r))


def check(lane: Lane, k: int) -> None:
    """Refuse concrete settings that would give no meaningful action (one line naming the value)."""
    f, m = np.asarray(lane.f), np.asarray(lane.m)
    if f.size and (f.min() < 0 or f.max() >= k):
        bad = sorted(set(int(v) for v in f.ravel() if not 0 <= v < k))
        raise ValueError(f"f values {bad} are outside the allowed range [0, {k}) (k = the policy's chunk)")
    if not np.all(np.isfinite(m)):
        raise ValueError(f"m = {m[~np.isfinite(m)][0]}: the ensemble weight slope must be a finite number")
    sched, fmin, p = np.asarray(lane.sched), np.asarray(lane.fmin), np.asarray(lane.params)
    if np.any((sched < 0) | (sched > schedules.ALL)):
        raise ValueError(f"sched {sorted(set(sched.ravel().tolist()))}: allowed bit masks of {schedules.NAMES}")
    if np.any((fmin < 0) | (fmin > f[..., 0])):
        raise ValueError(f"fmin {sorted(set(fmin.ravel().tolist()))}: allowed 0 <= fmin <= f (the largest offset)")
    if not np.all(np.isfinite(p)) or np.any(p < 0):
        raise ValueError(f"schedule parameters {p[~np.isfinite(p) | (p < 0)][:3].tolist()}: must be finite and >= 0")
    mode, n, r = np.asarray(lane.mode), np.asarray(lane.query_every), np.asarray(lane.stride)
    if np.any((mode != PTE) & (mode != CHUNKED)):
        raise ValueError(f"mode {sorted(set(mode.ravel().tolist()))}: allowed {PTE} (PTE) or {CHUNKED} (chunked)")
    if np.any((n < 1) | (r < 1) | (r * (n - 1) > k - 1)):
        bad = sorted({(int(a), int(b)) for a, b in zip(n.ravel(), r.ravel()) if a < 1 or b < 1 or b * (a - 1) > k - 1})
        raise ValueError(f"chunked (n, r) {bad}: need n, r >= 1 and r (n - 1) < k = {k} (actions 0, r, ... of a chunk)")


def init(k: int) -> Selection:
    """The selection state of one lane: an empty ensembler of k-step chunks, nothing held."""
    return Selection(ens=ensemble.init(k, ACTION_DIM), held=jnp.zeros((k, ACTION_DIM)),
                     age=jnp.zeros((), jnp.int32), f=jnp.zeros(2, jnp.int32),
                     since=jnp.full((), schedules.FAR, jnp.int32))


def select(sel: Selection, chunk, lane: Lane, *, newest_first: bool = True):
    """Push this step's chunk (k, 26) and select the action: (sel, action (26,), ok () bool).

    ok is False where the ensembler had nothing to give (f clipped, no chunk) or the action is not
    finite (a NaN slope or chunk), so a bad lane is reported rather than silently patched by the env.
    """
    ens = ensemble.push(sel.ens, chunk)
    f, since = schedules.offset(ens, chunk, lane.sched, lane.fmin, lane.f[0], lane.params, sel.f[0], sel.since)
    f_grip = jnp.where(lane.sched == 0, lane.f[1], jnp.minimum(f, lane.f[1]))
    a, ok = ensemble.action(ens, f, lane.m, newest_first=newest_first)
    a_grip, ok_grip = ensemble.action(ens, f_grip, lane.m, newest_first=newest_first)
    grips = jnp.array(GRIPS)
    a = a.at[grips].set(a_grip[grips])
    # chunked: a fresh chunk every n steps, action r i of it at the i-th step after the query
    i = sel.age % lane.query_every
    held = jnp.where(i == 0, chunk, sel.held)
    a_chunk = held[jnp.minimum(lane.stride * i, chunk.shape[0] - 1)]
    chunked = lane.mode == CHUNKED
    lead = (lane.stride - 1) * i
    sel = Selection(ens=ens, held=held, age=sel.age + 1, since=since,
                    f=jnp.where(chunked, jnp.stack([lead, lead]), jnp.stack([f, f_grip])).astype(jnp.int32))
    a = jnp.where(chunked, a_chunk, a)
    return sel, a, jnp.where(chunked, True, ok & ok_grip) & jnp.all(jnp.isfinite(a))

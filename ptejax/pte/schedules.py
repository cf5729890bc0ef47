"""Adaptive PTE: the proleptic offset f chosen at every step from what the policy itself predicts.

The paper fixes f for a whole episode; here a lane's `sched` (a bit mask, traced) switches on caps
on f, each read from the newest chunk C (k, D) or the ensembler's B_{t+f'} (no retraining):

  GRIP   (1): a grip channel is predicted to change e steps ahead (|C[e, g] - C[0, g]| > grip_thr):
              f <= e - margin, and f = fmin while the change is imminent (e - margin <= fmin) and for
              `hold` steps after it, so grasps and releases run at fmin and free motion fast.
  SPREAD (2): f <= the last f' before the live predictions of B_{t+f'} disagree: their RMS distance
              from their mean (TCP positions, the worse arm) passes `spread` metres.
  SPEED  (4): the controller's P-law turns a target lead d into a TCP speed kp * d (saturating at
              ControlConfig.v_max, 1 m/s): f <= the last f' with kp * |p_{t+f'} - p_t| <= `speed`
              (m/s), p from C, so the arm is not asked for more than it can follow.
  CALM   (8): the opposite reading of the spread, after DemoSpeedup's entropy: where the predictions
              of the present B_t agree (spread s_0 small) the demonstration was precise, where they
              disagree it was casual; f <= fmin + (f_max - fmin) min(1, s_0 / `calm`), slow when precise.

The caps combine by min (sched = GRIP | SPEED takes both), then f may rise by at most `rise` per
step (it may fall at once: a jump ahead at once throws the arm, and the policy's grip with it), and f is clipped into [fmin, f_max] with f_max = Lane.f[0] < k.
sched = 0 is the paper's fixed f. Everything is arithmetic on masks, so lanes with different
schedules and parameters run in one vmapped program.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ptejax.sim import control
from ptejax.pte import ensemble

GRIP, SPREAD, SPEED, CALM = 1, 2, 4, 8
NAMES = {"grip": GRIP, "spread": SPREAD, "speed": SPEED, "calm": CALM}
ALL = GRIP | SPREAD | SPEED | CALM
PARAMS = ("margin", "hold", "grip_thr", "spread", "speed", "rise", "calm")  # Lane.params, in this order
DEFAULTS = {"margin": 2.0, "hold": 3.0, "grip_thr": 0.1, "spread": 0.03, "speed": 1.0, "rise": 1.0, "calm": 0.03}
POS = (0, 1, 2, control.POSE_DIM, control.POSE_DIM + 1, control.POSE_DIM + 2)  # TCP positions, both arms
GRIPS = (control.POSE_DIM - 1, control.ACTION_DIM - 1)  # the two grip channels of an action
KP = control.ControlConfig().kp_lin  # 1/s: the controller's target lead -> TCP speed gain
FAR = 1 << 20  # `since` of a lane that never saw a grip event


def param(p: jax.Array, name: str) -> jax.Array:
    """One named entry of a lane's parameter vector p (len(PARAMS),)."""
    return p[PARAMS.index(name)]


def first(mask: jax.Array) -> jax.Array:
    """Index of the first True of a (k,) mask, k where there is none."""
    k = mask.shape[-1]
    return jnp.min(jnp.where(mask, jnp.arange(k), k), axis=-1)


def grip_event(chunk: jax.Array, thr) -> jax.Array:
    """Steps ahead (1..k-1) at which the chunk (k, D) first moves a grip channel by more than thr; k if never."""
    g = chunk[:, jnp.array(GRIPS)]  # (k, 2)
    return first(jnp.max(jnp.abs(g - g[0]), axis=-1) > thr)


def arm_positions(x: jax.Array) -> jax.Array:
    """(..., D) actions -> (..., 2, 3) TCP positions of the two arms."""
    return x[..., jnp.array(POS)].reshape(x.shape[:-1] + (2, 3))


def lead(chunk: jax.Array) -> jax.Array:
    """(k,) distance (m) of the chunk's TCP position f' steps ahead from its first, the worse arm."""
    p = arm_positions(chunk)  # (k, 2, 3)
    return jnp.max(jnp.linalg.norm(p - p[0], axis=-1), axis=-1)


def spread(ens: ensemble.EnsembleState) -> jax.Array:
    """(k,) RMS distance (m) of B_{t+f'}'s live TCP predictions from their mean, the worse arm (0 if < 2 live)."""
    x, live = jax.vmap(lambda f: ensemble.predictions(ens, f))(jnp.arange(ens.k))  # (k, k, D), (k, k)
    p = arm_positions(x)  # (k f', k j, 2, 3)
    w = live[..., None, None].astype(p.dtype)
    count = jnp.sum(live, axis=-1)  # (k,)
    mean = jnp.sum(w * p, axis=1) / jnp.maximum(count, 1)[:, None, None]  # (k, 2, 3)
    sq = jnp.sum(w * jnp.square(p - mean[:, None]), axis=(1, 3)) / jnp.maximum(count, 1)[:, None]  # (k, 2)
    return jnp.where(count >= 2, jnp.sqrt(jnp.max(sq, axis=-1)), 0.0)


def offset(ens: ensemble.EnsembleState, chunk: jax.Array, sched, fmin, fmax, p, f_prev, since):
    """This step's pose offset and the updated `since`: (f () int32 in [fmin, fmax], since () int32).

    ens holds this step's chunk already (pushed); chunk (k, D) is that chunk; sched the cap bits;
    fmin <= fmax < k ints; p the lane's parameters (PARAMS); f_prev the offset used at the last step;
    since the steps since a grip event was last imminent. sched = 0 returns fmax.
    """
    k = chunk.shape[0]
    on = lambda bit: (sched & bit) != 0
    grip_cap = grip_event(chunk, param(p, "grip_thr")) - param(p, "margin").astype(jnp.int32)
    s = spread(ens)  # (k,)
    spread_cap = first(s > param(p, "spread")) - 1
    speed_cap = first(KP * lead(chunk) > param(p, "speed")) - 1
    calm = jnp.minimum(1.0, s[0] / jnp.maximum(param(p, "calm"), 1e-9))
    calm_cap = fmin + jnp.floor((fmax - fmin) * calm).astype(jnp.int32)
    cap = jnp.asarray(fmax, jnp.int32)
    cap = jnp.where(on(GRIP), jnp.minimum(cap, grip_cap), cap)
    cap = jnp.where(on(SPREAD), jnp.minimum(cap, spread_cap), cap)
    cap = jnp.where(on(SPEED), jnp.minimum(cap, speed_cap), cap)
    cap = jnp.where(on(CALM), jnp.minimum(cap, calm_cap), cap)
    imminent = on(GRIP) & (grip_cap <= fmin)
    since = jnp.where(imminent, 0, jnp.minimum(since + 1, FAR))
    cap = jnp.where(on(GRIP) & (since < param(p, "hold")), fmin, cap)
    cap = jnp.minimum(cap, f_prev + param(p, "rise").astype(jnp.int32))
    f = jnp.clip(jnp.clip(cap, fmin, fmax), 0, k - 1)
    return jnp.where(sched == 0, fmax, f).astype(jnp.int32), since.astype(jnp.int32)

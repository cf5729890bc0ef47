"""Demonstrators of equal task time: the move speed that keeps the mean last release at a target.

The slack study trains on demonstrators that differ only in where the time goes: a longer dwell at the
grasps and releases is paid for by faster moves between contacts, so that every demonstrator sorts in
the same mean time (the paper's teleoperator: 7.27 s for one block at ACT's f = 0 pace, 34 s for four).
The task time of a plan is the moment its last release begins (the fingers start opening over the box,
after the release dwell): what `placed` waits for, without the arms' trip home. It is read from the plan
alone (no physics), so the speed is found by bisection over many resets in seconds on a CPU.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import keys as keyspace
from ptejax.sim import env, expert


def release_time(p: expert.Plan) -> jax.Array:
    """() s at which the plan's last release begins (the segment that opens the fingers starts)."""
    grip = jnp.max(p.goals[:, :, 4], axis=1)  # (S + 1,) row k + 1: segment k's goal
    opens = (grip[1:] < 0.5) & (grip[:-1] > 0.5)  # (S,) segment k opens the fingers
    k = opens.shape[0] - 1 - jnp.argmax(opens[::-1])  # the last one
    return jnp.where(k > 0, p.t_end[jnp.maximum(k - 1, 0)], 0.0)


def layouts(world: env.World, n: int, seed: int = 0) -> tuple:
    """(reset states, plan keys) of the first n demonstration episodes of `seed`, split as the collector splits."""
    ks = keyspace.episodes("demo", seed, np.arange(n))  # (n, 2)
    k_reset, k_plan = jax.vmap(jax.random.split, out_axes=1)(ks)  # (n, 2) each
    cond = jnp.arange(n) % 4
    states = jax.jit(jax.vmap(lambda k, c: env.reset(world, k, c)))(k_reset, cond)
    return states, k_plan


def mean_release_time(world: env.World, ecfg: expert.ExpertConfig, states, plan_keys) -> float:
    """Mean release_time of ecfg's plans over the given resets and plan keys."""
    t = jax.vmap(lambda s, k: release_time(expert.plan(world, s, k, ecfg)))(states, plan_keys)
    return float(jnp.mean(t))


def speed_for_time(world: env.World, ecfg: expert.ExpertConfig, target: float, states, plan_keys,
                   lo: float = 0.05, hi: float = 2.0, tol: float = 1e-4) -> float:
    """The move speed (m/s) at which ecfg's mean release time is `target` s (bisection; ValueError if out of reach)."""
    if not np.isfinite(target) or target <= 0:
        raise ValueError(f"target={target!r}: allowed a finite time > 0 s")
    at = lambda v: mean_release_time(world, dataclasses.replace(ecfg, speed=v), states, plan_keys)
    t_lo, t_hi = at(lo), at(hi)  # slower is later
    if not t_hi <= target <= t_lo:
        raise ValueError(f"target {target:.3f} s: out of reach for speeds {lo}-{hi} m/s "
                         f"({t_hi:.3f}-{t_lo:.3f} s with dwells {ecfg.grasp_dwell} / {ecfg.release_dwell} s)")
    while hi - lo > tol:
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if at(mid) > target else (lo, mid)
    return 0.5 * (lo + hi)

"""Rollouts that also carry the failure detectors of ptejax.metrics, each batch ONE jitted program.

They compose ptejax.rollout's steps (the same expert and policy code paths as data collection and
the f-sweep) with `metrics.update` after every env step, and return one record per episode: the
env's outcome, the failure class and flags (metrics.summary) and the box each block ended in.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np

from ptejax import ensemble, env, expert, metrics, rollout
from ptejax.control import ACTION_DIM


def final_box(state: env.State) -> jax.Array:
    """(N,) the box each block rested in when the env's outcome froze (or at the end): 0 right, 1 left, -1 neither."""
    own = env.box_side(state.block_color, state.swapped)  # (N,)
    right = jnp.where(own == 0, state.sorted, state.wrong)
    left = jnp.where(own == 1, state.sorted, state.wrong)
    return jnp.where(right, 0, jnp.where(left, 1, -1)).astype(jnp.int32)


def record(sys: env.Sys, state: env.State, m: metrics.MetricsState) -> dict:
    """Per-episode outcome: the env's metrics, the failure record and where each block ended."""
    return {"success": state.success, "success_time": state.success_time, "env_failure": state.failure,
            "condition": jnp.where(state.swapped, 1, 0) + jnp.where(state.lights_off, 2, 0),
            "swapped": state.swapped, "block_color": state.block_color, "box": final_box(state),
            "bad_action": state.bad_action} | metrics.summary(m, state, sys.cfg.ctrl_dt)


# ----------------------------------------------------------------------------- expert


def _expert_step(sys: env.Sys, mcfg: metrics.MetricsConfig, plan: expert.Plan, carry, _):
    """One demonstrator step (rollout's), then the detectors."""
    state, m = carry
    state, _ = rollout._expert_step(sys, plan, state, None)
    return (state, metrics.update(mcfg, sys, m, state)), None


def expert_episode(sys: env.Sys, key, condition, steps: int, ecfg: expert.ExpertConfig,
                   mcfg: metrics.MetricsConfig) -> dict:
    """One demonstrator episode (the same keys give the same episode as rollout.expert_episode)."""
    k_reset, k_plan = jax.random.split(key)
    state = env.reset(sys, k_reset, condition)
    plan = expert.plan(sys, state, k_plan, ecfg)
    body = functools.partial(_expert_step, sys, mcfg, plan)
    (state, m), _ = jax.lax.scan(body, (state, metrics.init(sys.cfg.n_blocks)), None, length=steps)
    return record(sys, state, m) | {"plan_s": expert.duration(plan)}


@functools.partial(jax.jit, static_argnames=("steps", "ecfg", "mcfg"))
def expert_episodes(sys: env.Sys, keys, conditions, steps: int,
                    ecfg: expert.ExpertConfig = expert.ExpertConfig(),
                    mcfg: metrics.MetricsConfig = metrics.MetricsConfig()) -> dict:
    """A batch of demonstrator episodes with failure records: keys (B, 2), conditions (B,)."""
    return jax.vmap(lambda k, c: expert_episode(sys, k, c, steps, ecfg, mcfg))(keys, conditions)


# ----------------------------------------------------------------------------- policy


@dataclasses.dataclass(frozen=True)
class Probe:
    """Static settings of a policy rollout with detectors."""

    spec: rollout.PolicySpec
    mcfg: metrics.MetricsConfig = metrics.MetricsConfig()


def _policy_step(sys: env.Sys, probe: Probe, params, norm, f, m, carry, _):
    """rollout's policy step (observe -> ACT -> PTE ensembler -> physics), then the detectors."""
    inner, mets = carry
    inner, _ = rollout._policy_step(sys, probe.spec, params, norm, f, m, inner, None)
    return (inner, metrics.update(probe.mcfg, sys, mets, inner[0])), None


def policy_episode(sys: env.Sys, probe: Probe, params, norm, key, condition, f, m, steps: int,
                   start=None) -> dict:
    """One closed-loop episode; start = (pos (N, 3), yaw (N,)) overrides the reset's block layout."""
    state = env.reset(sys, key, condition)
    if start is not None:
        state = env.set_blocks(sys, state, start[0], start[1])
    ens = ensemble.init(probe.spec.act_cfg.chunk, ACTION_DIM)
    first = rollout._policy_obs(state.obs, probe.spec.act_cfg)
    body = functools.partial(_policy_step, sys, probe, params, norm, f, m)
    carry = ((state, ens, first, jnp.array(True)), metrics.init(sys.cfg.n_blocks))
    ((state, _, _, ok), mets), _ = jax.lax.scan(body, carry, None, length=steps)
    return record(sys, state, mets) | {"f": jnp.asarray(f), "ensemble_ok": ok}


@functools.partial(jax.jit, static_argnames=("probe", "steps"))
def _policy_episodes(sys, probe, params, norm, keys, conditions, fs, ms, starts, steps):
    run = lambda k, c, f, m, s: policy_episode(sys, probe, params, norm, k, c, f, m, steps, s)
    return jax.vmap(run)(keys, conditions, fs, ms, starts)


def policy_episodes(sys: env.Sys, probe: Probe, params, norm, keys, conditions, fs, ms, steps: int,
                    starts=None) -> dict:
    """A flat batch of closed-loop episodes with failure records, sharded over the local devices.

    keys (B, 2), conditions (B,), fs (B,) ints in [0, k), ms (B,); optional starts = (pos (B, N, 3),
    yaw (B, N)) replace the reset's block layout. B must be a multiple of the device count.
    """
    fs = np.asarray(fs)
    if fs.min() < 0 or fs.max() >= probe.spec.act_cfg.chunk:
        raise ValueError(f"f values {sorted(set(fs.tolist()))}: allowed [0, {probe.spec.act_cfg.chunk})")
    shard, repl = rollout.shardings(len(fs))
    put = lambda x: None if x is None else jax.device_put(jax.tree.map(jnp.asarray, x), shard)
    sys, params, norm = jax.device_put((sys, params, norm), repl)
    return _policy_episodes(sys, probe, params, norm, put(keys), put(conditions), put(fs.astype(np.int32)),
                            put(np.asarray(ms, np.float32)), put(starts), steps)

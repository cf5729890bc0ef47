"""Rollouts that also carry the failure detectors of ptejax.sim.metrics, each batch ONE jitted program.

They compose ptejax.closedloop.rollout's steps (the same expert and policy code paths as data collection and
the f-sweep) with `metrics.update` after every env step, and return one record per episode: the
env's outcome, the failure class and flags (metrics.summary) and the box each block ended in.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ptejax.sim import env, expert, metrics
from ptejax.policies import base
from ptejax.closedloop import rollout


def final_box(state: env.State) -> jax.Array:
    """(N,) the box each block rested in when the env's outcome froze (or at the end): 0 right, 1 left, -1 neither."""
    own = env.box_side(state.block_color, state.swapped)  # (N,)
    right = jnp.where(own == 0, state.sorted, state.wrong)
    left = jnp.where(own == 1, state.sorted, state.wrong)
    return jnp.where(right, 0, jnp.where(left, 1, -1)).astype(jnp.int32)


def record(world: env.World, state: env.State, m: metrics.MetricsState) -> dict:
    """Per-episode outcome: the env's metrics, the failure record and where each block ended."""
    return {"success": state.success, "success_time": state.success_time, "env_failure": state.failure,
            "condition": jnp.where(state.swapped, 1, 0) + jnp.where(state.lights_off, 2, 0),
            "swapped": state.swapped, "block_color": state.block_color, "box": final_box(state),
            "bad_action": state.bad_action} | metrics.summary(m, state, world.cfg.ctrl_dt)


# ----------------------------------------------------------------------------- expert


def _expert_step(world: env.World, mcfg: metrics.MetricsConfig, plan: expert.Plan, carry, noise):
    """One demonstrator step (rollout's, with its DART noise when there is some), then the detectors."""
    state, m = carry
    state, _ = rollout.expert_step(world, plan, state, noise)
    return (state, metrics.update(mcfg, world, m, state)), None


def expert_episode(world: env.World, key, condition, steps: int, ecfg: expert.ExpertConfig,
                   mcfg: metrics.MetricsConfig, reset_key=None) -> dict:
    """One demonstrator episode (the same keys give the same episode as rollout.expert_episode, DART too).

    reset_key: reset from this key instead, as a policy episode of that key does (rollout.init), so the
    demonstrator and a policy are timed on the same resets; the plan still comes from `key`."""
    k_reset, k_plan = jax.random.split(key)
    k_reset = k_reset if reset_key is None else reset_key
    state = env.reset(world, k_reset, condition)
    plan = expert.plan(world, state, k_plan, ecfg)
    noise = rollout.dart_noise(world, ecfg, k_plan, steps)  # (steps, 2, 6) or None
    body = functools.partial(_expert_step, world, mcfg, plan)
    (state, m), _ = jax.lax.scan(body, (state, metrics.init(world.cfg.n_blocks)), noise, length=steps)
    return record(world, state, m) | {"plan_s": expert.duration(plan)}


@functools.partial(jax.jit, static_argnames=("steps", "ecfg", "mcfg"))
def expert_episodes(world: env.World, keys, conditions, steps: int,
                    ecfg: expert.ExpertConfig = expert.ExpertConfig(),
                    mcfg: metrics.MetricsConfig = metrics.MetricsConfig(), reset_keys=None) -> dict:
    """A batch of demonstrator episodes with failure records: keys (B, 2), conditions (B,); reset_keys (B, 2):
    reset where policy episodes of these keys reset (expert_episode's reset_key), or None."""
    if reset_keys is None:
        return jax.vmap(lambda k, c: expert_episode(world, k, c, steps, ecfg, mcfg))(keys, conditions)
    return jax.vmap(lambda k, c, r: expert_episode(world, k, c, steps, ecfg, mcfg, r))(keys, conditions, reset_keys)


# ----------------------------------------------------------------------------- policy


@dataclasses.dataclass(frozen=True)
class Detectors(rollout.Hook):
    """rollout.Hook that runs metrics.update after every step and returns the failure record."""

    mcfg: metrics.MetricsConfig = metrics.MetricsConfig()

    def init(self, world, carry):
        return metrics.init(world.cfg.n_blocks)

    def update(self, world, h, carry):
        return metrics.update(self.mcfg, world, h, carry.state), None

    def finish(self, world, h, carry):
        return record(world, carry.state, h)


def policy_episodes(world: env.World, spec: base.Policy, params, norm, keys, conditions, lanes, steps: int,
                    mcfg: metrics.MetricsConfig = metrics.MetricsConfig(), starts=None) -> dict:
    """rollout.policy_episodes with the failure detectors: one record per episode (see `record`)."""
    return rollout.policy_episodes(world, spec, params, norm, keys, conditions, lanes, steps, starts,
                                   hook=Detectors(mcfg))

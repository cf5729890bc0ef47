"""Closed-loop rollouts as single jitted programs: `lax.scan` over control steps, `vmap` over episodes.

`expert_episodes` runs the scripted demonstrator (data collection, env checks);
`policy_episodes` (below) runs render -> any registered policy (ptejax/policies/base.py) -> PTE action
selection -> physics, built from public pieces (`init`, `step`, `run` with an optional per-step `Hook`) that
videos, traces and the failure detectors reuse, so every closed-loop figure comes from the same step.
"""
from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import distributed
from ptejax.sim import env, expert
from ptejax.pte import executor
from ptejax.policies import base


def expert_step(world: env.World, plan: expert.Plan, state: env.State, noise=None, extra=None):
    """Record the observation and the demonstrator's action, then step. Returns (state, record).

    With DART noise (2, 6) the env executes expert.perturb(action, noise) but the record keeps the
    clean action: the plan's pose for this step, computed at the current (perturbed) state; being a
    pose target, it is the action that brings the arm back to the plan (DART's corrective label).
    extra(world, state) -> dict adds records of the observed state (e.g. rerender.record); it only reads.
    """
    action = expert.action(world, plan, state)
    rec = {"obs": state.obs, "action": action, "done": state.done, **(extra(world, state) if extra else {})}
    executed = action if noise is None else expert.perturb(action, noise)
    return env.step(world, state, executed), rec


def expert_episode(world: env.World, key: jax.Array, condition, steps: int,
                   ecfg: expert.ExpertConfig = expert.ExpertConfig(), extra=None):
    """One demonstrator episode of `steps` control steps: (final state, per-step records).

    The records also hold `plan_steps`, the number of control steps the plan needs (its length), and
    whatever `extra` adds at each step (expert_step).
    Keys: reset and plan split from `key`; the DART noise (only when ecfg.dart) from the plan key's
    "dart" stream (expert.plan_keys), so with it off an episode is the one without it, bit for bit.
    """
    k_reset, k_plan = jax.random.split(key)
    state = env.reset(world, k_reset, condition)
    plan = expert.plan(world, state, k_plan, ecfg)
    noise = dart_noise(world, ecfg, k_plan, steps)  # (steps, 2, 6) or None
    body = functools.partial(expert_step, world, plan, extra=extra)
    final, recs = jax.lax.scan(body, state, noise, length=steps)
    recs["plan_steps"] = jnp.ceil(expert.duration(plan) * world.cfg.ctrl_hz).astype(jnp.int32)
    return final, recs


def dart_noise(world: env.World, ecfg: expert.ExpertConfig, k_plan: jax.Array, steps: int):
    """The episode's DART noise (steps, 2, 6) from the plan key's "dart" stream, or None when it is off."""
    if not ecfg.dart:
        return None
    return expert.dart_noise(ecfg, expert.plan_keys(k_plan)["dart"], steps, world.cfg.ctrl_dt)


@functools.partial(jax.jit, static_argnames=("steps", "ecfg", "extra"))
def expert_episodes(world: env.World, keys: jax.Array, conditions: jax.Array, steps: int,
                    ecfg: expert.ExpertConfig = expert.ExpertConfig(), extra=None):
    """A batch of demonstrator episodes, keys (B, 2) and conditions (B,); extra as in expert_step."""
    run = lambda k, c: expert_episode(world, k, c, steps, ecfg, extra)
    return jax.vmap(run)(keys, conditions)


# ----------------------------------------------------------------------------- policy rollouts

@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    """What the closed loop carries from one control step to the next (one env)."""

    state: env.State
    sel: executor.Selection  # the action selection's state (executor.init)
    prev: dict  # the policy's observation at t-1
    ok: jax.Array  # () bool: every action so far was a valid, finite selection
    bias: jax.Array  # (N, 3) added to the block positions in the privileged state the policy reads (zeros: none)
    key: jax.Array  # the policy's PRNG stream of this episode (each step's key: fold_in(key, t))
    policy: Any  # the policy's own state (base.Policy.init_state)


def observe(obs: dict, reads, bias: jax.Array) -> dict:
    """What a policy reads of the env's observation, `bias` (N, 3) added to each block's position in the
    privileged state: an error of the perception a state-reading policy stands in for (perception_bias)."""
    seen = base.view(obs, reads)
    if "state" in seen:
        n = bias.shape[0]
        blocks = jnp.asarray(seen["state"][:n * env.BLOCK_FEATURES]).reshape(n, env.BLOCK_FEATURES)
        blocks = blocks.at[:, :3].add(bias)
        seen["state"] = jnp.concatenate([blocks.ravel(), seen["state"][n * env.BLOCK_FEATURES:]])
    return seen


def perception_bias(keys: jax.Array, sigmas, n_blocks: int) -> jax.Array:
    """Per-episode position errors (B, N, 3): sigma (B,) metres times a unit normal from each episode key.

    The unit draw depends on the key alone, so every sigma of one episode errs in the same direction."""
    unit = jax.vmap(lambda k: jax.random.normal(jax.random.fold_in(k, 0x5E5E), (n_blocks, 3)))(jnp.asarray(keys))
    return jnp.asarray(sigmas, jnp.float32)[:, None, None] * unit


POLICY_STREAM = 0x901C  # folded into the episode key for the policy's own keys (apart from the reset's, the bias')


def init(world: env.World, spec: base.Policy, key, condition, start=None, bias=None) -> Carry:
    """Reset one env (start = (pos (N, 3), yaw (N,)[, colour (N,)]) overrides the block layout), an empty
    ensembler and the policy `spec` (a base.Policy); bias (N, 3): the error of the block positions it reads."""
    state = env.reset(world, key, condition)
    if start is not None:
        state = env.set_blocks(world, state, *start)
    bias = jnp.zeros((world.cfg.n_blocks, 3)) if bias is None else jnp.asarray(bias, jnp.float32)
    return Carry(state=state, sel=executor.init(spec.chunk), prev=observe(state.obs, spec.reads, bias),
                 ok=jnp.array(True), bias=bias, key=jax.random.fold_in(key, POLICY_STREAM),
                 policy=spec.init_state(world.cfg))


def step(world: env.World, spec: base.Policy, params, norm, lane: executor.Lane, carry: Carry) -> Carry:
    """One closed-loop control step of one env: observe -> the policy's chunk -> action selection -> physics."""
    cur = observe(carry.state.obs, spec.reads, carry.bias)
    key = jax.random.fold_in(carry.key, carry.state.t)
    chunk, policy = spec.infer(params, norm, base.history(carry.prev, cur), carry.policy, key=key)  # (k, 26)
    sel, a, ok = executor.select(carry.sel, chunk, lane)
    return dataclasses.replace(carry, state=env.step(world, carry.state, a), sel=sel, prev=cur, ok=carry.ok & ok,
                               policy=policy)


@dataclasses.dataclass(frozen=True)
class Hook:
    """Per-step extra work in a rollout (detectors, traces). Subclass and override; hashable (static)."""

    def init(self, world: env.World, carry: Carry):
        """The hook's own state at the start of an episode."""
        return ()

    def update(self, world: env.World, h, carry: Carry):
        """After each step: (h, per-step record or None)."""
        return h, None

    def finish(self, world: env.World, h, carry: Carry) -> dict:
        """Extra per-episode results."""
        return {}


@dataclasses.dataclass(frozen=True)
class LastObs(Hook):
    """Returns each episode's last pose and privileged state (to compare trajectories, not only outcomes)."""

    def finish(self, world, h, carry):
        return {"last_pose": carry.state.obs["pose"], "last_state": carry.state.obs["state"]}


def run(world: env.World, spec: base.Policy, params, norm, lane, carry: Carry, steps: int, hook: Hook = Hook()):
    """`steps` closed-loop steps from carry as one lax.scan: (carry, hook state, per-step records)."""
    def body(c, _):
        carry, h = c
        carry = step(world, spec, params, norm, lane, carry)
        h, rec = hook.update(world, h, carry)
        return (carry, h), rec
    (carry, h), recs = jax.lax.scan(body, (carry, hook.init(world, carry)), None, length=steps)
    return carry, h, recs


def policy_episode(world: env.World, spec: base.Policy, params, norm, key, condition, lane, steps: int,
                   start=None, hook: Hook = Hook(), bias=None) -> dict:
    """One closed-loop episode; returns the per-episode outcome dict (and the hook's results)."""
    carry, h, recs = run(world, spec, params, norm, lane, init(world, spec, key, condition, start, bias), steps, hook)
    trace = {} if recs is None else {"trace": recs}  # (steps, ...) records of a hook that emits them
    return (outcome(carry.state, lane.f, condition) | {"ensemble_ok": carry.ok, "m": lane.m}
            | hook.finish(world, h, carry) | trace)


def outcome(state: env.State, f, condition) -> dict:
    """Per-episode results of a finished rollout."""
    return {"success": state.success, "success_time": state.success_time, "failure": state.failure,
            "placed": state.placed, "placed_time": state.placed_time,
            "f": jnp.asarray(f), "condition": jnp.asarray(condition), "bad_action": state.bad_action,
            "sorted": state.sorted, "wrong": state.wrong, "dropped": state.dropped}


def shardings(n: int):
    """(batch-sharded, replicated) shardings over every process's devices for a flat batch of n episodes."""
    if distributed.pad_to_devices(n):
        raise ValueError(f"batch of {n} episodes does not split over {jax.device_count()} devices; use a multiple")
    mesh, P = distributed.mesh("batch"), jax.sharding.PartitionSpec
    return jax.sharding.NamedSharding(mesh, P("batch")), jax.sharding.NamedSharding(mesh, P())


@functools.partial(jax.jit, static_argnames=("spec", "steps", "hook"))
def _policy_episodes(world, spec, params, norm, keys, conditions, lanes, starts, biases, steps, hook):
    def run(shared, keys, conditions, lanes, starts, biases):  # one device's lanes
        run_one = lambda k, c, lane, s, b: policy_episode(*shared[:1], spec, *shared[1:], k, c, lane, steps, s, hook, b)
        return jax.vmap(run_one)(keys, conditions, lanes, starts, biases)
    return distributed.per_device(run)((world, params, norm), keys, conditions, lanes, starts, biases)  # no cross-device traffic


def check_env(ecfg: env.EnvConfig, spec) -> None:
    """One clear line unless the env renders the images a policy (or an act.ACTConfig) reads: its `env_images`."""
    want = getattr(spec, "env_images", None)  # a policy reading no images may declare none
    got = {"image_hw": ecfg.image_hw, "image_supersample": ecfg.image_supersample}
    if want is not None and want["image_hw"] is not None and want != got:
        raise ValueError(f"the env renders {got}, but the policy reads {want}")


def policy_episodes(world: env.World, spec: base.Policy, params, norm, keys, conditions, lanes: executor.Lane,
                    steps: int, starts=None, hook: Hook = Hook(), biases=None) -> dict:
    """A flat batch of closed-loop rollouts of the policy `spec` as ONE program, sharded over all processes' devices.

    spec: a registered policy (base.Policy: act_policy.ACTPolicy, perceive.policy's; static under jit);
    keys (B, 2), conditions (B,), lanes: a batch of executor.Lane (executor.lanes(fs, ms)); optional
    starts = (pos (B, N, 3), yaw (B, N)[, colour (B, N)]) replace the reset's block layout; optional biases (B, N, 3)
    are errors of the block positions a state-reading policy sees (perception_bias); B a multiple of the device
    count. The lanes are checked once here (f in [0, k), finite m). Returns NumPy, all B lanes on every process.
    """
    base.check(spec)
    executor.check(lanes, spec.chunk)
    check_env(world.cfg, spec)
    shard, repl = shardings(len(np.asarray(conditions)))
    put = lambda x: None if x is None else distributed.put_lanes(jax.tree.map(jnp.asarray, x), shard)
    world, params, norm = distributed.put_lanes((world, params, norm), repl)
    return distributed.gather(_policy_episodes(world, spec, params, norm, put(keys), put(conditions), put(lanes),
                                               put(starts), put(biases), steps, hook))

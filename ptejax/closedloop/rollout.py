"""Closed-loop rollouts as single jitted programs: `lax.scan` over control steps, `vmap` over episodes.

`expert_episodes` runs the scripted demonstrator (data collection, env checks);
`policy_episodes` (below) runs render -> ACT -> PTE ensembler -> physics, built from public
pieces (`init`, `step`, `run` with an optional per-step `Hook`) that videos, traces and the failure
detectors reuse, so every closed-loop figure comes from the same step.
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
from ptejax.pte import ensemble, executor
from ptejax.policies import act, track


def expert_step(world: env.World, plan: expert.Plan, state: env.State, noise=None):
    """Record the observation and the demonstrator's action, then step. Returns (state, record).

    With DART noise (2, 6) the env executes expert.perturb(action, noise) but the record keeps the
    clean action: the plan's pose for this step, computed at the current (perturbed) state; being a
    pose target, it is the action that brings the arm back to the plan (DART's corrective label).
    """
    action = expert.action(world, plan, state)
    rec = {"obs": state.obs, "action": action, "done": state.done}
    executed = action if noise is None else expert.perturb(action, noise)
    return env.step(world, state, executed), rec


def expert_episode(world: env.World, key: jax.Array, condition, steps: int,
                   ecfg: expert.ExpertConfig = expert.ExpertConfig()):
    """One demonstrator episode of `steps` control steps: (final state, per-step records).

    The records also hold `plan_steps`, the number of control steps the plan needs (its length).
    Keys: reset and plan split from `key`; the DART noise (only when ecfg.dart) from the plan key's
    "dart" stream (expert.plan_keys), so with it off an episode is the one without it, bit for bit.
    """
    k_reset, k_plan = jax.random.split(key)
    state = env.reset(world, k_reset, condition)
    plan = expert.plan(world, state, k_plan, ecfg)
    noise = dart_noise(world, ecfg, k_plan, steps)  # (steps, 2, 6) or None
    body = functools.partial(expert_step, world, plan)
    final, recs = jax.lax.scan(body, state, noise, length=steps)
    recs["plan_steps"] = jnp.ceil(expert.duration(plan) * world.cfg.ctrl_hz).astype(jnp.int32)
    return final, recs


def dart_noise(world: env.World, ecfg: expert.ExpertConfig, k_plan: jax.Array, steps: int):
    """The episode's DART noise (steps, 2, 6) from the plan key's "dart" stream, or None when it is off."""
    if not ecfg.dart:
        return None
    return expert.dart_noise(ecfg, expert.plan_keys(k_plan)["dart"], steps, world.cfg.ctrl_dt)


@functools.partial(jax.jit, static_argnames=("steps", "ecfg"))
def expert_episodes(world: env.World, keys: jax.Array, conditions: jax.Array, steps: int,
                    ecfg: expert.ExpertConfig = expert.ExpertConfig()):
    """A batch of demonstrator episodes, keys (B, 2) and conditions (B,)."""
    run = lambda k, c: expert_episode(world, k, c, steps, ecfg)
    return jax.vmap(run)(keys, conditions)


# ----------------------------------------------------------------------------- policy rollouts

@dataclasses.dataclass(frozen=True)
class PolicySpec:
    """Static description of a policy for the rollout: its config and the ensembler's order."""

    act_cfg: Any  # act.ACTConfig
    newest_first: bool = True
    # > 0 (m), for a perceive-then-act policy (state_from_images): a block whose estimate stays within `hold` of
    # its first one is read there (hold_still); 0: every step's estimate as it is.
    hold: float = 0.0
    # a track.TrackConfig, for a perceive-then-act policy: each block read where the estimator first saw it, or
    # in the gripper holding it (ptejax/policies/track.py); None: the estimator's reading (with `hold`)
    track: Any = None

    def __post_init__(self):
        """One clear line for a hold or a track the policy cannot use."""
        if not (np.isfinite(self.hold) and self.hold >= 0):
            raise ValueError(f"hold={self.hold}: expected a finite distance >= 0 (m)")
        if (self.hold or self.track is not None) and not self.act_cfg.state_from_images:
            raise ValueError(f"hold={self.hold}, track={self.track}: only a policy reading a state estimator "
                             "(state_from_images) holds or tracks blocks")
        if self.hold and self.track is not None:
            raise ValueError(f"hold={self.hold} and track={self.track}: one or the other")

    @property
    def reads_estimate(self) -> bool:
        """The inner state policy reads an estimate made outside it (hold_still or the track)."""
        return bool(self.hold) or self.track is not None


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Carry:
    """What the closed loop carries from one control step to the next (one env)."""

    state: env.State
    sel: executor.Selection  # the action selection's state (executor.init)
    prev: dict  # the policy's observation at t-1
    ok: jax.Array  # () bool: every action so far was a valid, finite selection
    bias: jax.Array  # (N, 3) added to the block positions the policy reads (a perception error; zeros: none)
    first: jax.Array  # (N, F) each block's first estimate (PolicySpec.hold; NaN until the first step)
    track: Any = None  # track.Track (PolicySpec.track) or None


def policy_obs(obs: dict, act_cfg) -> dict:
    """Keep only what the policy reads (images stay uint8)."""
    keys = ["pose"] + (["state"] if act_cfg.reads_state else []) + (["images"] if act_cfg.reads_images else [])
    return {k: obs[k] for k in keys}


def perceive(obs: dict, act_cfg, bias: jax.Array) -> dict:
    """What the policy reads, with `bias` (N, 3) added to each block's position in the privileged state."""
    seen = policy_obs(obs, act_cfg)
    if act_cfg.reads_state:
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


def hold_still(params, act_cfg, norm, obs: dict, first: jax.Array, hold: float) -> tuple[dict, jax.Array]:
    """A perceive-then-act policy's two steps of images (obs: history) read by its estimator, each block whose
    estimated position is within `hold` of its first estimate (N, F) read as first estimated (NaN: the first
    step's t-1, the reset, sets it). A block no gripper moved has not moved, and at the reset, the arms at home,
    the estimator reads best. Returns (the inner state policy's observation, first)."""
    est = jax.vmap(lambda x: act.estimate(params["estimator"], act_cfg, x))(obs["images"])  # (2, S) normalised
    state = est * norm["state"]["std"] + norm["state"]["mean"]
    n, f = first.shape
    blocks = state[:, :n * f].reshape(2, n, f)
    first = jnp.where(jnp.isnan(first), blocks[0], first)
    near = jnp.linalg.norm(blocks[..., :3] - first[:, :3], axis=-1) < hold  # (2, N)
    blocks = jnp.where(near[..., None], first, blocks)
    state = jnp.concatenate([blocks.reshape(2, n * f), state[:, n * f:]], axis=1)
    return {**{k: v for k, v in obs.items() if k != "images" or act_cfg.use_images}, "state": state}, first


def tracked(params, act_cfg, norm, cfg, trk, prev: dict, cur: dict) -> tuple[dict, Any]:
    """A perceive-then-act policy's observation from the track: this step's images read by its estimator, the
    blocks tracked by the arms' pose (track.update). Returns (the inner state policy's observation, track)."""
    est = act.estimate(params["estimator"], act_cfg, cur["images"]) * norm["state"]["std"] + norm["state"]["mean"]
    before = trk.last  # the reading at t-1 (NaN at the first step, whose t-1 is the same reset frame)
    trk, state = track.update(cfg, trk, est, cur["pose"])
    obs = history(prev, cur)
    obs = {k: v for k, v in obs.items() if k != "images" or act_cfg.use_images}
    return obs | {"state": jnp.stack([jnp.where(jnp.isnan(before), state, before), state])}, trk


def inner(act_cfg):
    """The state policy inside a perceive-then-act one: it reads obs["state"], an estimate made outside."""
    return dataclasses.replace(act_cfg, state_from_images=False)


def history(prev: dict, cur: dict) -> dict:
    """Stack the observations at t-1 and t: each leaf (2, ...)."""
    return jax.tree.map(lambda a, b: jnp.stack([a, b]), prev, cur)


def init(world: env.World, spec: PolicySpec, key, condition, start=None, bias=None) -> Carry:
    """Reset one env (start = (pos (N, 3), yaw (N,)[, colour (N,)]) overrides the block layout) and an empty
    ensembler; bias (N, 3): the error of the block positions the policy reads (None: none)."""
    state = env.reset(world, key, condition)
    if start is not None:
        state = env.set_blocks(world, state, *start)
    bias = jnp.zeros((world.cfg.n_blocks, 3)) if bias is None else jnp.asarray(bias, jnp.float32)
    first = jnp.full((world.cfg.n_blocks, env.BLOCK_FEATURES), jnp.nan)
    trk = None if spec.track is None else track.init(world.cfg.n_blocks, env.BLOCK_FEATURES, world.cfg.state_dim)
    return Carry(state=state, sel=executor.init(spec.act_cfg.chunk),
                 prev=perceive(state.obs, spec.act_cfg, bias), ok=jnp.array(True), bias=bias, first=first, track=trk)


def step(world: env.World, spec: PolicySpec, params, norm, lane: executor.Lane, carry: Carry) -> Carry:
    """One closed-loop control step of one env: observe -> ACT (z = 0) -> action selection -> physics."""
    cur = perceive(carry.state.obs, spec.act_cfg, carry.bias)
    obs, first, trk = history(carry.prev, cur), carry.first, carry.track
    if spec.hold:
        obs, first = hold_still(params, spec.act_cfg, norm, obs, first, spec.hold)
    if spec.track is not None:
        obs, trk = tracked(params, spec.act_cfg, norm, spec.track, trk, carry.prev, cur)
    chunk = act.infer(params, inner(spec.act_cfg) if spec.reads_estimate else spec.act_cfg, norm, obs)  # (k, 26)
    sel, a, ok = executor.select(carry.sel, chunk, lane, newest_first=spec.newest_first)
    return Carry(state=env.step(world, carry.state, a), sel=sel, prev=cur, ok=carry.ok & ok, bias=carry.bias,
                 first=first, track=trk)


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


def run(world: env.World, spec: PolicySpec, params, norm, lane, carry: Carry, steps: int, hook: Hook = Hook()):
    """`steps` closed-loop steps from carry as one lax.scan: (carry, hook state, per-step records)."""
    def body(c, _):
        carry, h = c
        carry = step(world, spec, params, norm, lane, carry)
        h, rec = hook.update(world, h, carry)
        return (carry, h), rec
    (carry, h), recs = jax.lax.scan(body, (carry, hook.init(world, carry)), None, length=steps)
    return carry, h, recs


def policy_episode(world: env.World, spec: PolicySpec, params, norm, key, condition, lane, steps: int,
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


def check_env(ecfg: env.EnvConfig, act_cfg) -> None:
    """One clear line unless the env renders the images the policy reads (size and supersampling)."""
    want, got = act_cfg.env_images, {"image_hw": ecfg.image_hw, "image_supersample": ecfg.image_supersample}
    if act_cfg.reads_images and want != got:
        raise ValueError(f"the env renders {got}, but the policy reads {want}")


def policy_episodes(world: env.World, spec: PolicySpec, params, norm, keys, conditions, lanes: executor.Lane,
                    steps: int, starts=None, hook: Hook = Hook(), biases=None) -> dict:
    """A flat batch of closed-loop rollouts as ONE program, sharded over all processes' devices.

    keys (B, 2), conditions (B,), lanes: a batch of executor.Lane (executor.lanes(fs, ms)); optional
    starts = (pos (B, N, 3), yaw (B, N)[, colour (B, N)]) replace the reset's block layout; optional biases (B, N, 3)
    are errors of the block positions a state-reading policy sees (perception_bias); B a multiple of the device
    count. The lanes are checked once here (f in [0, k), finite m). Returns NumPy, all B lanes on every process.
    """
    executor.check(lanes, spec.act_cfg.chunk)
    check_env(world.cfg, spec.act_cfg)
    shard, repl = shardings(len(np.asarray(conditions)))
    put = lambda x: None if x is None else distributed.put_lanes(jax.tree.map(jnp.asarray, x), shard)
    world, params, norm = distributed.put_lanes((world, params, norm), repl)
    return distributed.gather(_policy_episodes(world, spec, params, norm, put(keys), put(conditions), put(lanes),
                                               put(starts), put(biases), steps, hook))

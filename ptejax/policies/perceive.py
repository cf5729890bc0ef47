"""Perceive then act: a wrapper policy whose estimator reads the blocks off the images, its state policy the rest.

The estimator (ptejax/policies/estimator.py, params["estimator"] of a composed policy, saved.compose) reads
each step's images as the state policy's world-unit state; the reading is held or tracked in the wrapper's
own state: `hold` (m) reads a block whose estimate stays within `hold` of its first one there (hold_still), a
`track` (ptejax/policies/track.py) reads each block where the estimator first saw it, or in the gripper
holding it (tracked). Neither: every step's estimate as it is, which the composed ACT model computes itself,
so `policy` returns that model (act_policy.ACTPolicy) then.
"""
from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.sim import env
from ptejax.policies import act, act_policy, base, track


def inner(act_cfg: act.ACTConfig) -> act.ACTConfig:
    """The state policy inside a composed one: it reads obs["state"], an estimate made outside it."""
    return dataclasses.replace(act_cfg, state_from_images=False)


def hold_still(params, cfg: act.ACTConfig, norm, obs: dict, first: jax.Array, hold: float) -> tuple:
    """Both history steps' images (obs: each leaf (2, ...)) read by the estimator, each block whose estimated
    position is within `hold` of its first estimate (N, F) read as first estimated (NaN: the first step's t-1,
    the reset, sets it). A block no gripper moved has not moved, and at the reset, the arms at home, the
    estimator reads best. Returns (the world-unit readings (2, S), first)."""
    est = jax.vmap(lambda x: act.estimate(params["estimator"], cfg, x))(obs["images"])  # (2, S) normalised
    state = est * norm["state"]["std"] + norm["state"]["mean"]
    n, f = first.shape
    blocks = state[:, :n * f].reshape(2, n, f)
    first = jnp.where(jnp.isnan(first), blocks[0], first)
    near = jnp.linalg.norm(blocks[..., :3] - first[:, :3], axis=-1) < hold  # (2, N)
    blocks = jnp.where(near[..., None], first, blocks)
    return jnp.concatenate([blocks.reshape(2, n * f), state[:, n * f:]], axis=1), first


def tracked(params, cfg: act.ACTConfig, norm, tcfg: track.TrackConfig, trk: track.Track, obs: dict) -> tuple:
    """This step's images (obs: the history) read by the estimator, the blocks tracked by the arms' pose
    (track.update). Returns (the world-unit readings (2, S): the track's at t-1 and at t, track)."""
    est = act.estimate(params["estimator"], cfg, obs["images"][1]) * norm["state"]["std"] + norm["state"]["mean"]
    before = trk.last  # the reading at t-1 (NaN at the first step, whose t-1 is the same reset frame)
    trk, state = track.update(tcfg, trk, est, obs["pose"][1])
    return jnp.stack([jnp.where(jnp.isnan(before), state, before), state]), trk


@dataclasses.dataclass(frozen=True)
class Perceive:
    """A state policy fed the estimator's reading of the images, held (`hold` > 0), tracked or as it is."""

    policy: Any  # the state policy (a base.Policy reading "state")
    estimator: act.ACTConfig  # the composed config: its estimator fields lay out params["estimator"]
    hold: float = 0.0  # > 0 (m): hold_still; 0: every step's estimate as it is
    track: track.TrackConfig | None = None  # tracked; None: the estimator's reading (with `hold`)

    def __post_init__(self):
        """One clear line for a hold or a track the policy cannot use."""
        if not (np.isfinite(self.hold) and self.hold >= 0):
            raise ValueError(f"hold={self.hold}: expected a finite distance >= 0 (m)")
        if not self.estimator.state_from_images:
            raise ValueError(f"hold={self.hold}, track={self.track}: only a policy reading a state estimator "
                             "(state_from_images) holds or tracks blocks")
        if self.hold and self.track is not None:
            raise ValueError(f"hold={self.hold} and track={self.track}: one or the other")
        if "state" not in self.policy.reads:
            raise ValueError(f"{type(self.policy).__name__} reads {self.policy.reads}: the policy a perceive-then-act "
                             "one wraps reads the state")

    @property
    def reads(self) -> tuple:
        """The pose and the images, and what else the state policy reads but the state."""
        return tuple(k for k in base.READS if k in ("pose", "images") + tuple(self.policy.reads) and k != "state")

    @property
    def chunk(self) -> int:
        return self.policy.chunk

    @property
    def env_images(self) -> dict:
        return self.estimator.env_images

    def init_state(self, ecfg):
        """The state policy's own, and the first estimates (hold; NaN until the first step) or an empty track."""
        n, f = ecfg.n_blocks, env.BLOCK_FEATURES
        mine = ({"track": track.init(n, f, ecfg.state_dim)} if self.track is not None
                else {"first": jnp.full((n, f), jnp.nan)})
        return {"policy": self.policy.init_state(ecfg)} | mine

    def infer(self, params, norm, obs: dict, state, *, key):
        if self.track is not None:
            seen, trk = tracked(params, self.estimator, norm, self.track, state["track"], obs)
            state = state | {"track": trk}
        else:
            seen, first = hold_still(params, self.estimator, norm, obs, state["first"], self.hold)
            state = state | {"first": first}
        obs = {k: obs[k] for k in self.policy.reads if k != "state"} | {"state": seen}
        chunk, inner_state = self.policy.infer(params, norm, obs, state["policy"], key=key)
        return chunk, state | {"policy": inner_state}


base.register("perceive", Perceive)


def policy(act_cfg: act.ACTConfig, hold: float = 0.0, track: track.TrackConfig | None = None):
    """The ACT policy of act_cfg (as saved.load returns it) reading as told: through a Perceive wrapper when it
    holds or tracks, else the model itself (a composed model reads every step's estimate as it is)."""
    if not hold and track is None:
        return act_policy.ACTPolicy(act_cfg)
    return Perceive(act_policy.ACTPolicy(inner(act_cfg)), act_cfg, float(hold), track)

"""A policy as the closed loop sees it: a frozen spec with two pure functions, and a registry of kinds.

The closed loop (ptejax/closedloop/rollout.py) observes, calls `infer` once per control step and hands the
chunk to the executor (ptejax/pte/executor.py), which selects the action; it knows nothing else of a policy.
LeRobot's `reset` / `predict_action_chunk` are `init_state` / `infer` here, written as pure functions of
arrays so one jitted program runs a batch of episodes.
"""
from __future__ import annotations

from typing import Any, Protocol

import jax
import jax.numpy as jnp

READS = ("pose", "state", "images")  # what an env observation holds (ptejax/sim/env.py), in this order


class Policy(Protocol):
    """A hashable (frozen) spec, static under jit; its arrays (params, norm, state) are arguments."""

    reads: tuple  # the observation keys it reads, a subset of READS in READS' order
    chunk: int  # k: the actions of each chunk it predicts

    def init_state(self, ecfg) -> Any:
        """Its state at an episode's start (a pytree, () for none); ecfg: the env's env.EnvConfig (block count)."""

    def infer(self, params, norm, obs: dict, state, *, key: jax.Array) -> tuple[jax.Array, Any]:
        """One control step: the observation history (each leaf (2, ...): t-1, t; at the first step both are the
        reset) -> (the action chunk (k, 26) in world units, its next state); key: this step's own PRNG key."""


REGISTRY: dict[str, type] = {}


def register(name: str, kind: type) -> type:
    """Make a policy kind known by name (to the rollout's check and to saved-policy files); returns it."""
    if REGISTRY.get(name, kind) is not kind:
        raise ValueError(f"policy kind {name!r} is registered already, as {REGISTRY[name].__name__}")
    REGISTRY[name] = kind
    return kind


def get(name: str) -> type:
    """The policy kind registered as `name`."""
    if name not in REGISTRY:
        raise ValueError(f"policy kind {name!r} is not registered; registered: {sorted(REGISTRY)}")
    return REGISTRY[name]


def name(policy) -> str:
    """The registered name of a policy's kind."""
    return next(n for n, kind in REGISTRY.items() if type(policy) is kind)


def check(policy) -> None:
    """One clear line for a policy the closed loop cannot step: unregistered, or reading what no env gives."""
    if type(policy) not in REGISTRY.values():
        raise ValueError(f"{type(policy).__name__}: not a registered policy kind (policies.base.register); "
                         f"registered: {sorted(REGISTRY)}")
    if not set(policy.reads) <= set(READS):
        raise ValueError(f"{name(policy)} reads {policy.reads}: expected keys of {READS}")
    if not (isinstance(policy.chunk, int) and policy.chunk >= 1):
        raise ValueError(f"{name(policy)} chunk={policy.chunk!r}: expected an int >= 1")


def view(obs: dict, reads) -> dict:
    """Keep only what a policy reads of an observation (images stay uint8)."""
    return {k: obs[k] for k in READS if k in reads}


def history(prev: dict, cur: dict) -> dict:
    """Stack the observations at t-1 and t: each leaf (2, ...)."""
    return jax.tree.map(lambda a, b: jnp.stack([a, b]), prev, cur)

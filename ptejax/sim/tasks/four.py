"""The four-block task: two yellow and two blue 2-stud bricks in 4 of the 8 centre slots, numbered in the
env's block order (starts.BLOCK_ORDERS); 75 s episodes."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ptejax.sim import starts
from ptejax.sim.tasks import registry, rules


def start(key: jax.Array, swapped: jax.Array, block_order: str = "visual"):
    """(colour (4,), xy (4, 2), yaw (4,)): two yellow + two blue blocks in 4 of the 8 slots, numbered in
    `block_order` (the box layout `swapped` does not move them)."""
    kc, ks, kj, kr = jax.random.split(key, 4)
    color = jax.random.permutation(kc, jnp.array([rules.YELLOW, rules.YELLOW, rules.BLUE, rules.BLUE]))
    xy = starts.slot_xy(kj, jax.random.permutation(ks, len(starts.FOUR_SLOTS))[:4])
    yaw = starts.yaws(kr, 4)
    if block_order == "visual":
        i = jnp.argsort(starts.visual_key((color == rules.BLUE).astype(jnp.float32), xy[:, 0], xy[:, 1]))
        color, xy, yaw = color[i], xy[i], yaw[i]
    return color, xy, yaw


def object_xy(ks: jax.Array, kj: jax.Array, n: int) -> jax.Array:
    """(n, 2): a random one (ks) of the four blocks' slots, jittered (kj)."""
    return starts.slot_xy(kj, jax.random.randint(ks, (n,), 0, len(starts.FOUR_SLOTS)))


_MOVES = dict(slow_speed=0.15, yaw_speed=1.5, dwell=0.08, grip_time=0.35)  # both demonstrators' but the speed

TASK = registry.register(registry.Task(
    name="four", n_blocks=4, start=start, max_seconds=75.0,
    # Four blocks can crowd more than any small k of pairs into a box: MJX collides all 58, keeps all 64 contacts.
    geom_pairs=None, contact_points=None,
    # the paper's teleoperator sorted four blocks in 34 s; classic takes 33.9 s, teleop the same on average
    # (faster moves pay for its dwells: ExpertConfig)
    expert={"teleop": {"speed": 0.38, **_MOVES}, "classic": {"speed": 0.3, **_MOVES}},
    object_xy=object_xy))

"""The single-block task: one 2-stud brick of random colour, on its own box's side; 15 s episodes."""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ptejax.sim import starts
from ptejax.sim.tasks import registry, rules


def start(key: jax.Array, swapped: jax.Array, block_order: str = "visual"):
    """(colour (1,), xy (1, 2), yaw (1,)): one block of random colour, on the side of its own box (one block
    has one numbering: block_order is moot)."""
    kc, kx, ky, kr = jax.random.split(key, 4)
    color = jax.random.bernoulli(kc).astype(jnp.int32)[None]  # (1,)
    s = rules.side_sign(rules.box_side(color, swapped))
    x = s * jax.random.uniform(kx, (1,), minval=starts.SINGLE_X[0], maxval=starts.SINGLE_X[1])
    y = jax.random.uniform(ky, (1,), minval=starts.SINGLE_Y[0], maxval=starts.SINGLE_Y[1])
    return color, jnp.stack([x, y], -1), starts.yaws(kr, 1)


def object_xy(ks: jax.Array, kj: jax.Array, n: int) -> jax.Array:
    """(n, 2): where a single block starts, on a random side (ks; an unseen object's colour says nothing of it)."""
    side = jnp.where(jax.random.bernoulli(ks, shape=(n,)), 1.0, -1.0)
    u = jax.random.uniform(kj, (n, 2))
    lo, hi = jnp.array([starts.SINGLE_X[0], starts.SINGLE_Y[0]]), jnp.array([starts.SINGLE_X[1], starts.SINGLE_Y[1]])
    return (lo + u * (hi - lo)) * jnp.stack([side, jnp.ones(n)], -1)


TASK = registry.register(registry.Task(
    name="single", n_blocks=1, start=start, max_seconds=15.0,
    # A single block has at most 7 pairs with overlapping bounding spheres in any reachable configuration (in a
    # box corner, held: table, 4 walls, 2 fingers; the far arm cannot reach that box), so 8 of its 13 pairs are
    # exact; held in a box corner it touches at most 20 points (table 4, two walls 4 each, two finger pads 4
    # each), so 20 of its 32 contact slots are exact.
    geom_pairs=8, contact_points=20,
    # teleop: ExpertConfig's defaults; classic, the earlier demonstrator: one block in 7.2 s (Table 1, f = 0: 7.27 s)
    expert={"classic": {"speed": 0.16}},
    object_xy=object_xy))

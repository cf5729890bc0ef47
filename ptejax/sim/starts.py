"""Where the blocks start at reset, and how four blocks are numbered (the order the demonstrator sorts them).

A single block starts on its own box's side (SINGLE_X, SINGLE_Y); four blocks, two yellow and two blue, take
4 of the 8 centre slots (FOUR_SLOTS), jittered by SLOT_JITTER. `ptejax.sim.unseen` starts unseen objects where
these blocks start.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

from ptejax.sim.tasks import BLUE, YELLOW, box_side, side_sign

SINGLE_X, SINGLE_Y = (0.14, 0.24), (-0.10, 0.06)  # a single block's start: |x| (on its box's side) and y, m
FOUR_SLOTS = tuple((x, y) for y in (-0.075, 0.07) for x in (-0.21, -0.075, 0.075, 0.21))  # (8, 2) m
SLOT_JITTER = 0.015  # m, uniform in x and y about a slot
# How the four blocks are numbered at reset; the demonstrator sorts them in that order. "random" numbers
# them at random, so which block comes first cannot be seen (a camera policy cannot tell two yellow blocks
# apart); "visual" numbers them by visual_key, so the order is in the images.
BLOCK_ORDERS = ("visual", "random")


def visual_key(is_blue, x, y):
    """The visual sorting order of blocks, ascending: yellow before blue, then along x + 0.3 y (the reset's slot
    grid never ties on it). Works on NumPy and JAX arrays."""
    return 10.0 * is_blue + x + 0.3 * y


def yaws(key: jax.Array, n: int) -> jax.Array:
    """(n,) random yaws in [-pi/2, pi/2) (a block is symmetric under a half turn)."""
    return jax.random.uniform(key, (n,), minval=-jnp.pi / 2, maxval=jnp.pi / 2)


def slot_xy(key: jax.Array, slots: jax.Array) -> jax.Array:
    """(n, 2) positions of the FOUR_SLOTS numbered `slots` (n,), jittered."""
    return jnp.asarray(FOUR_SLOTS)[slots] + jax.random.uniform(key, (len(slots), 2), minval=-SLOT_JITTER,
                                                              maxval=SLOT_JITTER)


def single(key: jax.Array, swapped: jax.Array):
    """(colour (1,), xy (1, 2), yaw (1,)): one block of random colour, on the side of its own box."""
    kc, kx, ky, kr = jax.random.split(key, 4)
    color = jax.random.bernoulli(kc).astype(jnp.int32)[None]  # (1,)
    s = side_sign(box_side(color, swapped))
    x = s * jax.random.uniform(kx, (1,), minval=SINGLE_X[0], maxval=SINGLE_X[1])
    y = jax.random.uniform(ky, (1,), minval=SINGLE_Y[0], maxval=SINGLE_Y[1])
    return color, jnp.stack([x, y], -1), yaws(kr, 1)


def four(key: jax.Array, order: str = "visual"):
    """(colour (4,), xy (4, 2), yaw (4,)): two yellow + two blue blocks in 4 of the 8 slots, numbered in `order`."""
    kc, ks, kj, kr = jax.random.split(key, 4)
    color = jax.random.permutation(kc, jnp.array([YELLOW, YELLOW, BLUE, BLUE]))
    xy = slot_xy(kj, jax.random.permutation(ks, len(FOUR_SLOTS))[:4])
    yaw = yaws(kr, 4)
    if order == "visual":
        i = jnp.argsort(visual_key((color == BLUE).astype(jnp.float32), xy[:, 0], xy[:, 1]))
        color, xy, yaw = color[i], xy[i], yaw[i]
    return color, xy, yaw

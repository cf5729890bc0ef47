"""Where blocks can start at reset, and how blocks are numbered; each task's start layout (ptejax.sim.tasks,
one file a task) draws from these, as `ptejax.sim.unseen` does for unseen objects.

A single block starts on its own box's side (SINGLE_X, SINGLE_Y); four blocks take 4 of the 8 centre slots
(FOUR_SLOTS), jittered by SLOT_JITTER.
"""
from __future__ import annotations

import jax
import jax.numpy as jnp

SINGLE_X, SINGLE_Y = (0.14, 0.24), (-0.10, 0.06)  # a single block's start: |x| (on its box's side) and y, m
FOUR_SLOTS = tuple((x, y) for y in (-0.075, 0.07) for x in (-0.21, -0.075, 0.075, 0.21))  # (8, 2) m
SLOT_JITTER = 0.015  # m, uniform in x and y about a slot
# How several blocks are numbered at reset; the demonstrator sorts them in that order. "random" numbers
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

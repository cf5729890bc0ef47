"""Objects the policy never saw: scenes with one block of another shape and colour, and their starts.

The paper (Sec. 4.5) put blue 4-stud and purple 2-stud blocks in front of its four-block policy, and
green 3-stud and yellow-green odd-shaped ones; `OBJECTS` names each with the box the paper's policy
chose. Each scene holds ONE object at a random four-block slot with a random yaw (`layouts`).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from mujoco import mjx

from ptejax import env, render, scene, starts

# name: (shape, colour, the box the paper's policy chose); the last two are seen controls
OBJECTS = {
    "blue_4stud": (scene.BlockShape(half=(0.06, 0.015, 0.0125), studs=4, mass=0.06), "blue", "blue"),
    "green_3stud": (scene.BlockShape(half=(0.045, 0.015, 0.0125), studs=3, mass=0.045), "green", "yellow"),
    "purple_2stud": (scene.TWO_STUD, "purple", "blue"),
    "yellow_green_square": (scene.BlockShape(half=(0.02, 0.02, 0.0125), studs=2, mass=0.04), "yellow_green", "yellow"),
    "yellow_2stud": (scene.TWO_STUD, "yellow", "yellow"),
    "blue_2stud": (scene.TWO_STUD, "blue", "blue"),
}
BOXES = ("yellow", "blue", "none")


def object_model(shape: scene.BlockShape) -> mujoco.MjModel:
    """The scene with one block of `shape`, plus a hidden 'colour sink' geom below the floor."""
    spec = mujoco.MjSpec.from_file(str(scene.SCENE_XML))
    scene._add_block(spec, 0, shape)
    scene._add_pairs(spec, 1)
    spec.worldbody.add_geom(name="colour_sink", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001, 0, 0],
                            pos=[0, 0, -2.0], contype=0, conaffinity=0, material="mat_default")
    return spec.compile()


def object_sys(cfg: env.EnvConfig, shape: scene.BlockShape, color: str) -> env.Sys:
    """The env with one object of any shape and colour.

    env.geom_rgba paints the geoms in idx.block_parts yellow or blue (by block_color); here they
    name the hidden sink instead, so the object keeps `color` from Sys.rgba in the policy's images
    and in videos alike. Poses, contacts and metrics use the object itself (idx.block_geom).
    """
    model = object_model(shape)
    idx = scene.index(model)
    rgba = render.default_rgba(model)
    rgba[list(idx.block_parts[0])] = scene.COLORS[color]
    idx = dataclasses.replace(idx, block_parts=((model.geom("colour_sink").id,),))
    base = env.make(cfg)  # the same arms and qpos layout: its rest pose serves
    return dataclasses.replace(base, model=mjx.put_model(model), rgba=jnp.asarray(rgba), idx=idx)


LAYOUTS = ("four", "single")


def layouts(key: jax.Array, n: int, half_z: float, layout: str = "four") -> tuple[jax.Array, jax.Array]:
    """n starts with a random yaw: "four", a random four-block slot, jittered (starts.slot_xy); "single", where a
    single block starts (starts.SINGLE_X, SINGLE_Y), on a random side (the colour is unknown)."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout {layout!r}: allowed {list(LAYOUTS)}")
    ks, kj, kr = jax.random.split(key, 3)
    if layout == "four":
        xy = starts.slot_xy(kj, jax.random.randint(ks, (n,), 0, len(starts.FOUR_SLOTS)))  # (n, 2)
    else:
        side = jnp.where(jax.random.bernoulli(ks, shape=(n,)), 1.0, -1.0)
        u = jax.random.uniform(kj, (n, 2))
        lo, hi = jnp.array([starts.SINGLE_X[0], starts.SINGLE_Y[0]]), jnp.array([starts.SINGLE_X[1], starts.SINGLE_Y[1]])
        xy = (lo + u * (hi - lo)) * jnp.stack([side, jnp.ones(n)], -1)  # (n, 2)
    pos = jnp.concatenate([xy, jnp.full((n, 1), half_z + 1e-4)], -1)[:, None]  # (n, 1, 3)
    return pos, jax.random.uniform(kr, (n, 1), minval=-jnp.pi / 2, maxval=jnp.pi / 2)


def near_box(box: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Per episode: whether the box reached (0 right, 1 left, -1 none) is the one on the object's side of the table."""
    return (box >= 0) & ((box == 0) == (x > 0))


def box_colour(box: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """Per episode: 'yellow', 'blue' or 'none' for box index 0 right / 1 left / -1 (and the layout)."""
    yellow_side = np.where(swapped, 1, 0)
    return np.where(box < 0, "none", np.where(box == yellow_side, "yellow", "blue"))



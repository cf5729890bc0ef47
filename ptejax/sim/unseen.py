"""Objects the policy never saw: scenes with one block of another shape and colour, and their starts.

The paper (Sec. 4.5) put blue 4-stud and purple 2-stud blocks in front of its four-block policy, and
green 3-stud and yellow-green odd-shaped ones; `OBJECTS` names each with the box the paper's policy
chose. A single-block scene holds ONE object where a task starts its blocks, with a random yaw (`layouts`); a
four-block scene holds the object among three bricks of known colours (`among_bricks`).
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ptejax.util.quiet import mjx

from ptejax.sim import env, render, scene, starts, tasks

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


def object_model(shape: scene.BlockShape, n_blocks: int = 1, max_geom_pairs: int | None = None,
                 max_contact_points: int | None = None) -> mujoco.MjModel:
    """The scene with block 0 of `shape` (any others 2-stud bricks), plus a hidden 'colour sink' geom below the floor."""
    spec = scene.scene_spec(n_blocks, (shape,) + (scene.TWO_STUD,) * (n_blocks - 1), max_geom_pairs, max_contact_points)
    spec.worldbody.add_geom(name="colour_sink", type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.001, 0, 0],
                            pos=[0, 0, -2.0], contype=0, conaffinity=0, material="mat_default")
    return spec.compile()


def object_sys(cfg: env.EnvConfig, shape: scene.BlockShape, color: str) -> env.World:
    """The env of cfg.task with block 0 an object of any shape and colour (on four blocks, among three bricks).

    env.geom_rgba paints the geoms in idx.block_parts yellow or blue (by block_color); block 0's
    name the hidden sink instead, so the object keeps `color` from World.rgba in the policy's images
    and in videos alike. Poses, contacts and metrics use the object itself (idx.block_geom).
    """
    base = env.make(cfg)  # the same arms and qpos layout: its rest pose serves
    model = object_model(shape, cfg.n_blocks, cfg.geom_pairs, cfg.contact_points)
    model.opt.iterations, model.opt.ls_iterations = int(base.model.opt.iterations), int(base.model.opt.ls_iterations)
    idx = scene.index(model)
    rgba = render.default_rgba(model)
    rgba[list(idx.block_parts[0])] = scene.COLORS[color]
    idx = dataclasses.replace(idx, block_parts=((model.geom("colour_sink").id,),) + idx.block_parts[1:])
    return dataclasses.replace(base, model=mjx.put_model(model, device=jax.local_devices()[0]), rgba=jnp.asarray(rgba),
                               idx=idx)


def layout_names() -> tuple[str, ...]:
    """The registered tasks that say where an unseen object starts in their layout (Task.object_xy)."""
    return tuple(n for n in tasks.names() if tasks.get(n).object_xy is not None)


LAYOUTS = layout_names()  # ("four", "single"), for command-line choices


def layouts(key: jax.Array, n: int, half_z: float, layout: str = "four") -> tuple[jax.Array, jax.Array]:
    """n starts with a random yaw where the task `layout` starts its blocks (its Task.object_xy): "four", a random
    four-block slot, jittered; "single", where a single block starts, on a random side (the colour is unknown)."""
    if layout not in layout_names():
        raise ValueError(f"layout {layout!r}: allowed {list(layout_names())}")
    ks, kj, kr = jax.random.split(key, 3)
    xy = tasks.get(layout).object_xy(ks, kj, n)  # (n, 2)
    pos = jnp.concatenate([xy, jnp.full((n, 1), half_z + 1e-4)], -1)[:, None]  # (n, 1, 3)
    return pos, jax.random.uniform(kr, (n, 1), minval=-jnp.pi / 2, maxval=jnp.pi / 2)


def among_bricks(key: jax.Array, n: int, half_z: float) -> tuple[jax.Array, jax.Array, jax.Array]:
    """n four-block starts for block 0, an object, among three bricks: (pos (n, 4, 3), yaw (n, 4), colour (n, 4)).

    Four of the eight slots (jittered), the object in a random one of them. A four-block policy that sorts
    two yellow and two blue blocks may sort by filling those counts, whatever the object looks like, so
    the bricks are balanced: episode e's are two yellow and a blue when (e // 4) is even (its conditions
    cycle e % 4), else a yellow and two blue. Block 0's colour is the one the bricks leave, so the env's
    success means sorted as the counts ask (`leftover`)."""
    ks, kj, kr = jax.random.split(key, 3)
    slots = jax.vmap(lambda k: jax.random.permutation(k, len(starts.FOUR_SLOTS))[:4])(jax.random.split(ks, n))
    xy = jax.vmap(starts.slot_xy)(jax.random.split(kj, n), slots)  # (n, 4, 2)
    pos = jnp.concatenate([xy, jnp.full((n, 4, 1), half_z + 1e-4)], -1)
    yaw = jax.random.uniform(kr, (n, 4), minval=-jnp.pi / 2, maxval=jnp.pi / 2)
    return pos, yaw, jnp.asarray(leftover_design(n))


def leftover_design(n: int) -> np.ndarray:
    """(n, 4) int: among_bricks's colours; column 0 is the colour the three bricks (columns 1-3) leave."""
    two_yellow = (np.arange(n) // 4) % 2 == 0
    Y, B = tasks.YELLOW, tasks.BLUE
    return np.where(two_yellow[:, None], np.array([B, Y, Y, B]), np.array([Y, Y, B, B])).astype(np.int32)


def near_box(box: np.ndarray, x: np.ndarray) -> np.ndarray:
    """Per episode: whether the box reached (0 right, 1 left, -1 none) is the one on the object's side of the table."""
    return (box >= 0) & ((box == 0) == (x > 0))


def box_colour(box: np.ndarray, swapped: np.ndarray) -> np.ndarray:
    """Per episode: 'yellow', 'blue' or 'none' for box index 0 right / 1 left / -1 (and the layout)."""
    yellow_side = np.where(swapped, 1, 0)
    return np.where(box < 0, "none", np.where(box == yellow_side, "yellow", "blue"))



"""Re-rendering a step from a small record: what a dataset stores instead of its frames.

`env.render_images(world, state, ...)` reads, of the state, only its frames (state.data's geom_xpos,
geom_xmat, cam_xpos, cam_xmat: the kinematics of the bodies), the block colours and box layout
(block_color, swapped, via env.geom_rgba) and lights_off. All frames follow from the joint
positions by kinematics, so a step is fixed by one float32 vector, its record:

    [qpos (nq) | block_color (N) | swapped | lights_off]      (nq + N + 2,)

The qpos is NOT state.data.qpos: MJX's step integrates after its kinematics, so a stepped state's
frames (and hence its images, and obs["pose"]) show the configuration one physics step (5 ms)
before its qpos. `frame_qpos` recovers the configuration the frames show from the body frames
themselves (exact up to float32 rounding), which also holds for reset and constructed states.
"""
from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ptejax.util.quiet import mjx

from ptejax.sim import env

KEY = "render"  # the dataset key of the records (datasets.OPTIONAL)
_FREE, _SLIDE, _HINGE = (int(mujoco.mjtJoint.mjJNT_FREE), int(mujoco.mjtJoint.mjJNT_SLIDE),
                         int(mujoco.mjtJoint.mjJNT_HINGE))


class Scene(NamedTuple):
    """The fields of env.State that env.render_images reads (a stand-in for a whole State)."""

    data: mjx.Data
    block_color: jax.Array  # (N,) YELLOW or BLUE
    swapped: jax.Array  # () bool
    lights_off: jax.Array  # () bool


def record_dim(world: env.World) -> int:
    """Length of one record: nq + N + 2."""
    return int(world.model.nq) + world.cfg.n_blocks + 2


def _check_model(m) -> None:
    """frame_qpos inverts one joint per body (free, hinge or slide) and fixed cameras only."""
    bodies = np.asarray(m.jnt_bodyid)
    if len(set(bodies.tolist())) != len(bodies) or not set(np.asarray(m.jnt_type).tolist()) <= {_FREE, _SLIDE, _HINGE}:
        raise NotImplementedError("rerender: a body with several joints, or a ball joint, is not invertible here")
    if np.any(np.asarray(m.cam_mode) != int(mujoco.mjtCamLight.mjCAMLIGHT_FIXED)):
        raise NotImplementedError(f"rerender: camera modes {np.asarray(m.cam_mode)}: only fixed cameras (0)")


def _quat_conj(q):
    """Conjugate (the inverse of a unit quaternion)."""
    return q * jnp.array([1.0, -1.0, -1.0, -1.0], q.dtype)


def _quat_mul(a, b):
    """Hamilton product of (w, x, y, z) quaternions."""
    return jnp.concatenate([a[:1] * b[:1] - jnp.dot(a[1:], b[1:])[None],
                            a[0] * b[1:] + b[0] * a[1:] + jnp.cross(a[1:], b[1:])])


def _rotate(v, q):
    """v rotated by the unit quaternion q."""
    return _quat_mul(_quat_mul(q, jnp.concatenate([jnp.zeros(1, v.dtype), v])), _quat_conj(q))[1:]


def frame_qpos(world: env.World, data: mjx.Data) -> jax.Array:
    """The joint positions (nq,) whose kinematics gives data's body frames (xpos, xquat).

    Per joint, the body's frame before its joint is its parent's frame times the body offset; the
    joint's value is what takes it to the body's frame: a free joint's pose directly, a hinge's
    angle about its axis, a slide's travel along it (each plus qpos0, as MJX measures from it).
    """
    m = world.model
    _check_model(m)
    qpos = data.qpos
    for j, (typ, b, adr) in enumerate(zip(np.asarray(m.jnt_type), np.asarray(m.jnt_bodyid), np.asarray(m.jnt_qposadr))):
        if typ == _FREE:
            qpos = qpos.at[adr:adr + 7].set(jnp.concatenate([data.xpos[b], data.xquat[b]]))
            continue
        p = int(np.asarray(m.body_parentid)[b])
        quat0 = _quat_mul(data.xquat[p], m.body_quat[b])  # body frame before its joint
        if typ == _HINGE:
            qloc = _quat_mul(_quat_conj(quat0), data.xquat[b])  # (cos a/2, sin a/2 axis)
            value = 2.0 * jnp.arctan2(jnp.dot(qloc[1:], m.jnt_axis[j]), qloc[0])
        else:
            pos0 = data.xpos[p] + _rotate(m.body_pos[b], data.xquat[p])
            value = jnp.dot(data.xpos[b] - pos0, _rotate(m.jnt_axis[j], quat0))
        qpos = qpos.at[adr].set(m.qpos0[adr] + value)
    return qpos


def record(world: env.World, state: env.State) -> jax.Array:
    """The step's record (nq + N + 2,) float32: what render_from_record needs to redraw its images."""
    flags = jnp.stack([state.swapped, state.lights_off]).astype(jnp.float32)
    return jnp.concatenate([frame_qpos(world, state.data), state.block_color.astype(jnp.float32), flags])


def step_records(world: env.World, state: env.State) -> dict:
    """{KEY: record}: what a collection adds to each step's record (rollout.expert_step's `extra`)."""
    return {KEY: record(world, state)}


def scene(world: env.World, rec: jax.Array) -> Scene:
    """The renderer's view of a record: kinematics and camera frames at its qpos, its colours and lights."""
    nq, n = int(world.model.nq), world.cfg.n_blocks
    if rec.shape != (record_dim(world),):
        raise ValueError(f"record shape {rec.shape}: expected ({record_dim(world)},) = nq {nq} + {n} blocks + 2 "
                         f"for task {world.cfg.task!r} (vmap for batches)")
    data = mjx.make_data(world.model).replace(qpos=rec[:nq])
    data = mjx.camlight(world.model, mjx.kinematics(world.model, data))  # cameras are fixed: no com_pos needed
    color = jnp.round(rec[nq:nq + n]).astype(jnp.int32)
    return Scene(data=data, block_color=color, swapped=rec[nq + n] > 0.5, lights_off=rec[nq + n + 1] > 0.5)


def render_from_record(world: env.World, rec: jax.Array, hw: tuple[int, int], supersample: int = 1) -> jax.Array:
    """The three stereo pairs (3, H, 2W, 3) uint8 of a record: env.render_images of the state it came from."""
    return env.render_images(world, scene(world, rec), tuple(hw), supersample)


def manifest_entry(world: env.World) -> dict:
    """What a dataset's config records of its render records: the scene they index and the rays per pixel."""
    return {"task": world.cfg.task, "nq": int(world.model.nq), "n_blocks": world.cfg.n_blocks,
            "layout": ["qpos", "block_color", "swapped", "lights_off"], "supersample": world.cfg.image_supersample}


def world_of(entry: dict, where="dataset") -> env.World:
    """The world a dataset's render records are drawn in (its config's manifest_entry), checked against it."""
    if not isinstance(entry, dict) or "task" not in entry:
        raise ValueError(f"{where}: config[{KEY!r}]={entry!r}: expected rerender.manifest_entry's dict (task, nq, ...)")
    world = env.make(env.EnvConfig(task=entry["task"], image_supersample=int(entry.get("supersample", 1))))
    if entry != manifest_entry(world):
        raise ValueError(f"{where}: render records of {entry}, but this scene of task {entry['task']!r} is "
                         f"{manifest_entry(world)}")
    return world

"""What the simulation state says about the task: block poses and speeds, which gripper holds a block, and
the episode's latched outcome (sorted, wrong box, dropped, success, placed) by the rules in ptejax/sim/tasks (rules.py, and each task's success rule)."""
from __future__ import annotations

from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
from ptejax.util.quiet import mjx

from ptejax.sim import scene, tasks

if TYPE_CHECKING:  # the env imports this module; its types are only named here
    from ptejax.sim.env import State, World


def grip_measured(world: World, data: mjx.Data) -> jax.Array:
    """Gripper closure in [0, 1] for both arms (0 open, 1 closed), from the finger joints."""
    fq = jnp.stack([data.qpos[jnp.array(f)].mean() for f in world.idx.finger_qpos])
    return 1.0 - fq / scene.FINGER_OPEN


def block_poses(world: World, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Block centres (N, 3) and yaw angles (N,)."""
    geoms = jnp.array(world.idx.block_geom)
    pos = data.geom_xpos[geoms]
    mat = data.geom_xmat[geoms]  # (N, 3, 3)
    return pos, jnp.arctan2(mat[:, 1, 0], mat[:, 0, 0])


def block_velocities(world: World, data: mjx.Data) -> tuple[jax.Array, jax.Array]:
    """Block linear (world) and angular (body frame) velocities, (N, 3) each."""
    dof = jnp.array(world.idx.block_dof)[:, None]
    return data.qvel[dof + jnp.arange(3)], data.qvel[dof + 3 + jnp.arange(3)]


def held_by(world: World, data: mjx.Data) -> jax.Array:
    """(N, 2) bool: block i is in the closed gripper of arm k (tasks.held_by)."""
    pos, _ = block_poses(world, data)
    tcp = data.site_xpos[jnp.array(world.idx.tcp_site)]  # (2, 3)
    return tasks.held_by(world.cfg.rules, pos, tcp, grip_measured(world, data))


def block_status(world: World, state: State) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per block: (sorted, wrong box, dropped) from the simulation state (tasks.block_status)."""
    pos, _ = block_poses(world, state.data)
    lin, _ = block_velocities(world, state.data)
    held = jnp.any(held_by(world, state.data), axis=1)
    return tasks.block_status(world.cfg.rules, pos, lin, held, state.block_color, state.swapped)


def placement(world: World, state: State) -> tuple[jax.Array, jax.Array, jax.Array]:
    """tasks.placement on the simulation state: (release_ok, still, placed now) per block."""
    pos, _ = block_poses(world, state.data)
    lin, ang = block_velocities(world, state.data)
    held = jnp.any(held_by(world, state.data), axis=1)
    half_z = world.model.geom_size[jnp.array(world.idx.block_geom), 2]  # (N,) the blocks' half heights
    return tasks.placement(world.cfg.rules, world.cfg.ctrl_dt, state.release_ok, state.still, pos, lin, ang, half_z,
                           held, state.block_color, state.swapped)


def update_metrics(world: World, state: State) -> State:
    """Latch the task metrics; once done, an episode's outcome no longer changes.

    `placed` needs its blocks still for a while after they were let go, which outlasts the single
    instant of rest that makes `success` end the episode; so it may still latch after a success
    (while the arms go home), but not after a failure, a physics error or the time limit.
    """
    srt, wrong, dropped = block_status(world, state)
    success, done_now, failure = tasks.get(world.cfg.task).outcome(srt, wrong, dropped, state.t >= world.cfg.max_steps,
                                                                   state.sim_error)  # the task's success rule
    keep = state.done  # outcome frozen at the first done
    pick = lambda old, new: jnp.where(keep, old, new)
    release_ok, still, placed_now = placement(world, state)
    live = (~state.done | state.success) & ~state.sim_error & (state.t <= world.cfg.max_steps)
    placed = state.placed | (live & jnp.all(placed_now))
    t = state.t * world.cfg.ctrl_dt
    return state.replace(
        sorted=pick(state.sorted, srt), wrong=pick(state.wrong, wrong), dropped=pick(state.dropped, dropped),
        success=pick(state.success, success), done=state.done | done_now,
        success_time=pick(state.success_time, jnp.where(success, t, jnp.inf)),
        failure=pick(state.failure, failure), release_ok=release_ok, still=still, placed=placed,
        placed_time=jnp.where(placed & ~state.placed, t, state.placed_time).astype(jnp.float32))

"""The bimanual block-sorting environment: functional, unbatched, MJX physics.

`world = make(EnvConfig(task="four", ...))` (or `make("four")`), `state = reset(world, key)`,
`state = step(world, state, action)`;
`jax.vmap` over keys / states for batches. Control runs at `ctrl_hz`; physics substeps
and the pose controller (ptejax.sim.control) run inside `step`.
"""
from __future__ import annotations

import dataclasses
import functools
import numbers
from typing import Any

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from ptejax.util.quiet import mjx

from ptejax.sim import control, scene, tasks
from ptejax.sim.control import ACTION_DIM, ACTION_LAYOUT, ControlConfig  # noqa: F401  (re-exported)
from ptejax.sim.envconfig import BLOCK_FEATURES, CONDITIONS, TASKS, EnvConfig  # noqa: F401  (re-exported)
from ptejax.sim.judge import block_poses, grip_measured, update_metrics
from ptejax.sim.tasks import BLUE, FAILURES, YELLOW, box_side, side_sign  # noqa: F401  (the task's rules, re-exported)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["model", "home_qpos", "rgba"],
                   meta_fields=["cfg", "idx"])
@dataclasses.dataclass(frozen=True)
class World:
    """Everything constant during an episode: the MJX model (pytree) and static ids."""

    model: mjx.Model
    home_qpos: jax.Array  # (nq,) rest pose with blocks parked
    rgba: jax.Array  # (ngeom, 4) default colours
    cfg: EnvConfig
    idx: scene.Index


@functools.partial(jax.tree_util.register_dataclass, data_fields=[
    "data", "q_ref", "finger_ref", "target", "t", "block_color", "swapped", "lights_off",
    "sorted", "wrong", "dropped", "success", "done", "success_time", "failure", "bad_action", "sim_error",
    "release_ok", "still", "placed", "placed_time", "obs"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class State:
    """Dynamic state of one episode."""

    data: mjx.Data
    q_ref: jax.Array  # (2, 6) joint references of the servos
    finger_ref: jax.Array  # (2,) finger references (m)
    target: jax.Array  # (26,) last sanitised action
    t: jax.Array  # () control steps taken
    block_color: jax.Array  # (N,) YELLOW or BLUE
    swapped: jax.Array  # () bool: yellow box on the left
    lights_off: jax.Array  # () bool
    sorted: jax.Array  # (N,) bool: resting, released, in its colour's box
    wrong: jax.Array  # (N,) bool: resting, released, in the other box
    dropped: jax.Array  # (N,) bool: fell off the table
    success: jax.Array  # () bool
    done: jax.Array  # () bool
    success_time: jax.Array  # () seconds to success (inf until then)
    failure: jax.Array  # () index into FAILURES
    bad_action: jax.Array  # () bool: a non-finite action was received (and replaced)
    sim_error: jax.Array  # () bool: the physics went non-finite (the last finite state was kept)
    release_ok: jax.Array  # (N,) bool: tasks.placement's carry (held: a release now would place it; else: it did)
    still: jax.Array  # (N,) int: control steps since the block, let go, last moved
    placed: jax.Array  # () bool: every block set down in its box and still for Rules.place_dwell_s (tasks)
    placed_time: jax.Array  # () seconds to placed (inf until then); latches after success too, see update_metrics
    obs: dict

    def replace(self, **kw) -> "State":
        return dataclasses.replace(self, **kw)


# ----------------------------------------------------------------------------- construction

def _home_qpos(model: mujoco.MjModel, idx: scene.Index, height: float) -> np.ndarray:
    """Rest pose by damped least squares on the CPU: TCP above the table, gripper down, open."""
    data = mujoco.MjData(model)
    data.qpos[:] = model.qpos0
    for a in range(2):
        qa = list(idx.arm_qpos[a])
        data.qpos[qa] = [0.0, -0.1, -1.75, 0.0, -1.29, 0.0]  # elbow up, wrist within range
        data.qpos[list(idx.finger_qpos[a])] = scene.FINGER_OPEN
    r_down = np.array([[1.0, 0, 0], [0, -1.0, 0], [0, 0, -1.0]])
    for _ in range(300):
        mujoco.mj_kinematics(model, data)
        mujoco.mj_comPos(model, data)
        for a in range(2):
            bx, by, _ = scene.ARM_BASE["rl"[a]]
            goal = np.array([bx, -0.12, height])
            site = idx.tcp_site[a]
            err_p = goal - data.site_xpos[site]
            r = data.site_xmat[site].reshape(3, 3)
            err_r = 0.5 * sum(np.cross(r[:, c], r_down[:, c]) for c in range(3))
            jp, jr = np.zeros((3, model.nv)), np.zeros((3, model.nv))
            mujoco.mj_jacSite(model, data, jp, jr, site)
            dofs = list(idx.arm_dof[a])
            jac = np.vstack([jp[:, dofs], jr[:, dofs]])
            dq = jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), np.concatenate([err_p, err_r]))
            data.qpos[list(idx.arm_qpos[a])] += 0.5 * dq
    return data.qpos.copy()


@functools.lru_cache(maxsize=None)
def make(cfg: EnvConfig | str = EnvConfig()) -> World:
    """Compile the scene of cfg.task (its blocks) and put it on the device; a task's name: its default EnvConfig."""
    if isinstance(cfg, str):
        return make(EnvConfig(task=cfg))
    if not isinstance(cfg, EnvConfig):
        raise ValueError(f"cfg={cfg!r}: allowed an EnvConfig or a task's name in {tasks.names()}")
    model = scene.build(cfg.n_blocks, tasks.get(cfg.task).block_shapes, max_geom_pairs=cfg.geom_pairs,
                        max_contact_points=cfg.contact_points)
    if cfg.solver_iterations is not None:
        model.opt.iterations = cfg.solver_iterations
    if cfg.ls_iterations is not None:
        model.opt.ls_iterations = cfg.ls_iterations
    idx = scene.index(model)
    home = _home_qpos(model, idx, cfg.home_height)
    from ptejax.sim import render
    rgba = render.default_rgba(model)
    model = mjx.put_model(model, device=jax.local_devices()[0])  # MJX's default, jax.devices()[0], may be another host's
    return World(model=model, home_qpos=jnp.asarray(home, jnp.float32),
               rgba=jnp.asarray(rgba), cfg=cfg, idx=idx)


# ----------------------------------------------------------------------------- reset

def _block_qpos(qpos: jax.Array, idx: scene.Index, shapes: tuple[scene.BlockShape, ...], xy: jax.Array,
                yaw: jax.Array) -> jax.Array:
    """Write block poses (resting on the table, each by its shape's half height) into qpos."""
    for i, adr in enumerate(idx.block_qpos):
        quat = jnp.array([jnp.cos(yaw[i] / 2), 0.0, 0.0, jnp.sin(yaw[i] / 2)])
        qpos = qpos.at[adr:adr + 7].set(jnp.concatenate([xy[i], jnp.array([shapes[i].half[2] + 1e-4]), quat]))
    return qpos


def check_condition(condition: Any) -> jax.Array:
    """A reset condition as a () int32: a name in CONDITIONS, an int 0..3, or an int array (may be traced).

    Concrete values are checked here; a traced one can only be checked for its dtype (an integer),
    and its value is clipped to 0..3 (validate batches of conditions before jit, as the scripts do).
    """
    allowed = f"allowed a name in {CONDITIONS}, an int 0..3 or a () int array"
    if isinstance(condition, str):
        if condition not in CONDITIONS:
            raise ValueError(f"condition={condition!r}: {allowed}")
        return jnp.int32(CONDITIONS.index(condition))
    dtype = getattr(condition, "dtype", None)
    is_int = isinstance(condition, numbers.Integral) or (dtype is not None and jnp.issubdtype(dtype, jnp.integer))
    if isinstance(condition, (bool, np.bool_)) or not is_int or jnp.ndim(condition) != 0:
        raise ValueError(f"condition={condition!r}: {allowed}")
    if not isinstance(condition, jax.core.Tracer) and not 0 <= int(condition) < len(CONDITIONS):
        raise ValueError(f"condition={condition!r}: {allowed}")
    return jnp.clip(jnp.asarray(condition, jnp.int32), 0, len(CONDITIONS) - 1)


def reset(world: World, key: jax.Array, condition: Any = None) -> State:
    """A new episode. condition: see check_condition, or None for a random one."""
    if key is None:
        raise ValueError("reset needs a PRNG key")
    kcond, kblocks = jax.random.split(key)
    condition = jax.random.randint(kcond, (), 0, 4) if condition is None else check_condition(condition)
    swapped, lights_off = (condition % 2) == 1, condition >= 2
    task = tasks.get(world.cfg.task)
    color, xy, yaw = task.start(kblocks, swapped, world.cfg.block_order)
    qpos = _block_qpos(world.home_qpos, world.idx, task.block_shapes, xy, yaw)
    data = mjx.make_data(world.model).replace(qpos=qpos)
    data = mjx.forward(world.model, data)
    arm_q = jnp.stack([qpos[jnp.array(a)] for a in world.idx.arm_qpos])  # (2, 6)
    n = world.cfg.n_blocks
    false_n = jnp.zeros((n,), bool)
    state = State(
        data=data, q_ref=arm_q, finger_ref=jnp.full((2,), scene.FINGER_OPEN, jnp.float32),
        target=jnp.zeros(ACTION_DIM, jnp.float32), t=jnp.zeros((), jnp.int32), block_color=color,
        swapped=swapped, lights_off=lights_off, sorted=false_n, wrong=false_n, dropped=false_n,
        success=jnp.array(False), done=jnp.array(False), success_time=jnp.array(jnp.inf, jnp.float32),
        failure=jnp.zeros((), jnp.int32), bad_action=jnp.array(False), sim_error=jnp.array(False),
        release_ok=false_n, still=jnp.zeros((n,), jnp.int32), placed=jnp.array(False),
        placed_time=jnp.array(jnp.inf, jnp.float32), obs={})
    state = state.replace(target=tcp_pose(world, state))
    return state.replace(obs=observe(world, state))


def set_arms(world: World, state: State, arm_q: jax.Array) -> State:
    """Pose both arms at joint angles arm_q (2, 6) (their references too), kinematics only: constructed frames."""
    qpos = state.data.qpos
    for a, adr in enumerate(world.idx.arm_qpos):
        qpos = qpos.at[jnp.array(adr)].set(arm_q[a])
    state = state.replace(data=mjx.forward(world.model, state.data.replace(qpos=qpos)), q_ref=arm_q)
    state = state.replace(target=tcp_pose(world, state))
    return state.replace(obs=observe(world, state))


def set_blocks(world: World, state: State, pos: jax.Array, yaw: jax.Array, color: jax.Array | None = None,
               vel: jax.Array | None = None) -> State:
    """Put blocks at centres pos (N, 3) with yaw (N,) (and linear velocity (N, 3)): constructed states."""
    qpos, qvel = state.data.qpos, state.data.qvel
    for i, adr in enumerate(world.idx.block_qpos):
        quat = jnp.array([jnp.cos(yaw[i] / 2), 0.0, 0.0, jnp.sin(yaw[i] / 2)])
        qpos = qpos.at[adr:adr + 7].set(jnp.concatenate([pos[i], quat]))
        dof = world.idx.block_dof[i]
        qvel = qvel.at[dof:dof + 6].set(0.0 if vel is None else jnp.concatenate([vel[i], jnp.zeros(3)]))
    data = mjx.forward(world.model, state.data.replace(qpos=qpos, qvel=qvel))
    state = state.replace(data=data, block_color=state.block_color if color is None else jnp.asarray(color))
    return state.replace(obs=observe(world, state))


# ----------------------------------------------------------------------------- observation

def tcp_pose(world: World, state: State) -> jax.Array:
    """The measured end-effector pose in the action layout (26,)."""
    d = state.data
    sites = jnp.array(world.idx.tcp_site)
    return control.join_pose(d.site_xpos[sites], d.site_xmat[sites].reshape(2, 3, 3), grip_measured(world, d))


def observe(world: World, state: State) -> dict:
    """obs: pose (26,), privileged state (S,), and images (3, H, 2W, 3) uint8 when configured."""
    pos, yaw = block_poses(world, state.data)
    blocks = jnp.concatenate([pos, jnp.cos(2 * yaw)[:, None], jnp.sin(2 * yaw)[:, None],
                              (state.block_color == BLUE)[:, None].astype(jnp.float32)], axis=1)
    flags = jnp.stack([state.swapped, state.lights_off]).astype(jnp.float32)
    obs = {"pose": tcp_pose(world, state), "state": jnp.concatenate([blocks.ravel(), flags])}
    if world.cfg.image_hw is not None:
        obs["images"] = render_images(world, state, world.cfg.image_hw, world.cfg.image_supersample)
    return obs


def geom_rgba(world: World, state: State) -> jax.Array:
    """Per-episode geom colours: blocks by colour, box floor marks by the box layout."""
    from ptejax.sim.scene import COLORS
    yellow, blue = jnp.array(COLORS["yellow"]), jnp.array(COLORS["blue"])
    rgba = world.rgba
    for i, parts in enumerate(world.idx.block_parts):
        c = jnp.where(state.block_color[i] == BLUE, blue, yellow)
        rgba = rgba.at[jnp.array(parts)].set(c)
    right = jnp.where(state.swapped, blue, yellow)
    left = jnp.where(state.swapped, yellow, blue)
    rgba = rgba.at[world.idx.box_mark[0]].set(right).at[world.idx.box_mark[1]].set(left)
    return rgba


def render_images(world: World, state: State, hw: tuple[int, int], supersample: int = 1) -> jax.Array:
    """The three stereo pairs, (3, H, 2W, 3) uint8."""
    from ptejax.sim import render
    rcfg = render.RenderConfig(height=hw[0], width=hw[1], supersample=supersample)
    return render.render_pairs(rcfg, world.model, state.data, geom_rgba(world, state), state.lights_off,
                               world.idx.cameras)


# ----------------------------------------------------------------------------- step

def check_action(action: jax.Array) -> None:
    """Raise a clear error for an action of the wrong shape (trace-time check)."""
    if jnp.shape(action) != (ACTION_DIM,):
        raise ValueError(f"action shape {jnp.shape(action)}: expected ({ACTION_DIM},) laid out as "
                         f"{ACTION_LAYOUT} (vmap the env for batches)")


def sanitize(action: jax.Array, previous: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Replace a non-finite action by the previous target; clamp to the workspace. Returns (a, bad)."""
    bad = ~jnp.all(jnp.isfinite(action))
    a = jnp.where(bad, previous, action)
    pos, rot, grip = control.split_pose(a)
    pos = jnp.clip(pos, jnp.array([-0.75, -0.55, -0.01]), jnp.array([0.75, 0.45, 0.6]))
    rot = jax.vmap(control.project_so3)(rot)
    return control.join_pose(pos, rot, jnp.clip(grip, 0.0, 1.0)), bad


def _substep(world: World, pos_t, rot_t, grip_t, carry, _):
    """One physics step with the pose controller in the loop."""
    data, q_ref, finger_ref = carry
    dt = world.model.opt.timestep
    q_ref = jnp.stack([control.arm_step(world.cfg.control, world.model, data, world.idx, a, pos_t[a], rot_t[a],
                                        q_ref[a], dt) for a in range(2)])
    finger_ref = control.finger_step(world.cfg.control, finger_ref, grip_t, dt)
    data = data.replace(ctrl=control.ctrl_vector(q_ref, finger_ref))
    return (mjx.step(world.model, data), q_ref, finger_ref), None


def physics(world: World, state: State, target: jax.Array) -> State:
    """Advance one control period towards the (sanitised) target pose."""
    pos_t, rot_t, grip_t = control.split_pose(target)
    body = functools.partial(_substep, world, pos_t, rot_t, grip_t)
    old = (state.data, state.q_ref, state.finger_ref)
    new, _ = jax.lax.scan(body, old, None, length=world.cfg.substeps, unroll=world.cfg.substep_unroll)
    ok = jnp.all(jnp.isfinite(new[0].qpos)) & jnp.all(jnp.isfinite(new[0].qvel))
    data, q_ref, finger_ref = jax.tree.map(lambda a, b: jnp.where(ok, b, a), old, new)  # a solver blow-up stays out
    return state.replace(data=data, q_ref=q_ref, finger_ref=finger_ref, t=state.t + 1,
                         sim_error=state.sim_error | ~ok)


def step(world: World, state: State, action: jax.Array) -> State:
    """One control step (1 / ctrl_hz seconds) with an end-effector pose action (26,)."""
    check_action(action)
    target, bad = sanitize(action, state.target)
    state = physics(world, state.replace(target=target, bad_action=state.bad_action | bad), target)
    state = update_metrics(world, state)
    return state.replace(obs=observe(world, state))

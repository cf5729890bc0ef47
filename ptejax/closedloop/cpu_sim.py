"""The sequential baseline: MuJoCo's C simulator on the CPU, stepped in a Python loop, policy on the device.

This is how ACT's own evaluation runs (and how most users would run ours without ptejax's batched
program): one episode at a time, each control step observes the C simulator, calls the jitted
policy and ensembler on the accelerator, brings the action back to the host and steps the physics
with the pose controller in NumPy. Same scene XML, same solver options, same controller law and
limits as ptejax.sim.env (control.py is the JAX version; `arm_step` here is an independent NumPy port,
which the tests compare step by step). MJX-only options (the broadphase cap, the contact-point cap)
do not exist in the C simulator. Observations: the pose and the privileged state; for an image policy
the images are drawn by ptejax's own renderer (ptejax.sim.render, env.render_images) from the C simulator's
kinematics, with JAX on the host CPU (`cpu_world`), as a user without a batched simulator would render.
"""
from __future__ import annotations

import dataclasses
import functools
import types

import jax
import mujoco
import numpy as np

from ptejax.sim import env, scene
from ptejax.pte import executor
from ptejax.policies import base
from ptejax.sim.control import ACTION_DIM, POSE_DIM


@dataclasses.dataclass
class Sim:
    """One C simulation: model, data, controller references and the last target."""

    model: mujoco.MjModel
    data: mujoco.MjData
    idx: scene.Index
    cfg: env.EnvConfig
    q_ref: np.ndarray  # (2, 6)
    finger_ref: np.ndarray  # (2,)
    target: np.ndarray  # (26,)
    block_color: np.ndarray  # (N,)
    swapped: bool
    lights_off: bool


def make(cfg: env.EnvConfig) -> tuple[mujoco.MjModel, scene.Index]:
    """The C model of the env's scene with the env's solver settings."""
    model = scene.build(cfg.n_blocks)
    if cfg.solver_iterations is not None:
        model.opt.iterations = cfg.solver_iterations
    if cfg.ls_iterations is not None:
        model.opt.ls_iterations = cfg.ls_iterations
    return model, scene.index(model)


def from_state(model: mujoco.MjModel, idx: scene.Index, cfg: env.EnvConfig, state: env.State) -> Sim:
    """A C simulation starting where an (unbatched) env.State is: the same layout as env.reset gave."""
    data = mujoco.MjData(model)
    data.qpos[:] = np.asarray(state.data.qpos, np.float64)
    data.qvel[:] = np.asarray(state.data.qvel, np.float64)
    mujoco.mj_forward(model, data)
    return Sim(model, data, idx, cfg, np.asarray(state.q_ref, np.float64), np.asarray(state.finger_ref, np.float64),
               np.asarray(state.target, np.float64), np.asarray(state.block_color), bool(state.swapped),
               bool(state.lights_off))


# ----------------------------------------------------------------------------- controller (NumPy)

def project_so3(m: np.ndarray) -> np.ndarray:
    """Nearest rotation matrix to a 3x3 matrix (SVD), reflections flipped."""
    u, _, vt = np.linalg.svd(m)
    return (u * np.array([1.0, 1.0, np.linalg.det(u @ vt)])) @ vt


def rotation_error(r: np.ndarray, r_target: np.ndarray) -> np.ndarray:
    """Axis-angle vector (world frame) rotating r towards r_target."""
    r_err = r_target @ r.T
    angle = np.arccos(np.clip((np.trace(r_err) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
    s = np.linalg.norm(axis)
    return axis / max(s, 1e-9) * angle if s > 1e-6 else 0.5 * axis


def clip_norm(v: np.ndarray, vmax: float) -> np.ndarray:
    """Scale v down so that |v| <= vmax."""
    return v * min(1.0, vmax / max(np.linalg.norm(v), 1e-9))


def arm_step(sim: Sim, arm: int, pos_t, rot_t, dt: float) -> np.ndarray:
    """One substep of damped-least-squares differential IK for one arm: new joint reference (6,)."""
    c, m, d, idx = sim.cfg.control, sim.model, sim.data, sim.idx
    site = idx.tcp_site[arm]
    p, r = d.site_xpos[site].copy(), d.site_xmat[site].reshape(3, 3)
    jacp, jacr = np.zeros((3, m.nv)), np.zeros((3, m.nv))
    mujoco.mj_jac(m, d, jacp, jacr, p, idx.tcp_body[arm])
    dofs = list(idx.arm_dof[arm])
    jac = np.concatenate([jacp[:, dofs], jacr[:, dofs]], axis=0)  # (6, 6)
    twist = np.concatenate([clip_norm(c.kp_lin * (pos_t - p), c.v_max),
                            clip_norm(c.kp_rot * rotation_error(r, rot_t), c.w_max)])
    qd = jac.T @ np.linalg.solve(jac @ jac.T + c.dls_lambda ** 2 * np.eye(6), twist)
    qd = qd * min(1.0, c.qd_max / max(np.abs(qd).max(), 1e-9))
    q = d.qpos[list(idx.arm_qpos[arm])]
    q_new = np.clip(sim.q_ref[arm] + qd * dt, q - c.ref_slack, q + c.ref_slack)
    lo, hi = m.jnt_range[list(idx.arm_jnt[arm])].T
    return np.clip(q_new, lo, hi)


def sanitize(action: np.ndarray, previous: np.ndarray) -> np.ndarray:
    """As env.sanitize: a non-finite action keeps the previous target; clamp; project the rotations."""
    a = np.asarray(previous if not np.all(np.isfinite(action)) else action, np.float64)
    arms = a.reshape(2, POSE_DIM).copy()
    arms[:, :3] = np.clip(arms[:, :3], [-0.75, -0.55, -0.01], [0.75, 0.45, 0.6])
    for i in range(2):
        rot = arms[i, 3:12].reshape(3, 3).T  # columns i, j, k
        arms[i, 3:12] = project_so3(rot).T.reshape(9)
    arms[:, 12] = np.clip(arms[:, 12], 0.0, 1.0)
    return arms.reshape(ACTION_DIM)


def step(sim: Sim, action: np.ndarray) -> None:
    """One control step: sanitise, then `substeps` × (controller in NumPy, mj_step in C). In place."""
    sim.target = sanitize(action, sim.target)
    arms = sim.target.reshape(2, POSE_DIM)
    pos_t, rot_t = arms[:, :3], [arms[i, 3:12].reshape(3, 3).T for i in range(2)]
    dt, c = sim.model.opt.timestep, sim.cfg.control
    for _ in range(sim.cfg.substeps):
        sim.q_ref = np.stack([arm_step(sim, a, pos_t[a], rot_t[a], dt) for a in range(2)])
        goal = (1.0 - arms[:, 12]) * scene.FINGER_OPEN
        sim.finger_ref = sim.finger_ref + np.clip(goal - sim.finger_ref, -c.grip_speed * dt, c.grip_speed * dt)
        sim.data.ctrl[:] = np.concatenate([sim.q_ref, np.repeat(sim.finger_ref[:, None], 2, axis=1)], 1).reshape(16)
        mujoco.mj_step(sim.model, sim.data)


# ----------------------------------------------------------------------------- observation (NumPy)

def cpu_world(world: env.World) -> env.World:
    """The World on the host CPU, for render_images: the images are drawn there, not on the accelerator."""
    return jax.device_put(world, jax.devices("cpu")[0])


@functools.partial(jax.jit, static_argnames=("hw", "supersample"))
def _render(world, frames: dict, block_color, swapped, lights_off, hw, supersample):
    # env.render_images reads only these fields of a State (and its data's kinematics): no whole mjx.Data to build
    state = types.SimpleNamespace(data=types.SimpleNamespace(**frames), block_color=block_color, swapped=swapped,
                                  lights_off=lights_off)
    return env.render_images(world, state, hw, supersample)


def render_images(world: env.World, sim: Sim) -> np.ndarray:
    """The env's three stereo pairs (3, H, 2W, 3) uint8 of the C simulation, drawn by env.render_images with JAX
    on the device `world` lives on (cpu_world: the host CPU), at world.cfg's image_hw and supersample."""
    if world.cfg.image_hw is None:
        raise ValueError("render_images: the world renders no images (its EnvConfig has image_hw=None)")
    if sim.model.ngeom != world.model.ngeom:  # another scene: its geoms would be drawn as the world's
        raise ValueError(f"render_images: the C model has {sim.model.ngeom} geoms, the world {world.model.ngeom}")
    d, dev = sim.data, next(iter(world.rgba.devices()))
    frames = {k: np.asarray(getattr(d, k), np.float32) for k in ("geom_xpos", "cam_xpos")}
    frames |= {k: np.asarray(getattr(d, k), np.float32).reshape(-1, 3, 3) for k in ("geom_xmat", "cam_xmat")}
    put = lambda x: jax.device_put(x, dev)
    img = _render(world, jax.tree.map(put, frames), put(np.asarray(sim.block_color)), put(np.asarray(sim.swapped)),
                  put(np.asarray(sim.lights_off)), tuple(world.cfg.image_hw), world.cfg.image_supersample)
    return np.asarray(img)


def observe(sim: Sim, world: env.World | None = None) -> dict:
    """As env.observe: pose (26,) and the privileged state (S,), float32, and, given a `world` whose EnvConfig
    renders images (cpu_world of the env's), the images (3, H, 2W, 3) uint8 (render_images)."""
    d, idx = sim.data, sim.idx
    grip = np.array([1.0 - d.qpos[list(f)].mean() / scene.FINGER_OPEN for f in idx.finger_qpos])
    arms = [np.concatenate([d.site_xpos[s], d.site_xmat[s].reshape(3, 3).T.reshape(9), [grip[a]]])
            for a, s in enumerate(idx.tcp_site)]
    geoms = list(idx.block_geom)
    pos, mat = d.geom_xpos[geoms], d.geom_xmat[geoms].reshape(-1, 3, 3)
    yaw = np.arctan2(mat[:, 1, 0], mat[:, 0, 0])
    blocks = np.concatenate([pos, np.cos(2 * yaw)[:, None], np.sin(2 * yaw)[:, None],
                             (sim.block_color == env.BLUE)[:, None]], axis=1)
    state = np.concatenate([blocks.ravel(), [float(sim.swapped), float(sim.lights_off)]])
    obs = {"pose": np.concatenate(arms).astype(np.float32), "state": state.astype(np.float32)}
    if world is not None and world.cfg.image_hw is not None:
        obs["images"] = render_images(world, sim)
    return obs


# ----------------------------------------------------------------------------- the loop

@functools.partial(jax.jit, static_argnames=("spec",))
def policy_action(spec, params, norm, lane, sel, state, prev: dict, cur: dict, key):
    """One device call per control step: the policy on (t-1, t) and the action selection: (sel, state, action, ok)."""
    chunk, state = spec.infer(params, norm, base.history(prev, cur), state, key=key)
    sel, action, ok = executor.select(sel, chunk, lane)
    return sel, state, action, ok


def run_policy(sim: Sim, spec, params, norm, lane, steps: int, key=None, render: env.World | None = None) -> dict:
    """`steps` closed-loop control steps of the policy `spec` (a base.Policy), one at a time, the action brought to
    the host each step; key: the policy's PRNG stream (each step's key: fold_in(key, t)), default PRNGKey(0);
    render: the World that draws the images an image policy reads (cpu_world(env.make(its EnvConfig)))."""
    if "images" in spec.reads and (render is None or render.cfg.image_hw is None):
        raise ValueError("run_policy: the policy reads images; pass render=cpu_world(world) of an env that renders them")
    base.check(spec)
    key = jax.random.PRNGKey(0) if key is None else key
    pick = lambda o: base.view(o, spec.reads)
    world = render if "images" in spec.reads else None  # render only what the policy reads
    sel, state, prev, ok = executor.init(spec.chunk), spec.init_state(sim.cfg), pick(observe(sim, world)), True
    for t in range(steps):
        cur = pick(observe(sim, world))
        sel, state, a, good = policy_action(spec, params, norm, lane, sel, state, prev, cur, jax.random.fold_in(key, t))
        step(sim, np.asarray(a))  # the host round trip a robot loop has
        prev, ok = cur, ok and bool(good)
    return {"obs": observe(sim, world), "ok": ok}

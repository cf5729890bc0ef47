"""Low-level controller: end-effector pose targets (eq. 6) -> joint position commands.

Runs at the physics rate. Each substep turns the pose error into a Cartesian
velocity bounded by the arm's TCP speed limits, maps it to joint velocities by
damped least squares, bounds those by the joint speed limit, and integrates a
joint reference that position servos track. These limits, not the simulator,
bound how fast the robot can follow a target: PTE's speed-up runs into them.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
from ptejax.util.quiet import mjx

from ptejax.sim import scene

POSE_DIM = 13  # per arm: p (3), i, j, k (9), grip (1)
ACTION_DIM = 2 * POSE_DIM
ACTION_LAYOUT = "[p_r(3), i_r(3), j_r(3), k_r(3), grip_r, p_l(3), i_l(3), j_l(3), k_l(3), grip_l]"


@dataclasses.dataclass(frozen=True)
class ControlConfig:
    """Speed limits of a real 6-DoF arm (UR5e-like) and the servo gains."""

    v_max: float = 1.0  # TCP linear speed limit (m/s)
    w_max: float = 3.0  # TCP angular speed limit (rad/s)
    qd_max: float = 3.14  # joint speed limit (rad/s), 180 deg/s
    kp_lin: float = 10.0  # task-space gain (1/s): error -> commanded TCP velocity
    kp_rot: float = 10.0
    dls_lambda: float = 0.05  # damping of the least-squares inverse (near singularities)
    grip_speed: float = 0.15  # finger speed limit (m/s)
    ref_slack: float = 0.2  # how far (rad) the joint reference may lead the measured joints


def project_so3(m: jax.Array) -> jax.Array:
    """Nearest rotation matrix (Frobenius) to a 3x3 matrix, via SVD."""
    u, _, vt = jnp.linalg.svd(m)
    det = jnp.linalg.det(u @ vt)  # -1 for a reflection: flip the least significant axis
    return (u * jnp.array([1.0, 1.0, 1.0]).at[2].set(det)) @ vt


def split_pose(a: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(26,) pose vector -> positions (2, 3), rotations (2, 3, 3) (columns i, j, k), grips (2,)."""
    arms = a.reshape(2, POSE_DIM)
    pos = arms[:, :3]
    rot = jnp.swapaxes(arms[:, 3:12].reshape(2, 3, 3), -1, -2)  # rows were columns
    return pos, rot, arms[:, 12]


def join_pose(pos: jax.Array, rot: jax.Array, grip: jax.Array) -> jax.Array:
    """Inverse of split_pose: (2, 3), (2, 3, 3), (2,) -> (26,)."""
    cols = jnp.swapaxes(rot, -1, -2).reshape(2, 9)
    return jnp.concatenate([pos, cols, grip[:, None]], axis=1).reshape(ACTION_DIM)


def rotation_error(r: jax.Array, r_target: jax.Array) -> jax.Array:
    """Axis-angle vector (world frame) rotating r towards r_target."""
    r_err = r_target @ r.T  # (3, 3)
    angle = jnp.arccos(jnp.clip((jnp.trace(r_err) - 1.0) / 2.0, -1.0, 1.0))
    axis = jnp.array([r_err[2, 1] - r_err[1, 2], r_err[0, 2] - r_err[2, 0], r_err[1, 0] - r_err[0, 1]])
    s = jnp.linalg.norm(axis)
    # near 0 the vee map is the answer; near pi fall back to the largest column direction
    vec = jnp.where(s > 1e-6, axis / jnp.maximum(s, 1e-9) * angle, 0.5 * axis)
    return vec


def clip_norm(v: jax.Array, vmax: float) -> jax.Array:
    """Scale v down so that |v| <= vmax."""
    n = jnp.linalg.norm(v)
    return v * jnp.minimum(1.0, vmax / jnp.maximum(n, 1e-9))


def arm_step(ccfg: ControlConfig, m: mjx.Model, d: mjx.Data, idx: scene.Index, arm: int,
             pos_t: jax.Array, rot_t: jax.Array, q_ref: jax.Array, dt: float) -> jax.Array:
    """One substep of differential IK for one arm: new joint reference (6,)."""
    site = idx.tcp_site[arm]
    p, r = d.site_xpos[site], d.site_xmat[site].reshape(3, 3)
    jacp, jacr = mjx.jac(m, d, p, idx.tcp_body[arm])  # (nv, 3) each
    dofs = jnp.array(idx.arm_dof[arm])
    jac = jnp.concatenate([jacp[dofs].T, jacr[dofs].T], axis=0)  # (6, 6)
    v = clip_norm(ccfg.kp_lin * (pos_t - p), ccfg.v_max)
    w = clip_norm(ccfg.kp_rot * rotation_error(r, rot_t), ccfg.w_max)
    twist = jnp.concatenate([v, w])
    jjt = jac @ jac.T + ccfg.dls_lambda**2 * jnp.eye(6)
    qd = jac.T @ jnp.linalg.solve(jjt, twist)
    qd = qd * jnp.minimum(1.0, ccfg.qd_max / jnp.maximum(jnp.max(jnp.abs(qd)), 1e-9))
    q = d.qpos[jnp.array(idx.arm_qpos[arm])]
    q_new = jnp.clip(q_ref + qd * dt, q - ccfg.ref_slack, q + ccfg.ref_slack)
    lo, hi = m.jnt_range[jnp.array(idx.arm_jnt[arm])].T
    return jnp.clip(q_new, lo, hi)


def finger_step(ccfg: ControlConfig, finger_ref: jax.Array, grip: jax.Array, dt: float) -> jax.Array:
    """Move the finger reference (2,) towards the opening for grip in [0, 1], speed-limited."""
    goal = (1.0 - jnp.clip(grip, 0.0, 1.0)) * scene.FINGER_OPEN
    step = ccfg.grip_speed * dt
    return finger_ref + jnp.clip(goal - finger_ref, -step, step)


def ctrl_vector(q_ref: jax.Array, finger_ref: jax.Array) -> jax.Array:
    """Actuator order of the XML: r joints (6), r fingers (2), l joints (6), l fingers (2)."""
    f = jnp.repeat(finger_ref[:, None], 2, axis=1)  # (2, 2)
    return jnp.concatenate([q_ref, f], axis=1).reshape(16)


WORKSPACE = ((-0.6, -0.4, 0.0), (0.6, 0.3, 0.4))  # (low, high) corners of the box random targets are drawn from (m)


def random_action(key: jax.Array) -> jax.Array:
    """A random in-range action (26,): positions in WORKSPACE, uniform-ish rotations, grips in [0, 1]."""
    kp, kr, kg = jax.random.split(key, 3)
    pos = jax.random.uniform(kp, (2, 3), minval=jnp.array(WORKSPACE[0]), maxval=jnp.array(WORKSPACE[1]))
    rot = jax.vmap(project_so3)(jax.random.normal(kr, (2, 3, 3)))
    return join_pose(pos, rot, jax.random.uniform(kg, (2,)))

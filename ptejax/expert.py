"""Scripted demonstrator: a timed pick-and-place plan made at reset, executed open loop.

Like ACT's scripted policies, the plan is built once from the true block poses: a
fixed-length list of segments, each moving the active arm(s) to a goal (x, y, z,
yaw, grip) in a time set by a careful teleoperator's speed; the action interpolates
the goals with a minimum-jerk profile. A block whose box is out of its arm's reach
is handed over through the table: the first arm sets it down at a handover spot in
front of the robot, the other arm picks it up from there. Everything is JAX, so
`jax.vmap(plan)` plans a batch of episodes.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ptejax import control, env, scene

GOAL = 5  # per arm: x, y, z, yaw, grip
HANDOVER = (0.0, -0.19)  # handover spot on the table (reachable by both arms, clear of the block slots)
Z_ABOVE, Z_GRASP, Z_CARRY, Z_RELEASE = 0.12, 0.006, 0.15, 0.085
SEGS_PER_BLOCK = 16


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Demonstrator speed: a careful teleoperator, well below the robot's limits."""

    speed: float = 0.16  # mean TCP speed over a segment (m/s); peak is 1.875x (minimum jerk)
    yaw_speed: float = 0.9  # rad/s
    grip_time: float = 0.45  # s to close or open the gripper
    dwell: float = 0.12  # s pause at each waypoint
    speed_jitter: float = 0.15  # per-episode speed factor in [1 - j, 1 + j]
    pos_noise: float = 0.003  # m, per-waypoint noise on goals (not on grasp points)

    @staticmethod
    def for_task(task: str) -> "ExpertConfig":
        """Default demonstrator per task: one block ~7 s (Table 1, f = 0); four blocks ~34 s."""
        return ExpertConfig() if task == "single" else ExpertConfig(speed=0.26, dwell=0.08, grip_time=0.35)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["t_end", "goals"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class Plan:
    """Segment end times (S,) and the goal table (S + 1, 2, GOAL): row 0 is the start pose."""

    t_end: jax.Array
    goals: jax.Array


def _home_goal(sys: env.Sys, arm: int) -> jax.Array:
    """Rest pose of an arm as a goal row."""
    bx = scene.ARM_BASE["rl"[arm]][0]
    return jnp.array([bx, -0.12, sys.cfg.home_height, 0.0, 0.0])


def wrap_yaw(yaw: jax.Array) -> jax.Array:
    """Grasp yaw equivalent to a block yaw (a brick is symmetric under a half turn), in [-pi/2, pi/2)."""
    return jnp.mod(yaw + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _block_segments(sys: env.Sys, xy, yaw, color, swapped):
    """Segments for one block: (active (S, 2), goal (S, GOAL), dwell (S,), enabled (S,))."""
    a = (xy[0] < 0).astype(jnp.int32)  # picking arm: the one on the block's side
    b = env.box_side(color, swapped)  # the arm whose box takes the block
    hand = a != b
    box = jnp.array([env.side_sign(b) * scene.BOX_X, 0.0])
    hxy = jnp.array(HANDOVER)
    drop_xy = jnp.where(hand, hxy, box)
    drop_z = jnp.where(hand, Z_GRASP + 0.002, Z_RELEASE)
    g = lambda p, z, yw, grip: jnp.array([p[0], p[1], z, yw, grip])
    psi = wrap_yaw(yaw)
    seg = [  # (arm, goal, dwell, enabled)
        (a, g(xy, Z_ABOVE, psi, 0.0), 1.0, True),
        (a, g(xy, Z_GRASP, psi, 0.0), 1.0, True),
        (a, g(xy, Z_GRASP, psi, 1.0), 1.5, True),
        (a, g(xy, Z_CARRY, psi, 1.0), 0.5, True),
        (a, g(drop_xy, Z_CARRY, 0.0, 1.0), 1.0, True),
        (a, g(drop_xy, drop_z, 0.0, 1.0), 1.0, True),
        (a, g(drop_xy, drop_z, 0.0, 0.0), 1.5, True),
        (a, g(drop_xy, Z_CARRY + 0.01, 0.0, 0.0), 0.5, True),
        # handover only: arm a clears the spot, arm b picks the block up from it
        (a, _home_goal(sys, 0) * (1 - a) + _home_goal(sys, 1) * a, 0.5, hand),
        (b, g(hxy, Z_ABOVE, 0.0, 0.0), 1.0, hand),
        (b, g(hxy, Z_GRASP, 0.0, 0.0), 1.0, hand),
        (b, g(hxy, Z_GRASP, 0.0, 1.0), 1.5, hand),
        (b, g(hxy, Z_CARRY, 0.0, 1.0), 0.5, hand),
        (b, g(box, Z_CARRY, 0.0, 1.0), 1.0, hand),
        (b, g(box, Z_RELEASE, 0.0, 1.0), 1.0, hand),
        (b, g(box, Z_RELEASE, 0.0, 0.0), 1.5, hand),
    ]
    arm = jnp.stack([s[0] for s in seg])
    active = jnp.stack([arm == 0, arm == 1], axis=1)  # (S, 2)
    goal = jnp.stack([s[1] for s in seg])
    dwell = jnp.array([s[2] for s in seg])
    enabled = jnp.stack([jnp.asarray(s[3]) for s in seg])
    return active, goal, dwell, enabled


def _segment_time(ecfg: ExpertConfig, speed: jax.Array, prev: jax.Array, goal: jax.Array) -> jax.Array:
    """Duration of a move from prev to goal (GOAL,) at the demonstrator's speed."""
    dist = jnp.linalg.norm(goal[:3] - prev[:3]) / speed
    turn = jnp.abs(goal[3] - prev[3]) / ecfg.yaw_speed
    grip = jnp.abs(goal[4] - prev[4]) * ecfg.grip_time
    return jnp.maximum(jnp.maximum(dist, turn), grip)


def plan(sys: env.Sys, state: env.State, key: jax.Array, ecfg: ExpertConfig = ExpertConfig()) -> Plan:
    """Plan the whole episode from the reset state (true block poses)."""
    if key is None:
        raise ValueError("expert.plan needs a PRNG key (speed and waypoint noise)")
    ks, kn = jax.random.split(key)
    speed = ecfg.speed * jax.random.uniform(ks, minval=1 - ecfg.speed_jitter, maxval=1 + ecfg.speed_jitter)
    pos, yaw = env.block_poses(sys, state.data)
    parts = [_block_segments(sys, pos[i, :2], yaw[i], state.block_color[i], state.swapped)
             for i in range(sys.cfg.n_blocks)]
    active = jnp.concatenate([p[0] for p in parts] + [jnp.ones((1, 2), bool)])  # final: both home
    goal1 = jnp.concatenate([p[1] for p in parts] + [jnp.zeros((1, GOAL))])
    dwell = jnp.concatenate([p[2] for p in parts] + [jnp.ones(1)]) * ecfg.dwell
    enabled = jnp.concatenate([p[3] for p in parts] + [jnp.ones(1, bool)])
    noise = ecfg.pos_noise * jax.random.normal(kn, (goal1.shape[0], 2)) * (goal1[:, 2:3] > 0.05)
    goal1 = goal1.at[:, :2].add(noise)
    home = jnp.stack([_home_goal(sys, 0), _home_goal(sys, 1)])  # (2, GOAL)

    def body(prev, seg):
        act, g, dw, en = seg
        last = jnp.all(act)  # the final segment sends both arms home
        goal = jnp.where(last, home, jnp.where(act[:, None], g[None], prev))  # (2, GOAL)
        goal = jnp.where(en, goal, prev)
        dur = jnp.max(jax.vmap(lambda p, q: _segment_time(ecfg, speed, p, q))(prev, goal)) + dw
        return goal, (goal, jnp.where(en, dur, 0.0))

    _, (goals, durs) = jax.lax.scan(body, home, (active, goal1, dwell, enabled))
    return Plan(t_end=jnp.cumsum(durs), goals=jnp.concatenate([home[None], goals]))


def _min_jerk(s: jax.Array) -> jax.Array:
    """Minimum-jerk position profile on [0, 1]."""
    s = jnp.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


def goal_to_pose(goals: jax.Array) -> jax.Array:
    """(2, GOAL) rows of (x, y, z, yaw, grip) -> (26,) action, gripper pointing down."""
    c, s = jnp.cos(goals[:, 3]), jnp.sin(goals[:, 3])
    z, o = jnp.zeros_like(c), jnp.ones_like(c)
    # columns i = (c, s, 0), j = (s, -c, 0), k = (0, 0, -1)
    rot = jnp.stack([jnp.stack([c, s, z], -1), jnp.stack([s, -c, z], -1), jnp.stack([z, z, -o], -1)], -1)
    return control.join_pose(goals[:, :3], rot, goals[:, 4])


def act(sys: env.Sys, p: Plan, state: env.State) -> jax.Array:
    """The demonstrator's action (26,) at the state's time (its next control step)."""
    t = (state.t + 1) * sys.cfg.ctrl_dt
    k = jnp.searchsorted(p.t_end, t, side="right")  # segment in progress
    k = jnp.minimum(k, p.t_end.shape[0] - 1)
    t0 = jnp.where(k > 0, p.t_end[k - 1], 0.0)
    dur = p.t_end[k] - t0
    s = _min_jerk(jnp.where(dur > 0, (t - t0) / jnp.maximum(dur, 1e-6), 1.0))
    g = p.goals[k] + s * (p.goals[k + 1] - p.goals[k])
    return goal_to_pose(g)


def duration(p: Plan) -> jax.Array:
    """Planned length of the episode (s)."""
    return p.t_end[-1]

"""Scripted demonstrator: a timed pick-and-place plan made at reset, executed open loop.

Like ACT's scripted policies, the plan is built once from the true block poses: a
fixed-length list of segments, each moving the active arm(s) to a goal (x, y, z,
yaw, grip) in a time set by a careful teleoperator's speed; the action interpolates
the goals with a minimum-jerk profile. A block whose box is out of its arm's reach
is handed over through the table: the first arm sets it down at a handover spot in
front of the robot and leaves for its rest pose while the other arm comes over the
spot, then picks it up from there. Blocks go one at a time, in index order.

Why the plan looks the way it does (each was a failure of an earlier version): a
block is set down 3 mm above its support and let go there, never dropped (a drop
from the box rim bounced blocks out of the box or off the table); two blocks
sharing a box stand side by side (`box_spots`), never stacked (a block dropped on
another one was thrown out); after letting go the gripper rises straight up before
moving on (the open fingers would sweep the block along); the last Z_NEAR above a
grasp or a placement is flown slowly. Everything is JAX, so `jax.vmap(plan)` plans
a batch of episodes.
"""
from __future__ import annotations

import dataclasses
import functools

import jax
import jax.numpy as jnp

from ptejax import control, env, scene

GOAL = 5  # per arm: x, y, z, yaw, grip
HANDOVER = (0.0, -0.19)  # handover spot on the table (reachable by both arms, clear of the block slots)
Z_ABOVE, Z_GRASP, Z_CARRY = 0.12, 0.006, 0.15  # TCP heights (m); the TCP is at the finger tips
Z_PLACE = Z_GRASP + 0.003  # set a block down 3 mm above its support, then open: a drop makes it bounce
Z_NEAR = 0.035  # the last few cm above a grasp or a placement are flown at slow_speed
BOX_SLOT = 0.04  # two blocks sharing a box stand side by side at +-BOX_SLOT (x), never stacked


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Demonstrator speed: a careful teleoperator, well below the robot's limits."""

    speed: float = 0.16  # mean TCP speed over a segment (m/s); peak is 1.875x (minimum jerk)
    slow_speed: float = 0.12  # mean TCP speed over the last Z_NEAR above a grasp or a placement (m/s)
    yaw_speed: float = 0.9  # rad/s
    grip_time: float = 0.45  # s to close or open the gripper
    dwell: float = 0.12  # s pause at each waypoint
    grasp_pause: float = 0.0  # extra s at the grasp point before the fingers close (grasp-timing studies)
    speed_jitter: float = 0.15  # per-episode speed factor in [1 - j, 1 + j]
    pos_noise: float = 0.003  # m, per-waypoint noise on goals (not on grasp points)

    @staticmethod
    def for_task(task: str) -> "ExpertConfig":
        """Default demonstrator per task: one block ~7 s (Table 1, f = 0); four blocks ~34 s."""
        if task == "single":
            return ExpertConfig()
        return ExpertConfig(speed=0.3, slow_speed=0.15, yaw_speed=1.5, dwell=0.08, grip_time=0.35)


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


def _goal(xy, z, yaw, grip) -> jax.Array:
    """One goal row (GOAL,)."""
    return jnp.array([xy[0], xy[1], z, yaw, grip])


def _seg(arm, goal, dwell: float, en, slow: bool = False, pause: bool = False) -> tuple:
    """A segment of one arm (arm may be traced): (goals (2, GOAL), active (2,), dwell, enabled, slow, pause)."""
    return jnp.stack([goal, goal]), jnp.stack([arm == 0, arm == 1]), dwell, en, slow, pause


def _pick(arm, xy, yaw, en) -> list:
    """Segments that pick a block resting at xy with grasp yaw, and lift it to the carry height."""
    return [_seg(arm, _goal(xy, Z_ABOVE, yaw, 0.0), 1.0, en),
            _seg(arm, _goal(xy, Z_NEAR, yaw, 0.0), 0.0, en),
            _seg(arm, _goal(xy, Z_GRASP, yaw, 0.0), 1.0, en, slow=True, pause=True),
            _seg(arm, _goal(xy, Z_GRASP, yaw, 1.0), 1.5, en),
            _seg(arm, _goal(xy, Z_NEAR, yaw, 1.0), 0.0, en, slow=True),
            _seg(arm, _goal(xy, Z_CARRY, yaw, 1.0), 0.5, en)]


def _place(arm, xy, en) -> list:
    """Segments that set the held block down at xy (yaw 0), let go and rise straight up."""
    return [_seg(arm, _goal(xy, Z_CARRY, 0.0, 1.0), 1.0, en),
            _seg(arm, _goal(xy, Z_NEAR, 0.0, 1.0), 0.0, en),
            _seg(arm, _goal(xy, Z_PLACE, 0.0, 1.0), 1.0, en, slow=True),
            _seg(arm, _goal(xy, Z_PLACE, 0.0, 0.0), 1.5, en),
            _seg(arm, _goal(xy, Z_CARRY + 0.01, 0.0, 0.0), 0.5, en)]


def _swap(sys: env.Sys, a, hxy, en) -> tuple:
    """Arm a leaves the handover spot for its rest pose while the other arm comes above the spot."""
    home = jnp.where(a == 0, _home_goal(sys, 0), _home_goal(sys, 1))
    above = _goal(hxy, Z_ABOVE, 0.0, 0.0)
    goals = jnp.where(a == 0, jnp.stack([home, above]), jnp.stack([above, home]))
    return goals, jnp.ones(2, bool), 1.0, en, False, False


def box_spots(color: jax.Array, swapped: jax.Array) -> jax.Array:
    """Where each block (N,) is set down in its box, (N, 2): side by side when a box takes two."""
    side = env.box_side(color, swapped)  # (N,)
    same = side[:, None] == side[None, :]  # (N, N)
    slot = jnp.sum(jnp.tril(same, -1), axis=1)  # earlier blocks bound for the same box
    count = jnp.sum(same, axis=1)
    sign = env.side_sign(side)
    # the first block goes to the outer slot, the second to the inner one
    dx = BOX_SLOT * (count - 1 - 2 * slot) / jnp.maximum(count - 1, 1)
    return jnp.stack([sign * (scene.BOX_X + dx), jnp.zeros_like(dx)], -1)


def _block_segments(sys: env.Sys, xy, yaw, color, swapped, spot) -> list:
    """Segments for one block; the handover ones are disabled when its own arm can reach its box."""
    a = (xy[0] < 0).astype(jnp.int32)  # picking arm: the one on the block's side
    b = env.box_side(color, swapped)  # the arm whose box takes the block
    hand = a != b
    hxy = jnp.array(HANDOVER)
    yes = jnp.array(True)
    # arm a puts the block in its box, or on the handover spot for arm b to take it from there
    return (_pick(a, xy, wrap_yaw(yaw), yes) + _place(a, jnp.where(hand, hxy, spot), yes)
            + [_swap(sys, a, hxy, hand)] + _pick(b, hxy, 0.0, hand)[1:] + _place(b, spot, hand))


def _segment_time(ecfg: ExpertConfig, speed: jax.Array, prev: jax.Array, goal: jax.Array) -> jax.Array:
    """Duration of a move from prev to goal (GOAL,) at a TCP speed (m/s)."""
    dist = jnp.linalg.norm(goal[:3] - prev[:3]) / speed
    turn = jnp.abs(goal[3] - prev[3]) / ecfg.yaw_speed
    grip = jnp.abs(goal[4] - prev[4]) * ecfg.grip_time
    return jnp.maximum(jnp.maximum(dist, turn), grip)


def _segment_table(sys: env.Sys, state: env.State) -> tuple:
    """Every block's segments in block order, then both arms home: (goals, active, dwell, enabled, slow, pause)."""
    pos, yaw = env.block_poses(sys, state.data)
    spots = box_spots(state.block_color, state.swapped)  # (N, 2)
    segs = [s for i in range(sys.cfg.n_blocks)
            for s in _block_segments(sys, pos[i, :2], yaw[i], state.block_color[i], state.swapped, spots[i])]
    home = jnp.stack([_home_goal(sys, 0), _home_goal(sys, 1)])
    segs.append((home, jnp.ones(2, bool), 1.0, jnp.array(True), False, False))
    goals, active, dwell, enabled, slow, pause = zip(*segs)
    return (jnp.stack(goals), jnp.stack(active), jnp.array(dwell), jnp.stack(enabled), jnp.array(slow),
            jnp.array(pause))


def plan(sys: env.Sys, state: env.State, key: jax.Array, ecfg: ExpertConfig = ExpertConfig()) -> Plan:
    """Plan the whole episode from the reset state (true block poses)."""
    if key is None:
        raise ValueError("expert.plan needs a PRNG key (speed and waypoint noise)")
    ks, kn = jax.random.split(key)
    factor = jax.random.uniform(ks, minval=1 - ecfg.speed_jitter, maxval=1 + ecfg.speed_jitter)
    goals, active, dwell, enabled, slow, pause = _segment_table(sys, state)  # goals (S, 2, GOAL)
    noise = ecfg.pos_noise * jax.random.normal(kn, goals.shape[:2] + (2,)) * (goals[..., 2:3] > 0.05)
    goals = goals.at[..., :2].add(noise)
    speed = factor * jnp.where(slow, ecfg.slow_speed, ecfg.speed)  # (S,)
    wait = dwell * ecfg.dwell + pause * ecfg.grasp_pause  # (S,) s after each segment's move
    home = jnp.stack([_home_goal(sys, 0), _home_goal(sys, 1)])  # (2, GOAL)

    def body(prev, seg):
        g, act, w, en, v = seg
        goal = jnp.where(en & act[:, None], g, prev)  # (2, GOAL): an idle arm holds its last goal
        dur = jnp.max(jax.vmap(lambda p, q: _segment_time(ecfg, v, p, q))(prev, goal)) + w
        return goal, (goal, jnp.where(en, dur, 0.0))

    _, (rows, durs) = jax.lax.scan(body, home, (goals, active, wait, enabled, speed))
    return Plan(t_end=jnp.cumsum(durs), goals=jnp.concatenate([home[None], rows]))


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

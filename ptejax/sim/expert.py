"""Scripted demonstrator: a timed pick-and-place plan made at reset, executed open loop.

Like ACT's scripted policies, the plan is built once from the true block poses: a
fixed-length list of segments, each moving the active arm(s) to a goal (x, y, z,
yaw, grip) in a time set by a careful teleoperator's speed; the action interpolates
the goals with a minimum-jerk profile. A block whose box is out of its arm's reach
is handed over through the table: the first arm sets it down at a handover spot in
front of the robot and leaves for its rest pose while the other arm comes over the
spot, then picks it up from there. Blocks go one at a time, in index order (for four blocks the env
numbers them in a visual order, starts.BLOCK_ORDERS, so the order is in the images).

Why the plan looks the way it does (each was a failure of an earlier version): a
block is set down 3 mm above its support and let go there, never dropped (a drop
from the box rim bounced blocks out of the box or off the table); two blocks
sharing a box stand side by side (`box_spots`), never stacked (a block dropped on
another one was thrown out); after letting go the gripper rises straight up before
moving on (the open fingers would sweep the block along); the last Z_NEAR above a
grasp or a placement is flown slowly. Everything is JAX, so `jax.vmap(plan)` plans
a batch of episodes.

By default the demonstrator is teleoperator-like: it dwells, for a random time, at every grasp
before closing and at every placement before opening (ExpertConfig explains the choice);
`ExpertConfig.classic()` is the earlier one that did not. With `dart_pos` / `dart_rot` the
rollout executes the plan's action plus smooth noise (`dart_noise`, `perturb`) and records the
clean action (ptejax.closedloop.rollout.expert_episode).
"""
from __future__ import annotations

import argparse
import dataclasses
import functools
import math

import jax
import jax.numpy as jnp

from ptejax.util import cli
from ptejax.sim import control, env, judge, scene, tasks

GOAL = 5  # per arm: x, y, z, yaw, grip
HANDOVER = (0.0, -0.19)  # handover spot on the table (reachable by both arms, clear of the block slots)
Z_ABOVE, Z_GRASP, Z_CARRY = 0.12, 0.006, 0.15  # TCP heights (m); the TCP is at the finger tips
Z_PLACE = Z_GRASP + 0.003  # set a block down 3 mm above its support, then open: a drop makes it bounce
Z_NEAR = 0.035  # the last few cm above a grasp or a placement are flown at slow_speed
BOX_SLOT = 0.04  # two blocks sharing a box stand side by side at +-BOX_SLOT (x), never stacked
GRASP, RELEASE = 1, 2  # segments that end at a grasp point (fingers close next) or a placement (they open next)
DEMONSTRATORS = tasks.DEMONSTRATORS  # teleop, classic
NO_DWELLS = dict(grasp_dwell=0.0, release_dwell=0.0, dwell_sigma=0.0)  # the classic demonstrator's


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Demonstrator timing and noise; the defaults are the teleoperator-like single-block demonstrator.

    Dwells. A person teleoperating slows for the last few cm (slow_speed, as before) and then holds
    still before closing the gripper and before opening it: they look, see the fingers straddle the
    block (or the block touch the floor), then act. Each such dwell is drawn independently, from the
    plan key, from a lognormal with median grasp_dwell / release_dwell and log-std dwell_sigma,
    truncated at +-2 log-std: human pause and reaction times are positive and right-skewed, and the
    lognormal is their usual model. A median of 0.35 s with log-std 0.35 (mean 0.37 s, 90 % within
    0.2-0.6 s, never outside 0.17-0.71 s) is a visual check plus a decision, the middle of the
    0.3-0.5 s a careful operator takes. Time budget: the paper's teleoperator sorted four blocks in
    34 s on average and our classic demonstrator already takes 33.9 s, and its one block 7.2 s
    against ACT's 7.27 s at f = 0 (which moves at its demonstrator's pace), so the dwells (+0.74 s
    per block, twice that with a handover) are paid for by faster moves between contacts (`speed`
    0.16 -> 0.195 m/s for one block, 0.3 -> 0.38 for four): over 256 random resets the plans' last
    release comes at 7.42 s and 33.79 s on average, the classic plans' at 7.43 s and 33.79 s. The
    mean task time stays the paper's; what changes is where it is spent, at the grasps and
    releases, where PTE's grasp timing is decided (README, "Grasp timing").

    DART noise (dart_pos m, dart_rot rad; off by default). The rollout executes the plan's pose plus
    an Ornstein-Uhlenbeck drift (stationary std dart_pos per axis of each TCP position, dart_rot per
    axis of its orientation, correlation time dart_tau: a smooth wander, like a hand's, not white
    jitter; the grippers are not perturbed) and records the clean pose, which, being a pose target,
    is the action that brings the perturbed arm back to the plan. Off by default because the
    paper's demonstrations had none and whether it helps here is an experiment, like grasp_pause.
    """

    speed: float = 0.195  # mean TCP speed over a segment (m/s); peak is 1.875x (minimum jerk)
    slow_speed: float = 0.12  # mean TCP speed over the last Z_NEAR above a grasp or a placement (m/s)
    yaw_speed: float = 0.9  # rad/s
    grip_time: float = 0.45  # s to close or open the gripper
    dwell: float = 0.12  # s pause at each waypoint
    grasp_pause: float = 0.0  # fixed extra s at the grasp point before the fingers close (grasp-timing studies)
    speed_jitter: float = 0.15  # per-episode speed factor in [1 - j, 1 + j]
    pos_noise: float = 0.003  # m, per-waypoint noise on goals (not on grasp points)
    grasp_dwell: float = 0.35  # median s held still at a grasp point before closing (0: none)
    release_dwell: float = 0.35  # median s held still at a placement before opening (0: none)
    dwell_sigma: float = 0.35  # log-std of those dwells (0: always the median)
    dart_pos: float = 0.0  # m, stationary std of the executed TCP position noise per axis (0: none)
    dart_rot: float = 0.0  # rad, stationary std of the executed TCP orientation noise per axis (0: none)
    dart_tau: float = 0.5  # s, correlation time of that noise

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            positive = f.name in ("speed", "slow_speed", "yaw_speed", "grip_time", "dart_tau")
            if not (isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    and (v > 0 if positive else v >= 0)):
                raise ValueError(f"ExpertConfig.{f.name}={v!r}: allowed a finite float {'> 0' if positive else '>= 0'}")
        if self.speed_jitter >= 1:
            raise ValueError(f"ExpertConfig.speed_jitter={self.speed_jitter}: allowed [0, 1)")

    @property
    def dart(self) -> bool:
        """Whether the executed actions are perturbed."""
        return self.dart_pos > 0 or self.dart_rot > 0

    @staticmethod
    def classic(task: str = "single") -> "ExpertConfig":
        """The earlier demonstrator, no dwells: one block 7.2 s (Table 1, f = 0: 7.27 s); four blocks 33.9 s (34 s)."""
        return ExpertConfig(**{**task_fields(task, "classic"), **NO_DWELLS})

    @staticmethod
    def for_task(task: str, demonstrator: str = "teleop", **overrides) -> "ExpertConfig":
        """The demonstrator per task (its Task.expert), teleoperator-like or classic (same mean task times), with
        field overrides."""
        if demonstrator not in DEMONSTRATORS:
            raise ValueError(f"demonstrator={demonstrator!r}: allowed {DEMONSTRATORS}")
        base = ExpertConfig.classic(task) if demonstrator == "classic" else ExpertConfig(**task_fields(task, "teleop"))
        return dataclasses.replace(base, **overrides)


def task_fields(task: str, demonstrator: str) -> dict:
    """The ExpertConfig fields a task sets for a demonstrator (its Task.expert), checked to be fields."""
    fields = dict(tasks.get(task).expert.get(demonstrator, {}))
    known = [f.name for f in dataclasses.fields(ExpertConfig)]
    if not set(fields) <= set(known):
        raise ValueError(f"task {task!r} expert[{demonstrator!r}] fields {sorted(set(fields) - set(known))}: "
                         f"allowed ExpertConfig's {known}")
    return fields


FLAGS = (("speed", "m/s", "mean TCP speed of the moves between contacts"),
         ("grasp_pause", "s", "fixed extra wait at the grasp point before closing"),
         ("grasp_dwell", "s", "median dwell before closing (0: none)"),
         ("release_dwell", "s", "median dwell before opening (0: none)"),
         ("dwell_sigma", "", "log-std of the dwells (0: the median every time)"),
         ("dart_pos", "m", "DART noise: std of the executed TCP position per axis"),
         ("dart_rot", "rad", "DART noise: std of the executed TCP orientation per axis"),
         ("dart_tau", "s", "DART noise: correlation time"))  # ExpertConfig fields with a command-line flag


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The demonstrator's command-line flags (collect_demos.py, eval_expert.py): --demonstrator and FLAGS."""
    g = parser.add_argument_group("demonstrator")
    g.add_argument("--demonstrator", default="teleop", choices=DEMONSTRATORS,
                   help="teleop: random dwells at grasps and releases (default); classic: the earlier one, none")
    for name, unit, what in FLAGS:
        g.add_argument("--" + name.replace("_", "-"), type=cli.positive() if name in ("speed", "dart_tau") else cli.nonneg(), default=None,
                       help=f"{what} ({unit + ', ' if unit else ''}default: the demonstrator's)")


def from_arguments(task: str, args: argparse.Namespace) -> ExpertConfig:
    """The ExpertConfig that add_arguments' flags ask for (ValueError on bad values)."""
    given = {name: getattr(args, name) for name, _, _ in FLAGS if getattr(args, name) is not None}
    return ExpertConfig.for_task(task, args.demonstrator, **given)


@functools.partial(jax.tree_util.register_dataclass, data_fields=["t_end", "goals"], meta_fields=[])
@dataclasses.dataclass(frozen=True)
class Plan:
    """Segment end times (S,) and the goal table (S + 1, 2, GOAL): row 0 is the start pose."""

    t_end: jax.Array
    goals: jax.Array


def _home_goal(world: env.World, arm: int) -> jax.Array:
    """Rest pose of an arm as a goal row."""
    bx = scene.ARM_BASE["rl"[arm]][0]
    return jnp.array([bx, -0.12, world.cfg.home_height, 0.0, 0.0])


def wrap_yaw(yaw: jax.Array) -> jax.Array:
    """Grasp yaw equivalent to a block yaw (a brick is symmetric under a half turn), in [-pi/2, pi/2)."""
    return jnp.mod(yaw + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _goal(xy, z, yaw, grip) -> jax.Array:
    """One goal row (GOAL,)."""
    return jnp.array([xy[0], xy[1], z, yaw, grip])


def _seg(arm, goal, dwell: float, en, slow: bool = False, hold: int = 0) -> tuple:
    """A segment of one arm (arm may be traced): (goals (2, GOAL), active (2,), dwell, enabled, slow, hold).

    hold: GRASP or RELEASE for the segment that arrives where the fingers close or open next, else 0.
    """
    return jnp.stack([goal, goal]), jnp.stack([arm == 0, arm == 1]), dwell, en, slow, hold


def _pick(arm, xy, yaw, en) -> list:
    """Segments that pick a block resting at xy with grasp yaw, and lift it to the carry height."""
    return [_seg(arm, _goal(xy, Z_ABOVE, yaw, 0.0), 1.0, en),
            _seg(arm, _goal(xy, Z_NEAR, yaw, 0.0), 0.0, en),
            _seg(arm, _goal(xy, Z_GRASP, yaw, 0.0), 1.0, en, slow=True, hold=GRASP),
            _seg(arm, _goal(xy, Z_GRASP, yaw, 1.0), 1.5, en),
            _seg(arm, _goal(xy, Z_NEAR, yaw, 1.0), 0.0, en, slow=True),
            _seg(arm, _goal(xy, Z_CARRY, yaw, 1.0), 0.5, en)]


def _place(arm, xy, en) -> list:
    """Segments that set the held block down at xy (yaw 0), let go and rise straight up."""
    return [_seg(arm, _goal(xy, Z_CARRY, 0.0, 1.0), 1.0, en),
            _seg(arm, _goal(xy, Z_NEAR, 0.0, 1.0), 0.0, en),
            _seg(arm, _goal(xy, Z_PLACE, 0.0, 1.0), 1.0, en, slow=True, hold=RELEASE),
            _seg(arm, _goal(xy, Z_PLACE, 0.0, 0.0), 1.5, en),
            _seg(arm, _goal(xy, Z_CARRY + 0.01, 0.0, 0.0), 0.5, en)]


def _swap(world: env.World, a, hxy, en) -> tuple:
    """Arm a leaves the handover spot for its rest pose while the other arm comes above the spot."""
    home = jnp.where(a == 0, _home_goal(world, 0), _home_goal(world, 1))
    above = _goal(hxy, Z_ABOVE, 0.0, 0.0)
    goals = jnp.where(a == 0, jnp.stack([home, above]), jnp.stack([above, home]))
    return goals, jnp.ones(2, bool), 1.0, en, False, 0


def box_spots(color: jax.Array, swapped: jax.Array) -> jax.Array:
    """Where each block (N,) is set down in its box, (N, 2): side by side when a box takes two."""
    side = tasks.box_side(color, swapped)  # (N,)
    same = side[:, None] == side[None, :]  # (N, N)
    slot = jnp.sum(jnp.tril(same, -1), axis=1)  # earlier blocks bound for the same box
    count = jnp.sum(same, axis=1)
    sign = tasks.side_sign(side)
    # the first block goes to the outer slot, the second to the inner one
    dx = BOX_SLOT * (count - 1 - 2 * slot) / jnp.maximum(count - 1, 1)
    return jnp.stack([sign * (scene.BOX_X + dx), jnp.zeros_like(dx)], -1)


def _block_segments(world: env.World, xy, yaw, color, swapped, spot) -> list:
    """Segments for one block; the handover ones are disabled when its own arm can reach its box."""
    a = (xy[0] < 0).astype(jnp.int32)  # picking arm: the one on the block's side
    b = tasks.box_side(color, swapped)  # the arm whose box takes the block
    hand = a != b
    hxy = jnp.array(HANDOVER)
    yes = jnp.array(True)
    # arm a puts the block in its box, or on the handover spot for arm b to take it from there
    return (_pick(a, xy, wrap_yaw(yaw), yes) + _place(a, jnp.where(hand, hxy, spot), yes)
            + [_swap(world, a, hxy, hand)] + _pick(b, hxy, 0.0, hand)[1:] + _place(b, spot, hand))


def _segment_time(ecfg: ExpertConfig, speed: jax.Array, prev: jax.Array, goal: jax.Array) -> jax.Array:
    """Duration of a move from prev to goal (GOAL,) at a TCP speed (m/s)."""
    dist = jnp.linalg.norm(goal[:3] - prev[:3]) / speed
    turn = jnp.abs(goal[3] - prev[3]) / ecfg.yaw_speed
    grip = jnp.abs(goal[4] - prev[4]) * ecfg.grip_time
    return jnp.maximum(jnp.maximum(dist, turn), grip)


def _segment_table(world: env.World, state: env.State) -> tuple:
    """Every block's segments in block order, then both arms home: (goals, active, dwell, enabled, slow, hold)."""
    pos, yaw = judge.block_poses(world, state.data)
    spots = box_spots(state.block_color, state.swapped)  # (N, 2)
    segs = [s for i in range(world.cfg.n_blocks)
            for s in _block_segments(world, pos[i, :2], yaw[i], state.block_color[i], state.swapped, spots[i])]
    home = jnp.stack([_home_goal(world, 0), _home_goal(world, 1)])
    segs.append((home, jnp.ones(2, bool), 1.0, jnp.array(True), False, 0))
    goals, active, dwell, enabled, slow, hold = zip(*segs)
    return (jnp.stack(goals), jnp.stack(active), jnp.array(dwell), jnp.stack(enabled), jnp.array(slow),
            jnp.array(hold))


def plan_keys(key: jax.Array) -> dict:
    """The plan key's streams: speed factor and waypoint noise (split, as the classic demonstrator drew
    them), dwells and DART noise (folded in, so that adding them changed neither)."""
    ks, kn = jax.random.split(key)
    return {"speed": ks, "waypoints": kn, "dwell": jax.random.fold_in(key, 1), "dart": jax.random.fold_in(key, 2)}


def dwells(ecfg: ExpertConfig, key: jax.Array, hold: jax.Array) -> jax.Array:
    """Per segment (hold (S,)): the teleoperator's dwell (s) after it, lognormal, truncated at +-2 log-std."""
    z = jnp.clip(jax.random.normal(key, hold.shape), -2.0, 2.0)
    factor = jnp.exp(ecfg.dwell_sigma * z)  # (S,) median 1
    return ((hold == GRASP) * ecfg.grasp_dwell + (hold == RELEASE) * ecfg.release_dwell) * factor


def plan(world: env.World, state: env.State, key: jax.Array, ecfg: ExpertConfig = ExpertConfig()) -> Plan:
    """Plan the whole episode from the reset state (true block poses)."""
    if key is None:
        raise ValueError("expert.plan needs a PRNG key (speed, waypoint noise and dwells)")
    keys = plan_keys(key)
    factor = jax.random.uniform(keys["speed"], minval=1 - ecfg.speed_jitter, maxval=1 + ecfg.speed_jitter)
    goals, active, dwell, enabled, slow, hold = _segment_table(world, state)  # goals (S, 2, GOAL)
    noise = ecfg.pos_noise * jax.random.normal(keys["waypoints"], goals.shape[:2] + (2,)) * (goals[..., 2:3] > 0.05)
    goals = goals.at[..., :2].add(noise)
    speed = factor * jnp.where(slow, ecfg.slow_speed, ecfg.speed)  # (S,)
    # s after each segment's move; the classic demonstrator's dwells are exact zeros
    wait = dwell * ecfg.dwell + (hold == GRASP) * ecfg.grasp_pause + dwells(ecfg, keys["dwell"], hold)
    home = jnp.stack([_home_goal(world, 0), _home_goal(world, 1)])  # (2, GOAL)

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


def action(world: env.World, p: Plan, state: env.State) -> jax.Array:
    """The demonstrator's action (26,) at the state's time (its next control step)."""
    t = (state.t + 1) * world.cfg.ctrl_dt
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


def dart_noise(ecfg: ExpertConfig, key: jax.Array, steps: int, dt: float) -> jax.Array:
    """DART noise for an episode, (steps, 2, 6): per arm, TCP position (m) and rotation vector (rad) offsets.

    An Ornstein-Uhlenbeck process sampled every dt: stationary std dart_pos / dart_rot per axis,
    lag-1 correlation exp(-dt / dart_tau); it starts at 0 (the reset pose) and drifts in over ~dart_tau.
    """
    a = math.exp(-dt / ecfg.dart_tau)
    scale = jnp.array([ecfg.dart_pos] * 3 + [ecfg.dart_rot] * 3)  # (6,)
    eps = jax.random.normal(key, (steps, 2, 6)) * scale * math.sqrt(1.0 - a * a)

    def body(n, e):
        n = a * n + e
        return n, n
    return jax.lax.scan(body, jnp.zeros((2, 6)), eps)[1]


def rotvec_matrix(v: jax.Array) -> jax.Array:
    """Rotation matrix (3, 3) of a rotation vector (3,) (Rodrigues)."""
    angle = jnp.linalg.norm(v)
    k = v / jnp.maximum(angle, 1e-12)
    kx = jnp.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * kx + (1.0 - jnp.cos(angle)) * kx @ kx


def perturb(action: jax.Array, noise: jax.Array) -> jax.Array:
    """An action (26,) moved by DART noise (2, 6): positions shifted, orientations turned (world frame); grips kept."""
    pos, rot, grip = control.split_pose(action)
    turn = jax.vmap(rotvec_matrix)(noise[:, 3:])  # (2, 3, 3)
    return control.join_pose(pos + noise[:, :3], jnp.einsum("aij,ajk->aik", turn, rot), grip)

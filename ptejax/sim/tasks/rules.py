"""The block-sorting tasks' shared rules: pure functions of block poses and velocities and the grippers.

The env latches its outcome with them (judge.update_metrics) and the failure detectors
(ptejax.sim.metrics) read the same ones, so in-a-box, held, resting, off the table and placed are
defined once, with one set of thresholds (`Rules`, carried by EnvConfig.rules):

    held      a block centre within hold_dist of a TCP whose gripper is closed beyond hold_grip
    sorted    resting (centre below rest_z, linear speed below rest_speed: one instant suffices),
              not held, inside its colour's box; `wrong`: the same in the other box
    dropped   off the table: centre below fall_z, or beyond the table's edge by off_margin
    placed    set down, not dropped or knocked in: the last time a gripper held it, it was inside
              its box with its bottom at most place_height above the floor; it has not left the box
              since; it is not held; and it has been still (linear speed below still_speed AND
              angular speed below still_spin) for place_dwell_s since it was let go

An episode succeeds when every block is sorted at once and is placed when every block is placed
at once (`outcome`, a task's default success rule). Failures have names (`FAILURE`); `FAILURES` lists them
in index order for tables.
"""
from __future__ import annotations

import dataclasses
import enum
import math

import jax
import jax.numpy as jnp

from ptejax.sim import scene

YELLOW, BLUE = 0, 1


class FAILURE(enum.IntEnum):
    """Why an episode ended without success (env.State.failure); `none` until it failed."""

    none = 0
    dropped = 1
    wrong_box = 2
    timeout = 3
    sim_error = 4


FAILURES = tuple(f.name for f in FAILURE)  # table / CSV names, in index order


@dataclasses.dataclass(frozen=True)
class Rules:
    """Thresholds of the task's rules (static; EnvConfig.rules)."""

    hold_dist: float = 0.05  # a block centre this close to a TCP (m) ...
    hold_grip: float = 0.35  # ... with that gripper closed beyond this is held
    rest_z: float = 0.04  # a block centre below this (m) is down, on the table or a box floor ...
    rest_speed: float = 0.05  # ... and resting below this linear speed (m/s)
    fall_z: float = -0.03  # a block centre below this (m) fell off the table ...
    off_margin: float = 0.02  # ... as did one beyond the table's edge by this (m)
    place_height: float = 0.03  # placed: let go with its bottom at most this above the box floor (m) ...
    still_speed: float = 0.02  # ... then still: linear speed below this (m/s) ...
    still_spin: float = 0.3  # ... and angular speed below this (rad/s) ...
    place_dwell_s: float = 0.25  # ... for this long (s)

    def __post_init__(self):
        for f in dataclasses.fields(self):
            v = getattr(self, f.name)
            ok = isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
            if not ok or (f.name != "fall_z" and v <= 0) or (f.name == "fall_z" and v >= 0):
                allowed = "a finite float < 0" if f.name == "fall_z" else "a finite float > 0"
                raise ValueError(f"Rules.{f.name}={v!r}: allowed {allowed}")


def box_side(color: jax.Array, swapped: jax.Array) -> jax.Array:
    """Which box a colour goes to: 0 = right box (x > 0), 1 = left box."""
    return jnp.logical_xor(color == BLUE, swapped).astype(jnp.int32)


def side_sign(side: jax.Array) -> jax.Array:
    """World x sign of a side: +1 right, -1 left."""
    return 1.0 - 2.0 * side


def in_box(pos: jax.Array, margin: float = 0.0) -> jax.Array:
    """Per block centre (N, 3): over which box's floor (inner half width + margin), (N, 2) bool (right, left)."""
    half = scene.BOX_INNER_HALF + margin
    return jnp.stack([(jnp.abs(pos[:, 0] - s * scene.BOX_X) < half) & (jnp.abs(pos[:, 1]) < half)
                      for s in (1.0, -1.0)], axis=1)


def own_and_other(boxes: jax.Array, color: jax.Array, swapped: jax.Array) -> tuple[jax.Array, jax.Array]:
    """From in_box's (N, 2): whether each block is in its own colour's box, and in the other one, (N,) each."""
    side = box_side(color, swapped)
    own = jnp.where(side == 0, boxes[:, 0], boxes[:, 1])
    return own, jnp.where(side == 0, boxes[:, 1], boxes[:, 0])


def held_by(rules: Rules, pos: jax.Array, tcp: jax.Array, grip: jax.Array) -> jax.Array:
    """(N, 2) bool: block i (centres (N, 3)) is in the closed gripper of arm k (TCPs (2, 3), closures (2,))."""
    near = jnp.linalg.norm(pos[:, None, :] - tcp[None], axis=-1) < rules.hold_dist  # (N, 2)
    return near & (grip > rules.hold_grip)[None]


def off_table(rules: Rules, pos: jax.Array) -> jax.Array:
    """(N,) bool: the block fell off the table."""
    return ((pos[:, 2] < rules.fall_z) | (jnp.abs(pos[:, 0]) > scene.TABLE_HALF[0] + rules.off_margin)
            | (jnp.abs(pos[:, 1]) > scene.TABLE_HALF[1] + rules.off_margin))


def block_status(rules: Rules, pos: jax.Array, lin: jax.Array, held: jax.Array, color: jax.Array,
                 swapped: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Per block (centres (N, 3), linear velocities (N, 3), held (N,)): (sorted, wrong box, dropped)."""
    resting = (pos[:, 2] < rules.rest_z) & (jnp.linalg.norm(lin, axis=1) < rules.rest_speed)
    settled = resting & ~held
    own, other = own_and_other(in_box(pos), color, swapped)
    return settled & own, settled & other, off_table(rules, pos)


def outcome(sorted_: jax.Array, wrong: jax.Array, dropped: jax.Array, timeout: jax.Array,
            sim_error: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """This step's (success, done, failure) from the per-block status; failure is a FAILURE value."""
    success = jnp.all(sorted_)
    done = success | jnp.any(dropped) | jnp.all(sorted_ | wrong) | timeout | sim_error
    failure = jnp.where(success, FAILURE.none, jnp.where(
        sim_error, FAILURE.sim_error, jnp.where(jnp.any(dropped), FAILURE.dropped, jnp.where(
            jnp.any(wrong), FAILURE.wrong_box, FAILURE.timeout))))
    return success, done, jnp.where(done, failure, FAILURE.none).astype(jnp.int32)


def placement(rules: Rules, dt: float, release_ok: jax.Array, still: jax.Array, pos: jax.Array,
              lin: jax.Array, ang: jax.Array, half_z: jax.Array, held: jax.Array, color: jax.Array,
              swapped: jax.Array) -> tuple[jax.Array, jax.Array, jax.Array]:
    """One step of the placed rule: new (release_ok, still steps) and placed now, (N,) each.

    release_ok carries, while a block is held, whether letting go now would be a placement (in its
    box, bottom at most place_height above the floor, which is the table top); once let go, whether
    the last release was one and the block has stayed in its box. `still` counts the control steps
    (of dt s) since the block, not held, last moved.
    """
    own, _ = own_and_other(in_box(pos), color, swapped)
    low = pos[:, 2] - half_z <= rules.place_height
    release_ok = jnp.where(held, own & low, release_ok & own)
    calm = (jnp.linalg.norm(lin, axis=1) < rules.still_speed) & (jnp.linalg.norm(ang, axis=1) < rules.still_spin)
    still = jnp.where(calm & ~held, still + 1, 0).astype(jnp.int32)
    return release_ok, still, release_ok & ~held & (still * dt >= rules.place_dwell_s - 1e-6)

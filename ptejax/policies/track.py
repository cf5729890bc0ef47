"""Look once, then track by the arms: the blocks a perceive-then-act policy reads, from its estimator's first
reading and the arms' own pose.

The four-block estimator reads blocks at a reset (arms at home) to ~4 mm, but a block a gripper approaches to
60-90 mm and one it carries to 15-60 mm, and the state policy needs ~4 mm. A block moves only when a gripper
moves it, and a robot knows its grippers: where each TCP is and how far its fingers closed (obs["pose"]). So
each block is read where the estimator first saw it (its anchor) until a gripper closes on it (closure between
`grip_lo` and `grip_hi`: closed on something, not on nothing) within `radius` of the anchor; then it is read in
that gripper, at the grasp's offset from the TCP, turning with the TCP's yaw; when the fingers open (or close on
nothing: the block slipped), it is set down under the point where it was held, at its rest height, and read
there. The flags (box layout, lights) are read once too: an episode's condition does not change.

What it cannot see: a block pushed without being grasped stays read where it was.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.sim import control


@dataclasses.dataclass(frozen=True)
class TrackConfig:
    """When a gripper holds a block (static under jit)."""

    grip_lo: float = 0.3  # closure (0 open, 1 shut) above which the fingers are closed on something
    grip_hi: float = 0.85  # ... and below which something is between them (a block stops them near 0.55)
    radius: float = 0.04  # m, TCP to a block's anchor for a closing gripper to take that block
    # > 0 (m): a block whose grasp shut on nothing (it slipped or was pushed) is read again from the estimator at
    # the first step every TCP is this far from it (the estimate errs least with the arms away); 0: never
    reread: float = 0.0

    def __post_init__(self):
        """One clear line for a config that cannot track."""
        if not (0 <= self.grip_lo < self.grip_hi <= 1):
            raise ValueError(f"TrackConfig grip_lo={self.grip_lo}, grip_hi={self.grip_hi}: "
                             "expected 0 <= grip_lo < grip_hi <= 1")
        if not (np.isfinite(self.radius) and self.radius > 0):
            raise ValueError(f"TrackConfig radius={self.radius}: expected a finite distance > 0 (m)")
        if not (np.isfinite(self.reread) and self.reread >= 0):
            raise ValueError(f"TrackConfig reread={self.reread}: expected a finite distance >= 0 (m)")


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class Track:
    """What the tracker carries from one step to the next (one env; NaN before the first reading)."""

    anchor: jax.Array  # (N, F) where each block rests: features as the estimator reads them
    flags: jax.Array  # (S - N F,) the first reading's flags
    holder: jax.Array  # (N,) int32: the arm holding each block, -1 none
    offset: jax.Array  # (N, 3) block centre minus its holder's TCP at the grasp
    yaw0: jax.Array  # (N,) its holder's TCP yaw at the grasp
    last: jax.Array  # (S,) the previous step's reading
    lost: jax.Array  # (N,) bool: its last grasp shut on nothing (TrackConfig.reread)


def init(n_blocks: int, n_features: int, state_dim: int) -> Track:
    """An empty track: the first update fills it from the estimator's reading."""
    nan = lambda *s: jnp.full(s, jnp.nan)
    return Track(anchor=nan(n_blocks, n_features), flags=nan(state_dim - n_blocks * n_features),
                 holder=jnp.full((n_blocks,), -1, jnp.int32), offset=jnp.zeros((n_blocks, 3)),
                 yaw0=jnp.zeros((n_blocks,)), last=nan(state_dim), lost=jnp.zeros((n_blocks,), bool))


def turn(features: jax.Array, dyaw: jax.Array) -> jax.Array:
    """Block features (N, F) with their (cos 2 yaw, sin 2 yaw) turned by dyaw (N,)."""
    c, s = jnp.cos(2 * dyaw), jnp.sin(2 * dyaw)
    c2, s2 = features[:, 3], features[:, 4]
    return features.at[:, 3].set(c * c2 - s * s2).at[:, 4].set(s * c2 + c * s2)


def read(track: Track, tcp: jax.Array, yaw: jax.Array) -> jax.Array:
    """Each block's features (N, F): at its anchor, or in its holder's fingers."""
    held = track.holder >= 0
    h = jnp.maximum(track.holder, 0)
    carried = turn(track.anchor.at[:, :3].set(tcp[h] + track.offset), yaw[h] - track.yaw0)
    return jnp.where(held[:, None], carried, track.anchor)


def update(cfg: TrackConfig, track: Track, estimate: jax.Array, pose: jax.Array) -> tuple[Track, jax.Array]:
    """One step: the estimator's reading (S,) of this step's images and the arms' pose (26,) ->
    (track, the state the policy reads (S,))."""
    n, f = track.anchor.shape
    first = jnp.isnan(track.anchor[0, 0])
    anchor = jnp.where(first, estimate[:n * f].reshape(n, f), track.anchor)
    flags = jnp.where(first, estimate[n * f:], track.flags)
    tcp, rot, grip = control.split_pose(pose)  # (2, 3), (2, 3, 3), (2,)
    yaw = jnp.arctan2(rot[:, 1, 0], rot[:, 0, 0])  # (2,)
    holding = (grip > cfg.grip_lo) & (grip < cfg.grip_hi)  # (2,)
    track = dataclasses.replace(track, anchor=anchor, flags=flags)

    # releases: a carried block whose holder no longer holds rests under where it was held, at its rest height
    h = jnp.maximum(track.holder, 0)
    released = (track.holder >= 0) & ~holding[h]  # (N,)
    down = read(track, tcp, yaw).at[:, 2].set(anchor[:, 2])
    anchor = jnp.where(released[:, None], down, anchor)
    holder = jnp.where(released, -1, track.holder)
    lost = track.lost | (released & (grip[h] >= cfg.grip_hi))

    # re-reads: a lost block, every TCP far from where it is read and from where the estimator reads it
    seen = jnp.asarray(estimate[:n * f]).reshape(n, f)
    far = lambda p: jnp.linalg.norm(p[:, None, :3] - tcp[None], axis=-1).min(axis=1) > cfg.reread  # (N,)
    again = lost & (holder < 0) & far(anchor) & far(seen) & (cfg.reread > 0)
    anchor = jnp.where(again[:, None], seen.at[:, 5].set(anchor[:, 5]), anchor)  # its colour as first read
    lost = lost & ~again

    # grasps: a gripper closing on something takes the nearest resting block within radius, if it holds none
    busy = jnp.any((holder[:, None] == jnp.arange(2)[None]), axis=0)  # (2,)
    d = jnp.linalg.norm(anchor[:, None, :3] - tcp[None], axis=-1)  # (N, 2)
    d = jnp.where((holder >= 0)[:, None], jnp.inf, d)
    nearest = jnp.argmin(d, axis=0)  # (2,)
    take = holding & ~busy & (d[nearest, jnp.arange(2)] < cfg.radius)  # (2,)
    taken = take[None] & (nearest[None] == jnp.arange(n)[:, None])  # (N, 2)
    by = jnp.argmax(taken, axis=1)  # (N,) the first arm that takes each block
    grabbed = jnp.any(taken, axis=1)  # (N,)
    holder = jnp.where(grabbed, by, holder).astype(jnp.int32)
    offset = jnp.where(grabbed[:, None], anchor[:, :3] - tcp[by], track.offset)
    yaw0 = jnp.where(grabbed, yaw[by], track.yaw0)

    track = Track(anchor=anchor, flags=flags, holder=holder, offset=offset, yaw0=yaw0, last=track.last, lost=lost)
    state = jnp.concatenate([read(track, tcp, yaw).reshape(-1), flags])  # (S,)
    return dataclasses.replace(track, last=state), state

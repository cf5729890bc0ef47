"""Where PTE's grasp goes wrong: a rollout hook that traces the grasping arm, and its per-episode summary.

The hook runs inside the sweep's own closed-loop step (rollout.step) and records, per step, the
commanded and measured grip, the measured and commanded TCP height above the grasp height, the
TCP's horizontal distance to the block, the block's height and the TCP position. `summarise` reads
one episode's trace: the TCP height and distance at the moment the grip command first passes 0.5
(the fingers start to close), the peak TCP speed before it, and whether the block was ever lifted.
"""
from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from ptejax.sim import env, judge
from ptejax.closedloop import rollout
from ptejax.sim.control import ACTION_DIM, POSE_DIM
from ptejax.sim.expert import Z_GRASP

GRIPS = (POSE_DIM - 1, ACTION_DIM - 1)


@dataclasses.dataclass(frozen=True)
class GraspTrace(rollout.Hook):
    """rollout.Hook emitting one record per step about the arm nearest the (first) block."""

    def update(self, world, h, carry):
        state = carry.state
        pose = env.tcp_pose(world, state)
        tcp = jnp.stack([pose[:3], pose[POSE_DIM:POSE_DIM + 3]])  # (2, 3)
        block = judge.block_poses(world, state.data)[0][0]  # (3,)
        arm = jnp.argmin(jnp.linalg.norm(tcp[:, :2] - block[:2], axis=1))  # the arm over the block
        grips = jnp.array(GRIPS)
        target_z = jnp.stack([state.target[2], state.target[POSE_DIM + 2]])[arm] - Z_GRASP
        return h, {"grip_cmd": state.target[grips][arm], "grip": pose[grips][arm],
                   "tcp_z": tcp[arm, 2] - Z_GRASP, "target_z": target_z, "tcp": tcp[arm],
                   "tcp_xy_dist": jnp.linalg.norm(tcp[arm, :2] - block[:2]), "block_z": block[2],
                   "success": state.success}


def summarise(rec: dict, dt: float) -> dict:
    """One episode's trace (dict of (T, ...) arrays) -> the numbers of the grasp."""
    close = np.flatnonzero(rec["grip_cmd"] > 0.5)
    i = int(close[0]) if len(close) else None
    lifted = bool((rec["block_z"] > rec["block_z"][0] + 0.02).any())
    speed = np.linalg.norm(np.diff(rec["tcp"], axis=0), axis=1) / dt  # (T-1,) TCP speed, m/s
    before = slice(0, i) if i else slice(0, 1)
    at = lambda name: None if i is None else float(rec[name][i])
    return {"close_cmd_t_s": None if i is None else (i + 1) * dt,
            "tcp_height_at_close_cmd_m": at("tcp_z"), "tcp_xy_dist_at_close_cmd_m": at("tcp_xy_dist"),
            "grip_at_close_cmd": at("grip"), "target_height_at_close_cmd_m": at("target_z"),
            "peak_tcp_speed_before_close_m_s": float(speed[before].max()) if i else None,
            "block_lifted": lifted, "success": bool(rec["success"][-1])}

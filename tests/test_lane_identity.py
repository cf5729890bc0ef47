"""Two identical lanes in one program give bit-identical trajectories on the CPU; a lane unlike them does not."""
import dataclasses

import jax
import numpy as np
import pytest

from ptejax.pte import executor
from ptejax.policies import act_policy
from ptejax.closedloop import rollout

STEPS = 30


@dataclasses.dataclass(frozen=True)
class Trajectory(rollout.Hook):
    """Records each step's joint positions, actuator controls and pose target (the whole trajectory)."""

    def update(self, world, h, carry):
        d = carry.state.data
        return h, {"qpos": d.qpos, "ctrl": d.ctrl, "target": carry.state.target}


@pytest.mark.slow
def test_identical_lanes_identical_trajectories(single_sys, shipped_policy):
    params, cfg, norm = shipped_policy
    keys = jax.random.split(jax.random.PRNGKey(7), 3)
    keys = keys.at[2].set(keys[0])  # lanes 0 and 2: same key, condition and f; lane 1 differs in all three
    out = rollout.policy_episodes(single_sys, act_policy.ACTPolicy(cfg), params, norm, keys, np.array([1, 2, 1]),
                                  executor.lanes(np.array([5, 0, 5]), 0.05), STEPS, hook=Trajectory())
    trace = {k: np.asarray(v) for k, v in out["trace"].items()}  # (3, STEPS, ...)
    assert trace["qpos"].shape[:2] == (3, STEPS)
    for k, v in trace.items():
        assert np.array_equal(v[0], v[2]), f"{k}: lanes 0 and 2 differ by {np.abs(v[0] - v[2]).max()}"
        assert not np.array_equal(v[0], v[1]), f"{k}: lane 1 (another episode) equals lane 0"
    assert np.abs(trace["qpos"][0, -1] - trace["qpos"][0, 0]).max() > 1e-3  # the arms moved: the records say something

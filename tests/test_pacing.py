"""Demonstrators of equal task time: the release time read from a plan, and the speed found for a dwell."""
import dataclasses

import jax
import numpy as np
import pytest

from ptejax.util import keys
from ptejax.sim import control, expert, pacing


@pytest.fixture(scope="module")
def layouts(single_sys, resets):
    """16 demonstration layouts (reset states, plan keys), split as pacing.layouts splits them."""
    ks = keys.episodes("demo", 0, np.arange(16))
    k_reset, k_plan = jax.vmap(jax.random.split, out_axes=1)(ks)
    return resets(single_sys, k_reset, 0), k_plan


@pytest.mark.slow
def test_release_time_is_when_the_commanded_grip_starts_opening(single_sys, layouts):
    """The demonstrator's own action: grip closed just before release_time, opening after it."""
    states, plan_keys = layouts
    s0 = jax.tree_util.tree_map(lambda x: x[0], states)
    p = expert.plan(single_sys, s0, plan_keys[0], expert.ExpertConfig())
    t_rel = float(pacing.release_time(p))
    def grip(t):  # the larger commanded grip of the two arms (the block's arm may be either) at time t
        state = dataclasses.replace(s0, t=np.int32(round(t * single_sys.cfg.ctrl_hz) - 1))
        return float(np.max(control.split_pose(expert.action(single_sys, p, state))[2]))
    closed, later = grip(t_rel - 0.1), grip(t_rel + 0.5)
    assert 3.0 < t_rel < 12.0
    assert closed > 0.9 and later < closed - 0.5


@pytest.mark.slow
def test_equal_time_speeds_reproduce_the_demonstrators_own(single_sys, layouts):
    """The teleoperator-like default was set to the classic demonstrator's task time by hand (0.16 -> 0.195 m/s
    for 0.35 s dwells): the bisection finds those speeds again, and a longer dwell needs faster moves."""
    states, plan_keys = layouts
    teleop, classic = expert.ExpertConfig.for_task("single"), expert.ExpertConfig.classic("single")
    target = pacing.mean_release_time(single_sys, classic, states, plan_keys)
    assert pacing.mean_release_time(single_sys, teleop, states, plan_keys) == pytest.approx(target, abs=0.15)
    with_dwell = lambda d: dataclasses.replace(teleop, grasp_dwell=d, release_dwell=d)
    assert pacing.speed_for_time(single_sys, with_dwell(0.0), target, states, plan_keys) == pytest.approx(0.16, abs=0.004)
    v35 = pacing.speed_for_time(single_sys, with_dwell(0.35), target, states, plan_keys)
    assert v35 == pytest.approx(0.195, abs=0.01)
    v70 = pacing.speed_for_time(single_sys, with_dwell(0.7), target, states, plan_keys)
    assert v70 > v35 + 0.02
    t = pacing.mean_release_time(single_sys, dataclasses.replace(with_dwell(0.7), speed=v70), states, plan_keys)
    assert t == pytest.approx(target, abs=1e-3)
    with pytest.raises(ValueError, match="out of reach"):
        pacing.speed_for_time(single_sys, with_dwell(3.0), target, states, plan_keys)
    with pytest.raises(ValueError, match="target"):
        pacing.speed_for_time(single_sys, teleop, float("nan"), states, plan_keys)

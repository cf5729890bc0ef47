"""The demonstrator's plan: timing parameters do what they say."""
import dataclasses

import jax
import numpy as np

from ptejax import env, expert


def test_grasp_pause_delays_the_close_by_exactly_the_pause(single_sys):
    state = env.reset(single_sys, jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    base = expert.ExpertConfig()
    p0 = expert.plan(single_sys, state, key, base)
    p1 = expert.plan(single_sys, state, key, dataclasses.replace(base, grasp_pause=0.5))
    grip = np.asarray(p0.goals[1:, :, 4]).max(axis=1)  # (S,) grip goal of each segment
    close = int(np.argmax(grip > 0.5))  # the segment that closes the fingers on the block
    t0, t1 = np.asarray(p0.t_end), np.asarray(p1.t_end)
    np.testing.assert_allclose(t1[:close - 1], t0[:close - 1], atol=1e-5)  # the approach is unchanged
    np.testing.assert_allclose(t1[close - 1:] - t0[close - 1:], 0.5, atol=1e-5)  # then all later by 0.5 s
    np.testing.assert_array_equal(np.asarray(p1.goals), np.asarray(p0.goals))  # same waypoints

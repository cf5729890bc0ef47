"""On-policy frames: each record pairs the observation a step acted on with that step's action, and an
episode is cut `tail` steps after its first success."""

from types import SimpleNamespace as NS

import jax
import numpy as np

from ptejax import onpolicy


def carry(t):
    """A stand-in carry after step t: its obs is o_{t+1}, its target the action of step t."""
    obs = {"pose": np.full(2, t + 1.0), "state": np.full(3, 10.0 * (t + 1)), "images": np.full((1, 2, 2, 3), t + 1, np.uint8)}
    return NS(state=NS(obs=obs, target=np.full(2, -t - 1.0), success=np.array(t >= 2)))


def test_frames_pair_each_observation_with_the_action_taken_on_it():
    hook = onpolicy.Frames()
    h = hook.init(None, carry(-1))  # the reset: o_0
    recs = []
    for t in range(4):
        h, rec = hook.update(None, h, carry(t))
        recs.append(rec)
    trace = jax.tree.map(lambda *x: np.stack(x)[None], *recs)  # (1, 4, ...)
    np.testing.assert_array_equal(trace["pose"][0, :, 0], [0, 1, 2, 3])  # o_t
    np.testing.assert_array_equal(trace["state"][0, :, 0], [0, 10, 20, 30])
    np.testing.assert_array_equal(trace["images"][0, :, 0, 0, 0, 0], [0, 1, 2, 3])
    np.testing.assert_array_equal(trace["action"][0, :, 0], [-1, -2, -3, -4])  # a_t, taken on o_t
    np.testing.assert_array_equal(trace["success"][0], [False, False, True, True])


def test_cut_keeps_tail_steps_after_the_first_success():
    success = np.zeros((3, 20), bool)
    success[0, 5:] = True  # the action of step 5 succeeded
    success[1, 18:] = True  # near the end: the tail is clipped
    trace = {"success": success, "pose": np.arange(60.0).reshape(3, 20, 1)}
    eps, lengths = onpolicy.cut(trace, tail=3)
    np.testing.assert_array_equal(lengths, [9, 20, 20])  # steps 0..5 and 3 more; clipped; never: whole
    assert "success" not in eps and eps["pose"].shape == (3, 20, 1)


def test_cut_strides_frames_and_lengths():
    success = np.zeros((2, 10), bool)
    success[0, 3:] = True  # 3 + 1 + tail 2 = 6 steps: 0 2 4 kept
    trace = {"success": success, "pose": np.arange(20.0).reshape(2, 10, 1)}
    eps, lengths = onpolicy.cut(trace, tail=2, every=2)
    np.testing.assert_array_equal(lengths, [3, 5])
    np.testing.assert_array_equal(eps["pose"][0, :3, 0], [0, 2, 4])

"""On-policy frames: each record pairs the observation a step acted on with that step's action, and an
episode is cut `tail` steps after its first success."""

from pathlib import Path
from types import SimpleNamespace as NS

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.util import keys
from ptejax.training import onpolicy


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


@pytest.mark.slow
@pytest.mark.e2e
def test_collected_frames_replay_through_the_env(tmp_path):
    """A written on-policy dataset: step 0 is the reset of episode i's key and condition, and replaying its
    recorded actions through env.step from there gives its recorded states (the action of step t was taken on
    the observation of step t)."""
    from ptejax.sim import env
    from ptejax.data import datasets
    root = Path(__file__).resolve().parent.parent
    onpolicy.collect(tmp_path / "d", root / "assets" / "policy", episodes=4, seed=7, batch=4, image_hw=(16, 16),
                     seconds=0.5, progress=False)
    ds = datasets.load(tmp_path / "d")
    assert list(ds.lengths) == [10] * 4 and ds.manifest["config"]["collector"]["kind"] == "closed_loop"
    assert ds.manifest["config"][keys.FIELD] == [{"purpose": "onpolicy", "seed": 7, "episodes": 4}]
    world = env.make(env.EnvConfig(task="single", image_hw=(16, 16), max_seconds=0.5))
    reset, step = jax.jit(env.reset), jax.jit(env.step)
    for i in (0, 3):
        s = reset(world, keys.episode("onpolicy", 7, i), jnp.int32(i % 4))
        t0 = ds.starts[i]
        np.testing.assert_array_equal(ds.arrays["images"][t0], np.asarray(s.obs["images"]))
        for t in range(9):
            np.testing.assert_allclose(ds.arrays["state"][t0 + t], np.asarray(s.obs["state"]), atol=1e-4)
            pose, want = ds.arrays["pose"][t0 + t], np.asarray(s.obs["pose"])  # the arms move ~1 cm a step
            np.testing.assert_allclose(pose[[0, 1, 2, 13, 14, 15]], want[[0, 1, 2, 13, 14, 15]], atol=1e-4)
            np.testing.assert_allclose(pose, want, atol=1e-3)  # batched and single steps differ by float error
            s = step(world, s, jnp.asarray(ds.arrays["action"][t0 + t]))

"""Images rendered in the train step from stored render records (sim/rerender.py, train.rendered_images).

The records of a reset state and of stepped ones (whose frames lag their qpos by one physics step) must redraw
the env's own images bit for bit: the record's qpos is recovered from the frames to float32 rounding, far below
what moves a ray across an edge, and the same renderer then runs on the same frames.
"""
import csv

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.data import datasets
from ptejax.nn import optim
from ptejax.policies import act
from ptejax.sim import env, rerender
from ptejax.training import train

HW = (24, 32)  # per eye (H, W)
pytestmark = pytest.mark.slow  # every test compiles MJX kinematics and the renderer (tens of seconds on the CPU)


@pytest.fixture(scope="module")
def states(moving_states):
    """conftest's reset (lights off, boxes swapped) and three steps of the right arm moving."""
    return moving_states


@pytest.fixture(scope="module")
def draw():
    """(env images, record images, record) of one state, each jitted once for the module."""
    env_images = jax.jit(lambda w, s: env.render_images(w, s, HW, 1))
    record = jax.jit(rerender.record)
    from_record = jax.jit(lambda w, r: rerender.render_from_record(w, r, HW, 1))
    return env_images, from_record, record


def test_record_redraws_the_env_images_bit_for_bit(single_sys, states, draw):
    env_images, from_record, record = draw
    moved = 0
    for state in states:
        rec = record(single_sys, state)
        assert rec.shape == (rerender.record_dim(single_sys),) and rec.dtype == jnp.float32
        want = np.asarray(env_images(single_sys, state))
        np.testing.assert_array_equal(np.asarray(from_record(single_sys, rec)), want)
        # the check sees a record of the state's own qpos (5 ms ahead of its frames once stepped)
        ahead = rec.at[:single_sys.model.nq].set(state.data.qpos)
        moved += int(np.sum(np.asarray(from_record(single_sys, ahead)) != want))
    assert moved > 0


def test_a_bad_record_is_refused_in_one_line(single_sys):
    with pytest.raises(ValueError, match=r"record shape \(5,\): expected \(\d+,\)"):
        rerender.scene(single_sys, jnp.zeros(5))
    with pytest.raises(ValueError, match="expected rerender.manifest_entry"):
        rerender.world_of(None)
    bad = {**rerender.manifest_entry(single_sys), "nq": 3}
    with pytest.raises(ValueError, match="render records of"):
        rerender.world_of(bad)


@pytest.fixture(scope="module")
def pair(single_sys, states, draw):
    """The same two episodes as in-memory datasets: one with stored frames, one with render records."""
    env_images, _, record = draw
    recs = np.stack([np.asarray(record(single_sys, s)) for s in states])  # (T, R)
    frames = np.stack([np.asarray(env_images(single_sys, s)) for s in states])  # (T, 3, H, 2W, 3)
    eps, lengths, seeds = datasets.synthetic(2, t_max=len(states), state_dim=single_sys.cfg.state_dim, min_len=3)
    images = {**eps, "images": np.stack([frames, frames[::-1]])}
    records = {**eps, rerender.KEY: np.stack([recs, recs[::-1]])}
    config = {rerender.KEY: rerender.manifest_entry(single_sys)}
    return datasets.from_episodes(images, lengths, seeds), datasets.from_episodes(records, lengths, seeds, config)


CFG = act.preset("tiny", state_dim=env.EnvConfig().state_dim, image_hw=HW, **act.runtime("fused", bf16=False))


def test_step_renders_the_stored_frames_layout(pair):
    """The images the step renders are the stored frames datasets.sample gathers for the same key."""
    with_images, with_records = pair
    dev_i = datasets.to_device(with_images)
    dev_r = train.with_renderer(datasets.to_device(with_records), with_records, CFG)
    key = jax.random.PRNGKey(5)
    want = datasets.sample(key, dev_i, 4, CFG.chunk, CFG.n_obs)["obs"]["images"]
    got = jax.jit(train.rendered_images, static_argnums=(2, 3))(key, dev_r, CFG, 4)
    assert got.dtype == jnp.uint8 and got.shape == (4, CFG.n_obs, 3, HW[0], 2 * HW[1], 3)
    np.testing.assert_array_equal(np.asarray(got), np.asarray(want))
    assert train.with_renderer(dev_i, with_images, CFG) is dev_i  # stored frames: the path as before
    with pytest.raises(ValueError, match="with_renderer"):
        train.rendered_images(key, datasets.to_device(with_records), CFG, 4)


def test_training_on_rendered_images(pair, tmp_path):
    """train.fit on a records-only dataset: a few steps on rendered (and shift-augmented) images, finite, learning."""
    _, with_records = pair
    ocfg = optim.AdamWConfig(lr=2e-3, warmup_steps=1, total_steps=3)
    tcfg = train.TrainConfig(steps=3, batch=4, log_every=1, ckpt_every=1000, aug_shift=1)
    start = train.init_state(train.run_keys(tcfg.seed)[0], CFG).params
    start = jax.tree.map(np.array, start)  # a host copy: fit donates the state's buffers
    state = train.fit(with_records, CFG, ocfg, tcfg, tmp_path / "run", progress=False, log=lambda *_: None)
    with open(tmp_path / "run" / "loss.csv") as f:
        losses = [float(r["loss"]) for r in csv.DictReader(f)]
    assert len(losses) == 3 and np.all(np.isfinite(losses))
    changed = jax.tree.map(lambda a, b: not np.array_equal(np.asarray(a), b), state.params, start)
    assert jax.tree.reduce(lambda a, b: a or b, changed)


def test_collection_stores_records_of_the_observed_states(tmp_path, single_sys):
    """collect(render_state=True): the demonstrator's episodes with each step's render record instead of frames
    (rollout.expert_episodes' `extra`: the same program as a plain collection, which only adds records), and
    each record is of the state the step observed: the arms' poses computed from it are the recorded poses."""
    from ptejax.closedloop import collect
    m = collect.collect(tmp_path / "r", "single", 4, render_state=True, seed=3, batch=4, seconds=12.0, progress=False)
    assert m["keys"].keys() == {"pose", "state", "action", rerender.KEY} and m["config"]["collector"]["render_state"]
    assert m["keys"][rerender.KEY]["shape"] == [rerender.record_dim(single_sys)]
    assert rerender.world_of(m["config"][rerender.KEY]).model.nq == single_sys.model.nq
    ds = datasets.load(tmp_path / "r")
    pose = jax.jit(jax.vmap(lambda r: env.tcp_pose(single_sys, rerender.scene(single_sys, r))))
    frames = [i for i in range(26) if i not in (12, 25)]  # the grips read data.qpos (5 ms ahead), not the frames
    got = np.asarray(pose(ds.arrays[rerender.KEY]))
    np.testing.assert_allclose(got[:, frames], ds.arrays["pose"][:, frames], atol=1e-5)

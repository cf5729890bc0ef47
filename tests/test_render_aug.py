"""Physical augmentation of the images the train step renders (sim/render_aug.py, train.rendered_images).

Off (the default) it must leave the rendered batch bitwise as it was; on, a camera rig must move as one (its
stereo baseline kept), the task's colours (blocks, box marks) must never change, the draws must follow the
key, and evaluation must never see any of it: the closed loop renders with env.render_images alone.
"""
import dataclasses
import inspect

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from ptejax.util.quiet import mjx

from ptejax.data import datasets
from ptejax.nn import optim
from ptejax.policies import act
from ptejax.sim import env, render_aug, rerender, scene
from ptejax.training import train

HW = (24, 32)  # per eye (H, W)
CFG = act.preset("tiny", state_dim=env.EnvConfig().state_dim, image_hw=HW, **act.runtime("fused", bf16=False))
CAM = render_aug.RenderAugConfig(cam_jitter_deg=3.0, cam_jitter_mm=5.0)
ALL = render_aug.RenderAugConfig(cam_jitter_deg=2.0, cam_jitter_mm=5.0, light_jitter=0.2, colour_jitter=0.15)


def test_off_by_default_and_bad_ranges_refused_in_one_line():
    assert not render_aug.RenderAugConfig().on and not train.TrainConfig().render_aug.on
    assert train.TrainConfig(light_jitter=0.2).render_aug == render_aug.RenderAugConfig(light_jitter=0.2)
    for name, bad in (("cam_jitter_deg", -1.0), ("cam_jitter_mm", float("nan")), ("light_jitter", 1.0),
                      ("colour_jitter", float("inf")), ("cam_jitter_deg", 31.0), ("cam_jitter_mm", True)):
        with pytest.raises(ValueError, match=rf"^{name}={bad!r}: allowed a finite number in \[0, "):
            render_aug.RenderAugConfig(**{name: bad})
        with pytest.raises(ValueError, match=rf"^{name}="):
            train.TrainConfig(**{name: bad})


@pytest.fixture(scope="module")
def posed(single_sys):
    """mjx.Data with the camera frames of the scene's home pose (MuJoCo's own kinematics: nothing to compile)."""
    m = scene.build(single_sys.cfg.n_blocks)
    d = mujoco.MjData(m)
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    return mjx.make_data(single_sys.model).replace(cam_xpos=jnp.asarray(d.cam_xpos),
                                                   cam_xmat=jnp.asarray(d.cam_xmat.reshape(-1, 3, 3)))


def test_the_eyes_of_a_pair_move_together(single_sys, posed):
    """Each rig moves rigidly: its baseline keeps its length and its place in the eyes' frames; it does move."""
    rigs = single_sys.idx.cameras
    for seed in range(4):
        out = render_aug.jitter_cameras(single_sys, posed, jax.random.PRNGKey(seed), 3.0, 5.0)
        for left, right in rigs:
            b0, b1 = (np.asarray(d.cam_xpos[right] - d.cam_xpos[left]) for d in (posed, out))
            r0, r1 = (np.asarray(d.cam_xmat[np.array([left, right])]) for d in (posed, out))  # (2, 3, 3)
            assert abs(np.linalg.norm(b1) - np.linalg.norm(b0)) < 1e-6
            np.testing.assert_allclose(r1[0].T @ b1, r0[0].T @ b0, atol=1e-6)  # the same baseline, seen by the rig
            np.testing.assert_allclose(r1[0].T @ r1[1], r0[0].T @ r0[1], atol=1e-6)  # the eyes' relative pose
            np.testing.assert_allclose(np.swapaxes(r1, 1, 2) @ r1, np.broadcast_to(np.eye(3), (2, 3, 3)), atol=1e-6)
            eyes = np.array([left, right])
            centre = r0[0].T @ np.asarray(out.cam_xpos[eyes] - posed.cam_xpos[eyes]).mean(0)  # in the rig's axes
            assert 1e-4 < np.abs(centre).max() <= 0.005 + 1e-6  # moved, by at most 5 mm along each rig axis
            angle = np.degrees(np.arccos(np.clip((np.trace(r0[0].T @ r1[0]) - 1) / 2, -1, 1)))
            assert 0.05 < angle <= 3.0 * np.sqrt(3) + 1e-3  # turned, by at most 3 degrees about each axis
    others = np.array([c for c in range(single_sys.model.ncam) if c not in np.ravel(rigs)])  # the overview camera
    same = render_aug.jitter_cameras(single_sys, posed, jax.random.PRNGKey(3), 3.0, 5.0)
    zero = render_aug.jitter_cameras(single_sys, posed, jax.random.PRNGKey(3), 0.0, 0.0)
    for field in ("cam_xpos", "cam_xmat"):
        np.testing.assert_array_equal(getattr(out, field)[others], getattr(posed, field)[others])
        np.testing.assert_array_equal(getattr(same, field), getattr(out, field))  # the same key: the same pose
        np.testing.assert_array_equal(getattr(zero, field), getattr(posed, field))  # zero jitter: bitwise as is


@pytest.mark.parametrize("task", ["single", "four"])
def test_colour_jitter_spares_the_task_colours(task, single_sys, four_sys):
    """The blocks' and box marks' rgba are bitwise kept; the table, floor, arms and walls change, per material."""
    world = {"single": single_sys, "four": four_sys}[task]
    n = world.cfg.n_blocks
    mj = scene.build(n)
    for swapped, colors in ((False, np.arange(n) % 2), (True, 1 - np.arange(n) % 2)):
        state = rerender.Scene(data=None, block_color=jnp.asarray(colors, jnp.int32), swapped=jnp.asarray(swapped),
                               lights_off=jnp.asarray(False))
        rgba = np.asarray(env.geom_rgba(world, state))
        out = np.asarray(render_aug.jitter_colours(world, jnp.asarray(rgba), jax.random.PRNGKey(int(swapped)), 0.15))
        keep = render_aug.task_geoms(world)
        assert keep.sum() == sum(map(len, world.idx.block_parts)) + 2
        np.testing.assert_array_equal(out[keep], rgba[keep])
        surfaces = [mj.geom(g).id for g in ("table", "floor")]
        assert np.all(out[surfaces, :3] != rgba[surfaces, :3])
        assert np.all(np.abs(out[:, :3] - rgba[:, :3]) <= 0.15 * rgba[:, :3] + 1e-6) and np.all((out >= 0) & (out <= 1))
        np.testing.assert_array_equal(out[:, 3], rgba[:, 3])  # nothing hidden or shown
        walls = [mj.geom(f"box_r_w{i}").id for i in range(4)]  # one material: one colour after
        assert np.all(out[walls] == out[walls[0]]) and not np.array_equal(out[walls[0]], rgba[walls[0]])
        np.testing.assert_array_equal(render_aug.jitter_colours(world, jnp.asarray(rgba), jax.random.PRNGKey(0), 0.0),
                                      rgba)


def test_light_scales_every_surface_alike(single_sys):
    rgba = jnp.asarray(single_sys.rgba)
    out = np.asarray(render_aug.scale_light(rgba, jax.random.PRNGKey(1), 0.2))
    s = out[:, :3] / np.asarray(rgba[:, :3])
    assert np.all(np.abs(s - s[0, 0]) < 1e-6) and 0.8 <= s[0, 0] <= 1.2 and s[0, 0] != 1.0  # one scale: hues kept
    np.testing.assert_array_equal(out[:, 3], rgba[:, 3])
    np.testing.assert_array_equal(render_aug.scale_light(rgba, jax.random.PRNGKey(1), 0.0), rgba)


def test_evaluation_takes_no_augmentation():
    """The closed loop cannot see a training augmentation: nothing on its way takes one or reads this module."""
    from ptejax.closedloop import evaluate, rollout
    names = set(render_aug.LIMITS) | {"aug", "render_aug", "tcfg"}
    for f in (evaluate.make_eval_fn, evaluate.closed_loop, rollout.policy_episodes, env.render_images, env.observe):
        assert not names & set(inspect.signature(f).parameters), f
    assert not names & {f.name for f in dataclasses.fields(act.ACTConfig)}  # eval_fn gets the ACTConfig only
    for module in (evaluate, rollout, env):
        assert "render_aug" not in inspect.getsource(module)


# ----------------------------------------------------------------------------- rendered (slow: MJX and the renderer)


@pytest.fixture(scope="module")
def states(moving_states):
    """conftest's reset (lights off, boxes swapped) and three steps of the right arm moving."""
    return moving_states


@pytest.fixture(scope="module")
def records(single_sys, states):
    """The states' render records, a records-only dataset of two episodes, and its device dataset."""
    record = jax.jit(rerender.record)
    recs = np.stack([np.asarray(record(single_sys, s)) for s in states])  # (T, R)
    eps, lengths, seeds = datasets.synthetic(2, t_max=len(states), state_dim=single_sys.cfg.state_dim, min_len=3)
    ds = datasets.from_episodes({**eps, rerender.KEY: np.stack([recs, recs[::-1]])}, lengths, seeds,
                                {rerender.KEY: rerender.manifest_entry(single_sys)})
    return recs, ds


@pytest.mark.slow
def test_zero_ranges_are_the_identity(single_sys, states, records):
    """All ranges 0 through the augmenting renderer (no short cut): env.render_images' pixels, bit for bit."""
    recs, _ = records
    draw = jax.jit(lambda w, r, k: render_aug.render_scene(w, rerender.scene(w, r), HW, 1, k,
                                                           render_aug.RenderAugConfig()))
    want = jax.jit(lambda w, s: env.render_images(w, s, HW, 1))
    for state, rec in zip(states, recs):
        np.testing.assert_array_equal(np.asarray(draw(single_sys, rec, jax.random.PRNGKey(7))),
                                      np.asarray(want(single_sys, state)))


@pytest.mark.slow
def test_rendered_batch_off_and_with_camera_jitter(records):
    """Off: the un-augmented batch, bitwise. Camera jitter: other pixels, fixed by the key, one pose per example."""
    _, ds = records
    dev = datasets.to_device(ds)
    plain = train.with_renderer(dev, ds, CFG)
    off = train.with_renderer(dev, ds, CFG, aug=render_aug.RenderAugConfig())
    assert off.keys() == plain.keys() and train.RENDER_AUG not in off
    key, k1, k2 = jax.random.PRNGKey(5), jax.random.PRNGKey(11), jax.random.PRNGKey(12)
    draw = jax.jit(train.rendered_images, static_argnums=(2, 3))
    base = np.asarray(draw(key, plain, CFG, 8))
    np.testing.assert_array_equal(np.asarray(draw(key, off, CFG, 8, aug_key=k1)), base)
    cam = train.with_renderer(dev, ds, CFG, aug=CAM)
    a, again, b = (np.asarray(draw(key, cam, CFG, 8, aug_key=k)) for k in (k1, k1, k2))
    np.testing.assert_array_equal(a, again)
    assert np.mean(a != base) > 0.05 and np.mean(a != b) > 0.05
    for i in range(8):
        assert not np.array_equal(a[i], base[i])  # every example moved
    obs_idx = np.asarray(datasets.sample_indices(key, dev, 8, CFG.chunk, CFG.n_obs)[0])
    repeated = obs_idx[:, 0] == obs_idx[:, 1]  # an episode's first step, clamped: t-1 is t
    assert repeated.any()
    np.testing.assert_array_equal(a[repeated, 0], a[repeated, 1])  # one draw for both observation steps
    with pytest.raises(ValueError, match="aug_key"):
        train.rendered_images(key, cam, CFG, 8)


@pytest.mark.slow
def test_training_with_augmentation_and_evaluation_without(single_sys, states, records, tmp_path, monkeypatch):
    """fit with every augmentation on: the step renders with it, finite; its eval_fn gets the model config, never
    the augmentation, and the closed loop's images of a state are env.render_images', not augmented ones."""
    recs, ds = records
    attached = []
    with_renderer = train.with_renderer
    monkeypatch.setattr(train, "with_renderer", lambda *a, **k: attached.append(with_renderer(*a, **k)) or attached[-1])
    tcfg = train.TrainConfig(steps=2, batch=4, log_every=1, ckpt_every=1000, eval_every=1,
                             **{n: getattr(ALL, n) for n in render_aug.LIMITS})
    seen = []
    eval_fn = lambda *args: seen.append(args) or {"probe": 1.0}
    state = train.fit(ds, CFG, optim.AdamWConfig(lr=2e-3, warmup_steps=1, total_steps=2), tcfg, tmp_path / "run",
                      eval_fn=eval_fn, progress=False, log=lambda *_: None)
    assert all(np.all(np.isfinite(np.asarray(x))) for x in jax.tree.leaves(state.params))
    assert [dev[train.RENDER_AUG] for dev in attached] == [ALL]  # the step's dataset carries it
    assert len(seen) == 2 and all(args[1] == CFG for args in seen)
    assert not any(isinstance(x, (render_aug.RenderAugConfig, train.TrainConfig))
                   for args in seen for x in jax.tree.leaves(args, is_leaf=lambda x: dataclasses.is_dataclass(x)))
    world = env.make(env.EnvConfig(task="single", **CFG.env_images))  # as evaluate.make_eval_fn builds it
    looks = jax.jit(lambda w, s, r, k: (env.observe(w, s)["images"], env.render_images(w, s, HW, 1),
                                        render_aug.render_record(w, r, HW, 1, k, ALL)))
    seen_by_policy, env_images, augmented = looks(world, states[1], recs[1], jax.random.PRNGKey(0))
    np.testing.assert_array_equal(np.asarray(seen_by_policy), np.asarray(env_images))
    assert not np.array_equal(np.asarray(augmented), np.asarray(env_images))
    with pytest.raises(ValueError, match="render records"):  # stored frames: nothing to augment, refused
        train.with_renderer({}, ds, dataclasses.replace(CFG, use_images=False), aug=ALL)

"""The perception probe: it must find a bright square's position in synthetic images."""

import jax
import numpy as np
import pytest

from ptejax.policies import probe


def squares(n, seed):
    """Images (n, 3, 16, 32, 3) with a white 3 x 3 square in pair 0's left eye at a position that is xy."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    images = np.zeros((n, 3, 16, 32, 3), np.uint8)
    for i, (x, y) in enumerate(xy):
        r, c = int(round(y * 12)), int(round(x * 12))
        images[i, 0, r:r + 3, c:c + 3] = 255
    return images, xy


def test_probe_locates_a_square_far_better_than_blind():
    images, xy = squares(256, 0)
    held, held_xy = squares(64, 1)
    import jax
    res = probe.fit(jax.random.PRNGKey(0), probe.ProbeConfig(cnn_channels=(8, 8), steps=300, batch=32, lr=3e-3),
                    images, xy, held, held_xy)
    assert res["held_mm"]["mean"] < 0.35 * res["prior_mm_mean"], res["held_mm"]  # pixels of 1/12: ~40 mm a pixel
    assert res["loss"][-1] < 0.5 * res["loss"][0]


def test_parse_setting():
    assert probe.parse_setting("64x48:4") == ((48, 64), 4) and probe.parse_setting("128X96") == ((96, 128), 1)
    for bad in ("64x48:0", "64by48", "2x2:1"):
        with pytest.raises(ValueError, match=f"setting '{bad}': expected WxH or WxH:S"):
            probe.parse_setting(bad)


def test_head_camera_footprint_of_5mm():
    """Pinhole scale: 10x the pixels at 10x the height, more for a nearer block (the head camera is at y = -0.62)."""
    xy = np.array([[0.0, 0.0], [0.0, 0.3]])
    px = probe.head_px_per_5mm(48, xy)
    np.testing.assert_allclose(probe.head_px_per_5mm(480, xy), 10 * px, rtol=1e-6)
    assert px[0] > px[1] and 0.1 < px[1] < px[0] < 0.3  # a 6 cm block spans ~2 px at 48 x 64 per eye


def test_a_saved_probe_starts_a_policy_backbone(tmp_path):
    """probe.save -> train.start_params: the backbone is the probe's, every other leaf a fresh init's; misfits refused."""
    import dataclasses

    import jax

    from ptejax.util import checkpoint
    from ptejax.data import datasets
    from ptejax.policies import act
    from ptejax.training import train
    images, xy = squares(64, 0)
    held, held_xy = squares(16, 1)
    res = probe.fit(jax.random.PRNGKey(0), probe.ProbeConfig(preset="tiny", cnn_channels=None, steps=20, batch=16),
                    images, xy, held, held_xy)
    probe.save(tmp_path / "probe.npz", res)
    cfg = act.preset("tiny", state_dim=7, image_hw=(16, 16))
    eps, lengths, seeds = datasets.synthetic(2, t_max=10, state_dim=7, image_hw=(16, 16), seed=0)
    ds = datasets.from_episodes(eps, lengths, seeds)
    key = jax.random.PRNGKey(3)
    params, same_ds = train.start_params(key, cfg, ds, init_backbone=tmp_path / "probe.npz", log=lambda *_: None)
    fresh = act.init(key, cfg)
    assert same_ds is ds and set(params) == set(fresh)
    for k in fresh:
        want = res["params"]["backbone"] if k == "backbone" else fresh[k]
        for x, y in zip(jax.tree.leaves(params[k]), jax.tree.leaves(want)):
            np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    moved = jax.tree.leaves(jax.tree.map(lambda a, b: float(np.abs(np.asarray(a) - np.asarray(b)).max()),
                                         params["backbone"], fresh["backbone"]))
    assert max(moved) > 0  # trained, not the fresh init by another name
    params_back, cfg_back, norm = probe.load(tmp_path / "probe.npz")  # the readout too: it predicts as fit did
    pred = probe.predict(params_back, cfg_back, norm, held)
    err = np.linalg.norm(pred - held_xy, axis=1) * 1000.0
    np.testing.assert_allclose(err.mean(), res["held_mm"]["mean"], rtol=1e-4)
    # over demonstration frames: the block still for 3 of 5 steps, then moved 1 cm (two episodes)
    eps, lengths, seeds = datasets.synthetic(2, t_max=5, state_dim=7, image_hw=(16, 16), seed=1)
    eps["images"] = held[:10].reshape(2, 5, *held.shape[1:])
    xy_t = np.repeat(held_xy[[0, 5]][:, None], 5, axis=1)  # (2, 5, 2) the block where episode 0's frame shows it
    xy_t[:, 3:] += 0.01
    eps["state"][..., :2] = xy_t
    demo = probe.demo_errors(params_back, cfg_back, norm, datasets.from_episodes(eps, np.array([5, 5]), seeds))
    assert (demo["all"]["frames"], demo["block_still"]["frames"], demo["block_moved"]["frames"],
            demo["at_first_step"]["frames"]) == (10, 6, 4, 2)
    want = np.linalg.norm(probe.predict(params_back, cfg_back, norm, held[:10]) - xy_t.reshape(10, 2), axis=1) * 1000
    np.testing.assert_allclose(demo["all"]["mean"], want.mean(), rtol=1e-5)
    np.testing.assert_allclose(demo["at_first_step"]["mean"], want[[0, 5]].mean(), rtol=1e-5)
    for other in (dataclasses.replace(cfg, image_hw=(16, 24)), dataclasses.replace(cfg, cnn_channels=(8, 16, 32))):
        with pytest.raises(checkpoint.CheckpointError, match="the probe's image layout is not this model's"):
            probe.backbone_params(tmp_path / "probe.npz", other)


def test_shipped_probe_fits_the_small_camera_policy():
    """assets/probe_small starts a small 48 x 64 policy's backbone and is refused for another resolution."""
    from pathlib import Path

    from ptejax.util import checkpoint
    from ptejax.policies import act
    path = Path(__file__).resolve().parents[1] / "assets" / "probe_small" / "probe.npz"
    cfg = act.preset("small", state_dim=7, image_hw=(48, 64))
    params = probe.backbone_params(path, cfg)
    assert params.keys() == act.init(__import__("jax").random.PRNGKey(0), cfg)["backbone"].keys()
    _, _, norm = probe.load(path)
    assert norm is not None and len(norm["mean"]) == 2
    with pytest.raises(checkpoint.CheckpointError, match="image_hw"):
        probe.backbone_params(path, act.preset("small", state_dim=7, image_hw=(96, 128)))


@pytest.mark.slow
def test_resets_with_posed_arms_keep_the_labels_and_move_the_wrist_views():
    """probe.frames(arm_jitter=): the same blocks (labels), the arms elsewhere: the wrist pairs (cameras on the
    arms) change most, the head pair a little (the arms in it)."""
    from ptejax.sim import env
    sys_ = env.make(env.EnvConfig(task="single", image_hw=(16, 16)))
    keys = jax.random.split(jax.random.PRNGKey(0), 2)
    im0, st0 = probe.frames(sys_, keys, batch=2)
    im1, st1 = probe.frames(sys_, keys, batch=2, arm_jitter=0.3)
    np.testing.assert_array_equal(st0, st1)
    changed = (im0 != im1).any(-1).mean(axis=(0, 2, 3))  # (3,) the share of pixels changed per pair
    assert changed[1:].min() > 0.3 and 0 < changed[0] < changed[1:].min(), changed

"""The camera state estimator and the perceive-then-act policy: it reads a square's position off synthetic
images, its errors are scored as constructed, and a composed policy acts on its estimate, never the sim's state."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.util import checkpoint
from ptejax.sim import env
from ptejax.data import datasets
from ptejax.policies import act, act_policy, base, estimator, perceive, saved

S = 8  # the single-block state: pos (3), cos 2yaw, sin 2yaw, is_blue, swapped, lights off


def squares(n, seed):
    """Images (n, 3, 16, 32, 3) with a white 3 x 3 square in pair 0's left eye at the state's (x, y)."""
    rng = np.random.default_rng(seed)
    state = rng.uniform(0, 1, (n, S)).astype(np.float32)
    images = np.zeros((n, 3, 16, 32, 3), np.uint8)
    for i, (x, y) in enumerate(state[:, :2]):
        r, c = int(round(y * 12)), int(round(x * 12))
        images[i, 0, r:r + 3, c:c + 3] = 255
    return images, state


def two_squares(n, seed):
    """Images with two white squares in pair 0's left eye; the state's x is the LEFT square's x (a min)."""
    rng = np.random.default_rng(seed)
    xs = rng.uniform(0, 1, (n, 2))
    ys = rng.uniform(0, 1, (n, 2))
    state = np.full((n, S), 0.5, np.float32)
    state[:, 0] = xs.min(1)
    images = np.zeros((n, 3, 16, 32, 3), np.uint8)
    for i in range(n):
        for x, y in zip(xs[i], ys[i]):
            r, c = int(round(y * 12)), int(round(x * 12))
            images[i, 0, r:r + 3, c:c + 3] = 255
    return images, state


def tiny(**kw):
    return act.preset("tiny", state_dim=S, image_hw=(16, 16), **kw)


@pytest.mark.slow
def test_estimator_reads_a_square_far_better_than_blind():
    images, state = squares(256, 0)
    held, held_state = squares(64, 1)
    cfg = tiny(cnn_channels=(8, 8))
    norm = estimator.state_norm(state)
    res = estimator.fit(jax.random.PRNGKey(0), cfg, estimator.EstimatorConfig(steps=300, batch=32, lr=3e-3,
                                                                              steps_per_call=50), images, state, norm)
    pred = estimator.predict(res["params"], cfg, norm, held)
    err = np.abs(pred[:, :2] - held_state[:, :2]).mean()
    blind = np.abs(norm["mean"][:2] - held_state[:, :2]).mean()
    assert res["steps"] == 300 and err < 0.35 * blind, (err, blind)


@pytest.mark.slow
def test_hidden_readout_reads_the_left_of_two_squares():
    """The x of the leftmost of two squares is a min over the grid: the hidden readout learns it, the linear
    one does not (four blocks are numbered so: act.ACTConfig.estimator_hidden)."""
    images, state = two_squares(512, 0)
    held, held_state = two_squares(128, 1)
    norm = estimator.state_norm(state)
    err = {}
    for hidden in (0, 64):
        cfg = tiny(cnn_channels=(8, 8), estimator_hidden=hidden)
        # batch 16: half the time of 32, and the gap wider (err ratio 0.47 / 0.44 for keys 0 / 1, dev CPU)
        res = estimator.fit(jax.random.PRNGKey(0), cfg, estimator.EstimatorConfig(steps=600, batch=16, lr=3e-3,
                                                                                  steps_per_call=50), images, state, norm)
        err[hidden] = np.abs(estimator.predict(res["params"], cfg, norm, held)[:, 0] - held_state[:, 0]).mean()
    blind = np.abs(norm["mean"][0] - held_state[:, 0]).mean()
    assert err[64] < 0.6 * err[0] and err[64] < 0.5 * blind, (err, blind)


def test_errors_as_constructed():
    """Two episodes of 3 frames: the block still, then moved; a 3 mm and a 10 mm error; yaw wraps at 180 deg."""
    state = np.zeros((6, S), np.float32)
    state[:, 3] = 1.0  # yaw 0
    state[2, 0] = state[5, 1] = 0.05  # moved 5 cm at each episode's last frame
    pred = state.copy()
    pred[:, 0] += 0.003
    pred[[2, 5], 1] += 0.010  # the moved frames: 3 mm in x and 10 mm in y
    ang = np.deg2rad(2 * 179.0)  # yaw 179 deg is 1 deg from yaw 0 (the block's yaw is mod 180)
    pred[0, 3:5] = np.cos(ang), np.sin(ang)
    pred[1, 6] = 1.0  # one wrong swapped flag
    e = estimator.errors(pred, state, np.array([0, 3]), np.array([3, 3]), n_blocks=1)
    assert e["position_mm_block_still"]["frames"] == 4 and e["position_mm_block_moved"]["frames"] == 2
    np.testing.assert_allclose(e["position_mm_block_still"]["mean"], 3.0, atol=1e-3)
    np.testing.assert_allclose(e["position_mm_block_moved"]["mean"], np.hypot(3, 10), atol=1e-3)
    np.testing.assert_allclose(e["yaw_deg_mean"], 1.0 / 6, atol=1e-3)
    assert e["flag_accuracy"] == [5 / 6, 1.0] and e["colour_accuracy"] == 1.0


@pytest.fixture(scope="module", params=[{}, {"estimator_hidden": 12}, {"estimator_hidden": 12, "estimator_keypoints": 3}],
                ids=["linear", "hidden", "keypoints"])
def composed(tmp_path_factory, request):
    """A tiny state policy and a tiny estimator (random inits: exactness needs no training), composed; the
    estimator's readout linear, through hidden units, or of keypoints."""
    d = tmp_path_factory.mktemp("compose")
    eps, lengths, seeds = datasets.synthetic(2, t_max=10, state_dim=S, image_hw=(16, 16), seed=0)
    ds = datasets.from_episodes(eps, lengths, seeds)
    pcfg = tiny(use_images=False)
    checkpoint.save(d / "state.npz", {"params": act.init(jax.random.PRNGKey(1), pcfg)},
                    {"config": {"model": pcfg.to_dict()}, "norm": datasets.norm_to_json(ds.norm)})
    ecfg = tiny(**request.param)
    enorm = estimator.state_norm(np.random.default_rng(0).normal(2.0, 3.0, (50, S)))  # not the policy's
    eparams = jax.device_get(estimator.init(jax.random.PRNGKey(2), ecfg))
    estimator.save(d / "est.npz", eparams, ecfg, enorm, {"note": "random"})
    cfg = saved.compose(d / "state.npz", d / "est.npz", d / "composed.npz")
    return d, ds, cfg, (eparams, ecfg, enorm)


def test_composed_policy_acts_on_the_estimate(composed):
    """The composed chunk equals the state policy's chunk given the estimator's (renormalised) reading."""
    d, ds, cfg, (eparams, ecfg, enorm) = composed
    assert cfg.state_from_images and cfg.reads_images and not cfg.reads_state and cfg.env_images["image_hw"] == (16, 16)
    pc, ccfg, nc = saved.load(d / "composed.npz")
    ps, scfg, ns = saved.load(d / "state.npz")
    obs = {k: jnp.asarray(ds.arrays[k][3:5]) for k in ("pose", "state", "images")}
    est = estimator.predict(eparams, ecfg, enorm, ds.arrays["images"][3:5])  # (2, S) raw
    want = act.infer(ps, scfg, ns, {"pose": obs["pose"], "state": jnp.asarray(est)})
    got = act.infer(pc, ccfg, nc, base.view(obs, act_policy.reads(ccfg)))
    np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)
    truth = act.infer(ps, scfg, ns, {"pose": obs["pose"], "state": obs["state"]})
    assert np.abs(np.asarray(got) - np.asarray(truth)).max() > 1e-3  # it does not act on the true state
    assert "state" not in base.view(obs, act_policy.reads(ccfg))  # the simulator's state never reaches it


def test_composed_half_is_close(composed, tmp_path):
    d, ds, _, _ = composed
    saved.compose(d / "state.npz", d / "est.npz", tmp_path / "half.npz", half=True)
    (p32, c, n), (p16, _, _) = saved.load(d / "composed.npz"), saved.load(tmp_path / "half.npz")
    obs = base.view({k: jnp.asarray(ds.arrays[k][3:5]) for k in ("pose", "images")}, act_policy.reads(c))
    a32, a16 = act.infer(p32, c, n, obs), act.infer(p16, c, n, obs)
    assert np.abs(np.asarray(a32) - np.asarray(a16)).max() < 2e-2 * (np.abs(np.asarray(a32)).max() + 1)


def test_estimator_half_export_reads_close(composed, tmp_path):
    """A float16 estimator file loads as float32 and reads the images within float16 rounding of the original."""
    d, ds, _, (eparams, ecfg, enorm) = composed
    estimator.save(tmp_path / "half.npz", eparams, ecfg, enorm, half=True)
    flat, meta = checkpoint.read(tmp_path / "half.npz")
    assert meta["params_dtype"] == "float16" and {v.dtype for v in flat.values()} <= {np.dtype(np.float16), np.dtype(np.int32)}
    p16, c16, n16, _ = estimator.load(tmp_path / "half.npz")
    assert all(v.dtype == np.float32 for v in jax.tree.leaves(p16))
    want = estimator.predict(eparams, ecfg, enorm, ds.arrays["images"][3:5])
    got = estimator.predict(p16, c16, n16, ds.arrays["images"][3:5])
    np.testing.assert_allclose(got, want, rtol=2e-2, atol=2e-2 * float(np.abs(want).max()))


def test_compose_refuses_misfits(composed, tmp_path):
    d, _, _, (eparams, ecfg, enorm) = composed
    with pytest.raises(checkpoint.CheckpointError, match="not a state policy"):
        saved.compose(d / "composed.npz", d / "est.npz", tmp_path / "x.npz")  # already reads an estimate
    other = dataclasses.replace(ecfg, state_dim=7)
    estimator.save(tmp_path / "est7.npz", jax.device_get(estimator.init(jax.random.PRNGKey(0), other)), other,
                   {"mean": np.zeros(7), "std": np.ones(7)})
    with pytest.raises(checkpoint.CheckpointError, match="state_dim: estimator 7, policy 8"):
        saved.compose(d / "state.npz", tmp_path / "est7.npz", tmp_path / "x.npz")
    with pytest.raises(checkpoint.CheckpointError, match="not a state estimator"):
        estimator.load(d / "state.npz")
    with pytest.raises(ValueError, match="state_from_images=True needs use_state=True"):
        tiny(use_state=False, state_from_images=True)


def test_canonical_reads_same_coloured_blocks_in_one_order():
    """Four blocks numbered at random: every numbering gives one state, yellow first, then along x + 0.3 y."""
    rng = np.random.default_rng(0)
    blocks = np.zeros((4, 6), np.float32)
    blocks[:, :2] = [[0.2, 0.0], [-0.2, 0.07], [0.07, -0.07], [-0.07, 0.0]]
    blocks[:, 5] = [1, 0, 1, 0]  # blue, yellow, blue, yellow
    flags = np.array([1.0, 0.0], np.float32)
    states = np.stack([np.concatenate([blocks[p].ravel(), flags]) for p in (rng.permutation(4) for _ in range(6))])
    out = estimator.canonical(states, 4)
    np.testing.assert_array_equal(out, np.repeat(out[:1], 6, axis=0))  # one reading for every numbering
    got = out[0, :24].reshape(4, 6)
    np.testing.assert_array_equal(got[:, 5], [0, 0, 1, 1])
    np.testing.assert_allclose(got[:, 0], [-0.2, -0.07, 0.07, 0.2])  # within a colour: along x + 0.3 y
    np.testing.assert_array_equal(out[0, 24:], flags)
    np.testing.assert_array_equal(estimator.canonical(states[:, :8], 1), states[:, :8])  # one block: as it is


def test_position_std_scales_every_block_position_alike():
    """Four blocks: x spread 0.4 m, y 0.07 m; position_std sets all 12 position scales, nothing else."""
    rng = np.random.default_rng(0)
    state = rng.normal(0.0, 1.0, (400, 4 * env.BLOCK_FEATURES + 2))
    blocks = state[:, :24].reshape(400, 4, env.BLOCK_FEATURES)
    blocks[..., 0] *= 0.4
    blocks[..., 1] *= 0.07
    state[:, :24] = blocks.reshape(400, 24)
    own, one = estimator.state_norm(state, 4), estimator.state_norm(state, 4, position_std=0.05)
    pos = np.zeros(26, bool)
    pos[[b * env.BLOCK_FEATURES + i for b in range(4) for i in range(3)]] = True
    np.testing.assert_allclose(one["std"][pos], 0.05)
    np.testing.assert_array_equal(one["std"][~pos], own["std"][~pos])
    np.testing.assert_array_equal(one["mean"], own["mean"])
    np.testing.assert_allclose(own["std"][0::env.BLOCK_FEATURES][:4], 0.4, rtol=0.15)  # x: its own spread
    with pytest.raises(ValueError, match="position_std=nan"):
        estimator.state_norm(state, 4, position_std=float("nan"))


def test_label_order_follows_the_env_numbering():
    assert estimator.label_order(["visual", "visual"]) == "index"
    assert estimator.label_order(["random"]) == "canonical"
    with pytest.raises(ValueError, match="one estimator reads one numbering"):
        estimator.label_order(["visual", "random"])
    with pytest.raises(ValueError, match=r"block orders \['sideways'\]: allowed"):
        estimator.label_order(["sideways"])


def test_frames_with_a_block_off_the_table_are_left_out():
    """Four blocks on the table; one fallen 40 m; one past the table's edge; one NaN; one thrown 3 m up."""
    state = np.zeros((5, 4 * env.BLOCK_FEATURES + 2), np.float32)
    blocks = state[:, :24].reshape(5, 4, env.BLOCK_FEATURES)
    blocks[:, :, 0] = [-0.21, -0.07, 0.07, 0.21]
    blocks[:, :, 2] = 0.012
    blocks[1, 2, 2] = -40.0
    blocks[2, 3, 0] = 0.9
    blocks[3, 1, 1] = np.nan
    blocks[4, 0, 2] = 3.0
    state[:, :24] = blocks.reshape(5, 24)
    np.testing.assert_array_equal(estimator.on_table(state, 4), [True, False, False, False, False])
    pred = state[[0, 0, 0, 0, 0]].copy()
    pred[:, 0] += 0.004  # block 0 read 4 mm off in x; the left-out frames' truths are metres away
    e = estimator.errors(pred, state, np.array([0]), np.array([5]), 4, keep=estimator.on_table(state, 4))
    assert e["frames_left_out"] == 4 and e["position_mm"]["frames"] == 4  # one frame, four blocks
    np.testing.assert_allclose(e["position_mm"]["mean"], 1.0, atol=1e-3)  # (4 + 0 + 0 + 0) / 4
    assert e["position_mm_first_step"]["frames"] == 1
    every = estimator.errors(pred[[0, 1, 2, 4]], state[[0, 1, 2, 4]], np.array([0]), np.array([4]), 4)
    assert every["position_mm"]["mean"] > 1000.0  # without `keep` the fallen blocks swamp the mean


def test_fit_stops_at_its_deadline():
    """A deadline already past: the two timing calls and one more, not the 10,000 planned steps."""
    import time
    images, state = squares(64, 0)
    cfg = tiny(cnn_channels=(8, 8))
    res = estimator.fit(jax.random.PRNGKey(0), cfg, estimator.EstimatorConfig(steps=10000, batch=8, steps_per_call=5),
                        images, state, estimator.state_norm(state), deadline=time.time() - 1.0)
    assert res["steps"] == 15, res["steps"]


def test_fit_stops_where_it_diverges_and_keeps_the_sane_params():
    """A learning rate of 30 blows the loss up within a few steps: the fit stops there and returns params of a
    sane loss, not the blown-up ones; a sane rate runs to the end."""
    images, state = squares(64, 0)
    cfg, norm = tiny(cnn_channels=(8, 8)), estimator.state_norm(state)
    l1 = lambda p: np.abs((estimator.predict(p, cfg, norm, images) - state) / norm["std"]).mean()  # the fit's loss
    run = lambda lr, steps: estimator.fit(jax.random.PRNGKey(0), cfg, estimator.EstimatorConfig(
        steps=steps, batch=64, lr=lr, warmup=1), images, state, norm)
    ok, bad = run(1e-3, 6), run(30.0, 400)
    assert ok["diverged_at"] is None and ok["steps"] == 6
    assert bad["diverged_at"] is not None and bad["steps"] == bad["diverged_at"] < 400, bad["steps"]
    assert l1(bad["params"]) < 2 * min(bad["loss"]), (l1(bad["params"]), bad["loss"])


def test_frame_groups_as_constructed():
    """One episode of 4 frames, one block: at its start; carried in the right gripper; dropped on another block;
    set down in a box. The left gripper stays far; the right one is 6 cm off in the last frame."""
    state = np.zeros((4, S), np.float32)
    state[:, :3] = [[0.2, 0.0, 0.02], [0.25, 0.0, 0.10], [0.30, 0.1, 0.05], [0.35, 0.2, 0.02]]
    pose = np.zeros((4, 26), np.float32)
    pose[:, :3] = [-0.5, 0.0, 0.3]  # left tcp
    pose[:, 13:16] = [[0.2, 0.0, 0.3], [0.25, 0.0, 0.12], [0.5, 0.1, 0.3], [0.35, 0.2, 0.08]]  # right tcp
    g = estimator.frame_groups(state, pose, np.array([0]), np.array([4]), 1)
    got = {k: v[:, 0].tolist() for k, v in g.items()}
    assert got == {"at_start": [True, False, False, False], "near_tcp": [False, True, False, False],
                   "lifted": [False, False, True, False], "moved": [False, False, False, True],
                   "arm_within_8cm": [False, True, False, True],
                   "at_start_arm_far": [True, False, False, False]}, got



def test_hold_still_reads_the_composed_policy_or_the_first_estimate(composed):
    """A hold of ~0 reads every step's estimate: the chunk equals the composed policy's own; a hold of 100 m
    reads each block where the first step's (t-1) estimate put it, the flags still from each step."""
    d, ds, _, _ = composed
    params, cfg, norm = saved.load(d / "composed.npz")
    obs = base.view({k: jnp.asarray(ds.arrays[k][3:5]) for k in ("pose", "images")}, act_policy.reads(cfg))
    nan = jnp.full((1, env.BLOCK_FEATURES), jnp.nan)
    seen, first = perceive.hold_still(params, cfg, norm, obs, nan, 1e-9)  # (2, S) readings
    wrapped = perceive.policy(cfg, hold=1e-9)  # the wrapper: its state policy fed the held readings
    chunk, state = wrapped.infer(params, norm, obs, wrapped.init_state(env.EnvConfig(task="single")), key=None)
    np.testing.assert_allclose(chunk, act.infer(params, cfg, norm, obs), rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(state["first"], first)
    held, first2 = perceive.hold_still(params, cfg, norm, obs, nan, 100.0)
    np.testing.assert_allclose(first, first2)
    np.testing.assert_allclose(held[1, :env.BLOCK_FEATURES], seen[0, :env.BLOCK_FEATURES], rtol=1e-6)
    np.testing.assert_allclose(held[:, env.BLOCK_FEATURES:], seen[:, env.BLOCK_FEATURES:])
    assert np.abs(np.asarray(seen[1] - seen[0])).max() > 1e-4  # the two steps read differently
    with pytest.raises(ValueError, match="only a policy reading a state estimator"):
        perceive.policy(tiny(use_images=False), hold=0.04)


def test_tracked_reads_the_first_estimate_then_the_arms(composed):
    """The track reads both history steps of the first step as the estimator reads its images (denormalised), and
    a later step with other images as that first reading: blocks no gripper holds stay where first seen."""
    from ptejax.policies import track
    d, ds, _, _ = composed
    params, cfg, norm = saved.load(d / "composed.npz")
    frames = [base.view({k: jnp.asarray(ds.arrays[k][i]) for k in ("pose", "images")}, act_policy.reads(cfg)) for i in (3, 4)]
    want = estimator.predict(*estimator.load(d / "est.npz")[:3], ds.arrays["images"][3:4])[0]  # (S,) raw
    n = (cfg.state_dim - 2) // env.BLOCK_FEATURES
    trk = track.init(n, env.BLOCK_FEATURES, cfg.state_dim)
    tcfg = track.TrackConfig(grip_lo=0.98, grip_hi=0.99)
    first = base.history(frames[0], frames[0])  # the first step: its t-1 is the same reset frame
    seen, trk = perceive.tracked(params, cfg, norm, tcfg, trk, first)
    np.testing.assert_allclose(seen, np.stack([want, want]), rtol=1e-4, atol=1e-4)
    seen2, _ = perceive.tracked(params, cfg, norm, tcfg, trk, base.history(frames[0], frames[1]))
    np.testing.assert_allclose(seen2, np.stack([want, want]), rtol=1e-4, atol=1e-4)
    wrapped = perceive.policy(cfg, track=tcfg)
    assert wrapped.reads == ("pose", "images") and wrapped.policy.reads == ("pose", "state")  # the inner: no images
    chunk, state = wrapped.infer(params, norm, first, wrapped.init_state(env.EnvConfig(task="single")), key=None)
    np.testing.assert_allclose(chunk, act.infer(params, perceive.inner(cfg), norm, {"pose": first["pose"], "state": seen}))
    assert chunk.shape == (cfg.chunk, 26) and np.isfinite(np.asarray(chunk)).all()
    np.testing.assert_allclose(state["track"].last, want, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="one or the other"):
        perceive.policy(cfg, hold=0.05, track=track.TrackConfig())


def test_compose_records_its_hold(composed, tmp_path):
    d, _, _, _ = composed
    saved.compose(d / "state.npz", d / "est.npz", tmp_path / "held.npz", hold=0.04)
    assert saved.hold(tmp_path / "held.npz") == 0.04 and saved.hold(d / "composed.npz") == 0.0
    assert saved.hold(d / "state.npz") == 0.0
    with pytest.raises(ValueError, match="hold=-1.0: expected a finite distance"):
        saved.compose(d / "state.npz", d / "est.npz", tmp_path / "bad.npz", hold=-1.0)
    # the rollout spec every script builds from a saved policy reads as the policy was measured unless told
    from ptejax.policies import track
    _, cfg, _ = saved.load(tmp_path / "held.npz")
    assert saved.spec(tmp_path / "held.npz", cfg) == perceive.policy(cfg, hold=0.04)
    assert saved.spec(tmp_path / "held.npz", cfg, hold=0.0) == act_policy.ACTPolicy(cfg)  # the composed model itself
    with pytest.raises(ValueError, match="hold=nan: expected a finite distance"):
        saved.spec(tmp_path / "held.npz", cfg, hold=float("nan"))
    tcfg = track.TrackConfig(radius=0.05)
    saved.compose(d / "state.npz", d / "est.npz", tmp_path / "tracked.npz", tracking=tcfg)
    assert saved.tracking(tmp_path / "tracked.npz") == tcfg and saved.tracking(tmp_path / "held.npz") is None
    assert saved.spec(tmp_path / "tracked.npz", cfg) == perceive.policy(cfg, track=tcfg)
    assert saved.spec(tmp_path / "tracked.npz", cfg, hold=0.06) == perceive.policy(cfg, hold=0.06)
    assert saved.reader(saved.spec(tmp_path / "tracked.npz", cfg))["track"]["radius"] == 0.05
    with pytest.raises(ValueError, match="one or the other"):
        saved.compose(d / "state.npz", d / "est.npz", tmp_path / "bad.npz", hold=0.04, tracking=tcfg)
    before = checkpoint.read(tmp_path / "held.npz")[0]
    saved.set_reader(tmp_path / "held.npz", tracking=tcfg)  # the reader changes, the weights do not
    assert saved.spec(tmp_path / "held.npz", cfg) == perceive.policy(cfg, track=tcfg)
    after = checkpoint.read(tmp_path / "held.npz")[0]
    assert after.keys() == before.keys() and all(np.array_equal(after[k], before[k]) for k in before)
    with pytest.raises(checkpoint.CheckpointError, match="not a composed policy"):
        saved.set_reader(d / "state.npz", hold=0.05)


@pytest.mark.slow  # one rendered four-block reset compile
def test_shipped_four_block_camera_policy_reads_the_blocks_and_heads_for_the_first():
    """assets/policy_four_camera: the four-block state policy reading the estimator, with its track; at fresh
    resets (rendered here, on the CPU) it reads the blocks to a few millimetres, and the chunk it
    predicts from that reading ends with a hand over block 0, as the state policy's does from the true state."""
    from pathlib import Path
    root = Path(__file__).resolve().parents[1]
    params, cfg, norm = saved.load(root / "assets" / "policy_four_camera")
    from ptejax.policies import track
    assert cfg.state_from_images and cfg.state_dim == 26 and saved.hold(root / "assets" / "policy_four_camera") == 0.0
    assert saved.tracking(root / "assets" / "policy_four_camera") == track.TrackConfig()
    sys_ = env.make(env.EnvConfig(task="four", image_hw=cfg.image_hw))
    spec = saved.spec(root / "assets" / "policy_four_camera", cfg)

    def start(key, cond):
        o = env.reset(sys_, key, cond).obs
        p = base.history(*[base.view(o, spec.reads)] * 2)  # the first step's history
        seen, _ = perceive.tracked(params, cfg, norm, spec.track, track.init(4, env.BLOCK_FEATURES, cfg.state_dim), p)
        chunk, _ = spec.infer(params, norm, p, spec.init_state(sys_.cfg), key=key)  # (k, 26)
        blocks = lambda s: s[:24].reshape(4, env.BLOCK_FEATURES)[:, :3]
        return blocks(seen[1]), blocks(o["state"]), chunk[-1]

    seen, true, end = jax.jit(jax.vmap(start))(jax.random.split(jax.random.PRNGKey(7), 8), jnp.arange(8) % 4)
    err = np.linalg.norm(np.asarray(seen) - np.asarray(true), axis=-1) * 1000  # (8, 4) mm
    assert np.median(err) < 6 and err.max() < 20, err  # 3.4 and 10.3 mm with the DAgger round-1 estimator (reset specialist: 2.5 mm median on 1,024 resets)
    hands = np.stack([np.asarray(end)[:, 0:2], np.asarray(end)[:, 13:15]], 1)  # (8, 2 arms, xy)
    dist = np.linalg.norm(hands - np.asarray(true)[:, None, 0, :2], axis=2).min(1)
    assert (dist < 0.03).sum() >= 6, dist

"""Training end to end on CPU: loss falls, kill + resume == uninterrupted, checkpoints, NaN stop, 4-device DP.

The runs share one compiled tiny step (same model, optimiser and batch): fit's settings that are
not static (log/ckpt cadence, stop_at, eval hook) vary freely between the tests.
"""
import collections
import csv
import dataclasses
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.util import checkpoint, keys, runlog
from ptejax.nn import optim
from ptejax.data import datasets
from ptejax.policies import act, saved
from ptejax.training import train

ROOT = Path(__file__).resolve().parents[1]
CFG = act.preset("tiny", state_dim=7, image_hw=(16, 16), **act.runtime("fused", bf16=False))
OCFG = optim.AdamWConfig(lr=2e-3, warmup_steps=10, total_steps=150)
TCFG = train.TrainConfig(steps=150, batch=16, log_every=10, ckpt_every=1000)


def fit(ds, out, **kw):
    """train.fit with the shared tiny settings; TrainConfig fields and fit kwargs by keyword."""
    fields = {f.name for f in dataclasses.fields(train.TrainConfig)}
    tcfg = dataclasses.replace(TCFG, **{k: v for k, v in kw.items() if k in fields})
    rest = {k: v for k, v in kw.items() if k not in fields}
    return train.fit(ds, rest.pop("cfg", CFG), OCFG, tcfg, out, progress=False, log=lambda *_: None, **rest)


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small on-disk dataset with images at the tiny preset's resolution."""
    path = tmp_path_factory.mktemp("data") / "ds"
    w = datasets.DatasetWriter(path, {"task": "synthetic"})
    for i in range(2):
        eps, lengths, seeds = datasets.synthetic(6, t_max=40, state_dim=7, image_hw=(16, 16), seed=i)
        w.add(eps, lengths, seeds)
    w.close()
    return datasets.load(path)


@pytest.fixture(scope="module")
def full_run(dataset, tmp_path_factory):
    """150 steps with an eval hook every 75 steps."""
    out = tmp_path_factory.mktemp("runs") / "full"
    calls = []

    def eval_fn(params, cfg, norm, step):
        calls.append(step)
        return {"param_norm": float(optim.global_norm(params))}

    state = fit(dataset, out, eval_every=75, eval_fn=eval_fn)
    return out, state, calls


@pytest.mark.slow
def test_loss_falls_and_outputs(full_run):
    out, state, calls = full_run
    rows = runlog.read_rows(out / "loss.csv")
    assert [int(r["step"]) for r in rows] == list(range(1, 151))
    l1 = np.array([r["l1"] for r in rows])
    loss = np.array([r["loss"] for r in rows])
    assert l1[-20:].mean() < 0.6 * l1[:10].mean(), (l1[:10].mean(), l1[-20:].mean())
    assert loss[-20:].mean() < 0.6 * loss[:10].mean()
    assert (out / "loss.png").stat().st_size > 1000 and (out / saved.CKPT).exists()
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["model"]["state_dim"] == 7 and meta["config"]["model"]["image_hw"] == [16, 16]
    assert calls == [75, 150] and [r["step"] for r in runlog.read_rows(out / "eval.csv")] == [75, 150]
    assert not (out / saved.BEST).exists()  # the hook reports no "success"
    assert int(state.opt.step) == 150


@pytest.mark.slow
def test_resume_equals_uninterrupted(dataset, tmp_path):
    whole = fit(dataset, tmp_path / "a", stop_at=20)
    fit(dataset, tmp_path / "b", stop_at=10)  # "killed" after step 10
    with pytest.raises(FileExistsError, match=r"already holds a run .*--resume.*--overwrite"):
        fit(dataset, tmp_path / "b", stop_at=20)  # a forgotten --resume
    resumed = fit(dataset, tmp_path / "b", stop_at=20, resume=True, log_every=5)  # cadence may change
    assert int(resumed.opt.step) == 20
    for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    la, lb = runlog.read_rows(tmp_path / "a" / "loss.csv"), runlog.read_rows(tmp_path / "b" / "loss.csv")
    assert [r["loss"] for r in la] == [r["loss"] for r in lb] and len(lb) == 20
    again = fit(dataset, tmp_path / "a", stop_at=20, overwrite=True)  # afresh, same seed
    for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


@pytest.mark.slow
def test_resume_refuses_another_config(dataset, full_run):
    out, _, _ = full_run
    with pytest.raises(checkpoint.CheckpointError, match=r"model\.kl_weight: checkpoint 10\.0, this run 5\.0"):
        fit(dataset, out, resume=True, cfg=dataclasses.replace(CFG, kl_weight=5.0))
    with pytest.raises(checkpoint.CheckpointError, match=r"train\.batch: checkpoint 16, this run 8"):
        fit(dataset, out, resume=True, batch=8)
    with pytest.raises(checkpoint.CheckpointError, match=r"model\.conv_impl: checkpoint 'lax', this run 'mixed'"):
        fit(dataset, out, resume=True, cfg=dataclasses.replace(CFG, conv_impl="mixed"))  # runtime fields count


def first_reads(dataset, start=5):
    """(step s >= start, an action index) such that step s's batch reads that action and no earlier step did."""
    k_train = jax.random.split(keys.stream("train", TCFG.seed))[1]  # as train.fit derives it
    dev = datasets.to_device(dataset)
    seen = lambda s: np.unique(np.asarray(datasets.sample_indices(  # step s's key is fold_in(k_train, s - 1)
        jax.random.split(jax.random.fold_in(k_train, s - 1))[0], dev, TCFG.batch, CFG.chunk, CFG.n_obs)[1]))
    before = np.unique(np.concatenate([seen(s) for s in range(1, start)]))
    for s in range(start, 100):
        new = np.setdiff1d(seen(s), before)
        if len(new):
            return s, new[0]
        before = np.union1d(before, seen(s))
    raise AssertionError("every action was read before step 100")


@pytest.mark.slow
def test_non_finite_loss_stops_keeping_the_last_finite_checkpoint(dataset, tmp_path):
    """A NaN planted where step s's batch first reads it: NonFiniteError at s, the checkpoint before it intact."""
    s, target = first_reads(dataset)
    bad = dataclasses.replace(dataset, arrays={**dataset.arrays, "action": dataset.arrays["action"].copy()})
    bad.arrays["action"][target] = np.nan
    with pytest.raises(train.NonFiniteError, match=rf"at step {s}: stopped; .*ckpt\.npz holds the last finite"):
        fit(bad, tmp_path / "nan", ckpt_every=2, log_every=1)
    like = jax.eval_shape(lambda: train.init_state(jax.random.PRNGKey(0), CFG))
    back, meta = checkpoint.restore(tmp_path / "nan" / saved.CKPT, {"params": like.params, "opt": like.opt})
    assert meta["step"] == (s - 1) // 2 * 2 and all(np.isfinite(x).all() for x in jax.tree.leaves(back))
    rows = runlog.read_rows(tmp_path / "nan" / "loss.csv")
    assert len(rows) == s and np.isnan(rows[-1]["loss"]) and np.isfinite(rows[-2]["loss"])


@pytest.mark.slow
def test_policy_load_and_export(full_run, tmp_path):
    out, state, _ = full_run
    params, cfg, norm = saved.load(out)
    assert cfg == CFG
    for x, y in zip(jax.tree.leaves(state.params), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert set(norm) == {"pose", "state", "action"} and norm["action"]["std"].shape == (26,)
    saved.export(out, tmp_path / "saved.npz")
    p2, cfg2, _ = saved.load(tmp_path / "saved.npz")
    assert cfg2 == cfg and (tmp_path / "saved.npz").stat().st_size < (out / saved.CKPT).stat().st_size / 2
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    saved.export(out, tmp_path / "half.npz", half=True)  # float16 on disk, float32 loaded
    p3, cfg3, _ = saved.load(tmp_path / "half.npz")
    assert cfg3 == cfg
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p3)):
        assert y.dtype == x.dtype
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("name", ["policy", "policy_grasp_pause"])
def test_shipped_policies_still_load(name):
    params, cfg, norm = saved.load(ROOT / "assets" / name)
    assert cfg.d_model == 128 and not cfg.use_images and cfg.state_dim == 8
    assert (cfg.matmul_dtype, cfg.act_dtype, cfg.conv_impl, cfg.fuse_qkv) == ("float32", "float32", "lax", False)
    assert act.count_params(params) > 5e5 and norm["state"]["mean"].shape == (8,)
    obs = {"pose": np.tile(norm["pose"]["mean"], (2, 1)), "state": np.tile(norm["state"]["mean"], (2, 1))}
    chunk = jax.jit(act.infer, static_argnums=1)(params, cfg, norm, obs)
    assert chunk.shape == (25, 26) and np.isfinite(chunk).all()


def test_checkpoint_errors(tmp_path):
    tree = {"params": {"w": np.ones((7, 32), np.float32)}}
    checkpoint.save(tmp_path / "c.npz", tree, {"step": 1})
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        saved.load(tmp_path / "nothing")
    bad = tmp_path / "bad.npz"
    bad.write_bytes((tmp_path / "c.npz").read_bytes()[:200])  # truncated mid-write
    with pytest.raises(checkpoint.CheckpointError, match=r"bad\.npz: unreadable or corrupt"):
        checkpoint.read(bad)
    like = {"params": {"w": jax.ShapeDtypeStruct((9, 32), np.float32)}}
    with pytest.raises(checkpoint.CheckpointError, match=r"params/w: stored float32\[7, 32\], expected float32\[9, 32\]"):
        checkpoint.restore(tmp_path / "c.npz", like)
    with pytest.raises(checkpoint.CheckpointError, match=r"c\.npz: bad model config metadata"):
        saved.load(tmp_path / "c.npz")  # a checkpoint, but no model config


def crafted(path, meta_bytes: bytes, **arrays):
    """An .npz with arbitrary metadata bytes under the checkpoint's META_KEY."""
    np.savez(path, **{checkpoint.META_KEY: np.frombuffer(meta_bytes, np.uint8)}, **arrays)
    return path


@pytest.mark.parametrize("meta,match", [
    (b"{not json", r"metadata is not JSON"),
    (b"\xff\xfe{}", r"metadata is not UTF-8"),
    (b"[1, 2]", r"metadata is a JSON list, expected an object"),
    (json.dumps({"format": "ptejax-ckpt", "version": 1}).encode(), r"metadata has no valid 'signature'"),
    (json.dumps({"format": "ptejax-ckpt", "version": 1, "signature": {"w": "f32"}}).encode(), r"metadata has no valid 'signature'"),
    (json.dumps({"format": "other", "version": 1, "signature": {}}).encode(), r"format 'other' version 1"),
])
def test_crafted_metadata_raises_checkpoint_error(tmp_path, meta, match):
    path = crafted(tmp_path / "x.npz", meta, w=np.zeros(2, np.float32))
    with pytest.raises(checkpoint.CheckpointError, match=r"x\.npz: " + match):
        checkpoint.read(path)
    with pytest.raises(checkpoint.CheckpointError):
        saved.load(path)


def test_not_a_checkpoint_at_all(tmp_path):
    np.save(tmp_path / "bare.npy", np.zeros(3))
    (tmp_path / "text.npz").write_text("hello")
    for name in ("bare.npy", "text.npz"):
        with pytest.raises(checkpoint.CheckpointError, match="unreadable or corrupt"):
            checkpoint.read(tmp_path / name)
    crafted(tmp_path / "nometa.npz", b"", w=np.zeros(2))
    np.savez(tmp_path / "plain.npz", w=np.zeros(2))
    with pytest.raises(checkpoint.CheckpointError, match="not a ptejax checkpoint"):
        checkpoint.read(tmp_path / "plain.npz")


def test_checkpoint_round_trip_is_exact_and_cleans_stale_temp_files(tmp_path):
    tree = {"a": {"w": np.arange(6, dtype=np.float32).reshape(2, 3)},
            "opt": optim.init({"x": np.ones(2)}), "l": [np.int32(3), np.zeros((0, 2), np.float32)]}
    stale = [tmp_path / ".c.npz.abc123.tmp", tmp_path / ".c.json.x.tmp"]  # what a SIGKILL mid-write leaves
    for p in stale:
        p.write_bytes(b"partial")
    (tmp_path / ".other.npz.k.tmp").write_bytes(b"not ours")
    checkpoint.save(tmp_path / "c.npz", tree, {"step": 3})
    back, meta = checkpoint.restore(tmp_path / "c.npz", tree)
    assert meta["step"] == 3 and jax.tree.structure(back) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(back)):
        np.testing.assert_array_equal(x, y)
    assert sorted(os.listdir(tmp_path)) == [".other.npz.k.tmp", "c.json", "c.npz"]


SIGTERM_SCRIPT = textwrap.dedent("""
    import os, signal, sys, time
    from ptejax.util import io
    from ptejax.training import train
    def write(f):
        f.write(b"half a checkpoint")
        f.flush()
        os.kill(os.getpid(), signal.SIGTERM)  # killed mid-write, as `timeout` does at a job's limit
        time.sleep(30)
    with train.sigterm_raises():
        io.atomic_write(sys.argv[1], write, binary=True)
""")


@pytest.mark.slow
def test_sigterm_mid_write_leaves_no_temp_file(tmp_path):
    res = subprocess.run([sys.executable, "-c", SIGTERM_SCRIPT, str(tmp_path / "ckpt.npz")], cwd=ROOT,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert res.returncode != 0 and "KeyboardInterrupt" in res.stderr
    assert os.listdir(tmp_path) == []


def test_bad_training_values_are_refused():
    for kw, match in [({"steps": -5}, r"steps=-5: expected an integer >= 1"),
                      ({"batch": 0}, r"batch=0: expected an integer >= 1"),
                      ({"log_every": 0}, r"log_every=0: expected an integer >= 1"),
                      ({"ckpt_every": 0}, r"ckpt_every=0"), ({"eval_every": -1}, r"eval_every=-1"),
                      ({"aug_shift": -2}, r"aug_shift=-2"),
                      ({"steps_per_call": 4, "log_every": 10}, r"log_every=10 is not a multiple of steps_per_call=4")]:
        with pytest.raises(ValueError, match=match):
            train.TrainConfig(**kw)


def run_script(*argv, timeout=300):
    """Run experiments/train_act.py in a subprocess; (exit code, stderr)."""
    res = subprocess.run([sys.executable, "experiments/train_act.py", *argv], cwd=ROOT, capture_output=True,
                         text=True, timeout=timeout, env={**os.environ, "PYTHONPATH": str(ROOT)})
    return res.returncode, res.stderr


@pytest.mark.slow
@pytest.mark.parametrize("flags,match", [(["--lr", "nan"], "argument --lr: invalid float value: 'nan' (allowed: a finite number > 0)"),
                                         (["--batch", "0"], "argument --batch: invalid int value: '0' (allowed: an integer >= 1)"),
                                         (["--steps", "-5"], "argument --steps: invalid int value: '-5' (allowed: an integer >= 1)"),
                                         (["--log-every", "0"], "argument --log-every"), (["--ckpt-every", "0"], "argument --ckpt-every")])
def test_cli_refuses_bad_flags_in_one_line(tmp_path, flags, match):
    code, err = run_script("--data", str(tmp_path / "nodata"), "--out", str(tmp_path / "run"), *flags)
    assert code == 2 and match in err.strip().splitlines()[-1], err[-2000:]
    assert not (tmp_path / "run").exists()


DP_SCRIPT = textwrap.dedent("""
    import json, jax, numpy as np
    from ptejax.nn import optim
    from ptejax.data import datasets
    from ptejax.policies import act
    from ptejax.training import train
    assert len(jax.devices()) == 4
    cfg = act.preset("tiny", state_dim=7, use_images=False)  # state-only: half the compile time
    eps, lengths, _ = datasets.synthetic(6, t_max=30, state_dim=7)
    ds = datasets.from_episodes(eps, lengths)
    host = jax.device_get(train.init_state(jax.random.PRNGKey(0), cfg))
    ocfg = optim.AdamWConfig(lr=1e-3)
    out = {}
    for n in (1, 4):
        mesh = train.make_mesh(jax.devices()[:n])
        rep = train.replicated(mesh)
        state, dev = jax.device_put(host, rep), datasets.to_device(ds, rep)
        step = train.jit_train_step.lower(state, dev, jax.random.PRNGKey(1), cfg=cfg, ocfg=ocfg,
                                          batch_size=16, mesh=mesh).compile()
        text = step.as_text()
        metrics = []
        for i in range(3):
            state, m = step(state, dev, jax.random.PRNGKey(i))
            metrics.append({k: float(v) for k, v in m.items()})
        out[n] = {"metrics": metrics, "all_reduce": "all-reduce" in text,
                  "devices": len(state.params["head"]["w"].sharding.device_set)}
    print(json.dumps(out))
""")


@pytest.mark.slow
@pytest.mark.e2e
def test_data_parallel_4_devices_same_loss():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", DP_SCRIPT], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    one, four = out["1"], out["4"]
    assert four["devices"] == 4 and four["all_reduce"] and one["devices"] == 1
    # Loss (and grad norm) of 3 successive steps: steps 2 and 3 also see the all-reduced updates.
    # (Params are not compared elementwise: Adam's first steps move a near-zero-gradient leaf by
    # ~lr * sign(g), so float reduction-order noise flips those.)
    for m1, m4 in zip(one["metrics"], four["metrics"]):
        for k in ("loss", "l1", "kl", "grad_norm"):
            np.testing.assert_allclose(m4[k], m1[k], rtol=1e-5, atol=1e-5, err_msg=k)


@pytest.mark.slow
def test_heldout_l1_trained_beats_untrained(full_run, tmp_path):
    """tools/heldout_l1.py: the trained tiny policy's open-loop chunk error is well below an untrained one's."""
    out, _, _ = full_run
    ds_dir = tmp_path / "held"
    w = datasets.DatasetWriter(ds_dir, {"task": "synthetic"})
    eps, lengths, seeds = datasets.synthetic(6, t_max=40, state_dim=7, image_hw=(16, 16), seed=0)
    eps["state"][..., :3] += 0.005 * np.arange(40)[None, :, None]  # the block drifts: t = 0 differs from t = 2
    w.add(eps, lengths, seeds)
    w.close()
    saved.export(out, tmp_path / "trained.npz")
    flat, meta = checkpoint.read(tmp_path / "trained.npz")
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    checkpoint.save(tmp_path / "untrained.npz", {"params": act.init(jax.random.PRNGKey(5), CFG)}, meta)

    def run(p, *extra):
        res = subprocess.run([sys.executable, "tools/heldout_l1.py", "--policy", str(p), "--data", str(ds_dir),
                              "--batches", "2", "--batch", "16", "--out", str(tmp_path / "l1.json"), *extra], cwd=ROOT,
                             capture_output=True, text=True, timeout=900, env={**os.environ, "PYTHONPATH": str(ROOT)})
        assert res.returncode == 0, res.stderr[-2000:]
        return json.loads((tmp_path / "l1.json").read_text())

    trained, untrained = run(tmp_path / "trained.npz"), run(tmp_path / "untrained.npz")
    assert trained["examples"] == 32
    assert trained["l1_normalised"] < 0.7 * untrained["l1_normalised"]
    assert trained["chunk"]["position_mm"] < untrained["chunk"]["position_mm"]
    # the auxiliary head's block-position error: a zero head reads every block at the policy's mean state
    seeing = dataclasses.replace(CFG, aux_state_weight=1.0)
    zero = {**saved.load(tmp_path / "trained.npz")[0], "aux_state_head": {"w": np.zeros((CFG.d_model, CFG.state_dim), np.float32),
                                                                            "b": np.zeros(CFG.state_dim, np.float32)}}
    norm = saved.load(tmp_path / "trained.npz")[2]
    checkpoint.save(tmp_path / "zero_head.npz", {"params": zero},
                    {**meta, "config": {**meta["config"], "model": seeing.to_dict()}})
    aux = run(tmp_path / "zero_head.npz", "--batches", "8", "--batch", "64")["aux_block_position_mm"]
    held = datasets.load(ds_dir)
    mean = np.asarray(norm["state"]["mean"])[:3]
    ref = 1000 * np.linalg.norm(held.arrays["state"][:, :3] - mean, axis=1).mean()  # every step, each equally likely
    assert aux["examples"] == 512 and abs(aux["mean"] - ref) < 0.1 * ref, (aux, ref)
    early = run(tmp_path / "trained.npz", "--first-seconds", "1.0")  # 20 Hz: steps 0, 2, ..., 18 of each episode
    assert early["examples"] == 6 * 10 and early["first_seconds"] == 1.0
    early_untrained = run(tmp_path / "untrained.npz", "--first-seconds", "1.0")
    assert early["l1_normalised"] < 0.7 * early_untrained["l1_normalised"]
    assert early["start_chunk_end_mm"]["median"] < early_untrained["start_chunk_end_mm"]["median"]
    early_aux = run(tmp_path / "zero_head.npz", "--first-seconds", "1.0")["aux_block_position_mm"]  # the early examples
    ref0 = 1000 * np.median(np.linalg.norm(held.arrays["state"][held.starts, :3] - mean, axis=1))  # each t = 0
    assert early_aux["examples"] == 60 and abs(early_aux["at_start_median"] - ref0) < 1e-3 * ref0, (early_aux, ref0)


@pytest.mark.slow
def test_warm_start_continues_from_a_policy(full_run, dataset, tmp_path):
    """init_from: step-0 params are the policy's; the loss starts where it ended; a misfit is refused."""
    out, state, _ = full_run
    saved.export(out, tmp_path / "saved.npz")
    warm = fit(dataset, tmp_path / "warm", init_from=tmp_path / "saved.npz", stop_at=10)
    first_full = runlog.read_rows(out / "loss.csv")[0]["l1"]
    first_warm = runlog.read_rows(tmp_path / "warm" / "loss.csv")[0]["l1"]
    assert first_warm < 0.5 * first_full
    assert int(warm.opt.step) == 10
    params, cfg, _ = saved.load(out)
    with pytest.raises(checkpoint.CheckpointError, match="d_model"):
        saved.warm_start(tmp_path / "saved.npz", dataclasses.replace(cfg, d_model=48))
    p, _ = saved.warm_start(tmp_path / "saved.npz", cfg)  # runtime fields (dtype, conv) may differ
    _ = saved.warm_start(tmp_path / "saved.npz", dataclasses.replace(cfg, **act.runtime("reference", bf16=True)))
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(checkpoint.CheckpointError, match="state_dim"):  # a state input of another size
        saved.warm_start(tmp_path / "saved.npz", dataclasses.replace(cfg, state_dim=9))
    blind = dataclasses.replace(cfg, use_state=False)  # no state input: its size has no weights
    meta = checkpoint.read(tmp_path / "saved.npz")[1]
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta["config"]["model"] = blind.to_dict()
    checkpoint.save(tmp_path / "blind.npz", {"params": act.init(jax.random.PRNGKey(1), blind)}, meta)
    saved.warm_start(tmp_path / "blind.npz", dataclasses.replace(blind, state_dim=21))
    eps, lengths, seeds = datasets.synthetic(4, t_max=40, state_dim=11, image_hw=(16, 16), seed=7)  # another task's state
    other = datasets.from_episodes(eps, lengths, seeds)
    seeing = dataclasses.replace(blind, state_dim=11, aux_state_weight=0.5)  # + the auxiliary state head
    p, _ = saved.warm_start(tmp_path / "blind.npz", seeing)
    assert p["aux_state_head"]["w"].shape == (cfg.d_model, 11) and "aux_state_head" not in saved.load(tmp_path / "blind.npz")[0]
    moved = fit(other, tmp_path / "moved", cfg=seeing, init_from=tmp_path / "blind.npz", stop_at=2)
    row = runlog.read_rows(tmp_path / "moved" / "loss.csv")[-1]
    assert int(moved.opt.step) == 2 and np.isfinite(row["loss"]) and row["aux"] > 0
    np.testing.assert_allclose(row["loss"], row["l1"] + cfg.kl_weight * row["kl"] + 0.5 * row["aux"], rtol=1e-5)


# ----------------------------------------------------------------------------- the new step vs the old


def batch_of(cfg, n=4, seed=0):
    """A sampled training batch of n examples for cfg (synthetic data)."""
    eps, lengths, seeds = datasets.synthetic(4, t_max=30, state_dim=cfg.state_dim,
                                         image_hw=cfg.image_hw if cfg.use_images else None, seed=seed)
    return datasets.sample(jax.random.PRNGKey(seed), datasets.to_device(datasets.from_episodes(eps, lengths, seeds)),
                       n, cfg.chunk, cfg.n_obs)


@pytest.mark.slow
def test_fused_step_gives_the_reference_loss_and_gradients():
    """Same params and batch: float32 new == old to rounding; bf16 new (bf16 activations) close to bf16 old."""
    base = act.preset("tiny", state_dim=7, image_hw=(16, 16), dropout=0.0)
    params = act.init(jax.random.PRNGKey(0), base)
    batch = batch_of(base)
    variants = {(s, bf): dataclasses.replace(base, **act.runtime(s, bf)) for s in act.STEPS for bf in (False, True)}
    grad = lambda cfg: jax.value_and_grad(lambda p: train.loss_fn(p, cfg, batch, jax.random.PRNGKey(1))[0])(params)
    out = jax.jit(lambda: {f"{s}_{bf}": grad(cfg) for (s, bf), cfg in variants.items()})()
    flat = lambda g: np.concatenate([np.ravel(x) for x in jax.tree.leaves(g)])
    (l_old, g_old), (l_new, g_new) = out["reference_False"], out["fused_False"]
    np.testing.assert_allclose(l_new, l_old, rtol=1e-5)
    np.testing.assert_allclose(flat(g_new), flat(g_old), rtol=1e-3, atol=1e-6)
    (l_old16, g_old16), (l_new16, g_new16) = out["reference_True"], out["fused_True"]
    for l16 in (l_old16, l_new16):
        assert abs(float(l16) - float(l_old)) < 0.02 * float(l_old)
    for g in (g_old16, g_new16):  # both bf16 steps' gradients point where the float32 one does
        cos = flat(g) @ flat(g_old) / (np.linalg.norm(flat(g)) * np.linalg.norm(flat(g_old)))
        assert cos > 0.99, cos


def matmul_dtypes(cfg) -> collections.Counter:
    """Counts of (op, lhs dtype, rhs dtype) over the dot_generals and convolutions of the lowered train step."""
    import re
    ds = datasets.from_episodes(*datasets.synthetic(2, t_max=30, state_dim=7, image_hw=(16, 16))[:2])
    mesh = train.make_mesh()
    state = jax.eval_shape(lambda: train.init_state(jax.random.PRNGKey(0), cfg))
    text = train.jit_train_step.lower(state, jax.eval_shape(lambda: datasets.to_device(ds)), jax.random.PRNGKey(1),
                                      cfg=cfg, ocfg=OCFG, batch_size=4, mesh=mesh).as_text()
    pat = r"stablehlo\.(dot_general|convolution)[^\n]*?:\s*\(tensor<(?:\d+x)*(\w+)>, tensor<(?:\d+x)*(\w+)>\)"
    return collections.Counter(re.findall(pat, text))


@pytest.mark.slow
def test_fused_bf16_step_runs_the_backward_matmuls_in_bf16():
    """The old bf16 step's backward matmuls take float32 cotangents (TF32 GEMMs on a GPU); the new one's
    only those of its two float32 output layers (action head, mu/logvar: dx and dw each)."""
    f32 = lambda ops: sum(n for (op, lhs, rhs), n in ops.items() if "f32" in (lhs, rhs))
    old = matmul_dtypes(dataclasses.replace(CFG, **act.runtime("reference", bf16=True)))
    new = matmul_dtypes(dataclasses.replace(CFG, **act.runtime("fused", bf16=True)))
    assert f32(old) > 30 and f32(new) <= 4, (old, new)
    assert sum(new.values()) > 30  # the bf16 ones are there


@pytest.mark.slow
def test_scanned_steps_equal_single_steps(tmp_path):
    """steps_per_call=4 (one lax.scan per call) follows the one-step run: same keys, same updates."""
    cfg = act.preset("tiny", state_dim=7, use_images=False)
    eps, lengths, seeds = datasets.synthetic(6, t_max=40, state_dim=7)
    ds = datasets.from_episodes(eps, lengths, seeds)
    runs = {n: fit(ds, tmp_path / f"n{n}", cfg=cfg, steps_per_call=n, steps=8, log_every=4, ckpt_every=4)
            for n in (1, 4)}
    for x, y in zip(jax.tree.leaves(runs[1]), jax.tree.leaves(runs[4])):
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-5, atol=1e-6)
    r1, r4 = (runlog.read_rows(tmp_path / f"n{n}" / "loss.csv") for n in (1, 4))
    assert [r["step"] for r in r4] == list(range(1, 9))
    np.testing.assert_allclose([r["loss"] for r in r4], [r["loss"] for r in r1], rtol=1e-5)
    with pytest.raises(ValueError, match="stop_at=6: expected a positive multiple of steps_per_call=4"):
        fit(ds, tmp_path / "bad", cfg=cfg, steps_per_call=4, steps=8, stop_at=6, log_every=4, ckpt_every=4)


# ----------------------------------------------------------------------------- evaluation and data across jobs


@pytest.mark.slow
def test_eval_hook_closed_loop_writes_eval_csv_and_keeps_the_best(tmp_path):
    """A tiny state policy, 4 short closed-loop episodes every 2 steps: eval.csv's counts and Wilson bounds are those
    of the episodes it ran (rerun and counted here), ckpt_best holds the params of eval.csv's argmax, the plot."""
    from ptejax.sim import env
    from ptejax.pte import executor
    from ptejax.closedloop import evaluate, rollout

    cfg = act.preset("tiny", state_dim=8, use_images=False)  # task single's state
    eps, lengths, seeds = datasets.synthetic(4, t_max=30, state_dim=8)
    ds = datasets.from_episodes(eps, lengths, seeds)
    eval_fn = evaluate.make_eval_fn("single", cfg, episodes=4, seed=0, max_seconds=0.25)
    evaluated = {}  # step -> (params, norm) the hook was given

    def recording(params, cfg_, norm, step):
        evaluated[step] = jax.device_get((params, norm))
        return eval_fn(params, cfg_, norm, step)
    fit(ds, tmp_path / "run", cfg=cfg, stop_at=4, log_every=2, ckpt_every=2, eval_every=2, eval_fn=recording)
    rows = runlog.read_rows(tmp_path / "run" / "eval.csv")
    assert [r["step"] for r in rows] == [2, 4] and all(r["episodes"] == 4 for r in rows)
    params, best_cfg, _ = saved.load(tmp_path / "run" / saved.BEST)
    world, ids = env.make(env.EnvConfig(task="single", max_seconds=0.25)), np.arange(4)
    z = 1.959964  # the 97.5 % normal quantile
    for r in rows:  # each row from the episodes it ran: rerun them (evaluation keys, conditions i % 4) and count
        p, norm = evaluated[r["step"]]
        out = rollout.policy_episodes(world, saved.spec(tmp_path / "run" / saved.BEST, cfg), p, norm,
                                      keys.episodes("select", 0, ids), ids % 4, executor.lanes(np.zeros(4, int), 0.05),
                                      world.cfg.max_steps)
        k, n = int(np.asarray(out["success"]).sum()), 4
        assert (r["successes"], r["success"]) == (k, k / n)
        centre, half = (k + z * z / 2) / (n + z * z), z * np.sqrt(k * (n - k) / n + z * z / 4) / (n + z * z)
        np.testing.assert_allclose([r["success_lo"], r["success_hi"]], [centre - half, centre + half], atol=1e-4)
    best = max(range(len(rows)), key=lambda i: (rows[i]["success"], i))  # the argmax of eval.csv, ties: the later
    meta = checkpoint.read(tmp_path / "run" / saved.BEST)[1]
    assert best_cfg == cfg and meta["step"] == rows[best]["step"] and meta["eval"]["episodes"] == 4
    jax.tree.map(np.testing.assert_array_equal, jax.device_get(params), evaluated[rows[best]["step"]][0])
    assert (tmp_path / "run" / "loss.png").stat().st_size > 1000
    with pytest.raises(ValueError, match="multiple of 4"):
        evaluate.closed_loop(None, None, params, None, 6, 0, 5)


@pytest.mark.slow
@pytest.mark.e2e
def test_collected_data_regenerates_bit_exactly(tmp_path):
    """collect.ensure: a missing dataset is collected, a present one reused, a deleted one regenerated identically."""
    import shutil

    from ptejax.closedloop import collect

    kw = dict(batch=4, image_hw=None, seconds=12.0, progress=False)
    first = collect.ensure(tmp_path / "d", "single", 4, 3, **kw)
    ds1 = datasets.load(tmp_path / "d")
    assert first["n_episodes"] >= 1 and collect.ensure(tmp_path / "d", "single", 4, 3, **kw) == first
    with pytest.raises(ValueError, match="holds another collection"):
        collect.ensure(tmp_path / "d", "single", 4, 4, **kw)
    shutil.rmtree(tmp_path / "d")
    collect.ensure(tmp_path / "d", "single", 4, 3, **kw)
    ds2 = datasets.load(tmp_path / "d")
    assert ds2.fingerprint == ds1.fingerprint  # so a resumed run accepts it (train.restore_state checks this)


@pytest.mark.slow
@pytest.mark.e2e
def test_train_bench_job_on_cpu(tmp_path):
    """jobs/train_bench.sh end to end with tiny sizes: peak, parallel compiles, timed rows, the table."""
    env = {**os.environ, "PYTHONPATH": str(ROOT), "OUT": str(tmp_path / "out"), "R": str(tmp_path / "r"),
           "PATH": f"{Path(sys.executable).parent}:{os.environ['PATH']}",  # `python` is this interpreter
           "ROWS": "tiny:cnn:8:fused:n2:state tiny:cnn:8:reference:state", "STEPS": "4", "PEAK_N": "128", "J": "2",
           "EXTRA": "--episodes 4 --t-max 30", "DEADLINE": "1500", "LIMIT": "700"}
    res = subprocess.run(["bash", "jobs/train_bench.sh"], cwd=ROOT, env=env, capture_output=True, text=True,
                         timeout=1800)
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    rows = {r["name"]: r for r in csv.DictReader(open(tmp_path / "r" / "table.csv"))}
    assert set(rows) == {"tiny-cnn-8-fused-n2-state", "tiny-cnn-8-reference-state"}
    for r in rows.values():
        assert float(r["samples_per_s"]) > 0 and float(r["analytic_gflop_per_step"]) > 0
        assert float(r["compile_s_cold"]) > 0 and np.isfinite(float(r["mfu"]))
    assert (tmp_path / "out" / "results.tgz").exists() and (tmp_path / "out" / "log.txt").exists()


def test_train_bench_job_refuses_a_budget_that_compiles_nothing(tmp_path):
    """A deadline that leaves the compiles under MIN_COMPILE s ends at once, saying so, before any GPU work."""
    env = {**os.environ, "OUT": str(tmp_path / "out"), "R": str(tmp_path / "r"), "DEADLINE": "400", "RESERVE": "230"}
    res = subprocess.run(["bash", "jobs/train_bench.sh"], cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert res.returncode == 2 and "compile budget 80 s < 100 s" in res.stdout, res.stdout[-2000:] + res.stderr[-2000:]
    assert not (tmp_path / "r" / "peak.json").exists()


def test_step_logs_survive_a_resume_and_plot_success(tmp_path):
    log = runlog.StepLog(tmp_path / "eval.csv", 0)
    log.write([{"step": 2, "episodes": 8, "successes": 3, "success": 0.375}])
    log.write([{"step": 4, "episodes": 8, "successes": 5, "success": 0.625}, {"step": 6, "episodes": 8,
                                                                               "successes": 8, "success": 1.0}])
    again = runlog.StepLog(tmp_path / "eval.csv", 4)  # resumed from the step-4 checkpoint: step 6 is redone
    assert [r["step"] for r in runlog.read_rows(tmp_path / "eval.csv")] == [2, 4] and len(again.rows) == 2
    again.write([{"step": 6, "episodes": 8, "successes": 7, "success": 0.875}])
    assert [r["successes"] for r in runlog.read_rows(tmp_path / "eval.csv")] == [3, 5, 7]
    assert runlog.StepLog(tmp_path / "eval.csv", 0).rows == [] and not (tmp_path / "eval.csv").exists()  # afresh
    again.rewrite()
    loss = runlog.StepLog(tmp_path / "loss.csv", 0, runlog.LOG_FIELDS)
    loss.write([{"step": s, "loss": 1 / s, "l1": 1 / s, "kl": 0.0, "grad_norm": 1.0, "lr": 1e-3, "elapsed_s": s}
                for s in range(1, 7)])
    runlog.plot_run(tmp_path)
    assert (tmp_path / "loss.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert runlog.first_non_finite([{"loss": 1.0, "grad_norm": 2.0}, {"loss": 1.0, "grad_norm": float("inf")}]) \
        == {"loss": 1.0, "grad_norm": float("inf")}


def test_best_checkpoint_by_success_survives_a_resume(tmp_path):
    params = {"w": np.ones((2, 2), np.float32)}
    best = train.Best(tmp_path, 0, [])
    best.update({"success": 0.5}, params, 2, {})
    best.update({"success": 0.25}, {"w": np.zeros((2, 2), np.float32)}, 4, {})  # worse: not kept
    best.update({"success": 0.5}, {"w": np.full((2, 2), 2.0, np.float32)}, 6, {})  # a tie: the later step
    flat, meta = checkpoint.read(tmp_path / saved.BEST)
    assert meta["step"] == 6 and meta["eval"] == {"success": 0.5} and (flat["params/w"] == 2).all()
    rows = [{"step": "2", "success": "0.5"}, {"step": "4", "success": "0.25"}]  # eval.csv as read back
    resumed = train.Best(tmp_path, 4, rows)  # resumed at step 4: the step-6 best is redone, so dropped
    assert resumed.value == 0.5 and not (tmp_path / saved.BEST).exists()
    resumed.update({"param_norm": 3.0}, params, 6, {})  # an eval without success keeps nothing
    assert not (tmp_path / saved.BEST).exists()


@pytest.mark.slow
def test_aux_state_loss_is_the_head_error_on_the_state_at_t():
    """aux_state_weight w: loss = the plain loss + w * mean |head(memory[0]) - state_t|, checked in NumPy."""
    cfg0 = act.preset("tiny", use_images=False, use_state=False, state_dim=5)
    cfg = dataclasses.replace(cfg0, aux_state_weight=0.5)
    params = act.init(jax.random.PRNGKey(3), cfg)
    rng = np.random.default_rng(0)
    batch = {"obs": {"pose": rng.normal(size=(3, 2, 26)), "state": rng.normal(size=(3, 2, 5))},  # state t-1 != t
             "action": rng.normal(size=(3, cfg.chunk, 26)), "is_pad": np.zeros((3, cfg.chunk), bool)}
    batch = jax.tree.map(lambda x: jnp.asarray(x, jnp.float32) if x.dtype != bool else jnp.asarray(x), batch)
    key = jax.random.PRNGKey(1)
    loss, m = train.loss_fn(params, cfg, batch, key, train=False)
    plain = {k: v for k, v in params.items() if k != "aux_state_head"}
    loss0, _ = train.loss_fn(plain, cfg0, batch, key, train=False)
    mem = jax.vmap(lambda o, a: act.forward(params, cfg, o, a)["memory"])(batch["obs"], batch["action"])
    head = params["aux_state_head"]
    ref = np.abs(np.asarray(mem)[:, 0] @ np.asarray(head["w"]) + np.asarray(head["b"]) - np.asarray(batch["obs"]["state"][:, 1]))
    np.testing.assert_allclose(float(m["aux"]), ref.mean(), rtol=1e-5)
    np.testing.assert_allclose(float(loss), float(loss0) + 0.5 * ref.mean(), rtol=1e-5)


def test_train_time_subtracts_only_the_evaluations_before(tmp_path):
    # 10 s of training per 100 steps; evaluations at steps 100 (7 s) and 200 (3 s), logged after them
    rows = [{"step": 100, "elapsed_s": 10.0}, {"step": 200, "elapsed_s": 27.0}, {"step": 300, "elapsed_s": 40.0}]
    evals = [{"step": 100, "elapsed_s": 17.0, "eval_s": 7.0}, {"step": 200, "elapsed_s": 30.0, "eval_s": 3.0}]
    lt, et = runlog.train_time(rows, evals)
    np.testing.assert_allclose(lt, [10, 20, 30])
    np.testing.assert_allclose(et, [10, 20])


def test_train_time_sums_resumed_legs():
    # leg 1: steps 100-200, 25 s with an 5 s evaluation at 200; leg 2 (--resume): elapsed_s restarts
    rows = [{"step": 100, "elapsed_s": 10.0}, {"step": 200, "elapsed_s": 20.0},
            {"step": 300, "elapsed_s": 12.0}, {"step": 400, "elapsed_s": 22.0}]
    evals = [{"step": 200, "elapsed_s": 25.0, "eval_s": 5.0}, {"step": 400, "elapsed_s": 26.0, "eval_s": 4.0}]
    lt, et = runlog.train_time(rows, evals)
    np.testing.assert_allclose(lt, [10, 20, 32, 42])  # leg 2 starts after leg 1's 25 s less its 5 s evaluation
    np.testing.assert_allclose(et, [20, 42])


def test_curve_gap_compares_only_the_steps_both_logged():
    # a logged every 10 steps, b every 20; on their shared steps 0, 20, 40 b is 2, 4, 5 and a is 1 % and 10 % off
    a = (np.arange(0, 50, 10), np.array([2.0, 9.0, 4.04, 9.0, 5.5]))
    b = (np.array([0, 20, 40]), np.array([2.0, 4.0, 5.0]))
    g = runlog.curve_gap(a, b)
    assert g["steps"] == 3
    np.testing.assert_allclose([g["max_rel"], g["mean_rel"]], [0.1, 0.11 / 3])
    with pytest.raises(ValueError, match="no logged step"):
        runlog.curve_gap((np.array([1]), np.array([1.0])), (np.array([2]), np.array([1.0])))


@pytest.mark.slow  # one four-block env compile (~30 s)
def test_shipped_four_block_policy_heads_for_the_first_block():
    """assets/policy_four_state: per-block state tokens; from a fresh four-block reset the chunk it predicts
    ends with a hand over block 0 (the block the demonstrator takes first), the start it used to miss."""
    from ptejax.sim import env
    from ptejax.policies import act_policy, base
    params, cfg, norm = saved.load(ROOT / "assets" / "policy_four_state")
    assert cfg.state_dim == 26 and cfg.state_block_features == 6 and not cfg.use_images
    sys_ = env.make(env.EnvConfig(task="four"))
    keys = jax.random.split(jax.random.PRNGKey(7), 8)

    def start(key, cond):
        obs = base.view(env.reset(sys_, key, cond).obs, act_policy.reads(cfg))
        chunk = act.infer(params, cfg, norm, jax.tree.map(lambda x: jnp.stack([x, x]), obs))  # (k, 26)
        return chunk[-1], obs["state"][:3]

    end, block0 = jax.jit(jax.vmap(start))(keys, jnp.arange(8) % 4)
    hands = np.stack([np.asarray(end)[:, 0:2], np.asarray(end)[:, 13:15]], 1)  # (8, 2 arms, xy)
    dist = np.linalg.norm(hands - np.asarray(block0)[:, None, :2], axis=2).min(1)  # the nearer hand
    assert (dist < 0.03).sum() >= 7, dist  # the one-token model of the same call: 2 of 8 beyond 7 cm


@pytest.mark.slow  # one rendered single-block reset compile (~15 s)
def test_shipped_camera_policy_reads_the_block_from_its_images():
    """assets/policy_image: images + arm pose, no privileged state; at fresh resets (rendered here, on the
    CPU) its training-only auxiliary head reads the block's position far closer than the training mean
    does, though not within the 5 mm a grasp needs (about 3 cm at rest: docs/results.md)."""
    from ptejax.sim import env
    params, cfg, norm = saved.load(ROOT / "assets" / "policy_image")
    assert cfg.use_images and not cfg.use_state and cfg.aux_state_weight > 0
    sys_ = env.make(env.EnvConfig(task="single", image_hw=cfg.image_hw))

    def read(key, cond):
        o = env.reset(sys_, key, cond).obs
        obs = {"pose": datasets.normalize(norm, "pose", jnp.stack([o["pose"]] * 2)), "images": jnp.stack([o["images"]] * 2)}
        seen = datasets.unnormalize(norm, "state", act.aux_state(params, cfg, act.forward(params, cfg, obs)["memory"]))
        return seen[:3], o["state"][:3]

    seen, true = jax.jit(jax.vmap(read))(jax.random.split(jax.random.PRNGKey(7), 8), jnp.arange(8) % 4)
    err = np.linalg.norm(np.asarray(seen) - np.asarray(true), axis=1)  # (8,) m
    prior = np.linalg.norm(np.asarray(norm["state"]["mean"][:3]) - np.asarray(true), axis=1)  # a head that sees nothing
    assert np.median(err) < 0.06 and np.median(err) < 0.3 * np.median(prior), (err, prior)


def test_loop_cadence_of_single_runs_and_replicas():
    """train.due (both training loops' cadence): logs at log_every, evaluates at eval_every, checkpoints at
    ckpt_every and at the end, and logs whenever it evaluates or checkpoints."""
    tcfg = train.TrainConfig(steps=100, batch=2, log_every=10, ckpt_every=30, eval_every=25)
    table = {d: train.due(tcfg, d, 100, True) for d in (10, 20, 25, 30, 50, 60, 75, 99, 100)}
    assert table == {10: (True, False, False), 20: (True, False, False), 25: (True, True, False),
                     30: (True, False, True), 50: (True, True, False), 60: (True, False, True),
                     75: (True, True, False), 99: (False, False, False), 100: (True, True, True)}
    assert train.due(tcfg, 25, 100, False) == (False, False, False)  # no eval_fn: nothing due at 25
    assert train.due(tcfg, 73, 73, False) == (True, False, True)  # the run's end checkpoints

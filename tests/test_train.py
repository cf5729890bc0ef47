"""Training end to end on CPU: loss falls, kill + resume == uninterrupted, checkpoints, 4-device DP."""
import csv
import dataclasses
import importlib.util
import json
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from ptejax import act, checkpoint, data, train

ROOT = Path(__file__).resolve().parents[1]


def script(name):
    """Import experiments/<name>.py as a module."""
    spec = importlib.util.spec_from_file_location(name, ROOT / "experiments" / f"{name}.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


train_act = script("train_act")


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    """A small on-disk dataset with images at the tiny preset's resolution."""
    path = tmp_path_factory.mktemp("data") / "ds"
    w = data.DatasetWriter(path, {"task": "synthetic"})
    for i in range(2):
        eps, lengths, seeds = data.synthetic(6, t_max=40, state_dim=7, image_hw=(16, 16), seed=i)
        w.add(eps, lengths, seeds)
    w.close()
    return str(path)


def args(ds, out, *extra):
    """CLI for a tiny run; every test uses the same schedule so one compiled step serves all."""
    return ["--data", ds, "--out", str(out), "--preset", "tiny", "--steps", "150", "--batch", "16",
            "--lr", "2e-3", "--warmup", "10", "--log-every", "10", "--ckpt-every", "1000",
            "--no-progress", *extra]


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def full_run(dataset, tmp_path_factory):
    """150 steps with an eval hook every 75 steps."""
    out = tmp_path_factory.mktemp("runs") / "full"
    calls = []

    def eval_fn(params, cfg, norm, step):
        calls.append(step)
        return {"param_norm": float(jax.numpy.sqrt(sum((x**2).sum() for x in jax.tree.leaves(params))))}

    state = train_act.main(args(dataset, out, "--eval-every", "75"), eval_fn=eval_fn)
    return out, state, calls


def test_loss_falls_and_outputs(full_run):
    out, state, calls = full_run
    rows = read_csv(out / "loss.csv")
    assert [int(r["step"]) for r in rows] == list(range(1, 151))
    l1 = np.array([float(r["l1"]) for r in rows])
    loss = np.array([float(r["loss"]) for r in rows])
    assert l1[-20:].mean() < 0.6 * l1[:10].mean(), (l1[:10].mean(), l1[-20:].mean())
    assert loss[-20:].mean() < 0.6 * loss[:10].mean()
    assert (out / "loss.png").stat().st_size > 1000 and (out / "ckpt" / "ckpt.npz").exists()
    meta = json.loads((out / "config.json").read_text())
    assert meta["config"]["model"]["state_dim"] == 7 and meta["config"]["model"]["image_hw"] == [16, 16]
    assert calls == [75, 150] and len(read_csv(out / "eval.csv")) == 2
    assert int(state.opt.step) == 150


def test_resume_equals_uninterrupted(dataset, tmp_path):
    whole = train_act.main(args(dataset, tmp_path / "a", "--stop-at", "20"))
    train_act.main(args(dataset, tmp_path / "b", "--stop-at", "10"))  # "killed" after step 10
    with pytest.raises(FileExistsError, match=r"already holds a run .*--resume.*--overwrite"):
        train_act.main(args(dataset, tmp_path / "b", "--stop-at", "20"))  # a forgotten --resume
    resumed = train_act.main(args(dataset, tmp_path / "b", "--stop-at", "20", "--resume"))
    assert int(resumed.opt.step) == 20
    for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(resumed)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    la, lb = read_csv(tmp_path / "a" / "loss.csv"), read_csv(tmp_path / "b" / "loss.csv")
    assert [r["loss"] for r in la] == [r["loss"] for r in lb] and len(lb) == 20
    again = train_act.main(args(dataset, tmp_path / "a", "--stop-at", "20", "--overwrite"))  # afresh, same seed
    for x, y in zip(jax.tree.leaves(whole), jax.tree.leaves(again)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))


def test_resume_refuses_another_config(dataset, full_run, tmp_path):
    out, _, _ = full_run
    with pytest.raises(checkpoint.CheckpointError, match=r"model\.kl_weight: checkpoint 10\.0, this run 5\.0"):
        train_act.main(args(dataset, out, "--resume", "--kl-weight", "5"))
    with pytest.raises(checkpoint.CheckpointError, match=r"train\.batch: checkpoint 16, this run 8"):
        train_act.main(args(dataset, out, "--resume", "--batch", "8"))  # the last --batch wins


def test_load_policy_and_export(full_run, tmp_path):
    out, state, _ = full_run
    params, cfg, norm = train.load_policy(out)
    assert cfg == act.preset("tiny", state_dim=7, image_hw=(16, 16))
    for x, y in zip(jax.tree.leaves(state.params), jax.tree.leaves(params)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    assert set(norm) == {"pose", "state", "action"} and norm["action"]["std"].shape == (26,)
    train.export_policy(out, tmp_path / "policy.npz")
    p2, cfg2, _ = train.load_policy(tmp_path / "policy.npz")
    assert cfg2 == cfg and (tmp_path / "policy.npz").stat().st_size < (out / train.CKPT).stat().st_size / 2
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p2)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    train.export_policy(out, tmp_path / "half.npz", half=True)  # float16 on disk, float32 loaded
    p3, cfg3, _ = train.load_policy(tmp_path / "half.npz")
    assert cfg3 == cfg
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p3)):
        assert y.dtype == x.dtype
        np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-3, atol=1e-4)


def test_checkpoint_errors(full_run, tmp_path):
    out, _, _ = full_run
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        train.load_policy(tmp_path / "nothing")
    bad = tmp_path / "bad.npz"
    bad.write_bytes((out / train.CKPT).read_bytes()[:5000])  # truncated mid-write
    with pytest.raises(checkpoint.CheckpointError, match=r"bad\.npz: unreadable or corrupt"):
        train.load_policy(bad)
    other = act.preset("tiny", state_dim=9, image_hw=(16, 16))
    like = jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), other))
    msg = r"params/state_proj/w: stored float32\[7, 32\], expected float32\[9, 32\]"
    with pytest.raises(checkpoint.CheckpointError, match=msg):
        checkpoint.restore(out / train.CKPT, {"params": like}, strict=False)


def test_checkpoint_round_trip_is_exact(tmp_path):
    tree = {"a": {"w": np.arange(6, dtype=np.float32).reshape(2, 3)},
            "opt": train.optim.init({"x": np.ones(2)}), "l": [np.int32(3), np.zeros((0, 2), np.float32)]}
    checkpoint.save(tmp_path / "c.npz", tree, {"step": 3})
    back, meta = checkpoint.restore(tmp_path / "c.npz", tree)
    assert meta["step"] == 3 and jax.tree.structure(back) == jax.tree.structure(tree)
    for x, y in zip(jax.tree.leaves(tree), jax.tree.leaves(back)):
        np.testing.assert_array_equal(x, y)
    assert sorted(os.listdir(tmp_path)) == ["c.json", "c.npz"]  # no temp files left behind


DP_SCRIPT = textwrap.dedent("""
    import json, jax, numpy as np
    from ptejax import act, data, optim, train
    assert len(jax.devices()) == 4
    cfg = act.preset("tiny", state_dim=7, use_images=False)  # state-only: half the compile time
    eps, lengths, _ = data.synthetic(6, t_max=30, state_dim=7)
    ds = data.from_episodes(eps, lengths)
    host = jax.device_get(train.init_state(jax.random.PRNGKey(0), cfg))
    ocfg = optim.AdamWConfig(lr=1e-3)
    out = {}
    for n in (1, 4):
        mesh = train.make_mesh(jax.devices()[:n])
        rep = train.replicated(mesh)
        state, dev = jax.device_put(host, rep), data.to_device(ds, rep)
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


def test_data_parallel_4_devices_same_loss():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu"}
    res = subprocess.run([sys.executable, "-c", DP_SCRIPT], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=300)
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


def test_bench_runs_on_cpu_tiny():
    res = script("bench_train").main(["--preset", "tiny", "--batch", "8", "--steps", "2", "--warmup", "1",
                                      "--episodes", "4", "--t-max", "30", "--state-only"])
    assert res["samples_per_s"] > 0 and np.isfinite(res["loss"]) and res["fwd_gflop_per_example"] > 0


def test_heldout_l1_trained_beats_untrained(full_run, dataset, tmp_path):
    """heldout_l1.py: the trained tiny policy's open-loop chunk error is well below an untrained one's."""
    heldout = script("heldout_l1")
    out, _, _ = full_run
    train.export_policy(out, tmp_path / "trained.npz")
    flat, meta = checkpoint.read(tmp_path / "trained.npz")
    _, cfg, _ = train.load_policy(tmp_path / "trained.npz")
    meta = {k: v for k, v in meta.items() if k not in ("format", "version", "signature")}
    checkpoint.save(tmp_path / "untrained.npz", {"params": act.init(jax.random.PRNGKey(5), cfg)}, meta)
    run = lambda p: heldout.main(["--policy", str(p), "--data", dataset, "--batches", "2", "--batch", "16",
                                  "--out", str(tmp_path / "l1.json")])
    trained, untrained = run(tmp_path / "trained.npz"), run(tmp_path / "untrained.npz")
    assert trained["examples"] == 32 and json.loads((tmp_path / "l1.json").read_text())["examples"] == 32
    assert trained["l1_normalised"] < 0.7 * untrained["l1_normalised"]
    assert trained["chunk"]["position_mm"] < untrained["chunk"]["position_mm"]


def test_warm_start_continues_from_a_policy(full_run, dataset, tmp_path):
    """--init-from: step-0 params are the policy's; the loss starts where it ended; a misfit is refused."""
    out, state, _ = full_run
    train.export_policy(out, tmp_path / "policy.npz")
    warm = train_act.main(args(dataset, tmp_path / "warm", "--init-from", str(tmp_path / "policy.npz"),
                               "--stop-at", "10"))
    first_full = float(read_csv(out / "loss.csv")[0]["l1"])
    first_warm = float(read_csv(tmp_path / "warm" / "loss.csv")[0]["l1"])
    assert first_warm < 0.5 * first_full
    assert int(warm.opt.step) == 10
    params, cfg, _ = train.load_policy(out)
    with pytest.raises(checkpoint.CheckpointError, match="d_model"):
        train.warm_params(tmp_path / "policy.npz", act.preset("tiny", state_dim=7, image_hw=(16, 16), d_model=48))
    p, _ = train.warm_params(tmp_path / "policy.npz", cfg)  # runtime fields (dtype, conv) may differ
    _ = train.warm_params(tmp_path / "policy.npz", act.preset("tiny", state_dim=7, image_hw=(16, 16),
                                                              matmul_dtype="bfloat16", conv_impl="im2col"))
    for x, y in zip(jax.tree.leaves(params), jax.tree.leaves(p)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    with pytest.raises(checkpoint.CheckpointError, match="state_dim"):  # a state input of another size
        train.warm_params(tmp_path / "policy.npz", act.preset("tiny", state_dim=9, image_hw=(16, 16)))
    blind = dataclasses.replace(cfg, use_state=False)  # no state input: its size has no weights
    meta = checkpoint.read(tmp_path / "policy.npz")[1]
    meta = {k: v for k, v in meta.items() if k not in ("format", "version", "signature")}
    meta["config"]["model"] = blind.to_dict()
    checkpoint.save(tmp_path / "blind.npz", {"params": act.init(jax.random.PRNGKey(1), blind)}, meta)
    train.warm_params(tmp_path / "blind.npz", dataclasses.replace(blind, state_dim=21))
    other = data.DatasetWriter(tmp_path / "other", {"task": "synthetic"})  # another task's state size
    other.add(*data.synthetic(4, t_max=40, state_dim=11, image_hw=(16, 16), seed=7))
    other.close()
    moved = train_act.main(args(str(tmp_path / "other"), tmp_path / "moved", "--no-state", "--init-from",
                                str(tmp_path / "blind.npz"), "--stop-at", "2"))
    assert int(moved.opt.step) == 2 and np.isfinite(float(read_csv(tmp_path / "moved" / "loss.csv")[-1]["loss"]))

"""K policies in one vmapped program: each replica is the single run of its seed and lr, resumes bit-exactly,
samples only its episodes; bad input is refused in one line.

The replica runs share one compiled K = 2 step (tiny preset, state only); the two single runs compile one
step each (their lrs differ, and the lr of a single run is static).
"""
import dataclasses
import json
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import jax
import numpy as np
import pytest

from ptejax.util import runlog
from ptejax.nn import augment, optim
from ptejax.data import datasets
from ptejax.policies import act, saved
from ptejax.training import replicas, train

CFG = act.preset("tiny", state_dim=7, use_images=False)
OCFG = optim.AdamWConfig(lr=2e-3, warmup_steps=2, total_steps=8)
TCFG = train.TrainConfig(steps=8, batch=8, log_every=4, ckpt_every=4)
REPS = [replicas.Replica(seed=0, lr=2e-3), replicas.Replica(seed=1, lr=1e-3)]
QUIET = dict(progress=False, log=lambda *_: None)
ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def ds():
    """Six short synthetic episodes (state only)."""
    eps, lengths, seeds = datasets.synthetic(6, t_max=40, state_dim=7)
    return datasets.from_episodes(eps, lengths, seeds)


def fit_replicas(ds, root, reps=REPS, tcfg=TCFG, **kw):
    """replicas.fit of `reps` into root/r0, root/r1."""
    return replicas.fit(ds, CFG, OCFG, tcfg, reps, [root / f"r{r}" for r in range(len(reps))], **QUIET, **kw)


@pytest.fixture(scope="module")
def runs(ds, tmp_path_factory):
    """(root, stacked replica state, [single run states]): the replicas and the two single runs they stand for."""
    root = tmp_path_factory.mktemp("replicas")
    calls = []

    def eval_fn(params, cfg, norm, step):  # each replica's own params; "success" picks each one's best
        calls.append(step)
        return {"success": float(optim.global_norm(params)), "head": float(params["head"]["w"][0, 0])}

    state = fit_replicas(ds, root, eval_fn=eval_fn, tcfg=dataclasses.replace(TCFG, eval_every=4))
    assert calls == [4, 4, 8, 8]
    singles = [train.fit(ds, CFG, dataclasses.replace(OCFG, lr=r.lr), dataclasses.replace(TCFG, seed=r.seed),
                         root / f"single{i}", **QUIET) for i, r in enumerate(REPS)]
    return root, jax.device_get(state), [jax.device_get(s) for s in singles]


def zero_grad(path) -> bool:
    """Attention key biases: their true gradient is 0 (softmax ignores a shift shared by all keys), so Adam moves
    them by ~lr * sign(rounding noise) and they are compared only for size."""
    return "['k']['b']" in jax.tree_util.keystr(path)


@pytest.mark.slow
def test_replicas_are_the_single_runs(runs):
    root, state, singles = runs
    for r, single in enumerate(singles):
        mine = replicas.unstack(state, r)
        # the same run: configs, normalisation and dataset identity, as train.fit writes them
        meta = [json.loads((root / d / "config.json").read_text()) for d in (f"r{r}", f"single{r}")]
        assert meta[0]["config"]["train"].pop("eval_every") == 4 and meta[1]["config"]["train"].pop("eval_every") == 0
        assert meta[0] == meta[1]
        a, b = (runlog.read_rows(root / d / "loss.csv") for d in (f"r{r}", f"single{r}"))
        assert [x["step"] for x in a] == list(range(1, 9))
        assert a[0]["loss"] == b[0]["loss"] and a[0]["lr"] == b[0]["lr"]  # step 1: same params, same batch: exact
        # then float rounding: under vmap XLA sums one bias gradient in another order (a few ulps at step 1), and
        # Adam's first steps move near-zero-gradient leaves by ~lr * sign(g); the KL, a difference of nearly equal
        # terms, shows it most
        for name, rtol in (("loss", 2e-6), ("l1", 2e-6), ("kl", 1e-4), ("grad_norm", 1e-5), ("lr", 1e-7)):
            np.testing.assert_allclose([x[name] for x in a], [x[name] for x in b], rtol=rtol, atol=1e-9, err_msg=name)
        assert int(mine.opt.step) == int(single.opt.step) == 8
        for (path, x), y in zip(jax.tree_util.tree_leaves_with_path(single.params), jax.tree.leaves(mine.params)):
            if zero_grad(path):
                assert np.abs(np.asarray(y)).max() < 8 * 2 * REPS[r].lr
            else:
                np.testing.assert_allclose(np.asarray(y), np.asarray(x), rtol=1e-3, atol=1e-5,
                                           err_msg=jax.tree_util.keystr(path))
        # each replica's checkpoint is an ordinary one: its params load as a policy
        params, cfg, _ = saved.load(root / f"r{r}")
        assert cfg == CFG and all(np.array_equal(p, q) for p, q in zip(jax.tree.leaves(params),
                                                                       jax.tree.leaves(mine.params)))
    # the replicas really differ (seed and lr), and the lrs logged are each replica's own
    assert not np.array_equal(replicas.unstack(state, 0).params["head"]["w"], replicas.unstack(state, 1).params["head"]["w"])
    lrs = [runlog.read_rows(root / f"r{r}" / "loss.csv")[-1]["lr"] for r in range(2)]
    assert lrs[0] == pytest.approx(2 * lrs[1])
    # each replica's evaluation saw its own params, and its ckpt_best holds its best by "success"
    for r in range(2):
        ev = runlog.read_rows(root / f"r{r}" / "eval.csv")
        assert [e["step"] for e in ev] == [4, 8]
        assert ev[-1]["head"] == pytest.approx(float(replicas.unstack(state, r).params["head"]["w"][0, 0]))
        best = max(ev, key=lambda e: (e["success"], e["step"]))
        assert json.loads((root / f"r{r}" / saved.BEST).with_suffix(".json").read_text())["step"] == best["step"]


@pytest.mark.slow
def test_replicas_resume_bit_exactly(runs, ds, tmp_path):
    root, state, _ = runs
    fit_replicas(ds, tmp_path, stop_at=4)  # killed after the step-4 checkpoint
    with pytest.raises(FileExistsError, match="already holds a run"):
        fit_replicas(ds, tmp_path)
    resumed = jax.device_get(fit_replicas(ds, tmp_path, resume=True))
    for x, y in zip(jax.tree.leaves(state), jax.tree.leaves(resumed)):
        assert np.array_equal(np.asarray(x), np.asarray(y))
    for r in range(2):
        a, b = (runlog.read_rows(d / f"r{r}" / "loss.csv") for d in (root, tmp_path))
        assert [(x["step"], x["loss"], x["grad_norm"]) for x in a] == [(x["step"], x["loss"], x["grad_norm"]) for x in b]
    # replicas checkpointed at different steps are not resumed together
    mixed = tmp_path.parent / (tmp_path.name + "_mixed")
    shutil.copytree(tmp_path, mixed)
    fit_replicas(ds, mixed / "ahead", stop_at=4)
    shutil.copytree(mixed / "ahead" / "r1", mixed / "r1", dirs_exist_ok=True)  # r1 back at step 4 ...
    shutil.copytree(root / "r0", mixed / "r0", dirs_exist_ok=True)  # ... and r0 at step 8
    with pytest.raises(Exception, match=r"cannot resume the replicas together: .* steps \[4, 8\]"):
        fit_replicas(ds, mixed, resume=True)
    # another lr for replica 1 is another run: refused, naming the field
    other = [REPS[0], dataclasses.replace(REPS[1], lr=5e-4)]
    with pytest.raises(Exception, match="cannot resume.*lr"):
        replicas.fit(ds, CFG, OCFG, TCFG, other, [tmp_path / "r0", tmp_path / "r1"], resume=True, **QUIET)
    # and another episode range too
    sub = [REPS[0], dataclasses.replace(REPS[1], episodes=(0, 3))]
    with pytest.raises(Exception, match="cannot resume.*episodes"):
        replicas.fit(ds, CFG, OCFG, TCFG, sub, [tmp_path / "r0", tmp_path / "r1"], resume=True, **QUIET)


@pytest.mark.slow
def test_a_diverging_replica_stops_alone(ds, runs, tmp_path):
    """One replica's lr blows it up: it stops at its first non-finite loss, the other trains to the end."""
    reps = [REPS[0], dataclasses.replace(REPS[1], lr=1e30)]  # lr still the only traced value: the same program
    with pytest.raises(train.NonFiniteError, match=r"replica 1 .*r1.*: loss .* at step \d+, stopped"):
        fit_replicas(ds, tmp_path, reps)
    bad = runlog.read_rows(tmp_path / "r1" / "loss.csv")
    assert not np.isfinite(bad[-1]["loss"]) or not np.isfinite(bad[-1]["grad_norm"])
    assert all(np.isfinite(r["loss"]) and np.isfinite(r["grad_norm"]) for r in bad[:-1])
    step = lambda d: checkpoint_step(tmp_path / d)
    assert step("r0") == 8 and (step("r1") is None or step("r1") < bad[-1]["step"])
    good = runlog.read_rows(tmp_path / "r0" / "loss.csv")  # replica 0 is untouched by its neighbour
    assert [r["loss"] for r in good] == [r["loss"] for r in runlog.read_rows(runs[0] / "r0" / "loss.csv")]


@pytest.mark.slow
def test_scanned_replica_steps_follow_the_one_step_program(ds, runs, tmp_path):
    """steps_per_call=2 (a lax.scan inside the vmapped call): the same keys, the same losses."""
    fit_replicas(ds, tmp_path, tcfg=dataclasses.replace(TCFG, steps_per_call=2))
    for r in range(2):
        a, b = (runlog.read_rows(d / f"r{r}" / "loss.csv") for d in (runs[0], tmp_path))
        assert [x["step"] for x in b] == list(range(1, 9))
        np.testing.assert_allclose([x["loss"] for x in b], [x["loss"] for x in a], rtol=1e-5)


def checkpoint_step(out):
    """The step of out's latest checkpoint, or None."""
    path = out / saved.CKPT
    return json.loads(path.with_suffix(".json").read_text())["step"] if path.exists() else None


def test_a_replica_samples_only_its_episodes(ds):
    lo, hi = replicas.span(ds, (2, 4))
    assert (lo, hi) == (int(ds.starts[2]), int(ds.starts[3] + ds.lengths[3]))
    assert replicas.span(ds, None) == (0, int(ds.lengths.sum()))
    dev = datasets.to_device(ds)
    draw = jax.jit(lambda key, span: datasets.sample_indices(key, dev, 512, 5, 2, span))
    obs, act_idx, _ = draw(jax.random.PRNGKey(0), np.array([lo, hi], np.int32))
    assert obs.min() >= lo and act_idx.max() < hi and obs.max() >= hi - 5  # within, and spread over the range
    whole = datasets.sample_indices(jax.random.PRNGKey(0), dev, 512, 5, 2)
    traced = draw(jax.random.PRNGKey(0), np.array([0, int(ds.lengths.sum())], np.int32))
    assert all(np.array_equal(x, y) for x, y in zip(whole, traced))  # a traced whole range: the same draws
    with pytest.raises(ValueError, match="episodes 4:7: the dataset has 6 episodes"):
        replicas.span(ds, (4, 7))


def test_only_the_values_that_differ_are_traced(ds):
    whole = replicas.span(ds, None)
    program = lambda reps: replicas.program([replicas.configs(CFG, OCFG, TCFG, r) for r in reps],
                                            [replicas.span(ds, r.episodes) for r in reps], whole)
    cfg, ocfg, pad, hyper = program(REPS)
    assert sorted(hyper) == ["lr"] and hyper["lr"].tolist() == pytest.approx([2e-3, 1e-3])
    assert (cfg, ocfg, pad) == (CFG, OCFG, 0)  # the shared values stay static: the single run's program
    reps = [replicas.Replica(seed=0, kl_weight=1.0, dropout=0.2, aug_shift=2),
            replicas.Replica(seed=1, kl_weight=1.0, dropout=0.1, aug_shift=1, episodes=(0, 3))]
    cfg, ocfg, pad, hyper = program(reps)
    assert sorted(hyper) == ["dropout", "shift", "span"] and cfg.kl_weight == 1.0 and pad == 2
    assert hyper["span"].tolist() == [list(whole), list(replicas.span(ds, (0, 3)))]
    # a subset shared by every replica is still sampled from
    assert "span" in program([replicas.Replica(seed=s, episodes=(1, 2)) for s in (0, 1)])[3]


def test_traced_augmentation_strength_is_the_static_one():
    images = np.random.default_rng(0).integers(0, 255, (3, 2, 3, 8, 16, 3), dtype=np.uint8)
    key = jax.random.PRNGKey(3)
    for s in (0, 1, 2):
        want = augment.random_shift(key, images, s) if s else augment.random_shift(key, images, 1, 0)
        got = jax.jit(lambda k, lim: augment.random_shift(k, images, 3, lim))(key, np.int32(s))
        assert np.array_equal(np.asarray(got), np.asarray(want)), s
    assert np.array_equal(np.asarray(augment.random_shift(key, images, 1, 0)), images)  # limit 0: as is


def test_bad_replica_values_are_refused(ds, tmp_path):
    with pytest.raises(ValueError, match="replicas=0: expected at least 1"):
        replicas.fit(ds, CFG, OCFG, TCFG, [], [], **QUIET)
    with pytest.raises(ValueError, match="1 output folders for 2 replicas"):
        replicas.fit(ds, CFG, OCFG, TCFG, REPS, [tmp_path / "a"], **QUIET)
    with pytest.raises(ValueError, match="2 output folders for 2 replicas: expected 2 distinct"):
        replicas.fit(ds, CFG, OCFG, TCFG, REPS, [tmp_path / "a", tmp_path / "a"], **QUIET)
    with pytest.raises(ValueError, match=r"dropout=1.0: expected a number in \[0, 1\)"):
        replicas.Replica(dropout=1.0)
    with pytest.raises(ValueError, match="kl_weight=-1.0"):
        replicas.Replica(kl_weight=-1.0)
    with pytest.raises(ValueError, match=r"episodes=\(3, 3\)"):
        replicas.Replica(episodes=(3, 3))
    with pytest.raises(ValueError, match="lr=-0.001"):
        replicas.run_configs(OCFG, TCFG, replicas.Replica(lr=-1e-3))


SHARDED = textwrap.dedent("""
    import json, sys, jax, numpy as np
    from pathlib import Path
    from ptejax.nn import optim
    from ptejax.data import datasets
    from ptejax.policies import act
    from ptejax.training import replicas, train
    assert len(jax.devices()) == 2
    cfg = act.preset("tiny", state_dim=7, use_images=False)
    eps, lengths, seeds = datasets.synthetic(6, t_max=40, state_dim=7)
    ds = datasets.from_episodes(eps, lengths, seeds)
    reps = [replicas.Replica(seed=0, lr=2e-3), replicas.Replica(seed=1, lr=1e-3)]
    out = {}
    for d in (1, 2):
        root = Path(sys.argv[1]) / str(d)
        state = replicas.fit(ds, cfg, optim.AdamWConfig(lr=2e-3, warmup_steps=2, total_steps=8),
                             train.TrainConfig(steps=8, batch=8, log_every=4, ckpt_every=4), reps,
                             [root / "r0", root / "r1"], devices=jax.devices()[:d], progress=False, log=lambda *_: None)
        out[d] = {"devices": len(state.params["head"]["w"].sharding.device_set),
                  "loss": [[float(r["loss"]) for r in __import__("ptejax.util.runlog", fromlist=["x"]).read_rows(root / f"r{i}" / "loss.csv")]
                           for i in range(2)]}
    print(json.dumps(out))
""")


@pytest.mark.slow
def test_replicas_split_over_two_devices(tmp_path):
    """K = 2 on two (host) devices: one replica each, the same losses as on one device."""
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", SHARDED, str(tmp_path)], env=env, cwd=ROOT, capture_output=True,
                         text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["1"]["devices"] == 1 and out["2"]["devices"] == 2
    np.testing.assert_allclose(out["2"]["loss"], out["1"]["loss"], rtol=1e-5)


def train_act(flags):
    """experiments/train_act.py FLAGS in a fresh process (tests import the package, never a script)."""
    res = subprocess.run([sys.executable, str(ROOT / "experiments" / "train_act.py"), *flags], cwd=ROOT,
                         capture_output=True, text=True, timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]


@pytest.mark.slow
def test_train_act_replicas_end_to_end(tmp_path):
    """train_act.py --replicas 2 --vary: OUT/replica{r} hold runs of their own values; --resume continues them."""
    data = tmp_path / "data"
    w = datasets.DatasetWriter(data, {"task": "synthetic"})
    w.add(*datasets.synthetic(6, t_max=40, state_dim=7))
    w.close()
    flags = ["--data", str(data), "--out", str(tmp_path / "out"), "--preset", "tiny", "--state-only", "--steps", "4",
             "--batch", "8", "--log-every", "2", "--ckpt-every", "2", "--warmup", "1", "--no-progress",
             "--replicas", "2", "--vary", "lr=1e-3,2e-3", "--vary", "episodes=0:3,3:6", "--seed", "5"]
    train_act(flags + ["--stop-at", "2"])
    train_act(flags + ["--resume"])
    heads = []
    for r in range(2):
        out = tmp_path / "out" / f"replica{r}"
        meta = json.loads((out / "config.json").read_text())["config"]
        assert meta["optim"]["lr"] == [1e-3, 2e-3][r] and meta["train"]["seed"] == 5 + r
        assert json.loads((out / replicas.INFO).read_text())["episodes"] == [[0, 3], [3, 6]][r]
        assert [x["step"] for x in runlog.read_rows(out / "loss.csv")] == [1, 2, 3, 4]
        assert checkpoint_step(out) == 4
        params, _, _ = saved.load(out)
        heads.append(np.asarray(params["head"]["w"]))
    assert not np.array_equal(heads[0], heads[1])  # two seeds, two lrs, two episode ranges: two policies


@pytest.mark.parametrize("k, items, match", [
    (0, [], "--replicas 0: expected an integer >= 1"),
    (3, ["lr=1e-4,2e-4"], "--vary lr=1e-4,2e-4: 2 value.s. for --replicas 3; expected 3"),
    (2, ["momentum=1,2"], "--vary 'momentum=1,2': expected NAME=V1,...,V2 with NAME one of"),
    (2, ["seed=0,x"], "--vary seed=0,x: expected 2 values of type int"),
])
def test_bad_replica_values_are_one_clear_line(k, items, match):
    with pytest.raises(ValueError, match=match):
        replicas.parse_vary(k, 0, items)


def test_vary_values_and_default_seeds():
    assert replicas.parse_vary(2, 5, ["lr=1e-4,2e-4", "episodes=0:3,4"]) == {
        "seed": [5, 6], "lr": [1e-4, 2e-4], "episodes": [(0, 3), (0, 4)]}


@pytest.mark.slow
def test_cli_refuses_bad_replica_flags_in_one_line(tmp_path):
    """The script: argparse's range, a negative lr and --vary without --replicas, each one line and exit 2."""
    import re
    for flags, match in ((["--replicas", "0"], "argument --replicas: invalid int value: .0. .allowed: an integer >= 1."),
                         (["--replicas", "2", "--vary", "lr=1e-4,-1"], "lr=-1.0: expected a finite number > 0"),
                         (["--vary", "lr=1e-4"], "--vary lr=1e-4: needs --replicas K")):
        res = subprocess.run([sys.executable, str(ROOT / "experiments" / "train_act.py"), "--data", str(tmp_path / "none"),
                              "--out", str(tmp_path / "out"), *flags], cwd=ROOT, capture_output=True, text=True, timeout=300)
        err = res.stderr.strip().splitlines()
        assert res.returncode == 2 and err and re.search(match, err[-1]), res.stderr[-500:]


@pytest.mark.slow
def test_a_replica_checkpoint_records_its_episode_range(ds, tmp_path):
    """A replica of a subset says which episodes it sampled (a merged dataset's part); a whole-data one says none."""
    sub = [REPS[0], dataclasses.replace(REPS[1], episodes=(0, 3))]
    fit_replicas(ds, tmp_path, sub, stop_at=2)
    data = [json.loads((tmp_path / f"r{r}" / saved.CKPT).with_suffix(".json").read_text())["data"] for r in (0, 1)]
    assert "episodes" not in data[0] and data[1]["episodes"] == [0, 3]
    assert json.loads((tmp_path / "r1" / "config.json").read_text())["data"]["episodes"] == [0, 3]

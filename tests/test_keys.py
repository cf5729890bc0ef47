"""Key namespaces: no two purposes share a key for any seed, the old derivation did, and evaluation refuses
a policy trained on the evaluation resets of the seed it is asked to evaluate."""
import subprocess
import sys
from pathlib import Path

import jax
import numpy as np
import pytest

from ptejax.util import checkpoint, keys

ROOT = Path(__file__).resolve().parent.parent
SEEDS, N = range(4), 512  # seeds 0-3, indices 0..N-1 of every purpose


def collisions(streams: dict) -> set:
    """{(name a, name b)}: the pairs of streams ((n, 2) uint32 keys each) that share at least one key."""
    owner, met = {}, set()
    for name, ks in streams.items():
        for k in map(tuple, np.asarray(ks).tolist()):
            if owner.setdefault(k, name) != name:
                met.add((owner[k], name))
    return met


def test_no_two_purposes_or_seeds_share_a_key():
    """Every (purpose, seed) of the table for seeds 0-3, indices 0..N-1: all keys distinct, within a stream too."""
    streams = {(p, s): keys.episodes(p, s, range(N)) for p in keys.PURPOSES for s in SEEDS}
    assert collisions(streams) == set()
    every = np.concatenate([np.asarray(v) for v in streams.values()])
    assert len({tuple(k) for k in every.tolist()}) == len(every) == len(keys.PURPOSES) * len(SEEDS) * N
    roots = [tuple(np.asarray(keys.stream(p, s)).tolist()) for p in keys.PURPOSES for s in SEEDS]
    assert len(set(roots)) == len(roots)  # the streams' roots (training runs) are distinct too


def test_the_old_derivation_fails_the_same_check():
    """Old: evaluation fold_in(PRNGKey(s), e); estimator resets split(PRNGKey(seed + 1), n); probe resets
    split(PRNGKey(0), n); demonstrations fold_in(PRNGKey(seed), i). The check finds each collision."""
    old_eval = {("eval", s): jax.vmap(lambda i, s=s: jax.random.fold_in(jax.random.PRNGKey(s), i))(np.arange(N))
                for s in SEEDS}
    old = {**old_eval, ("estimator", 0): jax.random.split(jax.random.PRNGKey(0 + 1), N),
           ("probe", 0): jax.random.split(jax.random.PRNGKey(0), N),
           ("demo", 3): jax.vmap(lambda i: jax.random.fold_in(jax.random.PRNGKey(3), i))(np.arange(N))}
    assert collisions(old) == {(("eval", 1), ("estimator", 0)), (("eval", 0), ("probe", 0)),
                               (("eval", 3), ("demo", 3))}
    np.testing.assert_array_equal(old[("eval", 1)], old[("estimator", 0)])  # key for key: the same resets


def test_episode_episodes_stream_agree_and_evaluation_is_the_eval_purpose():
    """episode(p, s, i) == episodes(p, s, [i])[0] == fold_in(stream(p, s), i); sweep's keys are "eval"'s."""
    from ptejax.closedloop import sweep

    idx = [0, 5, 2 ** 31 + 7]
    many = np.asarray(keys.episodes("demo", 2, idx))
    for j, i in enumerate(idx):
        np.testing.assert_array_equal(keys.episode("demo", 2, i), many[j])
        np.testing.assert_array_equal(jax.random.fold_in(keys.stream("demo", 2), i), many[j])
    np.testing.assert_array_equal(sweep.episode_keys(1, range(8)), keys.episodes("eval", 1, range(8)))
    assert not np.array_equal(keys.episodes("eval", 1, range(8)), keys.episodes("select", 1, range(8)))
    # sweep_f --purpose select: choosing among candidates on the selection stream, never on an evaluation seed's
    np.testing.assert_array_equal(sweep.episode_keys(0, range(8), "select"), keys.episodes("select", 0, range(8)))
    with pytest.raises(ValueError, match=r"purpose 'demo': allowed \['eval', 'select'\]"):
        sweep.episode_keys(0, range(8), "demo")


def test_bad_purpose_seed_or_index_is_one_clear_line():
    with pytest.raises(ValueError, match=r"purpose 'evaluation': allowed \["):
        keys.episode("evaluation", 0, 0)
    with pytest.raises(ValueError, match=r"seed -1: expected integers in \[0, 2\*\*32\)"):
        keys.stream("eval", -1)  # fold_in would wrap it onto seed 2**32 - 1
    with pytest.raises(ValueError, match=r"indices .*expected integers"):
        keys.episodes("eval", 0, [0, 2 ** 32])
    with pytest.raises(ValueError, match="purpose 'nope'"):
        keys.record("nope", 0, 4)


def policy_file(tmp_path, name, meta):
    """A stand-in saved policy: its metadata is all the check reads."""
    path = tmp_path / name / "ckpt.npz"
    checkpoint.save(path, {"params": {"w": np.zeros(2, np.float32)}}, meta)
    return path.parent


def test_evaluation_refuses_a_policy_trained_on_eval_resets_of_that_seed(tmp_path):
    """Refused: its data, or its estimator, records eval resets of the seed asked. Other seeds and other
    purposes pass silently; a policy recording nothing passes with one warning line."""
    from ptejax.closedloop import evaluate

    def data(*records):
        return {"data": {"config": {"collector": {"seed": 0, "episodes": 8}, keys.FIELD: list(records)}}}

    bad = policy_file(tmp_path, "bad", data(keys.record("demo", 0, 8), keys.record("eval", 2, 100)))
    with pytest.raises(ValueError, match=r"bad was trained on evaluation resets of seed 2 \(100 episodes\)"):
        evaluate.check_policy(bad, 2)
    composed = policy_file(tmp_path, "composed", {**data(keys.record("demo", 2, 8)), "composed": {
        "estimator_report": {keys.FIELD: [keys.record("estimator", 2, 64), keys.record("eval", 2, 4)]}}})
    with pytest.raises(ValueError, match="evaluation resets of seed 2"):
        evaluate.check_policy(composed, 2)
    said = []
    for path, seed in ((bad, 0), (bad, 3), (composed, 1)):
        evaluate.check_policy(path, seed, warn=said.append)
    clean = policy_file(tmp_path, "clean", data(keys.record("demo", 2, 8), keys.record("onpolicy", 2, 8),
                                                keys.record("select", 2, 8)))
    evaluate.check_policy(clean, 2, warn=said.append)
    assert said == []
    legacy = policy_file(tmp_path, "legacy", {"data": {"config": {"collector": {"seed": 2, "episodes": 8}}},
                                               "composed": {"estimator_report": {}}})
    evaluate.check_policy(legacy, 2, warn=said.append)
    assert len(said) == 1 and "does not record all its training resets" in said[0] and "\n" not in said[0]
    assert evaluate.training_resets(checkpoint.read(legacy / "ckpt.npz")[1]) == [
        keys.record(keys.UNKNOWN, 2, 8), keys.record(keys.UNKNOWN, None, None)]


@pytest.mark.slow
def test_sweep_f_refuses_it_in_one_line_before_simulating(tmp_path):
    """The sweep entry point: exit 2 and one `sweep_f.py: error: ...` line naming the seed."""
    from ptejax.policies import saved

    src = saved.resolve(ROOT / "assets" / "policy")
    flat, meta = checkpoint.read(src)
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta["data"] = {**meta["data"], "config": {**meta["data"]["config"], keys.FIELD: [keys.record("eval", 5, 640)]}}
    checkpoint.save(tmp_path / "p" / "ckpt.npz", saved.unflatten_paths(flat), meta)
    run = subprocess.run([sys.executable, str(ROOT / "experiments" / "sweep_f.py"), "--policy", str(tmp_path / "p"),
                          "--seed", "5", "--f", "0", "--episodes", "4", "--out", str(tmp_path / "out")],
                         capture_output=True, text=True, timeout=300, cwd=ROOT)
    err = [line for line in run.stderr.splitlines() if "error" in line]
    assert run.returncode == 2 and len(err) == 1, run.stderr
    assert "sweep_f.py: error:" in err[0] and "evaluation resets of seed 5" in err[0]
    assert not (tmp_path / "out").exists()

"""The action selection on constructed chunks: PTE lanes bitwise as the ensembler, chunked execution as a NumPy loop."""
import jax
import numpy as np
import pytest

from ptejax.pte import ensemble, executor, schedules

K, D, T = 25, 26, 60


def chunks_of(seed, n_steps=T):
    """(T, k, D) standard-normal chunks, one per step."""
    return np.random.default_rng(seed).normal(size=(n_steps, K, D)).astype(np.float32)


@jax.jit
def episode(lanes, chunks):
    """Every lane (vmapped, one program) over the same chunk sequence: actions (B, T, D), ok (B, T), f (B, T, 2)."""
    def one(lane):
        def body(sel, c):
            sel, a, ok = executor.select(sel, c, lane)
            return sel, (a, ok, sel.f)
        return jax.lax.scan(body, executor.init(K), chunks)[1]
    return jax.vmap(one)(lanes)


def chunked_reference(chunks, n, r):
    """Plain chunked execution in NumPy: query at t = 0, n, 2n, ..., then action r (t - q) of that chunk."""
    return np.stack([chunks[t - t % n][r * (t % n)] for t in range(len(chunks))])


LANES = executor.lanes(
    [0, 7, 10, 24, 20, 20, 0, 0, 0, 0], 0.05, grip_fs=[0, 7, 0, 24, 20, 0, 0, 0, 0, 0],
    sched=[0, 0, 0, 0, schedules.GRIP | schedules.SPEED, schedules.SPREAD, 0, 0, 0, 0],
    fmin=[0, 0, 0, 0, 2, 0, 0, 0, 0, 0],
    mode=[0, 0, 0, 0, 0, 0, 1, 1, 1, 1], n=[1, 1, 1, 1, 1, 1, 25, 10, 13, 5], r=[1, 1, 1, 1, 1, 1, 1, 1, 2, 3])
FIXED = [(0, 0), (7, 7), (10, 0), (24, 24)]  # the lanes above that are the paper's PTE / grip_now


@pytest.mark.slow
def test_pte_lanes_bitwise_equal_the_ensembler():
    chunks = chunks_of(0)
    a, ok, f = jax.device_get(episode(LANES, chunks))
    grips = list(executor.GRIPS)
    for i, (fp, fg) in enumerate(FIXED):  # run beside adaptive and chunked lanes, in one program
        pose, _ = ensemble.ensemble_episode(chunks, fp, 0.05)
        grip, _ = ensemble.ensemble_episode(chunks, fg, 0.05)
        want = np.asarray(pose).copy()
        want[:, grips] = np.asarray(grip)[:, grips]
        np.testing.assert_array_equal(a[i], want)  # bitwise
        assert (f[i] == [fp, fg]).all() and ok[i].all()


@pytest.mark.parametrize("lane, n, r", [(6, 25, 1), (7, 10, 1), (8, 13, 2), (9, 5, 3)])
def test_chunked_execution_matches_the_numpy_loop(lane, n, r):
    chunks = chunks_of(1)
    a, ok, f = jax.device_get(episode(LANES, chunks))
    np.testing.assert_array_equal(a[lane], chunked_reference(chunks, n, r))
    assert ok[lane].all()
    np.testing.assert_array_equal(f[lane, :, 0], [(r - 1) * (t % n) for t in range(T)])  # lead of action r i


def test_stride_one_is_plain_chunked_execution():
    chunks = chunks_of(2)
    plain = executor.lanes([0], 0.05, mode=executor.CHUNKED, n=8, r=1)
    a, _, _ = jax.device_get(episode(plain, chunks))
    np.testing.assert_array_equal(a[0], np.stack([chunks[8 * (t // 8)][t % 8] for t in range(T)]))


def test_a_nan_chunk_is_reported_not_hidden():
    chunks = chunks_of(3)
    chunks[5, 0] = np.nan  # the chunked lanes with n = 25, 5 execute chunks[5][0] only if they query at 5
    _, ok, _ = jax.device_get(episode(LANES, chunks))
    assert not ok[0, 5] and ok[6].all()  # PTE f = 0 meets the NaN at step 5; chunked n = 25 never executes it


def test_lanes_defaults_are_the_papers_pte():
    lane = executor.lanes([3, 4], 0.05)
    assert lane.sched.tolist() == [0, 0] and lane.mode.tolist() == [0, 0] and lane.f.tolist() == [[3, 3], [4, 4]]
    assert lane.params.shape == (2, len(schedules.PARAMS))


@pytest.mark.parametrize("kw, msg", [
    (dict(fs=[25], ms=0.05), "outside the allowed range"),
    (dict(fs=[5], ms=0.05, fmin=6), "fmin"),
    (dict(fs=[5], ms=0.05, sched=16), "sched"),
    (dict(fs=[0], ms=0.05, mode=1, n=14, r=2), "r \\(n - 1\\) < k"),
    (dict(fs=[0], ms=0.05, mode=1, n=0), "n, r >= 1"),
    (dict(fs=[5], ms=0.05, params={"speed": -1.0}), "finite and >= 0"),
    (dict(fs=[5], ms=float("nan")), "finite number"),
])
def test_check_refuses_bad_settings(kw, msg):
    with pytest.raises(ValueError, match=msg):
        executor.check(executor.lanes(**kw), K)


def test_unknown_parameter_is_refused():
    with pytest.raises(ValueError, match="allowed"):
        executor.lanes([5], 0.05, params={"sped": 1.0})

"""Tests of the PTE ensembler against brute-force NumPy versions of paper eqs. (2)-(4) and of ACT's code."""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from ptejax.pte import ensemble as E

K, D, T = 25, 26, 40  # the lead's chunk length and action size; T > k covers warm-up and steady state
MS = (0.0, 0.05, 0.5, -0.2)
TOL = dict(rtol=2e-5, atol=2e-5)


def brute_force(chunks, f, m, newest_first=True):
    """Eqs. (2)-(4) from the full table P[v, u] = a_{u|v}: a_t = sum_i w_i B_{t+f}[i] / sum_i w_i."""
    n_steps, k, d = chunks.shape
    table = np.full((n_steps, n_steps + k, d), np.nan)  # NaN where step v predicted nothing for u
    for v in range(n_steps):
        table[v, v : v + k] = chunks[v]
    out = np.empty((n_steps, d))
    for t in range(n_steps):
        # B_{t+f} = [a_{t+f|t}, a_{t+f|t-1}, ..., a_{t+f|t-k_a+f}], k_a = k-1, only steps that happened.
        b = np.array([table[v, t + f] for v in range(t, t - (k - 1) + f - 1, -1) if v >= 0])
        assert not np.isnan(b).any()
        if not newest_first:
            b = b[::-1]
        z = -m * np.arange(len(b))
        w = np.exp(z - z.max())  # exp(-m*i) scaled by a constant that cancels (finite for |m| up to 1e38)
        out[t] = w @ b / w.sum()
    return out


def act_original(chunks, k_coef=0.01):
    """tonyzhaozh/act imitate_episodes.py temporal_agg, transcribed to NumPy (index 0 = OLDEST)."""
    max_timesteps, num_queries, state_dim = chunks.shape
    all_time_actions = np.zeros([max_timesteps, max_timesteps + num_queries, state_dim])
    out = []
    for t in range(max_timesteps):
        all_actions = chunks[t]
        all_time_actions[[t], t : t + num_queries] = all_actions
        actions_for_curr_step = all_time_actions[:, t]
        actions_populated = np.all(actions_for_curr_step != 0, axis=1)
        actions_for_curr_step = actions_for_curr_step[actions_populated]
        exp_weights = np.exp(-k_coef * np.arange(len(actions_for_curr_step)))
        exp_weights = exp_weights / exp_weights.sum()
        out.append((actions_for_curr_step * exp_weights[:, None]).sum(axis=0))
    return np.stack(out)


def random_chunks(seed, n_steps=T, k=K, d=D, batch=()):
    """Standard-normal chunks (never exactly 0, so ACT's all-zero-row test drops nothing real)."""
    return np.random.default_rng(seed).normal(size=batch + (n_steps, k, d)).astype(np.float32)


@functools.partial(jax.jit, static_argnames="newest_first")
def episode_all_f(chunks, m, newest_first):
    """ensemble_episode for every f at once: one program, vmapped over a traced f."""
    fs = jnp.arange(chunks.shape[1])
    return jax.vmap(lambda f: E.ensemble_episode(chunks, f, m, newest_first=newest_first))(fs)


jit_step = jax.jit(E.step, static_argnames="newest_first")
jit_action = jax.jit(E.action, static_argnames="newest_first")


@functools.partial(jax.jit, static_argnames="newest_first")
def action_all_f(state, fs, m, newest_first):
    """action for several f at once (vmap over a traced f; newest_first bound first, as vmap maps kwargs)."""
    one = functools.partial(E.action, newest_first=newest_first)
    return jax.vmap(one, in_axes=(None, 0, None))(state, fs, m)


@pytest.mark.parametrize("newest_first", [True, False])
@pytest.mark.parametrize("m", MS)
def test_episode_matches_brute_force_every_f(m, newest_first):
    chunks = random_chunks(0)
    actions, ok = episode_all_f(chunks, m, newest_first)  # (k, T, D), (k,)
    assert actions.shape == (K, T, D) and bool(ok.all())
    for f in range(K):
        np.testing.assert_allclose(actions[f], brute_force(chunks, f, m, newest_first), **TOL)


@pytest.mark.parametrize("newest_first", [True, False])
def test_online_step_matches_brute_force(newest_first):
    chunks = random_chunks(1)
    m = 0.05
    state = E.init(K, D)
    per_step = []
    for t in range(T):
        state = E.push(state, chunks[t])
        a, ok = action_all_f(state, jnp.arange(K), m, newest_first=newest_first)  # (k, D)
        assert bool(ok.all())
        per_step.append(a)
    got = np.stack(per_step, axis=1)  # (k, T, D)
    for f in range(K):
        np.testing.assert_allclose(got[f], brute_force(chunks, f, m, newest_first), **TOL)


def test_step_is_push_then_action():
    chunks = random_chunks(2, n_steps=3)
    s1 = s2 = E.init(K, D)
    for t in range(3):
        s1, a1, ok1 = jit_step(s1, chunks[t], 4, 0.05)
        s2 = E.push(s2, chunks[t])
        a2, ok2 = E.action(s2, 4, 0.05)
        np.testing.assert_allclose(a1, a2, **TOL)
        assert bool(ok1) and bool(ok2)


@pytest.mark.parametrize("k", [25, 7, 1])
def test_f0_oldest_first_equals_act_original(k):
    chunks = random_chunks(3, n_steps=60, k=k, d=14)
    actions, ok = jax.jit(E.ensemble_episode, static_argnames="newest_first")(
        chunks, 0, E.ACT_M, newest_first=False
    )
    assert bool(ok)
    np.testing.assert_allclose(actions, act_original(chunks, 0.01), **TOL)


def test_batch_dims_by_broadcasting():
    batch = (2, 3)
    chunks = random_chunks(4, n_steps=30, batch=batch)  # (2, 3, T, k, D)
    f_env = np.array([[0, 5, 24], [12, 3, 19]])  # per-env f, broadcast against batch_shape
    state = E.init(K, D, batch_shape=batch)
    got_scalar, got_env = [], []
    for t in range(30):
        state, a, ok = jit_step(state, chunks[:, :, t], 7, -0.2)
        assert a.shape == batch + (D,) and ok.shape == batch and bool(ok.all())
        got_scalar.append(a)
        got_env.append(jit_action(state, f_env, 0.05, newest_first=False)[0])
    got_scalar, got_env = np.stack(got_scalar, axis=2), np.stack(got_env, axis=2)  # (2, 3, T, D)
    every_f, ok = action_all_f(state, jnp.arange(K), 0.05, newest_first=True)  # vmap over f of a batch
    assert every_f.shape == (K,) + batch + (D,) and bool(ok.all())
    for b in np.ndindex(batch):
        np.testing.assert_allclose(got_scalar[b], brute_force(chunks[b], 7, -0.2), **TOL)
        want = brute_force(chunks[b], int(f_env[b]), 0.05, newest_first=False)
        np.testing.assert_allclose(got_env[b], want, **TOL)
        for f in (0, 13, 24):
            np.testing.assert_allclose(every_f[(f,) + b], brute_force(chunks[b], f, 0.05)[-1], **TOL)


def test_batch_dims_by_vmap_of_one_env():
    n_env = 4
    chunks = random_chunks(5, n_steps=30, batch=(n_env,))  # (B, T, k, D)
    one = E.init(K, D)
    state = jax.tree.map(lambda x: jnp.broadcast_to(x, (n_env,) + x.shape), one)
    fs = jnp.array([0, 1, 10, 24])
    vstep = jax.jit(jax.vmap(E.step, in_axes=(0, 0, 0, None)))  # per-env f, shared m
    got = []
    for t in range(30):
        state, a, ok = vstep(state, chunks[:, t], fs, 0.05)
        assert bool(ok.all())
        got.append(a)
    got = np.stack(got, axis=1)  # (B, T, D)
    for b in range(n_env):
        np.testing.assert_allclose(got[b], brute_force(chunks[b], int(fs[b]), 0.05), **TOL)
    # The same batch through ensemble_episode, vmapped over episodes and f.
    actions, ok = jax.vmap(E.ensemble_episode, in_axes=(0, 0, None))(chunks, fs, 0.05)
    np.testing.assert_allclose(actions, got, **TOL)
    assert bool(ok.all())


@pytest.mark.parametrize("bad", [-1, K, K + 3])
def test_concrete_f_out_of_range_raises(bad):
    state = E.push(E.init(K, D), random_chunks(6, n_steps=1)[0])
    match = rf"f={bad} is outside \[0, k\) = \[0, {K}\)"
    with pytest.raises(ValueError, match=match):
        E.action(state, bad, 0.05)
    with pytest.raises(ValueError, match=match):
        E.step(state, random_chunks(6, n_steps=1)[0], np.int64(bad), 0.05)
    with pytest.raises(ValueError, match=match):
        E.ensemble_episode(random_chunks(6, n_steps=3), bad, 0.05)


def test_non_integer_f_raises():
    state = E.push(E.init(K, D), random_chunks(6, n_steps=1)[0])
    with pytest.raises(TypeError, match="integer"):
        E.action(state, 2.0, 0.05)
    with pytest.raises(TypeError, match="integer"):
        jax.jit(E.action)(state, 2.0, 0.05)
    with pytest.raises(TypeError, match="bool"):
        E.action(state, 2, 0.05, newest_first=jnp.array(True))


@pytest.mark.parametrize("bad", [-3, K, K + 10])
def test_traced_f_out_of_range_is_flagged(bad):
    chunks = random_chunks(7, n_steps=5)
    state = E.init(K, D)
    for c in chunks:
        state = E.push(state, c)
    a, ok = jit_action(state, bad, 0.05)
    clipped, ok_clipped = E.action(state, int(np.clip(bad, 0, K - 1)), 0.05)
    assert not bool(ok) and bool(ok_clipped)
    assert np.isfinite(np.asarray(a)).all()
    np.testing.assert_allclose(a, clipped, **TOL)  # the documented fallback
    _, ok_ep = jax.jit(E.ensemble_episode)(chunks, bad, 0.05)
    assert not bool(ok_ep)


def test_sweep_flags_only_out_of_range_f():
    chunks = random_chunks(8, n_steps=5)
    fs = jnp.array([-1, 0, 24, 25])
    _, ok = jax.jit(jax.vmap(E.ensemble_episode, in_axes=(None, 0, None)))(chunks, fs, 0.05)
    np.testing.assert_array_equal(ok, [False, True, True, False])


def test_empty_state_gives_zeros_and_not_ok():
    a, ok = jit_action(E.init(K, D, batch_shape=(3,)), 0, 0.05)
    np.testing.assert_array_equal(a, np.zeros((3, D)))
    assert not bool(ok.any())


def test_wrong_chunk_shape_raises():
    with pytest.raises(ValueError, match=r"expected \(25, 26\)"):
        E.push(E.init(K, D), np.zeros((K - 1, D)))
    with pytest.raises(ValueError, match=r"expected \(2, 25, 26\)"):
        E.push(E.init(K, D, batch_shape=(2,)), np.zeros((K, D)))
    with pytest.raises(ValueError, match=r"expected \(T, k, D\)"):
        E.ensemble_episode(np.zeros((K, D)), 0)


def test_reset_starts_a_fresh_episode():
    old, new = random_chunks(9, n_steps=10), random_chunks(10, n_steps=30)
    state = E.init(K, D)
    for c in old:
        state = E.push(state, c)
    state = E.reset(state)
    got = []
    for c in new:
        state, a, _ = jit_step(state, c, 3, 0.05)
        got.append(a)
    np.testing.assert_allclose(np.stack(got), brute_force(new, 3, 0.05), **TOL)


def test_masked_reset_only_touches_done_envs():
    chunks = random_chunks(11, n_steps=12, batch=(2,))  # (2, T, k, D)
    state = E.init(K, D, batch_shape=(2,))
    got = []
    for t in range(12):
        if t == 6:  # env 1 starts a new episode at t = 6, env 0 runs on
            state = E.reset(state, jnp.array([False, True]))
        state, a, _ = jit_step(state, chunks[:, t], 2, 0.05)
        got.append(a)
    got = np.stack(got, axis=1)
    np.testing.assert_allclose(got[0], brute_force(chunks[0], 2, 0.05), **TOL)
    np.testing.assert_allclose(got[1, 6:], brute_force(chunks[1, 6:], 2, 0.05), **TOL)


def test_state_size_is_independent_of_episode_length():
    state = E.init(K, D, batch_shape=(3,))
    nbytes = sum(x.nbytes for x in jax.tree.leaves(state))
    assert nbytes == 3 * (K * K * D * 4 + 4) + 4  # per env (k, k, D) float32 and n; one shared head

    def body(s, c):
        """Push only."""
        return E.push(s, c), None

    long = jnp.ones((4 * K, 3, K, D))
    after, _ = jax.lax.scan(body, state, long)  # a fixed-size carry: would fail if the state grew
    assert jax.tree.map(lambda x: (x.shape, x.dtype), after) == jax.tree.map(
        lambda x: (x.shape, x.dtype), state
    )
    np.testing.assert_array_equal(after.n, [K, K, K])  # the counter saturates


def test_stacked_state_needs_vmap_and_bad_f_shape_raises():
    stacked = jax.tree.map(lambda x: jnp.stack([x, x]), E.init(K, D))
    with pytest.raises(ValueError, match="jax.vmap"):
        E.push(stacked, np.zeros((2, K, D)))
    with pytest.raises(ValueError, match="f has shape"):
        E.action(E.init(K, D, batch_shape=(2,)), np.zeros((3,), np.int32))


@pytest.mark.parametrize("f", [0, 10])
def test_large_slopes_are_stable(f):
    chunks = random_chunks(12, n_steps=T)
    newest, _ = E.ensemble_episode(chunks, f, 200.0)  # weight on i = 0 only
    oldest, _ = E.ensemble_episode(chunks, f, -200.0)  # weight on the last i only
    assert np.isfinite(np.asarray(newest)).all() and np.isfinite(np.asarray(oldest)).all()
    t = np.arange(T)
    np.testing.assert_allclose(newest, chunks[t, f], **TOL)  # a_{t+f|t}
    v = np.maximum(t - (K - 1) + f, 0)  # the oldest step that predicted t+f
    np.testing.assert_allclose(oldest, chunks[v, t + f - v], **TOL)


EXTREME_MS = (-1e38, -50.0, -0.05, 0.0, 0.05, 50.0, 1e38)


@pytest.mark.parametrize("newest_first", [True, False])
@pytest.mark.parametrize("m", EXTREME_MS)
def test_any_finite_slope_matches_brute_force_and_is_nan_free(m, newest_first):
    """Every finite m, up to +-1e38 where exp(-m*i) overflows in float32, against a float64 reference."""
    chunks = random_chunks(3)
    actions, ok = episode_all_f(chunks, m, newest_first)  # (k, T, D)
    assert np.isfinite(np.asarray(actions)).all() and bool(ok.all())
    for f in range(K):
        np.testing.assert_allclose(actions[f], brute_force(chunks.astype(np.float64), f, m, newest_first), **TOL)


def test_stale_nan_rows_do_not_leak():
    state = E.init(K, D)
    state = E.push(state, np.full((K, D), np.nan, np.float32))
    state = E.reset(state)
    state, a, ok = E.step(state, np.ones((K, D), np.float32), 0, 0.05)
    np.testing.assert_allclose(a, np.ones(D), **TOL)


# Property tests: fixed shapes (one compile each), values drawn by hypothesis.
HK, HD, HT = 6, 3, 11


@functools.partial(jax.jit, static_argnames="newest_first")
def small_episode(chunks, f, m, newest_first):
    """ensemble_episode on the fixed property-test shapes, f and m traced."""
    return E.ensemble_episode(chunks, f, m, newest_first=newest_first)


@settings(max_examples=40, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    f=st.integers(0, HK - 1),
    m=st.floats(-2.0, 2.0),
    newest_first=st.booleans(),
)
def test_property_matches_brute_force(seed, f, m, newest_first):
    chunks = random_chunks(seed, n_steps=HT, k=HK, d=HD)
    actions, ok = small_episode(chunks, f, m, newest_first=newest_first)
    assert bool(ok)
    np.testing.assert_allclose(actions, brute_force(chunks, f, m, newest_first), rtol=1e-4, atol=1e-4)


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), f=st.integers(0, HK - 1), m=st.floats(-2.0, 2.0))
def test_property_oldest_first_is_newest_first_with_minus_m(seed, f, m):
    # Normalised weights exp(-m(J-1-j)) are proportional to exp(m j): only the sign of m flips.
    chunks = random_chunks(seed, n_steps=HT, k=HK, d=HD)
    oldest, _ = small_episode(chunks, f, m, newest_first=False)
    newest, _ = small_episode(chunks, f, -m, newest_first=True)
    np.testing.assert_allclose(oldest, newest, rtol=1e-4, atol=1e-4)


@settings(max_examples=25, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    f=st.integers(0, HK - 1),
    m=st.floats(-2.0, 2.0),
    scale=st.floats(-10.0, 10.0),
    shift=st.floats(-10.0, 10.0),
)
def test_property_affine_equivariant(seed, f, m, scale, shift):
    # A weighted mean commutes with x -> scale*x + shift, and so does the whole ensemble.
    chunks = random_chunks(seed, n_steps=HT, k=HK, d=HD)
    base, _ = small_episode(chunks, f, m, newest_first=True)
    moved, _ = small_episode(np.float32(scale) * chunks + np.float32(shift), f, m, newest_first=True)
    np.testing.assert_allclose(moved, scale * np.asarray(base) + shift, rtol=1e-4, atol=1e-3)

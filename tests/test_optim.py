"""AdamW against closed-form NumPy updates, its schedule, clipping, decay mask, and convergence."""

import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.nn import optim


def np_lr(step, lr, warmup, total, floor):
    """The warmup + cosine schedule, written independently."""
    if step < warmup:
        return lr * (step + 1) / warmup
    if total <= 0:
        return lr
    progress = min(max((step - warmup) / (total - warmup), 0.0), 1.0)
    return lr * (floor + (1 - floor) * 0.5 * (1 + math.cos(math.pi * progress)))


def np_adamw(params, grads_seq, lr, b1, b2, eps, wd, clip, warmup, total, floor):
    """Reference AdamW over a sequence of gradient dicts, in float64 NumPy."""
    p = {k: v.astype(np.float64) for k, v in params.items()}
    m = {k: np.zeros_like(v) for k, v in p.items()}
    v = {k: np.zeros_like(x) for k, x in p.items()}
    for step, g in enumerate(grads_seq):
        norm = np.sqrt(sum(np.sum(x.astype(np.float64) ** 2) for x in g.values()))
        scale = clip / norm if (clip > 0 and norm > clip) else 1.0
        a = np_lr(step, lr, warmup, total, floor)
        t = step + 1
        for k in p:
            gk = g[k] * scale
            m[k] = b1 * m[k] + (1 - b1) * gk
            v[k] = b2 * v[k] + (1 - b2) * gk**2
            m_hat, v_hat = m[k] / (1 - b1**t), v[k] / (1 - b2**t)
            decay = wd * p[k] if p[k].ndim >= 2 else 0.0
            p[k] = p[k] - a * (m_hat / (np.sqrt(v_hat) + eps) + decay)
    return p


@pytest.mark.parametrize("flat", [False, True])
@pytest.mark.parametrize("use_jit", [False, True])
@pytest.mark.parametrize("clip", [0.0, 0.5])
def test_matches_closed_form(use_jit, clip, flat):
    rng = np.random.default_rng(0)
    params = {"w": rng.normal(size=(3, 4)).astype(np.float32), "b": rng.normal(size=4).astype(np.float32),
              "k": rng.normal(size=(2, 2, 1, 3)).astype(np.float32)}
    grads = [{k: rng.normal(size=x.shape).astype(np.float32) for k, x in params.items()} for _ in range(5)]
    cfg = optim.AdamWConfig(lr=0.05, b1=0.8, b2=0.95, eps=1e-6, weight_decay=0.3, clip_norm=clip,
                            warmup_steps=2, total_steps=5, min_lr_ratio=0.2, flat=flat)
    update = jax.jit(optim.update, static_argnums=3) if use_jit else optim.update
    p = jax.tree.map(jnp.asarray, params)
    state = optim.init(p)
    for g in grads:
        p, state = update(jax.tree.map(jnp.asarray, g), state, p, cfg)
    want = np_adamw(params, grads, 0.05, 0.8, 0.95, 1e-6, 0.3, clip, 2, 5, 0.2)
    assert int(state.step) == 5
    for k in params:
        np.testing.assert_allclose(np.asarray(p[k]), want[k], rtol=2e-5, atol=2e-6)


def test_schedule():
    cfg = optim.AdamWConfig(lr=1.0, warmup_steps=4, total_steps=14, min_lr_ratio=0.1)
    got = [float(optim.schedule(cfg)(s)) for s in range(20)]
    want = [np_lr(s, 1.0, 4, 14, 0.1) for s in range(20)]
    np.testing.assert_allclose(got, want, rtol=1e-6)
    assert got[3] == 1.0 and abs(got[14] - 0.1) < 1e-6 and got[19] == got[14]
    const = optim.AdamWConfig(lr=0.5, warmup_steps=0, total_steps=0)
    assert float(optim.warmup_cosine(1000, const)) == 0.5


def test_clip_and_global_norm():
    g = {"a": jnp.full((2, 2), 3.0), "b": [jnp.full(2, 4.0)]}  # norm sqrt(36 + 32) = sqrt(68)
    assert np.isclose(float(optim.global_norm(g)), math.sqrt(68))
    clipped = optim.clip_by_global_norm(g, 1.0)
    assert np.isclose(float(optim.global_norm(clipped)), 1.0, rtol=1e-6)
    same = optim.clip_by_global_norm(g, 100.0)
    assert jax.tree.all(jax.tree.map(lambda x, y: bool(jnp.all(x == y)), g, same))


@pytest.mark.parametrize("flat", [False, True])
def test_decay_only_on_matrices(flat):
    params = {"w": jnp.ones((2, 3)), "conv": jnp.ones((3, 3, 1, 2)), "b": jnp.ones(3), "s": jnp.ones(())}
    assert optim.decay_mask(params) == {"w": True, "conv": True, "b": False, "s": False}
    cfg = optim.AdamWConfig(lr=0.1, weight_decay=0.5, clip_norm=0.0, flat=flat)
    zeros = jax.tree.map(jnp.zeros_like, params)
    new, _ = optim.update(zeros, optim.init(params), params, cfg)  # zero grads: only decay acts
    np.testing.assert_allclose(new["w"], 1 - 0.1 * 0.5)
    np.testing.assert_allclose(new["b"], 1.0)


def test_state_is_a_checkpointable_pytree():
    params = {"enc": {"w": jnp.ones((2, 2)), "b": jnp.zeros(2)}}
    state = optim.init(params)
    leaves = jax.tree.leaves(state)
    assert len(leaves) == 5 and all(isinstance(x, jax.Array) for x in leaves)
    assert state.step.dtype == jnp.int32 and state.mu["enc"]["w"].dtype == jnp.float32


@pytest.mark.parametrize("use_jit", [False, True])
def test_converges_on_quadratic(use_jit):
    target = {"w": jnp.array([[1.0, -2.0], [0.5, 3.0]]), "b": jnp.array([-1.0, 2.0])}
    loss = lambda p: sum(jnp.sum((p[k] - target[k]) ** 2) for k in p)
    cfg = optim.AdamWConfig(lr=0.1, weight_decay=0.0, clip_norm=10.0, warmup_steps=10,
                            total_steps=300, min_lr_ratio=0.01)

    def step(p, s):
        return optim.update(jax.grad(loss)(p), s, p, cfg)

    step = jax.jit(step) if use_jit else step
    p = jax.tree.map(jnp.zeros_like, target)
    s = optim.init(p)
    for _ in range(300):
        p, s = step(p, s)
    assert float(loss(p)) < 1e-4


@pytest.mark.parametrize("field,value", [("lr", float("nan")), ("lr", 0.0), ("lr", -1e-3), ("lr", float("inf")),
                                         ("b1", 1.0), ("b2", -0.1), ("eps", 0.0), ("weight_decay", -1.0),
                                         ("clip_norm", float("nan")), ("warmup_steps", -1), ("min_lr_ratio", 1.5)])
def test_bad_hyper_parameters_are_refused(field, value):
    with pytest.raises(ValueError, match=rf"^{field}={value!r}: expected a finite number"):
        optim.AdamWConfig(**{field: value})


def test_scale_lr():
    assert optim.scale_lr(1e-4, 1024, 256, "none") == 1e-4
    assert optim.scale_lr(1e-4, 1024, 256, "sqrt") == pytest.approx(2e-4)
    assert optim.scale_lr(1e-4, 1024, 256, "linear") == pytest.approx(4e-4)
    with pytest.raises(ValueError, match="lr scaling 'cubic'"):
        optim.scale_lr(1e-4, 1024, 256, "cubic")

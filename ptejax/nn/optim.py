"""AdamW of our own: per-leaf update lifted to pytrees, global-norm clipping, warmup + cosine.

The update for one array (t = step + 1, lr = schedule(step)):

    m  = b1 m + (1 - b1) g              v  = b2 v + (1 - b2) g^2
    m^ = m / (1 - b1^t)                 v^ = v / (1 - b2^t)
    p  = p - lr (m^ / (sqrt(v^) + eps) + wd p [p.ndim >= 2])

Weight decay is decoupled (Loshchilov & Hutter) and applies to matrices/kernels only, never to
biases, norm scales or other 1-D leaves (the nanoGPT rule). Gradients are clipped by their global
norm before the moments see them. The optimiser state is a pytree (`OptState`) of plain arrays, so
it checkpoints with the params.
"""

import dataclasses
import math
from typing import Any, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np


@dataclasses.dataclass(frozen=True)
class AdamWConfig:
    """Static AdamW hyper-parameters and the learning-rate schedule."""

    lr: float = 1e-4
    b1: float = 0.9
    b2: float = 0.999
    eps: float = 1e-8
    weight_decay: float = 1e-4
    clip_norm: float = 1.0  # 0 disables clipping
    warmup_steps: int = 0
    total_steps: int = 0  # 0: constant lr after warmup; else cosine decay to min_lr_ratio * lr
    min_lr_ratio: float = 0.1
    # True: ONE update over all leaves concatenated (the same arithmetic) instead of a kernel or two per leaf:
    # hundreds of small per-leaf kernels take far longer than the few bytes they move. Off by default until it
    # is timed (the `flatopt` row of jobs/train_bench.sh; experiments/RESULTS.md).
    flat: bool = False

    def __post_init__(self):
        """One clear error per bad value (a NaN learning rate would train NaN weights without a word)."""
        checks = {"lr": self.lr > 0, "b1": 0 <= self.b1 < 1, "b2": 0 <= self.b2 < 1, "eps": self.eps > 0,
                  "weight_decay": self.weight_decay >= 0, "clip_norm": self.clip_norm >= 0,
                  "warmup_steps": self.warmup_steps >= 0, "total_steps": self.total_steps >= 0,
                  "min_lr_ratio": 0 <= self.min_lr_ratio <= 1}
        allowed = {"lr": "> 0", "b1": "in [0, 1)", "b2": "in [0, 1)", "eps": "> 0", "weight_decay": ">= 0",
                   "clip_norm": ">= 0 (0: off)", "warmup_steps": ">= 0", "total_steps": ">= 0",
                   "min_lr_ratio": "in [0, 1]"}
        for name, ok in checks.items():
            v = getattr(self, name)
            if not (math.isfinite(v) and ok):
                raise ValueError(f"{name}={v!r}: expected a finite number {allowed[name]}")


LR_SCALING = ("none", "sqrt", "linear")


def scale_lr(lr: float, batch: int, ref_batch: int, rule: str = "none") -> float:
    """A learning rate tuned at ref_batch, for `batch`: as is, x sqrt(batch / ref_batch) or x batch / ref_batch."""
    if rule not in LR_SCALING:
        raise ValueError(f"lr scaling {rule!r}: expected one of {LR_SCALING}")
    if rule != "none" and (batch < 1 or ref_batch < 1):
        raise ValueError(f"batch={batch}, ref_batch={ref_batch}: expected positive batch sizes")
    ratio = 1.0 if rule == "none" else batch / ref_batch
    return lr * (math.sqrt(ratio) if rule == "sqrt" else ratio)


class OptState(NamedTuple):
    """AdamW state: the number of updates taken and the first/second moments (params-shaped)."""

    step: jax.Array  # () int32
    mu: Any
    nu: Any


def warmup_cosine(step, cfg: AdamWConfig, lr=None):
    """Learning rate at `step` (0-based): linear warmup, then cosine decay to min_lr_ratio * lr (lr: cfg's, or traced)."""
    lr = cfg.lr if lr is None else lr
    step = jnp.asarray(step, jnp.float32)
    warm = jnp.minimum(1.0, (step + 1.0) / max(cfg.warmup_steps, 1))
    if cfg.total_steps <= 0:
        return lr * warm
    span = max(cfg.total_steps - cfg.warmup_steps, 1)
    progress = jnp.clip((step - cfg.warmup_steps) / span, 0.0, 1.0)
    cosine = 0.5 * (1.0 + jnp.cos(math.pi * progress))
    decay = cfg.min_lr_ratio + (1.0 - cfg.min_lr_ratio) * cosine
    return lr * jnp.where(step < cfg.warmup_steps, warm, decay)


def schedule(cfg: AdamWConfig):
    """The schedule as a `step -> lr` function."""
    return lambda step: warmup_cosine(step, cfg)


def global_norm(tree) -> jax.Array:
    """Euclidean norm of all leaves together (accumulated in float32)."""
    leaves = jax.tree.leaves(tree)
    return jnp.sqrt(sum(jnp.sum(jnp.square(x.astype(jnp.float32))) for x in leaves))


def clip_by_global_norm(grads, max_norm: float):
    """Scale `grads` so that their global norm is at most `max_norm` (no-op when max_norm <= 0)."""
    if max_norm <= 0:
        return grads
    norm = global_norm(grads)
    scale = jnp.where(norm > max_norm, max_norm / norm, 1.0)
    return jax.tree.map(lambda g: g * scale.astype(g.dtype), grads)


def decays(p) -> bool:
    """Whether a leaf gets weight decay: matrices and conv kernels (ndim >= 2) only."""
    return p.ndim >= 2


def decay_mask(params):
    """Pytree of bools mirroring `params`: True where weight decay applies."""
    return jax.tree.map(decays, params)


def adamw_leaf(g, m, v, p, t, lr, cfg: AdamWConfig):
    """One AdamW update of a single array; t is the 1-based update count. Returns (p, m, v)."""
    m = cfg.b1 * m + (1.0 - cfg.b1) * g
    v = cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g)
    m_hat = m / (1.0 - cfg.b1**t)
    v_hat = v / (1.0 - cfg.b2**t)
    delta = m_hat / (jnp.sqrt(v_hat) + cfg.eps)
    if decays(p):
        delta = delta + cfg.weight_decay * p
    return (p - lr * delta).astype(p.dtype), m, v


def flatten(tree) -> jax.Array:
    """All leaves raveled and concatenated in float32: (N,)."""
    return jnp.concatenate([x.astype(jnp.float32).ravel() for x in jax.tree.leaves(tree)])


def unflatten(flat, like):
    """Inverse of flatten: the (N,) vector cut into leaves shaped and typed like `like`'s."""
    leaves = jax.tree.leaves(like)
    parts = jnp.split(flat, np.cumsum([x.size for x in leaves])[:-1])
    return jax.tree.unflatten(jax.tree.structure(like), [q.reshape(x.shape).astype(x.dtype) for q, x in zip(parts, leaves)])


def flat_update(grads, state, params, lr, cfg: AdamWConfig):
    """update() as one elementwise program over the concatenated leaves. Returns (new_params, new_state)."""
    g, m, v, p = (flatten(x) for x in (grads, state.mu, state.nu, params))
    if cfg.clip_norm > 0:
        norm = jnp.sqrt(jnp.sum(jnp.square(g)))
        g = g * jnp.where(norm > cfg.clip_norm, cfg.clip_norm / norm, 1.0)
    decay = jnp.concatenate([jnp.full(x.size, float(decays(x)), jnp.float32) for x in jax.tree.leaves(params)])
    t = (state.step + 1).astype(jnp.float32)
    m = cfg.b1 * m + (1.0 - cfg.b1) * g
    v = cfg.b2 * v + (1.0 - cfg.b2) * jnp.square(g)
    delta = (m / (1.0 - cfg.b1**t)) / (jnp.sqrt(v / (1.0 - cfg.b2**t)) + cfg.eps) + cfg.weight_decay * decay * p
    new = OptState(state.step + 1, unflatten(m, state.mu), unflatten(v, state.nu))
    return unflatten(p - lr * delta, params), new


def init(params) -> OptState:
    """Zero moments shaped like `params` (float32) and step 0."""
    zeros = lambda p: jnp.zeros(p.shape, jnp.float32)
    return OptState(jnp.zeros((), jnp.int32), jax.tree.map(zeros, params), jax.tree.map(zeros, params))


@jax.named_scope("adamw")
def update(grads, state: OptState, params, cfg: AdamWConfig, lr=None):
    """Clip, then apply one AdamW step to every leaf. Returns (new_params, new_state).

    lr: this step's learning rate (may be traced), instead of cfg's schedule."""
    lr = warmup_cosine(state.step, cfg) if lr is None else lr
    if cfg.flat:
        return flat_update(grads, state, params, lr, cfg)
    grads = clip_by_global_norm(grads, cfg.clip_norm)
    t = (state.step + 1).astype(jnp.float32)
    leaf = lambda g, m, v, p: adamw_leaf(g.astype(jnp.float32), m, v, p, t, lr, cfg)
    out = jax.tree.map(leaf, grads, state.mu, state.nu, params)  # each leaf -> (p, m, v)
    triple = jax.tree.structure((0, 0, 0))
    new_p, new_m, new_v = jax.tree.transpose(jax.tree.structure(params), triple, out)
    return new_p, OptState(state.step + 1, new_m, new_v)

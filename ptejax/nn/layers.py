"""Parameter specs and the small layers ACT and its vision backbone share (dense, norms, dropout).

Precision is read from a config with two dtypes (act.ACTConfig): `mdt`, the dtype of matmul and
convolution operands, and `adt`, the dtype of their outputs and of the activations between them.
`adt` float32 is the original step. With `adt` bfloat16 a matmul writes bfloat16 (accumulating in
float32), so its backward pass gets bfloat16 cotangents as well: with float32 outputs JAX converts
the bfloat16 operand of each backward matmul to float32, and XLA runs it as an f32 (TF32) GEMM.
"""

import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp


class Init(NamedTuple):
    """How to initialise one leaf: normal(0, std) if std > 0, else filled with `fill`."""

    shape: tuple
    std: float = 0.0
    fill: float = 0.0


def is_init(x) -> bool:
    """Leaf test for parameter specs (an Init is a tuple, which jax.tree would descend into)."""
    return isinstance(x, Init)


def materialize(key, tree):
    """Nested dict of Init -> nested dict of float32 arrays."""
    leaves, treedef = jax.tree.flatten(tree, is_leaf=is_init)
    return draw(key, tuple(leaves), treedef)


@functools.partial(jax.jit, static_argnums=(1, 2))
def draw(key, leaves, treedef):
    """Arrays for the Init leaves, every random one sliced from ONE normal draw."""
    # One draw, not one per leaf: eager per-leaf draws compile a PRNG program per distinct shape,
    # which costs seconds of CPU compile even for the tiny model.
    z = jax.random.normal(key, (sum(math.prod(x.shape) for x in leaves if x.std > 0),))
    out, at = [], 0
    for x in leaves:
        n = math.prod(x.shape)
        if x.std > 0:
            out.append(z[at:at + n].reshape(x.shape) * x.std)
            at += n
        else:
            out.append(jnp.full(x.shape, x.fill, jnp.float32))
    return jax.tree.unflatten(treedef, out)


def shapes(tree):
    """Nested dict of Init -> the same tree of float32 ShapeDtypeStructs (for eval_shape)."""
    return jax.tree.map(lambda s: jax.ShapeDtypeStruct(s.shape, jnp.float32), tree, is_leaf=is_init)


def dense_spec(d_in, d_out):
    """Linear layer with fan-in scaled normal weights and zero bias."""
    return {"w": Init((d_in, d_out), 1.0 / math.sqrt(d_in)), "b": Init((d_out,))}


def dense(p, x, cfg, out_dtype=None):
    """x @ w + b: operands in cfg.mdt, accumulated in float32, returned in out_dtype (default cfg.adt)."""
    out_dtype = cfg.adt if out_dtype is None else out_dtype
    y = jnp.einsum("...i,io->...o", x.astype(cfg.mdt), p["w"].astype(cfg.mdt), preferred_element_type=out_dtype)
    return y + p["b"].astype(out_dtype)


def concat_dense(ps):
    """Several dense layers on the same input as one: (D, sum O) weights, split after the matmul."""
    return {"w": jnp.concatenate([p["w"] for p in ps], 1), "b": jnp.concatenate([p["b"] for p in ps])}


def norm_spec(d):
    """LayerNorm / GroupNorm scale and bias."""
    return {"scale": Init((d,), fill=1.0), "bias": Init((d,))}


@jax.named_scope("layer_norm")
def layer_norm(p, x, eps=1e-5):
    """LayerNorm over the last axis, in float32."""
    mean = x.mean(-1, keepdims=True)
    var = jnp.square(x - mean).mean(-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + eps) * p["scale"] + p["bias"]


@jax.named_scope("group_norm")
def group_norm(p, x, groups, eps=1e-5):
    """GroupNorm of an (N, H, W, C) feature map: statistics per image and channel group, in float32.

    A float32 input takes the two-pass variance (the original); a low-precision one takes both
    moments in ONE pass (E[x^2] - E[x]^2 in float32), which XLA fuses into a single reduction
    over the bfloat16 map, and returns that dtype.
    """
    n, h, w, c = x.shape
    g = x.reshape(n, h, w, groups, c // groups).astype(jnp.float32)
    mean = g.mean((1, 2, 4), keepdims=True)
    if x.dtype == jnp.float32:
        var = jnp.square(g - mean).mean((1, 2, 4), keepdims=True)
    else:
        var = jnp.maximum(jnp.square(g).mean((1, 2, 4), keepdims=True) - jnp.square(mean), 0.0)
    y = ((g - mean) * jax.lax.rsqrt(var + eps)).reshape(x.shape) * p["scale"] + p["bias"]
    return y.astype(x.dtype)


@jax.named_scope("dropout")
def dropout(key, x, rate, train):
    """Inverted dropout; identity unless training (a traced rate always draws the mask)."""
    if not train or (isinstance(rate, (int, float)) and rate == 0.0):
        return x
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), jnp.zeros((), x.dtype))


def split(key, n):
    """n keys from `key`, or n Nones when there is no key (evaluation)."""
    return list(jax.random.split(key, n)) if key is not None else [None] * n

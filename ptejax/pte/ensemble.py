"""Proleptic temporal ensemble (paper eqs. 2-4): a ring buffer of the k latest chunks and their weighted mean.

Notation. The chunk pushed at step v holds C_v[c] = a_{v+c|v}, c = 0..k-1 (k = 25 here: the paper's
a_{t:t+24}). At step t the action for offset f is the weighted mean of B_{t+f}: the predictions
a_{t+f|t-j} = C_{t-j}[j+f] for the ages j = 0..k-1-f whose chunk exists. The weight of the entry
with index i is exp(-m*i); newest-first (paper eq. 3, the default) sets i = j, oldest-first (the
ACT and LeRobot code) sets i = J-1-j, J being the number of existing entries.

The state is O(k^2 D) per env whatever the episode length, and each step touches only O(k D) of it:
push writes one row of the ring, action gathers one prediction from each of k rows. Leading batch
dims broadcast natively (all envs of a batch push at every step, so they share one ring position,
and push is one strided write); jax.vmap over single-env states works too.
"""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

PAPER_M = 0.05  # the paper's slope, newest-first
ACT_M = 0.01  # the original ACT code's slope, oldest-first


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class EnsembleState:
    """The k latest chunks of one env, or of a batch of envs that push together."""

    buf: jax.Array  # (..., k, k, D) ring of chunks; the chunk pushed j steps ago is in row (head-1-j) % k
    head: jax.Array  # () int32, the row the next chunk goes to; one for the batch, as all envs push at once
    n: jax.Array  # (...) int32, chunks pushed since each env's reset, saturating at k (older rows are stale)

    @property
    def k(self) -> int:
        """Chunk length."""
        return self.buf.shape[-3]

    @property
    def d(self) -> int:
        """Action size."""
        return self.buf.shape[-1]

    @property
    def batch_shape(self) -> tuple:
        """Leading batch dims (() for one env)."""
        return self.n.shape


def init(k: int, d: int, batch_shape=(), dtype=jnp.float32) -> EnsembleState:
    """An empty ensembler for chunks of k actions of size d, with leading batch dims batch_shape.

    Args:
      k: chunk length (actions per chunk), k >= 1.
      d: action size, d >= 1.
      batch_shape: leading batch dims, () for one env.
      dtype: floating dtype of the stored chunks and the returned actions.
    Returns:
      An EnsembleState holding no chunk.
    """
    if int(k) < 1 or int(d) < 1:
        raise ValueError(f"need k >= 1 and d >= 1, got k={k}, d={d}")
    batch_shape = tuple(batch_shape)
    return EnsembleState(
        buf=jnp.zeros(batch_shape + (k, k, d), dtype),
        head=jnp.zeros((), jnp.int32),
        n=jnp.zeros(batch_shape, jnp.int32),
    )


def reset(state: EnsembleState, done=None) -> EnsembleState:
    """Forget all chunks (of every env, or only where done is True, for auto-reset in a batch).

    Args:
      state: the ensembler.
      done: optional bool array broadcastable to state.batch_shape; None resets every env.
    Returns:
      The state with the chosen envs emptied. Their rows are left in place, masked out by n = 0.
    """
    if done is None:
        return dataclasses.replace(state, n=jnp.zeros_like(state.n))
    return dataclasses.replace(state, n=jnp.where(done, 0, state.n))


def push(state: EnsembleState, chunk) -> EnsembleState:
    """Store the chunk predicted at the current step; the oldest chunk (k steps ago) drops out.

    Args:
      state: the ensembler.
      chunk: (*batch_shape, k, D) actions for steps t..t+k-1 predicted at step t.
    Returns:
      The updated state.
    """
    _check_state(state)
    chunk = jnp.asarray(chunk)
    expected = state.batch_shape + (state.k, state.d)
    if chunk.shape != expected:
        raise ValueError(f"chunk has shape {chunk.shape}; expected {expected} (batch_shape + (k, D))")
    # Overwrite the oldest row in place: a step writes k*D numbers per env, not k*k*D.
    row = chunk.astype(state.buf.dtype)[..., None, :, :]  # (..., 1, k, D)
    buf = lax.dynamic_update_index_in_dim(state.buf, row, state.head, axis=state.buf.ndim - 3)
    return EnsembleState(buf=buf, head=(state.head + 1) % state.k, n=jnp.minimum(state.n + 1, state.k))


def action(state: EnsembleState, f, m=PAPER_M, *, newest_first: bool = True):
    """The executed action a_t: the weighted mean of the predictions for step t+f (eq. 3 on B_{t+f}).

    Args:
      state: the ensembler, after the push of step t.
      f: proleptic offset, integer in [0, k); a Python/NumPy int, or a traced int (e.g. under vmap).
        A concrete f out of range raises ValueError. A traced one is clipped into [0, k) and
        reported by ok = False.
      m: weight slope, w_i = exp(-m*i); any real (0: plain mean; negative: favour the far end).
        May be traced. f and m may also be arrays broadcastable to state.batch_shape.
      newest_first: True: i = 0 is the newest prediction (paper eq. 3); False: i = 0 is the oldest
        (ACT / LeRobot code). A static Python bool.
    Returns:
      (a, ok): a (*batch_shape, D) the action; ok (*batch_shape) bool, False where f is out of range
      (a is then the action for the clipped f) or where no chunk was pushed yet (a is then zeros).
      a is NaN-free whenever the pushed chunks and m are finite (any finite m, -1e38 and 1e38 too).
    """
    _check_state(state)
    _check_f(f, state.k)
    _check_order(newest_first)
    bs, k = state.batch_shape, state.k
    f = _broadcastable(jnp.asarray(f).astype(jnp.int32), bs, "f")
    m = _broadcastable(jnp.asarray(m, state.buf.dtype), bs, "m")
    ok = jnp.broadcast_to((f >= 0) & (f < k) & (state.n > 0), bs)
    x, live = predictions(state, jnp.clip(f, 0, k - 1))  # (..., k, D), (..., k)
    w = _weights(live, m[..., None], newest_first)  # (..., k)
    # where(), not w * x alone: a stale or clipped entry could hold inf/NaN, and 0 * NaN = NaN.
    x = jnp.where(live[..., None], x, 0)
    total = jnp.sum(w, axis=-1, keepdims=True)
    a = jnp.einsum("...j,...jd->...d", w, x) / jnp.where(total > 0, total, 1)  # zeros where nothing is live
    return a, ok


def step(state: EnsembleState, chunk, f, m=PAPER_M, *, newest_first: bool = True):
    """Push the chunk predicted at step t, then return a_t: (state, a, ok) as in push and action."""
    state = push(state, chunk)
    a, ok = action(state, f, m, newest_first=newest_first)
    return state, a, ok


def ensemble_episode(chunks, f, m=PAPER_M, *, newest_first: bool = True):
    """The actions executed over an episode, given the chunk predicted at each of its steps (lax.scan).

    Args:
      chunks: (T, k, D) chunk predicted at step t, for t = 0..T-1 (vmap for a batch of episodes).
      f, m, newest_first: as in action (f and m may be traced).
    Returns:
      (actions, ok): actions (T, D) with actions[t] = a_t; ok () bool, False if a traced f was out
      of range (the actions are then those for the clipped f).
    """
    chunks = jnp.asarray(chunks)
    if chunks.ndim != 3:
        raise ValueError(f"chunks has shape {chunks.shape}; expected (T, k, D)")
    _, k, d = chunks.shape
    _check_f(f, k)
    dtype = chunks.dtype if jnp.issubdtype(chunks.dtype, jnp.floating) else jnp.float32
    body = functools.partial(_episode_body, f=f, m=m, newest_first=newest_first)
    _, (actions, ok) = lax.scan(body, init(k, d, dtype=dtype), chunks)
    return actions, jnp.all(ok)


def _episode_body(state, chunk, f, m, newest_first):
    """Scan body of ensemble_episode: one step, emitting (a, ok)."""
    state, a, ok = step(state, chunk, f, m, newest_first=newest_first)
    return state, (a, ok)


def predictions(state: EnsembleState, f):
    """B_{t+f} by age j: x[..., j, :] = a_{t+f|t-j} (..., k, D), and live (..., k): that entry exists.

    f: an int array broadcastable to batch_shape, already in [0, k) (`action` clips it). Used by
    `action` and by adaptive offsets that read the spread of B_{t+f} (ptejax.pte.schedules).
    """
    k, bs = state.k, state.batch_shape
    j = jnp.arange(k)
    rows = (state.head - 1 - j) % k  # (k,) row of the chunk pushed j steps ago
    # Entries with j + f >= k are past their chunk's end: clip the column, mask them below.
    flat = rows * k + jnp.minimum(j + f[..., None], k - 1)  # (k,) or f's dims + (k,)
    buf = state.buf.reshape(bs + (k * k, state.d))  # (..., k*k, D)
    if flat.ndim == 1:  # one f for the batch: a gather with shared indices, k*D numbers per env
        x = jnp.take(buf, flat, axis=-2, mode="clip")
    else:
        x = jnp.take_along_axis(buf, jnp.broadcast_to(flat, bs + (k,))[..., None], axis=-2, mode="clip")
    live = (j < state.n[..., None]) & (j + f[..., None] < k)  # (..., k)
    return x, live


def _weights(live, m, newest_first: bool):
    """Unnormalised weights exp(-m*i) over the live entries (..., k), scaled so the largest is 1."""
    j = jnp.arange(live.shape[-1])
    count = jnp.sum(live, axis=-1, keepdims=True)  # (..., 1)
    i = j if newest_first else count - 1 - j  # live entries are the ages 0..count-1
    # exp(-m*i - max_i(-m*i)): the largest live exponent is 0 (at i = 0 for m >= 0, at i = count-1 for m < 0), so
    # for m < 0 write it as m*(count-1-i), which never forms -m*i: any finite m (even -1e38, where -m*i overflows
    # and inf - inf gave NaN) gives finite weights, one of them 1; m >= 0 keeps the exponent -m*i as it was.
    z = jnp.where(live, jnp.where(m >= 0, -m * i, m * (count - 1 - i)), 0)
    return jnp.where(live, jnp.exp(z), 0)


def _broadcastable(x, batch_shape: tuple, name: str):
    """x, checked to broadcast to batch_shape without adding dims (f and m are per env or shared)."""
    try:
        fits = jnp.broadcast_shapes(x.shape, batch_shape) == batch_shape
    except ValueError:
        fits = False
    if not fits:
        raise ValueError(f"{name} has shape {x.shape}; expected one broadcastable to batch_shape {batch_shape}")
    return x


def _check_state(state: EnsembleState):
    """The ring position is shared by the batch; a stacked state must be used through vmap."""
    if state.head.ndim != 0:
        raise ValueError(
            f"state.head has shape {state.head.shape}, expected (): a state stacked from single-env "
            "states must be used under jax.vmap; for a native batch use init(k, d, batch_shape), and "
            "reset(state, done) rather than selecting between states with jnp.where"
        )


def _check_f(f, k: int):
    """Reject a non-integer f, and a concrete f outside [0, k); a traced int f is checked at run time."""
    if isinstance(f, jax.core.Tracer):
        if not jnp.issubdtype(f.dtype, jnp.integer):
            raise TypeError(f"f must be an integer, got a traced {f.dtype}")
        return
    fa = np.asarray(f)
    if not np.issubdtype(fa.dtype, np.integer):
        raise TypeError(f"f must be an integer, got {f!r}")
    if np.any((fa < 0) | (fa >= k)):
        raise ValueError(f"f={f} is outside [0, k) = [0, {k})")


def _check_order(newest_first):
    """newest_first selects code paths, so it must be a static Python bool."""
    if not isinstance(newest_first, (bool, np.bool_)):
        raise TypeError(f"newest_first must be a Python bool, got {type(newest_first).__name__}")

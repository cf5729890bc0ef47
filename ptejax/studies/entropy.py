"""Per-frame action entropy of a demonstration under a proxy ACT policy (DemoSpeedup's signal).

DemoSpeedup (Guo et al. 2025, arXiv 2506.05064) trains a generative proxy policy on the normal-speed
demonstrations, samples it at every frame t and estimates the entropy of a_t from the samples a^i_j[t]
of the chunks predicted at the frames j = t-K+1 .. t (i: samples), with a kernel density estimate.
Low entropy marks precise sections (keep them slow), high entropy casual ones (downsample them more).

Here the proxy is an ACT policy and its samples come from the CVAE prior, z ~ N(0, I), at every
frame's teacher-forced observation (the demonstration's own t-1, t). In place of the KDE entropy we
take the samples' spread (RMS distance of the TCP positions from their mean, the worse arm): a
Gaussian's entropy is monotone in it, and the segmentation thresholds a quantile, which a monotone
map leaves unchanged. If the decoder ignores z (a collapsed posterior, KL ~ 0), the z-samples agree
and only the spread across the chunks j remains; `spread` reports both so a run can say which.
"""
from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.pte import schedules
from ptejax.policies import act


def histories(arrays: dict, keys=("pose", "state"), n_obs: int = 2) -> dict:
    """Teacher-forced observation histories of one episode: {key: (T, n_obs, D)}, frame t-1 clamped at 0."""
    t = np.arange(len(arrays["pose"]))
    idx = np.maximum(t[:, None] - np.arange(n_obs - 1, -1, -1), 0)  # (T, n_obs)
    return {k: arrays[k][idx] for k in keys if k in arrays}


@functools.partial(jax.jit, static_argnames=("cfg", "samples"))
def chunk_samples(params, cfg: act.ACTConfig, norm, obs: dict, key, samples: int):
    """(T, K, k, 26) chunks: at every frame's history obs {key: (T, n_obs, D)}, K = samples latents z ~ N(0, I)."""
    zs = jax.random.normal(key, (samples, cfg.latent))  # the same K draws at every frame
    per_frame = lambda o: jax.vmap(lambda z: act.infer(params, cfg, norm, o, z))(zs)
    return jax.vmap(per_frame)(obs)


def spread(chunks: np.ndarray, window: int | None = None) -> dict:
    """Per-frame spread (m) of the predictions of a_t: "spread" over the chunks of frames t-window+1..t and
    every sample (DemoSpeedup's set), "z_spread" over the samples of frame t alone; each (T,).

    chunks: (T, K, k, D); window defaults to k (every chunk that predicts a_t).
    """
    chunks = np.asarray(chunks)
    n, _, k, _ = chunks.shape
    window = k if window is None else int(window)
    p = np.asarray(schedules.arm_positions(jnp.asarray(chunks)))  # (T, K, k, 2, 3)
    rms = lambda x: float(np.sqrt(np.max(np.mean(np.sum(np.square(x - x.mean(0)), -1), 0))))  # x (N, 2, 3)
    out = {"spread": np.zeros(n), "z_spread": np.zeros(n)}
    for t in range(n):
        js = np.arange(max(0, t - min(window, k) + 1), t + 1)
        out["spread"][t] = rms(p[js, :, t - js].reshape(-1, 2, 3))  # a^i_j[t] = chunk of frame j, index t - j
        out["z_spread"][t] = rms(p[t, :, 0])
    return out


def precise(values: np.ndarray, threshold: float, pad: int = 0) -> np.ndarray:
    """(T,) bool: frames at or below threshold, each precise frame widened by `pad` frames either side."""
    low = np.asarray(values) <= threshold
    if pad <= 0:
        return low
    idx = np.flatnonzero(low)
    out = np.zeros_like(low)
    for i in idx:
        out[max(0, i - pad):i + pad + 1] = True
    return out

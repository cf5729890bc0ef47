"""A spatial-softmax keypoint readout of feature grids: where things are, read locally, per eye.

The estimator's flat readout (one layer over the whole flattened grid) lets every cell, the arms' included,
move every block's estimate; on four blocks it learned its training episodes' scenes and read untouched
blocks 3x worse in fresh ones (RESULTS.md). Here each of K keypoints is a softmax over ONE eye's cells of a
1x1 projection of the features (Levine et al. 2016, "deep spatial autoencoders"): its output is the expected
cell position (x, y) and the expected value of F projected features there (colour, yaw, ...). A block's
image position then comes from where its detector fires, whatever the rest of the scene shows.
"""

import jax
import jax.numpy as jnp

from ptejax.nn.layers import dense, dense_spec

FEATURES = 16  # F: the projected features each keypoint carries besides its position


def spec(c: int, k: int) -> dict:
    """K keypoints over grids of C channels: their logits and their carried features, both 1x1 projections."""
    return {"logits": dense_spec(c, k), "values": dense_spec(c, FEATURES)}


def out_dim(eyes: int, k: int) -> int:
    """The readout's length for `eyes` eyes of K keypoints: (x, y) and F features each."""
    return eyes * k * (2 + FEATURES)


def apply(p, grid, cfg):
    """(n, h, 2w, C) stereo-pair grids (eyes side by side) -> (n * 2 * K * (2 + F),) keypoints in float32."""
    n, h, w2, c = grid.shape
    if w2 % 2:
        raise ValueError(f"feature grid {grid.shape}: its width {w2} does not split into two eyes")
    w = w2 // 2
    eyes = grid.reshape(n, h, 2, w, c).transpose(0, 2, 1, 3, 4).reshape(n * 2, h * w, c)  # (E, h*w, C)
    logits = dense(p["logits"], eyes, cfg, jnp.float32)  # (E, h*w, K)
    prob = jax.nn.softmax(logits, axis=1)  # over one eye's cells
    ys, xs = jnp.meshgrid((jnp.arange(h) + 0.5) / h * 2 - 1, (jnp.arange(w) + 0.5) / w * 2 - 1, indexing="ij")
    cells = jnp.stack([xs.ravel(), ys.ravel()], -1)  # (h*w, 2) cell centres in [-1, 1]
    where = jnp.einsum("ehk,hd->ekd", prob, cells)  # (E, K, 2)
    what = jnp.einsum("ehk,ehf->ekf", prob, dense(p["values"], eyes, cfg, jnp.float32))  # (E, K, F)
    return jnp.concatenate([where, what], -1).reshape(-1)

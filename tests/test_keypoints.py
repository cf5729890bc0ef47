"""The spatial-softmax keypoint readout against a brute-force NumPy reference, and where a lone hot cell puts it."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.nn import keypoints
from ptejax.policies import act
from ptejax.nn.layers import materialize


def reference(p, grid):
    """keypoints.apply by loops: per pair, per eye, per keypoint, a softmax over that eye's cells."""
    grid = np.asarray(grid, np.float64)
    n, h, w2, c = grid.shape
    w = w2 // 2
    wl, bl = np.asarray(p["logits"]["w"], np.float64), np.asarray(p["logits"]["b"], np.float64)
    wv, bv = np.asarray(p["values"]["w"], np.float64), np.asarray(p["values"]["b"], np.float64)
    out = []
    for i in range(n):
        for eye in range(2):
            cells = grid[i, :, eye * w:(eye + 1) * w].reshape(h * w, c)
            logit, value = cells @ wl + bl, cells @ wv + bv  # (h*w, K), (h*w, F)
            for k in range(wl.shape[1]):
                prob = np.exp(logit[:, k] - logit[:, k].max())
                prob /= prob.sum()
                x = sum(prob[r * w + col] * ((col + 0.5) / w * 2 - 1) for r in range(h) for col in range(w))
                y = sum(prob[r * w + col] * ((r + 0.5) / h * 2 - 1) for r in range(h) for col in range(w))
                out += [x, y, *(prob @ value)]
    return np.array(out)


CFG = act.preset("tiny")


def test_keypoints_match_the_reference():
    p = materialize(jax.random.PRNGKey(0), keypoints.spec(5, 3))
    grid = jax.random.normal(jax.random.PRNGKey(1), (3, 2, 8, 5))  # three pairs of 2 x 4 cells an eye
    got = np.asarray(keypoints.apply(p, grid, CFG))
    assert got.shape == (keypoints.out_dim(6, 3),)
    np.testing.assert_allclose(got, reference(p, grid), rtol=1e-4, atol=1e-5)


def test_a_lone_hot_cell_is_where_the_keypoint_goes():
    """Channel 0 hot at row 1, column 2 of the right eye (of 4 x 4): that eye's keypoint sits on the cell's centre,
    the left eye's (all cells alike) on the grid's middle."""
    p = {"logits": {"w": jnp.array([[50.0]] + [[0.0]] * 3), "b": jnp.zeros(1)},
         "values": {"w": jnp.zeros((4, keypoints.FEATURES)), "b": jnp.zeros(keypoints.FEATURES)}}
    grid = jnp.zeros((1, 4, 8, 4)).at[0, 1, 4 + 2, 0].set(1.0)
    out = np.asarray(keypoints.apply(p, grid, CFG)).reshape(2, 1, 2 + keypoints.FEATURES)
    np.testing.assert_allclose(out[0, 0, :2], [0.0, 0.0], atol=1e-6)
    np.testing.assert_allclose(out[1, 0, :2], [(2 + 0.5) / 4 * 2 - 1, (1 + 0.5) / 4 * 2 - 1], atol=1e-6)


def test_a_grid_that_does_not_split_into_eyes_is_refused():
    p = materialize(jax.random.PRNGKey(0), keypoints.spec(5, 3))
    with pytest.raises(ValueError, match="width 7 does not split into two eyes"):
        keypoints.apply(p, jnp.zeros((1, 2, 7, 5)), CFG)
    with pytest.raises(ValueError, match="estimator_keypoints=-1"):
        act.preset("tiny", estimator_keypoints=-1)

"""The perception probe: it must find a bright square's position in synthetic images."""

import numpy as np
import pytest

from ptejax import probe


def squares(n, seed):
    """Images (n, 3, 16, 32, 3) with a white 3 x 3 square in pair 0's left eye at a position that is xy."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 1, (n, 2)).astype(np.float32)
    images = np.zeros((n, 3, 16, 32, 3), np.uint8)
    for i, (x, y) in enumerate(xy):
        r, c = int(round(y * 12)), int(round(x * 12))
        images[i, 0, r:r + 3, c:c + 3] = 255
    return images, xy


def test_probe_locates_a_square_far_better_than_blind():
    images, xy = squares(256, 0)
    held, held_xy = squares(64, 1)
    import jax
    res = probe.fit(jax.random.PRNGKey(0), probe.ProbeConfig(cnn_channels=(8, 8), steps=300, batch=32, lr=3e-3),
                    images, xy, held, held_xy)
    assert res["held_mm"]["mean"] < 0.35 * res["prior_mm_mean"], res["held_mm"]  # pixels of 1/12: ~40 mm a pixel
    assert res["loss"][-1] < 0.5 * res["loss"][0]


def test_parse_setting():
    assert probe.parse_setting("64x48:4") == ((48, 64), 4) and probe.parse_setting("128X96") == ((96, 128), 1)
    for bad in ("64x48:0", "64by48", "2x2:1"):
        with pytest.raises(ValueError, match=f"setting '{bad}': expected WxH or WxH:S"):
            probe.parse_setting(bad)


def test_head_camera_footprint_of_5mm():
    """Pinhole scale: 10x the pixels at 10x the height, more for a nearer block (the head camera is at y = -0.62)."""
    xy = np.array([[0.0, 0.0], [0.0, 0.3]])
    px = probe.head_px_per_5mm(48, xy)
    np.testing.assert_allclose(probe.head_px_per_5mm(480, xy), 10 * px, rtol=1e-6)
    assert px[0] > px[1] and 0.1 < px[1] < px[0] < 0.3  # a 6 cm block spans ~2 px at 48 x 64 per eye

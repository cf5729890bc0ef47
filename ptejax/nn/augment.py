"""Random-shift image augmentation (DrQ, Kostrikov et al. 2020), on device inside the train step.

Each view is padded by `pad` pixels on every side by repeating its edge pixels and cropped back
to its size at a random offset, i.e. shifted by (dy, dx) uniform in [-pad, pad]^2. One shift per
sample and camera: both eyes of a stereo pair share it (the pair's disparity, hence depth, is
kept) and so do the two observation steps t-1 and t (as DrQ shifts a frame stack as one; the
motion between them is kept). Eyes are shifted apart, so no pixel of one eye enters the other.
"""

import jax
import jax.numpy as jnp


def shift_view(img, dy, dx, pad):
    """(..., H, W, C) shifted by (dy, dx) in [-pad, pad] with edge replication."""
    h, w = img.shape[-3:-1]
    lead = [(0, 0)] * (img.ndim - 3)
    padded = jnp.pad(img, lead + [(pad, pad), (pad, pad), (0, 0)], mode="edge")
    start = [0] * (img.ndim - 3) + [pad + dy, pad + dx, 0]
    return jax.lax.dynamic_slice(padded, start, img.shape)


def random_shift(key, images, pad: int, limit=None):
    """uint8 (B, n_obs, 3, H, 2W, 3) stereo images, each (sample, camera) shifted at random; pad 0: as is.

    limit: shifts in [-limit, limit] instead of [-pad, pad] (may be traced, <= pad): the same images as pad = limit."""
    if pad == 0:
        return images
    b, t, cams, h, w2, c = images.shape
    limit = pad if limit is None else limit
    shifts = jax.random.randint(key, (b, cams, 2), -limit, limit + 1)  # (B, cams, [dy, dx])
    eyes = images.reshape(b, t, cams, h, 2, w2 // 2, c).transpose(0, 2, 1, 4, 3, 5, 6)  # (B, cams, T, 2, H, W, C)
    one = lambda x, s: shift_view(x, s[0], s[1], pad)  # x (T, 2, H, W, C): one camera of one sample
    out = jax.vmap(jax.vmap(one))(eyes, shifts)
    return out.transpose(0, 2, 1, 4, 3, 5, 6).reshape(images.shape)

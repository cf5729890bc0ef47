"""Stereo cameras by ray casting in pure JAX: the nearest hit of each pixel ray, Lambert-shaded.

Each pixel ray is intersected analytically with every geom of the scene (boxes by slabs, capsules
and spheres as capsules, planes), all in the geom's own frame; the nearest hit is shaded with a
directional light plus ambient, its colour taken from a per-episode `rgba (ngeom, 4)` argument
(alpha 0 hides a geom). Written for one env; vmap batches it.

Ray of pixel (i, j) (row i from the top, column j from the left) of a camera at c with axes R:
  d = R @ (u, v, -1),  u = (j + 0.5 - W/2) / f,  v = (H/2 - i - 0.5) / f,  f = (H/2) / tan(fovy/2)
(MuJoCo: the camera looks along its -z, +x right, +y up, fovy vertical). With d's camera-frame z
fixed to -1 the ray parameter t of a hit is its depth along the optical axis, in any frame.

Cost. The work is the grid of (geom, eye, row, column) intersection tests. Each test is linear in
the pixel indices up to one division or square root, and is written as broadcast elementwise maths
feeding one min-reduction over the geoms of each kind, every division and square root with a
single consumer, so that XLA fuses a kind's tests and their reduction into one kernel and never
stores the grid. Normals and colours are then computed for the hit geom only, from small
per-(geom, eye) tables gathered per pixel.
"""
from __future__ import annotations

import dataclasses
import numbers

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax

LIGHT_DIR = np.array([0.35, -0.55, 1.0]) / np.linalg.norm([0.35, -0.55, 1.0])  # towards the light
AMBIENT = (0.38, 0.14)  # lights on, lights off
DIFFUSE = (0.68, 0.10)
BACKGROUND = np.array([0.28, 0.31, 0.38])  # dim grey-blue where a ray hits nothing
BACKGROUND_OFF = 0.35  # background brightness factor with the lights off
DEPTH_FAR = 10.0  # depth (m) returned where a ray hits nothing
NEAR = 1e-3  # hits nearer than this (m of depth) are ignored: a camera inside a geom sees out of it
SPHERE_HALF_LEN = 1e-3  # a sphere is intersected as a capsule of this half length (m)
_MJ_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0], np.float32)

_KIND_BOX, _KIND_ROUND, _KIND_PLANE = 0, 1, 2
_KIND_OF_TYPE = {int(mujoco.mjtGeom.mjGEOM_BOX): _KIND_BOX, int(mujoco.mjtGeom.mjGEOM_CAPSULE): _KIND_ROUND,
                 int(mujoco.mjtGeom.mjGEOM_SPHERE): _KIND_ROUND, int(mujoco.mjtGeom.mjGEOM_PLANE): _KIND_PLANE}


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Per-eye image size; `depth` also returns the depth along the optical axis (m).

    `geom_last` only picks the memory layout of the intersection grid, (eye, row, column, geom)
    instead of (geom, eye, row, column); the images are the same, the speed may differ by device.
    `supersample` s > 1 casts s x s rays per pixel and averages them, as a camera's pixel integrates the
    light over its area: an edge inside a pixel then shows as a blend, so a block moved by a fraction of
    a pixel changes the image (with one ray per pixel it mostly does not). Depth is then the nearest.
    """

    height: int = 48
    width: int = 64
    depth: bool = False
    geom_last: bool = False
    supersample: int = 1

    def __post_init__(self):
        s = self.supersample
        if not (isinstance(s, numbers.Integral) and not isinstance(s, bool) and 1 <= s <= 8):
            raise ValueError(f"supersample={s!r}: allowed an int in [1, 8] (rays per pixel side)")


def default_rgba(model) -> np.ndarray:
    """Geom colours of a compiled model, MuJoCo's rule: a geom's own rgba if set, else its material's.

    MuJoCo uses the material colour unless the geom's rgba differs from the default (0.5, 0.5, 0.5, 1).

    Args:
      model: a mujoco.MjModel (or mjx.Model).
    Returns:
      (ngeom, 4) float32 RGBA, the renderer's `rgba` argument before per-episode overrides.
    """
    geom = np.asarray(model.geom_rgba, np.float32)
    matid = np.asarray(model.geom_matid)
    mat = np.asarray(model.mat_rgba, np.float32)[np.maximum(matid, 0)]
    use_mat = (matid >= 0) & np.all(geom == _MJ_DEFAULT_RGBA, axis=-1)
    return np.where(use_mat[:, None], mat, geom)


def _geom_kinds(m) -> np.ndarray:
    """Static kind (box, round = capsule or sphere, plane) of each geom; other types are unsupported."""
    types = [int(t) for t in np.asarray(m.geom_type)]
    bad = sorted(set(types) - set(_KIND_OF_TYPE))
    if bad:
        raise NotImplementedError(f"render: geom types {bad} (cylinder, ellipsoid, mesh, ...) unsupported")
    return np.array([_KIND_OF_TYPE[t] for t in types], np.int32)


def _half_len(m) -> jax.Array:
    """Segment half length of each geom as a capsule (capsule: size[1]; sphere: a tiny one)."""
    capsule = np.asarray(m.geom_type) == int(mujoco.mjtGeom.mjGEOM_CAPSULE)
    return jnp.where(capsule, m.geom_size[:, 1], SPHERE_HALF_LEN)


def _cameras(m, d, cam_ids: tuple[int, ...], h: int, w: int):
    """Origins (E, 3) and ray coefficients (E, 3, 3) of the eyes: world d(i, j) = c0 j + c1 i + c2."""
    ids = np.asarray(cam_ids)
    rot = d.cam_xmat[ids]  # (E, 3, 3), columns = camera axes in the world
    f = ((h / 2) / jnp.tan(jnp.deg2rad(m.cam_fovy[ids]) / 2))[:, None]  # (E, 1) focal length, pixels
    ex, ey, ez = rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]
    coef = jnp.stack([ex / f, -ey / f, ex * (0.5 - w / 2) / f + ey * (h / 2 - 0.5) / f - ez], axis=1)
    return d.cam_xpos[ids], coef


def _geom_frames(d, origin, coef):
    """The eyes seen from every geom's frame: origins (G, E, 3), ray coefficients (G, E, 3, 3), light (G, 3)."""
    rot = d.geom_xmat  # (G, 3, 3); R^T v takes a world vector v to the geom frame
    o = jnp.einsum("gyx,gey->gex", rot, origin[None] - d.geom_xpos[:, None])
    lcoef = jnp.einsum("gyx,ecy->gecx", rot, coef)
    light = jnp.einsum("gyx,y->gx", rot, jnp.asarray(LIGHT_DIR, jnp.float32))
    return o, lcoef, light


@dataclasses.dataclass(frozen=True)
class _Grid:
    """Layout of the intersection grid: (G, E, H, W), or (E, H, W, G) with geom_last."""

    h: int
    w: int
    geom_last: bool

    def lift(self, v):
        """(G, E) values, one per geom and eye, broadcast against the grid."""
        return v.T[:, None, None, :] if self.geom_last else v[:, :, None, None]

    def lin(self, c):
        """c[..., 0] j + c[..., 1] i + c[..., 2] over the grid, for (G, E, 3) coefficients."""
        jj = jnp.arange(self.w, dtype=jnp.float32)
        ii = jnp.arange(self.h, dtype=jnp.float32)
        jj, ii = (jj[:, None], ii[:, None, None]) if self.geom_last else (jj, ii[:, None])
        return self.lift(c[..., 0]) * jj + self.lift(c[..., 1]) * ii + self.lift(c[..., 2])

    def rays(self, o, lcoef):
        """Per-geom ray origins (3 x lifted (G, E)) and directions (3 x grid) in the geom frames."""
        return (tuple(self.lift(o[..., x]) for x in range(3)),
                tuple(self.lin(lcoef[..., x]) for x in range(3)))

    def per_geom(self, v, n_eye: int):
        """(G,) values broadcast against the grid."""
        return self.lift(jnp.broadcast_to(v[:, None], (v.shape[0], n_eye)))


def _box_t(grid: _Grid, o, lcoef, half):
    """Depth of each ray's first hit on each box (slabs), inf where missed: the grid."""
    (ox, oy, oz), dirs = grid.rays(o, lcoef)
    t_near, t_far = -jnp.inf, jnp.inf
    for x, ox_ in enumerate((ox, oy, oz)):
        inv = 1.0 / dirs[x]
        h_x = grid.per_geom(half[:, x], o.shape[1])
        t1, t2 = (-h_x - ox_) * inv, (h_x - ox_) * inv
        t_near = jnp.maximum(t_near, jnp.minimum(t1, t2))
        t_far = jnp.minimum(t_far, jnp.maximum(t1, t2))
    return jnp.where((t_near <= t_far) & (t_near > NEAR), t_near, jnp.inf)


def _round_t(grid: _Grid, o, lcoef, radius, half_len):
    """Depth of each ray's first hit on each capsule (axis z), inf where missed: the grid.

    A capsule is the union of a finite cylinder and two end spheres, so its first hit is the
    nearest of theirs. Each test is decided on the numerator of t = num / den (den > 0), so every
    division and square root has a single consumer (XLA then fuses the lot).
    """
    (ox, oy, oz), (dx, dy, dz) = grid.rays(o, lcoef)
    r2, hl = grid.per_geom(radius ** 2, o.shape[1]), grid.per_geom(half_len, o.shape[1])
    a = dx * dx + dy * dy  # infinite cylinder: a t^2 + 2 b t + c = 0
    b = ox * dx + oy * dy
    disc = b * b - a * (ox * ox + oy * oy - r2)
    num = -b - jnp.sqrt(jnp.maximum(disc, 0.0))
    on_body = (disc >= 0) & (jnp.abs(oz * a + num * dz) <= hl * a) & (num > NEAR * a)
    t_cyl = jnp.where(on_body, num / a, jnp.inf)
    dd, od, oo = a + dz * dz, b + oz * dz, ox * ox + oy * oy + oz * oz - r2

    def end_sphere(s):  # centred at (0, 0, s)
        bc = od - s * dz
        disc_s = bc * bc - dd * (oo - 2 * s * oz + s * s)
        num_s = -bc - jnp.sqrt(jnp.maximum(disc_s, 0.0))
        return jnp.where((disc_s >= 0) & (num_s > NEAR * dd), num_s / dd, jnp.inf)

    return jnp.minimum(t_cyl, jnp.minimum(end_sphere(hl), end_sphere(-hl)))


def _plane_t(grid: _Grid, o, lcoef, size):
    """Depth of each ray's hit on each plane (z = 0 of its frame, seen from +z), inf where missed.

    As in MuJoCo, size[0] and size[1] > 0 bound the plane to |x| <= size[0], |y| <= size[1].
    """
    (ox, oy, oz), (dx, dy, dz) = grid.rays(o, lcoef)
    n_eye = o.shape[1]
    bound = lambda s: grid.per_geom(jnp.where(s > 0, s, jnp.inf), n_eye)
    # hit at t = oz / -dz; with den = -dz > 0: t > NEAR, |ox + t dx| <= sx, |oy + t dy| <= sy
    den = -dz
    inside = (jnp.abs(ox * den + oz * dx) <= bound(size[:, 0]) * den) & \
        (jnp.abs(oy * den + oz * dy) <= bound(size[:, 1]) * den)
    return jnp.where((den > 0) & (oz > NEAR * den) & inside, oz / den, jnp.inf)


def _nearest(grid: _Grid, t, ids):
    """Min of t over its geom axis and the geom id attaining it: (E, H, W) each, id -1 where none."""
    axis = 3 if grid.geom_last else 0
    shape = [1] * 4
    shape[axis] = -1
    ids = jnp.broadcast_to(jnp.asarray(ids, jnp.int32).reshape(shape), t.shape)

    def pick(a, b):
        closer = b[0] < a[0]
        return jnp.where(closer, b[0], a[0]), jnp.where(closer, b[1], a[1])

    return lax.reduce((t, ids), (jnp.float32(jnp.inf), jnp.int32(-1)), pick, (axis,))


def _first_hit(grid: _Grid, m, rgba, o, lcoef):
    """Depth and geom id of every pixel ray's nearest visible hit: (E, H, W) each (id -1: none)."""
    kinds = _geom_kinds(m)
    visible = rgba[:, 3] > 0
    best = None
    for kind in (_KIND_BOX, _KIND_ROUND, _KIND_PLANE):
        g = np.flatnonzero(kinds == kind)
        if g.size == 0:
            continue
        if kind == _KIND_BOX:
            t = _box_t(grid, o[g], lcoef[g], m.geom_size[g])
        elif kind == _KIND_ROUND:
            t = _round_t(grid, o[g], lcoef[g], m.geom_size[g, 0], _half_len(m)[g])
        else:
            t = _plane_t(grid, o[g], lcoef[g], m.geom_size[g])
        t = jnp.where(grid.per_geom(visible[g], o.shape[1]), t, jnp.inf)
        hit = _nearest(grid, t, g)
        if best is None:
            best = hit
        else:
            closer = hit[0] < best[0]
            best = (jnp.where(closer, hit[0], best[0]), jnp.where(closer, hit[1], best[1]))
    return best


def _local_normal(m, gid, q):
    """Unnormalised outward normal, in the geom frame, of geom gid (E, H, W) at local point q (E, H, W, 3)."""
    kind = jnp.asarray(_geom_kinds(m))[gid][..., None]
    face = jnp.argmax(jnp.abs(q) / m.geom_size[gid], axis=-1)  # box: the face the point lies on
    n_box = jax.nn.one_hot(face, 3, dtype=q.dtype) * jnp.sign(q)
    hl = _half_len(m)[gid]
    n_round = q.at[..., 2].add(-jnp.clip(q[..., 2], -hl, hl))  # from the nearest axis point
    n_plane = jnp.zeros_like(q).at[..., 2].set(1.0)
    return jnp.where(kind == _KIND_BOX, n_box, jnp.where(kind == _KIND_ROUND, n_round, n_plane))


def _shade(m, rgba, lights_off, o, lcoef, light, t, gid, h: int, w: int):
    """Colours in [0, 1] (E, H, W, 3) of the hits: Lambert + ambient, both dimmed by lights_off."""
    hit = gid >= 0
    g = jnp.maximum(gid, 0)
    e = jnp.arange(o.shape[1])[:, None, None]
    c = lcoef[g, e]  # (E, H, W, 3, 3) ray coefficients in the hit geom's frame
    jj = jnp.arange(w, dtype=jnp.float32)[:, None]
    ii = jnp.arange(h, dtype=jnp.float32)[:, None, None]
    ray = c[..., 0, :] * jj + c[..., 1, :] * ii + c[..., 2, :]
    q = o[g, e] + jnp.where(hit, t, 0.0)[..., None] * ray  # hit point in the geom frame
    n = _local_normal(m, g, q)
    cos = jnp.sum(n * light[g], -1) / jnp.maximum(jnp.sqrt(jnp.sum(n * n, -1)), 1e-12)
    s = jnp.asarray(lights_off, jnp.float32)
    ambient = AMBIENT[0] + (AMBIENT[1] - AMBIENT[0]) * s
    diffuse = DIFFUSE[0] + (DIFFUSE[1] - DIFFUSE[0]) * s
    lit = rgba[g, :3] * (ambient + diffuse * jnp.maximum(cos, 0.0))[..., None]
    background = jnp.asarray(BACKGROUND, jnp.float32) * (1.0 + (BACKGROUND_OFF - 1.0) * s)
    return jnp.clip(jnp.where(hit[..., None], lit, background), 0.0, 1.0)


def _render_eyes(rcfg: RenderConfig, m, d, rgba, lights_off, cam_ids: tuple[int, ...]):
    """Images in [0, 1] (E, H, W, 3) and depths (E, H, W) of the cameras cam_ids."""
    s = rcfg.supersample
    if s > 1:  # s x s sub-pixels a pixel: their rays sample its area
        fine = dataclasses.replace(rcfg, height=rcfg.height * s, width=rcfg.width * s, supersample=1)
        img, depth = _render_eyes(fine, m, d, rgba, lights_off, cam_ids)  # (E, sH, sW, 3), (E, sH, sW)
        e, h, w = img.shape[0], rcfg.height, rcfg.width
        return img.reshape(e, h, s, w, s, 3).mean((2, 4)), depth.reshape(e, h, s, w, s).min((2, 4))
    h, w = rcfg.height, rcfg.width
    rgba = jnp.asarray(rgba, jnp.float32)
    with jax.named_scope("render_frames"):
        o, lcoef, light = _geom_frames(d, *_cameras(m, d, cam_ids, h, w))
    with jax.named_scope("render_intersect"):
        t, gid = _first_hit(_Grid(h, w, rcfg.geom_last), m, rgba, o, lcoef)
    with jax.named_scope("render_shade"):
        img = _shade(m, rgba, lights_off, o, lcoef, light, t, gid, h, w)
    return img, jnp.where(gid >= 0, t, DEPTH_FAR)


def _to_uint8(img):
    """[0, 1] floats to uint8."""
    return jnp.round(img * 255.0).astype(jnp.uint8)


def render_pairs(rcfg: RenderConfig, m, d, rgba, lights_off, cam_pairs):
    """The stereo pairs of one env, each pair's left and right images side by side.

    Args:
      rcfg: per-eye resolution and whether to return depth (static).
      m: mjx.Model of the scene (geom types are read statically; sizes and fovy may be traced).
      d: mjx.Data after kinematics (reads geom_xpos, geom_xmat, cam_xpos, cam_xmat).
      rgba: (ngeom, 4) geom colours, e.g. default_rgba(model) with per-episode overrides;
        geoms with alpha 0 are invisible.
      lights_off: scalar, 0 = lights on, 1 = lights off (bool or float, may be traced).
      cam_pairs: static tuple of (left_cam_id, right_cam_id), e.g. scene.index(model).cameras.
    Returns:
      uint8 (P, H, 2W, 3), P = len(cam_pairs); with rcfg.depth also float32 depth (P, H, 2W)
      along each camera's optical axis (DEPTH_FAR where nothing is hit).
    """
    h, w, n_pairs = rcfg.height, rcfg.width, len(cam_pairs)
    ids = tuple(int(c) for pair in cam_pairs for c in pair)
    img, depth = _render_eyes(rcfg, m, d, rgba, lights_off, ids)

    def side_by_side(x):  # (2P, H, W, ...) -> (P, H, 2W, ...)
        x = x.reshape((n_pairs, 2, h, w) + x.shape[3:])
        return jnp.swapaxes(x, 1, 2).reshape((n_pairs, h, 2 * w) + x.shape[4:])

    rgb = side_by_side(_to_uint8(img))
    return (rgb, side_by_side(depth)) if rcfg.depth else rgb


def render_camera(rcfg: RenderConfig, m, d, rgba, lights_off, cam_id: int):
    """One camera of one env (e.g. the overview camera for videos).

    Args:
      rcfg, m, d, rgba, lights_off: as for render_pairs.
      cam_id: static camera id.
    Returns:
      uint8 (H, W, 3); with rcfg.depth also float32 depth (H, W).
    """
    img, depth = _render_eyes(rcfg, m, d, rgba, lights_off, (int(cam_id),))
    return (_to_uint8(img[0]), depth[0]) if rcfg.depth else _to_uint8(img[0])

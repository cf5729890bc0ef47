"""Stereo cameras by ray casting in pure JAX: the nearest hit of each pixel ray, Lambert-shaded.

Each pixel ray is intersected analytically with every geom of the scene (boxes by slabs in the
geom's frame, capsules and spheres by one capsule formula, planes), the nearest hit is shaded
with a directional light plus ambient, its colour taken from a per-episode `rgba (ngeom, 4)`
argument (alpha 0 hides a geom). Written for one env; vmap batches it.

Ray of pixel (i, j) of a camera with world pose (c, R) and focal length f (pixels):
  d = R @ (u, v, -1),  u = (j + 0.5 - W/2) / f,  v = (H/2 - i - 0.5) / f,  f = (H/2) / tan(fovy/2)
(MuJoCo: the camera looks along its -z, +x right, +y up). With d's camera-frame z fixed to -1,
the ray parameter t of a hit is its depth along the optical axis, which is what `depth` returns.

Cost. The whole work is the (geom, eye, row, column) grid of intersections; it is written as
broadcast elementwise maths feeding one min-reduction over geoms per geom kind, so that XLA can
fuse it into a single pass that never stores the grid. Normals and colours are computed
afterwards for the hit geom only.
"""
from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from jax import lax

LIGHT_DIR = np.array([0.35, -0.55, 1.0]) / np.linalg.norm([0.35, -0.55, 1.0])  # towards the light
AMBIENT = (0.38, 0.14)  # lights on, lights off
DIFFUSE = (0.68, 0.10)
BACKGROUND = np.array([0.28, 0.31, 0.38])  # dim grey-blue where a ray hits nothing
BACKGROUND_OFF = 0.35  # background brightness factor with lights off
DEPTH_FAR = 10.0  # depth (m) returned where a ray hits nothing
NEAR = 1e-3  # hits closer than this (camera inside a geom) are ignored
SPHERE_HALF_LEN = 1e-3  # a sphere is intersected as a capsule of this half length

_PLANE, _SPHERE, _CAPSULE, _BOX = (int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_SPHERE),
                                   int(mujoco.mjtGeom.mjGEOM_CAPSULE), int(mujoco.mjtGeom.mjGEOM_BOX))
_KIND_BOX, _KIND_ROUND, _KIND_PLANE = 0, 1, 2


@dataclasses.dataclass(frozen=True)
class RenderConfig:
    """Per-eye image size; `depth` also returns the depth along the optical axis (m)."""

    height: int = 48
    width: int = 64
    depth: bool = False


def default_rgba(model) -> np.ndarray:
    """Geom colours of a compiled model: the material colour where a geom has one, else geom_rgba.

    Args:
      model: a mujoco.MjModel (or mjx.Model).
    Returns:
      (ngeom, 4) float32 RGBA, the renderer's `rgba` argument before per-episode overrides.
    """
    matid = np.asarray(model.geom_matid)
    mat = np.asarray(model.mat_rgba)[np.maximum(matid, 0)]
    return np.where((matid >= 0)[:, None], mat, np.asarray(model.geom_rgba)).astype(np.float32)


def _geom_kinds(geom_type: np.ndarray) -> np.ndarray:
    """Static kind of each geom (box, round = capsule or sphere, plane); other types are unsupported."""
    kinds = {_BOX: _KIND_BOX, _CAPSULE: _KIND_ROUND, _SPHERE: _KIND_ROUND, _PLANE: _KIND_PLANE}
    bad = sorted({int(t) for t in geom_type} - set(kinds))
    if bad:
        raise NotImplementedError(f"render: geom types {bad} (cylinder, mesh, ...) are not supported")
    return np.array([kinds[int(t)] for t in geom_type], np.int32)


def _eye_rays(m, d, cam_ids: tuple[int, ...], h: int, w: int):
    """World-space origins and ray-direction coefficients of the given cameras.

    The direction of pixel (i, j) of eye e is kj[e] * j + ki[e] * i + k0[e] (camera-frame z = -1).
    Returns (origin, kj, ki, k0), each (E, 3).
    """
    ids = np.asarray(cam_ids)
    origin = d.cam_xpos[ids]  # (E, 3)
    rot = d.cam_xmat[ids]  # (E, 3, 3), columns = camera axes in the world
    f = (h / 2) / jnp.tan(jnp.deg2rad(m.cam_fovy[ids]) / 2)  # (E,) focal length in pixels
    ex, ey, ez = rot[:, :, 0], rot[:, :, 1], rot[:, :, 2]
    kj = ex / f[:, None]
    ki = -ey / f[:, None]
    k0 = ex * ((0.5 - w / 2) / f)[:, None] + ey * ((h / 2 - 0.5) / f)[:, None] - ez
    return origin, kj, ki, k0


def _pixel_lin(cj, ci, c0, h: int, w: int):
    """cj * j + ci * i + c0 over the pixel grid, for (...) coefficients: (..., H, W)."""
    jj = jnp.arange(w, dtype=jnp.float32)[None, :]  # (1, W)
    ii = jnp.arange(h, dtype=jnp.float32)[:, None]  # (H, 1)
    return cj[..., None, None] * jj + ci[..., None, None] * ii + c0[..., None, None]


def _pixel_dir(kj, ki, k0, h: int, w: int):
    """Per-pixel ray directions from (..., 3) coefficients: three (..., H, W) components."""
    return tuple(_pixel_lin(kj[..., x], ki[..., x], k0[..., x], h, w) for x in range(3))


def _box_t(origin, kj, ki, k0, xpos, xmat, half, h, w):
    """Ray depth to each box, slab test in the box frame: (G, E, H, W), inf where missed."""
    to_local = lambda v: jnp.einsum("gyx,ey->gex", xmat, v)  # R_g^T v for every (geom, eye)
    o = jnp.einsum("gyx,gey->gex", xmat, origin[None] - xpos[:, None])  # (G, E, 3) origin, box frame
    dirs = _pixel_dir(to_local(kj), to_local(ki), to_local(k0), h, w)  # 3 x (G, E, H, W)
    lo, hi = -half[:, None] - o, half[:, None] - o  # (G, E, 3) slab bounds relative to the origin
    t_near, t_far = -jnp.inf, jnp.inf
    for x in range(3):
        inv = 1.0 / dirs[x]
        t1, t2 = lo[..., x, None, None] * inv, hi[..., x, None, None] * inv
        t_near = jnp.maximum(t_near, jnp.minimum(t1, t2))
        t_far = jnp.minimum(t_far, jnp.maximum(t1, t2))
    return jnp.where((t_near <= t_far) & (t_near > NEAR), t_near, jnp.inf)


def _round_t(origin, kj, ki, k0, xpos, xmat, radius, half_len, h, w):
    """Ray depth to each capsule (axis z, half length hl, radius r): (G, E, H, W), inf where missed.

    A capsule is the union of a finite cylinder and two end spheres, so its nearest hit is the
    nearest of theirs; the three tests are independent, which keeps the fused computation simple.
    """
    to_local = lambda v: jnp.einsum("gyx,ey->gex", xmat, v)
    o = jnp.einsum("gyx,gey->gex", xmat, origin[None] - xpos[:, None])  # (G, E, 3) origin, capsule frame
    dx, dy, dz = _pixel_dir(to_local(kj), to_local(ki), to_local(k0), h, w)  # 3 x (G, E, H, W)
    ex = lambda v: v[..., None, None]
    ox, oy, oz = (ex(o[..., x]) for x in range(3))
    r2, hl = ex(radius[:, None] ** 2), ex(half_len[:, None])  # (G, 1, 1, 1)
    a = dx * dx + dy * dy  # infinite cylinder: a t^2 + 2 b t + c = 0
    b = ox * dx + oy * dy
    disc = b * b - a * (ox * ox + oy * oy - r2)
    t_cyl = (-b - jnp.sqrt(jnp.maximum(disc, 0.0))) / a
    t_cyl = jnp.where((disc >= 0) & (jnp.abs(oz + t_cyl * dz) <= hl) & (t_cyl > NEAR), t_cyl, jnp.inf)
    dd = a + dz * dz
    od = b + oz * dz
    oo = ox * ox + oy * oy + oz * oz - r2

    def sphere(s):  # end sphere at (0, 0, s)
        bc = od - s * dz
        disc_s = bc * bc - dd * (oo - 2 * s * oz + s * s)
        t_s = (-bc - jnp.sqrt(jnp.maximum(disc_s, 0.0))) / dd
        return jnp.where((disc_s >= 0) & (t_s > NEAR), t_s, jnp.inf)

    return jnp.minimum(t_cyl, jnp.minimum(sphere(hl), sphere(-hl)))


def _plane_t(origin, kj, ki, k0, xpos, xmat, h, w):
    """Ray depth to each (infinite, one-sided) plane: (G, E, H, W), inf where missed."""
    n = xmat[:, :, 2]  # (G, 3) plane normal
    dist = jnp.einsum("gx,gex->ge", n, xpos[:, None] - origin[None])  # (G, E), negative above the plane
    nd = _pixel_lin(*(jnp.einsum("gx,ex->ge", n, k) for k in (kj, ki, k0)), h, w)  # (G, E, H, W) n . d
    t = dist[..., None, None] / nd
    return jnp.where((nd < 0) & (t > NEAR), t, jnp.inf)


def _nearest(t, ids):
    """Min over geoms (axis 0) and the geom id attaining it: depth (...), int32 id (-1 where none)."""
    ids = jnp.broadcast_to(jnp.asarray(ids, jnp.int32).reshape((-1,) + (1,) * (t.ndim - 1)), t.shape)

    def pick(a, b):
        closer = b[0] < a[0]
        return jnp.where(closer, b[0], a[0]), jnp.where(closer, b[1], a[1])

    return lax.reduce((t, ids), (jnp.float32(jnp.inf), jnp.int32(-1)), pick, (0,))


def _half_len(m) -> jax.Array:
    """Segment half length of each round geom (capsule: size[1]; sphere: a tiny one)."""
    return jnp.where(np.asarray(m.geom_type) == _CAPSULE, m.geom_size[:, 1], SPHERE_HALF_LEN)


def _first_hit(m, d, rgba, rays, h: int, w: int):
    """Depth and geom id of the nearest visible hit of every pixel ray: (E, H, W) each."""
    kinds = _geom_kinds(np.asarray(m.geom_type))
    visible = rgba[:, 3] > 0
    half_len = _half_len(m)
    t_best, id_best = None, None
    for kind in (_KIND_BOX, _KIND_ROUND, _KIND_PLANE):
        g = np.flatnonzero(kinds == kind)
        if g.size == 0:
            continue
        xpos, xmat = d.geom_xpos[g], d.geom_xmat[g]
        if kind == _KIND_BOX:
            t = _box_t(*rays, xpos, xmat, m.geom_size[g], h, w)
        elif kind == _KIND_ROUND:
            t = _round_t(*rays, xpos, xmat, m.geom_size[g, 0], half_len[g], h, w)
        else:
            t = _plane_t(*rays, xpos, xmat, h, w)
        t = jnp.where(visible[g][:, None, None, None], t, jnp.inf)  # (G, E, H, W)
        t_k, id_k = _nearest(t, g)
        if t_best is None:
            t_best, id_best = t_k, id_k
        else:
            closer = t_k < t_best
            t_best, id_best = jnp.where(closer, t_k, t_best), jnp.where(closer, id_k, id_best)
    return t_best, id_best


def _normal(m, d, gid, p):
    """World-frame unit normal of geom gid (E, H, W) at surface point p (E, H, W, 3)."""
    kinds = jnp.asarray(_geom_kinds(np.asarray(m.geom_type)))[gid]
    c, rot, half = d.geom_xpos[gid], d.geom_xmat[gid], m.geom_size[gid]
    q = jnp.einsum("...yx,...y->...x", rot, p - c)  # hit point in the geom frame
    face = jnp.argmax(jnp.abs(q) / half, axis=-1)  # box: the face whose slab the point lies on
    n_box = jax.nn.one_hot(face, 3) * jnp.sign(q)
    hl = _half_len(m)[gid]
    n_round = q - jnp.stack([0 * hl, 0 * hl, jnp.clip(q[..., 2], -hl, hl)], -1)
    n_plane = jnp.broadcast_to(jnp.array([0.0, 0.0, 1.0]), q.shape)
    k = kinds[..., None]
    n_loc = jnp.where(k == _KIND_BOX, n_box, jnp.where(k == _KIND_ROUND, n_round, n_plane))
    n = jnp.einsum("...xy,...y->...x", rot, n_loc)
    return n / jnp.maximum(jnp.linalg.norm(n, axis=-1, keepdims=True), 1e-9)


def _shade(rgb, n, hit, lights_off):
    """Lambert + ambient, both dimmed by lights_off (0 or 1, or between): (E, H, W, 3) in [0, 1]."""
    s = jnp.asarray(lights_off, jnp.float32)
    ambient = AMBIENT[0] + (AMBIENT[1] - AMBIENT[0]) * s
    diffuse = DIFFUSE[0] + (DIFFUSE[1] - DIFFUSE[0]) * s
    lambert = jnp.maximum(n @ jnp.asarray(LIGHT_DIR, jnp.float32), 0.0)  # (E, H, W)
    lit = rgb * (ambient + diffuse * lambert)[..., None]
    background = jnp.asarray(BACKGROUND, jnp.float32) * (1.0 + (BACKGROUND_OFF - 1.0) * s)
    return jnp.clip(jnp.where(hit[..., None], lit, background), 0.0, 1.0)


def _render_eyes(h: int, w: int, m, d, rgba, lights_off, cam_ids: tuple[int, ...]):
    """Images in [0, 1] (E, H, W, 3) and depths (E, H, W) of the cameras cam_ids."""
    rgba = jnp.asarray(rgba, jnp.float32)
    with jax.named_scope("render_rays"):
        rays = _eye_rays(m, d, cam_ids, h, w)
    with jax.named_scope("render_intersect"):
        t, gid = _first_hit(m, d, rgba, rays, h, w)
    with jax.named_scope("render_shade"):
        hit = gid >= 0
        gid = jnp.maximum(gid, 0)
        origin, kj, ki, k0 = rays
        ray = jnp.stack(_pixel_dir(kj, ki, k0, h, w), -1)  # (E, H, W, 3)
        p = origin[:, None, None] + jnp.where(hit, t, 0.0)[..., None] * ray
        img = _shade(rgba[gid, :3], _normal(m, d, gid, p), hit, lights_off)
    return img, jnp.where(hit, t, DEPTH_FAR)


def _to_uint8(img):
    """[0, 1] floats to uint8."""
    return jnp.round(img * 255.0).astype(jnp.uint8)


def render_pairs(rcfg: RenderConfig, m, d, rgba, lights_off, cam_pairs):
    """The stereo pairs of one env, each pair's left and right images side by side.

    Args:
      rcfg: per-eye resolution and whether to return depth (static).
      m: mjx.Model of the scene (geom types are read statically; sizes and fovy may be traced).
      d: mjx.Data after kinematics (uses geom_xpos, geom_xmat, cam_xpos, cam_xmat).
      rgba: (ngeom, 4) geom colours, e.g. default_rgba(model) with per-episode overrides;
        geoms with alpha 0 are invisible.
      lights_off: scalar, 0 = lights on, 1 = lights off (bool or float, may be traced).
      cam_pairs: static tuple of (left_cam_id, right_cam_id), e.g. scene.index(model).cameras.
    Returns:
      uint8 (P, H, 2W, 3) with P = len(cam_pairs); with rcfg.depth also float32 depth (P, H, 2W)
      along each camera's optical axis (DEPTH_FAR where nothing is hit).
    """
    h, w, n_pairs = rcfg.height, rcfg.width, len(cam_pairs)
    ids = tuple(int(c) for pair in cam_pairs for c in pair)
    img, depth = _render_eyes(h, w, m, d, rgba, lights_off, ids)
    side_by_side = lambda x: jnp.swapaxes(x.reshape((n_pairs, 2, h, w) + x.shape[3:]), 1, 2).reshape(
        (n_pairs, h, 2 * w) + x.shape[3:])  # (P, 2, H, W, ...) -> (P, H, 2W, ...)
    rgb = side_by_side(_to_uint8(img))
    return (rgb, side_by_side(depth)) if rcfg.depth else rgb


def render_camera(rcfg: RenderConfig, m, d, rgba, lights_off, cam_id: int):
    """One camera of one env (e.g. the overview camera for videos).

    Args: as render_pairs, with a single static camera id.
    Returns:
      uint8 (H, W, 3); with rcfg.depth also float32 depth (H, W).
    """
    img, depth = _render_eyes(rcfg.height, rcfg.width, m, d, rgba, lights_off, (int(cam_id),))
    return (_to_uint8(img[0]), depth[0]) if rcfg.depth else _to_uint8(img[0])

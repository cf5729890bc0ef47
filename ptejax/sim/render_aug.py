"""Physical image augmentation for images rendered in the train step: camera-pose, lighting and colour jitter.

Where the train step renders its observations from render records (rerender.py, train.rendered_images), the
scene itself can be perturbed before the rays are cast, instead of the pixels after. Per example (one draw,
shared by its observation steps t-1 and t, so the motion between them is kept):

  camera pose   each stereo rig (head, right wrist, left wrist) is moved rigidly: rotated about the midpoint
                of its two eyes by angles uniform in [-cam_jitter_deg, cam_jitter_deg] about each axis of
                its left eye, and shifted by up to cam_jitter_mm along each of them. Both eyes move together,
                so the pair's baseline (hence its disparity and depth) is kept: a camera mount that is off.
  light         one scale s uniform in [1 - light_jitter, 1 + light_jitter] of the light (ambient and
                diffuse together) on every surface. The shading is linear in a geom's colour before its
                clip (render._shade: rgb * (ambient + diffuse cos)), so this scales every geom's rgb by s.
                The backdrop, where a ray hits nothing, is no lit surface and keeps its colour.
  colour        every material (the geoms of one default colour: the floor, the table, the arms' links,
                the boxes' walls) has each of its r, g, b scaled by a factor uniform in
                [1 - colour_jitter, 1 + colour_jitter] (clipped to [0, 1]): hue and brightness change.
                The blocks and the boxes' floor marks are left alone: their colours are the task (which
                block goes to which box).

Every range is 0 (off) by default, and with all of them 0 the rendered batch is bitwise the un-augmented
one. Suggested values (64x48 eyes, where a pixel of the head camera spans about 1.4 degrees): 2 degrees and
5 mm (a pixel or two of the head view, a few of the wrists', whose blocks are near), light 0.2 (well inside
the lights-off condition's dimming, ambient x0.37), colour 0.15. Evaluation never augments: rollouts render
with env.render_images, and nothing here is reachable from the closed loop.
"""
from __future__ import annotations

import dataclasses
import math
import numbers

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.sim import env, render, rerender

LIMITS = {"cam_jitter_deg": (30.0, False), "cam_jitter_mm": (100.0, False),  # name: (upper bound, open)
          "light_jitter": (1.0, True), "colour_jitter": (1.0, True)}  # scales stay > 0


@dataclasses.dataclass(frozen=True)
class RenderAugConfig:
    """Ranges of the physical augmentation (all 0: off); static under jit."""

    cam_jitter_deg: float = 0.0  # rotation of each stereo rig, degrees about each axis
    cam_jitter_mm: float = 0.0  # translation of each stereo rig, mm along each axis
    light_jitter: float = 0.0  # light intensity scale in [1 - x, 1 + x]
    colour_jitter: float = 0.0  # per-channel scale of the non-task materials in [1 - x, 1 + x]

    def __post_init__(self):
        """One clear error per bad value."""
        for name, (hi, hi_open) in LIMITS.items():
            v = getattr(self, name)
            ok = isinstance(v, numbers.Real) and not isinstance(v, bool) and math.isfinite(v) and v >= 0
            if not (ok and (v < hi if hi_open else v <= hi)):
                raise ValueError(f"{name}={v!r}: allowed a finite number in [0, {hi:g}{')' if hi_open else ']'}")

    @property
    def on(self) -> bool:
        """Whether any augmentation is asked for."""
        return any(getattr(self, name) > 0 for name in LIMITS)


jax.tree_util.register_static(RenderAugConfig)  # a pytree without leaves: it may ride in dev_ds, static


def _rotation_offset(v):
    """R - I (3, 3) of the rotation by the vector v (3,) (Rodrigues); exactly 0 for v = 0."""
    x, y, z = v[0], v[1], v[2]
    zero = jnp.zeros_like(x)
    skew = jnp.stack([jnp.stack([zero, -z, y]), jnp.stack([z, zero, -x]), jnp.stack([-y, x, zero])])
    theta = jnp.sqrt(jnp.sum(v * v))
    a = jnp.sinc(theta / jnp.pi)  # sin(t) / t
    b = 0.5 * jnp.sinc(theta / (2 * jnp.pi)) ** 2  # (1 - cos t) / t^2
    return a * skew + b * (skew @ skew)


def jitter_cameras(world: env.World, data, key, deg, mm):
    """data with each stereo rig's eyes (cam_xpos, cam_xmat) moved rigidly together by one random pose."""
    pairs = np.asarray(world.idx.cameras).T  # (2, P): left eyes, right eyes
    u = jax.random.uniform(key, (pairs.shape[1], 2, 3), minval=-1.0, maxval=1.0)  # (P, [turn, shift], xyz)
    pos, mat = data.cam_xpos[pairs], data.cam_xmat[pairs]  # (2, P, 3), (2, P, 3, 3)
    axes = mat[0]  # (P, 3, 3): the rig's axes are its left eye's
    turn = jnp.einsum("pij,pj->pi", axes, u[:, 0] * (deg * jnp.pi / 180))  # (P, 3) rotation vectors, world
    shift = jnp.einsum("pij,pj->pi", axes, u[:, 1] * (mm / 1000))  # (P, 3) m, world
    k = jax.vmap(_rotation_offset)(turn)  # (P, 3, 3) = R - I: written as offsets, zero jitter is exact
    centre = pos.mean(0)  # (P, 3) the rig turns about the midpoint of its eyes
    pos = pos + shift + jnp.einsum("pij,epj->epi", k, pos - centre)
    mat = mat + jnp.einsum("pij,epjk->epik", k, mat)
    return data.replace(cam_xpos=data.cam_xpos.at[pairs].set(pos), cam_xmat=data.cam_xmat.at[pairs].set(mat))


def task_geoms(world: env.World) -> np.ndarray:
    """(ngeom,) bool: the geoms whose colour is the task's (the blocks' parts and the boxes' floor marks)."""
    keep = np.zeros(world.rgba.shape[0], bool)  # shapes are static under jit
    keep[[g for parts in world.idx.block_parts for g in parts] + list(world.idx.box_mark)] = True
    return keep


def jitter_colours(world: env.World, rgba, key, amount):
    """rgba (G, 4) with each non-task material's r, g, b scaled by random factors in [1 - amount, 1 + amount]."""
    base = world.rgba[:, :3]  # default colours: the geoms of one colour are one material, jittered as one
    material = jnp.argmax(jnp.all(base[:, None] == base[None], -1), axis=1)  # (G,) its first geom
    u = jax.random.uniform(key, (base.shape[0], 3), minval=-1.0, maxval=1.0)[material]  # (G, 3)
    rgb = jnp.clip(rgba[:, :3] * (1.0 + amount * u), 0.0, 1.0)
    rgb = jnp.where(task_geoms(world)[:, None], rgba[:, :3], rgb)  # the task's colours are not touched
    return rgba.at[:, :3].set(rgb)


def scale_light(rgba, key, amount):
    """rgba (G, 4) with every rgb scaled by one random s in [1 - amount, 1 + amount]: the light's intensity."""
    s = 1.0 + amount * jax.random.uniform(key, (), minval=-1.0, maxval=1.0)
    return rgba.at[:, :3].multiply(s)  # not clipped: the shading clips the lit colour, as a brighter light does


def render_scene(world: env.World, scene: rerender.Scene, hw, supersample: int, key, aug: RenderAugConfig):
    """The three stereo pairs (3, H, 2W, 3) uint8 of a scene, augmented by aug with key (0: env.render_images')."""
    k_cam, k_light, k_colour = (jax.random.fold_in(key, i) for i in range(3))
    rgba = jitter_colours(world, env.geom_rgba(world, scene), k_colour, aug.colour_jitter)
    rgba = scale_light(rgba, k_light, aug.light_jitter)
    data = jitter_cameras(world, scene.data, k_cam, aug.cam_jitter_deg, aug.cam_jitter_mm)
    rcfg = render.RenderConfig(height=hw[0], width=hw[1], supersample=supersample)
    return render.render_pairs(rcfg, world.model, data, rgba, scene.lights_off, world.idx.cameras)


def render_record(world: env.World, rec, hw, supersample: int, key, aug: RenderAugConfig):
    """rerender.render_from_record, augmented by aug with key; with aug off exactly render_from_record."""
    if not aug.on:
        return rerender.render_from_record(world, rec, hw, supersample)
    return render_scene(world, rerender.scene(world, rec), tuple(hw), supersample, key, aug)

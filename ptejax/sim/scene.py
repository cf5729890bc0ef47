"""The bimanual block-sorting scene: assets/bimanual.xml plus blocks and contact pairs.

Blocks are added here (MjSpec) so one XML serves every task. Contacts are budgeted
explicitly: each block touches the table, the eight box walls, the four finger pads
and the other blocks; nothing else collides (arm links have contype 0).
"""
from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import mujoco
import numpy as np

ASSETS = Path(__file__).resolve().parents[2] / "assets"
SCENE_XML = ASSETS / "bimanual.xml"

ARMS = ("r", "l")  # right arm first, as in the action layout (eq. 6)
FINGERS = ("r_finger_a", "r_finger_b", "l_finger_a", "l_finger_b")
WALLS = tuple(f"box_{s}_w{i}" for s in ARMS for i in range(4))
CAMERA_PAIRS = (("head_l", "head_r"), ("wrist_r_l", "wrist_r_r"), ("wrist_l_l", "wrist_l_r"))

TABLE_HALF = (0.62, 0.36)  # table top half extents (m); top at z = 0
BOX_X = 0.47  # box centres at x = +-BOX_X, y = 0
BOX_INNER_HALF = 0.08  # inner half width of a box (m)
ARM_BASE = {"r": (0.28, -0.42, 0.0), "l": (-0.28, -0.42, 0.0)}
FINGER_OPEN = 0.042  # finger slide range (m) per finger; opening = 2 * q - pad width

# Colours (RGBA): index 0 yellow, 1 blue; unseen objects use the others.
COLORS = {
    "yellow": (0.95, 0.80, 0.10, 1.0),
    "blue": (0.10, 0.35, 0.90, 1.0),
    "green": (0.15, 0.70, 0.25, 1.0),
    "purple": (0.55, 0.20, 0.75, 1.0),
    "yellow_green": (0.65, 0.85, 0.15, 1.0),
}


@dataclasses.dataclass(frozen=True)
class BlockShape:
    """A block: a box of half extents `half` with `studs` studs on top (studs are visual)."""

    half: tuple[float, float, float] = (0.03, 0.015, 0.0125)  # 6 x 3 x 2.5 cm, a 2-stud brick
    studs: int = 2
    mass: float = 0.03


TWO_STUD = BlockShape()


def _add_block(spec: mujoco.MjSpec, i: int, shape: BlockShape) -> None:
    """Add free block i at a parking spot; its colour is set per episode by the renderer."""
    body = spec.worldbody.add_body(name=f"block{i}", pos=[0.1 * i, 0.3, shape.half[2]])
    body.add_freejoint(name=f"block{i}_free")
    body.add_geom(name=f"block{i}", type=mujoco.mjtGeom.mjGEOM_BOX, size=list(shape.half),
                  mass=shape.mass, contype=0, conaffinity=0, material="mat_default",
                  rgba=list(COLORS["yellow"]))
    hx, hy, hz = shape.half
    r = min(0.0065, 0.8 * hy)
    xs = (np.arange(shape.studs) - (shape.studs - 1) / 2) * (2 * hx / max(shape.studs, 1))
    for s, x in enumerate(xs):
        body.add_geom(name=f"block{i}_stud{s}", type=mujoco.mjtGeom.mjGEOM_BOX,
                      size=[r, r, 0.004], pos=[float(x), 0.0, hz + 0.004], mass=0.0005,
                      contype=0, conaffinity=0, material="mat_default",
                      rgba=list(COLORS["yellow"]))


def _add_pairs(spec: mujoco.MjSpec, n_blocks: int) -> None:
    """The only contacts in the scene: block vs table, walls, finger pads, other blocks."""
    def pair(a, b, friction=1.0, condim=3, stiff=False):
        # finger pads: nearly hard contacts (the default solimp lets 4 N of finger force sink
        # 6 mm into a 30 g block; this keeps it under 0.5 mm). Everywhere else the default
        # impedance: stiff block-block/table contacts with 5 solver iterations blew up resting
        # four-block scenes (blocks reaching 1-240 m/s in 3 of 8 episodes).
        solimp = [0.99, 0.999, 0.001, 0.5, 2.0] if stiff else [0.9, 0.95, 0.001, 0.5, 2.0]
        spec.add_pair(geomname1=a, geomname2=b, condim=condim,
                      friction=[friction, friction, 0.005, 0.0001, 0.0001],
                      solref=[0.01, 1.0], solimp=solimp)
    for i in range(n_blocks):
        pair(f"block{i}", "table", 0.8)
        for w in WALLS:
            pair(f"block{i}", w, 0.5)
        for f in FINGERS:
            pair(f"block{i}", f, 1.8, stiff=True)
        for j in range(i + 1, n_blocks):
            pair(f"block{i}", f"block{j}", 0.6)


@functools.lru_cache(maxsize=None)
def build(n_blocks: int, shapes: tuple[BlockShape, ...] | None = None,
          max_geom_pairs: int | None = None, max_contact_points: int | None = None) -> mujoco.MjModel:
    """Compile the scene with `n_blocks` blocks (default shape: the 2-stud brick).

    max_geom_pairs: MJX's broadphase, the k contact pairs with the nearest bounding spheres are
    collided each step (None: all). Exact while no more than k pairs' bounding spheres overlap.
    max_contact_points: MJX keeps the n deepest contacts (None: the scene's 64). Exact while no more
    than n touch.
    """
    return scene_spec(n_blocks, shapes, max_geom_pairs, max_contact_points).compile()


def scene_spec(n_blocks: int, shapes: tuple[BlockShape, ...] | None = None,
               max_geom_pairs: int | None = None, max_contact_points: int | None = None) -> mujoco.MjSpec:
    """build's scene before compiling: a spec to add to (ptejax/sim/unseen.py adds a hidden geom)."""
    if not 1 <= n_blocks <= 8:
        raise ValueError(f"n_blocks={n_blocks}: allowed 1..8")
    shapes = shapes or (TWO_STUD,) * n_blocks
    if len(shapes) != n_blocks:
        raise ValueError(f"{len(shapes)} shapes for n_blocks={n_blocks}")
    spec = mujoco.MjSpec.from_file(str(SCENE_XML))
    for i, shape in enumerate(shapes):
        _add_block(spec, i, shape)
    _add_pairs(spec, n_blocks)
    if max_geom_pairs is not None:
        spec.add_numeric(name="max_geom_pairs", data=[max_geom_pairs])
    if max_contact_points is not None:
        spec.numeric("max_contact_points").data = [max_contact_points]
    return spec


@dataclasses.dataclass(frozen=True)
class Index:
    """Static ids and address ranges of a compiled scene (plain ints and tuples)."""

    arm_qpos: tuple[tuple[int, ...], tuple[int, ...]]  # qpos addresses of the 6 arm joints, r then l
    arm_dof: tuple[tuple[int, ...], tuple[int, ...]]
    arm_jnt: tuple[tuple[int, ...], tuple[int, ...]]
    finger_qpos: tuple[tuple[int, int], tuple[int, int]]
    tcp_site: tuple[int, int]
    tcp_body: tuple[int, int]
    block_qpos: tuple[int, ...]  # start address of each block's free joint (7 numbers)
    block_dof: tuple[int, ...]
    block_geom: tuple[int, ...]
    block_parts: tuple[tuple[int, ...], ...]  # every geom of block i (box + studs)
    box_mark: tuple[int, int]  # the floor marks of box_r, box_l (coloured per episode)
    cameras: tuple[tuple[int, int], ...]  # camera ids of the three stereo pairs
    overview_cam: int


def index(model: mujoco.MjModel) -> Index:
    """Look up the ids the env and the renderer need."""
    jid = lambda n: model.joint(n).id
    gid = lambda n: model.geom(n).id
    n_blocks = sum(1 for i in range(model.nbody) if model.body(i).name.startswith("block"))
    parts = tuple(tuple(g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body(f"block{i}").id)
                  for i in range(n_blocks))
    return Index(
        arm_qpos=tuple(tuple(int(model.jnt_qposadr[jid(f"{a}_j{k}")]) for k in range(1, 7)) for a in ARMS),
        arm_jnt=tuple(tuple(jid(f"{a}_j{k}") for k in range(1, 7)) for a in ARMS),
        arm_dof=tuple(tuple(int(model.jnt_dofadr[jid(f"{a}_j{k}")]) for k in range(1, 7)) for a in ARMS),
        finger_qpos=tuple((int(model.jnt_qposadr[jid(f"{a}_fa")]), int(model.jnt_qposadr[jid(f"{a}_fb")]))
                          for a in ARMS),
        tcp_site=tuple(model.site(f"tcp_{a}").id for a in ARMS),
        tcp_body=tuple(int(model.site_bodyid[model.site(f"tcp_{a}").id]) for a in ARMS),
        block_qpos=tuple(int(model.jnt_qposadr[jid(f"block{i}_free")]) for i in range(n_blocks)),
        block_dof=tuple(int(model.jnt_dofadr[jid(f"block{i}_free")]) for i in range(n_blocks)),
        block_geom=tuple(gid(f"block{i}") for i in range(n_blocks)),
        block_parts=parts,
        box_mark=(gid("box_r_mark"), gid("box_l_mark")),
        cameras=tuple((model.camera(a).id, model.camera(b).id) for a, b in CAMERA_PAIRS),
        overview_cam=model.camera("overview").id,
    )

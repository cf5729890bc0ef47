"""What our arrays mean in other formats: dimension names, the six eyes, and checks on foreign input.

The pose and the action are the 26 numbers of eq. 6, right arm first (control.ACTION_LAYOUT):
per arm p (3), the rotation's columns i, j, k (3 each), grip. Images are three stereo pairs
(head, right wrist, left wrist), each pair's left and right eye side by side; other formats store
one stream per eye, named by the scene's cameras (scene.CAMERA_PAIRS).
"""
from __future__ import annotations

import numpy as np

from ptejax.sim import control, scene

POSE_NAMES = tuple(f"{part}_{arm}_{axis}" if part != "grip" else f"grip_{arm}"
                   for arm in scene.ARMS for part in ("p", "i", "j", "k", "grip")
                   for axis in (("x", "y", "z") if part != "grip" else ("",)))
EYES = tuple(eye for pair in scene.CAMERA_PAIRS for eye in pair)  # head_l, head_r, wrist_r_l, ...
BLOCK_FIELDS = ("x", "y", "z", "cos2yaw", "sin2yaw", "blue")  # env.observe's per-block features
FLAGS = ("swapped", "lights_off")


def state_names(dim: int) -> list[str]:
    """Names of the privileged state's dimensions (env.observe's layout when dim fits it)."""
    n, rest = divmod(dim - len(FLAGS), len(BLOCK_FIELDS))
    if dim < len(FLAGS) or rest:
        return [f"state_{i}" for i in range(dim)]
    return [f"block{b}_{f}" for b in range(n) for f in BLOCK_FIELDS] + list(FLAGS)


def split_eyes(images: np.ndarray) -> dict[str, np.ndarray]:
    """(N, 3, H, 2W, 3) stereo pairs -> {eye: (N, H, W, 3)}, views into `images`."""
    w = images.shape[3] // 2
    return {eye: images[:, i // 2, :, (i % 2) * w:(i % 2 + 1) * w] for i, eye in enumerate(EYES)}


def join_eyes(eyes: dict[str, np.ndarray]) -> np.ndarray:
    """{eye: (N, H, W, 3)} -> (N, 3, H, 2W, 3) stereo pairs (inverse of split_eyes)."""
    pairs = [np.concatenate([eyes[a], eyes[b]], axis=2) for a, b in scene.CAMERA_PAIRS]
    return np.stack(pairs, axis=1)


# ----------------------------------------------------------------------------- checks on input


def check_fps(got, want, where: str):
    """Refuse a recording made at another control rate (a policy's chunk is a span of time)."""
    if got is None:
        raise ValueError(f"{where}: no frame rate recorded; state it (the source's fps)")
    if abs(float(got) - float(want)) > 1e-6:
        raise ValueError(f"{where}: recorded at {float(got):g} fps, expected {float(want):g} (our control rate); "
                         "resampling is not done here")


def check_pose(x: np.ndarray, name: str, where: str):
    """Refuse a pose/action array that is not (T, 26)."""
    if x.ndim != 2 or x.shape[1] != control.ACTION_DIM:
        raise ValueError(f"{where}: {name} has shape {list(x.shape)}, expected [T, {control.ACTION_DIM}] "
                         f"(end-effector pose, eq. 6: {control.ACTION_LAYOUT})")


def check_names(names, where: str):
    """Refuse dimension names that are given and differ from eq. 6's (another 26-D layout)."""
    if isinstance(names, dict) and len(names) == 1:  # LeRobot also writes {"motors": [...]}
        names = next(iter(names.values()))
    names = None if names is None else [n.decode() if isinstance(n, bytes) else str(n) for n in names]
    if names is not None and names != list(POSE_NAMES):
        raise ValueError(f"{where}: dimension names {list(names)[:4]}... differ from eq. 6's "
                         f"{list(POSE_NAMES[:4])}... (another layout)")


def resolve_cameras(available, camera_map: dict | None, where: str) -> dict[str, str]:
    """{eye: the source's stream name} for all six eyes (identity unless mapped), or refuse."""
    camera_map = dict(camera_map or {})
    unknown = sorted(set(camera_map) - set(EYES))
    if unknown:
        raise ValueError(f"camera map names {unknown}: our eyes are {list(EYES)}")
    chosen = {eye: camera_map.get(eye, eye) for eye in EYES}
    missing = [f"{eye} (as {src!r})" if src != eye else eye for eye, src in chosen.items()
               if src not in available]
    if missing:
        raise ValueError(f"{where}: cameras {missing} missing (has {sorted(available)}); map them with "
                         "--camera EYE=NAME, or import without images")
    return chosen


def parse_camera_map(items) -> dict[str, str]:
    """['head_l=cam_high', ...] -> {'head_l': 'cam_high', ...} (the scripts' --camera flags)."""
    out = {}
    for item in items or ():
        eye, sep, name = item.partition("=")
        if not sep or not eye or not name:
            raise ValueError(f"--camera {item!r}: expected EYE=NAME, EYE one of {list(EYES)}")
        out[eye] = name
    return out


def source_fps(manifest: dict, fps, where) -> float:
    """A ptejax dataset's control rate: its collector's `ctrl_hz`, or `fps` where it records none."""
    recorded = manifest.get("config", {}).get("ctrl_hz")
    if recorded is not None and fps is not None and abs(float(recorded) - float(fps)) > 1e-6:
        raise ValueError(f"{where}: recorded at ctrl_hz={recorded}, but fps={fps} was given")
    if recorded is None and fps is None:
        raise ValueError(f"{where}: the dataset records no ctrl_hz; give its fps")
    return float(recorded if recorded is not None else fps)

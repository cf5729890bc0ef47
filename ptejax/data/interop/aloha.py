"""ACT/ALOHA HDF5: export a ptejax dataset as one episode_<i>.hdf5 per episode, and import such files.

The layout is that of ACT's record_sim_episodes.py (root attribute sim=True; /observations/qpos,
/observations/qvel, /observations/images/<camera> uint8 (T, H, W, 3), /action), so ACT's own
loader (utils.EpisodicDataset, get_norm_stats) reads our files with state_dim = action dim = 26 and
camera_names = the six eyes. What each array holds:

    /observations/qpos            (T, 26) float32  the END-EFFECTOR POSE of eq. 6, not joint angles:
                                                   it is what our policy reads, and /action is a
                                                   pose of the same layout (attrs: meaning, names)
    /observations/qvel            (T, 26) float32  its backward difference times fps (0 at t = 0);
                                                   ACT's loader reads qvel but does not use it
    /action                       (T, 26) float32  the commanded pose
    /observations/images/<eye>    (T, H, W, 3) uint8   head_l, head_r, wrist_r_l, ... (layout.EYES)
    /observations/env_state       (T, S) float32   the privileged state, when S > 0 (attrs: names)
    /observations/joint_qpos      (T, nq) float32  the simulator's joint positions, when recorded
    root attrs                    sim=True, fps, seed, length (valid steps), qpos_meaning

ACT's get_norm_stats stacks all episodes, so its loader needs equal lengths: `pad=True` repeats
each episode's last step up to the longest (qvel 0 there) and records the valid length in
attrs["length"]; the importer cuts there.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ptejax.sim import control
from ptejax.data import datasets
from ptejax.data.interop import layout, safe, staging

QPOS_MEANING = f"end-effector pose (eq. 6), not joint angles: {control.ACTION_LAYOUT}"


def _h5py():
    """h5py, or one clear line on how to get it."""
    try:
        import h5py
    except ImportError:
        raise ImportError("ACT/ALOHA HDF5 export/import needs h5py: pip install -e '.[interop]'") from None
    return h5py


def episode_arrays(ds: datasets.Dataset, e: int, fps: float, t_out: int) -> dict:
    """Episode e's arrays by HDF5 path, `t_out` steps long (past its length the last step repeats)."""
    start, n = int(ds.starts[e]), int(ds.lengths[e])
    idx = start + np.minimum(np.arange(t_out), n - 1)
    pose = ds.arrays["pose"][idx]
    qvel = np.zeros_like(pose)
    qvel[1:n] = np.diff(pose[:n], axis=0) * fps  # velocity up to the last valid step, 0 after
    out = {"observations/qpos": pose, "observations/qvel": qvel, "action": ds.arrays["action"][idx]}
    if ds.arrays["state"].shape[1] > 0:
        out["observations/env_state"] = ds.arrays["state"][idx]
    if "qpos" in ds.arrays:
        out["observations/joint_qpos"] = ds.arrays["qpos"][idx]
    if "images" in ds.arrays:
        for eye, frames in layout.split_eyes(ds.arrays["images"][idx]).items():
            out[f"observations/images/{eye}"] = frames
    return out


def write_episode(path: Path, arrays: dict, attrs: dict, compression: str | None):
    """One episode file in ACT's layout (images chunked one frame per chunk, as ACT writes them)."""
    with _h5py().File(path, "w") as f:
        f.attrs.update(attrs)
        for name, x in arrays.items():
            img = name.startswith("observations/images/")
            f.create_dataset(name, data=x, chunks=(1, *x.shape[1:]) if img else None,
                             compression=compression if img else None)
        names = np.array(layout.POSE_NAMES, dtype=_h5py().string_dtype())
        f["observations/qpos"].attrs.update(meaning=QPOS_MEANING, names=names)
        f["action"].attrs.update(meaning="commanded " + QPOS_MEANING, names=names)
        f["observations/qvel"].attrs["meaning"] = "backward difference of qpos times fps"
        if "observations/env_state" in f:
            dim = f["observations/env_state"].shape[1]
            f["observations/env_state"].attrs["names"] = np.array(layout.state_names(dim), dtype=_h5py().string_dtype())


def export(src, dest, *, fps=None, pad: bool = False, compression: str | None = None,
           progress: bool = False) -> list[Path]:
    """Write the ptejax dataset `src` as ACT/ALOHA HDF5 episode files in folder `dest` (atomically)."""
    ds = datasets.load(src)
    rate = layout.source_fps(ds.manifest, fps, src)
    t_max = int(ds.lengths.max())
    with staging.staged(dest) as root:
        for e in tqdm(range(len(ds.lengths)), desc="hdf5", unit="episode", disable=not progress):
            n = int(ds.lengths[e])
            attrs = {"sim": True, "fps": rate, "seed": int(ds.seeds[e]), "length": n, "qpos_meaning": QPOS_MEANING}
            write_episode(root / f"episode_{e}.hdf5", episode_arrays(ds, e, rate, t_max if pad else n), attrs,
                          compression)
    return [Path(dest) / f"episode_{e}.hdf5" for e in range(len(ds.lengths))]


# ----------------------------------------------------------------------------- import


def episode_files(src: Path) -> list[Path]:
    """episode_<i>.hdf5 files of a folder, by i."""
    files = [p for p in src.glob("episode_*.hdf5") if re.fullmatch(r"episode_\d+\.hdf5", p.name)]
    if not files:
        raise FileNotFoundError(f"{src}: no episode_<i>.hdf5 files")
    number = {p: safe.index(int(p.stem.split("_")[1]), "episode number", p) for p in files}
    for p in files:
        safe.confined(src, p, "episode file")  # a symlink out is refused; the listed name keeps its number
    return sorted(files, key=number.get)


def node(f, name: str, path: Path):
    """The object `name` of the open file `f` (None if absent), refused if a link on its way is not a plain one."""
    obj = f
    for part in name.split("/"):
        link = obj.get(part, getlink=True) if isinstance(obj, _h5py().Group) else None
        if link is None:
            return None
        if not isinstance(link, _h5py().HardLink):  # a soft link may lead to an external one; an external one out
            raise ValueError(f"{path}: /{name} goes through a {type(link).__name__}; only plain (hard-linked) "
                             "objects of the file itself are read")
        obj = obj[part]
    return obj


def read(f, name: str, path: Path, required: bool = True):
    """The dataset `name` of `f`, refused if it is reached through a link out or stored outside the file."""
    obj = node(f, name, path)
    if obj is None and not required:
        return None
    if obj is None:
        raise ValueError(f"{path}: /{name} missing (ACT layout: /observations/qpos, /action)")
    if not isinstance(obj, _h5py().Dataset) or obj.is_virtual or obj.external:
        kind = ("a group" if not isinstance(obj, _h5py().Dataset) else "a virtual dataset" if obj.is_virtual
                else "a dataset stored in external files")
        raise ValueError(f"{path}: /{name} is {kind}; only datasets stored in the file itself are read")
    return obj


def read_episode(path: Path, fps, source_fps, eyes: dict | None) -> tuple[dict, int]:
    """One file's arrays {pose, action, state, [qpos], [images]} (valid steps) and its seed, or refuse."""
    with _h5py().File(path, "r") as f:
        recorded = f.attrs.get("fps", source_fps)
        layout.check_fps(None if recorded is None else float(recorded), fps, path)
        pose, action = read(f, "observations/qpos", path)[()], read(f, "action", path)[()]
        layout.check_pose(pose, "/observations/qpos", path)
        layout.check_pose(action, "/action", path)
        layout.check_names(f["observations/qpos"].attrs.get("names"), f"{path}: /observations/qpos")
        n = safe.index(f.attrs.get("length", len(pose)), "length attr", path, lo=1)
        if len(action) != len(pose) or not 1 <= n <= len(pose):
            raise ValueError(f"{path}: qpos {len(pose)} steps, action {len(action)}, length attr {n}: inconsistent")
        out = {"pose": pose[:n], "action": action[:n]}
        state, qpos = (read(f, f"observations/{k}", path, required=False) for k in ("env_state", "joint_qpos"))
        out["state"] = np.zeros((n, 0)) if state is None else state[:n]
        if qpos is not None:
            out["qpos"] = qpos[:n]
        out = {k: v.astype(np.float32) for k, v in out.items()}
        if eyes is not None:
            absent = [name for name in eyes.values() if node(f, f"observations/images/{name}", path) is None]
            if absent:
                raise ValueError(f"{path}: cameras {absent} missing (has {cameras_of(f, path)})")
            frames = {eye: read(f, f"observations/images/{name}", path)[:n] for eye, name in eyes.items()}
            bad = {eye: (x.dtype.name, list(x.shape)) for eye, x in frames.items()
                   if x.dtype != np.uint8 or x.ndim != 4 or x.shape[3] != 3 or x.shape != frames[layout.EYES[0]].shape}
            if bad:
                raise ValueError(f"{path}: cameras {bad}: need uint8 (T, H, W, 3), one size for all six eyes")
            out["images"] = layout.join_eyes(frames)
        seed = f.attrs.get("seed", int(path.stem.split("_")[1]))
        if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or not -2**63 <= int(seed) < 2**63:
            raise ValueError(f"{path}: seed attr {seed!r} is not an int64")
        return out, int(seed)


def cameras_of(f, path: Path) -> list[str]:
    """Camera names under /observations/images of an open file (its group reached by plain links only)."""
    group = node(f, "observations/images", path)
    return [] if group is None else sorted(group)


def cameras_in(path: Path) -> list[str]:
    """Camera names under /observations/images of one file."""
    with _h5py().File(path, "r") as f:
        return cameras_of(f, path)


def import_(src, dest, *, fps, source_fps=None, images: bool | None = None, camera_map: dict | None = None,
            progress: bool = False) -> dict:
    """Write a folder of ACT/ALOHA episode_<i>.hdf5 files as a ptejax dataset `dest` (atomically).

    fps: the rate the data must have been recorded at (ours); source_fps: the files' rate where
    they record none (ACT's do not); images: import the six eyes (default: when the first file has
    cameras); camera_map: {eye: HDF5 camera name} where the names differ from ours.
    """
    src = Path(src)
    files = episode_files(src)
    cams = cameras_in(files[0])
    images = bool(cams) if images is None else images
    eyes = layout.resolve_cameras(cams, camera_map, files[0]) if images else None
    config = {"imported_from": {"format": "ACT/ALOHA HDF5", "path": str(src)}, "ctrl_hz": float(fps),
              "cameras": eyes}
    episodes = (read_episode(p, fps, source_fps, eyes) for p in files)
    return staging.write_dataset(dest, config, episodes, len(files), progress)

"""LeRobotDataset v3.0: export a ptejax dataset to it, and import one into ptejax.

Layout written (all episodes in one file of each kind; LeRobot's readers find an episode's rows
and video span through meta/episodes, so the advisory file-size limits in info.json bind nothing):

    meta/info.json                                 codebase_version "v3.0", fps, features, paths
    meta/stats.json                                min/max/mean/std/count per feature (images: per
                                                   channel, shape (3, 1, 1), in [0, 1])
    meta/tasks.parquet                             task_index, with the task string as pandas index
    meta/episodes/chunk-000/file-000.parquet       one row per episode: length, tasks, data and
                                                   video locations, per-episode stats/<key>/<stat>
    data/chunk-000/file-000.parquet                one row per frame: the vector features,
                                                   timestamp, frame_index, episode_index, index,
                                                   task_index
    videos/observation.images.<eye>/chunk-000/file-000.mp4   one stream per eye, episodes back to back

Features: observation.state = the 26-D pose (eq. 6), action = the 26-D commanded pose,
observation.environment_state = the privileged state (LeRobot's name for an environment's state
vector), observation.qpos = joint positions, observation.images.<eye> = the six eyes.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ptejax.util import io
from ptejax.data import datasets
from ptejax.data.interop import layout, mp4, safe, staging
from ptejax.data.interop.stats import aggregate_stats, image_stats, to_lists, vector_stats

CODEBASE_VERSION = "v3.0"
ROBOT_TYPE = "ptejax_bimanual"
CHUNKS_SIZE, DATA_MB, VIDEO_MB = 1000, 100, 200  # LeRobot's defaults
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = "meta/episodes/chunk-000/file-000.parquet"
VECTORS = {"pose": "observation.state", "action": "action",  # ptejax key -> LeRobot feature
           "state": "observation.environment_state", "qpos": "observation.qpos"}
INDEX_FEATURES = {"timestamp": "float32", "frame_index": "int64", "episode_index": "int64",
                  "index": "int64", "task_index": "int64"}
IMAGE_PREFIX = "observation.images."
DEFAULT_TASK = "sort each block into the box of its colour"


def _arrow():
    """pyarrow and pyarrow.parquet, or one clear line on how to get them."""
    try:
        import pyarrow as pa
        import pyarrow.parquet as pq
    except ImportError:
        raise ImportError("LeRobot export/import needs pyarrow: pip install -e '.[interop]'") from None
    return pa, pq


# ----------------------------------------------------------------------------- export


def features_of(ds: datasets.Dataset, fps: int, video_info: dict | None) -> dict:
    """info.json's features: the vector features, the six eyes as video, and the index columns."""
    feats = {}
    for key, name in VECTORS.items():
        if key in ds.arrays and ds.arrays[key].shape[1] > 0:
            dim = ds.arrays[key].shape[1]
            names = {"pose": layout.POSE_NAMES, "action": layout.POSE_NAMES, "state": layout.state_names(dim),
                     "qpos": [f"q{i}" for i in range(dim)]}[key]
            feats[name] = {"dtype": "float32", "shape": [dim], "names": list(names), "fps": fps}
    if video_info is not None:
        h, w = video_info["video.height"], video_info["video.width"]
        for eye in layout.EYES:
            feats[IMAGE_PREFIX + eye] = {"dtype": "video", "shape": [h, w, 3],
                                         "names": ["height", "width", "channels"], "info": dict(video_info)}
    for name, dtype in INDEX_FEATURES.items():
        feats[name] = {"dtype": dtype, "shape": [1], "names": None, "fps": fps}
    return feats


def frame_columns(ds: datasets.Dataset, fps: int) -> dict:
    """The per-frame columns {name: (N, ...) array}: vector features, then the index columns."""
    n = len(ds.arrays["pose"])
    ep = np.repeat(np.arange(len(ds.lengths)), ds.lengths)
    frame = np.arange(n) - ds.starts[ep]
    cols = {name: ds.arrays[k].astype(np.float32) for k, name in VECTORS.items()
            if k in ds.arrays and ds.arrays[k].shape[1] > 0}
    cols.update(timestamp=(frame / fps).astype(np.float32), frame_index=frame, episode_index=ep,
                index=np.arange(n), task_index=np.zeros(n, np.int64))
    return cols


def arrow_column(x: np.ndarray):
    """(N,) or (N, 1) -> a scalar column (LeRobot's Value); (N, D) -> fixed_size_list<D> (its Sequence)."""
    pa, _ = _arrow()
    if x.ndim == 1 or x.shape[1] == 1:
        return pa.array(x.reshape(-1))
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


def tasks_table(tasks: list[str]):
    """meta/tasks.parquet as pandas writes LeRobot's DataFrame(task_index, index=Index(tasks, name="task"))."""
    pa, _ = _arrow()
    pandas_meta = {"index_columns": ["task"], "column_indexes": [],
                   "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                                "numpy_type": "int64", "metadata": None},
                               {"name": "task", "field_name": "task", "pandas_type": "unicode",
                                "numpy_type": "object", "metadata": None}],
                   "creator": {"library": "pyarrow", "version": pa.__version__}}
    table = pa.table({"task_index": pa.array(range(len(tasks)), pa.int64()), "task": pa.array(tasks, pa.string())})
    return table.replace_schema_metadata({b"pandas": json.dumps(pandas_meta).encode()})


def write_videos(root: Path, ds: datasets.Dataset, fps: int, codec: mp4.Codec, progress: bool) -> dict:
    """One mp4 per eye, episodes back to back; returns the streams' video info."""
    _, _, h, w2, _ = ds.arrays["images"].shape
    writers = {}
    for eye in layout.EYES:
        path = root / VIDEO_PATH.format(video_key=IMAGE_PREFIX + eye, chunk_index=0, file_index=0)
        path.parent.mkdir(parents=True)
        writers[eye] = mp4.Writer(path, fps, (h, w2 // 2), codec)
    for start, n in tqdm(list(zip(ds.starts, ds.lengths)), desc="videos", unit="episode", disable=not progress):
        for eye, frames in layout.split_eyes(ds.arrays["images"][start:start + n]).items():
            writers[eye].write(frames)
    infos = [wr.close() for wr in writers.values()]  # close every stream; all have the same settings
    return infos[0]


def episode_rows(ds: datasets.Dataset, cols: dict, fps: int, task: str, videos: bool) -> tuple[list, dict]:
    """meta/episodes rows (with per-episode stats) and the dataset's stats aggregated from them."""
    rows, per_episode = [], []
    for e, (start, n) in enumerate(zip(ds.starts.tolist(), ds.lengths.tolist())):
        st = {k: vector_stats(x[start:start + n].reshape(n, -1)) for k, x in cols.items()}
        row = {"episode_index": e, "tasks": [task], "length": n, "seed": int(ds.seeds[e]),
               "data/chunk_index": 0, "data/file_index": 0, "dataset_from_index": start,
               "dataset_to_index": start + n}
        if videos:
            for eye, frames in layout.split_eyes(ds.arrays["images"][start:start + n]).items():
                key = IMAGE_PREFIX + eye
                st[key] = image_stats(frames)
                row |= {f"videos/{key}/chunk_index": 0, f"videos/{key}/file_index": 0,
                        f"videos/{key}/from_timestamp": start / fps, f"videos/{key}/to_timestamp": (start + n) / fps}
        row |= {"meta/episodes/chunk_index": 0, "meta/episodes/file_index": 0}
        row |= {f"stats/{k}/{s}": v for k, d in to_lists(st).items() for s, v in d.items()}
        rows.append(row)
        per_episode.append(st)
    stats = {k: aggregate_stats([p[k] for p in per_episode]) for k in per_episode[0]}
    return rows, stats


def export(src, dest, *, fps=None, task: str = DEFAULT_TASK, robot_type: str = ROBOT_TYPE,
           codec: mp4.Codec | None = None, progress: bool = False) -> dict:
    """Write the ptejax dataset `src` as a LeRobotDataset v3.0 folder `dest` (atomically); returns info."""
    pa, pq = _arrow()
    ds = datasets.load(src)
    rate = layout.source_fps(ds.manifest, fps, src)
    if rate != int(rate):
        raise ValueError(f"{src}: {rate} fps; LeRobotDataset records an integer fps")
    rate = int(rate)
    videos = "images" in ds.arrays
    with staging.staged(dest) as root:
        cols = frame_columns(ds, rate)
        (root / "data/chunk-000").mkdir(parents=True)
        pq.write_table(pa.table({k: arrow_column(v) for k, v in cols.items()}), root / DATA_PATH.format(
            chunk_index=0, file_index=0))
        video_info = write_videos(root, ds, rate, codec or mp4.Codec(), progress) if videos else None
        rows, stats = episode_rows(ds, cols, rate, task, videos)
        (root / "meta/episodes/chunk-000").mkdir(parents=True)
        pq.write_table(pa.Table.from_pylist(rows), root / EPISODES_PATH)
        pq.write_table(tasks_table([task]), root / "meta/tasks.parquet")
        io.write_json(root / "meta/stats.json", to_lists(stats))
        e, n = len(ds.lengths), len(ds.arrays["pose"])
        info = {"codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": e,
                "total_frames": n, "total_tasks": 1, "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_MB,
                "video_files_size_in_mb": VIDEO_MB, "fps": rate, "splits": {"train": f"0:{e}"},
                "data_path": DATA_PATH, "video_path": VIDEO_PATH if videos else None,
                "features": features_of(ds, rate, video_info)}
        io.write_json(root / "meta/info.json", info)
    return info


# ----------------------------------------------------------------------------- import


def read_info(src: Path) -> dict:
    """meta/info.json of a LeRobotDataset v3.x folder, or refuse."""
    if not (src / "meta/info.json").exists():
        raise FileNotFoundError(f"{src / 'meta/info.json'}: not a LeRobotDataset (no meta/info.json)")
    path = safe.inside(src, "meta/info.json", "metadata file")
    try:
        info = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise ValueError(f"{path}: not valid JSON ({e})") from None
    if not isinstance(info, dict) or not isinstance(info.get("features"), dict):
        raise ValueError(f"{path}: expected a JSON object with a 'features' object")
    for name, f in info["features"].items():  # what the import reads of each feature, typed
        typed = isinstance(f, dict) and isinstance(f.get("dtype"), str) and isinstance(f.get("shape"), list)
        if not typed or not all(type(d) is int and 0 <= d <= safe.MAX_INDEX for d in f["shape"]):
            raise ValueError(f"{path}: feature {name!r} is {json.dumps(f)[:80]}; expected "
                             "{\"dtype\": a string, \"shape\": [integers in [0, 10^9]], ...}")
    if isinstance(info.get("fps"), bool) or not isinstance(info.get("fps", 0), (int, float)):
        raise ValueError(f"{path}: fps {info['fps']!r} is not a number")
    version = str(info.get("codebase_version"))
    if not version.startswith("v3."):
        raise ValueError(f"{path}: codebase_version {version!r}, expected v3.x (convert older datasets with "
                         "LeRobot's convert_dataset_v21_to_v30 first)")
    return info


def check_features(feats: dict, where) -> None:
    """Refuse a dataset without our 26-D observation.state and action, named as eq. 6 or unnamed."""
    missing = [VECTORS[k] for k in ("pose", "action") if VECTORS[k] not in feats]
    if missing:
        raise ValueError(f"{where}: features {missing} missing (has {sorted(feats)})")
    for k in ("pose", "action"):
        f = feats[VECTORS[k]]
        layout.check_pose(np.zeros((0, *f["shape"])), VECTORS[k], where)
        layout.check_names(f.get("names"), f"{where}: {VECTORS[k]}")


def column(table, name: str, dim: int | None) -> np.ndarray:
    """A parquet column as (N,) or (N, dim) numpy (lists of length dim; a shape-[1] feature may be scalar)."""
    pa, _ = _arrow()
    col = table.column(name).combine_chunks()
    if dim is None or not (pa.types.is_list(col.type) or pa.types.is_fixed_size_list(col.type)):
        x = col.to_numpy(zero_copy_only=False)
        return x if dim is None else x.reshape(len(col), dim)
    flat = col.flatten().to_numpy(zero_copy_only=False)
    if flat.size != len(col) * dim:
        raise ValueError(f"column {name!r}: rows are not all of length {dim}")
    return flat.reshape(len(col), dim)


def read_table(src: Path, rel: str):
    """One parquet file of the dataset (`rel` confined to `src`), as a pyarrow table."""
    _, pq = _arrow()
    path = safe.inside(src, rel, "data file")
    if not path.is_file():
        raise FileNotFoundError(f"{src / rel}: listed in meta/episodes but missing")
    return pq.read_table(path)


def check_episode(ep: dict, names: list[str], where) -> dict:
    """An episodes row with its integers and timestamps checked (episode_index, length, locations)."""
    for name in ["episode_index", "length", *names]:
        if name not in ep:
            raise ValueError(f"{where}: episode row lacks {name!r}")
        if name.endswith("from_timestamp"):
            ep[name] = safe.seconds(ep[name], name, where)
        else:
            ep[name] = safe.index(ep[name], name, where, lo=1 if name == "length" else 0)
    return ep


def episodes_of(src: Path) -> list[dict]:
    """meta/episodes rows (per-episode stats left out), sorted by episode_index."""
    _, pq = _arrow()
    files = sorted((src / "meta/episodes").glob("chunk-*/file-*.parquet"))
    if not files:
        raise FileNotFoundError(f"{src / 'meta/episodes'}: no episode metadata")
    rows = []
    for f in files:
        t = pq.read_table(safe.confined(src, f, "episode metadata file"))
        rows += t.select([c for c in t.column_names if not c.startswith("stats/")]).to_pylist()
    return sorted(rows, key=lambda r: r["episode_index"])


def read_episodes(src: Path, info: dict, eyes: dict | None):
    """Yield (arrays {key: (T, ...)}, seed) per episode: vector features and, with eyes, the images."""
    feats, fps = info["features"], info["fps"]
    where = src / "meta/info.json"
    chunks = safe.index(info.get("chunks_size", CHUNKS_SIZE), "chunks_size", where, lo=1)
    keys = {k: name for k, name in VECTORS.items() if name in feats}
    located = ["data/chunk_index", "data/file_index"] + [f"videos/{IMAGE_PREFIX + name}/{s}" for name in (eyes or {}).values()
                                                         for s in ("chunk_index", "file_index", "from_timestamp")]
    cache, reader = {}, mp4.Reader()
    for ep in episodes_of(src):
        ep = check_episode(ep, located, src / "meta/episodes")
        e, n = ep["episode_index"], ep["length"]
        at = {"episode_index": e, "episode_chunk": e // chunks}
        rel = safe.fill(info.get("data_path"), {**at, "chunk_index": ep["data/chunk_index"],
                                                "file_index": ep["data/file_index"]}, f"{where}: data_path")
        if rel not in cache:
            cache.clear()  # episodes come file after file: keep one file's table in memory
            t = read_table(src, rel)
            cache[rel] = {"ep": column(t, "episode_index", None), "frame": column(t, "frame_index", None),
                          "time": column(t, "timestamp", None),
                          **{k: column(t, name, feats[name]["shape"][0]) for k, name in keys.items()}}
        t = cache[rel]
        rows = np.flatnonzero(t["ep"] == e)
        rows = rows[np.argsort(t["frame"][rows], kind="stable")]
        if not np.array_equal(t["frame"][rows], np.arange(n)):
            raise ValueError(f"{src / rel}: episode {e} has frames {len(rows)} (frame_index not 0..{n - 1})")
        if not np.allclose(t["time"][rows], np.arange(n) / fps, atol=1e-4):  # LeRobot's tolerance_s
            raise ValueError(f"{src / rel}: episode {e}'s timestamps are not frame_index / {fps} (frames dropped?)")
        arrays = {k: t[k][rows].astype(np.float32) for k in keys}
        arrays.setdefault("state", np.zeros((n, 0), np.float32))
        if eyes is not None:
            frames = {}
            for eye, name in eyes.items():
                key = IMAGE_PREFIX + name
                rel = safe.fill(info.get("video_path"), {**at, "video_key": key, "chunk_index": ep[f"videos/{key}/chunk_index"],
                                                         "file_index": ep[f"videos/{key}/file_index"]}, f"{where}: video_path")
                path = safe.inside(src, rel, "video file")
                frames[eye] = reader.read(path, round(ep[f"videos/{key}/from_timestamp"] * fps), n, fps)
            arrays["images"] = layout.join_eyes(frames)
        yield arrays, ep.get("seed", e)
    reader.close()


def import_(src, dest, *, fps, images: bool | None = None, camera_map: dict | None = None,
            progress: bool = False) -> dict:
    """Write the LeRobotDataset v3.x folder `src` as a ptejax dataset `dest` (atomically); returns its manifest.

    fps: the rate the data must have been recorded at (ours); images: import the six eyes (default:
    when the dataset has video features); camera_map: {eye: LeRobot camera name} where the names
    differ from ours (observation.images.<name>).
    """
    src = Path(src)
    info = read_info(src)
    total = info.get("total_episodes")
    total = None if total is None else safe.index(total, "total_episodes", src / "meta/info.json", lo=1)
    feats = info["features"]
    layout.check_fps(info.get("fps"), fps, src / "meta/info.json")
    check_features(feats, src / "meta/info.json")
    cams = [k[len(IMAGE_PREFIX):] for k, f in feats.items() if k.startswith(IMAGE_PREFIX) and f["dtype"] == "video"]
    stills = [k for k, f in feats.items() if f["dtype"] == "image"]
    if stills and images is not False:
        raise ValueError(f"{src / 'meta/info.json'}: {stills} are images in parquet; only video features "
                         "import (or import without images)")
    images = bool(cams) if images is None else images
    eyes = layout.resolve_cameras(cams, camera_map, src / "meta/info.json") if images else None
    if eyes is not None:
        shapes = {tuple(feats[IMAGE_PREFIX + name]["shape"]) for name in eyes.values()}
        if len(shapes) != 1 or len(next(iter(shapes))) != 3 or next(iter(shapes))[2] != 3:
            raise ValueError(f"{src}: camera shapes {sorted(shapes)}: need one (H, W, 3) for all six eyes")
    config = {"imported_from": {"format": "LeRobotDataset", "codebase_version": info["codebase_version"],
                                "path": str(src), "robot_type": info.get("robot_type")},
              "ctrl_hz": float(fps), "cameras": eyes}
    return staging.write_dataset(dest, config, read_episodes(src, info, eyes), total, progress)

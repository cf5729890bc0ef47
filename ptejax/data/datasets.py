"""Demonstration datasets: the on-disk format, its writer and loader, and on-device sampling.

On-disk format (version 1). A dataset is a directory:

    manifest.json        written LAST, atomically; the only index of the dataset
    shard_00000.npz      np.savez (uncompressed) of one `add` call, written atomically
    shard_00001.npz      ...

Each shard holds the VALID steps of its episodes concatenated along axis 0 (padding dropped):
    "pose"   (N, 26) float32     end-effector poses, right arm first (eq. 6 of the paper)
    "state"  (N, S)  float32     privileged task state
    "action" (N, 26) float32     commanded poses
    "images" (N, 3, H, 2W, 3) uint8   optional: head, right-wrist, left-wrist stereo pairs
    "qpos"   (N, nq) float32     optional: joint positions (for replay/debugging)
    "render" (N, nq + N_blocks + 2) float32   optional, instead of images: sim/rerender.py's record, redrawn in the train step
    "lengths" (E,) int64, "seeds" (E,) int64   per-episode valid length and env seed
and loads with np.load(allow_pickle=False). manifest.json:

    {"format": "ptejax-dataset", "version": 1,
     "config": {...},                        # the collector's config, verbatim
     "keys": {"pose": {"shape": [26], "dtype": "float32"}, ...},   # per-step shape and dtype
     "shards": [{"file": "shard_00000.npz", "sha256": "...", "episodes": E, "steps": N,
                 "lengths": [...], "seeds": [...]}, ...],
     "n_episodes": ..., "n_steps": ...,
     "norm": {"pose"|"state"|"action": {"mean": [...], "std": [...]}},   # over all valid steps
     "norm_sha256": "..."}                   # of the norm's canonical JSON (norm_digest)

Files not listed in the manifest (stray shards, `.tmp` partial writes) are never read, and a
manifest entry that is not a plain file name inside the folder ("../x.npz", "/abs.npz") is
refused; a listed file whose sha256, keys, shapes or step counts differ from the manifest is an
error naming the file. A writer removes the temp files an earlier, killed writer left. Normalisation std is floored at STD_FLOOR so constant dimensions (a closed gripper, a fixed
axis of a rotation matrix) stay finite. The normalisation is covered by norm_sha256, recorded at
write time and checked at every load (the shard checksums do not cover it), and refused unless
every mean and std is finite, every std > 0 and their shapes are the keys'; `rehash` recomputes
the normalisation of a dataset written without the hash from its (checksummed) shards.

Training examples (`sample`): a uniformly drawn valid step t of an episode, the observations at
t-1 and t (t-1 clamps to t at the episode start), actions t .. t+k-1 (indices past the episode end
repeat the last action and are flagged in `is_pad`), all normalised; images stay uint8.
"""

import dataclasses
import hashlib
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import distributed, io

FORMAT, VERSION = "ptejax-dataset", 1
MANIFEST = "manifest.json"
REQUIRED = ("pose", "state", "action")
OPTIONAL = ("images", "qpos", "render")
NORMALISED = ("pose", "state", "action")
STD_FLOOR = 1e-2

Normalizer = dict  # {"pose"|"state"|"action": {"mean": (D,), "std": (D,)}}: a pytree of arrays


class DatasetError(ValueError):
    """A dataset on disk does not match its manifest (or has none)."""


# ----------------------------------------------------------------------------- files


def sha256(path) -> str:
    """Hex sha256 of a file's bytes, read in 4 MiB blocks."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 22), b""):
            h.update(block)
    return h.hexdigest()


def norm_to_json(norm) -> dict:
    """Normalizer -> nested lists."""
    return {k: {s: np.asarray(v).tolist() for s, v in d.items()} for k, d in norm.items()}


def norm_from_json(d) -> Normalizer:
    """Nested lists -> Normalizer of float32 arrays."""
    return {k: {s: np.asarray(v, np.float32) for s, v in st.items()} for k, st in d.items()}


def norm_digest(norm_json: dict) -> str:
    """sha256 of a JSON normalisation in canonical form (sorted keys, no spaces)."""
    return hashlib.sha256(json.dumps(norm_json, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def check_norm(norm: Normalizer, where, shapes: dict | None = None, error=ValueError) -> None:
    """Refuse (raise `error`) a normalisation with non-finite values, std <= 0, or shapes other than `shapes` {key: [D]}."""
    for k in NORMALISED:
        if k not in norm or not {"mean", "std"} <= set(norm[k]):
            raise error(f"{where}: normalisation lacks {k!r} mean/std (has {sorted(norm)})")
        mean, std = np.asarray(norm[k]["mean"]), np.asarray(norm[k]["std"])
        want = list(mean.shape) if shapes is None else list(shapes[k])
        if list(mean.shape) != want or list(std.shape) != want:
            raise error(f"{where}: normalisation of {k!r} has mean {list(mean.shape)}, std {list(std.shape)}; "
                        f"expected {want}")
        bad = np.flatnonzero(~(np.isfinite(mean) & np.isfinite(std) & (std > 0)))
        if bad.size:
            i = int(bad[0])
            raise error(f"{where}: normalisation of {k!r}, dimension {i}: mean {mean.reshape(-1)[i]}, std "
                        f"{std.reshape(-1)[i]}; need finite values and std > 0")


def accumulate(sums: dict, arrays: dict) -> dict:
    """Running [count, sum, sum of squares] (float64) of the normalised keys, updated by one shard's steps."""
    out = dict(sums)
    for k in NORMALISED:
        x = arrays[k].astype(np.float64)
        c, s, q = out.get(k, (0, 0.0, 0.0))
        out[k] = (c + len(x), s + x.sum(0), q + np.square(x).sum(0))
    return out


def norm_of(sums: dict) -> Normalizer:
    """Mean and floored std from accumulated sums."""
    out = {}
    for k, (c, s, q) in sums.items():
        mean = s / c
        std = np.sqrt(np.maximum(q / c - np.square(mean), 0.0))
        out[k] = {"mean": mean.astype(np.float32), "std": np.maximum(std, STD_FLOOR).astype(np.float32)}
    return out


# ----------------------------------------------------------------------------- writer


def valid_steps(x, lengths):
    """(B, T, ...) padded episodes -> (sum(lengths), ...) valid steps, episode after episode."""
    return np.concatenate([x[b, :n] for b, n in enumerate(lengths)], axis=0)


class DatasetWriter:
    """Writes shards one `add` at a time and the manifest (with normalisation stats) on close."""

    def __init__(self, out_dir, config: dict):
        """Create out_dir; refuse to write over an existing dataset."""
        self.dir = Path(out_dir)
        if (self.dir / MANIFEST).exists():
            raise FileExistsError(f"{self.dir / MANIFEST} exists: will not overwrite a dataset")
        self.dir.mkdir(parents=True, exist_ok=True)
        for stale in self.dir.glob(".*.tmp"):  # partial writes of a killed writer
            stale.unlink(missing_ok=True)
        self.config, self.keys, self.shards = dict(config), None, []
        self.sums = {}  # key -> [count, sum, sum of squares] in float64

    def check(self, episodes, lengths):
        """Validate one `add` call's keys, shapes and dtypes against the first call."""
        missing = [k for k in REQUIRED if k not in episodes]
        unknown = [k for k in episodes if k not in REQUIRED + OPTIONAL]
        if missing or unknown:
            raise DatasetError(f"add(): missing keys {missing}, unknown keys {unknown}")
        b, t = episodes["pose"].shape[:2]
        keys = {}
        for k, x in episodes.items():
            if x.shape[:2] != (b, t):
                raise DatasetError(f"add(): {k!r} has leading shape {x.shape[:2]}, expected {(b, t)}")
            keys[k] = {"shape": list(x.shape[2:]), "dtype": str(x.dtype)}
        if "images" in keys and keys["images"]["dtype"] != "uint8":
            raise DatasetError(f"add(): images must be uint8, got {keys['images']['dtype']}")
        if lengths.shape != (b,) or lengths.min() < 1 or lengths.max() > t:
            raise DatasetError(f"add(): lengths {lengths.shape} must be (B,)={(b,)} in [1, {t}]")
        if self.keys is not None and keys != self.keys:
            raise DatasetError(f"add(): keys/shapes {keys} differ from the first shard's {self.keys}")
        return keys

    def add(self, episodes: dict, lengths, seeds):
        """Write one shard of padded (B, T_max, ...) episodes with valid `lengths` (B,)."""
        lengths = np.asarray(lengths, np.int64)
        seeds = np.asarray(seeds, np.int64)
        self.keys = self.check(episodes, lengths)
        arrays = {k: valid_steps(np.asarray(x), lengths) for k, x in episodes.items()}
        self.sums = accumulate(self.sums, arrays)
        name = f"shard_{len(self.shards):05d}.npz"
        io.atomic_write(self.dir / name, lambda f: np.savez(f, lengths=lengths, seeds=seeds, **arrays), binary=True)
        self.shards.append({"file": name, "sha256": sha256(self.dir / name),
                            "episodes": len(lengths), "steps": int(lengths.sum()),
                            "lengths": lengths.tolist(), "seeds": seeds.tolist()})

    def norm(self) -> Normalizer:
        """Mean and floored std over all valid steps written so far."""
        return norm_of(self.sums)

    def close(self) -> dict:
        """Write manifest.json (atomically, last) and return it."""
        if not self.shards:
            raise DatasetError(f"{self.dir}: close() with no episodes added")
        manifest = {"format": FORMAT, "version": VERSION, "config": self.config, "keys": self.keys,
                    "shards": self.shards, "n_episodes": sum(s["episodes"] for s in self.shards),
                    "n_steps": sum(s["steps"] for s in self.shards), "norm": norm_to_json(self.norm())}
        manifest["norm_sha256"] = norm_digest(manifest["norm"])
        io.write_json(self.dir / MANIFEST, manifest)
        return manifest


# ----------------------------------------------------------------------------- loader


@dataclasses.dataclass
class Dataset:
    """A loaded dataset: flat step arrays (N, ...) and the episode index."""

    arrays: dict  # key -> (N, ...) numpy array
    starts: np.ndarray  # (E,) first flat step of each episode
    lengths: np.ndarray  # (E,)
    seeds: np.ndarray  # (E,)
    norm: Normalizer
    manifest: dict

    @property
    def fingerprint(self) -> str:
        """sha256 over the shard checksums: identifies the data a model was trained on."""
        return hashlib.sha256("".join(s["sha256"] for s in self.manifest["shards"]).encode()).hexdigest()


def read_manifest(path, norm: bool = True) -> dict:
    """Read and check manifest.json of a dataset directory (norm=False: all but its normalisation)."""
    path = Path(path) / MANIFEST
    if not path.exists():
        raise FileNotFoundError(f"{path}: no manifest (not a dataset, or its writer never closed)")
    try:
        m = json.loads(path.read_text())
    except json.JSONDecodeError as e:
        raise DatasetError(f"{path}: not valid JSON ({e})") from None
    if m.get("format") != FORMAT or m.get("version") != VERSION:
        raise DatasetError(f"{path}: format {m.get('format')!r} version {m.get('version')!r}, "
                           f"expected {FORMAT!r} version {VERSION}")
    for field in ("keys", "shards", "norm", "config"):
        if field not in m:
            raise DatasetError(f"{path}: missing field {field!r}")
    for e in m["shards"]:
        name = e.get("file") if isinstance(e, dict) else None
        if not (isinstance(name, str) and name == Path(name).name and name not in ("", ".", "..")):
            raise DatasetError(f"{path}: shard entry {name!r} is not a plain file name in the dataset folder")
    if norm:
        check_manifest_norm(m, path)
    return m


def check_manifest_norm(m: dict, path) -> None:
    """Refuse a manifest whose normalisation differs from its norm_sha256, or is not finite with std > 0."""
    if "norm_sha256" not in m:
        raise DatasetError(f"{path}: no norm_sha256 (written before the normalisation was hashed); "
                           f"datasets.rehash({str(path.parent)!r}) recomputes it from the shards")
    if (digest := norm_digest(m["norm"])) != m["norm_sha256"]:
        raise DatasetError(f"{path}: the normalisation's sha256 {digest[:16]}... does not match norm_sha256 "
                           f"{str(m['norm_sha256'])[:16]}... recorded when it was written (edited?)")
    try:
        norm, shapes = norm_from_json(m["norm"]), {k: m["keys"][k]["shape"] for k in NORMALISED}
    except (KeyError, TypeError, AttributeError, ValueError) as e:
        raise DatasetError(f"{path}: malformed normalisation or keys ({e!r})") from None
    check_norm(norm, path, shapes, DatasetError)


def read_shard(path, entry, keys, spec, verify):
    """Load the listed keys of one shard, checking checksum, step counts and shapes."""
    if not path.exists():
        raise FileNotFoundError(f"{path}: listed in the manifest but missing")
    if verify and (digest := sha256(path)) != entry["sha256"]:
        raise DatasetError(f"{path}: sha256 {digest[:16]}... does not match the manifest's "
                           f"{entry['sha256'][:16]}...")
    with np.load(path, allow_pickle=False) as z:
        if not np.array_equal(z["lengths"], entry["lengths"]):
            raise DatasetError(f"{path}: episode lengths differ from the manifest's")
        out = {}
        for k in keys:
            if k not in z.files:
                raise DatasetError(f"{path}: key {k!r} missing (has {sorted(z.files)})")
            x = z[k]
            want = (entry["steps"], *spec[k]["shape"])
            if x.shape != want or str(x.dtype) != spec[k]["dtype"]:
                raise DatasetError(f"{path}: {k!r} is {x.dtype}{list(x.shape)}, manifest says "
                                   f"{spec[k]['dtype']}{list(want)}")
            out[k] = x
    return out


def strided(lengths, every: int) -> tuple[np.ndarray, np.ndarray]:
    """Flat indices of every `every`-th step of each episode (its first included) and the new lengths."""
    lengths = np.asarray(lengths, np.int64)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    idx = np.concatenate([s + np.arange(0, n, every) for s, n in zip(starts, lengths)] or [np.zeros(0, np.int64)])
    return idx, -(-lengths // every)


def load(path, keys=None, verify=True, every: int = 1) -> Dataset:
    """Load a dataset directory (all keys, or `keys`), verifying it against its manifest.

    every > 1 keeps every `every`-th step of each episode, shard by shard (frames for an estimator that
    reads one step at a time: the kept steps are no longer consecutive control steps)."""
    path = Path(path)
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every={every!r}: expected an int >= 1")
    m = read_manifest(path)
    keys = list(m["keys"]) if keys is None else list(keys)
    absent = [k for k in keys if k not in m["keys"]]
    if absent:
        raise DatasetError(f"{path / MANIFEST}: keys {absent} requested, dataset has {list(m['keys'])}")
    shards = []
    for e in m["shards"]:
        idx, _ = strided(e["lengths"], every)
        shards.append({k: v[idx] if every > 1 else v for k, v in read_shard(path / e["file"], e, keys, m["keys"], verify).items()})
    arrays = {k: np.concatenate([s[k] for s in shards]) for k in keys}
    lengths = np.concatenate([strided(e["lengths"], every)[1] for e in m["shards"]])
    seeds = np.concatenate([np.asarray(e["seeds"], np.int64) for e in m["shards"]])
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    return Dataset(arrays, starts, lengths, seeds, norm_from_json(m["norm"]), m)


def rehash(path) -> dict:
    """Recompute a dataset's normalisation from its (checksummed) shards and record it with its norm_sha256."""
    path = Path(path)
    m = read_manifest(path, norm=False)
    sums = {}
    for e in m["shards"]:
        sums = accumulate(sums, read_shard(path / e["file"], e, NORMALISED, m["keys"], verify=True))
    m["norm"] = norm_to_json(norm_of(sums))
    m["norm_sha256"] = norm_digest(m["norm"])
    io.write_json(path / MANIFEST, m)
    return m


def from_episodes(episodes: dict, lengths, seeds=None, config=None) -> Dataset:
    """An in-memory Dataset from padded episodes (benchmarks and tests; nothing on disk)."""
    lengths = np.asarray(lengths, np.int64)
    arrays = {k: valid_steps(np.asarray(x), lengths) for k, x in episodes.items()}
    norm = {}
    for k in NORMALISED:
        x = arrays[k].astype(np.float64)
        norm[k] = {"mean": x.mean(0).astype(np.float32),
                   "std": np.maximum(x.std(0), STD_FLOOR).astype(np.float32)}
    seeds = np.arange(len(lengths)) if seeds is None else np.asarray(seeds)
    starts = np.concatenate([[0], np.cumsum(lengths)[:-1]])
    manifest = {"config": config or {}, "shards": [], "in_memory": True}
    return Dataset(arrays, starts, lengths, seeds, norm, manifest)


# ----------------------------------------------------------------------------- device sampling


def to_device(ds: Dataset, sharding=None) -> dict:
    """The dataset as a pytree of device arrays (replicate it with a NamedSharding(mesh, P()))."""
    step_ep = np.repeat(np.arange(len(ds.lengths)), ds.lengths)
    tree = {"arrays": dict(ds.arrays), "step_ep": step_ep.astype(np.int32),
            "ep_start": ds.starts.astype(np.int32), "ep_len": ds.lengths.astype(np.int32),
            "norm": ds.norm}
    return distributed.put_lanes(tree, sharding)  # over several processes too: each fills its own devices


def normalize(norm, name, x):
    """(x - mean) / std for one of pose/state/action."""
    return (x - norm[name]["mean"]) / norm[name]["std"]


def unnormalize(norm, name, x):
    """x * std + mean for one of pose/state/action."""
    return x * norm[name]["std"] + norm[name]["mean"]


def sample_indices(key, dev_ds, batch_size, chunk, n_obs=2, span=None):
    """Flat step indices: obs (B, n_obs), actions (B, k), and is_pad (B, k); span: (lo, hi) steps to draw from."""
    lo, hi = (0, dev_ds["step_ep"].shape[0]) if span is None else span  # span may be traced: whole episodes
    i = jax.random.randint(key, (batch_size,), lo, hi)  # (B,) uniform over valid steps
    ep = dev_ds["step_ep"][i]
    start, length = dev_ds["ep_start"][ep], dev_ds["ep_len"][ep]
    t = i - start
    back = jnp.arange(n_obs - 1, -1, -1)  # (n_obs,): n_obs-1 .. 0 steps back
    obs_idx = start[:, None] + jnp.maximum(t[:, None] - back, 0)  # (B, n_obs), clamps at start
    offs = t[:, None] + jnp.arange(chunk)  # (B, k)
    is_pad = offs >= length[:, None]
    act_idx = start[:, None] + jnp.minimum(offs, length[:, None] - 1)
    return obs_idx, act_idx, is_pad


@jax.named_scope("sample")
def sample(key, dev_ds, batch_size, chunk, n_obs=2, sharding=None, span=None) -> dict:
    """A normalised training batch (jittable; runs inside the train step).

    `sharding` (e.g. NamedSharding(mesh, P("data"))) splits the batch axis over devices before
    the gathers, so each device gathers only its own examples from its replica of the data.
    Returns {"obs": {"pose": (B, n_obs, 26), "state": (B, n_obs, S), ["images": (B, n_obs, 3,
    H, 2W, 3) uint8]}, "action": (B, k, 26), "is_pad": (B, k) bool}.
    """
    idx = sample_indices(key, dev_ds, batch_size, chunk, n_obs, span)
    if sharding is not None:
        idx = jax.lax.with_sharding_constraint(idx, sharding)
    obs_idx, act_idx, is_pad = idx
    arrays, norm = dev_ds["arrays"], dev_ds["norm"]
    obs = {k: normalize(norm, k, arrays[k][obs_idx]) for k in ("pose", "state") if k in arrays}
    if "images" in arrays:
        obs["images"] = arrays["images"][obs_idx]
    action = normalize(norm, "action", arrays["action"][act_idx])
    batch = {"obs": obs, "action": action, "is_pad": is_pad}
    return batch if sharding is None else jax.lax.with_sharding_constraint(batch, sharding)


# ----------------------------------------------------------------------------- synthetic data


def synthetic(n_episodes, t_max=60, state_dim=7, image_hw=None, seed=0, min_len=None):
    """Smooth random reach-to-goal episodes for tests and benchmarks (numpy; action = next pose).

    The pose moves from a random start to the goal held in `state`, with a random wobble; images
    (optional, per eye (H, W)) show the pose's first coordinates as brightness. Returns
    (episodes {key: (B, T_max, ...)}, lengths (B,), seeds (B,)).
    """
    rng = np.random.default_rng(seed)
    min_len = min_len or max(2, t_max // 2)
    lengths = rng.integers(min_len, t_max + 1, n_episodes)
    s = np.clip(np.arange(t_max + 1)[None, :] / lengths[:, None], 0, 1)  # (B, T+1) progress
    s = (3 * s**2 - 2 * s**3)[..., None]  # smoothstep
    start, goal = rng.normal(size=(2, n_episodes, 1, 26))
    freq, phase = rng.uniform(1, 3, (n_episodes, 1, 26)), rng.uniform(size=(n_episodes, 1, 26))
    wobble = 0.1 * np.sin(2 * np.pi * (s * freq + phase))
    traj = (start + (goal - start) * s + wobble).astype(np.float32)  # (B, T+1, 26)
    state = np.zeros((n_episodes, t_max, state_dim), np.float32)
    state[..., : min(state_dim, 26)] = goal[..., : min(state_dim, 26)]
    eps = {"pose": traj[:, :-1], "action": traj[:, 1:], "state": state}
    if image_hw is not None:
        h, w = image_hw
        level = (128 + 60 * np.tanh(traj[:, :-1, :9])).astype(np.uint8)  # (B, T, 9)
        eps["images"] = np.broadcast_to(level.reshape(n_episodes, t_max, 3, 1, 1, 3),
                                        (n_episodes, t_max, 3, h, 2 * w, 3)).copy()
    return eps, lengths, np.arange(n_episodes) + seed * 100_000

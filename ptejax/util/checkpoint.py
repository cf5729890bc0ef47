"""Atomic, pickle-free checkpoints: one .npz of key-path-named leaves with its JSON metadata inside.

A checkpoint is a single file written with np.savez to a temp file and moved into place with
os.replace, so a reader sees the old checkpoint or the new one, never half of one. Leaves are
stored under their jax.tree_util key path ("params/encoder/layers/0/attn/q/w", "opt/mu/...");
the metadata (format, version, step, configs, normalisation stats, a {path: [shape, dtype]}
signature and a {path: sha256 of the leaf's bytes} content hash) is JSON, stored in the same file
as a uint8 array under META_KEY, with the sha256 of those bytes under HASH_KEY. Loading refuses a
leaf whose bytes differ from the hash recorded at write time (rewritten weights: the zip's CRCs
only catch damage), metadata that differs from its hash, a file written without hashes
(`rehash` re-records them after checking the CRCs), and any NaN or inf in a float leaf, naming
the leaf. It rebuilds the tree from a template (`like`) and names every missing, unexpected or
reshaped leaf. A file that is not such a checkpoint (not a zip, metadata that is not UTF-8 JSON,
no signature) raises CheckpointError naming the file.

The metadata has one source of truth, the copy inside the .npz. `<name>.json` beside it is a
byte-for-byte copy for people (readable on a web page, diffable); a load refuses a .json that
differs from it, so an edit there is an error, never silently ignored. A save removes the old
.json before writing the .npz and writes the new one after, so a save killed mid-way leaves no
stale copy (a checkpoint without its .json loads). Temp files a killed writer left beside a
checkpoint are removed by the next save (readers never look at them).
"""

import hashlib
import json
import zipfile
from pathlib import Path

import jax
import numpy as np

from ptejax.util import io

FORMAT, VERSION = "ptejax-ckpt", 1
META_KEY = "__meta__"
HASH_KEY = "__meta_sha256__"  # hex sha256 of the metadata's bytes
OWN_KEYS = ("format", "version", "signature", "sha256")  # written by save itself


class CheckpointError(ValueError):
    """A checkpoint is unreadable or does not fit what the caller expects."""


def key_name(entry) -> str:
    """One key-path entry (DictKey, SequenceKey, GetAttrKey, ...) as a string."""
    for attr in ("key", "name", "idx"):
        if hasattr(entry, attr):
            return str(getattr(entry, attr))
    raise TypeError(f"unsupported key path entry {entry!r}")


def flatten(tree) -> dict:
    """{"a/b/0/w": leaf} for every leaf of `tree`, in tree order."""
    out = {}
    for path, leaf in jax.tree_util.tree_flatten_with_path(tree)[0]:
        out["/".join(key_name(e) for e in path)] = leaf
    return out


def signature(tree) -> dict:
    """{path: [shape, dtype]} of a tree of arrays or ShapeDtypeStructs."""
    return {k: [list(v.shape), str(np.dtype(v.dtype))] for k, v in flatten(tree).items()}


def diff_signatures(found: dict, expected: dict, limit: int = 6) -> list:
    """Human-readable differences between two signatures (empty when they match)."""
    out = [f"missing {k} {expected[k]}" for k in expected if k not in found]
    out += [f"unexpected {k} {found[k]}" for k in found if k not in expected]
    out += [f"{k}: stored {found[k][1]}{found[k][0]}, expected {expected[k][1]}{expected[k][0]}"
            for k in expected if k in found and found[k] != expected[k]]
    return out[:limit] + ([f"... and {len(out) - limit} more"] if len(out) > limit else [])


def digest(x: np.ndarray) -> str:
    """Hex sha256 of an array's bytes in C order (its shape and dtype are the signature's)."""
    return hashlib.sha256(np.ascontiguousarray(x).tobytes()).hexdigest()


def save(path, tree, meta: dict):
    """Atomically write `tree` (host-fetched leaves) and `meta` to the .npz file `path`."""
    write(path, {k: np.asarray(v) for k, v in flatten(tree).items()}, meta)


def write(path, arrays: dict, meta: dict):
    """Atomically write flat {path: array} leaves and `meta`, with their hashes, to the .npz file `path`."""
    path, copy = Path(path), Path(path).with_suffix(".json")
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = dict(arrays)
    meta = {"format": FORMAT, "version": VERSION, **meta, "signature": signature(arrays),
            "sha256": {k: digest(v) for k, v in arrays.items()}}
    raw = json.dumps(meta, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o)).encode()
    arrays[META_KEY] = np.frombuffer(raw, np.uint8)
    arrays[HASH_KEY] = np.frombuffer(hashlib.sha256(raw).hexdigest().encode(), np.uint8)
    for p in (path, copy):
        io.remove_stale_tmp(p)
    copy.unlink(missing_ok=True)  # never beside the new .npz as a copy of the old one
    io.atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)
    io.atomic_write(copy, lambda f: f.write(raw), binary=True)


def entries(path) -> tuple:
    """(flat {path: np.ndarray}, metadata bytes, their recorded sha256 or None) of an .npz, zip CRCs checked."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no checkpoint file")
    if not zipfile.is_zipfile(path):  # np.load would take a bare .npy (or fail on pickles) instead
        raise CheckpointError(f"{path}: unreadable or corrupt checkpoint (not a zip/.npz file)")
    try:
        with np.load(path, allow_pickle=False) as z:
            flat = {k: z[k] for k in z.files}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as e:
        raise CheckpointError(f"{path}: unreadable or corrupt checkpoint ({e})") from None
    if META_KEY not in flat:
        raise CheckpointError(f"{path}: no {META_KEY!r} entry; not a ptejax checkpoint")
    raw, stored = flat.pop(META_KEY), flat.pop(HASH_KEY, None)
    return flat, raw.tobytes(), None if stored is None else stored.tobytes().decode("ascii", "replace")


def check_leaves(flat: dict, meta: dict, path) -> None:
    """Refuse leaves that differ from the signature, or hold NaN or inf (named)."""
    if (diff := diff_signatures(signature(flat), meta["signature"])):
        raise CheckpointError(f"{path}: contents differ from its own signature: {diff}")
    for k, x in flat.items():
        if x.dtype.kind in "fc" and not np.isfinite(x).all():
            bad = ~np.isfinite(x)
            raise CheckpointError(f"{path}: leaf {k} has {int(bad.sum())} non-finite values (first "
                                  f"{x.reshape(-1)[np.flatnonzero(bad.reshape(-1))[0]]}); non-finite weights are refused")


def read(path) -> tuple:
    """(flat {path: np.ndarray}, meta) of a checkpoint file, its hashes and its .json copy checked, with clear errors."""
    path = Path(path)
    flat, raw, stored = entries(path)
    meta = parse_meta(raw, path)
    if stored is None or not isinstance(meta.get("sha256"), dict):
        raise CheckpointError(f"{path}: no content hashes (written before they were recorded); "
                              f"checkpoint.rehash({str(path)!r}) records them, after checking the zip's CRCs")
    if hashlib.sha256(raw).hexdigest() != stored:
        raise CheckpointError(f"{path}: its metadata differs from the sha256 recorded when it was written (rewritten?)")
    recorded = meta["sha256"]
    for k, x in flat.items():
        if recorded.get(k) != digest(x):
            raise CheckpointError(f"{path}: leaf {k}'s bytes differ from the sha256 recorded when it was written "
                                  "(rewritten weights?)")
    check_leaves(flat, meta, path)
    copy = path.with_suffix(".json")
    if copy != path and copy.is_file() and copy.read_bytes() != raw:
        raise CheckpointError(f"{copy}: differs from the metadata inside {path.name}, of which it is a copy for "
                              f"reading (edited?); the .npz's is the one that counts: delete {copy.name} to load it")
    return flat, meta


def rehash(path) -> dict:
    """Re-write a checkpoint saved before content hashes with them (its CRCs, signature and finiteness checked)."""
    path = Path(path)
    flat, raw, stored = entries(path)
    if stored is not None:
        return read(path)[1]  # hashed already: checked, left as it is
    meta = parse_meta(raw, path)
    check_leaves(flat, meta, path)
    write(path, flat, {k: v for k, v in meta.items() if k not in OWN_KEYS})
    return read(path)[1]


def parse_meta(raw: bytes, path) -> dict:
    """The metadata dict from its stored bytes, checked for format, version and a well-formed signature."""
    try:
        meta = json.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as e:
        raise CheckpointError(f"{path}: metadata is not UTF-8 ({e.reason} at byte {e.start})") from None
    except json.JSONDecodeError as e:
        raise CheckpointError(f"{path}: metadata is not JSON ({e.msg} at char {e.pos})") from None
    if not isinstance(meta, dict):
        raise CheckpointError(f"{path}: metadata is a JSON {type(meta).__name__}, expected an object")
    if meta.get("format") != FORMAT or meta.get("version") != VERSION:
        raise CheckpointError(f"{path}: format {meta.get('format')!r} version {meta.get('version')!r},"
                              f" expected {FORMAT!r} version {VERSION}")
    sig = meta.get("signature")
    ok = isinstance(sig, dict) and all(isinstance(v, list) and len(v) == 2 and isinstance(v[0], list)
                                       and isinstance(v[1], str) for v in sig.values())
    if not ok:
        raise CheckpointError(f"{path}: metadata has no valid 'signature' ({{path: [shape, dtype]}})")
    return meta


def build(flat: dict, like, where="checkpoint", strict: bool = True):
    """The tree shaped like `like` from flat leaves; strict=False ignores leaves `like` lacks."""
    expected = signature(like)
    found = {k: v for k, v in signature(flat).items() if strict or k in expected}
    if (diff := diff_signatures(found, expected)):
        raise CheckpointError(f"{where}: checkpoint does not fit this model/config: " + "; ".join(diff))
    return jax.tree.unflatten(jax.tree.structure(like), [flat[k] for k in expected])


def restore(path, like, strict: bool = True) -> tuple:
    """(tree shaped like `like`, meta) from the checkpoint file `path`."""
    flat, meta = read(path)
    return build(flat, like, path, strict), meta

"""Atomic, pickle-free checkpoints: one .npz of key-path-named leaves with its JSON metadata inside.

A checkpoint is a single file written with np.savez to a temp file and moved into place with
os.replace, so a reader sees the old checkpoint or the new one, never half of one. Leaves are
stored under their jax.tree_util key path ("params/encoder/layers/0/attn/q/w", "opt/mu/...");
the metadata (format, version, step, configs, normalisation stats, and a {path: [shape, dtype]}
signature) is JSON, stored in the same file as a uint8 array under META_KEY, and also written
beside it as `<name>.json` for people (the copy inside the .npz is the one that counts). Loading
rebuilds the tree from a template (`like`) and names every missing, unexpected or reshaped leaf.
A file that is not such a checkpoint (not a zip, metadata that is not UTF-8 JSON, no signature)
raises CheckpointError naming the file. Temp files a killed writer left beside a checkpoint are
removed by the next save (readers never look at them).
"""

import json
import zipfile
from pathlib import Path

import jax
import numpy as np

from ptejax.util import io

FORMAT, VERSION = "ptejax-ckpt", 1
META_KEY = "__meta__"
OWN_KEYS = ("format", "version", "signature")  # written by save itself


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


def save(path, tree, meta: dict):
    """Atomically write `tree` (host-fetched leaves) and `meta` to the .npz file `path`."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays = {k: np.asarray(v) for k, v in flatten(tree).items()}
    meta = {"format": FORMAT, "version": VERSION, **meta, "signature": signature(arrays)}
    text = json.dumps(meta, indent=1, default=lambda o: o.tolist() if hasattr(o, "tolist") else str(o))
    arrays[META_KEY] = np.frombuffer(text.encode(), np.uint8)
    for p in (path, path.with_suffix(".json")):
        io.remove_stale_tmp(p)
    io.atomic_write(path, lambda f: np.savez(f, **arrays), binary=True)
    io.atomic_write(path.with_suffix(".json"), lambda f: f.write(text.encode()), binary=True)


def read(path) -> tuple:
    """(flat {path: np.ndarray}, meta) of a checkpoint file, with clear errors."""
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
    meta = parse_meta(flat.pop(META_KEY), path)
    if (diff := diff_signatures(signature(flat), meta["signature"])):
        raise CheckpointError(f"{path}: contents differ from its own signature: {diff}")
    return flat, meta


def parse_meta(raw: np.ndarray, path) -> dict:
    """The metadata dict from its stored bytes, checked for format, version and a well-formed signature."""
    try:
        meta = json.loads(raw.tobytes().decode("utf-8"))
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

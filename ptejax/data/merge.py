"""Several datasets as one: their shards in order, one normalisation over all of them, every source's record kept.

Replicas that train on contiguous episode ranges of one dataset (training.replicas, `--vary episodes=`) can
then train on different collections in one program: the slack study's demonstrators, one range each. The
merged normalisation is over every step of every source (each replica sees the same scaling); the config
lists each source's config with its episode range, and the reset records (util.keys.FIELD) of all of
them, so an evaluation still refuses a seed that any source's training resets came from.
"""
from __future__ import annotations

import shutil
from pathlib import Path

from ptejax.util import io, keys
from ptejax.data import datasets


def copy(path, f) -> None:
    """Copy the file at path into the open binary file f."""
    with open(path, "rb") as src:
        shutil.copyfileobj(src, f)


def merge(sources, out) -> dict:
    """Write the datasets `sources` (in order) as one dataset in `out`; returns its manifest."""
    sources, out = [Path(s) for s in sources], Path(out)
    if not sources:
        raise ValueError("merge: no source datasets given")
    if (out / datasets.MANIFEST).exists():
        raise FileExistsError(f"{out / datasets.MANIFEST} exists: will not overwrite a dataset")
    manifests = [datasets.read_manifest(s) for s in sources]
    for s, m in zip(sources[1:], manifests[1:]):
        if m["keys"] != manifests[0]["keys"]:
            raise datasets.DatasetError(f"{s}: keys/shapes {m['keys']} differ from {sources[0]}'s {manifests[0]['keys']}")
    out.mkdir(parents=True, exist_ok=True)
    shards, sums, parts, records, first = [], {}, [], [], 0
    for src, m in zip(sources, manifests):
        for e in m["shards"]:
            arrays = datasets.read_shard(src / e["file"], e, datasets.NORMALISED, m["keys"], verify=True)
            sums = datasets.accumulate(sums, arrays)
            name = f"shard_{len(shards):05d}.npz"
            io.atomic_write(out / name, lambda f, p=src / e["file"]: copy(p, f), binary=True)
            shards.append({**e, "file": name})
        n = m["n_episodes"]
        parts.append({"source": str(src), "episodes": [first, first + n], "config": m["config"]})
        records += keys.recorded(m["config"])
        first += n
    manifest = {"format": datasets.FORMAT, "version": datasets.VERSION,
                "config": {"merged": parts, keys.FIELD: records}, "keys": manifests[0]["keys"], "shards": shards,
                "n_episodes": first, "n_steps": sum(s["steps"] for s in shards),
                "norm": datasets.norm_to_json(datasets.norm_of(sums))}
    manifest["norm_sha256"] = datasets.norm_digest(manifest["norm"])
    io.write_json(out / datasets.MANIFEST, manifest)
    return manifest

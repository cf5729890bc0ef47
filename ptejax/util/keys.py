"""Every random stream of the project, derived from (purpose, seed, index) in one place.

The key of episode `index` of `purpose` under `seed` is

    fold_in(fold_in(fold_in(PRNGKey(ROOT), PURPOSES[purpose]), seed), index)

The purpose tag goes in FIRST so that each purpose owns its own subtree: two different purposes part at
the first fold_in, and no choice of seeds or indices brings them back together (a meeting would be a
collision of the threefry hash, ~2^-64 a pair). The old derivation keyed with PRNGKey(seed) directly:
the seed WAS the root, and since JAX's `split(PRNGKey(k), n)[i] == fold_in(PRNGKey(k), i)`, any stream
that split PRNGKey(k) for some k (estimator resets at seed + 1, probe resets at 0) drew exactly the
evaluation episodes of seed k. ROOT is an odd constant, not 0, so that ad hoc PRNGKey(0) / split
streams elsewhere (benchmarks, tests) do not land on a purpose's root either. Tags are fixed forever:
renumbering one changes every key of its purpose.

Collections write `record(purpose, seed, episodes)` into their metadata (under FIELD);
`check_disjoint` refuses to evaluate on a seed whose evaluation resets a policy was trained on.
"""
from __future__ import annotations

import sys

import jax
import jax.numpy as jnp
import numpy as np

ROOT = 0x5EED_CAFE  # the root of every purpose's subtree
PURPOSES = {  # purpose -> its tag; never renumber (see the module docstring)
    "eval": 1,  # evaluation resets: sweeps, tables, studies; videos follow evaluation
    "demo": 2,  # scripted demonstration collection
    "estimator": 3,  # fresh resets the camera state estimator trains on
    "estimator_posed": 4,  # its resets with the arms posed about home
    "probe": 5,  # perception-probe resets (train and held) and reset-frame reports
    "onpolicy": 6,  # a policy's own episodes recorded for the estimator (DAgger)
    "select": 7,  # checkpoint-selection episodes of the training eval hook
    "train": 8,  # the ACT training run's root key (init, then per-step sampling / dropout / augmentation)
    "fit_estimator": 9,  # the estimator fit's root key (init, batch sampling)
    "fit_probe": 10,  # the perception probe fit's root key
}
FIELD = "resets"  # the metadata entry holding a list of records
UNKNOWN = "unknown"  # a record's purpose where the source recorded none (written before key namespaces)


def tag(purpose: str) -> int:
    """The fixed tag of a purpose (ValueError naming the allowed ones)."""
    if purpose not in PURPOSES:
        raise ValueError(f"purpose {purpose!r}: allowed {sorted(PURPOSES)}")
    return PURPOSES[purpose]


def _u32(name: str, v) -> np.ndarray:
    """Integers as uint32, refusing negative or too large ones (fold_in would wrap them onto others)."""
    a = np.asarray(v)
    if a.size and (not np.issubdtype(a.dtype, np.integer) or a.min() < 0 or a.max() >= 2 ** 32):
        raise ValueError(f"{name} {v!r}: expected integers in [0, 2**32)")
    return a.astype(np.uint32)


def stream(purpose: str, seed: int) -> jax.Array:
    """The (2,) uint32 root key of `purpose` under `seed`: fold in the tag, then the seed."""
    root = jax.random.fold_in(jax.random.PRNGKey(ROOT), tag(purpose))
    return jax.random.fold_in(root, _u32("seed", seed))


def episode(purpose: str, seed: int, index: int) -> jax.Array:
    """The (2,) key of episode `index` of `purpose` under `seed`."""
    return jax.random.fold_in(stream(purpose, seed), _u32("index", index))


def episodes(purpose: str, seed: int, indices) -> jax.Array:
    """(E, 2) keys of episodes `indices` of `purpose` under `seed` (episode(...) for each)."""
    k = stream(purpose, seed)
    return jax.vmap(lambda i: jax.random.fold_in(k, i))(jnp.asarray(_u32("indices", indices).reshape(-1)))


def record(purpose: str, seed: int | None, episodes: int | None) -> dict:
    """What a collection writes into its metadata: the purpose, seed and episode count (indices 0..n-1)."""
    if purpose != UNKNOWN:
        tag(purpose)
    return {"purpose": purpose, "seed": None if seed is None else int(seed),
            "episodes": None if episodes is None else int(episodes)}


def recorded(config: dict | None) -> list[dict]:
    """The records under FIELD of a metadata dict (a dataset's config, an estimator's report), else one
    UNKNOWN record (with its "collector" seed and episode count where it has them)."""
    config = config or {}
    if config.get(FIELD):
        return list(config[FIELD])
    collector = config.get("collector", {})
    return [record(UNKNOWN, collector.get("seed"), collector.get("episodes"))]


def check_disjoint(records: list[dict], seed: int, where: str = "policy", warn=None) -> None:
    """Refuse (ValueError) records that hold evaluation resets of `seed`; one warning line for unknown ones."""
    bad = [r for r in records if r.get("purpose") == "eval" and r.get("seed") == int(seed)]
    if bad:
        raise ValueError(f"{where} was trained on evaluation resets of seed {seed} ({bad[0]['episodes']} episodes): "
                         f"evaluate it on another --seed")
    if any(r.get("purpose") == UNKNOWN for r in records):
        (warn or (lambda s: print(s, file=sys.stderr)))(
            f"warning: {where} does not record all its training resets (saved before key namespaces); "
            f"cannot check they are not evaluation resets of seed {seed}")

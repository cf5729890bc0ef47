"""Merged datasets: the sources' steps in order, the normalisation over all of them, every source's record kept."""
import json

import numpy as np
import pytest

from ptejax.util import keys
from ptejax.data import datasets, merge


def write(path, n_eps, seed, offset, state_dim=7):
    """A small dataset of n_eps random episodes whose values sit around `offset`."""
    rng = np.random.default_rng(seed)
    lengths = rng.integers(5, 12, size=n_eps)
    t = int(lengths.max())
    eps = {"pose": offset + rng.normal(size=(n_eps, t, 26)).astype(np.float32),
           "state": offset + rng.normal(size=(n_eps, t, state_dim)).astype(np.float32),
           "action": offset + rng.normal(size=(n_eps, t, 26)).astype(np.float32)}
    w = datasets.DatasetWriter(path, {"collector": {"seed": seed}, keys.FIELD: [keys.record("demo", seed, n_eps)]})
    w.add(eps, lengths, np.arange(n_eps))
    w.close()
    return datasets.load(path)


def test_merge_concatenates_in_order_with_one_normalisation(tmp_path):
    a, b = write(tmp_path / "a", 3, 0, 0.0), write(tmp_path / "b", 4, 1, 5.0)
    m = merge.merge([tmp_path / "a", tmp_path / "b"], tmp_path / "ab")
    ab = datasets.load(tmp_path / "ab")
    for k in ("pose", "state", "action"):
        whole = np.concatenate([a.arrays[k], b.arrays[k]])
        np.testing.assert_array_equal(ab.arrays[k], whole)
        np.testing.assert_allclose(ab.norm[k]["mean"], whole.astype(np.float64).mean(0), rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(ab.norm[k]["std"], whole.astype(np.float64).std(0), rtol=1e-4)
    np.testing.assert_array_equal(ab.lengths, np.concatenate([a.lengths, b.lengths]))
    assert [p["episodes"] for p in m["config"]["merged"]] == [[0, 3], [3, 7]]
    assert keys.recorded(m["config"]) == [keys.record("demo", 0, 3), keys.record("demo", 1, 4)]
    # the first source's steps are where replicas.span puts episodes 0:3
    assert int(ab.starts[3]) == len(a.arrays["pose"])


def test_merge_refuses_mismatched_keys_and_overwriting(tmp_path):
    write(tmp_path / "a", 2, 0, 0.0)
    write(tmp_path / "c", 2, 2, 0.0, state_dim=9)
    with pytest.raises(datasets.DatasetError, match="differ"):
        merge.merge([tmp_path / "a", tmp_path / "c"], tmp_path / "ac")
    with pytest.raises(FileExistsError):
        merge.merge([tmp_path / "a"], tmp_path / "a")
    with pytest.raises(ValueError, match="no source"):
        merge.merge([], tmp_path / "x")


def test_merged_copy_of_a_corrupted_shard_is_refused(tmp_path):
    write(tmp_path / "a", 2, 0, 0.0)
    shard = tmp_path / "a" / json.loads((tmp_path / "a" / "manifest.json").read_text())["shards"][0]["file"]
    raw = bytearray(shard.read_bytes()); raw[-10] ^= 0xFF; shard.write_bytes(bytes(raw))
    with pytest.raises(datasets.DatasetError, match="sha256"):
        merge.merge([tmp_path / "a"], tmp_path / "m")

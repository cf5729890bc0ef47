"""Dataset format round trip, clear errors on bad input, and on-device sampling vs a NumPy reference."""

import json
import os

import jax
import numpy as np
import pytest

from ptejax.nn import augment
from ptejax.data import datasets

HW = (4, 5)  # per-eye image size for these tests


def write(path, n_shards=2, images=True, state_dim=3):
    """A small dataset on disk; returns (manifest, the raw (episodes, lengths, seeds) per shard)."""
    w = datasets.DatasetWriter(path, {"task": "test", "seed": np.int64(7)})
    raw = []
    for i in range(n_shards):
        eps, lengths, seeds = datasets.synthetic(3, t_max=9, state_dim=state_dim,
                                             image_hw=HW if images else None, seed=i, min_len=2)
        eps["qpos"] = np.random.default_rng(i).normal(size=(3, 9, 4)).astype(np.float32)
        w.add(eps, lengths, seeds)
        raw.append((eps, lengths, seeds))
    return w.close(), raw


def test_round_trip_and_stats(tmp_path):
    m, raw = write(tmp_path / "ds")
    ds = datasets.load(tmp_path / "ds")
    lengths = np.concatenate([r[1] for r in raw])
    assert m["n_episodes"] == 6 and m["n_steps"] == lengths.sum() == len(ds.arrays["pose"])
    np.testing.assert_array_equal(ds.lengths, lengths)
    np.testing.assert_array_equal(ds.seeds, np.concatenate([r[2] for r in raw]))
    assert ds.arrays["images"].dtype == np.uint8 and ds.arrays["images"].shape[1:] == (3, 4, 10, 3)
    # Episode e, step t of shard s lands at starts[e] + t.
    eps1, len1, _ = raw[1]
    e = 3 + 1
    np.testing.assert_array_equal(ds.arrays["action"][ds.starts[e]: ds.starts[e] + len1[1]],
                                  eps1["action"][1, : len1[1]])
    valid = np.concatenate([r[0]["pose"][b, :n] for r in raw for b, n in enumerate(r[1])])
    np.testing.assert_allclose(ds.norm["pose"]["mean"], valid.mean(0), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(ds.norm["pose"]["std"], np.maximum(valid.std(0), datasets.STD_FLOOR),
                               rtol=1e-4)
    assert ds.manifest["config"] == {"task": "test", "seed": 7}
    sub = datasets.load(tmp_path / "ds", keys=["pose", "action"])
    assert set(sub.arrays) == {"pose", "action"}


def test_stray_and_partial_files_are_ignored(tmp_path):
    write(tmp_path / "ds", n_shards=1)
    np.savez(tmp_path / "ds" / "shard_00009.npz", pose=np.zeros((1, 26)))  # not in the manifest
    (tmp_path / "ds" / ".shard_00001.npz.tmp-123").write_bytes(b"partial")
    ds = datasets.load(tmp_path / "ds")
    assert len(ds.lengths) == 3


def test_no_temp_files_left_and_no_overwrite(tmp_path):
    write(tmp_path / "ds", n_shards=1)
    assert sorted(os.listdir(tmp_path / "ds")) == ["manifest.json", "shard_00000.npz"]
    with pytest.raises(FileExistsError, match="manifest.json"):
        datasets.DatasetWriter(tmp_path / "ds", {})


def test_checksum_mismatch_names_the_file(tmp_path):
    write(tmp_path / "ds")
    shard = tmp_path / "ds" / "shard_00001.npz"
    raw = bytearray(shard.read_bytes())
    raw[-100] ^= 0xFF
    shard.write_bytes(bytes(raw))
    with pytest.raises(datasets.DatasetError, match=r"shard_00001\.npz: sha256"):
        datasets.load(tmp_path / "ds")


def test_missing_shard_and_manifest(tmp_path):
    write(tmp_path / "ds")
    with pytest.raises(FileNotFoundError, match="no manifest"):
        datasets.load(tmp_path / "nowhere")
    (tmp_path / "ds" / "shard_00000.npz").unlink()
    with pytest.raises(FileNotFoundError, match=r"shard_00000\.npz: listed in the manifest but missing"):
        datasets.load(tmp_path / "ds")


def test_manifest_mismatches(tmp_path):
    write(tmp_path / "ds")
    path = tmp_path / "ds" / "manifest.json"
    good = json.loads(path.read_text())
    bad = json.loads(path.read_text())
    bad["version"] = 99
    path.write_text(json.dumps(bad))
    with pytest.raises(datasets.DatasetError, match="version 99, expected"):
        datasets.load(tmp_path / "ds")
    bad = json.loads(json.dumps(good))
    bad["keys"]["qpos"]["shape"] = [5]  # not normalised: the shard check, not the normalisation's, sees it
    path.write_text(json.dumps(bad))
    with pytest.raises(datasets.DatasetError,
                       match=r"shard_00000\.npz: 'qpos' is float32\[\d+, 4\], manifest says"):
        datasets.load(tmp_path / "ds", verify=False)
    path.write_text(json.dumps(good))
    with pytest.raises(datasets.DatasetError, match=r"keys \['nope'\] requested"):
        datasets.load(tmp_path / "ds", keys=["pose", "nope"])


def test_writer_rejects_inconsistent_shards(tmp_path):
    w = datasets.DatasetWriter(tmp_path / "ds", {})
    eps, lengths, seeds = datasets.synthetic(2, t_max=5, state_dim=3)
    w.add(eps, lengths, seeds)
    eps2, lengths2, seeds2 = datasets.synthetic(2, t_max=5, state_dim=4)
    with pytest.raises(datasets.DatasetError, match="differ from the first shard"):
        w.add(eps2, lengths2, seeds2)
    with pytest.raises(datasets.DatasetError, match="missing keys"):
        w.add({"pose": eps["pose"]}, lengths, seeds)


def np_sample(ds, idx, chunk):
    """Reference example for flat step index idx: obs at t-1 (clamped) and t, the action chunk."""
    e = np.searchsorted(ds.starts, idx, side="right") - 1
    start, length, t = ds.starts[e], ds.lengths[e], idx - ds.starts[e]
    obs = [start + max(t - 1, 0), idx]
    acts = [start + min(t + j, length - 1) for j in range(chunk)]
    pad = [t + j >= length for j in range(chunk)]
    return obs, acts, np.array(pad)


def test_sample_matches_reference():
    eps, lengths, seeds = datasets.synthetic(5, t_max=12, state_dim=3, image_hw=HW, min_len=2)
    ds = datasets.from_episodes(eps, lengths, seeds)
    dev = datasets.to_device(ds)
    key = jax.random.PRNGKey(3)
    batch = jax.jit(datasets.sample, static_argnums=(2, 3))(key, dev, 64, 7)
    i = np.asarray(jax.random.randint(key, (64,), 0, len(ds.arrays["pose"])))  # the same draw
    nrm = lambda k, x: (x - ds.norm[k]["mean"]) / ds.norm[k]["std"]
    close = lambda x, y: np.testing.assert_allclose(x, y, rtol=1e-5, atol=1e-5)
    for b in range(64):
        obs, acts, pad = np_sample(ds, i[b], 7)
        close(batch["obs"]["pose"][b], nrm("pose", ds.arrays["pose"][obs]))
        close(batch["obs"]["state"][b], nrm("state", ds.arrays["state"][obs]))
        np.testing.assert_array_equal(batch["obs"]["images"][b], ds.arrays["images"][obs])
        close(batch["action"][b], nrm("action", ds.arrays["action"][acts]))
        np.testing.assert_array_equal(batch["is_pad"][b], pad)
    first = np.isin(i, ds.starts)  # at t = 0 the t-1 observation repeats t
    assert first.any()
    np.testing.assert_array_equal(batch["obs"]["pose"][first, 0], batch["obs"]["pose"][first, 1])
    assert batch["is_pad"].any() and not batch["is_pad"][:, 0].any()
    assert batch["obs"]["images"].dtype == np.uint8


def test_normalize_round_trip():
    eps, lengths, _ = datasets.synthetic(3, t_max=8, state_dim=3)
    ds = datasets.from_episodes(eps, lengths)
    x = ds.arrays["action"][:5]
    back = datasets.unnormalize(ds.norm, "action", datasets.normalize(ds.norm, "action", x))
    np.testing.assert_allclose(back, x, rtol=1e-5, atol=1e-5)


@pytest.mark.parametrize("name", ["../x.npz", "/tmp/x.npz", "sub/x.npz", ".."])
def test_manifest_entry_outside_the_folder_is_refused(tmp_path, name):
    write(tmp_path / "ds", n_shards=1)
    (tmp_path / "x.npz").write_bytes((tmp_path / "ds" / "shard_00000.npz").read_bytes())  # readable, if it looked
    path = tmp_path / "ds" / "manifest.json"
    m = json.loads(path.read_text())
    m["shards"][0]["file"] = name
    path.write_text(json.dumps(m))
    with pytest.raises(datasets.DatasetError, match=r"is not a plain file name in the dataset folder"):
        datasets.load(tmp_path / "ds")


def test_writer_removes_stale_temp_files(tmp_path):
    (tmp_path / "ds").mkdir()
    stale = tmp_path / "ds" / ".shard_00000.npz.k1l2.tmp"  # a killed writer's partial shard
    stale.write_bytes(b"partial")
    write(tmp_path / "ds", n_shards=1)
    assert sorted(os.listdir(tmp_path / "ds")) == ["manifest.json", "shard_00000.npz"]


def np_shift(view, dy, dx, pad):
    """(H, W, C) shifted by (dy, dx): pad by edge replication, crop at (pad + dy, pad + dx)."""
    h, w = view.shape[:2]
    p = np.pad(view, ((pad, pad), (pad, pad), (0, 0)), mode="edge")
    return p[pad + dy:pad + dy + h, pad + dx:pad + dx + w]


def test_random_shift_matches_numpy():
    rng = np.random.default_rng(0)
    b, t, cams, h, w, pad = 4, 2, 3, 6, 5, 2
    images = rng.integers(0, 256, (b, t, cams, h, 2 * w, 3), dtype=np.uint8)
    key = jax.random.PRNGKey(7)
    out = np.asarray(jax.jit(augment.random_shift, static_argnums=2)(key, images, pad))
    shifts = np.asarray(jax.random.randint(key, (b, cams, 2), -pad, pad + 1))  # the same draw
    assert out.dtype == np.uint8 and len({tuple(s) for s in shifts.reshape(-1, 2)}) > 3
    for i in range(b):
        for c in range(cams):
            dy, dx = shifts[i, c]
            for s in range(t):  # one shift for both eyes and both observation steps
                for eye in range(2):
                    view = images[i, s, c, :, eye * w:(eye + 1) * w]
                    np.testing.assert_array_equal(out[i, s, c, :, eye * w:(eye + 1) * w], np_shift(view, dy, dx, pad))
    np.testing.assert_array_equal(augment.random_shift(key, images, 0), images)


def test_random_shift_keeps_the_eyes_apart():
    images = np.zeros((2, 2, 3, 4, 8, 3), np.uint8)
    images[..., 4:, :] = 255  # right eye white, left eye black
    out = np.asarray(augment.random_shift(jax.random.PRNGKey(0), images, 3))
    assert (out[..., :4, :] == 0).all() and (out[..., 4:, :] == 255).all()


def test_load_every_keeps_every_kth_step_of_each_episode(tmp_path):
    eps, lengths, seeds = datasets.synthetic(3, t_max=9, state_dim=4, seed=0, min_len=4)
    w = datasets.DatasetWriter(tmp_path / "d", {"collector": {"seed": 0}})
    w.add(eps, lengths, seeds)
    w.close()
    full, strided = datasets.load(tmp_path / "d"), datasets.load(tmp_path / "d", every=3)
    np.testing.assert_array_equal(strided.lengths, -(-full.lengths // 3))
    for e in range(3):  # episode e's steps 0, 3, 6, ... in order
        want = full.arrays["state"][full.starts[e]:full.starts[e] + full.lengths[e]:3]
        got = strided.arrays["state"][strided.starts[e]:strided.starts[e] + strided.lengths[e]]
        np.testing.assert_array_equal(got, want)
    with pytest.raises(ValueError, match="every=0"):
        datasets.load(tmp_path / "d", every=0)

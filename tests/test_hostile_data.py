"""Hostile input: imports that try to read outside their folder or evaluate a template, and datasets or
checkpoints whose contents were changed after they were written; each refused with one line."""

import hashlib
import json
import os
import shutil
from pathlib import Path

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq
import pytest

from ptejax.data import datasets
from ptejax.data.interop import aloha, lerobot, safe
from ptejax.policies import saved
from ptejax.util import checkpoint
from test_interop import FPS, make_dataset

ROOT = Path(__file__).resolve().parents[1]
DATA = "data/chunk-000/file-000.parquet"
EPISODES = "meta/episodes/chunk-000/file-000.parquet"


@pytest.fixture(scope="module")
def lr(tmp_path_factory):
    """(source Dataset, a clean LeRobot export with videos), made once."""
    root = tmp_path_factory.mktemp("hostile")
    ds = make_dataset(root / "src")
    lerobot.export(root / "src", root / "lr")
    return ds, root / "lr"


def copy_of(lr, tmp_path) -> Path:
    """A fresh copy of the export in tmp_path/sub/src (tmp_path/sub/outside sits beside it)."""
    src = tmp_path / "sub" / "src"
    shutil.copytree(lr, src)
    return src


def edit_info(src, **fields):
    """Set info.json fields."""
    info = json.loads((src / "meta/info.json").read_text())
    info.update(fields)
    (src / "meta/info.json").write_text(json.dumps(info))


def edit_episodes(src, name, values):
    """Replace one column of meta/episodes (values: a pyarrow array)."""
    t = pq.read_table(src / EPISODES)
    t = t.set_column(t.schema.get_field_index(name), name, values)
    pq.write_table(t, src / EPISODES)


def refused(src, tmp_path, match, **kw):
    """Importing src raises one ValueError line matching `match` and writes nothing."""
    with pytest.raises(ValueError, match=match) as e:
        lerobot.import_(src, tmp_path / "out", fps=FPS, **kw)
    assert "\n" not in str(e.value) and not (tmp_path / "out").exists()
    return str(e.value)


def test_the_clean_dataset_still_imports(lr, tmp_path):
    ds, clean = lr
    src = copy_of(clean, tmp_path)
    os.makedirs(src / "store")
    os.replace(src / DATA, src / "store/frames.parquet")  # a symlink that stays inside is fine
    os.symlink("../../store/frames.parquet", src / DATA)
    lerobot.import_(src, tmp_path / "out", fps=FPS)
    back = datasets.load(tmp_path / "out")
    for k in ("pose", "action", "state", "qpos"):
        np.testing.assert_array_equal(back.arrays[k], ds.arrays[k])
    assert back.arrays["images"].shape == ds.arrays["images"].shape


# ----------------------------------------------------------------------------- paths out of --src


@pytest.mark.parametrize("template, match", [
    ("../outside/file-{file_index:03d}.parquet", r"'\.\./outside/file-000\.parquet': only relative paths inside"),
    ("data/../../outside/file-{file_index:03d}.parquet", r"only relative paths inside .*no '\.\.'"),
    ("{abs}/file-{file_index:03d}.parquet", r"only relative paths inside .*no absolute path"),
])
def test_data_path_leading_out_is_refused(lr, tmp_path, template, match):
    src = copy_of(lr[1], tmp_path)
    (tmp_path / "sub/outside").mkdir()
    shutil.copy(src / DATA, tmp_path / "sub/outside/file-000.parquet")  # readable, were it looked at
    edit_info(src, data_path=template.replace("{abs}", str(tmp_path / "sub/outside")))
    refused(src, tmp_path, match)


def test_video_path_leading_out_is_refused(lr, tmp_path):
    src = copy_of(lr[1], tmp_path)
    shutil.copytree(src / "videos", tmp_path / "sub/outside")
    edit_info(src, video_path="../outside/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4")
    refused(src, tmp_path, r"video file '\.\./outside/observation\.images\.head_l/chunk-000/file-000\.mp4': only")


def test_a_camera_name_leading_out_is_refused(lr, tmp_path):
    src = copy_of(lr[1], tmp_path)
    info = json.loads((src / "meta/info.json").read_text())
    info["features"]["observation.images.x/../../../outside"] = info["features"].pop("observation.images.head_l")
    (src / "meta/info.json").write_text(json.dumps(info))
    t = pq.read_table(src / EPISODES)
    t = t.rename_columns([c.replace("observation.images.head_l", "observation.images.x/../../../outside")
                          for c in t.column_names])
    pq.write_table(t, src / EPISODES)
    (src / "videos/observation.images.x").mkdir()  # so that the path would resolve, were it followed
    shutil.copytree(src / "videos/observation.images.head_l", tmp_path / "sub/outside")
    refused(src, tmp_path, r"video file 'videos/observation\.images\.x/\.\./\.\./\.\./outside/.*no '\.\.'",
            camera_map={"head_l": "x/../../../outside"})


@pytest.mark.parametrize("target", [DATA, "meta/info.json", "meta/episodes/chunk-000",
                                    "videos/observation.images.wrist_l_r/chunk-000/file-000.mp4"])
def test_a_symlink_out_is_refused(lr, tmp_path, target):
    src = copy_of(lr[1], tmp_path)
    outside = tmp_path / "sub/outside"
    os.replace(src / target, outside)  # the real thing, moved out; a symlink left where it was
    os.symlink(outside, src / target)
    refused(src, tmp_path, rf"resolves to {outside}(/file-000\.parquet)?, outside {src} \(a symlink leading out\)")


# ----------------------------------------------------------------------------- templates


@pytest.mark.parametrize("template, shown", [
    ("data/chunk-{chunk_index.__class__}/file-{file_index:03d}.parquet", "{chunk_index.__class__}"),
    ("data/chunk-{chunk_index.__class__.__mro__}/file-000.parquet", "{chunk_index.__class__.__mro__}"),
    ("data/chunk-{chunk_index[0]}/file-{file_index:03d}.parquet", "{chunk_index[0]}"),
    ("data/chunk-{chunk_index!r}/file-{file_index:03d}.parquet", "{chunk_index!r}"),
    ("data/{os}/file-{file_index:03d}.parquet", "{os}"),
    ("data/{video_key}/file-{file_index:03d}.parquet", "{video_key}"),  # only video_path has it
    ("data/chunk-{0}/file-000.parquet", "{0}"),
    ("data/chunk-{}/file-000.parquet", "{}"),
])
def test_template_beyond_the_documented_fields_is_refused(lr, tmp_path, template, shown):
    src = copy_of(lr[1], tmp_path)
    edit_info(src, data_path=template)
    line = refused(src, tmp_path, "data_path: path template .* uses")
    assert shown in line and "allowed: fields {episode_chunk}, {episode_index}, {chunk_index}, {file_index}" in line


@pytest.mark.parametrize("template, match", [
    ("data/chunk-{chunk_index:{file_index}}/file-000.parquet", r"\{chunk_index:\{file_index\}\}; allowed"),
    ("data/chunk-{chunk_index:>1000}/file-000.parquet", r"\{chunk_index:>1000\}; allowed"),
    ("data/chunk-{chunk_index:0999d}/file-000.parquet", r"\{chunk_index:0999d\}; allowed"),
    ("data/chunk-{chunk_index/file-000.parquet", "is malformed"),
    (12, "is not a string"),
])
def test_template_format_specs_are_integers_only(lr, tmp_path, template, match):
    src = copy_of(lr[1], tmp_path)
    edit_info(src, data_path=template)
    refused(src, tmp_path, match)


def test_the_formatter_fills_documented_fields_as_lerobot_does():
    v2 = "data/chunk-{episode_chunk:03d}/episode_{episode_index:06d}.parquet"  # LeRobot v2.x's template
    assert safe.fill(v2, {"episode_chunk": 1, "episode_index": 1234}, "x") == v2.format(episode_chunk=1, episode_index=1234)
    v3 = lerobot.VIDEO_PATH
    values = {"video_key": "observation.images.head_l", "chunk_index": 2, "file_index": 31}
    assert safe.fill(v3, values, "x") == v3.format(**values)
    with pytest.raises(ValueError, match=r"video_key:>9\} takes no format spec"):
        safe.fill("{video_key:>9}", values, "x")


# ----------------------------------------------------------------------------- numbers


@pytest.mark.parametrize("name, values, match", [
    ("data/file_index", pa.array([2**62] * 3, pa.int64()), r"data/file_index 4611686018427387904 is outside \[0, 1000000000\]"),
    ("episode_index", pa.array([1e30, 1.0, 2.0]), r"episode_index (1\.0|1e\+30) is not an integer"),
    ("length", pa.array([2**40] * 3, pa.int64()), r"length 1099511627776 is outside \[1, 1000000000\]"),
    ("length", pa.array([0] * 3, pa.int64()), r"length 0 is outside \[1, "),
    ("data/chunk_index", pa.array([-1] * 3, pa.int64()), r"data/chunk_index -1 is outside \[0, "),
    ("videos/observation.images.head_l/from_timestamp", pa.array([float("inf")] * 3),
     r"from_timestamp inf is not a finite time"),
])
def test_oversized_numbers_in_the_episode_rows_are_refused(lr, tmp_path, name, values, match):
    src = copy_of(lr[1], tmp_path)
    edit_episodes(src, name, values)
    refused(src, tmp_path, match)


@pytest.mark.parametrize("fields, match", [
    ({"total_episodes": 10**30}, r"total_episodes 1000000000000000000000000000000 is outside \[1, 1000000000\]"),
    ({"total_episodes": "3"}, r"total_episodes '3' is not an integer"),
    ({"chunks_size": 0}, r"chunks_size 0 is outside \[1, "),
    ({"chunks_size": True}, r"chunks_size True is not an integer"),
    ({"fps": "20"}, r"fps '20' is not a number"),
    ({"features": {"action": 5}}, r"feature 'action' is 5; expected"),
    ({"features": {"action": {"dtype": "float32", "shape": ["26"]}}}, r"""feature 'action' is .*"shape": \["26"\]"""),
    ({"features": {"action": {"dtype": "float32", "shape": [10**30]}}}, r"feature 'action' is .*; expected"),
])
def test_oversized_or_malformed_info_is_refused(lr, tmp_path, fields, match):
    src = copy_of(lr[1], tmp_path)
    edit_info(src, **fields)
    refused(src, tmp_path, match)


def test_non_finite_imported_numbers_are_refused(lr, tmp_path):
    src = copy_of(lr[1], tmp_path)
    t = pq.read_table(src / DATA)
    state = t["observation.state"].combine_chunks()
    flat = state.flatten().to_numpy().copy()
    flat[30] = np.nan
    t = t.set_column(t.schema.get_field_index("observation.state"), "observation.state",
                     pa.FixedSizeListArray.from_arrays(pa.array(flat), 26))
    pq.write_table(t, src / DATA)
    refused(src, tmp_path, r"imported episode 0: 'pose' has 1 non-finite values")


# ----------------------------------------------------------------------------- ACT/ALOHA HDF5


@pytest.fixture
def h5(tmp_path):
    """A folder of three clean ACT/ALOHA episode files, state only (tmp_path/outside beside it)."""
    make_dataset(tmp_path / "ds", images=False)
    aloha.export(tmp_path / "ds", tmp_path / "h5", fps=FPS)
    (tmp_path / "outside").mkdir()
    return tmp_path / "h5"


def aloha_refused(src, tmp_path, match):
    with pytest.raises(ValueError, match=match) as e:
        aloha.import_(src, tmp_path / "out", fps=FPS)
    assert "\n" not in str(e.value) and not (tmp_path / "out").exists()


def test_aloha_clean_folder_still_imports(h5, tmp_path):
    back = datasets.load(tmp_path / "ds")
    aloha.import_(h5, tmp_path / "out", fps=FPS)
    np.testing.assert_array_equal(datasets.load(tmp_path / "out").arrays["action"], back.arrays["action"])


def test_aloha_episode_symlinked_out_is_refused(h5, tmp_path):
    os.replace(h5 / "episode_1.hdf5", tmp_path / "outside/episode_1.hdf5")
    os.symlink(tmp_path / "outside/episode_1.hdf5", h5 / "episode_1.hdf5")
    aloha_refused(h5, tmp_path, r"episode file 'episode_1\.hdf5' resolves to .*outside.* \(a symlink leading out\)")


def test_aloha_oversized_episode_number_is_refused(h5, tmp_path):
    os.replace(h5 / "episode_2.hdf5", h5 / f"episode_{10**30}.hdf5")
    aloha_refused(h5, tmp_path, r"episode number 10{30} is outside \[0, 1000000000\]")


def external_link(f, outside):
    """/action replaced by a link to another file's dataset."""
    with h5py.File(outside / "other.h5", "w") as o:
        o["action"] = f["action"][()]
    del f["action"]
    f["action"] = h5py.ExternalLink(str(outside / "other.h5"), "/action")


def virtual(f, outside):
    """/action a virtual dataset mapping another file."""
    with h5py.File(outside / "other.h5", "w") as o:
        o["action"] = x = f["action"][()]
    layout = h5py.VirtualLayout(shape=x.shape, dtype=x.dtype)
    layout[...] = h5py.VirtualSource(str(outside / "other.h5"), "action", shape=x.shape)
    del f["action"]
    f.create_virtual_dataset("action", layout)


def external_storage(f, outside):
    """/action's raw bytes kept in another file."""
    x = f["action"][()]
    (outside / "raw.bin").write_bytes(x.tobytes())
    del f["action"]
    f.create_dataset("action", shape=x.shape, dtype=x.dtype, external=[(str(outside / "raw.bin"), 0, x.nbytes)])


def group_link(f, outside):
    """/observations a soft link to a group of the same file (which could in turn hold external links)."""
    f.move("observations", "obs")
    f["observations"] = h5py.SoftLink("/obs")


@pytest.mark.parametrize("plant, match", [
    (external_link, r"/action goes through a ExternalLink"),
    (virtual, r"/action is a virtual dataset"),
    (external_storage, r"/action is a dataset stored in external files"),
    (group_link, r"/observations/qpos goes through a SoftLink"),
])
def test_aloha_hdf5_links_out_are_refused(h5, tmp_path, plant, match):
    with h5py.File(h5 / "episode_1.hdf5", "a") as f:
        plant(f, tmp_path / "outside")
    with h5py.File(h5 / "episode_1.hdf5", "r") as f:  # the plant reads, were it looked at
        assert f["observations/qpos"].shape[1] == f["action"].shape[1] == 26
    aloha_refused(h5, tmp_path, rf"episode_1\.hdf5: {match}")


def test_aloha_oversized_length_attr_is_refused(h5, tmp_path):
    with h5py.File(h5 / "episode_0.hdf5", "a") as f:
        f.attrs["length"] = np.int64(2**62)
    aloha_refused(h5, tmp_path, r"length attr 4611686018427387904 is outside \[1, 1000000000\]")


# ----------------------------------------------------------------------------- dataset normalisation


def small_dataset(path):
    eps, lengths, seeds = datasets.synthetic(3, t_max=8, state_dim=4, seed=1)
    w = datasets.DatasetWriter(path, {})
    w.add(eps, lengths, seeds)
    return w.close()


def rewrite_manifest(path, edit, rehash_norm: bool):
    m = json.loads((path / "manifest.json").read_text())
    edit(m)
    if rehash_norm:  # as a buggy writer would record it: the hash fits, the values do not
        m["norm_sha256"] = hashlib.sha256(json.dumps(m["norm"], sort_keys=True, separators=(",", ":")).encode()).hexdigest()
    (path / "manifest.json").write_text(json.dumps(m))


def test_the_normalisation_hash_is_recorded_at_write_time(tmp_path):
    m = small_dataset(tmp_path / "ds")
    on_disk = json.loads((tmp_path / "ds/manifest.json").read_text())
    canonical = json.dumps(on_disk["norm"], sort_keys=True, separators=(",", ":")).encode()
    assert on_disk["norm_sha256"] == m["norm_sha256"] == hashlib.sha256(canonical).hexdigest()
    datasets.load(tmp_path / "ds")


@pytest.mark.parametrize("edit, rehash_norm, match", [
    (lambda m: m["norm"]["pose"]["mean"].__setitem__(0, 1e6), False,
     r"the normalisation's sha256 .* does not match norm_sha256 .* recorded when it was written"),
    (lambda m: m["norm"]["action"]["std"].__setitem__(3, 0.0), False, "does not match norm_sha256"),
    (lambda m: m["norm"]["action"]["std"].__setitem__(3, 0.0), True,
     r"normalisation of 'action', dimension 3: mean .*, std 0\.0; need finite values and std > 0"),
    (lambda m: m["norm"]["state"]["std"].__setitem__(1, -1.0), True, r"'state', dimension 1: .* std -1\.0"),
    (lambda m: m["norm"]["pose"]["mean"].__setitem__(2, None), True, r"'pose', dimension 2: mean nan"),
    (lambda m: m["norm"]["pose"].__setitem__("std", [1.0] * 25), True, r"'pose' has mean \[26\], std \[25\]"),
    (lambda m: m.pop("norm_sha256"), False, r"no norm_sha256 .* datasets\.rehash\("),
])
def test_a_changed_normalisation_is_refused(tmp_path, edit, rehash_norm, match):
    small_dataset(tmp_path / "ds")
    rewrite_manifest(tmp_path / "ds", edit, rehash_norm)
    with pytest.raises(datasets.DatasetError, match=match):
        datasets.load(tmp_path / "ds")


def test_rehash_recomputes_the_normalisation_from_the_shards(tmp_path):
    good = small_dataset(tmp_path / "ds")
    rewrite_manifest(tmp_path / "ds", lambda m: (m["norm"]["pose"]["mean"].__setitem__(0, 1e6), m.pop("norm_sha256")),
                     False)
    back = datasets.rehash(tmp_path / "ds")
    assert back["norm"] == good["norm"] and back["norm_sha256"] == good["norm_sha256"]
    datasets.load(tmp_path / "ds")


# ----------------------------------------------------------------------------- checkpoints


TREE = {"params": {"enc": {"w": np.arange(12, dtype=np.float32).reshape(3, 4), "b": np.ones(4, np.float32)},
                   "steps": np.int32(5)}}


def entries(path) -> dict:
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def test_a_rewritten_weight_is_refused(tmp_path):
    checkpoint.save(tmp_path / "c.npz", TREE, {"step": 1})
    raw = entries(tmp_path / "c.npz")
    raw["params/enc/b"] = raw["params/enc/b"] * 2  # a valid npz, same shape and dtype, metadata untouched
    np.savez(tmp_path / "c.npz", **raw)
    with pytest.raises(checkpoint.CheckpointError, match=r"c\.npz: leaf params/enc/b's bytes differ from the sha256"):
        checkpoint.read(tmp_path / "c.npz")


def test_rewritten_metadata_inside_the_npz_is_refused(tmp_path):
    checkpoint.save(tmp_path / "c.npz", TREE, {"step": 1})
    raw = entries(tmp_path / "c.npz")
    meta = json.loads(raw[checkpoint.META_KEY].tobytes())
    meta["step"] = 99
    raw[checkpoint.META_KEY] = np.frombuffer(json.dumps(meta).encode(), np.uint8)
    np.savez(tmp_path / "c.npz", **raw)
    with pytest.raises(checkpoint.CheckpointError, match=r"its metadata differs from the sha256 recorded"):
        checkpoint.read(tmp_path / "c.npz")


@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_a_non_finite_weight_is_refused_naming_the_leaf(tmp_path, value):
    tree = {"params": {"enc": {"w": TREE["params"]["enc"]["w"], "b": np.array([0, 1, value, 3], np.float32)}}}
    checkpoint.save(tmp_path / "c.npz", tree, {"step": 1})  # hashed as written: only finiteness is wrong
    with pytest.raises(checkpoint.CheckpointError, match=rf"leaf params/enc/b has 1 non-finite values \(first {value}\)"):
        checkpoint.read(tmp_path / "c.npz")


def test_the_json_copy_is_verified_against_the_npz(tmp_path):
    checkpoint.save(tmp_path / "c.npz", TREE, {"step": 1})
    copy = tmp_path / "c.json"
    meta_bytes = entries(tmp_path / "c.npz")[checkpoint.META_KEY].tobytes()
    assert copy.read_bytes() == meta_bytes  # a byte-for-byte copy
    edited = json.loads(copy.read_text())
    edited["step"] = 7
    copy.write_text(json.dumps(edited, indent=1))
    with pytest.raises(checkpoint.CheckpointError, match=r"c\.json: differs from the metadata inside c\.npz"):
        checkpoint.read(tmp_path / "c.npz")
    copy.unlink()  # without its copy the checkpoint stands on its own
    assert checkpoint.read(tmp_path / "c.npz")[1]["step"] == 1
    checkpoint.save(tmp_path / "c.npz", TREE, {"step": 2})
    assert json.loads(copy.read_text())["step"] == 2


def test_a_checkpoint_without_hashes_is_refused_until_rehashed(tmp_path):
    arrays = checkpoint.flatten(TREE)
    meta = {"format": checkpoint.FORMAT, "version": checkpoint.VERSION, "step": 4,
            "signature": checkpoint.signature(arrays)}  # as saves wrote them before hashes
    np.savez(tmp_path / "old.npz", **{checkpoint.META_KEY: np.frombuffer(json.dumps(meta).encode(), np.uint8)},
             **{k: np.asarray(v) for k, v in arrays.items()})
    with pytest.raises(checkpoint.CheckpointError, match=r"old\.npz: no content hashes .* checkpoint\.rehash\("):
        checkpoint.read(tmp_path / "old.npz")
    assert checkpoint.rehash(tmp_path / "old.npz")["step"] == 4
    flat, _ = checkpoint.read(tmp_path / "old.npz")
    for k, v in arrays.items():
        assert flat[k].tobytes() == np.asarray(v).tobytes() and flat[k].dtype == np.asarray(v).dtype


def test_shipped_assets_carry_hashes_and_load():
    files = sorted((ROOT / "assets").rglob("*.npz"))
    assert len(files) >= 10
    for f in files:
        flat, meta = checkpoint.read(f)
        assert sorted(meta["sha256"]) == sorted(flat), f


def test_a_policy_with_a_zero_std_normalisation_is_refused(tmp_path):
    flat, meta = checkpoint.read(ROOT / "assets/policy/ckpt.npz")
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta["norm"]["action"]["std"][5] = 0.0
    checkpoint.write(tmp_path / "p.npz", flat, meta)  # hashed as written: the values are wrong, not the file
    with pytest.raises(checkpoint.CheckpointError, match=r"p\.npz: normalisation of 'action', dimension 5: .* std 0\.0"):
        saved.load(tmp_path / "p.npz")

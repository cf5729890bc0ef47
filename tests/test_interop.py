"""Dataset interchange: LeRobotDataset v3.0 and ACT/ALOHA HDF5 round trips, the files' layout, refusals."""

import json
import shutil

import h5py
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq
import pytest

from ptejax.sim import control
from ptejax.data import datasets
from ptejax.data.interop import aloha, layout, lerobot, mp4

HW = (16, 24)  # per-eye (H, W): even, as yuv420p needs
FPS = 20
MEAN_ERR, MAX_ERR = 0.6, 3  # codec loss bounds (of 255) on these frames: measured 0.39, 2 (crf 18: 1.8, 54)


def frames(n, seed):
    """Camera-like frames (n, 3, H, 2W, 3): a shaded background and a coloured block moving per eye."""
    h, w = HW
    yy, xx = np.mgrid[:h, :2 * w]
    out = np.empty((n, 3, h, 2 * w, 3), np.uint8)
    rng = np.random.default_rng(seed)
    colour = rng.integers(30, 230, (3, 3))
    for t in range(n):
        for p in range(3):
            img = np.stack([60 + 4 * xx, 80 + 6 * yy, 100 + 2 * (xx + yy)], -1).clip(0, 255)
            x0 = (2 * t + 5 * p) % (2 * w - 6)
            img[4:11, x0:x0 + 6] = colour[p]
            out[t, p] = img
    return out


def make_dataset(path, n=3, t_max=14, state_dim=8, images=True, config=None):
    """A small ptejax dataset on disk (synthetic poses, camera-like images, joint positions)."""
    eps, lengths, seeds = datasets.synthetic(n, t_max=t_max, state_dim=state_dim, seed=3, min_len=5)
    if images:
        eps["images"] = np.stack([frames(t_max, b) for b in range(n)])
    eps["qpos"] = np.random.default_rng(0).normal(size=(n, t_max, 5)).astype(np.float32)
    w = datasets.DatasetWriter(path, {"ctrl_hz": float(FPS)} if config is None else config)
    w.add(eps, lengths, seeds)
    w.close()
    return datasets.load(path)


@pytest.fixture(scope="module")
def exported(tmp_path_factory):
    """(source Dataset, its LeRobot export folder), made once for this module."""
    root = tmp_path_factory.mktemp("lerobot")
    ds = make_dataset(root / "src")
    lerobot.export(root / "src", root / "lr")
    return ds, root / "lr"


def assert_same(a: datasets.Dataset, b: datasets.Dataset, image_tol=None):
    """Same episodes and arrays (images exactly, or within the codec's loss)."""
    np.testing.assert_array_equal(a.lengths, b.lengths)
    np.testing.assert_array_equal(a.seeds, b.seeds)
    assert sorted(a.arrays) == sorted(b.arrays)
    for k in a.arrays:
        assert a.arrays[k].dtype == b.arrays[k].dtype and a.arrays[k].shape == b.arrays[k].shape, k
        if k != "images" or image_tol is None:
            np.testing.assert_array_equal(a.arrays[k], b.arrays[k], err_msg=k)
    if image_tol is not None:
        err = np.abs(a.arrays["images"].astype(int) - b.arrays["images"].astype(int))
        assert err.mean() < image_tol[0] and err.max() <= image_tol[1], (err.mean(), err.max())


# ----------------------------------------------------------------------------- layout


def test_names_follow_the_action_layout():
    pos = np.array([[1.0, 2, 3], [4, 5, 6]])
    rot = np.arange(18.0).reshape(2, 3, 3) + 10
    pose = np.asarray(control.join_pose(pos, rot, np.array([0.25, 0.75])))
    named = dict(zip(layout.POSE_NAMES, pose))
    assert len(layout.POSE_NAMES) == len(set(layout.POSE_NAMES)) == control.ACTION_DIM
    assert [named[f"p_r_{a}"] for a in "xyz"] == [1, 2, 3] and [named[f"p_l_{a}"] for a in "xyz"] == [4, 5, 6]
    assert [named[f"j_l_{a}"] for a in "xyz"] == list(rot[1][:, 1])  # j: the rotation's second column
    assert named["grip_r"] == 0.25 and named["grip_l"] == 0.75


def test_eyes_split_and_join():
    imgs = frames(2, 0)
    eyes = layout.split_eyes(imgs)
    w = HW[1]
    np.testing.assert_array_equal(eyes["wrist_l_r"], imgs[:, 2, :, w:])  # left wrist pair, right eye
    np.testing.assert_array_equal(eyes["head_l"], imgs[:, 0, :, :w])
    np.testing.assert_array_equal(layout.join_eyes(eyes), imgs)


# ----------------------------------------------------------------------------- LeRobot v3.0


def test_lerobot_round_trip(exported, tmp_path):
    ds, lr = exported
    lerobot.import_(lr, tmp_path / "back", fps=FPS)
    back = datasets.load(tmp_path / "back")
    assert_same(ds, back, image_tol=(MEAN_ERR, MAX_ERR))
    assert back.manifest["config"]["ctrl_hz"] == FPS and back.manifest["keys"] == ds.manifest["keys"]


def test_lerobot_files_follow_v3(exported):
    ds, lr = exported
    n, e = len(ds.arrays["pose"]), len(ds.lengths)
    info = json.loads((lr / "meta/info.json").read_text())
    assert {"codebase_version", "robot_type", "total_episodes", "total_frames", "total_tasks", "chunks_size",
            "fps", "splits", "data_path", "video_path", "features"} <= set(info)
    assert (info["codebase_version"], info["fps"], info["total_episodes"], info["total_frames"]) == ("v3.0", FPS, e, n)
    assert info["splits"] == {"train": f"0:{e}"}
    f = info["features"]
    for key in ("observation.state", "action"):
        assert (f[key]["dtype"], f[key]["shape"], f[key]["names"][12]) == ("float32", [26], "grip_r")
    assert f["observation.environment_state"]["shape"] == [8] and f["observation.qpos"]["shape"] == [5]
    eyes = [k for k in f if f[k]["dtype"] == "video"]
    assert eyes == [f"observation.images.{eye}" for eye in layout.EYES]
    assert f[eyes[0]]["shape"] == [*HW, 3] and f[eyes[0]]["info"]["video.codec"] == "h264"
    assert all(f[k] == {"dtype": t, "shape": [1], "names": None, "fps": FPS} for k, t in lerobot.INDEX_FEATURES.items())

    table = pq.read_table(lr / info["data_path"].format(chunk_index=0, file_index=0))
    types = dict(zip(table.schema.names, table.schema.types))
    assert types["observation.state"] == pa.list_(pa.float32(), 26) and types["action"] == pa.list_(pa.float32(), 26)
    assert types["timestamp"] == pa.float32() and all(types[k] == pa.int64() for k in
                                                        ("frame_index", "episode_index", "index", "task_index"))
    np.testing.assert_array_equal(table["index"].to_numpy(), np.arange(n))

    eps = pq.read_table(lr / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    ends = np.cumsum(ds.lengths)
    for i, row in enumerate(eps):
        lo, hi = row["dataset_from_index"], row["dataset_to_index"]
        assert (row["episode_index"], lo, hi, row["length"]) == (i, ends[i] - ds.lengths[i], ends[i], ds.lengths[i])
        rows = table.slice(lo, hi - lo)
        assert set(rows["episode_index"].to_pylist()) == {i}
        np.testing.assert_array_equal(rows["frame_index"].to_numpy(), np.arange(hi - lo))
        np.testing.assert_allclose(rows["timestamp"].to_numpy(), np.arange(hi - lo) / FPS, atol=1e-6)
        for key in eyes:
            assert row[f"videos/{key}/from_timestamp"] * FPS == pytest.approx(lo)
            assert row[f"videos/{key}/to_timestamp"] * FPS == pytest.approx(hi)
        assert row["tasks"] == [lerobot.DEFAULT_TASK] and row["stats/action/count"] == [ds.lengths[i]]
    for key in eyes:
        assert mp4.count_frames(lr / info["video_path"].format(video_key=key, chunk_index=0, file_index=0)) == n

    tasks = pq.read_table(lr / "meta/tasks.parquet")
    assert tasks.column_names == ["task_index", "task"] and tasks["task"].to_pylist() == [lerobot.DEFAULT_TASK]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]

    stats = json.loads((lr / "meta/stats.json").read_text())
    pose = ds.arrays["pose"].astype(np.float64)
    for s, ref in {"mean": pose.mean(0), "std": pose.std(0), "min": pose.min(0), "max": pose.max(0)}.items():
        np.testing.assert_allclose(stats["observation.state"][s], ref, rtol=1e-6, atol=1e-9)
    head_r = ds.arrays["images"][:, 0, :, HW[1]:].reshape(-1, 3) / 255.0
    np.testing.assert_allclose(stats["observation.images.head_r"]["mean"], head_r.mean(0).reshape(3, 1, 1), rtol=1e-9)
    np.testing.assert_allclose(stats["observation.images.head_r"]["std"], head_r.std(0).reshape(3, 1, 1), rtol=1e-9)
    assert stats["observation.images.head_r"]["count"] == [n] and stats["index"]["max"] == [n - 1]


def edited(lr, tmp_path, edit):
    """A copy of the export with info.json changed by edit(info)."""
    copy = tmp_path / "edited"
    shutil.copytree(lr, copy)
    info = json.loads((copy / "meta/info.json").read_text())
    edit(info)
    (copy / "meta/info.json").write_text(json.dumps(info))
    return copy


def drop_head_r(info):
    del info["features"]["observation.images.head_r"]


@pytest.mark.parametrize("edit, kwargs, match", [
    (lambda i: i.update(fps=30), {}, "recorded at 30 fps, expected 20"),
    (lambda i: i["features"]["action"].update(shape=[14]), {}, r"action has shape \[0, 14\], expected \[T, 26\]"),
    (lambda i: i["features"].pop("action"), {}, r"features \['action'\] missing"),
    (drop_head_r, {}, r"cameras \['head_r'\] missing"),
    (drop_head_r, {"camera_map": {"head_r": "head_l"}, "fps": 50}, "recorded at 20 fps, expected 50"),
    (lambda i: i["features"]["observation.state"].update(names=[f"joint{k}" for k in range(26)]), {},
     "differ from eq. 6"),
    (lambda i: i.update(codebase_version="v2.1"), {}, "expected v3.x"),
    (lambda i: i["features"]["observation.images.head_l"].update(dtype="image"), {}, "are images in parquet"),
])
def test_lerobot_refusals(exported, tmp_path, edit, kwargs, match):
    src = edited(exported[1], tmp_path, edit)
    with pytest.raises(ValueError, match=match):
        lerobot.import_(src, tmp_path / "out", **({"fps": FPS} | kwargs))
    assert not (tmp_path / "out").exists()


def test_lerobot_timestamps_must_match_fps(exported, tmp_path):
    src = edited(exported[1], tmp_path, lambda i: None)
    path = src / "data/chunk-000/file-000.parquet"
    t = pq.read_table(path)
    t = t.set_column(t.schema.get_field_index("timestamp"), "timestamp", pc.multiply(t["timestamp"], 2.0))
    pq.write_table(t, path)  # every other frame dropped: 10 fps data labelled 20
    with pytest.raises(ValueError, match="timestamps are not frame_index / 20"):
        lerobot.import_(src, tmp_path / "out", fps=FPS)


def test_lerobot_state_only_and_camera_map(exported, tmp_path):
    ds, lr = exported
    lerobot.import_(lr, tmp_path / "s", fps=FPS, images=False)
    back = datasets.load(tmp_path / "s")
    assert "images" not in back.arrays
    np.testing.assert_array_equal(back.arrays["pose"], ds.arrays["pose"])
    swap = {"head_l": "head_r", "head_r": "head_l"}  # the head pair's eyes exchanged
    lerobot.import_(lr, tmp_path / "m", fps=FPS, camera_map=swap)
    back = datasets.load(tmp_path / "m")
    w = HW[1]
    err = np.abs(back.arrays["images"][:, 0, :, :w].astype(int) - ds.arrays["images"][:, 0, :, w:])
    assert err.mean() < MEAN_ERR


def test_lerobot_without_images(tmp_path):
    ds = make_dataset(tmp_path / "src", images=False, state_dim=1)
    info = lerobot.export(tmp_path / "src", tmp_path / "lr")
    assert info["video_path"] is None and not (tmp_path / "lr/videos").exists()
    table = pq.read_table(tmp_path / "lr/data/chunk-000/file-000.parquet")
    assert table.schema.field("observation.environment_state").type == pa.float32()  # shape [1]: a scalar
    lerobot.import_(tmp_path / "lr", tmp_path / "back", fps=FPS)
    assert_same(ds, datasets.load(tmp_path / "back"))
    assert oct((tmp_path / "back").stat().st_mode & 0o777) == oct((tmp_path / "src").stat().st_mode & 0o777)


# ----------------------------------------------------------------------------- ACT/ALOHA HDF5


@pytest.mark.parametrize("pad", [False, True])
def test_aloha_round_trip(tmp_path, pad):
    ds = make_dataset(tmp_path / "src")
    files = aloha.export(tmp_path / "src", tmp_path / "h5", pad=pad)
    with h5py.File(files[0]) as f:
        assert f.attrs["sim"] and f.attrs["fps"] == FPS and f.attrs["length"] == ds.lengths[0]
        t = ds.lengths.max() if pad else ds.lengths[0]
        assert f["observations/qpos"].shape == f["observations/qvel"].shape == f["action"].shape == (t, 26)
        assert sorted(f["observations/images"]) == sorted(layout.EYES)
        assert f["observations/images/head_l"].shape == (t, *HW, 3)
        np.testing.assert_allclose(f["observations/qvel"][2], (ds.arrays["pose"][2] - ds.arrays["pose"][1]) * FPS,
                                   rtol=1e-5, atol=1e-5)
    aloha.import_(tmp_path / "h5", tmp_path / "back", fps=FPS)
    assert_same(ds, datasets.load(tmp_path / "back"))


def act_episode(path, t=7, cams=("top", "angle", "cam_left_wrist", "cam_right_wrist", "extra_a", "extra_b"),
                dim=26, fps=None, seed=0):
    """One episode written as ACT's record_sim_episodes.py writes it (h5py, independently of aloha.py)."""
    rng = np.random.default_rng(seed)
    arrays = {"/observations/qpos": rng.normal(size=(t, dim)), "/observations/qvel": rng.normal(size=(t, dim)),
              "/action": rng.normal(size=(t, dim))}
    for cam in cams:
        arrays[f"/observations/images/{cam}"] = rng.integers(0, 256, (t, 6, 8, 3), dtype=np.uint8)
    with h5py.File(path, "w") as root:
        root.attrs["sim"] = True
        if fps is not None:
            root.attrs["fps"] = fps
        obs = root.create_group("observations")
        image = obs.create_group("images")
        for cam in cams:
            image.create_dataset(cam, (t, 6, 8, 3), dtype="uint8", chunks=(1, 6, 8, 3))
        obs.create_dataset("qpos", (t, dim), dtype="f4")  # h5py's default, as ACT got it
        obs.create_dataset("qvel", (t, dim), dtype="f4")
        root.create_dataset("action", (t, dim), dtype="f4")
        for name, x in arrays.items():
            root[name][...] = x
    return arrays


ACT_CAMS = dict(zip(layout.EYES, ("top", "angle", "cam_left_wrist", "cam_right_wrist", "extra_a", "extra_b")))


def test_act_layout_file_imports(tmp_path):
    (tmp_path / "act").mkdir()
    raw = [act_episode(tmp_path / "act" / f"episode_{i}.hdf5", t=7 + i, seed=i) for i in (0, 1, 2, 10)]
    aloha.import_(tmp_path / "act", tmp_path / "back", fps=FPS, source_fps=FPS, camera_map=ACT_CAMS)
    ds = datasets.load(tmp_path / "back")
    np.testing.assert_array_equal(ds.lengths, [7, 8, 9, 17])  # episode_10 after episode_2
    np.testing.assert_array_equal(ds.seeds, [0, 1, 2, 10])
    for e, arrays in enumerate(raw):
        s = slice(ds.starts[e], ds.starts[e] + ds.lengths[e])
        np.testing.assert_array_equal(ds.arrays["pose"][s], arrays["/observations/qpos"].astype(np.float32))
        np.testing.assert_array_equal(ds.arrays["action"][s], arrays["/action"].astype(np.float32))
        eyes = layout.split_eyes(ds.arrays["images"][s])
        for eye, cam in ACT_CAMS.items():
            np.testing.assert_array_equal(eyes[eye], arrays[f"/observations/images/{cam}"])
    assert ds.arrays["state"].shape == (len(ds.arrays["pose"]), 0) and "qpos" not in ds.arrays


@pytest.mark.parametrize("episode, kwargs, match", [
    ({"dim": 14}, {}, r"/observations/qpos has shape \[7, 14\], expected \[T, 26\]"),
    ({"cams": ("top", "angle", "cam_left_wrist", "cam_right_wrist", "extra_a")}, {}, "extra_b.*missing"),
    ({}, {"source_fps": None}, "no frame rate recorded"),
    ({}, {"source_fps": 50}, "recorded at 50 fps, expected 20"),
    ({"fps": 50}, {}, "recorded at 50 fps, expected 20"),
])
def test_aloha_refusals(tmp_path, episode, kwargs, match):
    (tmp_path / "act").mkdir()
    act_episode(tmp_path / "act" / "episode_0.hdf5", **episode)
    with pytest.raises(ValueError, match=match):
        aloha.import_(tmp_path / "act", tmp_path / "out", **({"fps": FPS, "source_fps": FPS,
                                                             "camera_map": ACT_CAMS} | kwargs))
    assert not (tmp_path / "out").exists()


# ----------------------------------------------------------------------------- atomic outputs


def test_failed_export_or_import_leaves_nothing(tmp_path, monkeypatch):
    make_dataset(tmp_path / "src", images=True)
    calls = []

    def fail_on_second(self, x):
        calls.append(1)
        if len(calls) == 2:
            raise RuntimeError("injected")
        return real_write(self, x)

    real_write = mp4.Writer.write
    monkeypatch.setattr(mp4.Writer, "write", fail_on_second)
    with pytest.raises(RuntimeError, match="injected"):
        lerobot.export(tmp_path / "src", tmp_path / "lr")
    monkeypatch.setattr(aloha, "write_episode", lambda *a: (_ for _ in ()).throw(RuntimeError("injected")))
    with pytest.raises(RuntimeError, match="injected"):
        aloha.export(tmp_path / "src", tmp_path / "h5")
    monkeypatch.undo()
    aloha.export(tmp_path / "src", tmp_path / "h5")
    (tmp_path / "h5" / "episode_1.hdf5").write_bytes(b"not hdf5")  # a corrupt episode mid-import
    with pytest.raises(OSError):
        aloha.import_(tmp_path / "h5", tmp_path / "back", fps=FPS)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["h5", "src"]  # no partial folders either
    with pytest.raises(FileExistsError, match="will not write over"):
        aloha.export(tmp_path / "src", tmp_path / "h5")


def test_fps_must_be_known(tmp_path):
    make_dataset(tmp_path / "src", images=False, config={})
    with pytest.raises(ValueError, match="records no ctrl_hz"):
        aloha.export(tmp_path / "src", tmp_path / "h5")
    aloha.export(tmp_path / "src", tmp_path / "h5", fps=FPS)
    with pytest.raises(ValueError, match="camera map names"):
        layout.resolve_cameras(layout.EYES, {"nose": "x"}, "here")
    with pytest.raises(ValueError, match="expected EYE=NAME"):
        layout.parse_camera_map(["head_l"])

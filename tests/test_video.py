"""ptejax.studies.video on CPU: frame layout, and short expert and policy videos written, readable and atomic."""
import cv2
import numpy as np
import pytest

from ptejax.util import checkpoint
from ptejax.data import datasets
from ptejax.studies import video

VCFG = video.VideoConfig(res=(24, 32), chunk=4, tail_s=0.0)  # tiny frames, two chunks for 6 steps
STEPS = 6


def read_video(path) -> tuple[int, tuple[int, int]]:
    """(frames decoded, (width, height)) of an MP4, by cv2.VideoCapture."""
    cap = cv2.VideoCapture(str(path))
    assert cap.isOpened(), path
    n, size = 0, None
    while True:
        ok, frame = cap.read()
        if not ok:
            break
        n, size = n + 1, (frame.shape[1], frame.shape[0])
    cap.release()
    return n, size


def check_written(w: video.Written, out, frames: int):
    """The file is complete, has `frames` frames of the reported size, and no temp file was left."""
    assert w.path == out and w.frames == frames
    assert read_video(out) == (frames, w.size)
    assert sorted(p.name for p in out.parent.iterdir()) == [out.name]


def test_tile_and_compose_shapes(single_sys):
    h, w = 6, 8
    pairs = np.arange(3 * h * 2 * w * 3, dtype=np.uint8).reshape(3, h, 2 * w, 3)
    overview = np.full((h, 2 * w, 3), 7, np.uint8)
    tiled = video.tile(pairs, overview)
    assert tiled.shape == (2 * h, 4 * w, 3)
    np.testing.assert_array_equal(tiled[:h, :2 * w], overview)  # overview top left
    np.testing.assert_array_equal(tiled[:h, 2 * w:], pairs[0])  # head top right
    np.testing.assert_array_equal(tiled[h:, :2 * w], pairs[2])  # left wrist bottom left
    np.testing.assert_array_equal(tiled[h:, 2 * w:], pairs[1])  # right wrist bottom right
    status = {"t": 3, "sorted": np.array([True]), "wrong": np.array([False]), "dropped": np.array([False]),
              "success": True, "done": True, "failure": 0, "success_time": 0.15,
              "placed": False, "placed_time": float("inf")}
    frame = video.compose(single_sys, "single | basic | PTE f=10", pairs, overview, status)
    bar = int(40 * 0.35) + 12  # status bar height at the smallest text scale
    assert frame.shape == (2 * h + bar, 4 * w, 3) and frame.dtype == np.uint8
    text, colour = video.status_line(single_sys, "single | basic | PTE f=10", status)
    assert "PTE f=10" in text and "SUCCESS at 0.15 s, not placed yet" in text and colour == (90, 220, 90)
    text, _ = video.status_line(single_sys, "", status | {"placed": True, "placed_time": 0.4})
    assert text.endswith("SUCCESS at 0.15 s, placed at 0.40 s")


def test_bad_settings_raise():
    with pytest.raises(ValueError, match="even"):
        video.VideoConfig(res=(25, 32))
    with pytest.raises(ValueError, match="allowed"):
        video.condition_index("dark")
    assert video.condition_index("all", 6) == 2 and video.condition_index("lights_off") == 2


@pytest.mark.slow
@pytest.mark.e2e
def test_expert_video(single_sys, tmp_path):
    out = tmp_path / "expert.mp4"
    w = video.expert_video(single_sys, out, condition=0, seed=0, vcfg=VCFG, max_seconds=STEPS * single_sys.cfg.ctrl_dt,
                           log=None)
    check_written(w, out, STEPS + 1)  # the reset state + one frame per step
    assert int(w.status["t"]) == STEPS


@pytest.fixture(scope="module")
def tiny_policy_folder(tmp_path_factory, tiny_policy):
    """The random tiny state-only policy saved as a policy folder policy.load reads."""
    params, cfg, norm = tiny_policy
    folder = tmp_path_factory.mktemp("policy")
    checkpoint.save(folder / "ckpt.npz", {"params": params},
                    {"config": {"model": cfg.to_dict()}, "norm": datasets.norm_to_json(norm)})
    return folder, cfg


@pytest.mark.slow
@pytest.mark.e2e
def test_policy_video(single_sys, tiny_policy_folder, tmp_path):
    folder, cfg = tiny_policy_folder
    out = tmp_path / "videos" / "episode_f10.mp4"
    w = video.policy_video(folder, "single", "all", 10, 0.05, 0, out, VCFG, max_steps=STEPS, log=None)
    check_written(w, out, STEPS + 1)
    assert int(w.status["t"]) == STEPS
    # another f (as sweep_f writes one video per f) reuses the compiled chunk: f is traced, not static
    compiled = video.run_chunk._cache_size()
    video.policy_video(folder, "single", "basic", 0, 0.05, 1, tmp_path / "videos" / "f0.mp4", VCFG,
                       max_steps=STEPS, log=None)
    assert video.run_chunk._cache_size() == compiled
    with pytest.raises(ValueError, match=r"f values \[25\] are outside the allowed range \[0, 25\)"):
        video.policy_video(folder, "single", "basic", 25, 0.05, 0, tmp_path / "bad.mp4", VCFG, max_steps=1)
    assert not (tmp_path / "bad.mp4").exists()

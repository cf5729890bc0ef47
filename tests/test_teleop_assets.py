"""The shipped policies of the teleoperator-like demonstrator: what they read, and what they learned from."""
import json
from pathlib import Path

import jax
import numpy as np
import pytest

from ptejax.util import checkpoint, keys
from ptejax.policies import act, saved
from ptejax.closedloop import evaluate

ROOT = Path(__file__).resolve().parent.parent
SPEEDS = ROOT / "results" / "slack" / "h100_dwells_equal_time_2026-12-24" / "equal_time_single.json"


def trained_on(meta: dict) -> dict:
    """The merged dataset's part the policy sampled: its episode range is the part's."""
    data = meta["data"]
    part = [p for p in data["config"]["merged"] if p["episodes"] == data["episodes"]]
    assert len(part) == 1, f"{data['episodes']} is not one part of the merged dataset"
    return part[0]["config"]["collector"]["expert"]


@pytest.mark.parametrize("name", ["policy_teleop_state", "policy_camera_teleop"])
def test_learned_from_the_default_demonstrator_at_the_equal_time_speed(name):
    meta = checkpoint.read(saved.resolve(ROOT / "assets" / name))[1]
    exp = trained_on(meta)
    row = [r for r in json.loads(SPEEDS.read_text())["dwells"] if r["dwell_s"] == 0.35]
    assert (exp["grasp_dwell"], exp["release_dwell"], exp["dwell_sigma"]) == (0.35, 0.35, 0.35)
    assert exp["speed"] == pytest.approx(row[0]["speed"], abs=1e-5) == pytest.approx(0.195, abs=1e-3)
    records = evaluate.training_resets(meta)
    assert {(r["purpose"], r["seed"]) for r in records if r["purpose"] != keys.UNKNOWN} == {("demo", 4)}
    for seed in (0, 1):  # the seeds of its Table 1
        evaluate.check_policy(ROOT / "assets" / name, seed, warn=lambda s: None)


def test_camera_policy_reads_images_and_pose_only():
    params, cfg, norm = saved.load(ROOT / "assets" / "policy_camera_teleop")
    assert cfg.state_from_images and cfg.image_hw == (48, 64)
    state_params, state_cfg, _ = saved.load(ROOT / "assets" / "policy_teleop_state")
    assert state_cfg.use_state and not state_cfg.use_images and not state_cfg.state_from_images
    for part in ("encoder", "decoder", "head", "queries"):  # the composition keeps the state policy's transformer
        pairs = zip(jax.tree.leaves(params[part]), jax.tree.leaves(state_params[part]))
        assert all(np.array_equal(np.asarray(x), np.asarray(y)) for x, y in pairs), part
    assert "estimator" in params and "estimator" not in state_params
    assert act.count_params(state_params) > 5e5


def test_end_to_end_policy_reads_its_own_pixels():
    """assets/policy_e2e: ACT on pose + images, no state input, no estimator, from the default demonstrator."""
    path = ROOT / "assets" / "policy_e2e"
    params, cfg, norm = saved.load(path)
    assert cfg.use_images and cfg.reads_images and not cfg.use_state and not cfg.state_from_images
    assert cfg.image_hw == (48, 64) and "estimator" not in params and "state_proj" not in params
    assert "backbone" in params and "img_proj" in params
    meta = checkpoint.read(saved.resolve(path))[1]
    exp = meta["data"]["config"]["collector"]["expert"]
    assert (exp["grasp_dwell"], exp["release_dwell"], exp["speed"]) == (0.35, 0.35, 0.195)
    assert meta["data"]["config"]["collector"]["render_state"]  # images rendered in the train step
    records = evaluate.training_resets(meta)
    assert {(r["purpose"], r["seed"]) for r in records if r["purpose"] != keys.UNKNOWN} == {("demo", 5)}
    for seed in (0, 1):  # the seeds of its table
        evaluate.check_policy(path, seed, warn=lambda s: None)

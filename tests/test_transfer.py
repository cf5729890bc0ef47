"""An image policy started from a state policy (saved.transfer) and from a state estimator's backbone.

What an end-to-end image ACT takes from in-domain training before it sees a demonstration: the state
policy's transformer, queries, head and CVAE (the leaves of the same path and shape), the rows of `pos` for
the tokens both models share, and the estimator's image backbone. No MJX: seconds on the CPU.
"""
import dataclasses

import jax
import numpy as np
import pytest

from ptejax.data import datasets
from ptejax.policies import act, estimator, probe, saved
from ptejax.training import train
from ptejax.util import checkpoint

S = 8


def save_policy(folder, cfg, key):
    """A random policy of `cfg` saved as a folder saved.load reads; returns its params and norm."""
    params = act.init(key, cfg)
    norm = {k: {"mean": np.full(d, 0.5, np.float32), "std": np.full(d, 2.0, np.float32)}
            for k, d in (("pose", 26), ("state", S), ("action", 26))}
    checkpoint.save(folder / "ckpt.npz", {"params": params},
                    {"config": {"model": cfg.to_dict()}, "norm": datasets.norm_to_json(norm)})
    return params, norm


@pytest.fixture(scope="module")
def state_policy(tmp_path_factory):
    folder = tmp_path_factory.mktemp("state_policy")
    cfg = act.preset("tiny", use_images=False, state_dim=S)
    params, norm = save_policy(folder, cfg, jax.random.PRNGKey(3))
    return folder, params, norm


def image_cfg():
    return act.preset("tiny", use_images=True, use_state=False, state_dim=S, aux_state_weight=1.0)


def test_transfer_takes_the_transformer_and_leaves_the_image_path_fresh(state_policy):
    folder, src, src_norm = state_policy
    cfg = image_cfg()
    fresh = act.init(jax.random.PRNGKey(0), cfg)
    got, norm, taken = saved.transfer(folder, cfg, fresh)
    for part in ("encoder", "decoder", "cvae", "queries", "head", "pose_proj", "latent_proj"):
        for a, b in zip(jax.tree.leaves(got[part]), jax.tree.leaves(src[part])):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    for part in ("backbone", "img_proj", "aux_state_head"):  # the state policy has none: fresh
        for a, b in zip(jax.tree.leaves(got[part]), jax.tree.leaves(fresh[part])):
            np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    shared = 1 + cfg.n_obs  # latent, poses; the state policy's state rows are not image rows
    np.testing.assert_array_equal(np.asarray(got["pos"][:shared]), np.asarray(src["pos"][:shared]))
    np.testing.assert_array_equal(np.asarray(got["pos"][shared:]), np.asarray(fresh["pos"][shared:]))
    assert "state_proj" not in got and f"pos[:{shared}]" in taken and any(t.startswith("encoder/") for t in taken)
    assert set(norm) == {"pose", "action"}
    np.testing.assert_allclose(np.asarray(norm["action"]["std"]), 2.0)


def test_transfer_refuses_another_width(state_policy):
    folder, _, _ = state_policy
    cfg = act.preset("tiny", use_images=True, use_state=False, state_dim=S, d_model=48)
    with pytest.raises(checkpoint.CheckpointError, match="d_model"):
        saved.transfer(folder, cfg, act.init(jax.random.PRNGKey(0), cfg))


def test_start_params_takes_transformer_and_estimator_backbone(state_policy, tmp_path):
    """train.start_params with both: the backbone is the estimator's, the rest the state policy's, norm merged."""
    folder, src, _ = state_policy
    cfg = image_cfg()
    est = estimator.init(jax.random.PRNGKey(7), cfg)
    estimator.save(tmp_path / "est.npz", est, cfg, {"mean": np.zeros(S), "std": np.ones(S)}, half=True)
    ds_norm = {k: {"mean": np.zeros(d, np.float32), "std": np.ones(d, np.float32)}
               for k, d in (("pose", 26), ("state", S), ("action", 26))}

    @dataclasses.dataclass
    class Box:  # start_params reads and replaces .norm alone
        norm: dict

    params, ds = train.start_params(jax.random.PRNGKey(0), cfg, Box(ds_norm), init_backbone=tmp_path / "est.npz",
                                    init_transformer=folder, log=lambda *_: None)
    for a, b in zip(jax.tree.leaves(params["backbone"]), jax.tree.leaves(est["backbone"])):
        np.testing.assert_allclose(np.asarray(a), np.asarray(b).astype(np.float16).astype(np.float32))
    for a, b in zip(jax.tree.leaves(params["encoder"]), jax.tree.leaves(src["encoder"])):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(np.asarray(ds.norm["pose"]["mean"]), 0.5)  # the state policy's scale
    np.testing.assert_allclose(np.asarray(ds.norm["state"]["mean"]), 0.0)  # the data's (the aux head's target)
    other = act.preset("tiny", use_images=True, use_state=False, state_dim=S, image_hw=(24, 24))
    with pytest.raises(checkpoint.CheckpointError, match="image_hw"):
        probe.backbone_params(tmp_path / "est.npz", other)


def test_two_starts_of_the_params_are_refused(state_policy):
    folder, _, _ = state_policy
    with pytest.raises(ValueError, match="one start of the params"):
        train.start_params(jax.random.PRNGKey(0), image_cfg(), None, init_from=folder, init_transformer=folder)

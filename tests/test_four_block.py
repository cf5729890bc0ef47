"""ptejax.studies.four_block's table on constructed episode records (no simulation), and its CSV round trip."""
import numpy as np
import pytest

from ptejax.sim import metrics
from ptejax.studies import four_block


def _out() -> dict:
    """Eight episodes: f = 0 (two successes at 40 and 50 s, a colour error, a stall), f = 19 (one at 20 s, three drops)."""
    cls = ["success", "success", "colour_error", "covariate_shift", "success"] + ["dropped_while_grasping"] * 3
    n = len(cls)
    ok = np.array([c == "success" for c in cls])
    return {"f": np.array([0, 0, 0, 0, 19, 19, 19, 19]), "episode": np.array([0, 1, 2, 3] * 2),
            "condition": np.array([0, 1, 2, 3] * 2), "success": ok,
            "success_time": np.where(ok, [40.0, 50.0, 0, 0, 20.0, 0, 0, 0], np.inf),
            "class": np.array([metrics.CLASSES.index(c) for c in cls]),
            "stalled": np.array([c == "covariate_shift" for c in cls]), "conflict": np.zeros(n, bool),
            "grasp_drop": np.array([c == "dropped_while_grasping" for c in cls]), "off_table": np.zeros(n, bool),
            "n_sorted": np.array([4, 4, 3, 0, 4, 1, 0, 0]), "n_lifted": np.array([4, 4, 4, 1, 4, 2, 1, 1]),
            "n_wrong": np.array([0, 0, 1, 0, 0, 0, 0, 0]),
            "placed": np.array([True, False, False, False, True, False, False, False]),  # episode 1: knocked in
            "placed_time": np.array([41.0, np.inf, np.inf, np.inf, 21.0, np.inf, np.inf, np.inf])}


def test_table_counts_outcomes_time_and_progress():
    rows = four_block.table(_out(), [0, 19])
    r0, r19 = rows
    assert r0["episodes"] == 4 and r0["success"] == 0.5 and r0["colour_error"] == 0.25
    assert r0["covariate_shift"] == 0.25 and r0["dropped_while_grasping"] == 0.0
    assert r0["time_mean_s"] == 45.0 and r0["time_std_s"] == 5.0  # successful episodes only
    assert r19["success"] == 0.25 and r19["dropped_while_grasping"] == 0.75 and r19["grasp_drop"] == 3
    assert r19["speedup"] == 45.0 / 20.0 and r0["speedup"] == 1.0
    assert r0["sorted_mean"] == 11 / 4 and r19["sorted_mean"] == 5 / 4
    assert r0["any_sorted"] == 0.75 and r19["two_sorted"] == 0.25
    lo, hi = r0["success_lo"], r0["success_hi"]
    assert 0.0 < lo < 0.5 < hi < 1.0  # Wilson interval around 2 / 4
    assert r0["placed"] == 0.25 and r19["placed"] == 0.25 and 0.0 < r0["placed_lo"] < 0.25 < r0["placed_hi"]
    old = {k: v for k, v in _out().items() if not k.startswith("placed")}  # a run recorded before `placed`
    assert "placed" not in four_block.table(old, [0, 19])[0]


def test_saved_episodes_rebuild_the_same_table(tmp_path):
    out = _out()
    rows = four_block.table(out, [0, 19])
    four_block.write(tmp_path, {"note": "constructed"}, rows, None, out, None, dt=0.05)
    back, demo = four_block.read_episodes(tmp_path / "episodes.csv")
    assert demo is None
    for k in ("f", "class", "success", "n_sorted"):
        np.testing.assert_array_equal(back[k], out[k])
    redo = four_block.retable(tmp_path, tmp_path / "again")
    assert [r["success"] for r in redo] == [r["success"] for r in rows]
    assert [r["sorted_mean"] for r in redo] == [r["sorted_mean"] for r in rows]
    assert [r["placed"] for r in redo] == [r["placed"] for r in rows]
    assert (tmp_path / "again" / "table.csv").exists() and (tmp_path / "again" / "four_block.png").exists()


def test_an_empty_record_is_refused(tmp_path):
    (tmp_path / "episodes.csv").write_text("f,episode,class\n")
    with pytest.raises(ValueError, match="no episodes"):
        four_block.read_episodes(tmp_path / "episodes.csv")


@pytest.mark.slow
def test_run_policy_lanes_carry_their_requested_f():
    """A tiny random policy's lanes on four blocks: one row per requested f, paired episodes and conditions."""
    import jax
    import jax.numpy as jnp
    from ptejax.sim import env
    from ptejax.policies import act
    cfg = act.preset("tiny", use_images=False, state_dim=env.EnvConfig(task="four").state_dim)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in
            (("pose", 26), ("state", cfg.state_dim), ("action", 26))}
    loaded = act.init(jax.random.PRNGKey(0), cfg), cfg, norm
    out, _, sys_ = four_block.run_policy(loaded, [0, 3], 3, 0.05, 0, 4, metrics.MetricsConfig(), seconds=0.2)
    assert out["f"].tolist() == [0, 0, 0, 3, 3, 3] and out["episode"].tolist() == [0, 1, 2] * 2
    assert out["condition"].tolist() == [0, 1, 2] * 2 and sys_.cfg.max_steps == 4
    rows = four_block.table(out, [0, 3])
    assert [r["episodes"] for r in rows] == [3, 3] and all(r["success"] == 0.0 for r in rows)

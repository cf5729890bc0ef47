"""ptejax.studies.grasp_trace's per-episode summary on a constructed trace."""
import numpy as np

from ptejax.studies import grasp_trace as trace_grasp


def _trace(close_at: int, lift: bool, T: int = 20) -> dict:
    t = np.arange(T, dtype=float)
    tcp = np.stack([np.zeros(T), np.zeros(T), 0.1 - 0.005 * t], axis=1)  # descends 5 mm a step
    return {"grip_cmd": (t >= close_at).astype(float), "grip": (t >= close_at + 1) * 0.8,
            "tcp_z": tcp[:, 2] - trace_grasp.Z_GRASP, "target_z": tcp[:, 2] - 0.01 - trace_grasp.Z_GRASP,
            "tcp_xy_dist": np.full(T, 0.002), "block_z": 0.0125 + (0.05 * (t > close_at + 3) if lift else 0 * t),
            "success": t > 15 if lift else t < 0, "tcp": tcp}


def test_summary_reads_the_close_moment_and_the_lift():
    r = trace_grasp.summarise(_trace(close_at=6, lift=True), dt=0.05)
    assert r["close_cmd_t_s"] == 7 * 0.05
    np.testing.assert_allclose(r["tcp_height_at_close_cmd_m"], 0.1 - 0.03 - trace_grasp.Z_GRASP)
    np.testing.assert_allclose(r["target_height_at_close_cmd_m"], 0.1 - 0.04 - trace_grasp.Z_GRASP)
    np.testing.assert_allclose(r["peak_tcp_speed_before_close_m_s"], 0.005 / 0.05)
    assert r["block_lifted"] and r["success"]


def test_summary_of_an_episode_that_never_closes():
    rec = _trace(close_at=99, lift=False)
    r = trace_grasp.summarise(rec, dt=0.05)
    assert r["close_cmd_t_s"] is None and r["tcp_height_at_close_cmd_m"] is None
    assert not r["block_lifted"] and not r["success"]

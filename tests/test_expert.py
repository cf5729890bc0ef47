"""The demonstrator's plan: timing parameters do what they say."""
import dataclasses

import jax
import numpy as np

from ptejax import env, expert


def test_grasp_pause_delays_the_close_by_exactly_the_pause(single_sys):
    state = env.reset(single_sys, jax.random.PRNGKey(0))
    key = jax.random.PRNGKey(1)
    base = expert.ExpertConfig()
    p0 = expert.plan(single_sys, state, key, base)
    p1 = expert.plan(single_sys, state, key, dataclasses.replace(base, grasp_pause=0.5))
    grip = np.asarray(p0.goals[1:, :, 4]).max(axis=1)  # (S,) grip goal of each segment
    close = int(np.argmax(grip > 0.5))  # the segment that closes the fingers on the block
    t0, t1 = np.asarray(p0.t_end), np.asarray(p1.t_end)
    np.testing.assert_allclose(t1[:close - 1], t0[:close - 1], atol=1e-5)  # the approach is unchanged
    np.testing.assert_allclose(t1[close - 1:] - t0[close - 1:], 0.5, atol=1e-5)  # then all later by 0.5 s
    np.testing.assert_array_equal(np.asarray(p1.goals), np.asarray(p0.goals))  # same waypoints


def test_eval_expert_merge_pools_like_the_concatenated_episodes(tmp_path):
    import importlib.util
    import json
    from pathlib import Path
    spec = importlib.util.spec_from_file_location("eval_expert", Path(__file__).parents[1] / "experiments/eval_expert.py")
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    rng = np.random.default_rng(0)
    runs = [rng.normal(34, 7, size=n) for n in (30, 50)]  # success times of two runs
    paths = []
    for i, t in enumerate(runs):
        cond = {"episodes": 32 if i == 0 else 64, "success": len(t) / (32 if i == 0 else 64),
                "mean_time_s": float(t.mean()), "failures": {"dropped": 1 + i, "wrong_box": 0, "timeout": 1}}
        res = {"task": "four", "episodes": cond["episodes"], "success": cond["success"], "mean_time_s": cond["mean_time_s"],
               "std_time_s": float(t.std()), "bad_action": 0, "wall_s_incl_compile": 1.0, "device": "cpu",
               "conditions": {"basic": cond}}
        paths.append(tmp_path / f"r{i}.json")
        paths[-1].write_text(json.dumps({"results": [res]}))
    (r,) = mod.merge(paths)
    both = np.concatenate(runs)
    assert r["episodes"] == 96 and r["successes"] == 80 and r["failures"] == {"dropped": 3, "wrong_box": 0, "timeout": 2}
    np.testing.assert_allclose([r["mean_time_s"], r["std_time_s"]], [both.mean(), both.std()], rtol=1e-9)
    assert r["conditions"]["basic"]["successes"] == 80

"""ptejax.closedloop.sweep's lane layout and Table 1 rows on constructed outcomes, and strict JSON results."""
import json

import numpy as np
import pytest

from ptejax.util import io
from ptejax.sim import env
from ptejax.closedloop import sweep


def test_layout_is_variant_then_f_then_episode_and_padded():
    lay = sweep.layout(["pte", "grip_now"], [0, 10], 3, n_devices=4)
    assert lay["n"] == 12 and len(lay["f"]) == 12  # 12 lanes split over 4 devices: no pad
    assert lay["variant"].tolist() == [0] * 6 + [1] * 6
    assert lay["f"].tolist() == [0, 0, 0, 10, 10, 10] * 2 and lay["episode"].tolist() == [0, 1, 2] * 4
    lanes = sweep.lanes(lay, 0.05)
    assert np.asarray(lanes.f)[:6].tolist() == [[f, f] for f in [0, 0, 0, 10, 10, 10]]
    assert np.asarray(lanes.f)[6:].tolist() == [[f, 0] for f in [0, 0, 0, 10, 10, 10]]  # grip_now
    padded = sweep.layout(["pte"], [5], 3, n_devices=4)
    assert padded["n"] == 3 and len(padded["f"]) == 4 and padded["f"][-1] == 5
    with pytest.raises(ValueError, match="variant 'fast'"):
        sweep.layout(["fast"], [0], 2)
    assert sweep.conditions(np.arange(6), "all").tolist() == [0, 1, 2, 3, 0, 1]
    with pytest.raises(ValueError, match="condition 'dark'"):
        sweep.conditions(np.arange(2), "dark")


def _out():
    """Two f values, four episodes each: f = 0 succeeds 3 times (7, 8, 9 s), f = 10 once (4 s)."""
    success = np.array([1, 1, 1, 0, 1, 0, 0, 0], bool)
    return {"f": np.array([0] * 4 + [10] * 4), "variant": np.zeros(8, int), "success": success,
            "placed": np.array([1, 1, 0, 0, 0, 0, 0, 0], bool),
            "success_time": np.where(success, [7.0, 8.0, 9.0, 0, 4.0, 0, 0, 0], np.inf),
            "failure": np.array([0, 0, 0, 3, 0, 1, 3, 3]), "bad_action": np.zeros(8, bool),
            "ensemble_ok": np.ones(8, bool), "episode": np.tile(np.arange(4), 2), "condition": np.zeros(8, int)}


def test_table_times_are_over_successes_and_failures_are_named():
    r0, r10 = sweep.table(_out(), [0, 10])
    assert r0["time_mean_s"] == pytest.approx(8.0) and r0["time_std_s"] == pytest.approx(np.std([7, 8, 9]))
    assert r0["success"] == 0.75 and r0["placed"] == 0.5 and r10["success"] == 0.25
    assert r0["success_lo"] < 0.75 < r0["success_hi"]
    assert r10["speedup"] == pytest.approx(2.0) and r0["speedup"] == pytest.approx(1.0)
    assert r0["fail_timeout"] == 1 and r10["fail_dropped"] == 1 and r10["fail_timeout"] == 2
    out = _out()
    out["success"][:] = False
    none = sweep.table(out, [0, 10])
    assert none[0]["time_mean_s"] is None and none[0]["speedup"] is None  # not NaN
    assert sweep.fmt(none[0]["time_mean_s"], ".2f") == "-"


def test_episode_rows_name_failures_and_flags():
    rows = sweep.episode_rows(_out())
    assert rows[3]["failure"] == "timeout" and rows[5]["failure"] == env.FAILURES[1]
    assert rows[3]["time_s"] is None and rows[0]["time_s"] == 7.0 and rows[0]["ensemble_ok"] is True


def test_results_json_is_strict(tmp_path):
    path = io.write_json(tmp_path / "r.json", {"a": float("nan"), "b": [np.float32("inf"), 1.5], "c": {"d": np.nan}})
    text = path.read_text()
    assert "NaN" not in text and "Infinity" not in text
    assert json.loads(text, parse_constant=lambda c: pytest.fail(f"non-standard token {c}")) == \
        {"a": None, "b": [None, 1.5], "c": {"d": None}}


def test_bad_settings_are_refused():
    with pytest.raises(ValueError, match="m = nan: the ensemble weight slope must be a finite number"):
        sweep.validate([0], float("nan"), 10, 25)
    with pytest.raises(ValueError, match="m = inf"):
        sweep.validate([0], float("inf"), 10, 25)
    with pytest.raises(ValueError, match=r"f = \[25\]: allowed integers in \[0, 25\)"):
        sweep.validate([0, 25], 0.05, 10, 25)
    with pytest.raises(ValueError, match="episodes = 0"):
        sweep.validate([0], 0.05, 0, 25)
    sweep.validate([0, 24], 0.05, 1, 25)


@pytest.mark.slow
def test_sweep_command_refuses_bad_flags_in_one_line():
    import subprocess
    import sys
    from pathlib import Path
    root = Path(__file__).resolve().parent.parent
    for flags, want in ((["--m", "nan"], "argument --m: invalid float value: 'nan'"), (["--f", "25"], "f = [25]"), (["--policy", "/nope"], "/nope")):
        res = subprocess.run([sys.executable, str(root / "experiments" / "sweep_f.py"), *flags], capture_output=True,
                             text=True, timeout=300, cwd=root)
        last = [l for l in res.stderr.splitlines() if "error" in l]
        assert res.returncode == 2 and last and want in last[-1] and "Traceback" not in res.stderr, res.stderr[-500:]

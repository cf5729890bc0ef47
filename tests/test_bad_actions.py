"""A policy whose actions turn non-finite fails the run: counted per row, named in one line, exit status 3."""
import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ptejax.util import checkpoint
from ptejax.policies import saved
from ptejax.closedloop import sweep
from ptejax.studies import four_block

ROOT = Path(__file__).resolve().parent.parent
SHIPPED = ROOT / "assets" / "policy"  # the state-only policy


def broken_policy(tmp_path, leaf: str, value: float) -> Path:
    """assets/policy with every entry of one leaf set to value, written by the package's own checkpoint.save."""
    flat, meta = checkpoint.read(saved.resolve(SHIPPED))
    flat[leaf] = np.full_like(flat[leaf], value)
    path = tmp_path / leaf.replace("/", "_") / "ckpt.npz"
    checkpoint.save(path, saved.unflatten_paths(flat), {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS})
    return path.parent


def sweep_f(policy, *extra, out):
    """The smallest sweep: one f, 2 episodes, the state policy, no videos."""
    return subprocess.run([sys.executable, str(ROOT / "experiments" / "sweep_f.py"), "--policy", str(policy),
                           "--f", "0", "--episodes", "2", "--videos", "0", "--out", str(out), *extra],
                          cwd=ROOT, capture_output=True, text=True, timeout=1200)


def records(bad: list[bool], f: list[int]) -> dict:
    """Per-lane records of a sweep as sweep.table reads them (nothing succeeds)."""
    n = len(bad)
    return {"f": np.array(f), "variant": np.zeros(n, int), "success": np.zeros(n, bool),
            "success_time": np.full(n, np.inf), "failure": np.zeros(n, int), "bad_action": np.array(bad),
            "ensemble_ok": np.ones(n, bool)}


def test_sweep_rows_count_the_lanes_with_non_finite_actions():
    out = records([False, True, True, True, False, False], [0, 0, 0, 10, 10, 10])
    rows = sweep.table(out, [0, 10])
    assert [r["bad_action"] for r in rows] == [2, 1]
    assert sweep.bad_action_lanes(out) == 3 and sweep.bad_action_lanes(out, out["f"] == 10) == 1
    assert sweep.bad_action_error(rows) == (
        "3 lane(s) emitted non-finite actions (pte f=0: 2 of 3, pte f=10: 1 of 3): the policy failed there, "
        "so these rows are no result (--allow-bad-actions to carry on)")
    assert sweep.bad_action_error(sweep.table(records([False] * 4, [0, 0, 5, 5]), [0, 5])) is None


def test_the_exit_status_follows_the_flag(capsys):
    """sweep.bad_action_exit, what sweep_f.py and four_block.py exit with: 3 and an error line, or with the
    flag a warning and 0; a clean run prints nothing."""
    rows = sweep.table(records([True, False], [0, 0]), [0])
    assert sweep.bad_action_exit(rows, False, "sweep_f.py") == 3
    assert capsys.readouterr().err.startswith("sweep_f.py: error: 1 lane(s) emitted non-finite actions (pte f=0: 1 of 2)")
    assert sweep.bad_action_exit(rows, True, "four_block.py") == 0
    assert capsys.readouterr().err.startswith("four_block.py: warning: 1 lane(s) emitted non-finite actions")
    assert sweep.bad_action_exit(sweep.table(records([False] * 2, [0, 0]), [0]), False, "sweep_f.py") == 0
    assert capsys.readouterr().err == ""


def test_four_block_rows_count_the_lanes_with_non_finite_actions(tmp_path):
    from test_four_block import _out  # the constructed four-block records
    out = _out() | {"bad_action": np.array([False, False, False, False, True, False, True, False])}
    rows = four_block.table(out, [0, 19])
    assert [r["bad_action"] for r in rows] == [0, 2]
    assert sweep.bad_action_error(rows).startswith("2 lane(s) emitted non-finite actions (f=19: 2 of 4)")
    assert "bad_action" not in four_block.table(_out(), [0, 19])[0]  # a run recorded before the flag
    four_block.write(tmp_path, {}, rows, None, out, None, 0.05)  # the flag survives the CSV round trip
    again, _ = four_block.read_episodes(tmp_path / "episodes.csv")
    np.testing.assert_array_equal(again["bad_action"], out["bad_action"])


@pytest.mark.slow
def test_huge_weights_fail_the_sweep_unless_allowed(tmp_path):
    """Finite weights (3e38, which the loader accepts) whose products overflow: exit 3 naming the lanes and f
    (the --allow-bad-actions path, the same line as a warning and exit 0: test_the_exit_status_follows_the_flag)."""
    policy = broken_policy(tmp_path, "params/head/w", 3e38)
    r = sweep_f(policy, out=tmp_path / "run")
    assert r.returncode == 3, r.stderr[-3000:]
    assert r.stderr.strip().splitlines()[-1] == (
        "sweep_f.py: error: 2 lane(s) emitted non-finite actions (pte f=0: 2 of 2): the policy failed there, "
        "so these rows are no result (--allow-bad-actions to carry on)")
    assert "NON-FINITE ACTIONS in 2 of 2 lanes" in r.stdout
    with open(tmp_path / "run" / "episodes.csv", newline="") as fh:  # written for the post-mortem
        assert [row["bad_action"] for row in csv.DictReader(fh)] == ["True", "True"]


@pytest.mark.slow
def test_nan_weights_never_give_an_ordinary_row(tmp_path):
    """One NaN bias: refused at load (one line naming the leaf) or failing the sweep; never exit 0."""
    policy = broken_policy(tmp_path, "params/head/b", float("nan"))
    r = sweep_f(policy, out=tmp_path / "run")
    last = r.stderr.strip().splitlines()[-1]
    assert (r.returncode, last.startswith("sweep_f.py: error: ")) in ((2, True), (3, True)), r.stderr[-3000:]
    assert ("params/head/b" in last and "non-finite" in last) if r.returncode == 2 else "non-finite actions" in last

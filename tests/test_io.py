"""Result writers: atomic files and the Wilson interval."""
import itertools
import json
import math

import numpy as np
import pytest

from ptejax.util import io


def test_wilson_matches_its_defining_inequality():
    # the interval is every p whose score |k/n - p| / sqrt(p (1 - p) / n) is at most z
    for k, n in [(0, 10), (3, 10), (93, 100), (100, 100), (14, 100)]:
        lo, hi = io.wilson(k, n)
        p = np.linspace(1e-6, 1 - 1e-6, 200_001)
        inside = p[np.abs(k / n - p) <= 1.96 * np.sqrt(p * (1 - p) / n)]
        assert lo == pytest.approx(max(inside.min(), 0.0), abs=1e-4)
        assert hi == pytest.approx(min(inside.max(), 1.0), abs=1e-4)
    assert io.wilson(0, 0) == (0.0, 1.0)


def test_binomial_p_against_hand_counts_and_enumeration():
    assert io.binomial_p(8, 10) == pytest.approx(2 * (45 + 10 + 1) / 1024)  # P(X >= 8) twice, by symmetry
    assert io.binomial_p(5, 10) == pytest.approx(1.0) and io.binomial_p(0, 6) == pytest.approx(2 / 64)
    n, p = 12, 0.3  # asymmetric: every one of the 2^n sequences, grouped by its count of ones
    seqs = np.array(list(itertools.product([0, 1], repeat=n)))
    prob = np.prod(np.where(seqs == 1, p, 1 - p), axis=1)
    count_p = np.array([prob[seqs.sum(1) == i].sum() for i in range(n + 1)])
    for k in (0, 2, 4, 7, 12):
        assert io.binomial_p(k, n, p) == pytest.approx(count_p[count_p <= count_p[k] * (1 + 1e-9)].sum())
    with pytest.raises(ValueError, match="k=11, n=10"):
        io.binomial_p(11, 10)


def test_failed_write_leaves_the_old_file(tmp_path):
    path = io.write_json(tmp_path / "r.json", {"a": np.float32(1.5), "b": np.arange(2)})
    assert json.loads(path.read_text()) == {"a": 1.5, "b": [0, 1]}

    def broken(f):
        f.write("{half")
        raise RuntimeError("interrupted")
    with pytest.raises(RuntimeError):
        io.atomic_write(path, broken)
    assert json.loads(path.read_text())["a"] == 1.5  # the old file is intact
    assert [p.name for p in tmp_path.iterdir()] == ["r.json"]  # no temp file left behind


def test_save_figure_writes_a_png(tmp_path):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots()
    ax.plot([0, 1], [0, math.pi])
    path = io.save_figure(fig, tmp_path / "plots" / "p.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_remove_stale_tmp_only_touches_that_files_temps(tmp_path):
    mine = [tmp_path / ".ckpt.npz.a1.tmp", tmp_path / ".ckpt.npz.b2.tmp"]
    others = [tmp_path / ".ckpt.json.c3.tmp", tmp_path / "ckpt.npz", tmp_path / ".xckpt.npz.d4.tmp"]
    for p in mine + others:
        p.write_bytes(b"x")
    assert io.remove_stale_tmp(tmp_path / "ckpt.npz") == sorted(mine)
    assert sorted(tmp_path.iterdir()) == sorted(others)
    assert io.remove_stale_tmp(tmp_path / "missing" / "f.json") == []

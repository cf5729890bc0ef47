"""Table 1 pooled over seeds, against counts and means worked out by hand."""
import math

import pytest

from ptejax.studies import pooled


def ep(f, e, ok, t, placed=None):
    return {"variant": "pte", "f": str(f), "episode": str(e), "success": str(ok), "placed": str(ok if placed is None else placed),
            "time_s": "" if t is None else str(t)}


def test_pool_counts_every_seed_and_charges_failures_the_horizon():
    runs = {0: [ep(0, 0, True, 8.0), ep(0, 1, False, None), ep(5, 0, True, 4.0), ep(5, 1, True, 6.0, placed=False)],
            1: [ep(0, 0, True, 6.0), ep(5, 0, False, None)]}
    rows = pooled.pool(runs, horizon_s=15.0)
    f0, f5 = rows
    assert (f0["f"], f0["episodes"], f0["successes"], f0["seeds"]) == (0, 3, 2, "0 1")
    assert f0["time_success_s"] == pytest.approx(7.0) and f0["time_all_s"] == pytest.approx((8 + 15 + 6) / 3)
    assert (f5["successes"], f5["placed"]) == (2, pytest.approx(1 / 3))
    assert f5["time_success_s"] == pytest.approx(5.0) and f5["time_all_s"] == pytest.approx((4 + 6 + 15) / 3)
    assert f5["speedup"] == pytest.approx(7.0 / 5.0) and f5["speedup_all"] == pytest.approx((29 / 3) / (25 / 3))
    # Wilson 2/3 at 95 %, by its formula
    z, n, p = 1.96, 3, 2 / 3
    c, h = (p + z * z / (2 * n)) / (1 + z * z / n), z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / (1 + z * z / n)
    assert (f0["success_lo"], f0["success_hi"]) == (pytest.approx(c - h), pytest.approx(c + h))


def test_pool_refuses_an_episode_twice_and_a_bad_horizon():
    with pytest.raises(ValueError, match="twice"):
        pooled.pool({0: [ep(0, 0, True, 7.0), ep(0, 0, True, 7.0)]}, 15.0)
    with pytest.raises(ValueError, match="horizon"):
        pooled.pool({0: [ep(0, 0, True, 7.0)]}, float("nan"))

"""Adaptive offsets, downsampled demonstrations and the comparison's bookkeeping, on constructed inputs."""
from types import SimpleNamespace

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.data import datasets, downsample
from ptejax.pte import ensemble, executor, schedules
from ptejax.studies import entropy, speedups

K, D = 25, 26
X_R, GRIP_R = 0, 12  # right arm: TCP x, grip channel


def approach(n_steps, v, t_grip):
    """Chunks of a right arm moving v m/step along x that closes its grip at step t_grip: (T, k, D)."""
    s = np.arange(n_steps + K)
    traj = np.zeros((len(s), D), np.float32)
    traj[:, X_R] = v * s
    traj[:, GRIP_R] = (s >= t_grip).astype(np.float32)
    return np.stack([traj[t:t + K] for t in range(n_steps)])


def reference_offsets(chunks, fmin, fmax, margin, hold, rise, vlim=None):
    """The GRIP (and SPEED) rule of ptejax.pte.schedules, step by step in NumPy."""
    since, f_prev, out = schedules.FAR, 0, []
    for c in chunks:
        moved = np.abs(c[:, GRIP_R] - c[0, GRIP_R]) > 0.1
        e = int(np.argmax(moved)) if moved.any() else K
        cap = min(fmax, e - margin)
        if vlim is not None:
            fast = schedules.KP * np.abs(c[:, X_R] - c[0, X_R]) > vlim
            cap = min(cap, (int(np.argmax(fast)) if fast.any() else K) - 1)
        since = 0 if e - margin <= fmin else min(since + 1, schedules.FAR)
        cap = fmin if since < hold else cap
        f = int(np.clip(min(cap, f_prev + rise), fmin, fmax))
        out.append(f)
        f_prev = f
    return np.array(out)


@jax.jit
def offsets(lanes, chunks):
    """Pose offsets (B, T) of every lane over one chunk sequence, one vmapped program."""
    def one(lane):
        def body(sel, c):
            sel, _, _ = executor.select(sel, c, lane)
            return sel, sel.f[0]
        return jax.lax.scan(body, executor.init(K), chunks)[1]
    return jax.vmap(one)(lanes)


@pytest.mark.parametrize("fmin, fmax, margin, hold, rise", [(0, 20, 2, 3, 25), (3, 24, 0, 0, 25), (2, 15, 4, 6, 2)])
def test_grip_event_schedule_matches_the_rule(fmin, fmax, margin, hold, rise):
    chunks = approach(80, 0.002, t_grip=50)
    lane = executor.lanes([fmax], 0.05, sched=schedules.GRIP, fmin=fmin,
                          params={"margin": margin, "hold": hold, "rise": rise})
    got = np.asarray(offsets(lane, chunks))[0]
    np.testing.assert_array_equal(got, reference_offsets(chunks, fmin, fmax, margin, hold, rise))
    assert got[30] == min(fmax, 20 - margin, rise * 31)  # 20 steps before the grasp: f = e - margin
    assert (got[50 - margin - fmin:49 + hold] == fmin).all()  # at fmin through the grasp and `hold` after


def test_speed_cap_limits_the_lead():
    v = 0.013  # m/step: kp * lead passes 1 m/s beyond 1 / (10 * 0.013) = 7.7 steps ahead
    chunks = approach(30, v, t_grip=1000)
    lane = executor.lanes([24], 0.05, sched=schedules.SPEED, params={"speed": 1.0, "rise": 3})
    got = np.asarray(offsets(lane, chunks))[0]
    assert got[:3].tolist() == [3, 6, 7] and (got[2:] == 7).all()  # rises by 3 a step up to the cap
    both = executor.lanes([24], 0.05, sched=schedules.GRIP | schedules.SPEED, params={"speed": 1.0, "hold": 0, "rise": 25})
    chunks = approach(60, v, t_grip=40)
    np.testing.assert_array_equal(np.asarray(offsets(both, chunks))[0],
                                  reference_offsets(chunks, 0, 24, 2, 0, 25, vlim=1.0))


def test_spread_matches_brute_force():
    rng = np.random.default_rng(0)
    chunks = rng.normal(scale=0.01, size=(30, K, D)).astype(np.float32)
    state = ensemble.init(K, D)
    for c in chunks[:12]:  # 12 chunks: B_{t+f'} has min(12, k - f') live entries
        state = ensemble.push(state, c)
    got = np.asarray(schedules.spread(state))
    t = 11
    for f in range(K):
        b = np.array([chunks[t - j][j + f] for j in range(12) if j + f < K])  # a_{t+f|t-j}
        if len(b) < 2:
            assert got[f] == 0
            continue
        p = b[:, list(schedules.POS)].reshape(-1, 2, 3)
        want = np.sqrt(np.max(np.mean(np.sum((p - p.mean(0)) ** 2, -1), 0)))
        np.testing.assert_allclose(got[f], want, rtol=1e-4)


@pytest.mark.parametrize("d, want", [(0.005, 2 + 4), (0.0, 2), (0.05, 20)])  # fmin + floor(18 min(1, d / 0.02))
def test_calm_cap_grows_with_the_present_spread(d, want):
    state = ensemble.init(K, D)
    for sign in (1, -1):  # two chunks d apart in x: B_t's RMS distance from its mean is d
        c = np.zeros((K, D), np.float32)
        c[:, X_R] = sign * d
        state = ensemble.push(state, c)
    f, _ = schedules.offset(state, c, schedules.CALM, 2, 20, jnp.asarray(executor.lanes(
        [20], 0.05, params={"calm": 0.02, "rise": 25}).params[0]), 0, schedules.FAR)
    assert int(f) == want


def test_every_schedule_stays_in_range_and_vmaps_together():
    rng = np.random.default_rng(1)
    chunks = np.cumsum(rng.normal(scale=0.02, size=(50, K, D)), axis=1).astype(np.float32)
    chunks[..., [GRIP_R, D - 1]] = rng.uniform(size=(50, K, 2)) > 0.7  # grip flips at random
    scheds = np.arange(schedules.ALL + 1)  # every combination of the caps, in one program
    b = len(scheds)
    fmax = np.array([24, 20, 15, 24, 10, 24, 18, 5] * 2)
    fmin = np.array([0, 3, 0, 6, 0, 2, 18, 5] * 2)
    lanes = executor.lanes(fmax, 0.05, sched=scheds, fmin=fmin,
                           params={"spread": rng.uniform(0.001, 0.05, b), "speed": rng.uniform(0.2, 3, b),
                                   "margin": rng.integers(0, 5, b), "hold": rng.integers(0, 8, b),
                                   "rise": rng.integers(1, 25, b), "calm": rng.uniform(0.005, 0.05, b)})
    got = np.asarray(offsets(lanes, chunks))
    assert ((got >= fmin[:, None]) & (got <= fmax[:, None]) & (got < K)).all()
    assert (got[0] == 24).all()  # sched 0: the fixed f
    assert any(len(np.unique(g)) > 1 for g in got[1:6])  # the caps did move f


# ----------------------------------------------------------------------------- downsampling


def constructed(n=10):
    """One episode whose values name their frame: pose t, state -t, action 100 + t."""
    t = np.arange(n, dtype=np.float32)
    return {"pose": np.repeat(t[:, None], 26, 1), "state": -np.repeat(t[:, None], 8, 1),
            "action": np.repeat(100 + t[:, None], 26, 1)}


def test_uniform_keeps_every_rth_frame_and_relabels_the_spans_last_command():
    ep = constructed()
    out = downsample.episode(ep, downsample.uniform_rates(10, 3))
    np.testing.assert_array_equal(out["pose"][:, 0], [0, 3, 6, 9])
    np.testing.assert_array_equal(out["state"][:, 0], [0, -3, -6, -9])
    np.testing.assert_array_equal(out["action"][:, 0], [102, 105, 108, 109])  # a_{3i+2}, the last one clamped
    late = downsample.episode(ep, downsample.uniform_rates(10, 3), start=1)
    np.testing.assert_array_equal(late["pose"][:, 0], [1, 4, 7])
    np.testing.assert_array_equal(late["action"][:, 0], [103, 106, 109])
    same = downsample.episode(ep, downsample.uniform_rates(10, 1))
    np.testing.assert_array_equal(same["action"], ep["action"])


def test_mask_rates_keep_precise_frames():
    mask = np.array([0, 0, 1, 1, 1, 0, 0, 0, 0, 0], bool)
    out = downsample.episode(constructed(), downsample.mask_rates(mask, precise=1, casual=3))
    np.testing.assert_array_equal(out["pose"][:, 0], [0, 3, 4, 5, 8])
    np.testing.assert_array_equal(out["action"][:, 0], [102, 103, 104, 107, 109])


def test_transform_writes_a_loadable_dataset(tmp_path):
    eps = [constructed(10), constructed(7)]
    padded = {k: np.stack([np.concatenate([e[k], np.repeat(e[k][-1:], 10 - len(e[k]), 0)]) for e in eps]) for k in eps[0]}
    ds = datasets.from_episodes(padded, [10, 7], seeds=[5, 6])
    out, lengths, seeds = downsample.transform(ds, lambda i, a: downsample.uniform_rates(len(a["action"]), 2), (0, 1))
    np.testing.assert_array_equal(lengths, [5, 5, 4, 3])
    np.testing.assert_array_equal(seeds, [5, 5, 6, 6])
    downsample.write(tmp_path / "ds", out, lengths, seeds, {"transform": "x2"})
    back = datasets.load(tmp_path / "ds")
    np.testing.assert_array_equal(back.arrays["pose"][:, 0], [0, 2, 4, 6, 8, 1, 3, 5, 7, 9, 0, 2, 4, 6, 1, 3, 5])
    np.testing.assert_array_equal(back.arrays["action"][:5, 0], [101, 103, 105, 107, 109])


def test_bad_rates_are_refused():
    with pytest.raises(ValueError, match="ints >= 1"):
        downsample.kept(np.array([1, 0, 2]))
    with pytest.raises(ValueError, match="start"):
        downsample.kept(np.ones(3, int), start=3)


# ----------------------------------------------------------------------------- entropy


def test_spread_of_samples_and_of_past_chunks():
    n, samples = 6, 4
    chunks = np.zeros((n, samples, K, D), np.float32)
    chunks[:, :, :, X_R] = np.array([-1, 1, -1, 1])[None, :, None] * 0.01  # samples +-1 cm apart in x
    chunks[3, :, :, X_R] += 0.05  # the chunk of frame 3 predicts 5 cm further for every later frame
    s = entropy.spread(chunks)
    np.testing.assert_allclose(s["z_spread"], 0.01, rtol=1e-5)
    np.testing.assert_allclose(s["spread"][:3], 0.01, rtol=1e-5)
    # frame 4: chunks of frames 0..4, one (frame 3) shifted by 5 cm: variance 0.01^2 + 0.05^2 * (1/5)(4/5)
    np.testing.assert_allclose(s["spread"][4], np.sqrt(0.01**2 + 0.05**2 * 4 / 25), rtol=1e-5)


def test_precise_mask_widens_by_pad():
    np.testing.assert_array_equal(entropy.precise(np.array([5, 5, 1, 5, 5, 5.0]), 2, pad=1), [0, 1, 1, 1, 0, 0])


def test_histories_clamp_at_the_start():
    h = entropy.histories(constructed(4))
    np.testing.assert_array_equal(h["pose"][:, :, 0], [[0, 0], [0, 1], [1, 2], [2, 3]])


# ----------------------------------------------------------------------------- bookkeeping


def test_settings_parse_into_lanes():
    lane = speedups.lane_batch([speedups.parse(t, K) for t in
                                ["pte:f=10", "grip_now:f=10", "adaptive:caps=grip+speed,fmax=20,fmin=2,speed=1.5",
                                 "chunked:n=10", "naive:r=3", "pte:f=10,g=5"]], K)
    assert lane.f.tolist() == [[10, 10], [10, 0], [20, 20], [0, 0], [0, 0], [10, 5]]
    assert lane.sched.tolist() == [0, 0, schedules.GRIP | schedules.SPEED, 0, 0, 0]
    assert lane.mode.tolist() == [0, 0, 0, 1, 1, 0] and lane.query_every.tolist()[3:5] == [10, 9] and lane.stride.tolist()[3:5] == [1, 3]
    assert lane.params[2, schedules.PARAMS.index("speed")] == 1.5 and lane.fmin[2] == 2


@pytest.mark.parametrize("text, msg", [("fast:f=1", "method"), ("pte:q=1", "keys"), ("pte:f=10,g=25", "outside"), ("pte:f=x", "an int"),
                                       ("adaptive:caps=grip+wobble", "caps"), ("pte:f=30", "outside"),
                                       ("naive:r=3,n=10", "r \\(n - 1\\)"), ("pte:f=0,sigma=-0.01", "sigma"),
                                       ("pte:f=0,sigma=nan", "sigma")])
def test_bad_settings_are_refused(text, msg):
    with pytest.raises(ValueError, match=msg):
        speedups.parse(text, K)


def test_rows_time_successes_and_speedup():
    s = [speedups.parse("pte:f=0", K), speedups.parse("pte:f=10", K)]
    out = {"setting": np.array([0, 0, 0, 1, 1, 1]), "success": np.array([1, 1, 0, 1, 0, 0], bool),
           "success_time": np.array([6.0, 8.0, np.inf, 3.5, np.inf, np.inf]), "failure": np.array([0, 0, 3, 0, 1, 3]),
           "f_mean": np.array([0, 0, 0, 10, 10, 10.0]), "bad_action": np.zeros(6, bool), "ensemble_ok": np.ones(6, bool)}
    rows = speedups.rows(out, s, policy="p")
    rows = speedups.add_speedup(rows, rows[0])
    assert rows[0]["time_mean_s"] == 7.0 and rows[1]["speedup"] == 2.0 and rows[1]["successes"] == 1
    assert rows[1]["fail_dropped"] == 1 and rows[1]["fail_timeout"] == 1 and rows[0]["policy"] == "p"
    assert rows[1]["success_lo"] < 1 / 3 < rows[1]["success_hi"]


def test_offset_stats_average_before_done():
    hook = speedups.OffsetStats()
    carry = lambda f, done: SimpleNamespace(sel=SimpleNamespace(f=jnp.array(f)), state=SimpleNamespace(done=jnp.array(done)))
    h = hook.init(None, carry([0, 0], False))
    for f, done in [([4, 2], False), ([6, 2], True), ([20, 20], True)]:  # the step that finished counts, later ones not
        h, _ = hook.update(None, h, carry(f, done))
    res = hook.finish(None, h, None)
    assert float(res["f_mean"]) == 5.0 and float(res["f_grip_mean"]) == 2.0 and int(res["live_steps"]) == 2


def test_merge_tables_pairs_on_the_reference_and_keeps_each_setting_once():
    row = lambda s, n, t: {"policy": "p", "control": "default", "setting": s, "episodes": 10, "successes": n,
                           "success": n / 10, "time_mean_s": t}
    a = [row("pte:f=0", 9, 7.0), row("pte:f=5", 8, 5.0)]
    b = [row("pte:f=0", 9, 7.0), row("naive:r=2", 7, 3.5), row("pte:f=5", 1, 1.0)]
    merged = speedups.merge_tables([a, b])
    assert [r["setting"] for r in merged] == ["pte:f=0", "pte:f=5", "naive:r=2"]
    assert merged[1]["successes"] == 8 and merged[2]["speedup"] == 2.0 and merged[2]["success_vs_ref"] == pytest.approx(7 / 9)
    with pytest.raises(ValueError, match=r"table 1: reference row .* \(8/10\) .* \(9/10\): not paired"):
        speedups.merge_tables([a, [row("pte:f=0", 8, 7.0)]])
    with pytest.raises(ValueError, match="non-empty"):
        speedups.merge_tables([a, []])

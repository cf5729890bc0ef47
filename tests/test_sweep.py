"""The f-sweep rollout end to end on CPU with the shipped (trained) policy: the same code path as on the GPU.

Outcomes of short episodes are equal by construction (nothing succeeds in 40 steps), so these tests
compare trajectories: every step's joint positions, controls and pose targets and the final TCP poses and
block states of every lane, read by a rollout hook. The in-process tests run ONE compiled program (4 lanes,
STEPS steps, the Trajectory hook, perception errors given): keys, conditions, f, params and errors are its inputs.
"""
import dataclasses
import json
import os
import subprocess
import sys
import textwrap

import jax
import numpy as np
import pytest

from ptejax.pte import ensemble, executor
from ptejax.policies import act_policy
from ptejax.closedloop import rollout, sweep

STEPS = 40  # 2 s: the arms reach for the block, at different speeds for f = 0 and f = 10
FS = [0, 0, 10, 10]


SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, numpy as np
    from ptejax.sim import env
    from ptejax.pte import executor
    from ptejax.policies import act_policy, saved
    from ptejax.closedloop import rollout, sweep
    FS, STEPS, CALLS = FS_, STEPS_, int(sys.argv[1])
    params, cfg, norm = saved.load("assets/policy")
    sys_ = env.make(env.EnvConfig(task="single"))
    n = 4 * len(FS)  # 16 lanes: each f of FS on 4 episodes
    keys, fs = sweep.episode_keys(1, range(n)), np.tile(FS, 4)
    run = lambda sl: rollout.policy_episodes(sys_, act_policy.ACTPolicy(cfg), params, norm, keys[sl],
                                             np.arange(n)[sl] % 4, executor.lanes(fs[sl], 0.05), STEPS,
                                             hook=rollout.LastObs())
    parts = [run(slice(i * n // CALLS, (i + 1) * n // CALLS)) for i in range(CALLS)]
    out = {k: np.concatenate([np.asarray(p[k]) for p in parts]) for k in ("last_pose", "last_state", "f")}
    print("RESULT", json.dumps({k: v.tolist() for k, v in out.items()} | {"n_devices": len(jax.devices())}))
""").replace("FS_", str(FS)).replace("STEPS_", str(STEPS))


def _run(n_devices, calls):
    """The 16 lanes in `calls` calls, in a fresh process with n forced host devices; its RESULT."""
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env_vars = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}",
                    JAX_PLATFORMS="cpu", PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
    res = subprocess.run([sys.executable, "-c", SCRIPT, str(calls)], capture_output=True,
                         text=True, env=env_vars, timeout=900, cwd=root)
    assert res.returncode == 0, res.stderr[-3000:]
    line = [l for l in res.stdout.splitlines() if l.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT "):])


@pytest.mark.slow
@pytest.mark.e2e
def test_sharded_sweep_matches_single_device():
    """16 lanes on 4 devices (4 each, one program) against the same lanes on one device in 4 calls of 4.

    The per-device shapes are the same, and most lanes come out bitwise equal; a few differ, where
    contact amplifies a last-bit difference of the two compiled programs (seen: 14 of 16 equal, the two
    others 3 mm and 15 cm apart after 40 steps). So: at least 13 of the 16 equal to 1e-5; one shard wrong
    (swapped, or another's computed twice) leaves 12 or fewer.
    """
    one, four = _run(1, 4), _run(4, 1)
    assert one["n_devices"] == 1 and four["n_devices"] == 4
    assert four["f"] == one["f"]
    p1, p4 = np.array(one["last_pose"]), np.array(four["last_pose"])  # (16, 26)
    s1, s4 = np.array(one["last_state"]), np.array(four["last_state"])
    same = (np.abs(p4 - p1).max(1) < 1e-5) & (np.abs(s4 - s1).max(1) < 1e-5)  # (16,)
    assert same.sum() >= 13, np.abs(p4 - p1).max(1)
    assert np.abs(p1[4] - p1[0]).max() > 1e-3  # other episodes, other trajectories


@dataclasses.dataclass(frozen=True)
class Trajectory(rollout.LastObs):
    """LastObs, and each step's joint positions, actuator controls and pose target (the whole trajectory)."""

    def update(self, world, h, carry):
        d = carry.state.data
        return h, {"qpos": d.qpos, "ctrl": d.ctrl, "target": carry.state.target}


@pytest.fixture(scope="module")
def sweep_run(single_sys, shipped_policy):
    """run(seed, fs, ...): 4 lanes of the shipped state policy (episodes 0-3 of `seed` unless keys are given)."""
    params, cfg, norm = shipped_policy
    spec = act_policy.ACTPolicy(cfg)

    def run(seed, fs, keys=None, conditions=np.arange(4) % 4, p=params, bias=np.zeros((4, 1, 3), np.float32)):
        keys = sweep.episode_keys(seed, range(4)) if keys is None else keys
        return rollout.policy_episodes(single_sys, spec, p, norm, keys, conditions, executor.lanes(np.array(fs), 0.05),
                                       STEPS, hook=Trajectory(), biases=bias)
    return run, spec, params, norm


@pytest.mark.slow
def test_same_seed_same_trajectories(sweep_run):
    run = sweep_run[0]
    a, b, c = run(1, FS), run(1, FS), run(2, FS)
    assert jax.tree.structure(a) == jax.tree.structure(b)
    for x, y in zip(jax.tree.leaves(a), jax.tree.leaves(b)):
        np.testing.assert_array_equal(np.asarray(x), np.asarray(y))
    pose = np.asarray(a["last_pose"])
    assert np.abs(np.asarray(c["last_pose"]) - pose).max() > 1e-3  # another seed, other episodes
    # f = 10 looks ahead: by step 40 its arm is elsewhere than f = 0's on the same episode
    ahead = np.asarray(run(1, [10, 0, 0, 0])["last_pose"])[0]
    tcp = np.r_[0:3, 13:16]  # both arms' TCP positions
    assert np.abs(pose[0, tcp] - ahead[tcp]).max() > 5e-3
    assert np.asarray(a["ensemble_ok"]).all() and np.asarray(a["f"]).tolist() == [[f, f] for f in FS]


@pytest.mark.slow
def test_a_perception_error_moves_the_reach_with_it(sweep_run):
    """A policy told the block is 3 cm off reaches toward where it is told; a lane's error moves that lane only
    (the lanes without one, beside lanes with one, are their error-free selves bit for bit)."""
    run = sweep_run[0]
    bias = np.zeros((4, 1, 3), np.float32)
    bias[0, 0, 0], bias[1, 0, 1] = 0.03, -0.03
    seen = run(1, [0, 0, 0, 0], bias=bias)
    truth = run(1, [0, 0, 0, 0])
    tcp = lambda o: np.asarray(o["last_pose"]).reshape(4, 2, 13)[:, :, :3]  # (episode, arm, xyz)
    moved = tcp(seen) - tcp(truth)
    for e in (0, 1):  # the arm at the block follows the error by most of it
        along = moved[e] @ bias[e, 0] / 0.03 ** 2  # (2,) per arm, 1 = all of it
        assert 0.5 < along.max() < 1.2, moved[e]
    np.testing.assert_array_equal(moved[2:], 0.0)


@pytest.mark.slow
def test_identical_lanes_identical_trajectories(sweep_run):
    """Two identical lanes in one program give bit-identical trajectories on the CPU; a lane unlike them does not."""
    run = sweep_run[0]
    keys = jax.random.split(jax.random.PRNGKey(7), 4)
    keys = keys.at[2].set(keys[0])  # lanes 0 and 2: same key, condition and f; lane 1 differs in all three
    trace = {k: np.asarray(v) for k, v in run(None, [5, 0, 5, 10], keys=keys, conditions=np.array([1, 2, 1, 3]))["trace"].items()}
    assert trace["qpos"].shape[:2] == (4, STEPS)
    for k, v in trace.items():
        assert np.array_equal(v[0], v[2]), f"{k}: lanes 0 and 2 differ by {np.abs(v[0] - v[2]).max()}"
        assert not np.array_equal(v[0], v[1]), f"{k}: lane 1 (another episode) equals lane 0"
    assert np.abs(trace["qpos"][0, -1] - trace["qpos"][0, 0]).max() > 1e-3  # the arms moved: the records say something


@pytest.mark.slow
def test_nan_weights_are_counted_by_the_rollout(sweep_run):
    """The package path itself (no loader): NaN in one bias flags every lane; the same lanes clean flag none."""
    from ptejax.util import checkpoint
    run, _, params, _ = sweep_run
    fs = np.array([0, 0, 10, 10])
    nan = jax.tree_util.tree_map_with_path(
        lambda p, x: x.at[0].set(np.nan) if checkpoint.key_name(p[-1]) == "b" and checkpoint.key_name(p[-2]) == "head"
        else x, params)
    rows = lambda p: sweep.table(dict(run(0, fs, p=p), f=fs, variant=np.zeros(4, int)), [0, 10])
    assert [r["bad_action"] for r in rows(nan)] == [2, 2]
    assert [r["bad_action"] for r in rows(params)] == [0, 0]


def test_bad_lanes_are_refused(single_sys, sweep_run):
    _, spec, params, norm = sweep_run
    call = lambda lanes: rollout.policy_episodes(single_sys, spec, params, norm, sweep.episode_keys(0, range(4)),
                                                 np.zeros(4, int), lanes, STEPS)
    with pytest.raises(ValueError, match=r"f values \[25\] are outside the allowed range \[0, 25\)"):
        call(executor.lanes(np.array([0, 0, 25, 25]), 0.05))
    with pytest.raises(ValueError, match="m = nan"):
        call(executor.lanes(np.array(FS), float("nan")))
    with pytest.raises(ValueError, match=r"expected \(B,\) or \(B, 2\)"):
        executor.lanes(np.zeros((4, 3), int), 0.05)


def one_lane(f):
    """The lane of one episode (no batch axis): PTE with offsets f = [pose, grip], m = 0.05."""
    return jax.tree.map(lambda x: x[0], executor.lanes(np.array([f]), 0.05))


def test_grip_offset_takes_grippers_from_its_own_f():
    """f = [10, 0]: the poses are the f = 10 ensemble, the two grip channels the f = 0 one."""
    k = 25
    chunks = jax.random.uniform(jax.random.PRNGKey(3), (6, k, 26))
    lane = lambda f: one_lane(f)
    ens_a, (ens_b, ens_c) = executor.init(k), (ensemble.init(k, 26),) * 2
    for c in chunks:
        ens_a, a, ok = executor.select(ens_a, c, lane([10, 0]))
        ens_b, pose_ref, _ = ensemble.step(ens_b, c, 10, 0.05)
        ens_c, grip_ref, _ = ensemble.step(ens_c, c, 0, 0.05)
    grips = list(executor.GRIPS)
    np.testing.assert_array_equal(np.delete(np.asarray(a), grips), np.delete(np.asarray(pose_ref), grips))
    np.testing.assert_array_equal(np.asarray(a)[grips], np.asarray(grip_ref)[grips])
    assert not np.allclose(np.asarray(pose_ref)[grips], np.asarray(grip_ref)[grips]) and bool(ok)


def test_non_finite_action_is_reported():
    k = 25
    ens, a, ok = executor.select(executor.init(k), np.full((k, 26), np.nan, np.float32),
                              one_lane([0, 0]))
    assert not bool(ok)


def test_observe_shifts_only_the_block_positions():
    from ptejax.policies import act
    cfg = act.preset("tiny", use_images=False, state_dim=14)
    state = np.arange(2 * 6 + 2, dtype=np.float32)  # two blocks of (pos, cos, sin, is_blue), two flags
    bias = np.array([[0.1, 0.2, 0.3], [-1.0, -2.0, -3.0]], np.float32)
    seen = rollout.observe({"pose": np.zeros(26), "state": state, "images": None}, act_policy.reads(cfg), bias)
    want = state.copy()
    want[[0, 1, 2, 6, 7, 8]] += bias.ravel()
    np.testing.assert_allclose(np.asarray(seen["state"]), want)
    assert set(seen) == {"pose", "state"}


def test_perception_bias_scales_one_direction_per_episode():
    keys = sweep.episode_keys(0, [0, 0, 1])
    b = np.asarray(rollout.perception_bias(keys, [0.01, 0.02, 0.01], 4))  # (3, 4, 3)
    assert b.shape == (3, 4, 3) and np.abs(b[0]).max() > 0
    np.testing.assert_allclose(b[1], 2 * b[0], rtol=1e-6)  # the same episode errs the same way, scaled
    assert np.abs(b[2] - b[0]).max() > 1e-3  # another episode, another error
    assert np.std(np.asarray(rollout.perception_bias(sweep.episode_keys(0, range(400)), np.full(400, 0.01), 1))) \
        == pytest.approx(0.01, rel=0.1)

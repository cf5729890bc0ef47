"""The demonstrator: timing parameters do what they say, dwells and DART noise follow their definitions."""
import argparse
import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import control, env, expert, metrics
from ptejax.closedloop import rollout, rollout_metrics


@pytest.fixture(scope="module")
def state0(single_sys, reset):
    return reset(single_sys, jax.random.PRNGKey(0))


def _closes(p: expert.Plan) -> np.ndarray:
    """(S,) bool: the segment closes the fingers (its grip goal rises past 0.5)."""
    grip = np.asarray(p.goals[:, :, 4]).max(axis=1)  # (S + 1,)
    return (grip[1:] > 0.5) & (grip[:-1] < 0.5)


@pytest.mark.slow
def test_grasp_pause_delays_the_close_by_exactly_the_pause(single_sys, state0):
    key = jax.random.PRNGKey(1)
    base = expert.ExpertConfig()
    p0 = expert.plan(single_sys, state0, key, base)
    p1 = expert.plan(single_sys, state0, key, dataclasses.replace(base, grasp_pause=0.5))
    close = int(np.argmax(_closes(p0)))  # the segment that closes the fingers on the block
    t0, t1 = np.asarray(p0.t_end), np.asarray(p1.t_end)
    np.testing.assert_allclose(t1[:close - 1], t0[:close - 1], atol=1e-5)  # the approach is unchanged
    np.testing.assert_allclose(t1[close - 1:] - t0[close - 1:], 0.5, atol=1e-5)  # then all later by 0.5 s
    np.testing.assert_array_equal(np.asarray(p1.goals), np.asarray(p0.goals))  # same waypoints


@pytest.mark.slow
def test_teleop_dwells_sit_before_each_close_and_open(single_sys, state0):
    """The teleoperator's plan is the same plan without dwells plus, right before the fingers close
    and before they open, a dwell drawn from the key: the same key gives the same dwells, another key others."""
    teleop = expert.ExpertConfig.for_task("single")
    still = dataclasses.replace(teleop, grasp_dwell=0.0, release_dwell=0.0)
    plan = lambda k, c: expert.plan(single_sys, state0, jax.random.PRNGKey(k), c)
    seg_s = lambda k, c: np.diff(np.asarray(plan(k, c).t_end), prepend=0)  # (S,) each segment's duration
    extra = lambda k: seg_s(k, teleop) - seg_s(k, still)
    grip = np.asarray(plan(3, still).goals[:, :, 4]).max(axis=1)  # (S + 1,) row k + 1: segment k's goal
    before_close = np.append((grip[2:] > 0.5) & (grip[1:-1] < 0.5), False)  # segment k + 1 closes
    before_open = np.append((grip[2:] < 0.5) & (grip[1:-1] > 0.5), False)
    assert before_close.sum() == 1 and before_open.sum() == 1  # one block, no handover
    lo, hi = 0.35 * math.exp(-2 * 0.35), 0.35 * math.exp(2 * 0.35)
    e3, e4 = extra(3), extra(4)
    for where in (before_close, before_open):
        assert lo <= float(e3[where][0]) <= hi and lo <= float(e4[where][0]) <= hi
        assert abs(float(e3[where][0] - e4[where][0])) > 1e-3  # another key, other dwells
    np.testing.assert_allclose(e3[~(before_close | before_open)], 0.0, atol=2e-5)
    assert abs(float(e3[before_close][0] - e3[before_open][0])) > 1e-3  # drawn independently
    np.testing.assert_array_equal(np.asarray(plan(3, teleop).t_end), np.asarray(plan(3, teleop).t_end))
    assert float(expert.duration(plan(3, teleop))) == pytest.approx(
        float(expert.duration(plan(3, still))) + float(e3.sum()), abs=1e-4)


def test_dwell_distribution_is_the_documented_lognormal():
    """Quantiles of many draws against the lognormal's (median m, log-std s; truncation at +-2 s is outside them)."""
    ecfg = expert.ExpertConfig()
    hold = jnp.full((20_000,), expert.GRASP)
    d = np.asarray(expert.dwells(ecfg, jax.random.PRNGKey(0), hold))
    m, s = ecfg.grasp_dwell, ecfg.dwell_sigma
    for q, z in ((0.05, -1.6449), (0.5, 0.0), (0.95, 1.6449)):
        assert np.quantile(d, q) == pytest.approx(m * math.exp(s * z), rel=0.03)
    assert d.min() >= m * math.exp(-2 * s) - 1e-6 and d.max() <= m * math.exp(2 * s) + 1e-6
    assert not np.any(np.asarray(expert.dwells(ecfg, jax.random.PRNGKey(0), jnp.zeros(50, jnp.int32))))
    none = expert.ExpertConfig.classic()
    assert not np.any(np.asarray(expert.dwells(none, jax.random.PRNGKey(0), hold)))


def test_classic_is_the_earlier_demonstrator():
    """classic() keeps the earlier settings (single: 7.2 s, four: 33.9 s measured) and has no dwells or noise."""
    old = {"single": dict(speed=0.16, slow_speed=0.12, yaw_speed=0.9, grip_time=0.45, dwell=0.12),
           "four": dict(speed=0.3, slow_speed=0.15, yaw_speed=1.5, grip_time=0.35, dwell=0.08)}
    for task, fields in old.items():
        c = expert.ExpertConfig.for_task(task, "classic")
        assert c == expert.ExpertConfig.classic(task)
        assert {k: getattr(c, k) for k in fields} == fields
        assert (c.grasp_dwell, c.release_dwell, c.grasp_pause, c.speed_jitter, c.pos_noise) == (0, 0, 0, 0.15, 0.003)
        assert not c.dart and not expert.ExpertConfig.for_task(task).dart


def test_dart_noise_is_a_smooth_drift_of_the_given_size():
    """Stationary std and lag-1 correlation of the Ornstein-Uhlenbeck noise against their formulas; it starts at 0."""
    ecfg = expert.ExpertConfig(dart_pos=0.01, dart_rot=0.05, dart_tau=0.5)
    dt, steps = 0.05, 4000
    n = np.asarray(expert.dart_noise(ecfg, jax.random.PRNGKey(0), steps, dt))  # (T, 2, 6)
    assert n.shape == (steps, 2, 6)
    assert np.abs(n[0]).max() < 4 * 0.05 * math.sqrt(1 - math.exp(-2 * dt / 0.5))  # one step from 0
    tail = n[100:]  # past the drift-in
    np.testing.assert_allclose(tail[..., :3].std(), 0.01, rtol=0.1)
    np.testing.assert_allclose(tail[..., 3:].std(), 0.05, rtol=0.1)
    x = tail.reshape(len(tail), -1)
    rho = np.mean([np.corrcoef(x[1:, i], x[:-1, i])[0, 1] for i in range(12)])
    assert rho == pytest.approx(math.exp(-dt / 0.5), abs=0.02)  # 0.905: a drift, not white jitter
    np.testing.assert_array_equal(n, np.asarray(expert.dart_noise(ecfg, jax.random.PRNGKey(0), steps, dt)))


def test_perturb_moves_and_turns_the_pose_by_the_noise():
    a = expert.goal_to_pose(jnp.array([[0.3, -0.1, 0.1, 0.4, 0.7], [-0.3, -0.1, 0.2, -0.2, 0.0]]))
    noise = jnp.array([[0.01, -0.02, 0.005, 0.05, -0.02, 0.1], [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
    pos, rot, grip = control.split_pose(a)
    pos2, rot2, grip2 = control.split_pose(expert.perturb(a, noise))
    np.testing.assert_allclose(np.asarray(pos2 - pos), np.asarray(noise[:, :3]), atol=1e-7)
    np.testing.assert_array_equal(np.asarray(grip2), np.asarray(grip))
    for k in range(2):  # the turn from the clean to the executed orientation is the noise's rotation vector
        np.testing.assert_allclose(np.asarray(control.rotation_error(rot[k], rot2[k])), np.asarray(noise[k, 3:]),
                                   atol=1e-5)
        np.testing.assert_allclose(np.asarray(rot2[k] @ rot2[k].T), np.eye(3), atol=1e-6)
    np.testing.assert_array_equal(np.asarray(expert.perturb(a, jnp.zeros((2, 6)))), np.asarray(a))


def test_expert_step_records_the_clean_action_and_executes_the_perturbed_one(single_sys, state0, monkeypatch):
    """Whatever the noise did to the arm, the record is the plan's action for this step (its correction);
    the env gets that plus the noise; without noise it gets the record itself."""
    p = expert.plan(single_sys, state0, jax.random.PRNGKey(1), expert.ExpertConfig())
    sent = []
    monkeypatch.setattr(env, "step", lambda world, s, a: sent.append(a) or s)
    noise = jnp.array([[0.03, 0.0, 0.0, 0.0, 0.0, 0.2], [0.0, -0.02, 0.01, 0.1, 0.0, 0.0]])
    s = state0.replace(t=jnp.int32(30))
    drifted = s.replace(data=s.data.replace(qpos=s.data.qpos.at[0].add(0.2)))  # another arm pose, same step
    _, rec = rollout.expert_step(single_sys, p, s, noise)
    _, rec2 = rollout.expert_step(single_sys, p, drifted, noise)
    clean = expert.action(single_sys, p, s)
    np.testing.assert_array_equal(np.asarray(rec["action"]), np.asarray(clean))
    np.testing.assert_array_equal(np.asarray(rec2["action"]), np.asarray(clean))
    np.testing.assert_array_equal(np.asarray(sent[0]), np.asarray(expert.perturb(clean, noise)))
    assert np.abs(np.asarray(sent[0] - rec["action"])).max() > 0.01
    _, rec = rollout.expert_step(single_sys, p, s, None)
    np.testing.assert_array_equal(np.asarray(sent[-1]), np.asarray(rec["action"]))


@pytest.mark.slow
def test_noise_off_is_the_noise_free_program(single_sys, monkeypatch):
    """With DART off the episode never perturbs (the same program as before noise existed); with it on it does."""
    called = []
    real = expert.perturb
    monkeypatch.setattr(expert, "perturb", lambda a, n: called.append(1) or real(a, n))
    episode = lambda ecfg: jax.eval_shape(lambda k: rollout.expert_episode(single_sys, k, 0, 3, ecfg),
                                          jax.random.PRNGKey(0))
    episode(expert.ExpertConfig.classic())
    episode(expert.ExpertConfig())
    assert not called
    episode(expert.ExpertConfig(dart_pos=0.01))
    assert called
    called.clear()  # the failure-detector rollout runs the same noisy demonstrator
    jax.eval_shape(lambda k: rollout_metrics.expert_episode(single_sys, k, 0, 3, expert.ExpertConfig(dart_pos=0.01),
                                                           metrics.MetricsConfig()), jax.random.PRNGKey(0))
    assert called


@pytest.mark.slow
def test_corrective_label_brings_a_drifted_arm_back(single_sys, state0, env_step):
    """Physically: 10 steps executing the plan + 3 cm leave both TCPs ~3 cm off the noise-free run;
    10 steps of the recorded (clean) actions after that bring them back to it within a few mm."""
    p = expert.plan(single_sys, state0, jax.random.PRNGKey(1), expert.ExpertConfig())
    act = jax.jit(lambda s: expert.action(single_sys, p, s))
    noise = jnp.zeros((2, 6)).at[:, 0].set(0.03)
    tcp = lambda s: np.asarray(s.obs["pose"]).reshape(2, 13)[:, :3]

    def run(noisy: bool):
        s, out = state0, []
        for t in range(20):
            s = env_step(single_sys, s, expert.perturb(act(s), noise) if noisy and t < 10 else act(s))
            out.append(tcp(s))
        return out[9], out[19]
    (clean10, clean20), (drift10, back20) = run(False), run(True)
    assert np.abs(drift10 - clean10)[:, 0].min() > 0.02
    assert np.abs(back20 - clean20).max() < 0.005


@pytest.mark.parametrize("kw", [dict(speed=0.0), dict(grasp_dwell=-0.1), dict(dwell_sigma=float("nan")),
                                dict(dart_pos=float("inf")), dict(dart_tau=0.0), dict(speed_jitter=1.0),
                                dict(release_dwell=True)])
def test_bad_expert_config_raises(kw):
    with pytest.raises(ValueError, match=f"ExpertConfig.{next(iter(kw))}="):
        expert.ExpertConfig(**kw)


def test_command_line_flags_build_the_config():
    p = argparse.ArgumentParser()
    expert.add_arguments(p)
    c = expert.from_arguments("four", p.parse_args(["--demonstrator", "classic", "--grasp-dwell", "0.4",
                                                    "--dart-pos", "0.01"]))
    assert c == dataclasses.replace(expert.ExpertConfig.classic("four"), grasp_dwell=0.4, dart_pos=0.01)
    assert expert.from_arguments("single", p.parse_args([])) == expert.ExpertConfig()
    with pytest.raises(SystemExit):  # the flag's declared range refuses it while parsing (cli.positive)
        p.parse_args(["--dart-tau", "-1"])
    with pytest.raises(ValueError, match="dart_tau=-1.0"):  # and the config itself, for values from elsewhere
        expert.ExpertConfig(dart_tau=-1.0)
    with pytest.raises(ValueError, match="demonstrator='human'"):
        expert.ExpertConfig.for_task("single", "human")

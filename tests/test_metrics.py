"""Failure classification (ptejax.sim.metrics) on constructed states, and the rollouts that carry it."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import env, metrics, scene
from ptejax.pte import executor
from ptejax.policies import act_policy
from ptejax.closedloop import rollout, rollout_metrics, sweep
from ptejax.sim.metrics import CLASSES, NEVER

MCFG = metrics.MetricsConfig(stall_s=1.5, conflict_s=0.5)  # short, so that a 2.25 s scene shows them
STEPS = 45
X = scene.BOX_X
SCENES = ("success", "wrong_box", "off_table", "in_the_air", "stalled", "conflict")


def _layout(name: str, colors):
    """Block centres (4, 3), yaws (4,) and start linear velocities (4, 3) of one constructed scene."""
    side = np.where(colors == env.BLUE, -1.0, 1.0)  # not swapped: yellow right, blue left
    table = np.array([[-0.21, -0.075], [-0.075, 0.07], [0.075, -0.075], [0.21, 0.07]])
    pos = np.concatenate([table, np.full((4, 1), 0.0126)], 1)
    vel = np.zeros((4, 3))
    if name in ("success", "wrong_box"):  # every block 2 cm above its box floor, two per box side by side
        slot = np.array([np.sum(side[:i] == side[i]) for i in range(4)])
        pos = np.stack([side * X + 0.04 * (1 - 2 * slot), np.zeros(4), np.full(4, 0.033)], 1)
        if name == "wrong_box":
            pos[0, 0] = -pos[0, 0]
    elif name == "off_table":
        pos[0] = [0.1, 0.32, 0.0126]
        vel[0] = [0.0, 1.5, 0.0]
    elif name == "in_the_air":
        pos[1] = [0.0, 0.05, 0.15]
    return pos, np.zeros(4), vel


def _targets(rest: jax.Array, name: str) -> jax.Array:
    """Hold the rest pose (26,), or (conflict) send both TCPs to 8 cm apart above the table centre."""
    a = rest.reshape(2, 13)
    if name == "conflict":
        a = a.at[0, :3].set(jnp.array([0.04, -0.1, 0.15])).at[1, :3].set(jnp.array([-0.04, -0.1, 0.15]))
    return a.reshape(26)


@pytest.fixture(scope="module")
def scenes(four_sys):
    """Final records of the constructed scenes: one jitted, vmapped program builds and runs them all."""
    colors = np.array([env.YELLOW, env.BLUE, env.YELLOW, env.BLUE])
    pos, yaw, vel = (np.stack(x).astype(np.float32) for x in zip(*(_layout(n, colors) for n in SCENES)))
    conflict = jnp.array([n == "conflict" for n in SCENES])

    @jax.jit
    def run(pos, yaw, vel, conflict):
        def one(pos, yaw, vel, conflict):
            state = env.reset(four_sys, jax.random.PRNGKey(0), 0)
            state = env.set_blocks(four_sys, state, pos, yaw, color=jnp.asarray(colors), vel=vel)
            target = jnp.where(conflict, _targets(state.target, "conflict"), state.target)

            def body(carry, _):
                s, m = carry
                s = env.step(four_sys, s, target)
                return (s, metrics.update(MCFG, four_sys, m, s)), None
            (s, m), _ = jax.lax.scan(body, (state, metrics.init(4)), None, length=STEPS)
            return rollout_metrics.record(four_sys, s, m)
        return jax.vmap(one)(pos, yaw, vel, conflict)
    out = jax.device_get(run(pos, yaw, vel, conflict))
    return {name: {k: v[i] for k, v in out.items()} for i, name in enumerate(SCENES)}


@pytest.mark.parametrize("name, cls", [("success", "success"), ("wrong_box", "colour_error"),
                                       ("off_table", "dropped_while_grasping"),
                                       ("in_the_air", "dropped_while_grasping"),
                                       ("stalled", "covariate_shift"), ("conflict", "covariate_shift")])
@pytest.mark.slow
def test_constructed_scene_class(scenes, name, cls):
    assert CLASSES[int(scenes[name]["class"])] == cls, {k: v for k, v in scenes[name].items()}


@pytest.mark.slow
def test_constructed_scene_flags(scenes):
    s = scenes
    assert bool(s["success"]["success"]) and int(s["success"]["n_sorted"]) == 4
    assert list(s["success"]["box"]) == [0, 1, 0, 1]  # yellow right (0), blue left (1)
    assert bool(s["wrong_box"]["colour_error"]) and int(s["wrong_box"]["n_wrong"]) == 1
    assert list(s["wrong_box"]["box"]) == [1, 1, 0, 1]
    assert bool(s["off_table"]["off_table"]) and not bool(s["off_table"]["stalled"])
    assert bool(s["in_the_air"]["grasp_drop"]) and not bool(s["in_the_air"]["off_table"])
    assert float(s["in_the_air"]["drop_s"]) < float(s["in_the_air"]["stall_s"])
    assert bool(s["stalled"]["stalled"]) and not bool(s["stalled"]["conflict"]) and not bool(s["stalled"]["grasp_drop"])
    assert float(s["stalled"]["stall_s"]) == pytest.approx(MCFG.stall_s + 0.05, abs=0.051)
    assert bool(s["conflict"]["conflict"]) and float(s["conflict"]["conflict_s"]) < float(s["conflict"]["stall_s"])
    for name in ("success", "wrong_box", "off_table", "in_the_air", "stalled"):
        assert not bool(s[name]["conflict"]), name
    for name in SCENES:
        assert not bool(s[name]["blowup"]), name


@pytest.mark.slow
@pytest.mark.e2e
def test_ejection_from_a_gripper_is_a_drop_not_a_blowup(four_sys):
    """A fast block that was just at a TCP was squeezed out (a drop), and what it hits too; elsewhere: a blow-up."""
    mcfg = metrics.MetricsConfig()

    @jax.jit
    def two_steps(start, vel, nan, hit=0.0):
        s0 = env.reset(four_sys, jax.random.PRNGKey(0), 0)
        tcp = s0.data.site_xpos[four_sys.idx.tcp_site[0]]
        rest = jnp.array([[-0.21, -0.075, 0.0126], [-0.075, 0.07, 0.0126], [0.075, -0.075, 0.0126]])
        pos0 = jnp.concatenate([jnp.where(start, tcp, jnp.array([0.21, 0.07, 0.0126]))[None], rest])
        s0 = env.set_blocks(four_sys, s0, pos0, jnp.zeros(4)).replace(t=jnp.int32(1))
        m1 = metrics.update(mcfg, four_sys, metrics.init(4), s0)
        pos1 = pos0.at[0].set(tcp + jnp.array([0.0, 0.2, 0.0]))  # 0.05 s later at 4 m/s
        vel1 = jnp.zeros((4, 3)).at[0, 1].set(vel).at[3, 0].set(hit)  # hit: block 3 (far off) fast too
        s1 = env.set_blocks(four_sys, s0, pos1, jnp.zeros(4), vel=vel1)
        s1 = s1.replace(t=jnp.int32(2), data=s1.data.replace(qvel=jnp.where(nan, jnp.nan, s1.data.qvel)))
        m2 = metrics.update(mcfg, four_sys, m1, s1)
        s2 = s1.replace(t=jnp.int32(3))  # still flying fast a step later
        m3 = metrics.update(mcfg, four_sys, m2, s2)
        return m1, m2, m3, rollout_metrics.record(four_sys, s2, m3)

    m1, m2, m3, rec = two_steps(True, 4.0, False)
    assert int(m1.near_t[0]) == 1 and bool((m1.near_t[1:] == NEVER).all())
    assert int(m2.eject_t[0]) == 2 and int(m2.drop_t) <= 2 and bool(m2.grasp_drop[0])
    assert int(m3.blowup_t) == NEVER and int(m3.eject_t[0]) == 2  # its flight is excused
    assert CLASSES[int(rec["class"])] == "dropped_while_grasping" and bool(rec["ejected"])
    assert float(rec["eject_s"]) == pytest.approx(2 * four_sys.cfg.ctrl_dt)
    _, m2, _, rec = two_steps(True, 4.0, False, hit=4.0)  # the block it hits is part of the ejection
    assert int(m2.eject_t[0]) == 2 and int(m2.eject_t[3]) == NEVER and int(m2.blowup_t) == NEVER
    _, m2, _, rec = two_steps(False, 4.0, False)  # nowhere near a gripper
    assert int(m2.blowup_t) == 2 and int(m2.eject_t[0]) == NEVER and CLASSES[int(rec["class"])] == "sim_error"
    _, m2, _, rec = two_steps(True, 0.5, False)  # slow: neither
    assert int(m2.blowup_t) == NEVER and int(m2.eject_t[0]) == NEVER
    _, m2, _, rec = two_steps(True, 4.0, True)  # non-finite physics is a blow-up wherever the block was
    assert int(m2.blowup_t) == 2 and CLASSES[int(rec["class"])] == "sim_error"


def _state(**kw) -> metrics.MetricsState:
    return metrics.init(4).replace(**{k: jnp.asarray(v) for k, v in kw.items()})


def test_classify_takes_the_first_failure():
    c = lambda m, ok=False: CLASSES[int(metrics.classify(m, jnp.array(ok)))]
    assert c(_state(), ok=True) == "success"
    assert c(_state(drop_t=30, stall_t=10), ok=True) == "success"
    assert c(_state()) == "timeout"
    assert c(_state(drop_t=30, stall_t=10)) == "covariate_shift"
    assert c(_state(drop_t=5, stall_t=10)) == "dropped_while_grasping"
    assert c(_state(conflict_t=7, drop_t=9)) == "covariate_shift"
    assert c(_state(wrong_since=jnp.array([NEVER, 40, NEVER, NEVER]), stall_t=50)) == "colour_error"
    assert c(_state(wrong_since=jnp.array([NEVER, 40, NEVER, NEVER]), stall_t=20)) == "covariate_shift"
    assert c(_state(drop_t=5, blowup_t=30)) == "sim_error"  # the record after a blow-up is not trusted
    assert c(_state(blowup_t=30), ok=True) == "success"


def test_progress_counts_each_arm_once():
    """A block lifted again by the same arm (a loop) is no progress; by the other arm (a handover) it is."""
    m = metrics.init(1)
    high = jnp.array([[0.0, 0.0, 0.10]])
    grab = lambda arm: jnp.array([[arm == 0, arm == 1]])
    none = jnp.zeros(1, bool)
    lifted, best, last = metrics._progress(metrics.MetricsConfig(), m, grab(0), high, none, jnp.int32(5))
    assert int(last) == 5
    m = m.replace(lifted_by=lifted, best_sorted=best, last_progress=last)
    _, _, last = metrics._progress(metrics.MetricsConfig(), m, grab(0), high, none, jnp.int32(9))
    assert int(last) == 5
    _, _, last = metrics._progress(metrics.MetricsConfig(), m, grab(1), high, none, jnp.int32(9))
    assert int(last) == 9
    _, _, last = metrics._progress(metrics.MetricsConfig(), m, grab(1), high * 0.1, none, jnp.int32(9))
    assert int(last) == 5  # held but not lifted above lift_z
    _, _, last = metrics._progress(metrics.MetricsConfig(), m, grab(0), high, jnp.ones(1, bool), jnp.int32(11))
    assert int(last) == 11  # a block newly sorted


@pytest.mark.slow
def test_frozen_once_done(four_sys):
    """After the env's outcome is final the detectors no longer change (like judge.update_metrics)."""
    @jax.jit
    def late_update(m):
        state = env.reset(four_sys, jax.random.PRNGKey(0), 0).replace(t=jnp.int32(10_000))
        return metrics.update(metrics.MetricsConfig(), four_sys, m, state)
    m = metrics.init(4).replace(last_progress=jnp.int32(3))
    assert int(late_update(m).stall_t) == 10_000  # not frozen: a stall since step 3
    m2 = late_update(m.replace(frozen=jnp.array(True)))
    assert int(m2.stall_t) == NEVER and int(m2.last_progress) == 3 and bool(m2.frozen)


def test_bad_config():
    with pytest.raises(ValueError, match="thresholds"):
        metrics.MetricsConfig(stall_s=0.0)


@pytest.mark.slow
@pytest.mark.e2e
def test_policy_episodes_carry_the_record(single_sys, shipped_policy):
    """The shipped policy on one layout: rollout_metrics gives rollout's own outcome plus the record."""
    params, cfg, norm = shipped_policy
    spec = act_policy.ACTPolicy(cfg)
    n = len(jax.devices())
    keys = sweep.episode_keys(0, np.zeros(n, int))  # the sweep's episode 0: sorted at 6.85 s on a CPU run
    lanes = executor.lanes(np.zeros(n, int), 0.05)
    out = rollout_metrics.policy_episodes(single_sys, spec, params, norm, keys, np.zeros(n, int), lanes, 160, MCFG)
    ref = rollout.policy_episodes(single_sys, spec, params, norm, keys, np.zeros(n, int), lanes, 160)
    assert out["class"].shape == (n,) and out["box"].shape == (n, 1)
    for k in ("success", "success_time", "failure", "sorted", "wrong", "dropped", "ensemble_ok"):
        np.testing.assert_array_equal(np.asarray(out[k]), np.asarray(ref[k]), err_msg=k)
    assert bool(ref["success"].all())  # the trained policy sorts this block within 8 s
    assert int(out["class"][0]) == CLASSES.index("success") and int(out["env_failure"][0]) == 0


def test_outcome_row_against_numpy():
    rng = np.random.default_rng(1)
    n = 40
    out = {"success": rng.random(n) < 0.7, "success_time": rng.normal(7, 1, n), "failure": rng.integers(0, 5, n),
           "placed": rng.random(n) < 0.5, "placed_time": rng.normal(7.5, 1, n)}
    out["failure"][out["success"]] = 0
    sel = np.arange(n) % 4 == 1
    row = metrics.outcome_row(out, sel)
    ok = out["success"] & sel
    assert row["episodes"] == 10 and row["success"] == pytest.approx(ok.sum() / 10)
    assert row["mean_time_s"] == pytest.approx(out["success_time"][ok].mean())
    assert row["std_time_s"] == pytest.approx(out["success_time"][ok].std())
    assert row["failures"] == {k: int(((out["failure"] == i) & sel).sum()) for i, k in enumerate(env.FAILURES) if i}
    placed = out["placed"] & sel
    assert row["placed"] == pytest.approx(placed.sum() / 10)
    assert row["mean_placed_time_s"] == pytest.approx(out["placed_time"][placed].mean())
    none = metrics.outcome_row({k: v[:0] for k, v in out.items() if "placed" not in k})
    assert none["episodes"] == 0 and none["mean_time_s"] is None and "placed" not in none


def test_merge_pools_like_the_concatenated_episodes():
    """Two runs' result tables merged give the counts, mean and std of all their episodes together."""
    rng = np.random.default_rng(0)
    runs = [rng.normal(34, 7, size=n) for n in (30, 50)]  # success times of two runs
    places = [rng.normal(35, 7, size=n) for n in (20, 40)]  # placed times
    results = []
    for i, (t, pt) in enumerate(zip(runs, places)):
        eps = 32 if i == 0 else 64
        cond = {"episodes": eps, "success": len(t) / eps, "mean_time_s": float(t.mean()),
                "failures": {"dropped": 1 + i, "wrong_box": 0, "timeout": 1},
                "placed": len(pt) / eps, "mean_placed_time_s": float(pt.mean()), "std_placed_time_s": float(pt.std())}
        results.append({"task": "four", "episodes": eps, "success": cond["success"], "mean_time_s": cond["mean_time_s"],
                        "std_time_s": float(t.std()), "bad_action": 0, "wall_s_incl_compile": 1.0, "device": "cpu",
                        "placed": cond["placed"], "mean_placed_time_s": cond["mean_placed_time_s"],
                        "std_placed_time_s": cond["std_placed_time_s"], "conditions": {"basic": cond}})
    (r,) = metrics.merge_results(results)
    both, pboth = np.concatenate(runs), np.concatenate(places)
    assert r["episodes"] == 96 and r["successes"] == 80 and r["failures"] == {"dropped": 3, "wrong_box": 0, "timeout": 2}
    np.testing.assert_allclose([r["mean_time_s"], r["std_time_s"]], [both.mean(), both.std()], rtol=1e-9)
    assert r["n_placed"] == 60 and r["placed"] == pytest.approx(60 / 96)
    np.testing.assert_allclose([r["mean_placed_time_s"], r["std_placed_time_s"]], [pboth.mean(), pboth.std()], rtol=1e-9)
    assert r["conditions"]["basic"]["successes"] == 80 and "std_time_s" not in r["conditions"]["basic"]
    old = [{k: v for k, v in res.items() if "placed" not in k} for res in results]  # files from before `placed`
    assert "placed" not in metrics.merge_results(old)[0]

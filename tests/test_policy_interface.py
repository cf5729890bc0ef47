"""The policy interface: a policy added in this file alone runs in the closed loop, and ACT through the interface
acts as act.infer called directly. Each rollout is replayed step by step from its own records: the policy's
chunk from the observations it saw, the executor's selection, the env's sanitising, compared with what the env
executed."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import env
from ptejax.pte import executor
from ptejax.policies import act, act_policy, base, perceive
from ptejax.closedloop import rollout

STEPS, FS = 5, [0, 2]


@dataclasses.dataclass(frozen=True)
class MLPChunk:
    """A plain MLP chunk policy: the pose and state at t-1 and t -> a chunk of poses near the pose at t. Its state
    counts its calls and keeps a draw of this step's key (so the test sees the key it was given)."""

    state_dim: int
    chunk: int = 4
    hidden: int = 16
    reads = ("pose", "state")

    def init_state(self, ecfg):
        return {"calls": jnp.zeros((), jnp.int32), "draw": jnp.zeros(())}

    def infer(self, params, norm, obs, state, *, key):
        speed = 50.0 * (obs["pose"][1] - obs["pose"][0])  # scaled up: the arms move ~mm a step
        x = jnp.concatenate([obs["pose"][1], speed, (obs["state"][1] - norm["mean"]) / norm["std"]])
        h = jnp.tanh(x @ params["w1"] + params["b1"])
        chunk = obs["pose"][1] + 0.02 * jnp.tanh(h @ params["w2"]).reshape(self.chunk, 26)
        return chunk, {"calls": state["calls"] + 1, "draw": jax.random.uniform(key)}


base.register("mlp_chunk_test", MLPChunk)


def mlp_reference(params, norm, prev, cur, k):
    """MLPChunk's chunk in NumPy, from the two observation steps."""
    x = np.concatenate([cur["pose"], 50.0 * (cur["pose"] - prev["pose"]), (cur["state"] - norm["mean"]) / norm["std"]])
    h = np.tanh(x @ params["w1"] + params["b1"])
    return cur["pose"] + 0.02 * np.tanh(h @ params["w2"]).reshape(k, 26)


@dataclasses.dataclass(frozen=True)
class Record(rollout.Hook):
    """Per step: what the policy saw (carry.prev after the step is the step's own view), the env's target, its state."""

    def update(self, world, h, carry):
        return h, {"seen": carry.prev, "target": carry.state.target, "policy": carry.policy}


def replay(out, chunk_of, k: int):
    """The executed targets (B, T, 26) the records imply: each step's chunk from the views at t-1 and t (the first
    step's t-1 is the reset), the executor's selection on the lane, the env's sanitising."""
    seen, lanes = jax.tree.map(np.asarray, out["trace"]["seen"]), executor.lanes(np.array(FS), 0.05)
    select = jax.jit(executor.select)
    targets = np.zeros(out["trace"]["target"].shape, np.float32)
    for b in range(len(FS)):
        lane, sel = jax.tree.map(lambda x: x[b], lanes), executor.init(k)
        for t in range(STEPS):
            view = lambda s: {key: v[b, max(s, 0)] for key, v in seen.items()}
            sel, a, ok = select(sel, jnp.asarray(chunk_of(view(t - 1), view(t)), jnp.float32), lane)
            assert bool(ok)
            targets[b, t] = np.asarray(env.sanitize(a, jnp.zeros(26))[0])
    return targets


@pytest.fixture(scope="module")
def mlp():
    """An MLPChunk policy for the single-block env, its params and state normalisation."""
    s = env.EnvConfig(task="single").state_dim
    policy = MLPChunk(state_dim=s)
    k1, k2 = jax.random.split(jax.random.PRNGKey(4))
    params = {"w1": np.asarray(jax.random.normal(k1, (52 + s, 16)), np.float32) * 0.2, "b1": np.zeros(16, np.float32),
              "w2": np.asarray(jax.random.normal(k2, (16, policy.chunk * 26)), np.float32) * 0.2}
    norm = {"mean": np.full(s, 0.1, np.float32), "std": np.full(s, 0.5, np.float32)}
    return policy, params, norm


@pytest.mark.slow  # one closed-loop compile
def test_a_policy_added_in_one_file_runs_in_the_closed_loop(single_sys, mlp):
    policy, params, norm = mlp
    keys = jax.random.split(jax.random.PRNGKey(0), len(FS))
    out = rollout.policy_episodes(single_sys, policy, params, norm, keys, np.zeros(len(FS), int),
                                  executor.lanes(np.array(FS), 0.05), STEPS, hook=Record())
    want = replay(out, lambda prev, cur: mlp_reference(params, norm, prev, cur, policy.chunk), policy.chunk)
    np.testing.assert_allclose(out["trace"]["target"], want, rtol=1e-5, atol=1e-5)
    assert np.abs(np.diff(want, axis=1)).max() > 1e-3  # the targets move: nothing compared is constant
    np.testing.assert_array_equal(out["trace"]["policy"]["calls"], np.tile(np.arange(1, STEPS + 1), (len(FS), 1)))
    # each step's key: fold_in(fold_in(episode key, rollout.POLICY_STREAM), t), per episode
    draws = [[float(jax.random.uniform(jax.random.fold_in(jax.random.fold_in(k, rollout.POLICY_STREAM), t)))
              for t in range(STEPS)] for k in keys]
    np.testing.assert_allclose(out["trace"]["policy"]["draw"], draws, rtol=1e-6)
    assert len(set(np.ravel(draws))) == len(FS) * STEPS


@pytest.mark.slow  # one closed-loop compile
def test_act_through_the_interface_acts_as_act_infer(single_sys, tiny_policy):
    params, cfg, norm = tiny_policy
    keys = jax.random.split(jax.random.PRNGKey(1), len(FS))
    out = rollout.policy_episodes(single_sys, act_policy.ACTPolicy(cfg), params, norm, keys, np.zeros(len(FS), int),
                                  executor.lanes(np.array(FS), 0.05), STEPS, hook=Record())
    infer = jax.jit(lambda prev, cur: act.infer(params, cfg, norm, base.history(prev, cur)))
    want = replay(out, lambda prev, cur: np.asarray(infer(prev, cur)), cfg.chunk)
    np.testing.assert_allclose(out["trace"]["target"], want, rtol=1e-5, atol=1e-5)
    assert np.abs(np.diff(want, axis=1)).max() > 1e-3


def test_act_policy_is_act_infer(tiny_policy):
    """One step: the interface's chunk is act.infer's, bit for bit; what it reads is what its config reads."""
    params, cfg, norm = tiny_policy
    policy = act_policy.ACTPolicy(cfg)
    assert (policy.reads, policy.chunk, policy.env_images) == (("pose", "state"), cfg.chunk, cfg.env_images)
    rng = np.random.default_rng(0)
    obs = {"pose": rng.normal(size=(2, 26)).astype(np.float32), "state": rng.normal(size=(2, cfg.state_dim)).astype(np.float32)}
    chunk, state = jax.jit(lambda o: policy.infer(params, norm, o, policy.init_state(None), key=jax.random.PRNGKey(0)))(obs)
    np.testing.assert_array_equal(chunk, jax.jit(lambda o: act.infer(params, cfg, norm, o))(obs))
    assert state == () and chunk.shape == (cfg.chunk, 26)


def test_the_registry_knows_each_kind_and_refuses_strangers(single_sys, mlp):
    policy, params, norm = mlp
    assert base.get("act") is act_policy.ACTPolicy and base.get("perceive") is perceive.Perceive
    assert base.get("mlp_chunk_test") is MLPChunk and base.name(policy) == "mlp_chunk_test"
    with pytest.raises(ValueError, match="policy kind 'mlp' is not registered"):
        base.get("mlp")
    with pytest.raises(ValueError, match="registered already, as MLPChunk"):
        base.register("mlp_chunk_test", dict)

    @dataclasses.dataclass(frozen=True)
    class Unlisted(MLPChunk):
        pass

    run = lambda p: rollout.policy_episodes(single_sys, p, params, norm, jax.random.split(jax.random.PRNGKey(0), 2),
                                            np.zeros(2, int), executor.lanes(np.array(FS), 0.05), STEPS)
    with pytest.raises(ValueError, match="Unlisted: not a registered policy kind"):
        run(Unlisted(state_dim=policy.state_dim))
    with pytest.raises(ValueError, match=r"f values \[4\] are outside the allowed range \[0, 4\)"):
        rollout.policy_episodes(single_sys, policy, params, norm, jax.random.split(jax.random.PRNGKey(0), 2),
                                np.zeros(2, int), executor.lanes(np.array([0, 4]), 0.05), STEPS)  # its own chunk


def test_perceive_policy_wraps_only_when_it_holds_or_tracks():
    from ptejax.policies import track
    cfg = act.preset("tiny", use_images=False, state_dim=8, state_from_images=True, image_hw=(16, 16))
    assert perceive.policy(cfg) == act_policy.ACTPolicy(cfg)  # as it is: the composed model itself
    held = perceive.policy(cfg, hold=0.03)
    assert isinstance(held, perceive.Perceive) and held.policy == act_policy.ACTPolicy(perceive.inner(cfg))
    assert (held.reads, held.chunk, held.env_images) == (("pose", "images"), cfg.chunk, cfg.env_images)
    state = perceive.policy(cfg, track=track.TrackConfig()).init_state(env.EnvConfig(task="four"))
    assert state["track"].anchor.shape == (4, env.BLOCK_FEATURES) and state["policy"] == ()
    blind = act_policy.ACTPolicy(act.preset("tiny", use_state=False, image_hw=(16, 16)))  # pose and images only
    with pytest.raises(ValueError, match=r"reads \('pose', 'images'\): the policy a perceive-then-act one wraps"):
        perceive.Perceive(blind, cfg)


@pytest.mark.slow  # one env.reset compile
def test_the_c_simulator_baseline_steps_a_registered_policy(single_sys, reset, mlp):
    """cpu_sim.run_policy, MuJoCo's C simulator in a Python loop, runs the MLP through the same interface."""
    from ptejax.closedloop import cpu_sim
    policy, params, norm = mlp
    model, idx = cpu_sim.make(single_sys.cfg)
    sim = cpu_sim.from_state(model, idx, single_sys.cfg, reset(single_sys, jax.random.PRNGKey(0), 0))
    before = cpu_sim.observe(sim)["pose"]
    out = cpu_sim.run_policy(sim, policy, params, norm, jax.tree.map(lambda x: x[0], executor.lanes(np.array([0]), 0.05)), 3)
    assert out["ok"] and np.abs(out["obs"]["pose"] - before).max() > 1e-4

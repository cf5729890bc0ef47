"""The sequential baseline's C simulation against the MJX env: same observations, same controlled motion."""
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.sim import env
from ptejax.closedloop import cpu_sim


@pytest.fixture(scope="module")
def start(single_sys):
    state = jax.jit(env.reset)(single_sys, jax.random.PRNGKey(3), 1)
    model, idx = cpu_sim.make(single_sys.cfg)
    return state, model, idx


@pytest.mark.slow
def test_observation_matches_the_env(single_sys, start):
    state, model, idx = start
    obs = cpu_sim.observe(cpu_sim.from_state(model, idx, single_sys.cfg, state))
    np.testing.assert_allclose(obs["pose"], np.asarray(state.obs["pose"]), atol=1e-5)
    np.testing.assert_allclose(obs["state"], np.asarray(state.obs["state"]), atol=1e-5)


@pytest.mark.slow
def test_controlled_motion_matches_the_env(single_sys, env_step, start):
    """Reach 6 cm across and 5 cm down while closing the right gripper: C + NumPy controller vs MJX + JAX."""
    state, model, idx = start
    sim = cpu_sim.from_state(model, idx, single_sys.cfg, state)
    action = np.asarray(state.target).copy()
    action[:3] += [0.06, 0.0, -0.05]
    action[12] = 0.6
    for _ in range(8):
        state = env_step(single_sys, state, jnp.asarray(action, jnp.float32))
        cpu_sim.step(sim, action)
    obs = cpu_sim.observe(sim)
    moved = np.linalg.norm(obs["pose"][:3] - np.asarray(start[0].obs["pose"][:3]))
    assert moved > 0.03  # the arm really moved
    np.testing.assert_allclose(obs["pose"], np.asarray(state.obs["pose"]), atol=2e-3)
    np.testing.assert_allclose(sim.q_ref, np.asarray(state.q_ref), atol=2e-3)
    np.testing.assert_allclose(obs["state"], np.asarray(state.obs["state"]), atol=1e-3)


def test_sanitize_matches_the_env():
    a = np.asarray(jax.random.normal(jax.random.PRNGKey(0), (26,)))
    prev = np.zeros(26)
    want, _ = env.sanitize(jnp.asarray(a), jnp.asarray(prev))
    np.testing.assert_allclose(cpu_sim.sanitize(a, prev), np.asarray(want), atol=1e-5)
    bad = a.copy()
    bad[4] = np.nan
    np.testing.assert_array_equal(cpu_sim.sanitize(bad, np.asarray(want)), cpu_sim.sanitize(np.asarray(want), prev))

"""Shared fixtures: compiled env functions are expensive on CPU, so compile each once per session."""
import os
from pathlib import Path

import pytest

# The suite's batches are small (<= 16 envs), below where XLA's CPU runtime deadlocked with two threads
# (ptejax/util/cpu.py), so the tests keep every CPU unless PTEJAX_CPU_THREADS=1 asks for the entry points' pinning.
os.environ.setdefault("PTEJAX_CPU_THREADS", "all")
from ptejax.util import cpu  # noqa: E402

cpu.pin_if_cpu_only()  # before JAX starts its backend

# JAX's persistent compilation cache only on request (PTEJAX_TEST_CACHE=DIR, for warm local reruns): writing
# some CPU executables into it crashed a cold CI run. Subprocesses of the tests inherit it through the env.
if os.environ.get("PTEJAX_TEST_CACHE"):
    os.environ["JAX_COMPILATION_CACHE_DIR"] = os.environ["PTEJAX_TEST_CACHE"]
    os.environ.setdefault("JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS", "1")

import jax  # noqa: E402
import jax.numpy as jnp  # noqa: E402


@pytest.fixture(scope="session")
def single_sys():
    from ptejax.sim import env
    return env.make(env.EnvConfig(task="single"))


@pytest.fixture(scope="session")
def four_sys():
    from ptejax.sim import env
    return env.make(env.EnvConfig(task="four"))


@pytest.fixture(scope="session")
def reset():
    """One jitted env.reset (key and condition traced): eager MJX runs op by op and took minutes on CPU."""
    from ptejax.sim import env
    return jax.jit(lambda world, key, condition=None: env.reset(world, key, None if condition is None else
                                                              jnp.int32(condition)))


@pytest.fixture(scope="session")
def resets():
    """reset vmapped over keys: (world, keys (B, 2), condition) -> B states; one compile per batch size."""
    from ptejax.sim import env
    return jax.jit(jax.vmap(lambda world, key, condition: env.reset(world, key, condition), in_axes=(None, 0, None)))


@pytest.fixture(scope="session")
def set_blocks():
    """One jitted env.set_blocks (eager, its mjx.forward compiled op by op: ~2 min on CPU)."""
    from ptejax.sim import env
    return jax.jit(env.set_blocks)


@pytest.fixture(scope="session")
def env_step():
    """One jitted env.step shared by every test (one compile per task)."""
    from ptejax.sim import env
    return jax.jit(env.step)


@pytest.fixture(scope="session")
def moving_states(single_sys, reset, env_step):
    """A single-block reset (lights off, boxes swapped) and three steps of the right arm moving: render tests' states."""
    state = reset(single_sys, jax.random.PRNGKey(3), 3)
    action = state.target.at[0:3].add(jnp.array([0.05, 0.05, 0.05]))
    out = [state]
    for _ in range(3):
        out.append(env_step(single_sys, out[-1], action))
    return out


@pytest.fixture(scope="session")
def shipped_policy():
    """The shipped state-only policy (params, act_cfg, norm): a trained policy whose episodes really move."""
    from ptejax.policies import saved
    return saved.load(Path(__file__).resolve().parent.parent / "assets" / "policy")


@pytest.fixture(scope="session")
def tiny_policy():
    """A random tiny state-only policy (params, act_cfg, norm) for the single-block env."""
    import jax.numpy as jnp
    from ptejax.sim import env
    from ptejax.policies import act
    cfg = act.preset("tiny", use_images=False, state_dim=env.EnvConfig().state_dim)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in
            (("pose", 26), ("state", cfg.state_dim), ("action", 26))}
    return act.init(jax.random.PRNGKey(0), cfg), cfg, norm

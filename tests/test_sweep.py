"""The f-sweep rollout end to end on CPU: tiny policy, few steps, the same code path as on the GPU."""
import json
import os
import subprocess
import sys
import textwrap

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax import act, ensemble, env, rollout

STEPS = 6
SCRIPT = textwrap.dedent("""
    import json, sys
    import jax, jax.numpy as jnp, numpy as np
    jax.config.update("jax_compilation_cache_dir", sys.argv[1])
    from ptejax import act, env, rollout
    cfg = act.preset("tiny", use_images=False, state_dim=env.EnvConfig().state_dim)
    params = act.init(jax.random.PRNGKey(0), cfg)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in
            (("pose", 26), ("state", cfg.state_dim), ("action", 26))}
    sys_ = env.make(env.EnvConfig(task="single"))
    spec = rollout.PolicySpec(act_cfg=cfg)
    fs = np.array([0, 0, 10, 10]); keys = jax.random.split(jax.random.PRNGKey(1), 4)
    out = rollout.policy_episodes(sys_, spec, params, norm, keys, np.arange(4) % 4, fs, np.full(4, 0.05), STEPS)
    print("RESULT", json.dumps({k: np.asarray(v).tolist() for k, v in out.items()
                                if k in ("success", "failure", "f", "ensemble_ok")}
                               | {"n_devices": len(jax.devices()), "qsum": float(np.asarray(out["success_time"]).sum())}))
""").replace("STEPS", str(STEPS))


def _run(tmp_path, n_devices):
    """Run the sweep script in a fresh process with n forced host devices; return its RESULT."""
    env_vars = dict(os.environ, XLA_FLAGS=f"--xla_force_host_platform_device_count={n_devices}",
                    JAX_PLATFORMS="cpu")
    cache = os.path.join(os.path.dirname(os.path.dirname(__file__)), ".jax_cache")
    res = subprocess.run([sys.executable, "-c", SCRIPT, cache], capture_output=True, text=True, env=env_vars,
                         timeout=900)
    assert res.returncode == 0, res.stderr[-3000:]
    line = [l for l in res.stdout.splitlines() if l.startswith("RESULT")][-1]
    return json.loads(line[len("RESULT "):])


def test_sharded_sweep_matches_single_device(tmp_path):
    one = _run(tmp_path, 1)
    four = _run(tmp_path, 4)
    assert one["n_devices"] == 1 and four["n_devices"] == 4
    for k in ("success", "failure", "f", "ensemble_ok"):
        assert one[k] == four[k], k
    assert one["f"] == [0, 0, 10, 10] and all(one["ensemble_ok"])


@pytest.fixture(scope="module")
def tiny():
    cfg = act.preset("tiny", use_images=False, state_dim=env.EnvConfig().state_dim)
    params = act.init(jax.random.PRNGKey(0), cfg)
    norm = {k: {"mean": jnp.zeros(d), "std": jnp.ones(d)} for k, d in
            (("pose", 26), ("state", cfg.state_dim), ("action", 26))}
    return cfg, params, norm


def test_same_seed_same_result_and_f_checked(single_sys, tiny):
    cfg, params, norm = tiny
    spec = rollout.PolicySpec(act_cfg=cfg)
    keys = jax.random.split(jax.random.PRNGKey(1), 4)
    run = lambda: rollout.policy_episodes(single_sys, spec, params, norm, keys, np.arange(4) % 4,
                                          np.array([0, 0, 10, 10]), np.full(4, 0.05), STEPS)
    a, b = run(), run()
    for k in a:
        np.testing.assert_array_equal(np.asarray(a[k]), np.asarray(b[k]))
    with pytest.raises(ValueError, match=r"f values \[0, 25\]: allowed \[0, 25\)"):
        rollout.policy_episodes(single_sys, spec, params, norm, keys, np.zeros(4, int), np.array([0, 0, 25, 25]),
                                np.full(4, 0.05), STEPS)


def test_grip_offset_takes_grippers_from_its_own_f(tiny):
    """f = [10, 0]: the poses are the f = 10 ensemble, the two grip channels the f = 0 one."""
    cfg = tiny[0]
    spec = rollout.PolicySpec(act_cfg=cfg)
    chunks = jax.random.uniform(jax.random.PRNGKey(3), (6, cfg.chunk, 26))
    ens_a = ens_b = ens_c = ensemble.init(cfg.chunk, 26)
    for c in chunks:
        ens_a, a, _ = rollout.ensembled_action(spec, ens_a, c, jnp.array([10, 0]), 0.05)
        ens_b, pose_ref, _ = rollout.ensembled_action(spec, ens_b, c, 10, 0.05)
        ens_c, grip_ref, _ = rollout.ensembled_action(spec, ens_c, c, 0, 0.05)
    grips = [12, 25]
    np.testing.assert_allclose(np.delete(np.asarray(a), grips), np.delete(np.asarray(pose_ref), grips))
    np.testing.assert_allclose(np.asarray(a)[grips], np.asarray(grip_ref)[grips])
    assert not np.allclose(np.asarray(pose_ref)[grips], np.asarray(grip_ref)[grips])

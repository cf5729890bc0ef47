"""Several processes as one program, on the CPU: 2 processes x 2 devices against 1 process x 4 devices.

The children run `python -m ptejax.checks.distributed_check` (ptejax/checks/distributed_check.py) under a local
coordinator on a free port; each writes what it holds after `distributed.gather`, so the tests see
that every process has all lanes, and that they equal the one-process run's, value for value.
"""
import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ptejax.util import distributed
from ptejax.checks import distributed_check

ROOT = Path(__file__).resolve().parent.parent
TIMEOUT_S = 1800  # per launch: each process compiles the rollout itself, up to ~15 min on a loaded 2-core CPU


def test_settings_from_the_environment():
    assert distributed.settings({}) is None and distributed.initialize({}) is False
    env = {"JAX_COORDINATOR_ADDRESS": "h0:1234", "JAX_NUM_PROCESSES": "2", "JAX_PROCESS_ID": "1"}
    assert distributed.settings(env) == {"coordinator_address": "h0:1234", "num_processes": 2, "process_id": 1}
    with pytest.raises(ValueError, match="JAX_PROCESS_ID is not"):
        distributed.settings({**env, "JAX_PROCESS_ID": ""})
    with pytest.raises(ValueError, match=r"JAX_NUM_PROCESSES=2, JAX_PROCESS_ID=2: allowed"):
        distributed.settings({**env, "JAX_PROCESS_ID": "2"})
    with pytest.raises(ValueError, match="must be integers"):
        distributed.settings({**env, "JAX_NUM_PROCESSES": "two"})
    with pytest.raises(ValueError, match="allowed host:port"):
        distributed.settings({**env, "JAX_COORDINATOR_ADDRESS": "h0"})


def test_one_process_helpers_are_the_plain_ones():
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    n = jax.device_count()
    assert all((k + distributed.pad_to_devices(k)) % n == 0 and distributed.pad_to_devices(k) < n for k in range(1, 9))
    assert distributed.is_main() and distributed.any_process(True) and not distributed.any_process(False)
    mesh = distributed.mesh("data")
    x = distributed.put_lanes({"a": np.arange(2 * n, dtype=np.float64)}, NamedSharding(mesh, P("data")))
    assert x["a"].dtype == np.float32 and len(x["a"].sharding.device_set) == n
    back = distributed.gather(x)
    assert isinstance(back["a"], np.ndarray) and np.array_equal(back["a"], np.arange(2 * n))


def test_limit_devices_keeps_the_first_n():
    code = "from ptejax.util import distributed; import jax; distributed.limit_devices(2); print(jax.devices())"
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=4", "JAX_PLATFORMS": "cpu",
           "PYTHONPATH": str(ROOT)}
    res = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[CpuDevice(id=0), CpuDevice(id=1)]"
    with pytest.raises(ValueError, match="n = 0 devices"):
        distributed.limit_devices(0)


def test_scaling_table_speedup_and_efficiency(tmp_path):
    """benchmarks/scaling_table.py on constructed bench JSONs: speed-up and efficiency against 1 device."""
    sweep = lambda lanes, sps: {"device": "X x 1", "sweep": {"lanes": lanes, "closed_loop_steps_per_s": sps,
                                                            "run_s": 1.0, "first_call_s": 9.0}}
    train = lambda batch, sps, n: {"batch": batch, "samples_per_s": sps, "step_ms": 10.0, "compile_s": 5.0,
                                   "device_kind": "X", "devices": n}
    runs = {"sweep_total_1": sweep(64, 100.0), "sweep_total_4": sweep(64, 300.0), "sweep_per_1": sweep(64, 100.0),
            "sweep_per_4": sweep(256, 380.0), "train_total_2": train(32, 150.0, 2), "train_total_1": train(32, 100.0, 1),
            "notes": {}}
    for name, res in runs.items():
        (tmp_path / f"{name}.json").write_text(json.dumps(res))
    res = subprocess.run([sys.executable, str(ROOT / "benchmarks" / "scaling_table.py"), str(tmp_path)],
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr[-2000:]
    with open(tmp_path / "scaling.csv") as f:
        rows = {(r["bench"], r["mode"], int(r["devices"])): r for r in csv.DictReader(f)}
    assert sorted(rows) == [("sweep", "per", 1), ("sweep", "per", 4), ("sweep", "total", 1), ("sweep", "total", 4),
                            ("train", "total", 1), ("train", "total", 2)]
    assert float(rows["sweep", "total", 4]["speedup"]) == 3.0 and float(rows["sweep", "total", 4]["efficiency"]) == 0.75
    assert float(rows["sweep", "per", 4]["efficiency"]) == 0.95 and float(rows["sweep", "per", 4]["work_per_device"]) == 64
    assert float(rows["train", "total", 2]["efficiency"]) == 0.75


def test_a_failing_child_reports_its_stderr():
    # the first to fail is reported with its stderr; the other may be killed before it fails too (a loaded CPU)
    with pytest.raises(RuntimeError, match=r"(?s)a process failed.*process [01] \(exit 2\) stderr:.*invalid choice"):
        distributed_check.spawn_local(["no-such-check", "--out", "x"], 2, 1, timeout_s=120)


def test_a_stuck_run_is_killed_at_its_timeout(tmp_path):
    with pytest.raises(RuntimeError, match="timed out after 1 s"):
        distributed_check.spawn_local(["sweep", "--out", tmp_path], 2, 2, timeout_s=1)


def _launch(check, tmp_path, processes, devices):
    """Run a check as `processes` x `devices`; return each process's results."""
    out = tmp_path / f"{processes}x{devices}"
    distributed_check.spawn_local([check, "--out", out], processes, devices, TIMEOUT_S, env=dict(os.environ))
    return [dict(np.load(out / f"{check}_p{i}.npz")) for i in range(processes)]


def _same(a: dict, b: dict, rtol=0.0, atol=0.0, skip=("n_processes",)):
    """Every entry equal: floats to the tolerance (exactly by default), the rest exactly."""
    assert sorted(a) == sorted(b)
    for k in sorted(set(a) - set(skip)):
        if np.issubdtype(a[k].dtype, np.floating) and (rtol or atol):
            np.testing.assert_allclose(a[k], b[k], rtol=rtol, atol=atol, err_msg=k)
        else:
            np.testing.assert_array_equal(a[k], b[k], err_msg=k)


@pytest.mark.slow
@pytest.mark.e2e
def test_sweep_two_processes_equal_one(tmp_path):
    """Every lane's outcome and last pose and state: the same on both processes and as one 4-device process."""
    one, = _launch("sweep", tmp_path, 1, 4)
    two = _launch("sweep", tmp_path, 2, 2)
    assert int(one["n_processes"]) == 1 and all(int(r["n_processes"]) == 2 for r in two)
    assert all(int(r["n_devices"]) == 4 for r in [one, *two])
    assert np.array_equal(two[0]["pad"], -np.arange(1, 9) % 4)  # padded to all 4 devices, not the 2 local ones
    lanes = distributed_check.LANES
    assert np.array_equal(one["f"], distributed_check.F_PAIRS) and np.array_equal(one["condition"], np.arange(lanes) % 4)
    assert one["last_pose"].shape == (lanes, 26) and one["ensemble_ok"].all()
    assert len(np.unique(one["last_pose"].round(4), axis=0)) == lanes  # lanes differ: a misplaced one would show
    _same(two[0], two[1])  # both processes hold all lanes
    _same(one, two[0])  # exact: each lane ran the same program on a device of its own


@pytest.mark.slow
@pytest.mark.e2e
def test_train_two_processes_equal_one(tmp_path):
    """Three steps of train.fit (gradients all-reduced across processes): the same losses and parameters."""
    one, = _launch("train", tmp_path, 1, 4)
    two = _launch("train", tmp_path, 2, 2)
    assert one["loss_gradnorm"].shape == (3, 2) and np.isfinite(one["loss_gradnorm"]).all()
    assert float(one["moved"]) > 1e-3  # the steps moved the parameters, well past the tolerance below
    _same(two[0], two[1])
    # Gloo and the in-process all-reduce sum the 4 devices' gradients in another order (see train_check).
    _same(one, two[0], rtol=1e-5, atol=1e-6)
    assert (tmp_path / "2x2" / "run_p1" / "ckpt" / "ckpt.npz").exists()

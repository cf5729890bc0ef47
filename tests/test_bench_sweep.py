"""benchmarks/bench_sweep.py: its ratios on constructed timings, its multi-process C-simulator driver, its C-loop images."""
import argparse
import importlib
from pathlib import Path

import jax
import numpy as np
import pytest

from ptejax.sim import env
from ptejax.closedloop import cpu_sim

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def bench(monkeypatch):
    """The script as the module `bench_sweep` (importable by name: its spawned processes import it again)."""
    monkeypatch.syspath_prepend(str(ROOT / "benchmarks"))
    return importlib.import_module("bench_sweep")


def test_ratios_for_the_sweeps_job(bench):
    sweep = {"lanes": 100, "steps": 20, "closed_loop_steps_per_s": 1000.0, "first_call_s": 10.0}  # a 2,000-step job
    c1 = {"procs": 1, "closed_loop_steps_per_s": 10.0, "compile_s": 5.0}
    cn = {"procs": 4, "closed_loop_steps_per_s": 40.0, "compile_s": 8.0}
    r, say = bench.ratios(sweep, c1, cn, "a 4-core host")
    assert r == {"ratio_vs_c_sim_1proc_run_only": 100.0, "ratio_vs_c_sim_1proc_with_compile": (5 + 200) / 10,
                 "ratio_vs_c_sim_Nproc_run_only": 25.0, "ratio_vs_c_sim_Nproc_with_compile": (8 + 50) / 10}
    assert set(say) == set(r) and "4 C-simulator processes at once on a 4-core host" in say["ratio_vs_c_sim_Nproc_run_only"]


@pytest.mark.slow
def test_two_processes_run_their_steps(bench, single_sys, reset):
    """Two spawned C-simulator processes, 3 steps each, each on its own episode: 6 steps in the aggregate."""
    starts = [jax.tree.map(np.asarray, reset(single_sys, jax.random.PRNGKey(i), 0)) for i in range(2)]
    args = argparse.Namespace(policy=str(ROOT / "assets" / "policy"), task="single", seq_steps=3, images=False,
                              preset="small", host_cpus=None)
    out = bench.c_sim_procs(args, starts, 2, timeout_s=600)
    assert out["procs"] == 2 and out["total_steps"] == 6 and [r["steps"] for r in out["per_process"]] == [3, 3]
    slowest = max(r["run_s"] for r in out["per_process"])
    assert out["closed_loop_steps_per_s"] == pytest.approx(6 / slowest)
    assert all(r["first_call_s"] >= r["run_s"] > 0 for r in out["per_process"])


@pytest.mark.slow
def test_c_loop_images_are_the_envs(single_sys, reset):
    """cpu_sim.render_images of a C simulation started from a reset draws the env's own images of that state."""
    world = env.make(env.EnvConfig(task="single", image_hw=(16, 16)))
    state = reset(single_sys, jax.random.PRNGKey(3), 1)
    want = np.asarray(jax.jit(lambda s: env.render_images(world, s, (16, 16)))(state))  # on the default device
    model, idx = cpu_sim.make(world.cfg)
    got = cpu_sim.observe(cpu_sim.from_state(model, idx, world.cfg, state), cpu_sim.cpu_world(world))["images"]
    assert got.shape == want.shape == (3, 16, 32, 3) and got.dtype == np.uint8
    assert want.std() > 10  # the images show a scene
    assert (got != want).mean() < 0.01, np.abs(got.astype(int) - want).max()

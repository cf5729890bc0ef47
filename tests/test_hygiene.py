"""Importing the package changes no process state, prints nothing, and the files it writes follow the umask."""
import json
import os
import stat
import subprocess
import sys
from pathlib import Path

import pytest

from ptejax.util import io

ROOT = Path(__file__).resolve().parent.parent

IMPORT_ALL = """
import json, os, sys
before = sorted(os.sched_getaffinity(0))
import importlib, pkgutil, ptejax
names = [m.name for m in pkgutil.walk_packages(ptejax.__path__, "ptejax.")]
for name in names:
    importlib.import_module(name)
from jax._src import xla_bridge
after = sorted(os.sched_getaffinity(0))
backend = xla_bridge.backends_are_initialized()
from ptejax.util import cpu
pinned = sorted(cpu.pin_if_cpu_only() or [])
sys.stderr.write(json.dumps({"before": before, "after": after, "backend": backend, "pinned": pinned, "modules": len(names)}))
"""


@pytest.fixture(scope="module")
def import_all():
    """Import every ptejax module in a fresh CPU-only process, as an entry point would: (stdout, its report)."""
    env = {k: v for k, v in os.environ.items() if k != "PTEJAX_CPU_THREADS"} | {"JAX_PLATFORMS": "cpu"}
    r = subprocess.run([sys.executable, "-c", IMPORT_ALL], cwd=ROOT, env=env, capture_output=True, text=True,
                       timeout=600)
    assert r.returncode == 0, r.stderr[-2000:]
    return r.stdout, json.loads(r.stderr.strip().splitlines()[-1])


@pytest.mark.slow
def test_importing_every_module_keeps_the_cpu_affinity_and_starts_no_backend(import_all):
    _, rep = import_all
    assert rep["modules"] > 50  # every subpackage was imported
    assert rep["after"] == rep["before"]
    assert not rep["backend"]  # so an entry point's pin_if_cpu_only() still comes before XLA sizes its thread pools
    if len(rep["before"]) > 1:  # the pinning itself, now only on request
        assert rep["pinned"] == rep["before"][:1]


@pytest.mark.slow
def test_importing_prints_nothing_on_stdout(import_all):
    out, _ = import_all
    assert "warp" not in out.lower() and out == ""


@pytest.mark.parametrize("umask, mode", [(0o022, 0o644), (0o077, 0o600), (0o002, 0o664)])
def test_written_files_take_the_umask_mode(tmp_path, umask, mode):
    old = os.umask(umask)
    try:
        paths = [io.write_csv(tmp_path / "t.csv", [{"a": 1}]), io.write_json(tmp_path / "r.json", {"a": 1}),
                 io.write_csv(tmp_path / "t.csv", [{"a": 2}])]  # a rewrite too
    finally:
        os.umask(old)
    assert [oct(stat.S_IMODE(p.stat().st_mode)) for p in paths] == [oct(mode)] * 3
    assert (tmp_path / "t.csv").read_text().splitlines() == ["a", "2"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["r.json", "t.csv"]  # no temp file left behind

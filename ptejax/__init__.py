"""ptejax: Proleptic Temporal Ensemble (PTE) for ACT policies, in pure JAX, on an MJX bimanual robot.

On a CPU-only install, importing ptejax pins the process to one CPU (set PTEJAX_CPU_THREADS=all to
keep them all). Why: on our 2-core machines XLA's CPU runtime deadlocked (every thread parked, no
progress, forever) on vmapped rollouts of >= ~64 envs (80 demonstrator episodes, 64 random-action
envs, 100 sweep lanes) and never with one CPU; `--xla_cpu_multi_thread_eigen=false` did not help.
XLA sizes its thread pools when JAX starts its backend, so import ptejax before any JAX computation.
GPU/TPU installs are left alone (their compile needs the host's cores).
"""
import importlib.util
import os

_ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")


def _pin_cpu_only_process() -> None:
    """Pin to one CPU when JAX can only run on the CPU (see the module docstring)."""
    if os.environ.get("PTEJAX_CPU_THREADS", "1") == "all" or not hasattr(os, "sched_setaffinity"):
        return
    if os.environ.get("JAX_PLATFORMS", "") not in ("", "cpu"):
        return
    if os.environ.get("JAX_PLATFORMS") != "cpu" and any(importlib.util.find_spec(m) for m in _ACCELERATOR_PLUGINS):
        return
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) > 1:
        os.sched_setaffinity(0, {cpus[0]})


_pin_cpu_only_process()

"""CPU pinning for entry points that run vmapped rollouts on a CPU-only JAX (an XLA CPU deadlock).

On our 2-core machines XLA's CPU runtime deadlocked (every thread parked, no progress, forever) on
vmapped rollouts of >= ~64 envs (80 demonstrator episodes, 64 random-action envs, 100 sweep lanes)
and never with one CPU; `--xla_cpu_multi_thread_eigen=false` did not help. XLA sizes its thread
pools when JAX starts its backend, so scripts call pin_if_cpu_only() first thing in main(), before
any JAX computation. Importing ptejax changes no process state; only this call pins.
"""
from __future__ import annotations

import importlib.util
import os

ACCELERATOR_PLUGINS = ("jax_cuda12_plugin", "jax_cuda13_plugin", "jax_rocm60_plugin", "jax_rocm7_plugin", "libtpu")


def cpu_only() -> bool:
    """True when JAX can only run on the CPU: JAX_PLATFORMS=cpu, or unset with no accelerator plugin installed."""
    platforms = os.environ.get("JAX_PLATFORMS", "")
    if platforms not in ("", "cpu"):
        return False
    return platforms == "cpu" or not any(importlib.util.find_spec(m) for m in ACCELERATOR_PLUGINS)


def pin_if_cpu_only() -> set[int] | None:
    """Pin this process (and its children) to one CPU on a CPU-only JAX; returns the new CPU set, or None if left alone.

    PTEJAX_CPU_THREADS=all keeps every CPU (small batches do not deadlock); GPU/TPU installs are left
    alone (their compile needs the host's cores).
    """
    if os.environ.get("PTEJAX_CPU_THREADS", "1") == "all" or not hasattr(os, "sched_setaffinity") or not cpu_only():
        return None
    cpus = sorted(os.sched_getaffinity(0))
    if len(cpus) > 1:
        os.sched_setaffinity(0, {cpus[0]})
    return set(os.sched_getaffinity(0))

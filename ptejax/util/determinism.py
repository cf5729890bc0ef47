"""Deterministic GPU kernels for closed-loop evaluation: an episode's outcome should not depend on its batch.

XLA's default GPU kernels let the same episodes end differently in batches of another size, with
simulator errors that the deterministic kernels and the CPU did not give (experiments/RESULTS.md,
"2026-12-24, night", has the agreement measured). Kernels that accumulate in an order set by thread timing (atomic scatter-adds) give each lane
different float noise, and contacts amplify it. XLA reads XLA_FLAGS when JAX starts its backend, so
evaluation scripts call deterministic_gpu_ops() first thing in main(); PTEJAX_GPU_NONDETERMINISTIC=1
keeps XLA's default kernels (to measure the difference).
"""
from __future__ import annotations

import os

FLAG = "--xla_gpu_deterministic_ops=true"


def deterministic_gpu_ops() -> bool:
    """Add FLAG to XLA_FLAGS (before the backend starts) unless opted out; True if it is in effect."""
    if os.environ.get("PTEJAX_GPU_NONDETERMINISTIC") == "1":
        return False
    flags = os.environ.get("XLA_FLAGS", "")
    if "xla_gpu_deterministic_ops" not in flags:
        os.environ["XLA_FLAGS"] = f"{flags} {FLAG}".strip()
    return "xla_gpu_deterministic_ops=true" in os.environ["XLA_FLAGS"]

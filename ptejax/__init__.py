"""ptejax: Proleptic Temporal Ensemble (PTE) for ACT policies, in pure JAX, on an MJX bimanual robot.

Importing ptejax adds `--xla_cpu_multi_thread_eigen=false` to XLA_FLAGS unless that flag is already
set: XLA's multi-threaded Eigen pool on CPU wedged (all threads parked, no progress) on our larger
vmapped rollouts (80 demonstrator episodes, 100 sweep lanes). It only affects the CPU backend and
must be set before JAX starts its backend, i.e. import ptejax before running any JAX computation.
"""
import os

if "xla_cpu_multi_thread_eigen" not in os.environ.get("XLA_FLAGS", ""):
    os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_cpu_multi_thread_eigen=false").strip()

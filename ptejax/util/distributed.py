"""Several processes (one per host) as ONE JAX program: start-up from the environment, global lanes.

Launch one process per host with the same command and these variables (docs/multihost.md):

    JAX_COORDINATOR_ADDRESS=host0:1234   # process 0's host and a free port (read by JAX itself too)
    JAX_NUM_PROCESSES=2                  # how many processes in all
    JAX_PROCESS_ID=0                     # this process, 0 .. JAX_NUM_PROCESSES - 1

Without JAX_COORDINATOR_ADDRESS, `initialize` does nothing and everything below is the ordinary
one-process program over the local devices. With it, `jax.devices()` lists every process's devices,
and a mesh over them runs each lane (or example) on one device somewhere. Every process builds the
same full host arrays (same seeds, same files), so placing them is slicing, not sending: `put_lanes`
hands each local device its slice; `per_device` runs each device's lanes without communication;
`gather` brings the results back to every process at the end.
On CPU the cross-process collectives are Gloo over TCP (JAX's default, jax_cpu_collectives_implementation).
"""
from __future__ import annotations

import itertools
import os

import jax
import numpy as np
from jax.experimental import multihost_utils

ENV_VARS = ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID")
SHUTDOWN_TIMEOUT_S = 3600  # at exit the others wait for process 0, which writes results (videos) after the collectives
_barrier_ids = itertools.count()  # every process calls barrier() in the same order, so the ids agree


def settings(environ=None) -> dict | None:
    """{coordinator_address, num_processes, process_id} from the environment, or None when unset."""
    env = os.environ if environ is None else environ
    addr = env.get("JAX_COORDINATOR_ADDRESS", "")
    if not addr:
        return None
    missing = [v for v in ENV_VARS[1:] if not env.get(v, "").strip()]
    if missing:
        raise ValueError(f"JAX_COORDINATOR_ADDRESS={addr} is set but {', '.join(missing)} is not: "
                         f"set all of {', '.join(ENV_VARS)}")
    try:
        n, i = int(env["JAX_NUM_PROCESSES"]), int(env["JAX_PROCESS_ID"])
    except ValueError:
        raise ValueError(f"JAX_NUM_PROCESSES={env['JAX_NUM_PROCESSES']!r}, JAX_PROCESS_ID={env['JAX_PROCESS_ID']!r}: "
                         "both must be integers") from None
    if n < 1 or not 0 <= i < n:
        raise ValueError(f"JAX_NUM_PROCESSES={n}, JAX_PROCESS_ID={i}: allowed N >= 1 and 0 <= ID < N")
    if ":" not in addr:
        raise ValueError(f"JAX_COORDINATOR_ADDRESS={addr!r}: allowed host:port")
    return {"coordinator_address": addr, "num_processes": n, "process_id": i}


def initialize(environ=None, timeout_s: int = 300) -> bool:
    """Join the multi-process run the environment describes (a no-op without it); True if joined.

    Call it first, before any JAX computation. `timeout_s` bounds the wait for the other processes.
    """
    s = settings(environ)
    if s is None:
        return False
    if not jax.distributed.is_initialized():
        jax.distributed.initialize(**s, initialization_timeout=timeout_s, shutdown_timeout_seconds=SHUTDOWN_TIMEOUT_S)
    return True


def is_main() -> bool:
    """True on process 0, the one that prints tables and writes files."""
    return jax.process_index() == 0


def barrier(name: str, timeout_s: int = SHUTDOWN_TIMEOUT_S) -> None:
    """Wait until every process is here: the coordination service's barrier, no device collective.

    Needed before a program's first cross-process collective on CPU: Gloo gives the other processes
    only 30 s to join a new collective (JAX 0.10.2), and two processes' compile or run times of one
    program may differ by more.
    """
    if jax.process_count() == 1:
        return
    from jax._src import distributed as jax_distributed  # the client JAX's own checkpointing waits on

    jax_distributed.global_state.client.wait_at_barrier(f"ptejax/{name}/{next(_barrier_ids)}", timeout_s * 1000)


def any_process(flag: bool) -> bool:
    """True on every process if `flag` is True on any (a collective: all must call it), e.g. to stop together."""
    if jax.process_count() == 1:
        return bool(flag)
    barrier("any_process")
    return bool(np.any(multihost_utils.process_allgather(np.array(bool(flag)))))


def limit_devices(n: int | None) -> None:
    """Use only the first n devices of this process (None: all); call before JAX's first computation."""
    if n is None:
        return
    if n < 1:
        raise ValueError(f"n = {n} devices: allowed >= 1 (or None: all)")
    jax.config.update("jax_cuda_visible_devices", ",".join(map(str, range(n))))
    jax.config.update("jax_num_cpu_devices", n)


def mesh(axis: str = "batch", devices=None) -> jax.sharding.Mesh:
    """A 1-D mesh named `axis` over `devices` (default: every process's devices, jax.devices())."""
    return jax.sharding.Mesh(np.array(jax.devices() if devices is None else devices), (axis,))


def per_device(f, axis: str = "batch"):
    """f(shared, *lanes) run by each device on its own lanes alone (jax.shard_map): g(shared, *lanes).

    `shared` (params, the model) is replicated; each of `lanes` is split on its leading axis. Plain
    jit over lane-sharded inputs lets XLA partition some per-lane work across the devices: a vmapped
    while loop's stop test (MJX's solver) becomes an all-reduce at every iteration, top_k (MJX's
    broadphase) an all-gather. Here the devices do not communicate at all.
    """
    P = jax.sharding.PartitionSpec

    def g(shared, *lanes):
        specs = (P(),) + (P(axis),) * len(lanes)
        # check_vma off: conds in an episode (env.reset's) mix replicated and per-lane branch values
        return jax.shard_map(f, mesh=mesh(axis), in_specs=specs, out_specs=P(axis), check_vma=False)(shared, *lanes)
    return g


def pad_to_devices(n: int, n_devices: int | None = None) -> int:
    """Lanes to add to n so that they split evenly over n_devices (default: all devices of all processes)."""
    return -n % (n_devices or jax.device_count())


def _put_leaf(x, sharding):
    """One host value -> a global array on `sharding`, each local device taking its slice."""
    host = np.asarray(x)
    host = host.astype(jax.dtypes.canonicalize_dtype(host.dtype), copy=False)  # float64 -> float32 without x64
    return jax.make_array_from_callback(host.shape, sharding, lambda index: host[index])


def put_lanes(tree, sharding):
    """Place a pytree of host values (the same on every process) on `sharding`: lanes split or replicated.

    Where every device of `sharding` is local this is jax.device_put; otherwise each process fills
    only its own devices from its copy, so nothing crosses hosts and nothing is compared.
    """
    if sharding is None or sharding.is_fully_addressable:
        return jax.device_put(tree, sharding)
    return jax.tree.map(lambda x: _put_leaf(x, sharding), tree)


def gather(tree):
    """A pytree of (global) arrays -> its full values as NumPy, on every process (all must call it)."""
    local = lambda x: not isinstance(x, jax.Array) or x.is_fully_addressable or x.is_fully_replicated
    if not all(local(x) for x in jax.tree.leaves(tree)):
        jax.block_until_ready(tree)  # the processes may finish the program that made `tree` far apart,
        barrier("gather")  # so they meet here before the all-gather, not inside it
    return jax.tree.map(lambda x: np.asarray(x) if local(x) else multihost_utils.process_allgather(x, tiled=True),
                        tree)

"""Time and memory of the PTE ensembler per step, beside the original ACT T x (T+k) buffer, both in jitted JAX.

Usage: python benchmarks/bench_ensemble.py [--batches 1 1024 8192] [--out runs/bench_ensemble.json]

Both methods run f = 0, m = 0.01, oldest-first (the setting in which the ACT code is defined); their
cost does not depend on the values of f and m, which are traced. Two timings per method:
  scan: S steps inside one jitted lax.scan, divided by S (the cost inside a jitted rollout);
  call: one jitted, state-donating call per step (adds Python dispatch; the cost in a Python loop).
The ACT buffer is skipped where it would not fit in --mem-fraction of the backend's memory.
"""

import argparse
import dataclasses
import os
import statistics
import time

import jax
import jax.numpy as jnp
from jax import lax

from ptejax.util import cli, cpu, io, machine
from ptejax.pte import ensemble as E


@jax.tree_util.register_dataclass
@dataclasses.dataclass(frozen=True)
class ActState:
    """The original ACT ensembling state: all_time_actions (T, T+k, D) and the step count."""

    all_time_actions: jax.Array  # (..., T, T+k, D) row v = chunk predicted at step v, at columns v..v+k-1
    t: jax.Array  # () int32, the current step (shared by the batch, as in ACT's eval loop)


def act_init(n_steps: int, k: int, d: int, batch: int) -> ActState:
    """A zero ACT buffer for episodes of n_steps."""
    return ActState(jnp.zeros((batch, n_steps, n_steps + k, d), jnp.float32), jnp.zeros((), jnp.int32))


def act_step(state: ActState, chunk, f, m):
    """ACT's temporal_agg step for a batch, written in JAX (index 0 = oldest, all-zero rows dropped)."""
    t = state.t
    buf = lax.dynamic_update_slice(state.all_time_actions, chunk[:, None], (0, t, t, 0))  # write row t
    col = lax.dynamic_index_in_dim(buf, t + f, axis=2, keepdims=False)  # (B, T, D) all_time_actions[:, t+f]
    populated = jnp.all(col != 0, axis=-1)  # (B, T)
    i = jnp.cumsum(populated, axis=-1) - 1  # index among the populated rows, oldest first
    w = jnp.where(populated, jnp.exp(-m * i), 0)  # (B, T)
    a = jnp.einsum("bv,bvd->bd", w, col) / jnp.sum(w, axis=-1, keepdims=True)
    return ActState(buf, t + 1), a


def pte_step(state: E.EnsembleState, chunk, f, m):
    """The PTE ensembler step, oldest-first to match ACT."""
    state, a, _ = E.step(state, chunk, f, m, newest_first=False)
    return state, a


def scan_steps(step_fn, n_inner: int):
    """A jitted program running step_fn n_inner times on a fixed chunk, carrying the sum of the actions."""

    def body(carry, _, chunk, f, m):
        """One step; the action sum keeps XLA from dropping the action work."""
        state, acc = carry
        state, a = step_fn(state, chunk, f, m)
        return (state, acc + a), None

    def run(state, chunk, f, m):
        """n_inner steps from state."""
        acc = jnp.zeros(chunk.shape[:1] + chunk.shape[-1:], chunk.dtype)
        (state, acc), _ = lax.scan(lambda c, x: body(c, x, chunk, f, m), (state, acc), None, length=n_inner)
        return state, acc

    return jax.jit(run, donate_argnums=0)


def time_calls(fn, state, args, warmup: int, repeats: int):
    """Median and all wall times of fn(state, *args) -> (state, out), threading the donated state."""
    for _ in range(warmup):
        state, out = fn(state, *args)
        jax.block_until_ready((state, out))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        state, out = fn(state, *args)
        jax.block_until_ready((state, out))
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def state_bytes(state) -> int:
    """Bytes held by a state pytree."""
    return sum(x.nbytes for x in jax.tree.leaves(state))


def memory_budget(fraction: float) -> int:
    """fraction of the default device's memory (GPU bytes_limit, or host RAM on CPU)."""
    stats = jax.devices()[0].memory_stats() or {}
    total = stats.get("bytes_limit") or os.sysconf("SC_PAGE_SIZE") * os.sysconf("SC_PHYS_PAGES")
    return int(fraction * total)


def bench_method(name, init_fn, step_fn, batch, cfg):
    """One row of the table: memory per env and the scan and call timings of one method at one batch."""
    k, d = cfg.k, cfg.d
    chunk = jax.random.normal(jax.random.key(batch), (batch, k, d), jnp.float32)
    f, m = jnp.int32(0), jnp.float32(0.01)
    state = init_fn()
    row = dict(method=name, batch=batch, state_bytes=state_bytes(state), bytes_per_env=state_bytes(state) / batch)
    scan = scan_steps(step_fn, cfg.steps)
    t0 = time.perf_counter()
    scan = scan.lower(state, chunk, f, m).compile()
    row["compile_s"] = time.perf_counter() - t0
    med, times = time_calls(scan, state, (chunk, f, m), cfg.warmup, cfg.repeats)
    row["scan_us_per_step"] = 1e6 * med / cfg.steps
    row["scan_us_per_step_all"] = [1e6 * x / cfg.steps for x in times]
    one = jax.jit(step_fn, donate_argnums=0)
    med, _ = time_calls(one, init_fn(), (chunk, f, m), cfg.warmup, cfg.steps)
    row["call_us_per_step"] = 1e6 * med
    row["ns_per_env_step"] = 1e3 * row["scan_us_per_step"] / batch
    return row


def run_all(cfg):
    """Both methods at every batch size; the ACT buffer only where it fits."""
    k, d, n_steps = cfg.k, cfg.d, cfg.T
    if cfg.steps > n_steps:
        raise ValueError(f"--steps {cfg.steps} must be <= --T {n_steps}: the ACT buffer holds T steps")
    budget = memory_budget(cfg.mem_fraction)
    rows = []
    for b in cfg.batches:
        rows.append(bench_method("pte", lambda: E.init(k, d, (b,)), pte_step, b, cfg))
        act_bytes = b * n_steps * (n_steps + k) * d * 4
        if act_bytes > budget:
            rows.append(dict(method=f"act_T{n_steps}", batch=b, bytes_per_env=act_bytes / b,
                             state_bytes=act_bytes, skipped=f"needs {act_bytes / 2**30:.1f} GiB > budget "
                             f"{budget / 2**30:.1f} GiB"))
            continue
        rows.append(bench_method(f"act_T{n_steps}", lambda: act_init(n_steps, k, d, b), act_step, b, cfg))
    return rows


def print_table(rows, env_step_ms=None):
    """A plain-text table of the rows."""
    head = f"{'method':<10}{'batch':>7}{'KiB/env':>11}{'state MiB':>11}{'us/step scan':>14}" \
           f"{'us/step call':>14}{'ns/env-step':>13}{'compile s':>11}"
    if env_step_ms:
        head += f"{'% env step':>12}"
    print(head)
    for r in rows:
        line = f"{r['method']:<10}{r['batch']:>7}{r['bytes_per_env'] / 1024:>11.1f}{r['state_bytes'] / 2**20:>11.1f}"
        if "skipped" in r:
            print(line + f"   skipped: {r['skipped']}")
            continue
        line += f"{r['scan_us_per_step']:>14.1f}{r['call_us_per_step']:>14.1f}{r['ns_per_env_step']:>13.2f}"
        line += f"{r['compile_s']:>11.2f}"
        if env_step_ms:
            line += f"{100 * r['scan_us_per_step'] / (1e3 * env_step_ms):>12.3f}"
        print(line)


def parse_args():
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=cli.int_at_least(1), nargs="+", default=[1, 1024, 8192])
    p.add_argument("--k", type=cli.int_at_least(1), default=25, help="chunk length")
    p.add_argument("--d", type=cli.int_at_least(1), default=26, help="action size")
    p.add_argument("--T", type=cli.int_at_least(1), default=400, help="episode length of the ACT buffer")
    p.add_argument("--steps", type=cli.int_at_least(1), default=50, help="steps per timed scan")
    p.add_argument("--warmup", type=cli.int_at_least(0), default=2)
    p.add_argument("--repeats", type=cli.int_at_least(1), default=11)
    p.add_argument("--mem-fraction", type=cli.between(0, 1, lo_open=True), default=0.4, help="largest ACT buffer, as a share of memory")
    p.add_argument("--env-step-ms", type=cli.positive(), default=None, help="a batched env step time, for a %% column")
    p.add_argument("--out", default="runs/bench_ensemble.json")
    return p.parse_args()


def main():
    """Run, print, and write JSON."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    cfg = parse_args()
    m = machine.describe()
    print(machine.line(m))
    rows = run_all(cfg)
    print_table(rows, cfg.env_step_ms)
    meta = dict(m, peak_bytes_in_use=(jax.devices()[0].memory_stats() or {}).get("peak_bytes_in_use"),
                settings=dict(f=0, m=0.01, newest_first=False, **vars(cfg)))
    io.write_json(cfg.out, dict(meta=meta, rows=rows))
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    cli.run(main)

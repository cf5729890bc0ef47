"""Benchmark the ACT train step: samples/s, FLOP counts side by side, and MFU against a measured peak.

    python benchmarks/bench_train.py --preset base --batch 256 --bf16 --step fused --steps-per-call 10
    python benchmarks/bench_train.py --preset base --batch 256 --bf16 --step reference        # the original step
    python benchmarks/bench_train.py --peak --out R/peak.json      # this card's bf16 matmul peak
    python benchmarks/bench_train.py --preset tiny --batch 8 --steps 2 --state-only      # CPU smoke run
    python benchmarks/bench_train.py --table R                     # R/*.json rows -> R/table.md, R/table.csv

Data are synthetic episodes held on the device(s), sampled inside the step exactly as in training.
FLOPs per step, two ways: "analytic" = 3 x act.forward_flops x batch (matmuls and convs only; the
backward pass taken as twice the forward) and "xla" = XLA's cost analysis of the one-step program
(all HLO ops, per device). MFU = analytic model FLOP/s / the bf16 dense matmul peak MEASURED in the
same job (`--peak`: an N x N x N bf16 jnp.dot, timed; `--peak-json` passes it in); the H100 SXM
datasheet figure (989 TFLOP/s dense bf16, not measured) is shown beside it, labelled as such.
Lowering, compilation and stepping are timed apart; `--compile-only` compiles into JAX's
persistent cache and exits, so a later run of the same row times the step with a warm cache.
"""

import argparse
import glob
import json
import os
import time
from pathlib import Path

import jax
import jax.numpy as jnp

from ptejax.util import cli, cpu, hlo_bytes, io, profiling
from ptejax.nn import backbone, optim
from ptejax.data import datasets
from ptejax.policies import act
from ptejax.training import train

DATASHEET_BF16 = 989e12  # H100 SXM dense bf16 (NVIDIA datasheet; the H200 quotes the same): not a measurement


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="base", choices=sorted(act.PRESETS))
    p.add_argument("--batch", type=cli.int_at_least(1), default=256)
    p.add_argument("--steps", type=cli.int_at_least(1), default=40, help="timed steps (after warmup); a multiple of --steps-per-call")
    p.add_argument("--warmup", type=cli.int_at_least(1), default=2, help="untimed calls first")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--step", choices=act.STEPS, default="fused")
    p.add_argument("--steps-per-call", type=cli.int_at_least(1), default=1, help="optimiser steps per jitted call (lax.scan)")
    p.add_argument("--conv-impl", choices=act.CONV_IMPLS, default=None, help="override the step's")
    p.add_argument("--act-dtype", choices=act.DTYPES, default=None, help="override the step's")
    p.add_argument("--fuse-qkv", type=int, choices=(0, 1), default=None, help="override the step's")
    p.add_argument("--scan-layers", type=int, choices=(0, 1), default=None, help="override the step's")
    p.add_argument("--dropout", type=cli.between(0, 1, hi_open=True), default=None, help="override the preset's")
    p.add_argument("--attn-impl", choices=act.ATTN_IMPLS, default=None, help="override the step's attention")
    p.add_argument("--flat-adamw", action="store_true", help="AdamW as one update over the concatenated leaves")
    p.add_argument("--state-only", action="store_true")
    p.add_argument("--backbone", choices=sorted(backbone.BACKBONES), default=None)
    p.add_argument("--episodes", type=cli.int_at_least(1), default=64, help="synthetic episodes on device")
    p.add_argument("--t-max", type=cli.int_at_least(1), default=120)
    p.add_argument("--state-dim", type=cli.int_at_least(1), default=8)
    p.add_argument("--compile-only", action="store_true", help="lower and compile (warming the cache), then exit")
    p.add_argument("--breakdown", action="store_true", help="also time sampling, the loss and its gradient apart")
    p.add_argument("--trace", default=None, help="profile 2 calls into this folder; keep the top device ops")
    p.add_argument("--profile-window", action="store_true",
                   help="after the timing, one call between cuProfilerStart/Stop (run under `ncu --profile-from-start off`)")
    p.add_argument("--peak", action="store_true", help="measure the bf16 matmul peak and exit")
    p.add_argument("--peak-n", type=cli.int_at_least(1), default=8192)
    p.add_argument("--peak-json", default=None, help="a --peak result: MFU against that measured peak")
    p.add_argument("--table", default=None, help="summarise the JSON rows of this folder and exit")
    p.add_argument("--name", default=None, help="the row's name in the table")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    p.add_argument("--devices", type=cli.int_at_least(1), default=None, help="data-parallel over the first N devices (default: all)")
    p.add_argument("--per-device", action="store_true", help="--batch is per device (total = batch x devices)")
    args = p.parse_args(argv)
    if args.devices is not None and not 1 <= args.devices <= len(jax.devices()):
        p.error(f"--devices {args.devices}: allowed 1 .. {len(jax.devices())} (the devices here)")
    if args.per_device:
        args.batch *= args.devices or len(jax.devices())
    return args


def model_config(args) -> act.ACTConfig:
    """The benchmarked config: preset, step's runtime fields, overrides."""
    over = {**act.runtime(args.step, args.bf16), "state_dim": args.state_dim, "use_images": not args.state_only}
    for name in ("conv_impl", "act_dtype", "backbone", "attn_impl", "dropout"):
        if getattr(args, name) is not None:
            over[name] = getattr(args, name)
    for name in ("fuse_qkv", "scan_layers"):
        if getattr(args, name) is not None:
            over[name] = bool(getattr(args, name))
    return act.preset(args.preset, **over)


def avals(tree, sharding):
    """ShapeDtypeStructs of a tree with `sharding`: lowering from these gives the same program in every process."""
    return jax.tree.map(lambda x: jax.ShapeDtypeStruct(x.shape, x.dtype, sharding=sharding, weak_type=x.weak_type), tree)


def lower(cfg, args, mesh, ds, one_step=False):
    """The Lowered program the row times (n steps a call), or with one_step the one-step program."""
    rep = train.replicated(mesh)
    state = jax.eval_shape(lambda: train.init_state(jax.random.PRNGKey(0), cfg))
    dev_like = jax.eval_shape(lambda: datasets.to_device(ds))
    ocfg = optim.AdamWConfig(lr=1e-4, warmup_steps=10, total_steps=10_000, flat=args.flat_adamw)
    s_av, d_av, k_av = avals(state, rep), avals(dev_like, rep), avals(jax.eval_shape(lambda: jax.random.PRNGKey(0)), rep)
    statics = dict(cfg=cfg, ocfg=ocfg, batch_size=args.batch, mesh=mesh, aug_shift=0)
    if one_step or args.steps_per_call == 1:
        return train.jit_train_step.lower(s_av, d_av, k_av, **statics)
    return train.jit_train_steps.lower(s_av, d_av, k_av, n=args.steps_per_call, **statics)


def xla_cost(stage, key="flops"):
    """One figure ("flops", "bytes accessed") of XLA's cost analysis of a Lowered or Compiled program (per device),
    or None."""
    try:
        cost = stage.cost_analysis()
        cost = cost[0] if isinstance(cost, list) else cost
        return float(cost[key])
    except Exception:  # cost analysis is best-effort across backends and versions
        return None


def copy_bandwidth(mib: int = 1024, reps: int = 20) -> float:
    """Achieved bytes/s of x + 1 over a float32 array of `mib` MiB (each element read once and written once),
    best of 3 runs: the memory bandwidth that bounds the step's elementwise fusions."""
    x = jnp.zeros((mib * 2**18,), jnp.float32)
    f = jax.jit(lambda x: x + 1)
    f(x).block_until_ready()
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            y = f(x)
        y.block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return 2 * x.nbytes * reps / best


def matmul_peak(n: int, reps: int = 20) -> float:
    """Achieved FLOP/s of an n x n x n bf16 matmul (random operands, float32 accumulation), best of 3 runs."""
    ka, kb = jax.random.split(jax.random.PRNGKey(0))
    a, b = (jax.random.normal(k, (n, n), jnp.bfloat16) for k in (ka, kb))
    f = jax.jit(lambda a, b: a @ b)
    f(a, b).block_until_ready()
    best = float("inf")
    for _ in range(3):
        t0 = time.perf_counter()
        for _ in range(reps):
            c = f(a, b)
        c.block_until_ready()
        best = min(best, time.perf_counter() - t0)
    return 2 * n**3 * reps / best


def timed(fn, *args, repeats=5) -> float:
    """Median ms of later calls of a jitted fn (after one warm-up call)."""
    jax.block_until_ready(fn(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(fn(*args))
        times.append(time.perf_counter() - t0)
    return 1e3 * sorted(times)[len(times) // 2]


def breakdown(cfg, params, dev_ds, batch_size) -> dict:
    """ms of the step's parts on their own: on-device sampling (gathers), the loss, the loss and its gradient."""
    key = jax.random.PRNGKey(3)
    sample = jax.jit(lambda k: datasets.sample(k, dev_ds, batch_size, cfg.chunk, cfg.n_obs))
    batch = sample(key)
    loss = lambda p, b: train.loss_fn(p, cfg, b, key)[0]
    return {"sample_ms": timed(sample, key), "loss_ms": timed(jax.jit(loss), params, batch),
            "loss_grad_ms": timed(jax.jit(jax.value_and_grad(loss)), params, batch)}


def bench(args) -> dict:
    """Lower, compile and time one row; returns its results."""
    cfg = model_config(args)
    mesh = train.make_mesh(jax.devices()[:args.devices])
    rep = train.replicated(mesh)
    eps, lengths, _ = datasets.synthetic(args.episodes, t_max=args.t_max, state_dim=cfg.state_dim,
                                     image_hw=cfg.image_hw if cfg.use_images else None)
    ds = datasets.from_episodes(eps, lengths)
    t0 = time.perf_counter()
    lowered = lower(cfg, args, mesh, ds)
    t1 = time.perf_counter()
    compiled = lowered.compile()
    t2 = time.perf_counter()
    fwd, n = act.forward_flops(cfg), args.steps_per_call
    res = {"name": args.name, "preset": args.preset, "backbone": cfg.backbone, "step": args.step,
           "steps_per_call": n, "batch": args.batch, "images": cfg.use_images, "matmul_dtype": cfg.matmul_dtype,
           "act_dtype": cfg.act_dtype, "conv_impl": cfg.conv_impl, "fuse_qkv": cfg.fuse_qkv, "scan_layers": cfg.scan_layers,
           "attn_impl": cfg.attn_impl, "flat_adamw": args.flat_adamw, "dropout": cfg.dropout, "prng": jax.config.jax_default_prng_impl, "devices": mesh.size,
           "device_kind": jax.devices()[0].device_kind, "jax": jax.__version__, "lower_s": t1 - t0, "compile_s": t2 - t1,
           "analytic_gflop_per_step": 3 * fwd * args.batch / 1e9,
           # what the compiled kernels must move, summed kernel by kernel (hlo_bytes), per optimiser step
           "hlo_kernel_gb_per_step": hlo_bytes.kernel_bytes(compiled.as_text())["bytes"] / n / 1e9}
    if args.compile_only:  # XLA's count of one step (a scan's cost analysis counts its body once); the
        # compiled program's count first: on the GPU (jax 0.11.2) the lowered one's cost analysis gave none
        one = lambda: lowered if n == 1 else lower(cfg, args, mesh, ds, one_step=True)
        for key, name, unit in (("flops", "xla_gflop_per_step_per_device", 1e9),
                                # what XLA's ops read and write: the traffic the elementwise fusions are bound by
                                ("bytes accessed", "xla_gb_accessed_per_step_per_device", 1e9)):
            res[name] = (xla_cost(compiled, key) or xla_cost(one(), key) or float("nan")) / unit
        return res
    dev_ds = datasets.to_device(ds, rep)
    state = jax.device_put(train.init_state(jax.random.PRNGKey(0), cfg), rep)
    res["params"] = act.count_params(state.params)
    key = jax.device_put(jax.random.PRNGKey(2), rep)

    def go(state, calls):
        """`calls` dispatches; the one-step program gets fold_in(key, step) from the host, as in train.fit."""
        for _ in range(calls):
            k = key if n > 1 else jax.random.fold_in(key, state.opt.step)
            state, metrics = compiled(state, dev_ds, k)
        return state, metrics

    state, metrics = go(state, args.warmup)
    jax.block_until_ready(metrics)
    t0 = time.perf_counter()
    state, metrics = go(state, args.steps // n)
    jax.block_until_ready(metrics)
    dt = (time.perf_counter() - t0) / (args.steps // n * n)
    if args.trace:  # after the timing: the profiler's own cost stays out of it
        with jax.profiler.trace(args.trace, create_perfetto_trace=True):
            state, m = go(state, 2)
            jax.block_until_ready(m)
        res["trace_top_ops_2_calls_ms"] = profiling.top_ops(args.trace)
        res["trace_by_scope"] = profiling.trace_by_scope(args.trace, compiled.as_text(), 2 * n)
    if args.profile_window:  # the kernels of one call, for ncu's DRAM counters (nothing else in the window)
        import ctypes
        cuda = ctypes.CDLL("libcuda.so.1")
        cuda.cuProfilerStart()
        state, m = go(state, 1)
        jax.block_until_ready(m)
        cuda.cuProfilerStop()
    if args.breakdown:
        res["breakdown"] = breakdown(cfg, state.params, dev_ds, args.batch)
    res.update(step_ms=1e3 * dt, samples_per_s=args.batch / dt, loss=float(jnp.ravel(metrics["loss"])[-1]),
               model_tflops_per_s=3 * fwd * args.batch / dt / 1e12, mfu_basis="analytic FLOPs / measured bf16 peak")
    res["mfu_datasheet_989"] = res["model_tflops_per_s"] * 1e12 / (DATASHEET_BF16 * mesh.size)
    if args.peak_json:
        peak = json.loads(Path(args.peak_json).read_text())
        res.update(peak_tflops_measured=peak["peak_tflops"],
                   mfu=res["model_tflops_per_s"] / (peak["peak_tflops"] * mesh.size))
        res["bound_hlo_bytes"] = hlo_bytes.roofline_ms(res["analytic_gflop_per_step"] * 1e9 / mesh.size,
                                                       res["hlo_kernel_gb_per_step"] * 1e9,
                                                       peak["peak_tflops"] * 1e12, peak["copy_gb_per_s"] * 1e9)
    return res


COLUMNS = ("name", "device_kind", "batch", "step_ms", "samples_per_s", "model_tflops_per_s", "mfu",
           "mfu_datasheet_989", "analytic_gflop_per_step", "xla_gflop_per_step_per_device",
           "xla_gb_accessed_per_step_per_device", "compile_s_cold",
           "compile_s", "lower_s")


def table(folder) -> list:
    """Every compiled row of folder (NAME.compile.json, and NAME.json once timed) as table.md and table.csv."""
    rows = []
    for path in sorted(glob.glob(os.path.join(folder, "*.compile.json"))):
        cold = json.loads(Path(path).read_text())
        timed = Path(path[:-len(".compile.json")] + ".json")
        r = {**cold, "compile_s": float("nan"), **(json.loads(timed.read_text()) if timed.exists() else {})}
        r["compile_s_cold"], r["xla_gflop_per_step_per_device"] = cold["compile_s"], cold["xla_gflop_per_step_per_device"]
        rows.append({c: r.get(c, float("nan")) for c in COLUMNS})
    if rows:
        io.write_csv(Path(folder) / "table.csv", rows)
        fmt = lambda v: f"{v:.4g}" if isinstance(v, float) else str(v)
        lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
        lines += ["| " + " | ".join(fmt(r[c]) for c in COLUMNS) + " |" for r in rows]
        io.atomic_write(Path(folder) / "table.md", lambda f: f.write("\n".join(lines) + "\n"))
        print("\n".join(lines))
    return rows


def main(argv=None) -> dict:
    """Run one mode and print (and optionally save) its JSON."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    args = parse(argv)
    if args.table:
        return {"rows": table(args.table)}
    if args.peak:
        res = {"peak_tflops": matmul_peak(args.peak_n) / 1e12, "n": args.peak_n, "dtype": "bfloat16",
               "copy_gb_per_s": copy_bandwidth(max(1, min(1024, args.peak_n // 8))) / 1e9,
               "device_kind": jax.devices()[0].device_kind}
    else:
        if args.steps < args.steps_per_call or args.steps % args.steps_per_call:
            raise SystemExit(f"--steps {args.steps}: expected a positive multiple of --steps-per-call "
                             f"{args.steps_per_call}")
        res = bench(args)
    print(json.dumps(res, indent=1), flush=True)
    if args.out:
        io.write_json(args.out, res)
    return res


if __name__ == "__main__":
    main()

"""Benchmark K policies trained in one vmapped program: aggregate samples/s for K = 1, 2, 4, 8, compile apart.

    python benchmarks/bench_replicas.py                                   # small state policies, batch 256
    python benchmarks/bench_replicas.py --preset tiny --batch 8 --steps 2 --ks 1,2 --episodes 8 --t-max 40  # CPU smoke

Each row times replicas.jit_replica_steps (the step train_act.py --replicas K runs) on K stacked states of
seeds 0..K-1 and K lrs, data synthetic episodes on the device sampled inside the step as in training; the
"single" row is train.jit_train_step, one policy as train_act.py trains it without --replicas. Lowering +
compilation is timed apart from stepping (warmup calls untimed; a cold compile only where JAX's persistent
cache, JAX_COMPILATION_CACHE_DIR, does not hold the program yet). samples/s = K x batch x steps / time;
`vs_single` is that over the single run's. Writes results/bench_replicas/<preset>_b<batch>[_bf16].json.
"""

import argparse
import json
import time
from pathlib import Path

import jax
import numpy as np

from ptejax.util import cli, cpu, io, profiling
from ptejax.nn import optim
from ptejax.data import datasets
from ptejax.policies import act
from ptejax.training import replicas, train


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--preset", default="small", choices=sorted(act.PRESETS))
    p.add_argument("--batch", type=cli.int_at_least(1), default=256, help="examples per step of EACH policy")
    p.add_argument("--ks", default="1,2,4,8", help="comma-separated numbers of replicas")
    p.add_argument("--steps", type=cli.int_at_least(1), default=50, help="timed steps (after warmup); a multiple of --steps-per-call")
    p.add_argument("--warmup", type=cli.int_at_least(1), default=2, help="untimed calls first")
    p.add_argument("--steps-per-call", type=cli.int_at_least(1), default=1, help="optimiser steps per jitted call (lax.scan)")
    p.add_argument("--bf16", action="store_true")
    p.add_argument("--episodes", type=cli.int_at_least(1), default=64, help="synthetic episodes on device")
    p.add_argument("--t-max", type=cli.int_at_least(1), default=120)
    p.add_argument("--trace", default=None, help="after each row's timing, profile 2 calls into TRACE/<row>: device time by kernel and named scope")
    p.add_argument("--out", default=None, help="JSON path (default: results/bench_replicas/<preset>_b<batch>.json)")
    args = p.parse_args(argv)
    try:
        args.ks = [int(k) for k in args.ks.split(",")]
    except ValueError:
        p.error(f"--ks {args.ks}: expected comma-separated integers")
    if min(args.ks) < 1:
        p.error(f"--ks {args.ks}: expected integers >= 1")
    if args.steps % args.steps_per_call:
        p.error(f"--steps {args.steps} is not a multiple of --steps-per-call {args.steps_per_call}")
    return args


def timed(call, state, calls, warmup):
    """(seconds for `calls` calls after `warmup` untimed ones, final state); call(state) -> (state, metrics)."""
    for _ in range(warmup):
        state, m = call(state)
    jax.block_until_ready((state, m))
    t = time.perf_counter()
    for _ in range(calls):
        state, m = call(state)
    jax.block_until_ready((state, m))
    return time.perf_counter() - t, state


def traced(call, state, folder, hlo_text, steps) -> dict:
    """Device time of 2 calls under the profiler: the longest kernels and the time by the model's named scopes."""
    with jax.profiler.trace(folder, create_perfetto_trace=True):
        for _ in range(2):
            state, m = call(state)
        jax.block_until_ready((state, m))
    return {"trace_top_ops_2_calls_ms": profiling.top_ops(folder),
            "trace_by_scope": profiling.trace_by_scope(folder, hlo_text, steps)}


def main(argv=None):
    """Time each K and the single run; write and print the JSON."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    args = parse(argv)
    cfg = act.preset(args.preset, use_images=False, state_dim=7, **act.runtime("fused", args.bf16))
    eps, lengths, seeds = datasets.synthetic(args.episodes, t_max=args.t_max, state_dim=7)
    ds = datasets.from_episodes(eps, lengths, seeds)
    dev_ds = datasets.to_device(ds)
    ocfg = optim.AdamWConfig(lr=1e-4, warmup_steps=10, total_steps=10_000)
    tcfg = train.TrainConfig(steps=10_000, batch=args.batch, steps_per_call=args.steps_per_call)
    n, calls = args.steps_per_call, args.steps // args.steps_per_call
    b = args.batch
    rows = []

    # the single run, as train.fit steps it
    k_init, k_train = train.run_keys(0)
    state = train.init_state(k_init, cfg)
    statics = dict(cfg=cfg, ocfg=ocfg, batch_size=b, mesh=train.make_mesh(jax.local_devices()[:1]), aug_shift=0)
    fn, extra = ((train.jit_train_step, dict()) if n == 1 else (train.jit_train_steps, dict(n=n)))
    key = k_train if n > 1 else jax.random.fold_in(k_train, 0)
    t = time.perf_counter()
    compiled = fn.lower(state, dev_ds, key, **statics, **extra).compile()
    compile_s = time.perf_counter() - t
    call = lambda s: compiled(s, dev_ds, key)
    secs, state = timed(call, state, calls, args.warmup)
    single = b * args.steps / secs
    rows.append({"k": 1, "program": "single", "compile_s": round(compile_s, 2), "step_ms": round(1e3 * secs / args.steps, 3),
                 "samples_per_s": round(single, 1), "per_policy_samples_per_s": round(single, 1), "vs_single": 1.0})
    if args.trace:  # after the timing: the profiler's own cost stays out of it
        rows[-1] |= traced(call, state, f"{args.trace}/single", compiled.as_text(), 2 * n)
    print({k: v for k, v in rows[-1].items() if not k.startswith("trace")}, flush=True)

    for k in args.ks:
        reps = [replicas.Replica(seed=r, lr=ocfg.lr * (1 + r)) for r in range(k)]
        runs = [replicas.configs(cfg, ocfg, tcfg, r) for r in reps]
        state = replicas.stack([train.init_state(train.run_keys(r.seed)[0], cfg) for r in reps])
        keys = np.stack([np.asarray(train.run_keys(r.seed)[1]) for r in reps])
        whole = replicas.span(ds, None)
        cfg_k, ocfg_k, pad, hyper = replicas.program(runs, [whole] * k, whole)  # the lr traced (K > 1)
        state, keys, hyper = jax.device_put((state, keys, hyper))
        statics = dict(cfg=cfg_k, ocfg=ocfg_k, batch_size=b, aug_shift=pad, n=None if n == 1 else n)
        t = time.perf_counter()
        compiled = replicas.jit_replica_steps.lower(state, dev_ds, keys, hyper, **statics).compile()
        compile_s = time.perf_counter() - t
        call = lambda s: compiled(s, dev_ds, keys, hyper)
        secs, state = timed(call, state, calls, args.warmup)
        agg = k * b * args.steps / secs
        rows.append({"k": k, "program": "replicas", "compile_s": round(compile_s, 2),
                     "step_ms": round(1e3 * secs / args.steps, 3), "samples_per_s": round(agg, 1),
                     "per_policy_samples_per_s": round(agg / k, 1), "vs_single": round(agg / single, 3)})
        if args.trace:
            rows[-1] |= traced(call, state, f"{args.trace}/k{k}", compiled.as_text(), 2 * n)
        print({k: v for k, v in rows[-1].items() if not k.startswith("trace")}, flush=True)

    out = Path(args.out or f"results/bench_replicas/{args.preset}_b{b}{'_bf16' * args.bf16}.json")
    result = {"device": jax.devices()[0].device_kind, "backend": jax.default_backend(), "preset": args.preset,
              "state_only": True, "batch_per_policy": b, "steps": args.steps, "steps_per_call": n, "bf16": args.bf16,
              "params_per_policy": act.count_params(jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), cfg))),
              "rows": rows}
    io.write_json(out, result)
    print(json.dumps(result, indent=1))
    print(f"wrote {out}")
    return result


if __name__ == "__main__":
    main()

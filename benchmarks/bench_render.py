"""Throughput of the ray-cast stereo cameras beside the physics of one control step, at equal batch.

Usage: python benchmarks/bench_render.py [--batches 64 1024 4096] [--res 64x48] [--task four]
                                          [--layouts major last] [--depth] [--out runs/bench_render.json]

Per batch B, on whatever device JAX has, both inside one jitted vmap over B envs reset by env.reset
(random conditions, so half the envs have the lights off):
  render:  render.render_pairs, all six eyes (3 stereo pairs) at --res per eye, per grid layout;
  physics: env.cfg.substeps x mjx.step (state only: no controller, no rendering), one control step.
It prints env-frames/s (one env-frame = the six images of one env), env-steps/s, the ratio of the
render time to the physics time, and the compiled render's temporary memory (a grid that XLA
failed to fuse would show here as GBs). Timings are medians of --repeats calls after a warm-up.
"""
import argparse
import statistics
import time

import jax
import jax.numpy as jnp
from jax import lax
from ptejax.util.quiet import mjx

from ptejax.util import cli, cpu, io, machine
from ptejax.sim import env, render


def parse_res(text: str) -> tuple[int, int]:
    """'64x48' (width x height, per eye) -> (height, width)."""
    w, h = (int(v) for v in text.lower().split("x"))
    return h, w


def make_states(world, batch: int, seed: int):
    """B reset envs (random blocks and conditions), batched on the leading axis."""
    keys = jax.random.split(jax.random.key(seed), batch)
    return jax.jit(jax.vmap(lambda k: env.reset(world, k)))(keys)


def render_fn(world, rcfg: render.RenderConfig):
    """Jitted batch renderer: (data, rgba, lights_off) -> (B, 3, H, 2W, 3) uint8."""
    one = lambda d, rgba, lights_off: render.render_pairs(rcfg, world.model, d, rgba, lights_off, world.idx.cameras)
    return jax.jit(jax.vmap(one))


def physics_fn(world):
    """Jitted batch physics of one control step: substeps x mjx.step."""
    def one(d):
        d, _ = lax.scan(lambda d, _: (mjx.step(world.model, d), None), d, None, length=world.cfg.substeps)
        return d
    return jax.jit(jax.vmap(one))


def time_fn(fn, args, warmup: int, repeats: int):
    """Compile seconds, median seconds per call and the compiled program's temporary bytes."""
    t0 = time.perf_counter()
    compiled = fn.lower(*args).compile()
    compile_s = time.perf_counter() - t0
    mem = compiled.memory_analysis()
    temp = getattr(mem, "temp_size_in_bytes", None) if mem is not None else None
    for _ in range(warmup):
        jax.block_until_ready(compiled(*args))
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(*args))
        times.append(time.perf_counter() - t0)
    return compile_s, statistics.median(times), temp


def bench_batch(world, batch: int, cfg) -> list[dict]:
    """Rows for one batch size: the physics step and the renderer in each layout."""
    h, w = parse_res(cfg.res)
    states = make_states(world, batch, cfg.seed)
    rgba = jax.jit(jax.vmap(lambda s: env.geom_rgba(world, s)))(states)
    lights = states.lights_off.astype(jnp.float32)
    c, phys_s, temp = time_fn(physics_fn(world), (states.data,), cfg.warmup, cfg.repeats)
    rows = [dict(what="physics", batch=batch, substeps=world.cfg.substeps, compile_s=c, ms=1e3 * phys_s,
                 per_s=batch / phys_s, temp_mb=temp and temp / 1e6)]
    for layout in cfg.layouts:
        rcfg = render.RenderConfig(height=h, width=w, depth=cfg.depth, geom_last=layout == "last")
        c, s, temp = time_fn(render_fn(world, rcfg), (states.data, rgba, lights), cfg.warmup, cfg.repeats)
        rows.append(dict(what=f"render_{layout}", batch=batch, res=f"{w}x{h}", depth=cfg.depth, compile_s=c,
                         ms=1e3 * s, per_s=batch / s, ratio_to_physics=s / phys_s, temp_mb=temp and temp / 1e6))
    return rows


def print_rows(rows):
    """A plain-text table."""
    print(f"{'what':<14}{'batch':>7}{'ms/call':>10}{'per s':>12}{'render/phys':>13}{'temp MB':>10}"
          f"{'compile s':>11}")
    for r in rows:
        ratio = f"{r['ratio_to_physics']:.2f}" if "ratio_to_physics" in r else "-"
        temp = f"{r['temp_mb']:.0f}" if r["temp_mb"] is not None else "-"
        print(f"{r['what']:<14}{r['batch']:>7}{r['ms']:>10.2f}{r['per_s']:>12.0f}{ratio:>13}{temp:>10}"
              f"{r['compile_s']:>11.1f}")


def parse_args():
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batches", type=cli.int_at_least(1), nargs="+", default=[64, 1024, 4096])
    p.add_argument("--res", type=cli.Size(), default="64x48", help="per-eye width x height")
    p.add_argument("--task", default="four", choices=sorted(env.TASKS))
    p.add_argument("--layouts", nargs="+", default=["major", "last"], choices=["major", "last"],
                   help="intersection-grid layouts: (geom, eye, row, col) or (eye, row, col, geom)")
    p.add_argument("--depth", action="store_true", help="also return depth")
    p.add_argument("--warmup", type=cli.int_at_least(0), default=2)
    p.add_argument("--repeats", type=cli.int_at_least(1), default=10)
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--out", default="runs/bench_render.json")
    return p.parse_args()


def main():
    """Run every batch, print, write JSON."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    cfg = parse_args()
    m = machine.describe()
    print(f"{machine.line(m)}, task {cfg.task}, {cfg.res} per eye x 6 eyes")
    world = env.make(env.EnvConfig(task=cfg.task))
    rows = []
    for b in cfg.batches:
        rows += bench_batch(world, b, cfg)
        print_rows([r for r in rows if r["batch"] == b])
    io.write_json(cfg.out, dict(meta=dict(m, settings=vars(cfg), ngeom=int(world.model.ngeom)), rows=rows))
    print(f"wrote {cfg.out}")


if __name__ == "__main__":
    cli.run(main)

"""Rendering's share of an ACT train step that draws its images from render records (sim/rerender.py).

    python benchmarks/bench_render_step.py                         # tiny preset, 24x32 per eye, batch 8
    python benchmarks/bench_render_step.py --batch 32 --image-size 64x48 --supersample 2

Times three jitted programs on the same examples (reset states of the single-block task): the train step on
stored frames, the train step rendering the frames from records, and the rendering alone (both n_obs steps of
the batch). The rendering's share is render alone / step with rendering; the step's extra time over the
stored-frames step is shown beside it. Seconds are medians over --steps calls after two warmup calls.
"""
import argparse
import statistics
import time

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu
from ptejax.sim import env, rerender
from ptejax.nn import optim
from ptejax.data import datasets
from ptejax.policies import act
from ptejax.training import train


def median_s(fn, steps: int) -> float:
    """Median wall seconds of fn() (which blocks on its result) over `steps` calls, after two warmups."""
    for _ in range(2):
        fn()
    times = []
    for _ in range(steps):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def datasets_pair(world, hw, supersample: int, n_states: int = 8):
    """The same two episodes of reset states with stored frames and with render records."""
    keys = jax.random.split(jax.random.PRNGKey(0), n_states)
    conds = jnp.arange(n_states) % 4
    states = jax.jit(jax.vmap(env.reset, in_axes=(None, 0, 0)))(world, keys, conds)
    recs = np.asarray(jax.jit(jax.vmap(rerender.record, in_axes=(None, 0)))(world, states))  # (S, R)
    frames = np.asarray(jax.jit(jax.vmap(lambda r: rerender.render_from_record(world, r, hw, supersample)))(recs))
    half = n_states // 2
    eps, lengths, seeds = datasets.synthetic(2, t_max=half, state_dim=world.cfg.state_dim, min_len=half)
    both = lambda x: x.reshape(2, half, *x.shape[1:])
    config = {rerender.KEY: rerender.manifest_entry(world)}
    return (datasets.from_episodes({**eps, "images": both(frames)}, lengths, seeds),
            datasets.from_episodes({**eps, rerender.KEY: both(recs)}, lengths, seeds, config))


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--batch", type=cli.int_at_least(1), default=8)
    p.add_argument("--steps", type=cli.int_at_least(1), default=10, help="timed calls of each program")
    p.add_argument("--image-size", type=cli.Size(), default="32x24", help="per-eye W x H the model reads")
    p.add_argument("--supersample", type=cli.int_at_least(1), default=1, help="rays per pixel side")
    args = p.parse_args()
    w, h = (int(v) for v in args.image_size.lower().split("x"))
    hw = (h, w)
    world = env.make(env.EnvConfig(task="single", image_supersample=args.supersample))
    cfg = act.preset("tiny", state_dim=world.cfg.state_dim, image_hw=hw, **act.runtime("fused", bf16=False))
    ocfg = optim.AdamWConfig(lr=1e-3, warmup_steps=1, total_steps=1000)
    with_frames, with_records = datasets_pair(world, hw, args.supersample)
    mesh = train.make_mesh()
    dev_f = datasets.to_device(with_frames)
    dev_r = train.with_renderer(datasets.to_device(with_records), with_records, cfg)
    key = jax.random.PRNGKey(1)
    init = train.init_state(key, cfg)

    def stepper(dev):
        state = [jax.tree.map(jnp.copy, init)]  # donated each call: a fresh copy per program

        def call():
            state[0], metrics = train.jit_train_step(state[0], dev, key, cfg=cfg, ocfg=ocfg,
                                                     batch_size=args.batch, mesh=mesh)
            jax.block_until_ready(metrics)
        return call

    draw = jax.jit(train.rendered_images, static_argnums=(2, 3))
    t_frames = median_s(stepper(dev_f), args.steps)
    t_render = median_s(stepper(dev_r), args.steps)
    t_draw = median_s(lambda: jax.block_until_ready(draw(key, dev_r, cfg, args.batch)), args.steps)
    device = jax.devices()[0]
    print(f"device {device.platform} ({device.device_kind}), {len(jax.devices())} device(s); preset tiny, batch "
          f"{args.batch}, {cfg.n_obs} obs steps x 3 pairs at {hw[0]}x{hw[1]} per eye, supersample {args.supersample}")
    print(f"train step, stored frames:   {1e3 * t_frames:8.1f} ms")
    print(f"train step, rendered frames: {1e3 * t_render:8.1f} ms  (+{1e3 * (t_render - t_frames):.1f} ms)")
    print(f"rendering alone:             {1e3 * t_draw:8.1f} ms  = {100 * t_draw / t_render:.0f} % of the rendering "
          f"step ({100 * (t_render - t_frames) / t_render:.0f} % by the difference of the steps)")


if __name__ == "__main__":
    cli.run(main)

"""Write an MP4 of one expert episode: the three stereo pairs tiled with an overview camera, time and status on top.

Usage: python experiments/render_episode.py [--task four] [--condition 0] [--seed 0] [--res 320x240]
                                            [--chunk 50] [--tail 1.5] [--out runs/videos/expert_<task>.mp4]

The scripted expert (ptejax.sim.expert, the demonstrations' ExpertConfig.for_task) plans the episode at
reset and acts open loop; ptejax.studies.video runs it in jitted lax.scan chunks and writes the frames (layout
and stopping rule in ptejax/studies/video.py). Policy videos (sweep_f.py) use the same code path:
ptejax.studies.video.policy_video.
"""
import argparse

from ptejax.util import cli, cpu
from ptejax.sim import env
from ptejax.studies import video


def run(args) -> video.Written:
    """Simulate, render and write the video."""
    vcfg = video.VideoConfig(res=video.parse_res(args.res), chunk=args.chunk, tail_s=args.tail,
                             overview_fovy=args.overview_fovy, fps=args.fps)
    world = env.make(env.EnvConfig(task=args.task))
    out = args.out or f"runs/videos/expert_{args.task}.mp4"
    log = lambda line: print(line, flush=True)
    return video.expert_video(world, out, args.condition, args.seed, vcfg, args.max_seconds, log=log)


def parse_args():
    """Command-line options."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--task", default="four", choices=sorted(env.TASKS))
    p.add_argument("--condition", type=int, default=0, choices=range(len(env.CONDITIONS)),
                   help="0 basic, 1 boxes swapped, 2 lights off, 3 both")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--res", type=cli.Size(640, 480), default="320x240", help="per-eye width x height (up to 640x480)")
    p.add_argument("--chunk", type=cli.int_at_least(1), default=50, help="control steps per jitted scan")
    p.add_argument("--tail", type=cli.nonneg(), default=1.5, help="seconds shown after the episode is done")
    p.add_argument("--max-seconds", type=cli.positive(), default=None, help="cut the video after this much sim time")
    p.add_argument("--overview-fovy", type=cli.between(0, 180, lo_open=True, hi_open=True), default=28.0, help="overview camera fovy (deg) in the video")
    p.add_argument("--fps", type=cli.positive(), default=None, help="default: the control rate (real time)")
    p.add_argument("--out", default=None, help="default: runs/videos/expert_<task>.mp4")
    return p.parse_args()


if __name__ == "__main__":
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    cli.run(lambda: run(parse_args()))

"""Four-block sorting, its failure breakdown, and PTE on four blocks.

    python experiments/four_block.py --policy runs/act_four/ckpt                 # f = 0 and 19, 100 episodes each
    python experiments/four_block.py --policy P --f 0 19 --sweep 13 16 22 --episodes 100 --batch 256

Every (f, episode) lane is one closed-loop episode (observe -> ACT -> PTE ensembler -> physics) with
the failure detectors of ptejax.sim.metrics carried in the scan; the lanes run as fixed-size jitted,
device-sharded batches (one compile). Episode e has condition e % 4 and key fold_in(seed, e) for
every f, so the f values are compared on the same layouts. The demonstrator (ptejax.sim.expert, the
data's own ExpertConfig) runs the same number of episodes for its time and failure breakdown.
Writes results.json (config, per-f table, demonstrator row, paper), table.csv, episodes.csv,
four_block.png and one video per f of --video-f. On a CPU, without --full, it runs 2 episodes per f.
"""
from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, determinism
from ptejax.sim import env, expert, metrics, starts
from ptejax.policies import fit, perceive, saved, track
from ptejax.closedloop import rollout_metrics, sweep
from ptejax.studies import four_block as fb


PLAN_STREAM = 0x9A1  # the demonstrator's plan key: folded from the episode's key, apart from its reset's draws


def run_expert(episodes: int, seed: int, batch: int, mcfg: metrics.MetricsConfig,
               seconds: float | None, block_order: str = "visual") -> tuple[dict, float]:
    """The demonstrator on episodes 0..episodes-1, reset where the policy's episodes reset (the same resets, so
    the speed-up compares like with like), its plans keyed apart; with failure records."""
    sys_ = env.make(env.EnvConfig(task="four", max_seconds=seconds, block_order=block_order))
    ecfg = expert.ExpertConfig.for_task("four")
    ep = np.arange(episodes)
    resets = np.asarray(sweep.episode_keys(seed, ep))  # the policy's episode keys (rollout.init resets from them)
    plans = np.asarray(jax.vmap(lambda k: jax.random.fold_in(k, PLAN_STREAM))(resets))  # apart from what reset draws
    run = lambda kr, c: rollout_metrics.expert_episodes(sys_, jnp.asarray(kr[:, 1]), jnp.asarray(c), sys_.cfg.max_steps,
                                                        ecfg, mcfg, reset_keys=jnp.asarray(kr[:, 0]))
    t0 = time.time()
    out = fb.batched(run, episodes, batch, np.stack([resets, plans], axis=1), ep % 4)
    return out | {"episode": ep}, time.time() - t0


def parse():
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--policy", help="four-block checkpoint (train_act.py's run dir or ckpt)")
    p.add_argument("--tables-from", type=Path, default=None,
                   help="no simulation: rebuild table.csv and the plot in --out from DIR/episodes.csv")
    p.add_argument("--f", type=cli.int_at_least(0), nargs="+", default=[0, fb.PAPER["pte_f"]], help="f values (the first is the baseline)")
    p.add_argument("--sweep", type=cli.int_at_least(0), nargs="*", default=[15, 17, 21, 23], help="more f values around the paper's")
    p.add_argument("--episodes", type=cli.int_at_least(1), default=100, help="episodes per f (conditions in turn)")
    p.add_argument("--expert-episodes", type=cli.int_at_least(0), default=None,
                   help="demonstrator episodes (default: --episodes; 0: none)")
    p.add_argument("--m", type=cli.finite(), default=0.05, help="ensemble weight slope (paper: 0.05)")
    p.add_argument("--batch", type=cli.int_at_least(1), default=256, help="lanes per jitted batch (a multiple of the device count)")
    p.add_argument("--stall-s", type=cli.positive(), default=metrics.MetricsConfig.stall_s)
    p.add_argument("--conflict-s", type=cli.positive(), default=metrics.MetricsConfig.conflict_s)
    p.add_argument("--seconds", type=cli.positive(), default=None, help="episode length (default: the env's, 75 s)")
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--block-order", default="visual", choices=starts.BLOCK_ORDERS,
                   help="how the blocks are numbered at reset (random: the order before 2026-12-22)")
    p.add_argument("--hold", type=cli.nonneg(), default=None, metavar="M",
                   help="a camera policy (state estimator + state policy): read each block whose estimate stays within M "
                        "metres of its first one there (perceive.hold_still; 0: off; default: the policy's own, saved.hold)")
    p.add_argument("--track", action="store_true",
                   help="a camera policy: read each block where its estimator first saw it, or in the gripper holding it "
                        "(ptejax/policies/track.py; default: the policy's own, saved.tracking; --hold M turns it off)")
    p.add_argument("--track-radius", type=cli.positive(), default=None, metavar="R",
                   help="with --track: a closing gripper takes a block within R metres (default: track.TrackConfig's)")
    p.add_argument("--track-reread", type=cli.positive(), default=None, metavar="M",
                   help="with --track: read a block whose grasp shut on nothing again once every TCP is M metres away")
    p.add_argument("--video-f", type=cli.int_at_least(0), nargs="*", default=None,
                   help="one video per f (default: the first two f; no values: no videos)")
    p.add_argument("--full", action="store_true", help="on a CPU, run the whole configuration anyway")
    p.add_argument("--allow-bad-actions", action="store_true",
                   help="exit 0 even if a lane's policy emitted non-finite actions (by default: exit status 3)")
    p.add_argument("--out", default="runs/four_block")
    args = p.parse_args()
    if (args.track_radius is not None or args.track_reread is not None) and not args.track:
        p.error(f"--track-radius {args.track_radius} / --track-reread {args.track_reread}: only with --track")
    if args.policy is None and args.tables_from is None:
        p.error("--policy is required (or --tables-from DIR to re-tabulate a saved run)")
    return args


def device_batch(want: int, lanes: int) -> int:
    """A batch size that is a multiple of the device count, at most `want` and no larger than needed."""
    n = len(jax.devices())
    return min(max(n, want - want % n), -(-lanes // n) * n)


def sizes(args) -> tuple[list[int], int, int]:
    """f values, episodes per f and demonstrator episodes; 2 each on a CPU unless --full."""
    fs = list(dict.fromkeys(args.f + args.sweep))
    small = jax.default_backend() == "cpu" and not args.full
    episodes = min(args.episodes, 2) if small else args.episodes
    n_exp = episodes if args.expert_episodes is None else args.expert_episodes
    if small:
        n_exp = min(n_exp, 2)
        print(f"CPU backend: {len(fs)} f x {episodes} episodes, {n_exp} demonstrations; --full for all of it")
    return fs, episodes, n_exp


def main():
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    determinism.deterministic_gpu_ops()  # outcomes that do not depend on the batch (ptejax/util/determinism.py)
    args = parse()
    if args.tables_from is not None:
        fb.retable(args.tables_from, Path(args.out))
        return print(f"wrote {args.out}/table.csv and four_block.png from {args.tables_from}/episodes.csv")
    fs, episodes, n_exp = sizes(args)
    batch = device_batch(args.batch, len(fs) * episodes)
    mcfg = metrics.MetricsConfig(stall_s=args.stall_s, conflict_s=args.conflict_s)
    fit.check_saved(args.policy, "four")
    loaded = saved.load(args.policy)
    given = {"radius": args.track_radius, "reread": args.track_reread}
    tcfg = track.TrackConfig(**{k: v for k, v in given.items() if v is not None}) if args.track else "own"
    spec = saved.spec(args.policy, loaded[1], args.hold, tcfg)
    held, tracked = (spec.hold, spec.track) if isinstance(spec, perceive.Perceive) else (0.0, None)
    args.hold, args.track = held, saved.reader(spec)["track"]  # recorded in the config as used
    out, wall, sys_ = fb.run_policy(loaded, fs, episodes, args.m, args.seed, batch, mcfg, args.seconds,
                                   args.block_order, held, tracked)
    print(f"{len(out['f'])} policy episodes x {sys_.cfg.max_steps} steps in {wall:.0f} s incl. compile "
          f"on {jax.devices()[0].device_kind} x {len(jax.devices())}")
    demo, demo_out, demo_wall = None, None, 0.0
    if n_exp:
        demo_out, demo_wall = run_expert(n_exp, args.seed, device_batch(args.batch, n_exp), mcfg, args.seconds,
                                         args.block_order)
        demo = fb.summarise(demo_out, np.ones(n_exp, bool)) | {"plan_mean_s": float(demo_out["plan_s"].mean())}
        print(f"{n_exp} demonstrator episodes in {demo_wall:.0f} s")
    rows = fb.table(out, fs)
    fb.print_table(rows, demo)
    config = {**vars(args), "f_all": fs, "episodes_run": episodes, "expert_episodes_run": n_exp,
              "device": jax.devices()[0].device_kind, "n_devices": len(jax.devices()), "batch": batch,
              "wall_s": wall, "expert_wall_s": demo_wall, "max_steps": sys_.cfg.max_steps,
              "ctrl_hz": sys_.cfg.ctrl_hz, "metrics": mcfg, "bad_action_lanes": sweep.bad_action_lanes(out)}
    outdir = Path(args.out)
    fb.write(outdir, config, rows, demo, out, demo_out, sys_.cfg.ctrl_dt)
    if (code := sweep.bad_action_exit(rows, args.allow_bad_actions, "four_block.py")):  # NaN/inf actions failed the run
        sys.exit(code)
    for f in (fs[:2] if args.video_f is None else args.video_f):
        from ptejax.studies import video
        video.policy_video(args.policy, "four", "all", f, args.m, args.seed, outdir / f"episode_f{f:02d}.mp4",
                           max_steps=sys_.cfg.max_steps, spec=spec)
    print(f"wrote {outdir}/results.json, table.csv, episodes.csv, four_block.png and the videos")


if __name__ == "__main__":
    cli.run(main)

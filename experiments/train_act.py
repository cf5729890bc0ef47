"""Train an ACT policy on a demonstration dataset (1 or N local devices, data parallel).

    python experiments/train_act.py --data DIR --preset base --steps 6000 --batch 256 --lr 1e-4 \\
        --out runs/act_base [--resume] [--bf16] [--images | --state-only] [--seed 0]

Writes OUT/config.json, OUT/loss.csv, OUT/loss.png, OUT/ckpt/ckpt.npz (latest, atomic) and, with
--eval-every N, OUT/eval.csv (closed-loop f = 0 success every N steps, --eval-episodes over the
four conditions, the same episodes each time; elapsed_s and each evaluation's eval_s, so
tools/compare_runs.py can set runs against training time) and OUT/ckpt_best/ckpt.npz (the best params by
success). The model's state_dim and image size come from the dataset; the preset gives the rest.
--step fused (default) runs the fast train step, --step reference the original one (same model function,
same parameters; see act.runtime). A non-finite loss stops the run with exit code 1, its last
finite checkpoint kept; a bad flag exits with code 2 and one line naming it.

Runs that span jobs. With --collect TASK EPISODES SEED the dataset is collected into --data when
that folder has no dataset (the demonstrator is deterministic given the seed, and the resumed run
checks the regenerated data's fingerprint), so only OUT needs carrying between jobs. Stop each job
with --max-seconds (the command's wall time; a checkpoint at the first log step past it) and run the
SAME command again (jobs/train_run.sh is that job): --resume continues the checkpoint in OUT (or
starts afresh when OUT has none), bit-exactly on the CPU (a GPU's atomics-based reductions may
differ in the last bits unless XLA_FLAGS=--xla_gpu_deterministic_ops=true), with loss.csv, eval.csv
and ckpt_best continued. The one command, for every job of the run:

    python experiments/train_act.py --data runs/demos_single --collect single 400 0 --out runs/act \\
        --preset base --bf16 --steps-per-call 10 --steps 20000 --eval-every 1000 --max-seconds 420 --resume

Many policies in one program. --replicas K trains K policies as ONE vmapped, jitted step (ptejax/training/
replicas.py): replica r runs seed --seed + r and, for each `--vary NAME=V1,...,VK`, its own value of NAME
(seed, lr, kl-weight, dropout, aug-shift, or episodes: FIRST:END or N, a range of the dataset's episodes);
everything else comes from the flags as for one run. Each replica is a run of its own in OUT/replica{r}
(the files above, and replica.json with its values); --resume, --max-seconds, --stop-at and --eval-every
apply to all. A list of the wrong length is refused in one line. A seed and lr sweep:

    python experiments/train_act.py --data runs/demos_single --out runs/sweep --preset small --state-only \\
        --replicas 4 --vary seed=0,1,0,1 --vary lr=1e-4,1e-4,3e-4,3e-4
"""

import argparse
import sys
import time
from pathlib import Path

import jax

from ptejax.util import checkpoint, cpu, distributed
from ptejax.util import cli as argtypes  # the flags' ranges (cli() below is this script's entry point)
from ptejax.sim import env, render_aug
from ptejax.nn import backbone, optim
from ptejax.data import datasets
from ptejax.policies import act, fit
from ptejax.closedloop import collect, evaluate
from ptejax.training import replicas, train


def parse(argv=None):
    """Command-line arguments."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--data", required=True, help="dataset directory (with manifest.json)")
    p.add_argument("--collect", nargs=3, metavar=("TASK", "EPISODES", "SEED"), default=None,
                   help="collect the dataset into --data first if it has none (ptejax/closedloop/collect.py)")
    p.add_argument("--collect-batch", type=argtypes.int_at_least(1), default=256, help="episodes per jitted collection rollout")
    p.add_argument("--out", required=True, help="run directory")
    p.add_argument("--preset", default="base", choices=sorted(act.PRESETS))
    p.add_argument("--steps", type=argtypes.int_at_least(1), default=6000)
    p.add_argument("--batch", type=argtypes.int_at_least(1), default=256)
    p.add_argument("--lr", type=argtypes.positive(), default=1e-4)
    p.add_argument("--lr-scale", choices=optim.LR_SCALING, default="none",
                   help="scale --lr by (batch / --lr-ref-batch) ('linear') or its square root ('sqrt')")
    p.add_argument("--lr-ref-batch", type=argtypes.int_at_least(1), default=256, help="the batch --lr was tuned at")
    p.add_argument("--warmup", type=argtypes.int_at_least(0), default=200)
    p.add_argument("--weight-decay", type=argtypes.nonneg(), default=1e-4)
    p.add_argument("--clip", type=argtypes.nonneg(), default=1.0, help="global-norm clip (0: off)")
    p.add_argument("--flat-adamw", action="store_true", help="AdamW as one update over the concatenated leaves")
    p.add_argument("--min-lr-ratio", type=argtypes.unit_closed(), default=0.1, help="cosine floor as a fraction of lr")
    p.add_argument("--seed", type=argtypes.seed(), default=0)
    p.add_argument("--resume", action="store_true", help="continue from OUT/ckpt if present (else start afresh)")
    p.add_argument("--overwrite", action="store_true", help="start afresh over a run already in OUT")
    p.add_argument("--init-from", default=None,
                   help="warm start: params (and normalisation) from a saved policy of the same model; fresh optimiser")
    p.add_argument("--init-backbone", default=None, metavar="FILE",
                   help="start the image backbone from a perception probe (tools/perception_probe.py --save) or a "
                        "state estimator (train_estimator.py) of this layout")
    p.add_argument("--init-transformer", default=None, metavar="POLICY",
                   help="start every leaf that fits (transformer, queries, head, CVAE) from a saved policy of other "
                        "inputs, e.g. a state policy for an image policy; its pose/action normalisation too")
    p.add_argument("--bf16", action="store_true", help="bfloat16 matmul/conv operands (and, --step fused, activations)")
    p.add_argument("--step", choices=act.STEPS, default="fused", help="the fast train step or the original one")
    p.add_argument("--steps-per-call", type=argtypes.int_at_least(1), default=1, help="optimiser steps per jitted call (a lax.scan)")
    p.add_argument("--aug-shift", type=argtypes.int_at_least(0), default=0, help="random-shift image augmentation by up to P pixels")
    lim = {n: argtypes.between(0, hi, hi_open=o) for n, (hi, o) in render_aug.LIMITS.items()}  # sim/render_aug.py
    p.add_argument("--cam-jitter-deg", type=lim["cam_jitter_deg"], default=0.0, metavar="D",
                   help="render records only: turn each stereo rig (both eyes together) by up to D degrees about "
                        "each axis, per example (e.g. 2)")
    p.add_argument("--cam-jitter-mm", type=lim["cam_jitter_mm"], default=0.0, metavar="MM",
                   help="render records only: shift each stereo rig by up to MM mm along each axis (e.g. 5)")
    p.add_argument("--light-jitter", type=lim["light_jitter"], default=0.0, metavar="X",
                   help="render records only: scale the light by a factor in [1 - X, 1 + X] per example (e.g. 0.2)")
    p.add_argument("--colour-jitter", type=lim["colour_jitter"], default=0.0, metavar="X",
                   help="render records only: scale each r, g, b of the table, floor, arms and box walls by factors "
                        "in [1 - X, 1 + X] (never the blocks' or the box marks' colours; e.g. 0.15)")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--images", dest="use_images", action="store_true", default=None)
    g.add_argument("--state-only", dest="use_images", action="store_false")
    p.add_argument("--no-state", action="store_true", help="ignore the privileged state (pose + images)")
    p.add_argument("--image-size", type=argtypes.Size(), default=None, metavar="WxH",
                   help="per-eye image size the train step renders at, for a dataset of render records "
                        "(collect_demos.py --render-state; default: the preset's); stored frames set their own")
    p.add_argument("--backbone", choices=sorted(backbone.BACKBONES), default=None)
    p.add_argument("--cnn-channels", type=argtypes.int_at_least(1), nargs="+", default=None, metavar="C",
                   help="the cnn backbone's channels, one stride-2 stage each (more stages: fewer, coarser tokens)")
    p.add_argument("--conv-impl", choices=act.CONV_IMPLS, default=None, help="override the step's convolutions")
    p.add_argument("--attn-impl", choices=act.ATTN_IMPLS, default=None,
                   help="override the step's attention (cudnn: fused, on a GPU with --bf16)")
    p.add_argument("--block-tokens", action="store_true",
                   help="the privileged state as one token per block (and one for the flags), not one token")
    p.add_argument("--aux-state", dest="aux_state_weight", type=argtypes.nonneg(), default=None, metavar="W",
                   help="auxiliary loss (weight W): predict the privileged state at t from the encoder output "
                        "(for --no-state image policies: the features must see the blocks)")
    p.add_argument("--kl-weight", type=argtypes.nonneg(), default=None)
    p.add_argument("--dropout", type=argtypes.between(0, 1, hi_open=True), default=None)
    p.add_argument("--log-every", type=argtypes.int_at_least(1), default=50)
    p.add_argument("--ckpt-every", type=argtypes.int_at_least(1), default=1000)
    p.add_argument("--eval-every", type=argtypes.int_at_least(0), default=0, help="steps between closed-loop evaluations (0: off)")
    p.add_argument("--eval-episodes", type=argtypes.int_at_least(4), default=32, help="episodes per evaluation (a multiple of 4)")
    p.add_argument("--eval-task", default=None, choices=sorted(env.TASKS), help="env task of the evaluation (default: the dataset's)")
    p.add_argument("--eval-seed", type=argtypes.seed(), default=1_000_003, help="seed of the evaluation episodes")
    p.add_argument("--eval-seconds", type=argtypes.positive(), default=None, help="evaluation episode horizon (default: the env's)")
    p.add_argument("--stop-at", type=argtypes.int_at_least(1), default=None, help="stop early (simulates preemption)")
    p.add_argument("--no-progress", action="store_true")
    p.add_argument("--max-seconds", type=argtypes.positive(), default=None,
                   help="wall-time budget of the whole command (collection and compile included): stop with a "
                        "checkpoint at the first log step past it (--resume continues)")
    p.add_argument("--replicas", type=argtypes.int_at_least(1), default=None, metavar="K",
                   help="train K policies as one vmapped program, into OUT/replica0 .. OUT/replica{K-1}; replica r "
                        "runs seed --seed + r unless --vary seed=... gives the seeds")
    p.add_argument("--vary", action="append", default=[], metavar="NAME=V1,...,VK",
                   help=f"with --replicas K: one value per replica, comma-separated, for NAME in {', '.join(replicas.VARY)} "
                        "(episodes: FIRST:END or N for the first N); repeat for several names; the rest from the flags")
    return p, p.parse_args(argv)


def model_config(args, manifest) -> act.ACTConfig:
    """The preset, with the step's runtime fields, overrides from the flags and shapes from the dataset."""
    keys = manifest["keys"]
    over = {**act.runtime(args.step, args.bf16, fused_attention=jax.default_backend() == "gpu"), "state_dim": keys["state"]["shape"][0], "use_state": not args.no_state}
    for name in ("use_images", "backbone", "conv_impl", "attn_impl", "kl_weight", "dropout", "aux_state_weight"):
        if getattr(args, name) is not None:
            over[name] = getattr(args, name)
    if args.cnn_channels is not None:
        over["cnn_channels"] = tuple(args.cnn_channels)
    if args.block_tokens:
        over["state_block_features"] = env.BLOCK_FEATURES
    if "images" in keys:
        if args.image_size is not None:
            raise ValueError(f"--image-size {args.image_size}: {args.data} stores frames, which set the size; "
                             f"it applies to a dataset of render records")
        for name in render_aug.LIMITS:  # the physical augmentation redraws the scene: records only
            if getattr(args, name):
                raise ValueError(f"--{name.replace('_', '-')} {getattr(args, name)}: {args.data} stores frames; "
                                 f"it applies to a dataset of render records (collect_demos.py --render-state)")
        _, h, w2, _ = keys["images"]["shape"]  # (3, H, 2W, 3) per step
        over["image_hw"] = (h, w2 // 2)
        over["image_supersample"] = int(manifest["config"].get("image_supersample", 1))  # how they were rendered
    elif "render" in keys and args.image_size is not None:  # the train step renders at this size
        w, h = (int(v) for v in args.image_size.lower().split("x"))
        over["image_hw"] = (h, w)
    cfg = act.preset(args.preset, **over)
    if cfg.use_images and not {"images", "render"} & set(keys):
        raise ValueError(f"{args.data}: the model uses images but the dataset has neither frames nor render "
                         f"records (keys {sorted(keys)}); pass --state-only")
    return cfg


def ensure_data(args):
    """With --collect: collect the dataset into --data unless it is there (and then the same collection)."""
    if args.collect is None:
        return
    task, episodes, seed = args.collect[0], int(args.collect[1]), int(args.collect[2])
    if not (Path(args.data) / datasets.MANIFEST).exists():
        print(f"collecting {episodes} {task} demonstrations (seed {seed}) into {args.data}", flush=True)
    collect.ensure(args.data, task, episodes, seed, batch=min(args.collect_batch, episodes),
                   image_hw=None if args.use_images is False else collect.IMAGE_HW, progress=not args.no_progress)


def run_configs(args):
    """(optimiser, train) configs from the flags; ValueError names a bad flag."""
    tcfg = train.TrainConfig(steps=args.steps, batch=args.batch, seed=args.seed, log_every=args.log_every,
                             ckpt_every=args.ckpt_every, eval_every=args.eval_every,
                             steps_per_call=args.steps_per_call, aug_shift=args.aug_shift,
                             **{name: getattr(args, name) for name in render_aug.LIMITS})
    lr = optim.scale_lr(args.lr, args.batch, args.lr_ref_batch, args.lr_scale)
    ocfg = optim.AdamWConfig(lr=lr, weight_decay=args.weight_decay, clip_norm=args.clip,
                             warmup_steps=args.warmup, total_steps=args.steps, min_lr_ratio=args.min_lr_ratio,
                             flat=args.flat_adamw)
    return ocfg, tcfg


def replica_list(args, ocfg, tcfg) -> list | None:
    """--replicas K and --vary as K replicas.Replica (None without --replicas); ValueError names a bad one."""
    if args.replicas is None:
        if args.vary:
            raise ValueError(f"--vary {args.vary[0]}: needs --replicas K")
        return None
    k = args.replicas
    values = replicas.parse_vary(k, args.seed, args.vary)
    if "lr" in values:
        values["lr"] = [optim.scale_lr(lr, args.batch, args.lr_ref_batch, args.lr_scale) for lr in values["lr"]]
    reps = [replicas.Replica(**{n.replace("-", "_"): v[r] for n, v in values.items()}) for r in range(k)]
    for rep in reps:
        replicas.run_configs(ocfg, tcfg, rep)  # a bad lr, seed or aug_shift fails here, before any collection
    return reps


def eval_task(args, manifest) -> str:
    """The evaluation's env task: --eval-task, else the collector's."""
    task = args.eval_task or manifest["config"].get("collector", {}).get("task")
    if task is None:
        raise ValueError(f"--eval-every {args.eval_every}: {args.data} does not record its task; pass --eval-task")
    return task


def main(argv=None):
    """Train; returns the final TrainState."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    t0 = time.time()
    parser, args = parse(argv)
    distributed.initialize()  # several hosts: one data-parallel program over all their devices
    try:
        if args.max_seconds is not None and not args.max_seconds > 0:
            raise ValueError(f"--max-seconds {args.max_seconds}: expected a positive number of seconds")
        ocfg, tcfg = run_configs(args)  # before any collection: a bad flag fails at once
        reps = replica_list(args, ocfg, tcfg)
        if args.collect is not None:
            args.collect = argtypes.each("--collect", args.collect, (argtypes.one_of(sorted(env.TASKS)),
                                                                     argtypes.int_at_least(1), argtypes.seed()))
        ensure_data(args)
        manifest = datasets.read_manifest(args.data)
        cfg = model_config(args, manifest)
        eval_fn = None
        if tcfg.eval_every:
            fit.check_task(cfg, eval_task(args, manifest), f"the model of {args.data}")  # --eval-task fits it
            eval_fn = evaluate.make_eval_fn(eval_task(args, manifest), cfg, args.eval_episodes, args.eval_seed,
                                            args.eval_seconds)
    except ValueError as e:
        parser.error(str(e))
    stored = "images" if "images" in manifest["keys"] else "render"  # frames, or records the step renders
    keys = ["pose", "state", "action"] + ([stored] if cfg.reads_images else [])
    ds = datasets.load(args.data, keys=keys)
    shapes = jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), cfg))
    decay = [x.size for x in jax.tree.leaves(shapes) if optim.decays(x)]
    other = [x.size for x in jax.tree.leaves(shapes) if not optim.decays(x)]
    say = print if distributed.is_main() else (lambda *a, **k: None)
    say(f"ACT {args.preset}: {act.count_params(shapes) / 1e6:.2f} M params "
          f"(decayed: {len(decay)} tensors, {sum(decay):,}; not decayed: {len(other)}, {sum(other):,}); "
          f"{act.forward_flops(cfg) / 1e9:.3f} GFLOP forward/example; step {args.step}, lr {ocfg.lr:.3g}")
    say(f"data: {ds.lengths.size} episodes, {ds.lengths.sum()} steps; "
          f"{len(jax.local_devices())} device(s): {jax.local_devices()[0].device_kind}")
    left = None if args.max_seconds is None else args.max_seconds - (time.time() - t0)
    if reps is not None:  # K runs at once, each a run of its own in OUT/replica{r}
        return replicas.fit(ds, cfg, ocfg, tcfg, reps, [Path(args.out) / f"replica{r}" for r in range(len(reps))],
                            resume=args.resume, stop_at=args.stop_at, eval_fn=eval_fn, progress=not args.no_progress,
                            init_from=args.init_from, init_backbone=args.init_backbone, overwrite=args.overwrite,
                            init_transformer=args.init_transformer, max_seconds=left)
    return train.fit(ds, cfg, ocfg, tcfg, args.out, resume=args.resume, stop_at=args.stop_at, eval_fn=eval_fn,
                     progress=not args.no_progress, init_from=args.init_from, init_backbone=args.init_backbone,
                     init_transformer=args.init_transformer, max_seconds=left, overwrite=args.overwrite)


def cli() -> int:
    """main() with the run's expected failures as one line and an exit code (1: non-finite loss, 2: refused)."""
    try:
        main()
    except train.NonFiniteError as e:
        print(f"train_act: {e}", file=sys.stderr)
        return 1
    except (checkpoint.CheckpointError, datasets.DatasetError, FileExistsError, FileNotFoundError, ValueError) as e:
        print(f"train_act: error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(cli())

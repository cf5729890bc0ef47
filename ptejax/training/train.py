"""Training ACT: the loss, the jitted train step (sampling and augmentation inside), the loop.

Data parallel: a 1-D mesh named "data" over the devices of all processes; params, optimiser state and the
dataset are replicated, the sampled batch is constrained to be sharded on its leading axis, and
XLA inserts the gradient all-reduce. The same code runs on 1 or 8 devices. Every random draw of
step s comes from fold_in(train_key, s), so a resumed run repeats an uninterrupted one exactly.
`steps_per_call` > 1 runs that many steps as one `lax.scan` inside one jitted call (the host
dispatches once per n steps and never waits in between); 1 is the original one-step program.

A run stops with a non-zero exit (NonFiniteError) at the first non-finite loss or gradient norm;
its latest checkpoint is then the last finite one, since every checkpoint step first checks
every step before it. Evaluation (`eval_fn`) results go to eval.csv; when they hold "success",
the best parameters by success (ties: the later step) are kept in ckpt_best/.
"""

import contextlib
import dataclasses
import math
import signal
import threading
import time
from pathlib import Path
from typing import NamedTuple

import jax
import jax.numpy as jnp
from jax.sharding import Mesh, NamedSharding, PartitionSpec as P

from ptejax.util import checkpoint, distributed, io, keys, runlog
from ptejax.sim import render_aug, rerender
from ptejax.nn import augment, optim
from ptejax.data import datasets
from ptejax.policies import act, saved, probe

@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """Static loop settings; steps, batch, seed, steps_per_call and aug_shift fix the trajectory."""

    steps: int = 1000
    batch: int = 256
    seed: int = 0
    log_every: int = 50
    ckpt_every: int = 1000
    eval_every: int = 0  # 0: no periodic evaluation
    steps_per_call: int = 1  # optimiser steps per jitted call (a lax.scan); every *_every a multiple of it
    aug_shift: int = 0  # random-shift augmentation of the images by up to this many pixels (0: off)
    # physical augmentation of images rendered from render records (sim/render_aug.py; 0: off)
    cam_jitter_deg: float = 0.0
    cam_jitter_mm: float = 0.0
    light_jitter: float = 0.0
    colour_jitter: float = 0.0

    @property
    def render_aug(self) -> render_aug.RenderAugConfig:
        """The physical augmentation the train step applies where it renders its images."""
        return render_aug.RenderAugConfig(**{name: getattr(self, name) for name in render_aug.LIMITS})

    def __post_init__(self):
        """One clear error per bad value."""
        self.render_aug  # noqa: B018  (RenderAugConfig checks its ranges)
        for name, low in (("steps", 1), ("batch", 1), ("log_every", 1), ("ckpt_every", 1), ("eval_every", 0),
                          ("steps_per_call", 1), ("aug_shift", 0)):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v < low:
                raise ValueError(f"{name}={v!r}: expected an integer >= {low}")
        n = self.steps_per_call
        for name in ("steps", "log_every", "ckpt_every", "eval_every"):
            if getattr(self, name) % n:
                raise ValueError(f"{name}={getattr(self, name)} is not a multiple of steps_per_call={n}")


RESUMABLE = ("log_every", "ckpt_every", "eval_every")  # may change between kill and resume


class TrainState(NamedTuple):
    """Everything a step updates: params and optimiser state."""

    params: dict
    opt: optim.OptState


class NonFiniteError(RuntimeError):
    """The loss or gradient norm went non-finite; the run stopped with its last finite checkpoint."""


# ----------------------------------------------------------------------------- loss and step


def example_loss(params, cfg, obs, action, is_pad, key, train):
    """(sum of masked |error|, count of valid entries, KL, auxiliary state L1) for ONE example."""
    out = act.forward(params, cfg, obs, action, is_pad, key=key, train=train)
    pred, mu, logvar = out["pred"], out["mu"], out["logvar"]
    valid = (~is_pad)[:, None].astype(jnp.float32)  # (k, 1)
    l1 = jnp.sum(jnp.abs(pred - action) * valid)
    kl = -0.5 * jnp.sum(1.0 + logvar - jnp.square(mu) - jnp.exp(logvar))
    aux = jnp.zeros(())
    if cfg.aux_state_weight:  # the state at t (normalised), whether or not the model reads it
        aux = jnp.mean(jnp.abs(act.aux_state(params, cfg, out["memory"]) - obs["state"][-1]))
    return l1, valid.sum() * cfg.action_dim, kl, aux


def loss_fn(params, cfg, batch, key, train=True):
    """Masked L1 over the batch's valid actions + kl_weight * mean KL (+ aux_state_weight * the auxiliary
    state L1). Returns (loss, metrics)."""
    keys = jax.random.split(key, batch["action"].shape[0])  # one key per example
    f = lambda o, a, m, k: example_loss(params, cfg, o, a, m, k, train)
    l1_sum, count, kl, aux = jax.vmap(f)(batch["obs"], batch["action"], batch["is_pad"], keys)
    l1 = l1_sum.sum() / jnp.maximum(count.sum(), 1.0)
    kl = kl.mean()
    loss = l1 + cfg.kl_weight * kl
    metrics = {"loss": loss, "l1": l1, "kl": kl}
    if cfg.aux_state_weight:
        metrics["aux"] = aux.mean()
        loss = loss + cfg.aux_state_weight * metrics["aux"]
        metrics["loss"] = loss
    return loss, metrics


def make_mesh(devices=None) -> Mesh:
    """A 1-D mesh named "data" over `devices` (default: every process's devices)."""
    return distributed.mesh("data", devices)


def replicated(mesh) -> NamedSharding:
    """Sharding that puts a full copy on every device of the mesh."""
    return NamedSharding(mesh, P())


def run_keys(seed: int) -> tuple:
    """(init key, train key) of the run with this seed."""
    return tuple(jax.random.split(keys.stream("train", seed)))  # the run's own namespace (util/keys.py)


HYPER = ("lr", "kl_weight", "dropout", "shift", "span")  # what `hyper` may override (training/replicas.py)


RENDER_WORLD = "render_world"  # dev_ds entry: the world a dataset's render records are drawn in (with_renderer)
RENDER_AUG = "render_aug"  # dev_ds entry: the physical augmentation of the rendered images, where on (static)


def with_renderer(dev_ds, ds, cfg, sharding=None, aug=render_aug.RenderAugConfig()) -> dict:
    """dev_ds with the world its render records are drawn in (and the augmentation `aug`, where on), where the
    dataset stores records, not frames, and the model reads images (else dev_ds unchanged: stored frames)."""
    if not (cfg.use_images and rerender.KEY in ds.arrays and "images" not in ds.arrays):
        if aug.on:
            raise ValueError(f"{aug}: physical augmentation needs images rendered in the step, from a dataset of "
                             f"render records (collect_demos.py --render-state) and a model that reads images")
        return dev_ds
    world = rerender.world_of(ds.manifest.get("config", {}).get(rerender.KEY), "dataset config")
    if ds.arrays[rerender.KEY].shape[1:] != (rerender.record_dim(world),):
        raise ValueError(f"render records of shape {ds.arrays[rerender.KEY].shape[1:]}: expected "
                         f"({rerender.record_dim(world)},) for task {world.cfg.task!r}")
    return {**dev_ds, RENDER_WORLD: distributed.put_lanes(world, sharding), **({RENDER_AUG: aug} if aug.on else {})}


def rendered_images(key, dev_ds, cfg, batch_size, sharding=None, span=None, aug_key=None):
    """The observation steps datasets.sample draws with `key`, rendered on the device from their records at the
    model's resolution: (B, n_obs, 3, H, 2W, 3) uint8, the stored frames' layout. With dev_ds[RENDER_AUG],
    each example's scene is augmented by one draw of `aug_key`, the same for its observation steps."""
    if RENDER_WORLD not in dev_ds:
        raise ValueError(f"the dataset stores render records ({rerender.KEY!r}), not images: build dev_ds with "
                         "train.with_renderer(dev_ds, ds, cfg) so the step can render them")
    obs_idx, _, _ = datasets.sample_indices(key, dev_ds, batch_size, cfg.chunk, cfg.n_obs, span)  # as sample's
    if sharding is not None:
        obs_idx = jax.lax.with_sharding_constraint(obs_idx, sharding)  # each device renders its own examples
    world, aug = dev_ds[RENDER_WORLD], dev_ds.get(RENDER_AUG)
    hw, ss, recs = cfg.image_hw, world.cfg.image_supersample, dev_ds["arrays"][rerender.KEY][obs_idx]  # (B, n_obs, R)
    if aug is None:
        with jax.named_scope("render"):
            return jax.vmap(jax.vmap(lambda rec: rerender.render_from_record(world, rec, hw, ss)))(recs)
    if aug_key is None:
        raise ValueError(f"{aug}: rendered_images needs aug_key, the key of the augmentation's draws")
    draw = lambda rec, k: render_aug.render_record(world, rec, hw, ss, k, aug)
    example = lambda steps, k: jax.vmap(lambda rec: draw(rec, k))(steps)  # one draw for its n_obs steps
    with jax.named_scope("render"):
        return jax.vmap(example)(recs, jax.random.split(aug_key, batch_size))


def train_step(state, dev_ds, key, cfg, ocfg, batch_size, mesh, aug_shift=0, hyper=None):
    """Sample a batch on device, (augment it,) take one AdamW step. Returns (state, metrics).

    hyper: traced values of some of HYPER overriding the configs' (shift: the augmentation's, <= aug_shift;
    span: the (lo, hi) flat steps sampled), so one compiled step serves runs that differ in them. mesh None:
    the batch is not constrained to a "data" axis (replicas sharded over the devices instead)."""
    hyper = hyper or {}
    if "kl_weight" in hyper or "dropout" in hyper:
        cfg = dataclasses.replace(cfg, **{k: hyper[k] for k in ("kl_weight", "dropout") if k in hyper})
    k_batch, k_model = jax.random.split(key)
    batch = datasets.sample(k_batch, dev_ds, batch_size, cfg.chunk, cfg.n_obs,
                        sharding=None if mesh is None else NamedSharding(mesh, P("data")),  # (B, ...) split over devices
                        span=hyper.get("span"))
    if cfg.use_images and "images" not in batch["obs"] and rerender.KEY in dev_ds["arrays"]:  # records, not frames
        images = rendered_images(k_batch, dev_ds, cfg, batch_size, None if mesh is None else
                                 NamedSharding(mesh, P("data")), hyper.get("span"), jax.random.fold_in(key, 3))
        batch = {**batch, "obs": {**batch["obs"], "images": images}}
    if aug_shift and cfg.use_images:
        images = augment.random_shift(jax.random.fold_in(key, 2), batch["obs"]["images"], aug_shift,
                                      hyper.get("shift"))
        batch = {**batch, "obs": {**batch["obs"], "images": images}}
    grad_fn = jax.value_and_grad(loss_fn, has_aux=True)
    (_, metrics), grads = grad_fn(state.params, cfg, batch, k_model)
    lr = optim.warmup_cosine(state.opt.step, ocfg, hyper.get("lr"))
    params, opt = optim.update(grads, state.opt, state.params, ocfg, lr=lr)
    metrics = {**metrics, "grad_norm": optim.global_norm(grads), "lr": lr}
    return TrainState(params, opt), metrics


def train_steps(state, dev_ds, train_key, cfg, ocfg, batch_size, mesh, n, aug_shift=0, hyper=None):
    """n train steps as one lax.scan, step s keyed by fold_in(train_key, s). Returns (state, metrics (n,))."""
    def body(state, _):
        key = jax.random.fold_in(train_key, state.opt.step)
        return train_step(state, dev_ds, key, cfg, ocfg, batch_size, mesh, aug_shift, hyper)
    return jax.lax.scan(body, state, None, length=n)


# One compiled program per static signature; the state's buffers are donated and reused in place.
STATIC = ("cfg", "ocfg", "batch_size", "mesh", "aug_shift")
jit_train_step = jax.jit(train_step, static_argnames=STATIC, donate_argnums=0)
jit_train_steps = jax.jit(train_steps, static_argnames=STATIC + ("n",), donate_argnums=0)


def init_state(key, cfg) -> TrainState:
    """Fresh params and optimiser state."""
    params = act.init(key, cfg)
    return TrainState(params, optim.init(params))


# ----------------------------------------------------------------------------- checkpoints


def run_meta(cfg, ocfg, tcfg, ds, episodes=None) -> dict:
    """JSON metadata describing a run: configs, normalisation stats, dataset identity (and the range
    [first, end) of its episodes the run sampled, where it sampled a subset: a replica's)."""
    data = {"fingerprint": ds.fingerprint, "config": ds.manifest.get("config", {})}
    return {"config": {"model": cfg.to_dict(), "optim": dataclasses.asdict(ocfg),
                       "train": dataclasses.asdict(tcfg)},
            "norm": datasets.norm_to_json(ds.norm),
            "data": data if episodes is None else {**data, "episodes": [int(e) for e in episodes]}}


def due(tcfg: TrainConfig, done: int, end: int, evaluates: bool) -> tuple[bool, bool, bool]:
    """After `done` steps of a run ending at `end`: (log, evaluate, checkpoint) due; log whenever either is."""
    due_eval = bool(evaluates and tcfg.eval_every and done % tcfg.eval_every == 0)
    due_ckpt = done % tcfg.ckpt_every == 0 or done == end
    return done % tcfg.log_every == 0 or due_ckpt or due_eval, due_eval, due_ckpt


def save_state(out_dir, state, cfg, ocfg, tcfg, ds, episodes=None):
    """Write the run's latest checkpoint atomically (params, optimiser state, step, meta)."""
    tree = {"params": state.params, "opt": state.opt}
    meta = {"step": int(state.opt.step), **run_meta(cfg, ocfg, tcfg, ds, episodes)}
    checkpoint.save(Path(out_dir) / saved.CKPT, tree, meta)


def with_defaults(cls, stored: dict) -> dict:
    """A stored dataclass dict with the fields added since it was written at their defaults."""
    return {**{f.name: f.default for f in dataclasses.fields(cls)}, **stored}


def restore_state(path, cfg, ocfg, tcfg, ds) -> TrainState:
    """Load a run's checkpoint, refusing one written by another config or dataset."""
    flat, meta = checkpoint.read(path)
    try:
        c, fingerprint = meta["config"], meta["data"]["fingerprint"]
        diff = (saved.config_diff(saved.model_config(meta, path).to_dict(), cfg.to_dict(), "model")
                + saved.config_diff(with_defaults(optim.AdamWConfig, c["optim"]), dataclasses.asdict(ocfg), "optim")
                + saved.config_diff(with_defaults(TrainConfig, c["train"]), dataclasses.asdict(tcfg), "train",
                                     RESUMABLE))
    except (KeyError, TypeError) as e:
        raise checkpoint.CheckpointError(f"{path}: not a training checkpoint (metadata lacks {e})") from None
    if fingerprint != ds.fingerprint:
        diff.append(f"dataset fingerprint: checkpoint {fingerprint[:12]}..., this run {ds.fingerprint[:12]}...")
    if diff:
        raise checkpoint.CheckpointError(f"{path}: cannot resume, the run differs: " + "; ".join(diff))
    like = jax.eval_shape(lambda: init_state(jax.random.PRNGKey(0), cfg))
    tree = checkpoint.build(flat, {"params": like.params, "opt": like.opt}, path)
    return TrainState(tree["params"], tree["opt"])


# ----------------------------------------------------------------------------- loop


@contextlib.contextmanager
def sigterm_raises():
    """Within: SIGTERM raises KeyboardInterrupt, so a killed run's cleanup (temp files) still runs."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def handler(signum, frame):
        raise KeyboardInterrupt(f"signal {signum}")

    previous = signal.signal(signal.SIGTERM, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def starts(init_from=None, init_backbone=None, init_transformer=None) -> dict:
    """What a run's params started from, for its config.json ({} for a fresh init)."""
    given = (("init_from", init_from), ("init_backbone", init_backbone), ("init_transformer", init_transformer))
    return {k: str(v) for k, v in given if v is not None}


def start_params(key, cfg, ds, init_from=None, init_backbone=None, log=print, init_transformer=None) -> tuple:
    """(params a fresh run starts from, or None for act.init(key, cfg); ds with the normalisation to use).

    init_from: a saved policy (a warm start; its normalisation too). init_backbone: a perception probe or
    state estimator whose image backbone replaces the fresh or warm one. init_transformer: a saved policy
    of other inputs (e.g. a state policy) whose matching leaves start this one (saved.transfer)."""
    if init_from is not None and init_transformer is not None:
        raise ValueError(f"init_from={init_from} and init_transformer={init_transformer}: "
                         "one start of the params, not two")
    warm = None
    if init_transformer is not None:
        warm, norm, taken = saved.transfer(init_transformer, cfg, act.init(key, cfg))
        ds = dataclasses.replace(ds, norm={**ds.norm, **norm})
        log(f"transfer from {init_transformer}: {len(taken)} leaves and its pose/action normalisation")
    if init_from is not None:
        warm, norm = saved.warm_start(init_from, cfg, jax.random.fold_in(key, 1))
        if not cfg.use_state:  # the state is not an input: keep this data's stats (another task's size)
            norm = {**norm, "state": ds.norm["state"]}
        ds = dataclasses.replace(ds, norm=norm)
        log(f"warm start: params and normalisation from {init_from}, fresh optimiser state")
    if init_backbone is not None:
        warm = {**(act.init(key, cfg) if warm is None else warm), "backbone": probe.backbone_params(init_backbone, cfg)}
        log(f"image backbone from {init_backbone}")
    return warm, ds


def start_state(out, cfg, ocfg, tcfg, ds, key, resume, log, warm=None, overwrite=False) -> TrainState:
    """Fresh state (with the params `warm` if given), or the checkpoint in `out` when resuming."""
    ckpt = Path(out) / saved.CKPT
    if ckpt.exists() and not (resume or overwrite):  # a forgotten --resume would silently restart from scratch
        raise FileExistsError(f"{out} already holds a run ({ckpt}): pass resume=True (--resume) to continue it, "
                              f"overwrite=True (--overwrite) to start afresh over it, or another out dir")
    if resume and ckpt.exists():
        state = restore_state(ckpt, cfg, ocfg, tcfg, ds)
        log(f"resumed {ckpt} at step {int(state.opt.step)}")
        return state
    if resume:
        log(f"--resume: no checkpoint at {ckpt}, starting fresh")
    return init_state(key, cfg) if warm is None else TrainState(warm, optim.init(warm))


class Best:
    """The best evaluation so far by success, and its params in out/ckpt_best (dropped if past a resume)."""

    def __init__(self, out, start_step, eval_rows):
        """Best success among eval rows up to start_step; a ckpt_best from later steps is removed."""
        self.path = Path(out) / saved.BEST
        scored = [r for r in eval_rows if "success" in r]
        self.value = max((float(r["success"]) for r in scored), default=-math.inf)
        if self.path.exists() and checkpoint.read(self.path)[1].get("step", 0) > start_step:
            self.path.unlink()
            self.path.with_suffix(".json").unlink(missing_ok=True)

    def update(self, results, params, step, meta):
        """Keep params if results["success"] is at least the best so far."""
        if "success" in results and results["success"] >= self.value:
            self.value = results["success"]
            checkpoint.save(self.path, {"params": params}, {"step": step, "eval": results, **meta})


def fit(ds, cfg, ocfg, tcfg, out_dir, *, resume=False, stop_at=None, eval_fn=None, mesh=None,
        progress=True, log=print, max_seconds=None, init_from=None, init_backbone=None, overwrite=False,
        init_transformer=None) -> TrainState:
    """Train on `ds`, writing out_dir/{config.json, loss.csv, loss.png, ckpt/, eval.csv, ckpt_best/}.

    Args:
      resume: continue from out_dir/ckpt if it exists (must be the same configs and dataset).
      overwrite: start afresh even if out_dir holds a checkpoint (otherwise that raises FileExistsError).
      stop_at: stop after this many steps (as if killed) while keeping the `tcfg.steps` schedule.
      eval_fn: called as eval_fn(params, cfg, norm, step) -> {name: float} every tcfg.eval_every
        steps (0: never); results go to out_dir/eval.csv; with a "success" entry the best params
        by success are kept in out_dir/ckpt_best.
      mesh: a 1-D "data" mesh (default: all devices of all processes).
      max_seconds: stop (with a checkpoint) at the first log step past this wall time; --resume goes on.
      init_from: a saved policy (checkpoint or export) to start the params from (a warm start: fresh
        optimiser, schedule from step 0); the run then uses that policy's normalisation statistics,
        so the continued model sees its inputs scaled as before.
      init_backbone: a saved perception probe (probe.save) or state estimator of this model's image layout
        whose backbone replaces the fresh (or warm) one: a pretrained image backbone.
      init_transformer: a saved policy of other inputs whose matching leaves start this model (saved.transfer).
    Raises:
      NonFiniteError: a non-finite loss or gradient norm (loss.csv shows it; ckpt/ holds the last finite state).
    """
    from tqdm import tqdm

    out, n = Path(out_dir), tcfg.steps_per_call
    out.mkdir(parents=True, exist_ok=True)
    mesh = make_mesh() if mesh is None else mesh
    if tcfg.batch % mesh.size:
        raise ValueError(f"batch {tcfg.batch} is not divisible by the {mesh.size} devices")
    if stop_at is not None and (stop_at < 1 or stop_at % n):
        raise ValueError(f"stop_at={stop_at}: expected a positive multiple of steps_per_call={n}")
    if cfg.use_images and 2 * tcfg.aug_shift >= min(cfg.image_hw):
        raise ValueError(f"aug_shift={tcfg.aug_shift}: must be below half the image size {cfg.image_hw}")
    k_init, k_train = run_keys(tcfg.seed)
    warm, ds = start_params(k_init, cfg, ds, init_from, init_backbone, log, init_transformer)
    state = start_state(out, cfg, ocfg, tcfg, ds, k_init, resume, log, warm, overwrite)
    state = distributed.put_lanes(state, replicated(mesh))
    start, end = int(state.opt.step), min(tcfg.steps, stop_at or tcfg.steps)
    meta = run_meta(cfg, ocfg, tcfg, ds)
    io.write_json(out / "config.json", {**meta, "start": starts(init_from, init_backbone, init_transformer)})
    dev_ds = with_renderer(datasets.to_device(ds, replicated(mesh)), ds, cfg, replicated(mesh), tcfg.render_aug)
    loss_log = runlog.StepLog(out / "loss.csv", start, runlog.LOG_FIELDS + ("aux",) * bool(cfg.aux_state_weight))
    eval_log = runlog.StepLog(out / "eval.csv", start)
    best = Best(out, start, eval_log.rows)
    statics = dict(cfg=cfg, ocfg=ocfg, batch_size=tcfg.batch, mesh=mesh, aug_shift=tcfg.aug_shift)
    bar = tqdm(total=tcfg.steps, initial=start, disable=not progress, dynamic_ncols=True)
    pending, t0, done = [], time.time(), start
    with sigterm_raises(), bar:
        while done < end:
            if n == 1:
                state, metrics = jit_train_step(state, dev_ds, jax.random.fold_in(k_train, done), **statics)
            else:
                state, metrics = jit_train_steps(state, dev_ds, k_train, n=n, **statics)
            pending.append((done + 1, metrics))
            done += n
            bar.update(n)
            due_log, due_eval, due_ckpt = due(tcfg, done, end, eval_fn is not None)
            if not due_log:
                continue
            rows, pending = runlog.flush_metrics(pending, time.time() - t0), []  # a device sync, only at these steps
            loss_log.write(rows)
            bar.set_postfix(loss=f"{rows[-1]['loss']:.4f}")
            if (bad := runlog.first_non_finite(rows)) is not None:
                kept = f"{out / saved.CKPT} holds the last finite checkpoint" if (out / saved.CKPT).exists() \
                    else "no checkpoint was written before it"
                raise NonFiniteError(f"loss {bad['loss']} / grad norm {bad['grad_norm']} at step {bad['step']}: "
                                     f"stopped; {kept}")
            if due_eval:
                t_eval = time.time()
                results = eval_fn(state.params, cfg, ds.norm, done)
                # elapsed_s counts the evaluations (eval_s each, its compile in the first): subtract for train time
                eval_log.write([{"step": done, "elapsed_s": round(time.time() - t0, 3),
                                 "eval_s": round(time.time() - t_eval, 3), **results}])
                best.update(results, state.params, done, meta)
            # all processes must stop at the same step: the first host past its budget stops them all
            timed_out = (max_seconds is not None and done < end
                         and distributed.any_process(time.time() - t0 > max_seconds))
            if due_ckpt or timed_out:
                save_state(out, state, cfg, ocfg, tcfg, ds)
            if timed_out:
                log(f"time budget of {max_seconds:.0f} s reached at step {done}; checkpointed")
                break
    runlog.plot_run(out)
    return state

"""K policies trained as ONE vmapped, jitted program: seeds and shape-free hyperparameters per replica.

Each replica is a whole run of train.fit: its own configs (the model's kl_weight and dropout, the
optimiser's lr, the run's seed and aug_shift), folder, loss.csv, ckpt/, eval.csv and ckpt_best/, so its
checkpoint is an ordinary training checkpoint (saved.load reads it; train.fit with the replica's configs
resumes it alone). The step is train.train_step vmapped over the stacked states, train keys and per-replica
values; the values that differ between replicas are traced (train_step's `hyper`), so one compile serves
every K-tuple of them (those shared stay static: the step is then the single run's, see `program`). The
episode subset is a contiguous range of the dataset's episodes (the flat steps sampled), normalised by
the whole dataset's statistics. With several devices the K axis is split over them (K a multiple of their
number, else fewer are used); nothing crosses replicas, so the devices do not communicate.

A replica whose loss goes non-finite stops (its log ends at that step, its ckpt/ is its last finite one)
while the others go on; the run then ends with NonFiniteError naming it. The K checkpoints are written
together with SIGTERM held off, so a killed run resumes with all replicas at one step.
"""

import contextlib
import dataclasses
import json
import signal
import threading
import time
from pathlib import Path

import jax
import numpy as np
from jax.sharding import NamedSharding, PartitionSpec as P

from ptejax.util import checkpoint, distributed, io, runlog
from ptejax.data import datasets
from ptejax.policies import saved
from ptejax.training import train

VARIED = ("seed", "lr", "kl_weight", "dropout", "aug_shift", "episodes")  # what a replica may set
INFO = "replica.json"  # each replica's folder: its index and values (the episode range is checked on resume)


@dataclasses.dataclass(frozen=True)
class Replica:
    """One replica's values; None: the base run's (episodes None: every episode; else [first, end))."""

    seed: int = 0
    lr: float | None = None
    kl_weight: float | None = None
    dropout: float | None = None
    aug_shift: int | None = None
    episodes: tuple | None = None

    def __post_init__(self):
        """One clear error per bad value (the configs check lr, seed and aug_shift themselves)."""
        if self.kl_weight is not None and not (np.isfinite(self.kl_weight) and self.kl_weight >= 0):
            raise ValueError(f"kl_weight={self.kl_weight!r}: expected a finite number >= 0")
        if self.dropout is not None and not 0 <= self.dropout < 1:
            raise ValueError(f"dropout={self.dropout!r}: expected a number in [0, 1)")
        e = self.episodes
        if e is not None and not (len(e) == 2 and all(isinstance(x, int) for x in e) and 0 <= e[0] < e[1]):
            raise ValueError(f"episodes={e!r}: expected a range (first, end) with 0 <= first < end")


def run_configs(ocfg, tcfg, rep: Replica) -> tuple:
    """(optimiser, train) configs of the single run this replica is (ValueError: a bad lr, seed or aug_shift)."""
    train.run_keys(rep.seed)  # refuses a seed the key derivation cannot take
    return (dataclasses.replace(ocfg, lr=ocfg.lr if rep.lr is None else rep.lr),
            dataclasses.replace(tcfg, seed=rep.seed, aug_shift=tcfg.aug_shift if rep.aug_shift is None else rep.aug_shift))


def configs(cfg, ocfg, tcfg, rep: Replica) -> tuple:
    """(model, optimiser, train) configs of the single run this replica is."""
    kl, drop = (cfg.kl_weight if rep.kl_weight is None else rep.kl_weight), (cfg.dropout if rep.dropout is None else rep.dropout)
    return (dataclasses.replace(cfg, kl_weight=kl, dropout=drop), *run_configs(ocfg, tcfg, rep))


def span(ds, episodes) -> tuple:
    """The (lo, hi) flat steps of episodes [first, end) of `ds` (None: all of them)."""
    n = len(ds.lengths)
    if episodes is None:
        return 0, int(ds.lengths.sum())
    first, end = episodes
    if end > n:
        raise ValueError(f"episodes {first}:{end}: the dataset has {n} episodes")
    return int(ds.starts[first]), int(ds.starts[end - 1] + ds.lengths[end - 1])


def values(cfg_r, ocfg_r, tcfg_r, steps) -> dict:
    """One replica's values of train.train_step's `hyper` names."""
    return {"lr": np.float32(ocfg_r.lr), "kl_weight": np.float32(cfg_r.kl_weight),
            "dropout": np.float32(cfg_r.dropout), "shift": np.int32(tcfg_r.aug_shift),
            "span": np.asarray(steps, np.int32)}


def program(runs, steps, whole) -> tuple:
    """(static model config, optimiser config, augmentation pad; stacked `hyper`) of the K replicas' step.

    Only the values that differ between replicas are traced (a span whenever one replica samples a subset);
    the shared ones stay in the static configs, so the step computes what the single run's does: a traced
    constant (a kl_weight of 10.0, a dropout of 0.0) stops XLA folding it and rounds a few gradients
    differently, and a traced dropout rate of 0 still draws its masks."""
    each = [values(*run, s) for run, s in zip(runs, steps)]
    varied = [k for k in each[0] if any(not np.array_equal(v[k], each[0][k]) for v in each)]
    if any(tuple(s) != tuple(whole) for s in steps) and "span" not in varied:
        varied.append("span")
    cfg, ocfg, _ = runs[0]
    pad = max(t.aug_shift for _, _, t in runs)
    return cfg, ocfg, pad, stack([{k: v[k] for k in varied} for v in each])


def stack(trees):
    """A list of equal pytrees -> one pytree with a leading replica axis."""
    return jax.tree.map(lambda *x: np.stack([np.asarray(v) for v in x]), *trees)


def unstack(tree, r):
    """Replica r of a stacked pytree."""
    return jax.tree.map(lambda x: x[r], tree)


def replica_steps(states, dev_ds, train_keys, hyper, cfg, ocfg, batch_size, aug_shift, n=None):
    """Every replica's next step (n None, as fit's one-step call) or n steps (a lax.scan, as fit's)."""
    def one(state, k, h):
        if n is None:  # fit keys step s by fold_in(train_key, s): the same key here from the state's step
            return train.train_step(state, dev_ds, jax.random.fold_in(k, state.opt.step), cfg, ocfg, batch_size,
                                    None, aug_shift, h)
        return train.train_steps(state, dev_ds, k, cfg, ocfg, batch_size, None, n, aug_shift, h)
    return jax.vmap(one)(states, train_keys, hyper)


jit_replica_steps = jax.jit(replica_steps, static_argnames=("cfg", "ocfg", "batch_size", "aug_shift", "n"),
                            donate_argnums=0)


def replica_mesh(k: int, devices=None):
    """A 1-D "replicas" mesh over the most local devices whose number divides k."""
    devices = list(jax.local_devices() if devices is None else devices)
    d = max(i for i in range(1, len(devices) + 1) if k % i == 0)
    return distributed.mesh("replicas", devices[:d])


@contextlib.contextmanager
def sigterm_held():
    """Within: a SIGTERM waits (it is raised as KeyboardInterrupt on leaving), so K writes happen together."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    got = []
    previous = signal.signal(signal.SIGTERM, lambda signum, frame: got.append(signum))
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)
    if got:
        raise KeyboardInterrupt(f"signal {got[0]}")


def check_info(out, info, resume):
    """On resume, refuse a replica folder written with another episode range (the configs check the rest)."""
    path = Path(out) / INFO
    if resume and path.exists() and (Path(out) / saved.CKPT).exists():
        old = json.loads(path.read_text())
        if old.get("episodes") != info["episodes"]:
            raise checkpoint.CheckpointError(f"{out}: cannot resume, the run differs: episodes: checkpoint "
                                             f"{old.get('episodes')}, this run {info['episodes']}")


def fit(ds, cfg, ocfg, tcfg, replicas, out_dirs, *, resume=False, stop_at=None, eval_fn=None, devices=None,
        progress=True, log=print, max_seconds=None, init_from=None, init_backbone=None, overwrite=False,
        init_transformer=None):
    """train.fit for K = len(replicas) runs at once, replica r into out_dirs[r]. Returns the stacked TrainState.

    cfg/ocfg/tcfg are the base run's; each Replica overrides its values (train.fit's arguments otherwise).
    eval_fn is called per replica as eval_fn(params_r, cfg, norm, step), with the BASE cfg (inference reads
    neither kl_weight nor dropout). devices: the local devices the K axis is split over (default: all of them;
    the most whose number divides K).
    Raises:
      NonFiniteError: after the others finished, naming the replicas whose loss went non-finite.
    """
    from tqdm import tqdm

    k, n = len(replicas), tcfg.steps_per_call
    if k < 1:
        raise ValueError(f"replicas={k}: expected at least 1")
    if len(out_dirs) != k or len({Path(o).resolve() for o in out_dirs}) != k:
        raise ValueError(f"{len(out_dirs)} output folders for {k} replicas: expected {k} distinct ones")
    if stop_at is not None and (stop_at < 1 or stop_at % n):
        raise ValueError(f"stop_at={stop_at}: expected a positive multiple of steps_per_call={n}")
    if jax.process_count() > 1:
        raise ValueError("replicas run in one process (its local devices); got several processes")
    runs = [configs(cfg, ocfg, tcfg, r) for r in replicas]
    pad = max(t.aug_shift for _, _, t in runs)
    if cfg.use_images and 2 * pad >= min(cfg.image_hw):
        raise ValueError(f"aug_shift={pad}: must be below half the image size {cfg.image_hw}")
    outs = [Path(o) for o in out_dirs]
    steps = [span(ds, r.episodes) for r in replicas]
    infos = [{"index": i, "of": k, **dataclasses.asdict(r), "episodes": r.episodes and list(r.episodes),
              "steps": list(s)}
             for i, (r, s) in enumerate(zip(replicas, steps))]
    for out, info in zip(outs, infos):
        check_info(out, info, resume)
    keys, states, norm_ds = [], [], ds
    for out, (c, o, t) in zip(outs, runs):
        out.mkdir(parents=True, exist_ok=True)
        k_init, k_train = train.run_keys(t.seed)
        warm, norm_ds = train.start_params(k_init, c, ds, init_from, init_backbone, log, init_transformer)
        states.append(train.start_state(out, c, o, t, norm_ds, k_init, resume, log, warm, overwrite))
        keys.append(k_train)
    ds = norm_ds  # a warm start's normalisation (the same for every replica)
    at = sorted({int(s.opt.step) for s in states})
    if len(at) > 1:
        raise checkpoint.CheckpointError(f"cannot resume the replicas together: their checkpoints are at steps {at}")
    mesh = replica_mesh(k, devices)
    lanes, whole = NamedSharding(mesh, P("replicas")), NamedSharding(mesh, P())
    state = distributed.put_lanes(stack(states), lanes)
    keys = distributed.put_lanes(np.stack([np.asarray(x) for x in keys]), lanes)
    cfg_s, ocfg_s, pad, hypers = program(runs, steps, span(ds, None))
    hypers = distributed.put_lanes(hypers, lanes)
    dev_ds = datasets.to_device(ds, whole)
    start, end = at[0], min(tcfg.steps, stop_at or tcfg.steps)
    metas = [train.run_meta(*run, ds, r.episodes) for run, r in zip(runs, replicas)]
    fields = runlog.LOG_FIELDS + ("aux",) * bool(cfg.aux_state_weight)
    loss_logs, eval_logs, bests = [], [], []
    for out, meta, info in zip(outs, metas, infos):
        io.write_json(out / "config.json", {**meta, "start": train.starts(init_from, init_backbone, init_transformer)})
        io.write_json(out / INFO, info)
        loss_logs.append(runlog.StepLog(out / "loss.csv", start, fields))
        eval_logs.append(runlog.StepLog(out / "eval.csv", start))
        bests.append(train.Best(out, start, eval_logs[-1].rows))
    statics = dict(cfg=cfg_s, ocfg=ocfg_s, batch_size=tcfg.batch, aug_shift=pad, n=None if n == 1 else n)
    bar = tqdm(total=tcfg.steps, initial=start, disable=not progress, dynamic_ncols=True)
    pending, t0, done, stopped = [], time.time(), start, {}
    with train.sigterm_raises(), bar:
        while done < end and len(stopped) < k:
            state, metrics = jit_replica_steps(state, dev_ds, keys, hypers, **statics)
            pending.append((done + 1, metrics))
            done += n
            bar.update(n)
            due_log, due_eval, due_ckpt = train.due(tcfg, done, end, eval_fn is not None)
            if not due_log:
                continue
            fetched = jax.device_get([m for _, m in pending])  # a device sync, only at these steps
            for r in range(k):
                if r in stopped:
                    continue
                rows = runlog.flush_metrics([(f, unstack(m, r)) for (f, _), m in zip(pending, fetched)],
                                            time.time() - t0)
                if (bad := runlog.first_non_finite(rows)) is not None:
                    rows, stopped[r] = [row for row in rows if row["step"] <= bad["step"]], bad
                loss_logs[r].write(rows)
            pending = []
            live = [r for r in range(k) if r not in stopped]
            bar.set_postfix(loss=f"{np.mean([loss_logs[r].rows[-1]['loss'] for r in live]):.4f}" if live else "-")
            host = None
            if due_eval and live:
                host = jax.device_get(state.params)
                for r in live:
                    t_eval = time.time()
                    results = eval_fn(unstack(host, r), cfg, ds.norm, done)
                    eval_logs[r].write([{"step": done, "elapsed_s": round(time.time() - t0, 3),
                                         "eval_s": round(time.time() - t_eval, 3), **results}])
                    bests[r].update(results, unstack(host, r), done, metas[r])
            timed_out = max_seconds is not None and done < end and time.time() - t0 > max_seconds
            if (due_ckpt or timed_out) and live:
                host = jax.device_get(state)
                with sigterm_held():
                    for r in live:
                        train.save_state(outs[r], unstack(host, r), *runs[r], ds, replicas[r].episodes)
            if timed_out:
                log(f"time budget of {max_seconds:.0f} s reached at step {done}; checkpointed")
                break
    for out in outs:
        runlog.plot_run(out)
    if stopped:
        raise train.NonFiniteError("; ".join(
            f"replica {r} ({outs[r]}): loss {b['loss']} / grad norm {b['grad_norm']} at step {b['step']}, stopped "
            f"with its last finite checkpoint" for r, b in sorted(stopped.items())))
    return state


def episode_range(text: str) -> tuple:
    """'FIRST:END' -> (FIRST, END); 'N' -> (0, N)."""
    first, sep, end = text.rpartition(":")
    return (int(first), int(end)) if sep else (0, int(end))


VARY = {"seed": int, "lr": float, "kl-weight": float, "dropout": float, "aug-shift": int, "episodes": episode_range}


def parse_vary(k: int, seed: int, items) -> dict:
    """{name: K values} from --vary NAME=V1,...,VK items (replica r's seed defaults to seed + r); ValueError names a bad one."""
    if k < 1:
        raise ValueError(f"--replicas {k}: expected an integer >= 1")
    values = {"seed": [seed + r for r in range(k)]}
    for item in items:
        name, sep, text = item.partition("=")
        if not sep or name not in VARY:
            raise ValueError(f"--vary {item!r}: expected NAME=V1,...,V{k} with NAME one of {', '.join(VARY)}")
        parts = text.split(",")
        if len(parts) != k:
            raise ValueError(f"--vary {name}={text}: {len(parts)} value(s) for --replicas {k}; expected {k}")
        try:
            values[name] = [VARY[name](v) for v in parts]
        except ValueError:
            raise ValueError(f"--vary {name}={text}: expected {k} values of type {VARY[name].__name__}") from None
    return values

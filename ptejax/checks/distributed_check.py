"""A multi-process run on one machine, to check it against one process: the sweep and a few train steps.

    python -m ptejax.checks.distributed_check sweep --out DIR     # one process (set the JAX_* vars for several)
    python -m ptejax.checks.distributed_check --local 2 --devices 2 sweep --out DIR   # 2 CPU processes x 2 devices

Each process writes DIR/<check>_p<process>.npz: every lane's (or parameter's) value as that process
sees it after `distributed.gather`, so a caller can check that all processes hold the same full
results, and that they equal a one-process run over the same number of devices.
"""
from __future__ import annotations

import argparse
import os
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from ptejax.util import cli

LANES = 8  # (f, episode) lanes of the sweep check
STEPS = 10  # control steps per episode (0.5 s: the arms move, differently per lane)
F_PAIRS = [[0, 0], [5, 0], [10, 10], [20, 3], [3, 3], [24, 0], [7, 7], [15, 1]]  # (f pose, f grip) per lane


def tiny_policy(state_dim: int):
    """(cfg, params, norm): a state-only tiny ACT with fixed random weights and a non-trivial normaliser."""
    import jax
    import jax.numpy as jnp

    from ptejax.policies import act

    cfg = act.preset("tiny", use_images=False, state_dim=state_dim)
    params = act.init(jax.random.PRNGKey(0), cfg)
    r = np.random.default_rng(0)
    norm = {k: {"mean": jnp.asarray(r.normal(0, 0.1, d), jnp.float32), "std": jnp.asarray(r.uniform(0.5, 2, d), jnp.float32)}
            for k, d in (("pose", 26), ("state", state_dim), ("action", 26))}
    return cfg, params, norm


def sweep_check() -> dict:
    """The sweep's per-lane outcome and last pose and state (rollout.LastObs: trajectories, not only outcomes)."""
    from ptejax.util import distributed
    from ptejax.sim import env
    from ptejax.pte import executor
    from ptejax.policies import act_policy
    from ptejax.closedloop import rollout, sweep

    sys_ = env.make(env.EnvConfig(task="single", max_seconds=STEPS / env.EnvConfig().ctrl_hz))
    cfg, params, norm = tiny_policy(sys_.cfg.state_dim)
    lanes = executor.lanes(np.array(F_PAIRS), np.linspace(0.02, 0.2, LANES).astype(np.float32))
    out = rollout.policy_episodes(sys_, act_policy.ACTPolicy(cfg), params, norm,
                                  sweep.episode_keys(1, range(LANES)), np.arange(LANES) % 4, lanes, STEPS,
                                  hook=rollout.LastObs())
    pads = np.array([distributed.pad_to_devices(n) for n in range(1, 9)])  # over the global device count
    return {k: np.asarray(v) for k, v in out.items()} | {"pad": pads}


def train_check(out_dir: Path) -> dict:
    """Three train steps of train.fit (tiny state-only ACT, synthetic data); the final params and losses."""
    import csv

    import jax

    from ptejax.util import distributed, keys
    from ptejax.nn import optim
    from ptejax.data import datasets
    from ptejax.policies import act
    from ptejax.training import train

    cfg = act.preset("tiny", state_dim=7, use_images=False)
    eps, lengths, _ = datasets.synthetic(6, t_max=30, state_dim=7)
    ds = datasets.from_episodes(eps, lengths)
    # A large eps makes each update a smooth function of its gradient: the all-reduce's float
    # summation order (Gloo's, not XLA's) then moves the parameters by ~1e-7 relative, instead of
    # flipping the ~lr * sign(g) update of a near-zero gradient (Adam with eps = 1e-8).
    ocfg = optim.AdamWConfig(lr=1e-2, eps=0.1, warmup_steps=1, total_steps=3)
    tcfg = train.TrainConfig(steps=3, batch=16, seed=0, log_every=1, ckpt_every=3)
    run = out_dir / f"run_p{jax.process_index()}"
    # Compile fit's step first (jit's cache keeps it), then start together: CPU Gloo waits 30 s at most.
    mesh = train.make_mesh()
    rep = train.replicated(mesh)
    like = distributed.put_lanes(train.init_state(jax.random.PRNGKey(0), cfg), rep)  # fit's shapes and placement
    train.jit_train_step.lower(like, datasets.to_device(ds, rep), jax.random.PRNGKey(0), cfg=cfg, ocfg=ocfg,
                               batch_size=tcfg.batch, mesh=mesh).compile()
    distributed.barrier("compiled")
    state = train.fit(ds, cfg, ocfg, tcfg, run, progress=False, overwrite=True, log=lambda *a: None,
                      max_seconds=3600)  # never reached, but asked at every log step (distributed.any_process)
    with open(run / "loss.csv") as f:
        loss = np.array([[float(r[k]) for k in ("loss", "grad_norm")] for r in csv.DictReader(f)])
    init = train.init_state(jax.random.split(keys.stream("train", tcfg.seed))[0], cfg).params  # as fit starts
    params = distributed.gather(state.params)
    moved = max(float(np.abs(a - b).max()) for a, b in zip(jax.tree.leaves(params), jax.tree.leaves(init)))
    flat = {"/".join(str(getattr(k, "key", k)) for k in path): v
            for path, v in jax.tree_util.tree_leaves_with_path(params)}
    return {"loss_gradnorm": loss, "moved": np.array(moved), **{f"params/{k}": v for k, v in flat.items()}}


def run_check(name: str, out_dir: Path) -> Path:
    """Run one check in this process (joining the multi-process run the environment describes)."""
    from ptejax.util import distributed

    distributed.initialize()
    import jax

    res = sweep_check() if name == "sweep" else train_check(out_dir)
    res["n_devices"], res["n_processes"] = np.array(jax.device_count()), np.array(jax.process_count())
    from ptejax.util import io

    return io.atomic_write(out_dir / f"{name}_p{jax.process_index()}.npz", lambda f: np.savez(f, **res), binary=True)


def free_port() -> int:
    """A TCP port free on this machine now."""
    with socket.socket() as s:
        s.bind(("localhost", 0))
        return s.getsockname()[1]


def _tail(err: str, n: int = 3000) -> str:
    """The end of a child's stderr (from its Python traceback if it has one, so that the error shows)."""
    start = err.find("Traceback (most recent call last)")
    return err[max(start, 0):][-n:]


def spawn_local(args: list, processes: int, devices: int, timeout_s: float, env=None) -> list:
    """Run `python -m ptejax.checks.distributed_check ARGS` as `processes` CPU processes of `devices` devices each.

    Returns their stdouts; raises RuntimeError with every child's exit code and stderr tail if one
    fails or the whole run passes `timeout_s` (the others are then killed, so nothing hangs).
    """
    root = str(Path(__file__).resolve().parents[2])  # this checkout's ptejax, whatever is installed
    base = dict(os.environ if env is None else env, JAX_PLATFORMS="cpu", PTEJAX_CPU_THREADS="all",
                XLA_FLAGS=f"--xla_force_host_platform_device_count={devices}")
    base["PYTHONPATH"] = os.pathsep.join([root] + [p for p in [base.get("PYTHONPATH")] if p])
    if processes > 1:  # not jax_share_binary_between_hosts: a shared CPU binary's Gloo context never starts (JAX 0.10.2)
        base.update(JAX_COORDINATOR_ADDRESS=f"localhost:{free_port()}", JAX_NUM_PROCESSES=str(processes))
    else:
        for v in ("JAX_COORDINATOR_ADDRESS", "JAX_NUM_PROCESSES", "JAX_PROCESS_ID"):
            base.pop(v, None)
    cmd = [sys.executable, "-m", "ptejax.checks.distributed_check", *map(str, args)]
    logs = [(tempfile.TemporaryFile("w+"), tempfile.TemporaryFile("w+")) for _ in range(processes)]  # no pipe to fill
    kids = [subprocess.Popen(cmd, env={**base, "JAX_PROCESS_ID": str(i)} if processes > 1 else base,
                             stdout=o, stderr=e, text=True) for i, (o, e) in enumerate(logs)]
    t0, why = time.monotonic(), None
    while why is None and any(k.poll() is None for k in kids):
        if any(k.returncode not in (None, 0) for k in kids):
            why = "a process failed"
        elif time.monotonic() - t0 > timeout_s:
            why = f"timed out after {timeout_s:.0f} s"
        else:
            time.sleep(0.2)
    for k in kids:
        if k.poll() is None:
            k.kill()
    for k in kids:
        k.wait()
    outs = [tuple(f.seek(0) or f.read() for f in pair) for pair in logs]
    if why is None and any(k.returncode for k in kids):
        why = "a process failed"
    if why:
        tails = "\n".join(f"--- process {i} (exit {k.returncode}) stderr:\n{_tail(err)}"
                          for i, (k, (_, err)) in enumerate(zip(kids, outs)))
        raise RuntimeError(f"{' '.join(cmd)} x {processes}: {why}\n{tails}")
    return [o for o, _ in outs]


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("check", choices=["sweep", "train"])
    p.add_argument("--out", required=True, help="folder for <check>_p<process>.npz (and the train runs)")
    p.add_argument("--local", type=cli.int_at_least(0), default=0, help="start this many local CPU processes instead")
    p.add_argument("--devices", type=cli.int_at_least(1), default=2, help="with --local: forced CPU devices per process")
    p.add_argument("--timeout", type=cli.positive(), default=900, help="with --local: seconds before all are killed")
    args = p.parse_args(argv)
    if args.local:
        spawn_local([args.check, "--out", args.out], args.local, args.devices, args.timeout)
        print(f"wrote {args.out}/{args.check}_p*.npz")
    else:
        print(f"wrote {run_check(args.check, Path(args.out))}")


if __name__ == "__main__":
    main()

"""Open-loop check of a trained policy: its action-chunk error on held-out demonstrations.

    python experiments/collect_demos.py --task single --episodes 8 --batch 8 --seed 12345 --out runs/heldout
    python tools/heldout_l1.py --policy runs/act_base/ckpt --data runs/heldout --out runs/heldout_l1.json

With --first-seconds S: every episode's first S s instead (the approach to the first grasp), and
`start_chunk_end_mm`, how far from the demonstration the chunk predicted at t = 0 ends (the worse arm's
hand; median, p90, share within 30 mm): whether the policy picks the right block and arm at the start.

Inference mode (z = 0, no dropout), observations normalised with the POLICY's statistics. Reports
the masked L1 in normalised units (comparable to the training loss's `l1`) and, in world units,
the mean absolute error of the chunk's hand positions (mm), rotation columns and grip, overall and
for the first predicted step alone (the one f = 0 ensembling leans on most). A policy trained with
the auxiliary state loss (`train_act.py --aux-state W`) also reports `aux_block_position_mm`: how far
its head's reading of each block's position is from the truth (the perception error a camera policy
can afford: docs/results.md, "How precisely must a camera policy see the block?"); with --first-seconds
over those early examples, and `at_start_median` at t = 0 (the block at rest, seen from afar).
"""
from __future__ import annotations

import argparse
import json

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import cli, cpu, io
from ptejax.sim import env
from ptejax.data import datasets
from ptejax.policies import act, fit, saved

# Layout of the 26 action numbers, per arm: p (3), i (3), j (3), k (3), grip (1).
GROUPS = {"position_mm": [0, 1, 2, 13, 14, 15], "rotation": list(range(3, 12)) + list(range(16, 25)),
          "grip": [12, 25]}


def batch_errors(params, cfg, norm, batch):
    """(normalised |err| (B, k, 26), world |err| (B, k, 26)) of the z = 0 prediction."""
    pred = jax.vmap(lambda o: act.apply(params, cfg, o)[0])(batch["obs"])  # (B, k, 26)
    world = lambda a: datasets.unnormalize(norm, "action", a)
    return jnp.abs(pred - batch["action"]), jnp.abs(world(pred) - world(batch["action"]))


def aux_errors(params, cfg, norm, batch):
    """(B, blocks) world distance (m) between each block's position at t and the auxiliary head's reading."""
    out = jax.vmap(lambda o: act.forward(params, cfg, o)["memory"])(batch["obs"])  # (B, T, d)
    world = lambda s: datasets.unnormalize(norm, "state", s)
    pred, true = world(jax.vmap(lambda m: act.aux_state(params, cfg, m))(out)), world(batch["obs"]["state"][:, -1])
    n = cfg.state_dim // env.BLOCK_FEATURES
    pos = lambda s: s[:, :n * env.BLOCK_FEATURES].reshape(len(s), n, env.BLOCK_FEATURES)[..., :3]
    return jnp.linalg.norm(pos(pred) - pos(true), axis=-1)


def early_batch(ds, norm, cfg, t_max: int, stride: int) -> dict:
    """Every episode's steps 0, stride, ... < t_max as one batch (the approach to the first grasp)."""
    ts = np.arange(0, t_max, stride)
    ep = np.repeat(np.arange(len(ds.lengths)), len(ts))  # (B,)
    t = np.minimum(np.tile(ts, len(ds.lengths)), ds.lengths[ep] - 1)
    start, length = ds.starts[ep], ds.lengths[ep]
    obs_idx = start[:, None] + np.maximum(t[:, None] - np.arange(cfg.n_obs - 1, -1, -1), 0)  # (B, n_obs)
    offs = t[:, None] + np.arange(cfg.chunk)  # (B, k)
    act_idx = start[:, None] + np.minimum(offs, length[:, None] - 1)
    obs = {k: datasets.normalize(norm, k, jnp.asarray(ds.arrays[k][obs_idx])) for k in ("pose", "state") if k in ds.arrays}
    if "images" in ds.arrays:
        obs["images"] = jnp.asarray(ds.arrays["images"][obs_idx])
    return {"obs": obs, "action": datasets.normalize(norm, "action", jnp.asarray(ds.arrays["action"][act_idx])),
            "is_pad": jnp.asarray(offs >= length[:, None])}


def evaluate(path: str, data_dir: str, batches: int, batch_size: int, seed: int, first_seconds=None) -> dict:
    """Held-out errors of the policy at `path` on `batches` random batches of the dataset at `data_dir`
    (or, with first_seconds, on every episode's first seconds, every 0.1 s)."""
    fit.check_data(fit.saved_config(path), datasets.read_manifest(data_dir), path, data_dir)
    params, cfg, norm = saved.load(path)
    aux = bool(cfg.aux_state_weight)  # a head that reads the state from the images: how well it sees
    keys = ["pose", "action"] + (["images"] if cfg.reads_images else []) + (["state"] if cfg.use_state or aux else [])
    ds = datasets.load(data_dir, keys)
    dev = datasets.to_device(ds)
    dev["norm"] = norm  # the policy's normalisation, not the held-out set's
    step = jax.jit(lambda k: (lambda b: (*batch_errors(params, cfg, norm, b), b["is_pad"]))(
        datasets.sample(k, dev, batch_size, cfg.chunk, cfg.n_obs)))
    norm_err, world_err, valid, aux_err = [], [], [], []
    if aux and first_seconds is None:
        aux_step = jax.jit(lambda k: aux_errors(params, cfg, norm, datasets.sample(k, dev, batch_size, cfg.chunk, cfg.n_obs)))
        aux_err = [np.asarray(aux_step(jax.random.fold_in(jax.random.PRNGKey(seed), i))) for i in range(batches)]
    if first_seconds is not None:
        hz = round(ds.manifest["config"].get("ctrl_hz", env.EnvConfig().ctrl_hz))
        b = early_batch(ds, norm, cfg, int(round(first_seconds * hz)), max(1, hz // 10))
        n, w = jax.jit(lambda b: batch_errors(params, cfg, norm, b))(b)
        norm_err, world_err, valid = [np.asarray(n)], [np.asarray(w)], [~np.asarray(b["is_pad"])]
        if aux:  # the same early examples: how well the head sees the block before any grasp
            aux_err = [np.asarray(jax.jit(lambda b: aux_errors(params, cfg, norm, b))(b))]
    for i in range(0 if first_seconds is not None else batches):
        n, w, pad = step(jax.random.fold_in(jax.random.PRNGKey(seed), i))
        norm_err.append(np.asarray(n)), world_err.append(np.asarray(w)), valid.append(~np.asarray(pad))
    n, w, v = np.concatenate(norm_err), np.concatenate(world_err), np.concatenate(valid)  # (N, k, 26), (N, k)
    out = {"policy": path, "data": data_dir, "first_seconds": first_seconds, "examples": int(len(v)), "episodes": int(len(ds.lengths)),
           "l1_normalised": float(n[v].mean()), "first_step": {}, "chunk": {}}
    for name, idx in GROUPS.items():
        scale = 1000.0 if name.endswith("_mm") else 1.0
        out["chunk"][name] = float(w[v][:, idx].mean() * scale)
        out["first_step"][name] = float(w[:, 0][:, idx].mean() * scale)
    if aux:
        e = np.concatenate(aux_err) * 1000.0  # (N, blocks) mm
        out["aux_block_position_mm"] = {"mean": float(e.mean()), "median": float(np.median(e)),
                                        "within_5mm": float((e < 5).mean()), "examples": int(len(e))}
    if aux and first_seconds is not None:  # each episode's t = 0 example: the block seen at rest, arms at home
        e0 = np.concatenate(aux_err)[::len(w) // len(ds.lengths)] * 1000.0
        out["aux_block_position_mm"]["at_start_median"] = float(np.median(e0))
    if first_seconds is not None:  # the episode's first decision: where the chunk predicted at t = 0 ends
        start = w[::len(w) // len(ds.lengths), -1]  # (E, 26): each episode's t = 0 example, last chunk step
        err = np.sqrt(np.maximum((start[:, 0:3] ** 2).sum(1), (start[:, 13:16] ** 2).sum(1))) * 1000.0  # worse arm
        out["start_chunk_end_mm"] = {"median": float(np.median(err)), "p90": float(np.percentile(err, 90)),
                                     "within_30mm": float((err < 30).mean())}
    return out


def main(argv=None) -> dict:
    """Print and write the held-out errors."""
    cpu.pin_if_cpu_only()  # before JAX starts its backend (ptejax/util/cpu.py)
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", required=True, help="a checkpoint or an exported policy (.npz)")
    p.add_argument("--data", required=True, help="a dataset folder from collect_demos.py (not trained on)")
    p.add_argument("--batches", type=cli.int_at_least(1), default=8)
    p.add_argument("--batch", type=cli.int_at_least(1), default=64)
    p.add_argument("--seed", type=cli.seed(), default=0)
    p.add_argument("--first-seconds", type=cli.positive(), default=None,
                   help="only every episode's first S seconds (the approach to the first grasp), every 0.1 s")
    p.add_argument("--out", default=None, help="write the results as JSON here")
    args = p.parse_args(argv)
    if args.first_seconds is not None and not args.first_seconds > 0:
        p.error(f"--first-seconds {args.first_seconds}: expected a positive number of seconds")
    res = evaluate(args.policy, args.data, args.batches, args.batch, args.seed, args.first_seconds)
    print(json.dumps(res, indent=1))
    if args.out:
        io.write_json(args.out, res)
    return res


if __name__ == "__main__":
    cli.run(main)

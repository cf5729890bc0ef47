"""The camera state estimator: the privileged task state read off the cameras, for perceive-then-act policies.

Camera policies trained end to end close their grippers centimetres beside the block: their features do
not say where it is (docs/results.md). The perception probe showed the images hold it to ~2 mm given
enough layouts. This module trains that reader on what a policy meets: every frame of the
demonstrations (the block at rest with the arms approaching, in the gripper, in its box) and, for more
layouts at little cost, fresh resets. It reads ONE observation step's three stereo pairs
(3, H, 2W, 3) and returns the whole state a state policy reads (each block's position, yaw and colour,
the swapped and lights-off flags; env.observe). `policy.compose` puts it in front of a state policy:
act.ACTConfig(state_from_images=True) feeds that policy the estimate at every step, never the
simulator's state. The model is act.estimator_spec / act.estimate (the probe's, with S outputs).
"""

import dataclasses
import functools
import time

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import checkpoint
from ptejax.sim import env, starts, tasks
from ptejax.nn import optim
from ptejax.policies import act
from ptejax.data.datasets import STD_FLOOR
from ptejax.nn.layers import materialize

KIND = "state_estimator"
DIVERGED = 100.0  # a call's loss this many times the lowest so far: the fit has diverged (a jump
# from 0.057 to 7e9 within 1,000 steps at lr 5e-4 never came back below 0.7)
LAYOUT = ("backbone", "cnn_channels", "gn_groups", "resnet_width", "image_hw", "image_supersample", "state_dim",
          "estimator_hidden", "estimator_keypoints")


@dataclasses.dataclass(frozen=True)
class EstimatorConfig:
    """Training of the estimator (AdamW, warmup then cosine decay, L1 on the normalised state)."""

    steps: int = 20000
    batch: int = 128
    lr: float = 1e-3
    warmup: int = 500
    steps_per_call: int = 1  # optimiser steps per dispatch (a lax.scan; > 1 on a GPU, so the host never waits)

    def __post_init__(self):
        """One clear line per bad value."""
        for name in ("steps", "batch", "steps_per_call"):
            if not (isinstance(getattr(self, name), int) and getattr(self, name) >= 1):
                raise ValueError(f"{name}={getattr(self, name)!r}: expected an int >= 1")
        if not self.lr > 0:
            raise ValueError(f"lr={self.lr}: expected a finite number > 0")


def init(key, cfg: act.ACTConfig) -> dict:
    """Fresh estimator params for a model layout `cfg` (its backbone fields and state_dim)."""
    return materialize(key, act.estimator_spec(cfg, cfg.state_dim))


def state_norm(state: np.ndarray, n_blocks: int = 1, position_std: float | None = None) -> dict:
    """{"mean", "std"} (S,) of raw states (N, S), the std floored as the datasets floor it.

    position_std (m): every block position coordinate gets this one scale instead of its own std, so the L1
    loss weighs a millimetre alike in x, y and z and for every block. Per-coordinate stds are set by where
    the blocks go: four blocks carried to the boxes stretch x to 0.15-0.43 m, y stays ~0.07 m."""
    x = np.asarray(state, np.float64)
    std = np.maximum(x.std(0), STD_FLOOR)
    if position_std is not None:
        if not (np.isfinite(position_std) and position_std > 0):
            raise ValueError(f"position_std={position_std}: expected a finite number of metres > 0")
        for b in range(n_blocks):
            std[b * env.BLOCK_FEATURES:b * env.BLOCK_FEATURES + 3] = position_std
    return {"mean": x.mean(0).astype(np.float32), "std": std.astype(np.float32)}


def canonical(state: np.ndarray, n_blocks: int) -> np.ndarray:
    """States (N, S) with their blocks in an order the images show now (starts.visual_key of where they are).

    For data of randomly numbered blocks (env block_order "random"): the cameras cannot tell two blocks of
    one colour apart, so such an estimator reads them in this order. The order changes as blocks move, so a
    state policy that sorts in index order loses its block mid-episode; data of visually numbered blocks
    keeps the env's numbering instead (label_order). One block has one order: it comes back as it was."""
    nb = n_blocks * env.BLOCK_FEATURES
    blocks = state[:, :nb].reshape(len(state), n_blocks, env.BLOCK_FEATURES)
    order = np.argsort(starts.visual_key(blocks[..., 5], blocks[..., 0], blocks[..., 1]), axis=1, kind="stable")
    blocks = np.take_along_axis(blocks, order[..., None], axis=1)
    return np.concatenate([blocks.reshape(len(state), nb), state[:, nb:]], axis=1)


def on_table(state: np.ndarray, n_blocks: int) -> np.ndarray:
    """(N,) bool: every block of each state (N, S) is on the table (tasks.off_table; finite). A block that fell off
    falls on for the rest of its episode (tens of metres below the table in a 60 s one): it is in no image, and
    its label would swamp the state normalisation, and with it the precision the policy needs."""
    pos = np.asarray(state)[:, :n_blocks * env.BLOCK_FEATURES].reshape(len(state), n_blocks, env.BLOCK_FEATURES)[..., :3]
    ok = np.isfinite(pos).all(axis=(1, 2)) & (pos[..., 2] < 1.0).all(axis=1)
    off = np.asarray(tasks.off_table(tasks.Rules(), np.nan_to_num(pos.reshape(-1, 3)))).reshape(len(pos), n_blocks)
    return ok & ~off.any(axis=1)


def label_order(block_orders) -> str:
    """How to label a set of datasets' blocks from their env block orders: "index" (all visual: the env's
    numbering, which the images show) or "canonical" (all random); a mix is refused."""
    orders = set(block_orders)
    if not orders <= set(starts.BLOCK_ORDERS):
        raise ValueError(f"block orders {sorted(orders)}: allowed {starts.BLOCK_ORDERS}")
    if len(orders) > 1:
        raise ValueError(f"datasets of block orders {sorted(orders)}: one estimator reads one numbering; "
                         "collect them all with one order")
    return "index" if orders == {"visual"} else "canonical"


def fit(key, cfg: act.ACTConfig, ecfg: EstimatorConfig, images: np.ndarray, state: np.ndarray, norm: dict,
        deadline: float | None = None, start: dict | None = None, log=functools.partial(print, flush=True),
        log_every: int = 1000) -> dict:
    """Train on frames images (N, 3, H, 2W, 3) uint8 -> raw states (N, S); stop early at time `deadline`.
    `start` replaces parts of the fresh params (e.g. {"backbone": a probe's}).

    A call whose loss is not finite or exceeds DIVERGED x the lowest so far stops the fit: it returns the params
    that entered the last call of a sane loss, and the step it diverged at (else None).

    Returns {"params", "loss" (per call, the mean normalised L1), "steps" done, "diverged_at"}."""
    if images.shape[0] != state.shape[0] or state.shape[1] != cfg.state_dim:
        raise ValueError(f"images {images.shape} and states {state.shape}: expected (N, 3, H, 2W, 3) and (N, "
                         f"{cfg.state_dim})")
    ocfg = optim.AdamWConfig(lr=ecfg.lr, warmup_steps=ecfg.warmup, total_steps=ecfg.steps)
    # The cosine's length is an argument, not ocfg's: a deadline shortens it without a recompile.
    k_init, k_data = jax.random.split(key)
    params = init(k_init, cfg) | (start or {})
    opt = optim.init(params)
    imgs = jnp.asarray(images)
    target = jnp.asarray((state - norm["mean"]) / norm["std"], jnp.float32)  # (N, S)

    def one(carry, k, total, imgs, target):
        params, opt = carry
        idx = jax.random.randint(k, (ecfg.batch,), 0, imgs.shape[0])
        loss_fn = lambda p: jnp.abs(jax.vmap(lambda x: act.estimate(p, cfg, x))(imgs[idx]) - target[idx]).mean()
        loss, grads = jax.value_and_grad(loss_fn)(params)
        lr = optim.warmup_cosine(opt.step * ecfg.steps / total, ocfg)  # the schedule squeezed into `total` steps
        params, opt = optim.update(grads, opt, params, ocfg, lr=lr)
        return (params, opt), loss

    @jax.jit
    def call(params, opt, k0, total, imgs, target):  # the frames are arguments: a closure would embed them
        if ecfg.steps_per_call == 1:  # no loop: XLA's CPU convolutions inside a while loop ran 15x slower
            (params, opt), loss = one((params, opt), k0, total, imgs, target)
            return params, opt, loss
        (params, opt), losses = jax.lax.scan(lambda c, k: one(c, k, total, imgs, target), (params, opt),
                                             jax.random.split(k0, ecfg.steps_per_call))
        return params, opt, losses.mean()

    losses, done, total, t0, sane, diverged = [], 0, ecfg.steps, time.time(), params, None
    while done < total:
        entering = params
        params, opt, loss = call(params, opt, jax.random.fold_in(k_data, done), jnp.float32(total), imgs, target)
        done += ecfg.steps_per_call
        losses.append(float(loss))
        if not np.isfinite(losses[-1]) or losses[-1] > DIVERGED * min(losses):
            diverged = done
            log(f"estimator step {done}: loss {losses[-1]:.4g} against {min(losses):.4g} at best: diverged; "
                f"keeping the params of step {max(done - 2 * ecfg.steps_per_call, 0)}")
            break
        sane = entering  # its first step's loss (within this call's mean) was sane
        if done == 2 * ecfg.steps_per_call:
            t1 = time.time()  # past the compile
        if deadline is not None and done > 2 * ecfg.steps_per_call:  # fit the rest of the schedule before it
            rate = (done - 2 * ecfg.steps_per_call) / max(time.time() - t1, 1e-6)  # re-measured: both ways
            total = min(ecfg.steps, max(done, int(done + rate * (deadline - time.time()))))
        if done % log_every < ecfg.steps_per_call:
            log(f"estimator step {done} of {total}: loss {losses[-1]:.4f} ({time.time() - t0:.0f} s)")
    return {"params": jax.device_get(params if diverged is None else sane), "loss": losses, "steps": done,
            "diverged_at": diverged}


def predict(params, cfg: act.ACTConfig, norm: dict, images: np.ndarray, batch: int = 256) -> np.ndarray:
    """Raw states (N, S) read off images (N, 3, H, 2W, 3) uint8."""
    one = jax.jit(jax.vmap(lambda x: act.estimate(params, cfg, x)))
    out = np.concatenate([np.asarray(one(jnp.asarray(images[i:i + batch]))) for i in range(0, len(images), batch)])
    return out * np.asarray(norm["std"]) + np.asarray(norm["mean"])


def yaw_error_deg(pred: np.ndarray, true: np.ndarray) -> np.ndarray:
    """|yaw error| (deg, in [0, 90]) of blocks (..., BLOCK_FEATURES), read mod 180 deg from (cos 2yaw, sin 2yaw)."""
    yaw = lambda b: np.arctan2(b[..., 4], b[..., 3]) / 2
    return np.degrees(np.abs((yaw(pred) - yaw(true) + np.pi / 2) % np.pi - np.pi / 2))


def errors(pred: np.ndarray, state: np.ndarray, starts: np.ndarray, lengths: np.ndarray, n_blocks: int,
           keep: np.ndarray | None = None) -> dict:
    """How far estimates (N, S) are from the truth over episodes' frames: block position (mm; all, the first
    block still where it started (within 2 mm) and moved, first steps), yaw (deg), colour and flag accuracy;
    over the frames `keep` (N,) bool (default all; the first steps always)."""
    nb = n_blocks * env.BLOCK_FEATURES
    blocks = lambda s: s[:, :nb].reshape(len(s), n_blocks, env.BLOCK_FEATURES)
    p, t = blocks(pred), blocks(state)
    err = np.linalg.norm(p[..., :3] - t[..., :3], axis=-1) * 1000.0  # (N, n_blocks) mm
    start = np.repeat(t[starts, 0, :3], lengths, axis=0)  # (N, 3) the first block where its episode began
    still = np.linalg.norm(t[:, 0, :3] - start, axis=1) < 0.002
    dyaw = np.radians(yaw_error_deg(p, t))  # (N, n_blocks)

    def stats(e):
        return {"frames": int(e.shape[0]), **({"mean": float(e.mean()), "median": float(np.median(e)),
                                               "p90": float(np.percentile(e, 90)), "within_5mm": float((e < 5).mean())}
                                              if e.size else {})}
    k = np.ones(len(state), bool) if keep is None else np.asarray(keep, bool)
    flags = (pred[k, nb:] > 0.5) == (state[k, nb:] > 0.5)  # (K, 2) swapped, lights off
    return {"position_mm": stats(err[k].ravel()), "position_mm_block_still": stats(err[still & k, 0]),
            "position_mm_block_moved": stats(err[~still & k, 0]), "position_mm_first_step": stats(err[starts, 0]),
            "yaw_deg_mean": float(np.degrees(dyaw[k]).mean()),
            "colour_accuracy": float(((p[k, :, 5] > 0.5) == (t[k, :, 5] > 0.5)).mean()),
            "flag_accuracy": [float(a) for a in flags.mean(0)], "frames_left_out": int((~k).sum())}


def frame_groups(state: np.ndarray, pose: np.ndarray, starts: np.ndarray, lengths: np.ndarray, n_blocks: int) -> dict:
    """{group: (N, n_blocks) bool}: what each block does in each frame of episodes (starts, lengths), from the
    true states (N, S) and tcp poses (N, 26). at_start: within 2 mm of where it began; near_tcp: moved and within
    4 cm of a gripper's centre (grasped, carried); lifted: moved, > 1 cm above its start and no gripper that
    near (dropped, stacked); moved: set down elsewhere (a box, a push); apart, arm_within_8cm: a gripper in front,
    and at_start_arm_far: untouched, no gripper within 8 cm (the arms elsewhere in view)."""
    pos = state[:, :n_blocks * env.BLOCK_FEATURES].reshape(len(state), n_blocks, env.BLOCK_FEATURES)[..., :3]
    start = np.repeat(pos[starts], lengths, axis=0)  # (N, n, 3) each block where its episode began
    tcp = pose.reshape(len(pose), 2, -1)[:, :, :3]  # (N, 2, 3) the grippers' centres (control.join_pose)
    d_tcp = np.linalg.norm(pos[:, :, None] - tcp[:, None], axis=-1).min(-1)  # (N, n)
    still = np.linalg.norm(pos - start, axis=-1) < 0.002
    near = ~still & (d_tcp < 0.04)
    lifted = ~still & ~near & (pos[..., 2] - start[..., 2] > 0.01)
    return {"at_start": still, "near_tcp": near, "lifted": lifted, "moved": ~still & ~near & ~lifted,
            "arm_within_8cm": d_tcp < 0.08, "at_start_arm_far": still & (d_tcp >= 0.08)}


def save(path, params, cfg: act.ACTConfig, norm: dict, report: dict | None = None, half: bool = False):
    """Write a trained estimator: params, layout, the state normalisation it reads out in, and its errors;
    half=True stores the params in float16 (load upcasts them)."""
    layout = {k: v for k, v in cfg.to_dict().items() if k in LAYOUT}
    if half:
        params = jax.tree.map(lambda v: np.asarray(v, np.float16) if np.asarray(v).dtype == np.float32 else v, params)
    checkpoint.save(path, {"params": params}, {"kind": KIND, "layout": layout, "report": report or {},
                                               "params_dtype": "float16" if half else "float32",
                                               "norm": {k: np.asarray(v).tolist() for k, v in norm.items()}})


def load(path) -> tuple:
    """(params, cfg, norm, meta) of a saved estimator (CheckpointError if it is not one)."""
    flat, meta = checkpoint.read(path)
    if meta.get("kind") != KIND:
        raise checkpoint.CheckpointError(f"{path}: not a state estimator (kind {meta.get('kind')!r})")
    try:
        layout = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["layout"].items()}
        cfg = act.preset("small", **layout)
        norm = {k: np.asarray(meta["norm"][k], np.float32) for k in ("mean", "std")}
    except (KeyError, TypeError, ValueError) as e:
        raise checkpoint.CheckpointError(f"{path}: bad estimator metadata ({e!r})") from None
    if meta.get("params_dtype") == "float16":  # a half-size export: upcast to the model's dtype
        flat = {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in flat.items()}
    like = {"params": jax.eval_shape(lambda: init(jax.random.PRNGKey(0), cfg))}
    return checkpoint.build(flat, like, path)["params"], cfg, norm, meta


def renormalised(params: dict, norm: dict, to: dict) -> dict:
    """The same estimator reading out in another state normalisation `to` (its readout folded: exact)."""
    ratio = np.asarray(norm["std"]) / np.asarray(to["std"])  # (S,)
    out = params["out"]
    return {**params, "out": {"w": np.asarray(out["w"]) * ratio,
                              "b": (np.asarray(out["b"]) * np.asarray(norm["std"]) + np.asarray(norm["mean"])
                                    - np.asarray(to["mean"])) / np.asarray(to["std"])}}

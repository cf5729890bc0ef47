"""Frames of a policy's own closed-loop episodes, written as a dataset: what the estimator must read.

The camera estimator trained on demonstration frames reads the block to a few millimetres there, yet
along a policy's own episodes it errs by centimetres once a gripper nears the block (docs/results.md,
"Perceive then act"): the policy's arms go where the demonstrator's did not. This module rolls a policy
out (any policy: a composed camera policy, the state policy on the true state), records at every step
what the cameras saw, the simulator's true state and the action taken, and writes those episodes in
the demonstration dataset format, so `train_estimator.py --data` learns from them as DAgger would.

Episode i uses key keys.episode("onpolicy", seed, i) and condition i % 4 (the manifest records it).
Each episode is cut `tail` steps after its first success (the frames after it teach nothing a policy
acts on). The actions are the policy's, not a demonstrator's: these are not demonstrations to imitate.
"""
from __future__ import annotations

import dataclasses
import time

import numpy as np

from ptejax.util import keys
from ptejax.sim import env
from ptejax.data import datasets
from ptejax.pte import executor
from ptejax.policies import saved
from ptejax.closedloop import rollout


@dataclasses.dataclass(frozen=True)
class Frames(rollout.Hook):
    """Records, at each step t: the observation the step acted on (images, pose, state) and its action."""

    def init(self, world, carry):
        return carry.state.obs

    def update(self, world, h, carry):
        return carry.state.obs, {**h, "action": carry.state.target, "success": carry.state.success}


def cut(trace: dict, tail: int, every: int = 1) -> tuple[dict, np.ndarray]:
    """Episodes (B, T', ...) of a Frames trace and their lengths (B,): `tail` steps past the first success,
    every `every`-th step kept (T' = ceil(T / every); long episodes of many blocks)."""
    success = np.asarray(trace["success"])  # (B, T) after step t
    t = success.shape[1]
    first = np.where(success.any(1), success.argmax(1), t)  # (B,) the step whose action succeeded
    lengths = np.minimum(first + 1 + tail, t)
    return {k: np.asarray(v)[:, ::every] for k, v in trace.items() if k != "success"}, -(-lengths // every)


def collect(out, policy_path, episodes: int, seed: int, batch: int = 128, image_hw=None, supersample: int = 1,
            f: int = 0, tail: int = 10, every: int = 1, seconds: float | None = None, progress: bool = True) -> dict:
    """Roll the policy at `policy_path` out for `episodes` (multiples of 4) and write its frames to `out`.

    The env renders the images the policy reads, or `image_hw` / `supersample` for one that reads none
    (a state policy whose episodes an estimator should learn); every > 1 keeps every `every`-th step of
    each episode (then not consecutive control steps); seconds: the episode horizon (None: the env's).
    Returns the manifest."""
    from tqdm import tqdm

    if episodes < 4 or episodes % 4 or batch < 4 or batch % 4:
        raise ValueError(f"episodes={episodes} and batch={batch} must be positive multiples of 4 "
                         "(four conditions in equal shares)")
    params, cfg, norm = saved.load(policy_path)
    shown = cfg.env_images if cfg.reads_images else {"image_hw": image_hw, "image_supersample": supersample}
    if shown["image_hw"] is None:
        raise ValueError(f"{policy_path} reads no images: pass image_hw, the layout the estimator will read")
    if not (isinstance(every, int) and every >= 1):
        raise ValueError(f"every={every!r}: expected an int >= 1")
    if not 0 <= f < cfg.chunk:
        raise ValueError(f"f={f}: expected 0 <= f < chunk ({cfg.chunk})")
    tasks = {env.BLOCK_FEATURES * n + 2: name for name, n in env.TASKS.items()}
    if cfg.state_dim not in tasks:
        raise ValueError(f"{policy_path}: state_dim {cfg.state_dim} is no task's (allowed {sorted(tasks)})")
    ecfg = env.EnvConfig(task=tasks[cfg.state_dim], image_hw=tuple(shown["image_hw"]), image_supersample=shown["image_supersample"],
                         max_seconds=seconds)
    world = env.make(ecfg)
    spec = saved.spec(policy_path, cfg)  # a composed policy as it is measured: its own hold or track
    settings = {"kind": "closed_loop", "policy": str(policy_path), "reader": saved.reader(spec), "episodes": episodes, "seed": seed,
                "batch": batch, "f": f, "tail": tail, "every": every, "seconds": seconds, **shown}
    writer = datasets.DatasetWriter(out, {"collector": settings, "env": repr(ecfg), "ctrl_hz": ecfg.ctrl_hz,
                                      "state_dim": ecfg.state_dim, "image_hw": ecfg.image_hw,
                                      "image_supersample": ecfg.image_supersample, "block_order": ecfg.block_order,
                                      "conditions": list(env.CONDITIONS),
                                      keys.FIELD: [keys.record("onpolicy", seed, episodes)]})
    t0, succeeded = time.time(), 0
    for start in tqdm(range(0, episodes, batch), desc="on-policy", unit="batch", disable=not progress):
        ids = np.arange(start, min(start + batch, episodes))
        out_ = rollout.policy_episodes(world, spec, params, norm, keys.episodes("onpolicy", seed, ids), ids % 4,
                                       executor.lanes(np.full(len(ids), f), 0.05), ecfg.max_steps, hook=Frames())
        eps, lengths = cut(out_["trace"], tail, every)
        writer.add({k: eps[k] for k in ("pose", "state", "action", "images")}, lengths, ids)
        succeeded += int(np.asarray(out_["success"]).sum())
    writer.config["stats"] = {"episodes": episodes, "succeeded": succeeded, "seconds": time.time() - t0}
    return writer.close()

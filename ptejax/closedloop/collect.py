"""Scripted demonstrations collected in the batched env and written as a ptejax dataset.

Episode i uses key keys.episode("demo", seed, i) and condition i % 4 (basic, boxes swapped, lights off,
both: equal shares), so a dataset is fixed by (task, episodes, seed, image size, horizon,
demonstrator) and can be regenerated instead of carried; the manifest records it (keys.record under
config["resets"]). Each batch of episodes is one jitted rollout;
only successful demonstrations are kept, cut at the end of the demonstrator's plan (it returns
home after the release). Images are rendered at the training resolution and stored as uint8, or, with
render_state, each step's render record (sim/rerender.py: 26 floats a step for one block, 50 for four) so that the
training step renders them at any resolution.
"""
from __future__ import annotations

import dataclasses
from pathlib import Path

import jax.numpy as jnp
import numpy as np

from ptejax.util import keys
from ptejax.sim import env, expert, rerender
from ptejax.data import datasets
from ptejax.closedloop import rollout

IMAGE_HW = (48, 64)  # per-eye (H, W) of the stored images by default


def collect_batch(world, ecfg, seed: int, start: int, batch: int, render_state: bool = False):
    """Episodes start .. start+batch-1: (episodes dict of (B, T, ...), lengths, seeds, success)."""
    ids = np.arange(start, start + batch)
    final, recs = rollout.expert_episodes(world, keys.episodes("demo", seed, ids), jnp.asarray(ids % 4),
                                          world.cfg.max_steps, ecfg, rerender.step_records if render_state else None)
    obs = recs["obs"]
    episodes = {"pose": obs["pose"], "state": obs["state"], "action": recs["action"]}
    if "images" in obs:
        episodes["images"] = obs["images"]
    if render_state:
        episodes[rerender.KEY] = recs[rerender.KEY]
    episodes = {k: np.asarray(v) for k, v in episodes.items()}
    lengths = np.minimum(np.asarray(recs["plan_steps"]), world.cfg.max_steps)
    return episodes, lengths, ids, np.asarray(final.success)


def collect(out, task: str, episodes: int, seed: int = 0, batch: int = 256, image_hw=IMAGE_HW,
            ecfg: expert.ExpertConfig | None = None, seconds: float | None = None, progress: bool = True,
            extra_config: dict | None = None, supersample: int = 1, block_order: str = "visual",
            render_state: bool = False) -> dict:
    """Collect `episodes` demonstrations (multiples of 4) into the dataset folder `out`; returns its manifest.

    image_hw None stores no images (supersample: rays per pixel side, render.RenderConfig); ecfg is the demonstrator (None: the task's default, the
    teleoperator-like one); seconds is the episode horizon (None: the env's); block_order numbers the
    four blocks (starts.BLOCK_ORDERS; the demonstrator sorts in that order); the
    manifest's config records every setting (and `extra_config`) plus a "stats" entry. render_state stores
    each step's render record (key rerender.KEY) instead of images (image_hw is then ignored: the train step
    renders at its model's resolution, with `supersample` rays per pixel side).
    """
    from tqdm import tqdm

    if episodes < 4 or episodes % 4 or batch < 4 or batch % 4:
        raise ValueError(f"episodes={episodes} and batch={batch} must be positive multiples of 4 "
                         "(four conditions in equal shares)")
    image_hw = None if render_state else image_hw  # the records replace the frames: none rendered here
    cfg = env.EnvConfig(task=task, image_hw=None if image_hw is None else tuple(image_hw), max_seconds=seconds,
                        image_supersample=supersample, block_order=block_order)
    ecfg = ecfg or expert.ExpertConfig.for_task(task)
    world = env.make(cfg)
    settings = {"task": task, "episodes": episodes, "seed": seed, "batch": batch, "image_hw": cfg.image_hw,
                "image_supersample": cfg.image_supersample, "expert": dataclasses.asdict(ecfg), "seconds": seconds,
                **({"render_state": True} if render_state else {})}  # absent: a normal collection's manifest as before
    writer = datasets.DatasetWriter(out, {"collector": settings, **(extra_config or {}), "env": repr(cfg),
                                      "expert": repr(ecfg), "ctrl_hz": cfg.ctrl_hz, "chunk_hint": 25,
                                      "state_dim": cfg.state_dim, "image_hw": cfg.image_hw,
                                      "image_supersample": cfg.image_supersample, "block_order": cfg.block_order,
                                      "conditions": list(env.CONDITIONS),
                                      keys.FIELD: [keys.record("demo", seed, episodes)],
                                      **({rerender.KEY: rerender.manifest_entry(world)} if render_state else {})})
    kept = dropped = 0
    for start in tqdm(range(0, episodes, batch), desc="collect", unit="batch", disable=not progress):
        n = min(batch, episodes - start)
        eps, lengths, seeds, ok = collect_batch(world, ecfg, seed, start, n, render_state)
        dropped += int((~ok).sum())
        if ok.any():
            writer.add({k: v[ok] for k, v in eps.items()}, lengths[ok], seeds[ok])
            kept += int(ok.sum())
    if not kept:
        raise datasets.DatasetError(f"{out}: none of the {episodes} demonstrations succeeded; nothing to write")
    writer.config["stats"] = {"kept": kept, "dropped": dropped}
    return writer.close()


def ensure(out, task: str, episodes: int, seed: int = 0, **kw) -> dict:
    """The manifest of the dataset in `out`: collected now (collect(..., **kw)) if `out` holds none.

    A dataset already there must be this collection (task, episodes, seed), else ValueError: a run
    that regenerates its data in a later job gets exactly the data it was trained on.
    """
    if not (Path(out) / datasets.MANIFEST).exists():
        return collect(out, task, episodes, seed, **kw)
    manifest = datasets.read_manifest(out)
    stored = manifest["config"].get("collector", {})
    want = {"task": task, "episodes": episodes, "seed": seed}
    have = {k: stored.get(k) for k in want}
    if have != want:
        raise ValueError(f"{out} holds another collection ({have}), not {want}")
    return manifest

"""Whether a saved policy or a dataset fits the task it is run on: one clear line before anything compiles.

A policy fits a task when it writes the env's actions and, if it reads the state, the task's state (its block
count); a dataset, when its steps have those shapes. Otherwise a rollout ends far later in a shape error
("Incompatible shapes for broadcasting"). A policy that reads only images has no state shape to check.
"""
from __future__ import annotations

from ptejax.util import checkpoint
from ptejax.sim import env
from ptejax.policies import saved


def blocks(state_dim: int) -> str:
    """'1 block' / '4 blocks' for a state of state_dim numbers, or 'no task's state' if it is none."""
    n, rest = divmod(state_dim - 2, env.BLOCK_FEATURES)
    return f"{n} block{'s' * (n != 1)}" if rest == 0 and n >= 1 else "no task's state"


def saved_config(path):
    """The act.ACTConfig of the policy saved at `path`, from its file alone (no weights put on a device)."""
    file = saved.resolve(path)
    return saved.model_config(checkpoint.read(file)[1], file)


def check_saved(path, task: str) -> None:
    """check_task for the policy saved at `path`, before anything of it is loaded or compiled."""
    check_task(saved_config(path), task, path)


def check_task(cfg, task: str, where="the policy") -> None:
    """ValueError, one line, unless the policy (an act.ACTConfig) fits the env task named."""
    ecfg = env.EnvConfig(task=task)
    if cfg.action_dim != env.ACTION_DIM:
        raise ValueError(f"{where} writes {cfg.action_dim} action numbers; the env takes {env.ACTION_DIM}")
    if cfg.use_state and cfg.state_dim != ecfg.state_dim:
        raise ValueError(f"{where} reads the state of {blocks(cfg.state_dim)} (state_dim {cfg.state_dim}); task "
                         f"{task!r} has {ecfg.n_blocks} block{'s' * (ecfg.n_blocks != 1)} (state_dim {ecfg.state_dim})")


def check_dataset(manifest: dict, task: str, where="the dataset") -> None:
    """ValueError, one line, unless a dataset (its manifest) holds steps of the env task named."""
    ecfg = env.EnvConfig(task=task)
    state, action = manifest["keys"]["state"]["shape"], manifest["keys"]["action"]["shape"]
    if list(action) != [env.ACTION_DIM]:
        raise ValueError(f"{where} holds actions of shape {list(action)}; the env takes [{env.ACTION_DIM}]")
    if list(state) != [ecfg.state_dim]:
        raise ValueError(f"{where} holds the state of {blocks(state[0]) if len(state) == 1 else state}; task "
                         f"{task!r} has {ecfg.n_blocks} block{'s' * (ecfg.n_blocks != 1)} (state_dim {ecfg.state_dim})")


def check_data(cfg, manifest: dict, where="the policy", data="the dataset") -> None:
    """ValueError, one line, unless the policy (act.ACTConfig) reads and writes the dataset's steps."""
    keys = manifest["keys"]
    if list(keys["action"]["shape"]) != [cfg.action_dim]:
        raise ValueError(f"{where} writes {cfg.action_dim} action numbers; {data} holds {keys['action']['shape']}")
    if cfg.use_state and list(keys["state"]["shape"]) != [cfg.state_dim]:
        raise ValueError(f"{where} reads the state of {blocks(cfg.state_dim)} (state_dim {cfg.state_dim}); {data} "
                         f"holds {keys['state']['shape']}")
    if cfg.reads_images:
        if "images" not in keys:
            raise ValueError(f"{where} reads images; {data} has none (keys {sorted(keys)})")
        _, h, w2, _ = keys["images"]["shape"]  # (3, H, 2W, 3): three stereo pairs
        if (h, w2 // 2) != tuple(cfg.image_hw):
            raise ValueError(f"{where} reads {cfg.image_hw[1]}x{cfg.image_hw[0]} images; {data} holds {w2 // 2}x{h}")

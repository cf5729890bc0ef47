"""Saved policies: find, load, export and warm-start from them (no training code needed).

A policy file is a checkpoint (ptejax/util/checkpoint.py) whose metadata holds the model config and the
normalisation statistics: a training run's latest state (RUN/ckpt/ckpt.npz, params and optimiser
state), its best-by-evaluation params (RUN/ckpt_best/ckpt.npz), or a params-only export.
"""

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import checkpoint
from ptejax.data import datasets
from ptejax.policies import act, base, estimator, perceive, track

CKPT = "ckpt/ckpt.npz"  # a run's latest checkpoint, relative to its folder
BEST = "ckpt_best/ckpt.npz"  # its best checkpoint by closed-loop success


def resolve(path) -> Path:
    """A run dir, a ckpt dir or a .npz file -> the checkpoint file."""
    path = Path(path)
    for cand in (path / CKPT, path / "ckpt.npz", path):
        if cand.is_file():
            return cand
    raise FileNotFoundError(f"{path}: no checkpoint (looked for {path / CKPT}, {path / 'ckpt.npz'})")


def model_config(meta: dict, where) -> act.ACTConfig:
    """The ACTConfig stored in a checkpoint's metadata, or a CheckpointError naming the file."""
    try:
        return act.ACTConfig.from_dict(meta["config"]["model"])
    except (KeyError, TypeError, ValueError) as e:
        raise checkpoint.CheckpointError(f"{where}: bad model config metadata ({e!r})") from None


def load(path) -> tuple:
    """(params, act_cfg, norm) from a training checkpoint or an exported policy, checked against its config."""
    file = resolve(path)
    flat, meta = checkpoint.read(file)
    cfg = model_config(meta, file)
    if cfg.attn_impl == "cudnn" and jax.default_backend() != "gpu":  # cuDNN's kernel is GPU-only; XLA's form computes the same
        cfg = dataclasses.replace(cfg, attn_impl="xla")
    try:
        norm = datasets.norm_from_json(meta["norm"])
    except (KeyError, TypeError, ValueError, AttributeError) as e:
        raise checkpoint.CheckpointError(f"{file}: bad normalisation metadata ({e!r})") from None
    datasets.check_norm(norm, file, error=checkpoint.CheckpointError)  # std <= 0 or NaN would poison every input
    like = jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), cfg))
    if meta.get("params_dtype") == "float16":  # a half-size export: upcast to the model's dtype
        flat = {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in flat.items()}
    tree = checkpoint.build(flat, {"params": like}, file, strict=False)
    return jax.tree.map(jnp.asarray, tree["params"]), cfg, jax.tree.map(jnp.asarray, norm)


def unflatten_paths(flat: dict) -> dict:
    """{"a/b/0": x} -> nested dicts {"a": {"b": {"0": x}}} (key order kept)."""
    out = {}
    for k, v in flat.items():
        *head, last = k.split("/")
        node = out
        for h in head:
            node = node.setdefault(h, {})
        node[last] = v
    return out


def export(src, dst, half: bool = False, extra_meta=None):
    """Write a params-only copy of a checkpoint (no optimiser state); half=True stores float16."""
    flat, meta = checkpoint.read(resolve(src))
    params = {k: v for k, v in flat.items() if k.startswith("params/")}
    if half:
        params = {k: v.astype(np.float16) if v.dtype == np.float32 else v for k, v in params.items()}
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta = {**meta, **(extra_meta or {}), "params_dtype": "float16" if half else "float32"}
    checkpoint.save(dst, {"params": unflatten_paths(params)["params"]}, meta)


def config_diff(stored: dict, current: dict, section: str, skip=()) -> list:
    """'section.field: checkpoint X, this run Y' for each differing field."""
    stored, current = json.loads(json.dumps(stored)), json.loads(json.dumps(current))  # tuples -> lists
    keys = sorted((set(stored) | set(current)) - set(skip))
    return [f"{section}.{k}: checkpoint {stored.get(k)!r}, this run {current.get(k)!r}"
            for k in keys if stored.get(k) != current.get(k)]


# Fields that change how a model runs or trains, not its parameters: a warm start may differ in them.
WARM_FREE = act.RUNTIME_FIELDS + ("dropout", "kl_weight")


def warm_start(path, cfg, key=None) -> tuple:
    """(params, norm) of a saved policy whose parameters fit `cfg`, for a warm start.

    The auxiliary state head (act.ACTConfig.aux_state_weight) may be added (freshly initialised from
    `key`) or dropped: it is training-only."""
    params, pcfg, norm = load(path)
    unused = ("state_dim",) if not (pcfg.use_state or cfg.use_state) else ()  # no state input: no shape
    diff = config_diff(pcfg.to_dict(), cfg.to_dict(), "model", WARM_FREE + unused + ("aux_state_weight",))
    if diff:
        raise checkpoint.CheckpointError(f"{path}: cannot warm-start from it: " + "; ".join(diff))
    params = {k: v for k, v in params.items() if k != "aux_state_head"}
    if cfg.aux_state_weight:
        fresh = act.init(jax.random.PRNGKey(0) if key is None else key, cfg)
        params["aux_state_head"] = fresh["aux_state_head"]
    return params, norm


def transfer(path, cfg, fresh: dict) -> tuple:
    """(params, norm, taken) for a model `cfg` of another input set, started from the saved policy at `path`.

    Every leaf whose path and shape match is the saved policy's (the transformer, queries, head, CVAE, pose
    projection); the rest stays `fresh` (e.g. the image backbone and projection of an image policy started from
    a state policy). `pos` keeps the saved rows of the tokens both models share (latent, then poses); the
    image tokens' rows stay fresh. norm: the saved policy's pose and action statistics (the decoder's scale).
    """
    params, pcfg, norm = load(path)
    fields = ("d_model", "n_obs", "chunk", "action_dim")
    have, want = (tuple(getattr(c, f) for f in fields) for c in (pcfg, cfg))
    if have != want:
        raise checkpoint.CheckpointError(f"{path}: cannot transfer to this model: {', '.join(fields)} {have} against {want}")
    src = checkpoint.flatten(params)
    taken = []

    def pick(kp, new):
        name = "/".join(checkpoint.key_name(k) for k in kp)
        old = src.get(name)
        if old is not None and old.shape == new.shape:
            taken.append(name)
            return jnp.asarray(old, new.dtype)
        if name == "pos" and old is not None:  # rows of [latent, poses] (act.obs_tokens puts them first)
            shared = 1 + cfg.n_obs
            taken.append(f"pos[:{shared}]")
            return new.at[:shared].set(jnp.asarray(old[:shared], new.dtype))
        return new

    out = jax.tree_util.tree_map_with_path(pick, fresh)
    return out, {k: norm[k] for k in ("pose", "action")}, taken


def compose(state_policy, estimator_file, dst, half: bool = False, hold: float = 0.0,
            tracking: track.TrackConfig | None = None) -> act.ACTConfig:
    """Write a perceive-then-act camera policy: the policy at `state_policy` reading, at every step, the
    state that the saved estimator (ptejax/policies/estimator.py) reads off the images, never the simulator's;
    `hold` (m) or `tracking` is recorded as the rollouts' default (perceive.Perceive.hold / .track;
    saved.hold, saved.tracking, saved.spec).

    The estimator's readout is refolded into the policy's state normalisation (exact); returns the config."""
    src = resolve(state_policy)
    flat, meta = checkpoint.read(src)
    pcfg = model_config(meta, src)
    if not pcfg.use_state or pcfg.state_from_images:
        raise checkpoint.CheckpointError(f"{src}: not a state policy (use_state={pcfg.use_state}, "
                                         f"state_from_images={pcfg.state_from_images}); nothing to feed an estimate")
    eparams, ecfg, enorm, emeta = estimator.load(estimator_file)
    layout = {k: getattr(ecfg, k) for k in estimator.LAYOUT}
    diff = [f"{k}: estimator {v!r}, policy {getattr(pcfg, k)!r}" for k, v in layout.items()
            if getattr(pcfg, k) != v and (k == "state_dim" or (pcfg.use_images and not k.startswith("estimator_")))]
    # image tokens share the backbone's layout; the readout is the estimator's own
    if diff:
        raise checkpoint.CheckpointError(f"{estimator_file} does not fit {src}: " + "; ".join(diff))
    cfg = dataclasses.replace(pcfg, state_from_images=True, **layout)
    perceive.policy(cfg, hold, tracking)  # one clear line for a hold or track it cannot use
    params, _, norm = load(src)
    tree = jax.device_get(params) | {"estimator": estimator.renormalised(eparams, enorm, jax.device_get(norm["state"]))}
    if half:
        tree = jax.tree.map(lambda v: v.astype(np.float16) if v.dtype == np.float32 else v, tree)
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta = {**meta, "config": {**meta["config"], "model": cfg.to_dict()}, "params_dtype": "float16" if half else "float32",
            "composed": {"state_policy": str(src), "estimator": str(estimator_file), "estimator_report": emeta.get("report", {}),
                         "hold": float(hold), "track": None if tracking is None else dataclasses.asdict(tracking)}}
    checkpoint.save(dst, {"params": tree}, meta)
    return cfg


def hold(path) -> float:
    """The hold (m) a composed policy is rolled out with by default (compose's; 0 for every other policy)."""
    _, meta = checkpoint.read(resolve(path))
    return float(meta.get("composed", {}).get("hold", 0.0))


def set_reader(path, hold: float = 0.0, tracking: track.TrackConfig | None = None) -> None:
    """Record another default hold or track in a composed policy's file (atomically; its weights untouched)."""
    src = resolve(path)
    flat, meta = checkpoint.read(src)
    if "composed" not in meta:
        raise checkpoint.CheckpointError(f"{src}: not a composed policy (policy.compose); it reads no estimate")
    perceive.policy(model_config(meta, src), hold, tracking)  # one clear line for a misfit
    meta = {k: v for k, v in meta.items() if k not in checkpoint.OWN_KEYS}
    meta["composed"] = {**meta["composed"], "hold": float(hold),
                        "track": None if tracking is None else dataclasses.asdict(tracking)}
    checkpoint.save(src, unflatten_paths(flat), meta)


def tracking(path) -> track.TrackConfig | None:
    """The track a composed policy is rolled out with by default (compose's; None for every other policy)."""
    _, meta = checkpoint.read(resolve(path))
    cfg = meta.get("composed", {}).get("track")
    try:
        return None if cfg is None else track.TrackConfig(**cfg)
    except TypeError as e:
        raise checkpoint.CheckpointError(f"{path}: bad track in its metadata ({e})") from None


def spec(path, act_cfg, hold: float | None = None, tracking="own"):
    """The policy saved at `path` (act_cfg as load returns it) for the rollout, read as it was measured: its own
    hold and track (a perceive.Perceive; neither: act_policy.ACTPolicy), unless `hold` (m; a hold given turns its
    own track off) or `tracking` (a track.TrackConfig, or None: off) is given."""
    if tracking == "own":
        tracking = globals()["tracking"](path) if hold is None else None
    if hold is None:
        hold = 0.0 if tracking is not None else globals()["hold"](path)
    return perceive.policy(act_cfg, float(hold), tracking)


def reader(spec) -> dict:
    """Which policy kind ran and how it read the blocks, for a results file: {"policy": its registered name,
    "hold": m, "track": its config or None}."""
    if not isinstance(spec, perceive.Perceive):
        return {"policy": base.name(spec), "hold": 0.0, "track": None}
    return {"policy": base.name(spec), "hold": spec.hold,
            "track": None if spec.track is None else dataclasses.asdict(spec.track)}

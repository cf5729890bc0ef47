"""How precisely can a CNN locate the block at rest from our cameras? A perception probe.

A camera policy must place its grasp within ~5 mm (docs/results.md). Before training a whole policy
to find out whether the images even hold that precision, this probe renders fresh single-block resets
(the block at rest, the arms at home: the moment the first chunk is decided), trains a small CNN
regressor from the three stereo pairs to the block's (x, y), and reports its held-out error. Compare
image sizes and supersampling (render.RenderConfig.supersample) at the same budget.

A probe with a policy preset's layout (ProbeConfig(preset=..., cnn_channels=None)) is also a pretrained
image backbone: `save` it, and `backbone_params` hands its backbone to a policy of that layout
(train_act.py --init-backbone), whose training then starts from features that already locate the block.
"""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from ptejax.util import checkpoint, keys
from ptejax.sim import env
from ptejax.nn import optim
from ptejax.policies import act
from ptejax.nn.layers import materialize


@dataclasses.dataclass(frozen=True)
class ProbeConfig:
    """The regressor (a policy preset's cnn layout, by default thinner) and its training."""

    cnn_channels: tuple | None = (16, 32, 32, 32)  # None: the preset's own (a backbone that policy can start from)
    preset: str = "small"
    steps: int = 1500
    batch: int = 32
    lr: float = 1e-3


def parse_setting(text: str) -> tuple:
    """'64x48:4' (per-eye W x H, supersampling) -> ((H, W), 4); '64x48' -> ((48, 64), 1)."""
    try:
        size, s = text.split(":") if ":" in text else (text, "1")
        w, h = (int(v) for v in size.lower().split("x"))
        return env.EnvConfig(image_hw=(h, w), image_supersample=int(s)).image_hw, int(s)  # checked there
    except ValueError as e:
        raise ValueError(f"setting {text!r}: expected WxH or WxH:S with W, H >= 4 and S in [1, 8], e.g. 64x48:4 "
                         f"({e})") from None


def frames(world: env.World, keys: jax.Array, batch: int = 64, arm_jitter: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """Reset images (B, 3, H, 2W, 3) uint8 and privileged states (B, S) of episodes keys (B, 2); condition i % 4.

    arm_jitter (rad) > 0 poses each arm joint uniformly within that of its home angle (keys folded with 1), so
    the arms are in view elsewhere than at home. The first block's (x, y) is state[:, :2]."""
    def reset(k, c):
        state = env.reset(world, k, c)
        if arm_jitter:
            q = state.q_ref + jax.random.uniform(jax.random.fold_in(k, 1), state.q_ref.shape, minval=-arm_jitter,
                                                 maxval=arm_jitter)
            state = env.set_arms(world, state, q)
        return state.obs["images"], state.obs["state"]
    one = jax.jit(jax.vmap(reset))
    out = [one(keys[i:i + batch], jnp.arange(i, i + len(keys[i:i + batch])) % 4) for i in range(0, len(keys), batch)]
    return np.concatenate([np.asarray(o[0]) for o in out]), np.concatenate([np.asarray(o[1]) for o in out])


def head_px_per_5mm(height: int, xy: np.ndarray) -> np.ndarray:
    """Pixels that a 5 mm move of the block along x spans in the left head camera at per-eye `height` (pinhole)."""
    import mujoco

    from ptejax.sim import scene
    m = scene.build(1)
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    cam = m.camera("head_l").id
    f = (height / 2) / np.tan(np.deg2rad(m.cam_fovy[cam]) / 2)
    rot, pos = d.cam_xmat[cam].reshape(3, 3), d.cam_xpos[cam]

    def pixel(p):  # (N, 3) world -> (N, 2) image plane (row, column)
        c = (p - pos) @ rot  # camera frame: x right, y up, -z forward
        return f * c[:, [1, 0]] / -c[:, 2:3]
    p = np.concatenate([xy, np.full((len(xy), 1), 0.0125)], 1)  # the block's centre height
    return np.linalg.norm(pixel(p + [0.005, 0, 0]) - pixel(p), axis=1)


def model_config(pcfg: ProbeConfig, image_hw, supersample: int = 1) -> act.ACTConfig:
    """The backbone's settings as an ACTConfig (backbone.apply reads them)."""
    thin = {} if pcfg.cnn_channels is None else {"cnn_channels": tuple(pcfg.cnn_channels)}
    return act.preset(pcfg.preset, image_hw=tuple(image_hw), image_supersample=supersample, **thin)


def init(key, cfg: act.ACTConfig) -> dict:
    """The state estimator's model (act.estimator_spec) reading two numbers: the block's (x, y)."""
    return materialize(key, act.estimator_spec(cfg, 2))


def apply(params, cfg: act.ACTConfig, images) -> jax.Array:
    """(3, H, 2W, 3) uint8 -> normalised (x, y), (2,), for ONE example."""
    return act.estimate(params, cfg, images)


def fit(key, pcfg: ProbeConfig, images: np.ndarray, xy: np.ndarray, held_images: np.ndarray, held_xy: np.ndarray,
        supersample: int = 1) -> dict:
    """Train on (images, xy), report the held-out error in mm, the loss curve, the params and their cfg."""
    cfg = model_config(pcfg, (images.shape[2], images.shape[3] // 2), supersample)
    mean, std = xy.mean(0), xy.std(0)
    ocfg = optim.AdamWConfig(lr=pcfg.lr, warmup_steps=100, total_steps=pcfg.steps)
    k_init, k_data = jax.random.split(key)
    params = init(k_init, cfg)
    state = optim.init(params)
    imgs, target = jnp.asarray(images), jnp.asarray((xy - mean) / std)

    @jax.jit
    def step(params, state, k, imgs, target):  # the frames are arguments: a closure would embed them as constants
        idx = jax.random.randint(k, (pcfg.batch,), 0, len(imgs))
        loss_fn = lambda p: jnp.abs(jax.vmap(lambda x: apply(p, cfg, x))(imgs[idx]) - target[idx]).mean()
        loss, grads = jax.value_and_grad(loss_fn)(params)
        params, state = optim.update(grads, state, params, ocfg)
        return params, state, loss

    losses = []
    for i in range(pcfg.steps):
        params, state, loss = step(params, state, jax.random.fold_in(k_data, i), imgs, target)
        losses.append(float(loss))
    err = np.linalg.norm(predict(params, cfg, {"mean": mean, "std": std}, held_images) - held_xy, axis=1) * 1000.0  # (N,) mm
    prior = np.linalg.norm(mean - held_xy, axis=1) * 1000.0  # a probe that sees nothing
    return {"held_mm": {"mean": float(err.mean()), "median": float(np.median(err)), "p90": float(np.percentile(err, 90)),
                        "within_5mm": float((err < 5).mean())},
            "prior_mm_mean": float(prior.mean()), "loss": losses, "params": jax.device_get(params), "cfg": cfg,
            "xy_norm": {"mean": mean.tolist(), "std": std.tolist()}}


LAYOUT = ("backbone", "cnn_channels", "gn_groups", "resnet_width", "image_hw", "image_supersample")  # what must match


def save(path, res: dict):
    """Write a fitted probe (fit's result) as a checkpoint: its params, layout, held-out error and, if res
    holds them, the key records of its training resets (keys.FIELD)."""
    layout = {k: v for k, v in res["cfg"].to_dict().items() if k in LAYOUT}
    checkpoint.save(path, {"params": res["params"]}, {"kind": "perception_probe", "layout": layout,
                                                       "held_mm": res["held_mm"], "xy_norm": res["xy_norm"],
                                                       keys.FIELD: res.get(keys.FIELD)})


def backbone_params(path, cfg: act.ACTConfig) -> dict:
    """The image backbone of a saved probe or state estimator, for a model `cfg` of the same layout
    (CheckpointError otherwise)."""
    flat, meta = checkpoint.read(path)
    if meta.get("kind") not in ("perception_probe", "state_estimator"):
        raise checkpoint.CheckpointError(f"{path}: not a perception probe or state estimator (kind {meta.get('kind')!r})")
    want = {k: list(v) if isinstance(v, tuple) else v for k, v in cfg.to_dict().items() if k in LAYOUT}  # as JSON
    got = meta.get("layout", {})
    diff = [f"{k}: probe {got.get(k)!r}, model {v!r}" for k, v in want.items() if got.get(k) != v]
    if diff:  # conv kernels fit any image size: the shapes alone would not catch another resolution
        raise checkpoint.CheckpointError(f"{path}: the probe's image layout is not this model's: " + "; ".join(diff))
    flat = {k: v.astype(np.float32) if v.dtype == np.float16 else v for k, v in flat.items()}  # a half-size file
    like = {"params": {"backbone": jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), cfg))["backbone"]}}
    return jax.tree.map(jnp.asarray, checkpoint.build(flat, like, path, strict=False)["params"]["backbone"])


def load(path) -> tuple:
    """(params, cfg, xy_norm) of a saved probe; xy_norm is None for a file saved without it."""
    flat, meta = checkpoint.read(path)
    if meta.get("kind") != "perception_probe":
        raise checkpoint.CheckpointError(f"{path}: not a perception probe (kind {meta.get('kind')!r})")
    layout = {k: tuple(v) if isinstance(v, list) else v for k, v in meta["layout"].items()}
    cfg = act.preset("small", **layout)  # the layout fields decide the backbone's shapes
    like = {"params": jax.eval_shape(lambda: init(jax.random.PRNGKey(0), cfg))}
    return checkpoint.build(flat, like, path)["params"], cfg, meta.get("xy_norm")


def predict(params, cfg: act.ACTConfig, xy_norm: dict, images: np.ndarray, batch: int = 64) -> np.ndarray:
    """The block's (x, y) in metres, (N, 2), that the probe reads off images (N, 3, H, 2W, 3) uint8."""
    one = jax.jit(jax.vmap(lambda x: apply(params, cfg, x)))
    out = np.concatenate([np.asarray(one(jnp.asarray(images[i:i + batch]))) for i in range(0, len(images), batch)])
    return out * np.asarray(xy_norm["std"]) + np.asarray(xy_norm["mean"])


def demo_errors(params, cfg: act.ACTConfig, xy_norm: dict, ds) -> dict:
    """The probe's error (mm) over a dataset's frames (data.Dataset with images and state): all of them,
    those with the block still where it started (within 2 mm: the approach), and the rest (moved)."""
    xy = ds.arrays["state"][:, :2]  # (N, 2) the first block's position
    start = np.repeat(xy[ds.starts], ds.lengths, axis=0)  # (N, 2) its position at each episode's first step
    err = np.linalg.norm(predict(params, cfg, xy_norm, ds.arrays["images"]) - xy, axis=1) * 1000.0
    still = np.linalg.norm(xy - start, axis=1) < 0.002

    def stats(e):
        return {"frames": int(e.size), **({"mean": float(e.mean()), "median": float(np.median(e)),
                                           "within_5mm": float((e < 5).mean())} if e.size else {})}
    return {"all": stats(err), "block_still": stats(err[still]), "block_moved": stats(err[~still]),
            "at_first_step": stats(err[ds.starts])}

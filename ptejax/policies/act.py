"""ACT: a CVAE whose encoder and decoder are transformers, written for ONE example (vmap batches).

Policy pi(a_{t:t+k-1} | s_{t-1:t}) with k = cfg.chunk = 25 actions (the paper's a_{t:t+24}, both
ends included). An observation step holds the 26-D end-effector pose, optionally the privileged task
state (S numbers) and optionally three stereo pairs (head, right wrist, left wrist) as uint8 images,
each pair's two eyes side by side: (3, H, 2W, 3).

    CVAE encoder   [CLS, pose_t, a_t .. a_{t+k-1}] -> transformer -> CLS -> (mu, logvar)   (train only)
    policy encoder [z, pose_{t-1}, pose_t, state_{t-1}, state_t, image tokens] -> transformer -> memory
    decoder        k learned queries -> (self-attn, cross-attn to memory, FFN) x n_dec -> (k, 26)

The transformer blocks are in ptejax/nn/transformer.py, the vision backbone in ptejax/nn/backbone.py.

Image tokens: a CNN from scratch maps each stereo pair to a feature grid
(h, w, C); every cell becomes a d_model token, with a learned embedding per (time, camera, cell)
position. At inference z = 0. Differences from tonyzhaozh/act, on purpose: pre-LayerNorm blocks
(train stably from scratch), GroupNorm instead of frozen BatchNorm (no ImageNet weights, no
running statistics to carry), learned positions everywhere, and the LAST decoder layer's output
(the original code has a bug that reads the first).

Weights are float32. Runtime fields choose how the same function runs (ptejax/nn/layers.py):
`matmul_dtype` the matmul/conv operands, `act_dtype` their outputs and the backbone's feature maps
(LayerNorm, softmax, the residual stream, the output layers (action head, mu/logvar) and the loss
stay float32), `conv_impl` the convolutions,
`fuse_qkv` one matmul for the q, k, v projections, `scan_layers` a lax.scan over each stack's
layers. `runtime("reference" | "fused", bf16)` gives the two steps the benchmark compares.
"""

import dataclasses
import math

import jax
import jax.numpy as jnp

from ptejax.nn import backbone, keypoints
from ptejax.nn.layers import Init, dense, dense_spec, materialize, split
from ptejax.nn.transformer import dec_layer_spec, decoder, enc_layer_spec, encoder, stack_spec, transformer_flops

CAMERAS = 3  # head, right wrist, left wrist; each a stereo pair side by side
IMG_MEAN, IMG_STD = 0.5, 0.25  # fixed image normalisation of [0, 1] pixels
DTYPES = ("float32", "bfloat16")
CONV_IMPLS = ("lax", "im2col", "mixed")
ATTN_IMPLS = ("einsum", "xla", "cudnn")


@dataclasses.dataclass(frozen=True)
class ACTConfig:
    """Static model configuration (hashable: passed to jit as a static argument)."""

    use_images: bool = True
    use_state: bool = True
    state_dim: int = 8  # size of obs["state"]: 8 for task single, 26 for four (env.EnvConfig.state_dim)
    # 0: the state is one token (ACT's). F > 0: one token per block (F numbers each, one shared projection,
    # told apart by their learned positions) and one for the rest, so attention can pick a block.
    state_block_features: int = 0
    # > 0: an auxiliary loss (this weight) for predicting the privileged state at t from the policy
    # encoder's output (the latent token's). Training only; for policies that do not read the state, it
    # makes the image features carry where the blocks are. The head is not used at inference.
    aux_state_weight: float = 0.0
    # True: the state tokens read the image state estimator's reading of each observation step's images
    # (params["estimator"], ptejax/policies/estimator.py), never the simulator's: a perceive-then-act camera policy.
    # The images reach the transformer as tokens only if use_images too.
    state_from_images: bool = False
    # The estimator's readout of the feature grids: 0 = one linear layer (enough for one block); H > 0 = a
    # hidden layer of H units first. Four blocks are numbered by where they are (starts.visual_key), and "the
    # first yellow block's x" is a min over the grid that no linear map of it computes.
    estimator_hidden: int = 0
    # K > 0: the readout reads K spatial-softmax keypoints per eye (ptejax/nn/keypoints.py) instead of the flattened
    # grid: each block's estimate from where its detector fires, not from the whole scene.
    estimator_keypoints: int = 0
    image_hw: tuple = (48, 64)  # (H, W) of ONE eye; a stereo pair is (H, 2W)
    image_supersample: int = 1  # how the env renders them: rays per pixel side (env.EnvConfig; the data's)
    chunk: int = 25
    action_dim: int = 26
    pose_dim: int = 26
    n_obs: int = 2  # observation steps t-1, t
    d_model: int = 256
    n_heads: int = 8
    n_enc: int = 4
    n_dec: int = 6
    n_cvae: int = 4
    d_ff: int = 1024
    latent: int = 32
    dropout: float = 0.1
    kl_weight: float = 10.0
    backbone: str = "cnn"  # "cnn" | "resnet18"
    cnn_channels: tuple = (32, 64, 128, 256)  # one stride-2 stage per entry
    resnet_width: int = 64  # channels of the first ResNet stage (64 in ResNet-18)
    gn_groups: int = 8
    matmul_dtype: str = "float32"  # "float32" | "bfloat16": matmul/conv operands
    conv_impl: str = "lax"  # "lax" (XLA/cuDNN) | "im2col" (slices + one matmul) | "mixed" (im2col stem)
    act_dtype: str = "float32"  # "float32" | "bfloat16": matmul/conv outputs, backbone feature maps
    fuse_qkv: bool = False  # one (D, 3D) matmul for q, k, v (the same params, concatenated at run time)
    scan_layers: bool = False  # each transformer stack as one lax.scan over its layers (a smaller program)
    attn_impl: str = "einsum"  # "einsum" (ours) | "xla" | "cudnn" (fused, bf16 only): jax.nn.dot_product_attention

    def __post_init__(self):
        """Fail early, naming the field, on configs the model cannot build."""
        if self.d_model % self.n_heads:
            raise ValueError(f"d_model={self.d_model} is not divisible by n_heads={self.n_heads}")
        if self.backbone not in backbone.BACKBONES:
            raise ValueError(f"backbone={self.backbone!r}; expected one of {sorted(backbone.BACKBONES)}")
        if self.conv_impl not in CONV_IMPLS:
            raise ValueError(f"conv_impl={self.conv_impl!r}; expected one of {CONV_IMPLS}")
        if self.attn_impl not in ATTN_IMPLS:
            raise ValueError(f"attn_impl={self.attn_impl!r}; expected one of {ATTN_IMPLS}")
        if self.attn_impl == "cudnn" and self.matmul_dtype != "bfloat16":
            raise ValueError("attn_impl='cudnn' needs matmul_dtype='bfloat16' (cuDNN's fused attention is 16-bit)")
        for name in ("matmul_dtype", "act_dtype"):
            if getattr(self, name) not in DTYPES:
                raise ValueError(f"{name}={getattr(self, name)!r}; expected one of {DTYPES}")
        if not (isinstance(self.image_supersample, int) and self.image_supersample >= 1):
            raise ValueError(f"image_supersample={self.image_supersample!r}: expected an int >= 1")
        if not self.aux_state_weight >= 0:
            raise ValueError(f"aux_state_weight={self.aux_state_weight}: expected a finite number >= 0")
        if not (isinstance(self.estimator_hidden, int) and self.estimator_hidden >= 0):
            raise ValueError(f"estimator_hidden={self.estimator_hidden!r}: expected an int >= 0 (0: a linear readout)")
        if not (isinstance(self.estimator_keypoints, int) and self.estimator_keypoints >= 0):
            raise ValueError(f"estimator_keypoints={self.estimator_keypoints!r}: expected an int >= 0 (0: the flat grid)")
        if self.state_from_images and not self.use_state:
            raise ValueError("state_from_images=True needs use_state=True (the estimate feeds the state tokens)")
        f = self.state_block_features
        if f < 0 or (f and self.state_dim <= f):
            raise ValueError(f"state_block_features={f}: expected 0 (one state token) or a block size below "
                             f"state_dim={self.state_dim}")
        chans = self.cnn_channels if self.backbone == "cnn" else (self.resnet_width,)
        if any(c % min(self.gn_groups, c) for c in chans):
            raise ValueError(f"channels {chans} are not divisible into gn_groups={self.gn_groups}")

    @property
    def state_tokens(self) -> int:
        """Tokens per observation step for the state: 1, or one per block plus one for the rest."""
        f = self.state_block_features
        return 1 if not f else self.state_dim // f + int(self.state_dim % f > 0)

    @property
    def reads_state(self) -> bool:
        """Whether the policy reads the simulator's privileged state (obs["state"])."""
        return self.use_state and not self.state_from_images

    @property
    def reads_images(self) -> bool:
        """Whether the policy reads the cameras (as tokens, through the state estimator, or both)."""
        return self.use_images or self.state_from_images

    @property
    def env_images(self) -> dict:
        """The env.EnvConfig fields that render what this policy reads (image_hw None: it reads no images)."""
        return {"image_hw": tuple(self.image_hw) if self.reads_images else None,
                "image_supersample": self.image_supersample if self.reads_images else 1}

    @property
    def pair_hw(self) -> tuple:
        """(H, 2W): the height and width of one stereo pair image."""
        return (self.image_hw[0], 2 * self.image_hw[1])

    @property
    def mdt(self):
        """The dtype of matmul operands."""
        return jnp.dtype(self.matmul_dtype)

    @property
    def adt(self):
        """The dtype of matmul outputs and backbone activations."""
        return jnp.dtype(self.act_dtype)

    def to_dict(self) -> dict:
        """JSON-ready dict (tuples become lists)."""
        return dataclasses.asdict(self)

    @classmethod
    def from_dict(cls, d: dict) -> "ACTConfig":
        """Inverse of to_dict; unknown fields raise a clear error, missing ones take their defaults."""
        fields = {f.name: f for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - set(fields))
        if unknown:
            raise ValueError(f"unknown ACTConfig field(s) {unknown}; known: {sorted(fields)}")
        fix = lambda k, v: tuple(v) if isinstance(fields[k].default, tuple) else v
        return cls(**{k: fix(k, v) for k, v in d.items()})


RUNTIME_FIELDS = ("matmul_dtype", "act_dtype", "conv_impl", "fuse_qkv", "scan_layers", "attn_impl")  # how it runs, not what it computes
STEPS = ("reference", "fused")  # the original step, and the fused one (bf16 activations, unrolled stacks, fused q/k/v)


def runtime(step: str = "fused", bf16: bool = False, fused_attention: bool = False) -> dict:
    """Runtime field overrides of the "reference" step (the original) or the "fused" one, in bf16 or float32.

    fused_attention (a GPU): the fused bf16 step's attention by cuDNN's fused kernel, so the scores never reach
    memory (timed in experiments/RESULTS.md); elsewhere it has no effect."""
    if step not in STEPS:
        raise ValueError(f"step={step!r}; expected one of {STEPS}")
    dtype = "bfloat16" if bf16 else "float32"
    if step == "reference":
        return {"matmul_dtype": dtype, "act_dtype": "float32", "conv_impl": "lax", "fuse_qkv": False,
                "scan_layers": False}
    # Stacks unrolled: the lax.scan over layers copies its stacked carries in the backward pass, which cost more
    # than any other lever gained. Convolutions by cuDNN, the stem too: im2col's patch stack is one of the step's
    # longest kernels (both timed in experiments/RESULTS.md).
    return {"matmul_dtype": dtype, "act_dtype": dtype, "conv_impl": "lax", "fuse_qkv": True, "scan_layers": False,
            "attn_impl": "cudnn" if fused_attention and bf16 else "einsum"}


PRESETS = {
    # CPU tests: trains in seconds.
    "tiny": dict(d_model=32, n_heads=2, n_enc=1, n_dec=1, n_cvae=1, d_ff=64, latent=8, dropout=0.0,
                 image_hw=(16, 16), cnn_channels=(8, 16, 16), gn_groups=4, resnet_width=8),
    # The shipped policy: state + images, ~1 M params (~4 MB float32).
    "small": dict(d_model=128, n_heads=4, n_enc=2, n_dec=2, n_cvae=1, d_ff=256, latent=16,
                  cnn_channels=(16, 32, 64, 64)),
    # GPU: ~13 M params, ~2.7 GFLOP forward per example (see forward_flops).
    "base": dict(d_model=256, n_heads=8, n_enc=4, n_dec=6, n_cvae=4, d_ff=1024,
                 cnn_channels=(32, 64, 128, 256)),
}


def preset(name: str, **overrides) -> ACTConfig:
    """A named configuration ('tiny' | 'small' | 'base') with field overrides."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r}; expected one of {sorted(PRESETS)}")
    return ACTConfig(**{**PRESETS[name], **overrides})


# ----------------------------------------------------------------------------- ACT


def n_tokens(cfg) -> tuple:
    """(non-image tokens, image tokens) of the policy encoder's input sequence."""
    base = 1 + cfg.n_obs * (1 + cfg.use_state * cfg.state_tokens)  # latent, poses, states
    if not cfg.use_images:
        return base, 0
    h, w, _ = backbone.feature_shape(cfg)
    return base, cfg.n_obs * CAMERAS * h * w


def spec(cfg: ACTConfig) -> dict:
    """The parameter tree as Init leaves (shapes and init scales; no arrays)."""
    d = cfg.d_model
    p = {"pose_proj": dense_spec(cfg.pose_dim, d),
         "latent_proj": dense_spec(cfg.latent, d),
         "pos": Init((sum(n_tokens(cfg)), d), 0.02),  # learned position of every encoder token
         "encoder": stack_spec(cfg, cfg.n_enc, enc_layer_spec),
         "queries": Init((cfg.chunk, d), 0.02),
         "decoder": stack_spec(cfg, cfg.n_dec, dec_layer_spec),
         "head": dense_spec(d, cfg.action_dim),
         "cvae": cvae_spec(cfg)}
    if cfg.use_state:
        f = cfg.state_block_features
        p["state_proj"] = dense_spec(f or cfg.state_dim, d)
        if f and cfg.state_dim % f:
            p["state_rest_proj"] = dense_spec(cfg.state_dim % f, d)
    if cfg.use_images:
        p["backbone"] = backbone.spec(cfg)
        p["img_proj"] = dense_spec(backbone.feature_shape(cfg)[-1], d)
    if cfg.aux_state_weight:
        p["aux_state_head"] = dense_spec(d, cfg.state_dim)
    if cfg.state_from_images:
        p["estimator"] = estimator_spec(cfg, cfg.state_dim)
    return p


def cvae_spec(cfg):
    """CVAE encoder over [CLS, pose_t, action chunk]."""
    d = cfg.d_model
    return {"cls": Init((d,), 0.02), "pose_proj": dense_spec(cfg.pose_dim, d),
            "action_proj": dense_spec(cfg.action_dim, d), "pos": Init((cfg.chunk + 2, d), 0.02),
            "encoder": stack_spec(cfg, cfg.n_cvae, enc_layer_spec),
            # Zero init: mu = logvar = 0 (KL = 0) at the start, so the beta-weighted KL does not
            # dominate the first gradients.
            "out": {"w": Init((d, 2 * cfg.latent)), "b": Init((2 * cfg.latent,))}}


def init(key, cfg: ACTConfig) -> dict:
    """All parameters as a nested dict of float32 arrays."""
    return materialize(key, spec(cfg))


@jax.named_scope("cvae")
def cvae_encode(p, cfg, pose, actions, is_pad, key, train):
    """(D,) pose_t, (k, D) actions, (k,) is_pad -> mu, logvar, each (latent,)."""
    tokens = jnp.concatenate([p["cls"][None], dense(p["pose_proj"], pose, cfg)[None],
                              dense(p["action_proj"], actions, cfg)]) + p["pos"]  # (k + 2, d)
    mask = jnp.concatenate([jnp.ones(2, bool), ~is_pad])  # padded actions are not attended
    h = encoder(p["encoder"], tokens, cfg, key, train, mask)
    mu, logvar = jnp.split(dense(p["out"], h[0], cfg, jnp.float32), 2)
    return mu, logvar


def prep_images(images, cfg):
    """uint8 (..., H, 2W, 3) -> normalised pixels in cfg.adt; float input is taken as [0, 1]."""
    x = images.astype(jnp.float32)
    if images.dtype == jnp.uint8:
        x = x * (1.0 / 255.0)
    return ((x - IMG_MEAN) / IMG_STD).astype(cfg.adt)


def estimator_spec(cfg, out_dim: int) -> dict:
    """The image state estimator: a backbone of cfg's layout and a readout of the three pairs' feature grids
    (flattened, or cfg.estimator_keypoints keypoints per eye; linear, or through cfg.estimator_hidden GELU units)."""
    h, w, c = backbone.feature_shape(cfg)
    k, hid = cfg.estimator_keypoints, cfg.estimator_hidden
    d_in = keypoints.out_dim(2 * CAMERAS, k) if k else CAMERAS * h * w * c
    p = {"backbone": backbone.spec(cfg)} | ({"keypoints": keypoints.spec(c, k)} if k else {})
    if not hid:
        return p | {"out": dense_spec(d_in, out_dim)}
    return p | {"hidden": dense_spec(d_in, hid), "out": dense_spec(hid, out_dim)}


@jax.named_scope("estimator")
def estimate(p, cfg, images):
    """(3, H, 2W, 3) images of ONE observation step -> the estimator's normalised reading (out_dim,)."""
    f = backbone.apply(p["backbone"], prep_images(images, cfg), cfg)  # (3, h, w, C)
    f = keypoints.apply(p["keypoints"], f, cfg) if "keypoints" in p else f.reshape(-1)
    if "hidden" in p:
        f = jax.nn.gelu(dense(p["hidden"], f, cfg, jnp.float32))  # (H,)
    return dense(p["out"], f, cfg, jnp.float32)


@jax.named_scope("backbone")
def image_tokens(p, cfg, images):
    """(n_obs, 3, H, 2W, 3) images -> (n_obs * 3 * h * w, d) tokens."""
    x = prep_images(images, cfg).reshape(-1, *cfg.pair_hw, 3)  # (n_obs * 3, H, 2W, 3): one conv batch
    f = backbone.apply(p["backbone"], x, cfg)  # (n_obs * 3, h, w, C)
    return dense(p["img_proj"], f.reshape(-1, f.shape[-1]), cfg)


def state_tokens(p, cfg, state):
    """(n_obs, S) state -> (n_obs * state_tokens, d): one token per step, or per block and the rest."""
    f = cfg.state_block_features
    if not f:
        return dense(p["state_proj"], state, cfg)  # (n_obs, d)
    n = cfg.state_dim // f
    blocks = dense(p["state_proj"], state[:, :n * f].reshape(-1, n, f), cfg)  # (n_obs, N, d)
    if cfg.state_dim % f:
        rest = dense(p["state_rest_proj"], state[:, n * f:], cfg)[:, None]  # (n_obs, 1, d)
        blocks = jnp.concatenate([blocks, rest], axis=1)
    return blocks.reshape(-1, blocks.shape[-1])


def obs_tokens(p, cfg, obs, z):
    """The policy encoder's input: (T, d) tokens with positions added."""
    parts = [dense(p["latent_proj"], z, cfg)[None], dense(p["pose_proj"], obs["pose"], cfg)]
    if cfg.use_state:
        state = jax.vmap(lambda x: estimate(p["estimator"], cfg, x))(obs["images"]) if cfg.state_from_images else obs["state"]
        parts.append(state_tokens(p, cfg, state))  # state: (n_obs, S)
    if cfg.use_images:
        parts.append(image_tokens(p, cfg, obs["images"]))
    return jnp.concatenate(parts) + p["pos"]


def forward(params, cfg: ACTConfig, obs, actions=None, mask=None, *, key=None, train=False, z=None) -> dict:
    """apply's computation with its intermediates: {"pred", "mu", "logvar", "memory" (T, d)}."""
    if train and key is None:
        raise ValueError("act.apply(train=True) needs a PRNG key (dropout and the latent sample)")
    k_cvae, k_z, k_enc, k_dec = split(key, 4)
    zeros = jnp.zeros(cfg.latent)
    if actions is None:
        mu, logvar, z = zeros, zeros, zeros if z is None else z
    else:
        is_pad = jnp.zeros(cfg.chunk, bool) if mask is None else mask
        mu, logvar = cvae_encode(params["cvae"], cfg, obs["pose"][-1], actions, is_pad, k_cvae, train)
        z = mu + jnp.exp(0.5 * logvar) * jax.random.normal(k_z, mu.shape) if train else mu
    memory = encoder(params["encoder"], obs_tokens(params, cfg, obs, z), cfg, k_enc, train)
    x = decoder(params["decoder"], params["queries"], memory, cfg, k_dec, train)  # (k, d)
    pred = dense(params["head"], x, cfg, jnp.float32)  # float32 out: no bf16 rounding floor on the L1
    return {"pred": pred, "mu": mu, "logvar": logvar, "memory": memory}


def apply(params, cfg: ACTConfig, obs, actions=None, mask=None, *, key=None, train=False, z=None):
    """Predict a normalised action chunk for ONE example.

    Args:
      obs: {"pose": (n_obs, 26), "state": (n_obs, S), "images": (n_obs, 3, H, 2W, 3) uint8};
        pose/state normalised; only the parts the config uses are read (state_from_images: the
        state is the estimator's reading of the images, obs["state"] is not read).
      actions: (k, 26) normalised target chunk for the CVAE encoder, or None (inference: z = 0).
      mask: (k,) bool is_pad, True where the chunk runs past the episode end (not attended).
      key: PRNG key for dropout and the latent sample; required when train=True.
      z: (latent,) the latent used when actions is None (default 0; a draw of the N(0, I) prior
        samples the policy's action distribution, ptejax.studies.entropy).
    Returns:
      (pred (k, 26), mu (latent,), logvar (latent,)); mu = logvar = 0 when actions is None.
    """
    out = forward(params, cfg, obs, actions, mask, key=key, train=train, z=z)
    return out["pred"], out["mu"], out["logvar"]


def aux_state(params, cfg: ACTConfig, memory):
    """The auxiliary head's normalised state at t, (S,), from the encoder output (T, d) (aux_state_weight > 0)."""
    return dense(params["aux_state_head"], memory[0], cfg, jnp.float32)


def infer(params, cfg: ACTConfig, norm, obs_raw, z=None):
    """World-unit (k, 26) action chunk for ONE raw observation, with z = 0 or the given latent (vmap/jit friendly).

    `norm` is data.Normalizer-shaped: {"pose"|"state"|"action": {"mean", "std"}}; obs_raw holds
    the env's pose (n_obs, 26), state (n_obs, S) and uint8 images (n_obs, 3, H, 2W, 3).
    """
    scale = lambda name: (obs_raw[name] - norm[name]["mean"]) / norm[name]["std"]
    obs = {"pose": scale("pose")}
    if cfg.reads_state:
        obs["state"] = scale("state")
    if cfg.reads_images:
        obs["images"] = obs_raw["images"]
    pred, _, _ = apply(params, cfg, obs, z=z)
    return pred * norm["action"]["std"] + norm["action"]["mean"]


# ----------------------------------------------------------------------------- accounting


def count_params(params) -> int:
    """Total number of scalars in a parameter tree."""
    return sum(x.size for x in jax.tree.leaves(params))


def forward_flops(cfg: ACTConfig, train: bool = True) -> int:
    """Analytic matmul/conv FLOPs of ONE forward pass (a training step costs ~3x this)."""
    d = cfg.d_model
    base, img = n_tokens(cfg)
    t = base + img
    flops = transformer_flops(cfg, t, cfg.n_enc) + transformer_flops(cfg, cfg.chunk, cfg.n_dec, t)
    flops += 2 * (cfg.n_obs * (cfg.pose_dim + cfg.state_dim * cfg.use_state) + cfg.latent) * d
    flops += 2 * cfg.chunk * d * cfg.action_dim
    if cfg.use_images:
        flops += cfg.n_obs * CAMERAS * backbone.flops(cfg) + 2 * img * backbone.feature_shape(cfg)[-1] * d
    if cfg.state_from_images:
        flops += cfg.n_obs * CAMERAS * (backbone.flops(cfg) + 2 * math.prod(backbone.feature_shape(cfg)) * cfg.state_dim)
    if train:
        flops += transformer_flops(cfg, cfg.chunk + 2, cfg.n_cvae)
        flops += 2 * (cfg.chunk + 1) * cfg.action_dim * d + 2 * d * 2 * cfg.latent
    return int(flops)

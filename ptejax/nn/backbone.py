"""The vision backbone: a stereo pair (N, H, 2W, 3) -> a feature grid (N, h, w, C), from scratch.

Two layouts: "cnn" (per stage a stride-2 conv and a residual stride-1 conv) and "resnet18"
(7x7/2 stem, 3x3/2 max-pool, four stages of two basic blocks). Every conv is followed by
GroupNorm (no running statistics to carry) and, but for the last of a residual branch, ReLU.
Each layout is written once (`cnn_layout`, `resnet18_layout`); the params, the forward pass
and the FLOP count all walk it.

Convolutions are SAME-padded NHWC x HWIO. `conv_impl` picks how they run: "lax" (XLA, cuDNN on a
GPU), "im2col" (k*k shifted slices and one matmul: no cuDNN algorithm choice), or "mixed" (im2col
for a conv of fewer than MIXED_MAX_CIN input channels, the 3-channel stem, which has no tensor-core
cuDNN kernel; lax for the rest). All images of a batch (under vmap: batch x time x camera) go
through each conv as ONE batched convolution.
"""

import math

import jax
import jax.numpy as jnp

from ptejax.nn.layers import Init, group_norm, norm_spec, shapes

MIXED_MAX_CIN = 8


def conv_spec(k, c_in, c_out):
    """A k x k convolution (HWIO kernel), He-normal for the ReLU that follows."""
    return {"w": Init((k, k, c_in, c_out), math.sqrt(2.0 / (k * k * c_in))), "b": Init((c_out,))}


def same_pad(n, k, s) -> tuple:
    """(low, high) padding of one axis of length n for a SAME k-wide, stride-s convolution."""
    total = max((-(-n // s) - 1) * s + k - n, 0)
    return total // 2, total - total // 2


def out_hw(hw, s) -> tuple:
    """Spatial size after a SAME stride-s conv or pool."""
    return -(-hw[0] // s), -(-hw[1] // s)


def conv_im2col(x, w, stride, out_dtype=jnp.float32):
    """SAME convolution as k*k shifted, strided slices and one matmul: (N, H, W, C) -> (N, Ho, Wo, O)."""
    k, (_, h, wd, c) = w.shape[0], x.shape
    ho, wo = out_hw((h, wd), stride)
    xp = jnp.pad(x, ((0, 0), same_pad(h, k, stride), same_pad(wd, k, stride), (0, 0)))
    cols = [xp[:, i:i + (ho - 1) * stride + 1:stride, j:j + (wo - 1) * stride + 1:stride]
            for i in range(k) for j in range(k)]
    patches = jnp.stack(cols, axis=3)  # (N, Ho, Wo, k*k, C), the HWIO kernel's (kh, kw) order
    return jnp.einsum("nhwpc,pco->nhwo", patches, w.reshape(k * k, c, -1), preferred_element_type=out_dtype)


def uses_im2col(cfg, c_in) -> bool:
    """Whether a conv with c_in input channels runs as im2col under cfg.conv_impl."""
    return cfg.conv_impl == "im2col" or (cfg.conv_impl == "mixed" and c_in < MIXED_MAX_CIN)


@jax.named_scope("conv")
def conv(p, x, stride, cfg):
    """SAME-padded convolution of an (N, H, W, C) batch; operands in cfg.mdt, output in cfg.adt."""
    x, w = x.astype(cfg.mdt), p["w"].astype(cfg.mdt)
    if uses_im2col(cfg, x.shape[-1]):
        y = conv_im2col(x, w, stride, cfg.adt)
    else:
        # No preferred_element_type here: cuDNN convolutions want the output in the input dtype
        # (they accumulate in float32 internally either way).
        y = jax.lax.conv_general_dilated(x, w, (stride, stride), "SAME",
                                         dimension_numbers=("NHWC", "HWIO", "NHWC")).astype(cfg.adt)
    return y + p["b"].astype(cfg.adt)


def cgr_spec(k, c_in, c_out):
    """Params of conv_gn_relu."""
    return {"conv": conv_spec(k, c_in, c_out), "gn": norm_spec(c_out)}


def conv_gn_relu(p, x, stride, cfg, relu=True):
    """conv -> GroupNorm -> (ReLU), in cfg.adt."""
    c = p["conv"]["w"].shape[-1]
    y = group_norm(p["gn"], conv(p["conv"], x, stride, cfg), min(cfg.gn_groups, c))
    return jax.nn.relu(y) if relu else y


def conv_flops(hw, k, c_in, c_out) -> int:
    """Multiply-add FLOPs (2 per MAC) of one conv with output size hw."""
    return 2 * hw[0] * hw[1] * k * k * c_in * c_out


# ----------------------------------------------------------------------------- cnn


def cnn_layout(cfg) -> list:
    """[(c_in, c_out)] of each stage: a 3x3/2 conv c_in -> c_out, then a residual 3x3/1 conv."""
    chans = list(cfg.cnn_channels)
    return list(zip([3] + chans[:-1], chans))


def cnn_spec(cfg):
    """Params of the plain CNN."""
    return {"stages": [{"down": cgr_spec(3, ci, c), "res": cgr_spec(3, c, c)} for ci, c in cnn_layout(cfg)]}


def cnn_apply(p, x, cfg):
    """(N, H, W, 3) -> (N, H / 2^s, W / 2^s, C)."""
    for stage in p["stages"]:
        x = conv_gn_relu(stage["down"], x, 2, cfg)
        x = x + conv_gn_relu(stage["res"], x, 1, cfg)
    return x


def cnn_flops(cfg) -> int:
    """Forward conv FLOPs of the CNN on one stereo pair."""
    flops, hw = 0, cfg.pair_hw
    for ci, c in cnn_layout(cfg):
        hw = out_hw(hw, 2)
        flops += conv_flops(hw, 3, ci, c) + conv_flops(hw, 3, c, c)
    return flops


# ----------------------------------------------------------------------------- resnet18


def resnet18_layout(cfg) -> list:
    """Per stage, per basic block: (c_in, c_out, stride); the first block of stages 2-4 halves."""
    w, c_in, stages = cfg.resnet_width, cfg.resnet_width, []
    for i, c in enumerate([w, 2 * w, 4 * w, 8 * w]):
        stages.append([(c_in, c, 2 if i > 0 else 1), (c, c, 1)])
        c_in = c
    return stages


def has_proj(c_in, c, stride) -> bool:
    """A basic block needs a 1x1 projection on its skip path when its shape changes."""
    return stride != 1 or c_in != c


def resnet18_spec(cfg):
    """Params of the ResNet-18 layout."""
    def block(ci, c, s):
        blk = {"c1": cgr_spec(3, ci, c), "c2": cgr_spec(3, c, c)}
        return {**blk, "proj": cgr_spec(1, ci, c)} if has_proj(ci, c, s) else blk
    return {"stem": cgr_spec(7, 3, cfg.resnet_width),
            "stages": [[block(*b) for b in stage] for stage in resnet18_layout(cfg)]}


def resnet18_apply(p, x, cfg):
    """(N, H, W, 3) -> (N, H / 32, W / 32, 8 * width)."""
    x = conv_gn_relu(p["stem"], x, 2, cfg)
    x = jax.lax.reduce_window(x, -jnp.inf, jax.lax.max, (1, 3, 3, 1), (1, 2, 2, 1), "SAME")
    for blocks, layout in zip(p["stages"], resnet18_layout(cfg)):
        for blk, (_, _, s) in zip(blocks, layout):
            h = conv_gn_relu(blk["c2"], conv_gn_relu(blk["c1"], x, s, cfg), 1, cfg, relu=False)
            skip = conv_gn_relu(blk["proj"], x, s, cfg, relu=False) if "proj" in blk else x
            x = jax.nn.relu(h + skip)
    return x


def resnet18_flops(cfg) -> int:
    """Forward conv FLOPs of the ResNet-18 layout on one stereo pair."""
    hw = out_hw(cfg.pair_hw, 2)
    flops = conv_flops(hw, 7, 3, cfg.resnet_width)
    hw = out_hw(hw, 2)  # max-pool
    for stage in resnet18_layout(cfg):
        for ci, c, s in stage:
            hw = out_hw(hw, s)
            flops += conv_flops(hw, 3, ci, c) + conv_flops(hw, 3, c, c)
            flops += conv_flops(hw, 1, ci, c) if has_proj(ci, c, s) else 0
    return flops


# ----------------------------------------------------------------------------- dispatch


BACKBONES = {"cnn": (cnn_spec, cnn_apply, cnn_flops), "resnet18": (resnet18_spec, resnet18_apply, resnet18_flops)}


def fns(cfg):
    """(spec, apply, flops) of cfg.backbone."""
    if cfg.backbone not in BACKBONES:
        raise ValueError(f"unknown backbone {cfg.backbone!r}; expected one of {sorted(BACKBONES)}")
    return BACKBONES[cfg.backbone]


def spec(cfg):
    """The backbone's parameter tree as Init leaves."""
    return fns(cfg)[0](cfg)


def apply(p, x, cfg):
    """(N, H, 2W, 3) normalised pixels -> (N, h, w, C) features in cfg.adt."""
    return fns(cfg)[1](p, x, cfg)


def flops(cfg) -> int:
    """Forward multiply-add FLOPs (2 per MAC) of the backbone for ONE stereo pair."""
    return fns(cfg)[2](cfg)


def feature_shape(cfg) -> tuple:
    """(h, w, C) of the feature grid for one stereo pair (shape work at init time)."""
    x = jax.ShapeDtypeStruct((1, *cfg.pair_hw, 3), jnp.float32)
    return jax.eval_shape(lambda p, x: apply(p, x, cfg), shapes(spec(cfg)), x).shape[1:]

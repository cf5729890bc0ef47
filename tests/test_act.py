"""The ACT model: shapes per variant, keys, z = 0 inference, padding masks, bf16, FLOP estimate."""

import dataclasses
import math

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ptejax.nn import backbone, layers
from ptejax.policies import act

S = 5
APPLY = jax.jit(act.apply, static_argnums=1, static_argnames="train")  # one compile per signature


def example(cfg, seed=0):
    """One random normalised observation and action chunk for cfg."""
    rng = np.random.default_rng(seed)
    h, w2 = cfg.pair_hw
    obs = {"pose": rng.normal(size=(2, 26)).astype(np.float32),
           "state": rng.normal(size=(2, S)).astype(np.float32),
           "images": rng.integers(0, 256, (2, 3, h, w2, 3), dtype=np.uint8)}
    actions = rng.normal(size=(cfg.chunk, 26)).astype(np.float32)
    return obs, actions


@pytest.fixture(scope="module")
def tiny():
    cfg = act.preset("tiny", state_dim=S)
    return cfg, act.init(jax.random.PRNGKey(0), cfg)


@pytest.mark.slow
@pytest.mark.parametrize("over", [dict(), dict(use_images=False), dict(backbone="resnet18"),
                                  dict(use_state=False)])
def test_shapes_and_finiteness(over):
    cfg = act.preset("tiny", state_dim=S, **over)
    params = act.init(jax.random.PRNGKey(0), cfg)
    assert ("backbone" in params) == cfg.use_images and ("state_proj" in params) == cfg.use_state
    obs, actions = example(cfg)
    pred, mu, logvar = APPLY(params, cfg, obs, actions, np.zeros(25, bool))
    assert pred.shape == (25, 26) and mu.shape == logvar.shape == (cfg.latent,)
    assert np.isfinite(pred).all()


def test_train_needs_a_key(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    with pytest.raises(ValueError, match="needs a PRNG key"):
        act.apply(params, cfg, obs, actions, train=True)


def test_inference_uses_z_zero(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    pred, mu, logvar = APPLY(params, cfg, obs)
    assert not mu.any() and not logvar.any()
    # Feeding actions whose CVAE encoding is exactly mu = 0 must give the same chunk: make the
    # CVAE output layer zero so mu = 0 for any input.
    zeroed = {**params, "cvae": {**params["cvae"], "out": jax.tree.map(jnp.zeros_like, params["cvae"]["out"])}}
    pred_z0, mu0, _ = APPLY(zeroed, cfg, obs, actions, np.zeros(25, bool))
    assert not mu0.any()
    np.testing.assert_allclose(pred, pred_z0, rtol=1e-5, atol=1e-6)


def test_padded_actions_do_not_matter(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    pad = np.arange(cfg.chunk) >= 10
    _, mu1, lv1 = APPLY(params, cfg, obs, actions, pad)
    junk = actions.copy()
    junk[10:] = 1e3
    _, mu2, lv2 = APPLY(params, cfg, obs, junk, pad)
    np.testing.assert_allclose(mu1, mu2, rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(lv1, lv2, rtol=1e-5, atol=1e-6)


@pytest.mark.slow
def test_keys_drive_dropout_and_latent():
    cfg = act.preset("tiny", state_dim=S, use_images=False, dropout=0.5)
    params = act.init(jax.random.PRNGKey(0), cfg)
    obs, actions = example(cfg)
    f = jax.jit(lambda k, train: act.apply(params, cfg, obs, actions, key=k, train=train)[0],
                static_argnums=1)
    a, b, c = f(jax.random.PRNGKey(1), True), f(jax.random.PRNGKey(1), True), f(jax.random.PRNGKey(2), True)
    np.testing.assert_array_equal(a, b)
    assert not np.allclose(a, c)
    e1, e2 = f(jax.random.PRNGKey(1), False), f(jax.random.PRNGKey(2), False)
    np.testing.assert_array_equal(e1, e2)  # train=False: deterministic whatever the key


def test_infer_world_units_vmap_jit(tiny):
    cfg, params = tiny
    rng = np.random.default_rng(1)
    norm = {k: {"mean": rng.normal(size=d).astype(np.float32), "std": rng.uniform(0.5, 2, d).astype(np.float32)}
            for k, d in (("pose", 26), ("state", S), ("action", 26))}
    obs, _ = example(cfg)
    raw = {"pose": obs["pose"] * norm["pose"]["std"] + norm["pose"]["mean"],
           "state": obs["state"] * norm["state"]["std"] + norm["state"]["mean"], "images": obs["images"]}
    want = APPLY(params, cfg, obs)[0] * norm["action"]["std"] + norm["action"]["mean"]
    batch = jax.tree.map(lambda x: np.stack([x, x, x]), raw)
    batched = jax.jit(jax.vmap(act.infer, in_axes=(None, None, None, 0)), static_argnums=1)
    got = batched(params, cfg, norm, batch)
    assert got.shape == (3, 25, 26)
    np.testing.assert_allclose(got[2], want, rtol=1e-4, atol=1e-4)


def test_bf16_close_to_f32(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    ref = APPLY(params, cfg, obs, actions, np.zeros(25, bool))[0]
    cfg16 = act.preset("tiny", state_dim=S, matmul_dtype="bfloat16")
    out = APPLY(params, cfg16, obs, actions, np.zeros(25, bool))[0]
    assert out.dtype == jnp.float32
    assert float(jnp.abs(out - ref).max()) < 0.1 * float(jnp.abs(ref).max())


def test_presets_and_config_round_trip():
    sizes = {}
    for name in ("tiny", "small", "base"):
        cfg = act.preset(name)
        shapes = jax.eval_shape(lambda: act.init(jax.random.PRNGKey(0), cfg))
        sizes[name] = act.count_params(shapes)
        assert act.ACTConfig.from_dict(cfg.to_dict()) == cfg
    assert sizes["tiny"] < 1e5 and sizes["small"] * 4 <= 5e6 and sizes["base"] > 5e6
    with pytest.raises(ValueError, match="unknown preset"):
        act.preset("huge")
    with pytest.raises(ValueError, match="unknown ACTConfig field"):
        act.ACTConfig.from_dict({"d_modle": 3})


def test_flop_estimate_matches_xla(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    compiled = APPLY.lower(params, cfg, obs, actions, np.zeros(25, bool)).compile()
    cost = compiled.cost_analysis()
    cost = cost[0] if isinstance(cost, list) else cost
    ratio = cost["flops"] / act.forward_flops(cfg)
    assert 0.8 < ratio < 1.25, ratio


@pytest.mark.parametrize("hw,stride,k", [((7, 9), 1, 3), ((7, 9), 2, 3), ((8, 6), 2, 3), ((5, 5), 2, 1)])
def test_im2col_conv_matches_lax(hw, stride, k):
    rng = np.random.default_rng(1)
    x = jnp.asarray(rng.normal(size=(2, *hw, 4)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(k, k, 4, 5)), jnp.float32)
    ref = jax.lax.conv_general_dilated(x, w, (stride, stride), "SAME", dimension_numbers=("NHWC", "HWIO", "NHWC"),
                                       precision="highest")
    np.testing.assert_allclose(backbone.conv_im2col(x, w, stride), ref, rtol=1e-5, atol=1e-4)


def test_im2col_model_matches_lax(tiny):
    cfg, params = tiny
    obs, actions = example(cfg)
    ref = APPLY(params, cfg, obs, actions, np.zeros(25, bool))[0]
    out = APPLY(params, act.preset("tiny", state_dim=S, conv_impl="im2col"), obs, actions, np.zeros(25, bool))[0]
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="conv_impl='cudnn'; expected one of"):
        act.preset("tiny", conv_impl="cudnn")


def test_new_runtime_fields_keep_the_model_function(tiny):
    """Fused q/k/v (float32), and the im2col stem: the same chunk as the original runtime, to rounding."""
    cfg, params = tiny
    obs, actions = example(cfg)
    ref = APPLY(params, cfg, obs, actions, np.zeros(25, bool))[0]
    new = act.preset("tiny", state_dim=S, **act.runtime("fused", bf16=False))
    assert (new.conv_impl, new.fuse_qkv, new.act_dtype) == ("lax", True, "float32")
    for cfg_new in (new, dataclasses.replace(new, conv_impl="mixed")):
        np.testing.assert_allclose(APPLY(params, cfg_new, obs, actions, np.zeros(25, bool))[0], ref, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="step='fast'"):
        act.runtime("fast")


def np_attention(p, xq, xkv, h, mask=None):
    """Multi-head attention in float64 NumPy: softmax(q k^T / sqrt(dh)) v per head, then the output projection."""
    lin = lambda d, x: x.astype(np.float64) @ np.asarray(d["w"], np.float64) + np.asarray(d["b"], np.float64)
    heads = lambda y: y.reshape(y.shape[0], h, -1).transpose(1, 0, 2)  # (H, T, dh)
    q, k, v = heads(lin(p["q"], xq)), heads(lin(p["k"], xkv)), heads(lin(p["v"], xkv))
    s = q @ k.transpose(0, 2, 1) / np.sqrt(q.shape[-1])
    if mask is not None:
        s = np.where(mask[None, None, :], s, -np.inf)
    w = np.exp(s - s.max(-1, keepdims=True))
    w /= w.sum(-1, keepdims=True)
    return lin(p["o"], (w @ v).transpose(1, 0, 2).reshape(xq.shape[0], -1))


@pytest.mark.parametrize("impl", ["einsum", "xla"])
def test_attention_matches_numpy(impl):
    """Both attention forms (ours, jax.nn.dot_product_attention's XLA one) against float64 NumPy, masked too."""
    from ptejax.nn import transformer
    cfg = act.preset("tiny", attn_impl=impl)
    p = layers.materialize(jax.random.PRNGKey(0), transformer.attn_spec(cfg.d_model))
    p = {n: {"w": d["w"], "b": 0.1 * jax.random.normal(jax.random.PRNGKey(9 + i), d["b"].shape)}  # nonzero biases
         for i, (n, d) in enumerate(sorted(p.items()))}
    xq, xkv = (np.asarray(jax.random.normal(jax.random.PRNGKey(i), (t, cfg.d_model))) for i, t in ((1, 7), (2, 11)))
    mask = np.arange(11) < 8
    for kv, m in ((xkv, None), (xq, None), (xkv, mask)):
        out = transformer.attention(p, xq, kv, cfg, None if m is None else jnp.asarray(m))
        np.testing.assert_allclose(out, np_attention(p, xq, kv, cfg.n_heads, m), rtol=1e-4, atol=1e-5)
    with pytest.raises(ValueError, match="attn_impl='flash'; expected one of"):
        act.preset("tiny", attn_impl="flash")
    with pytest.raises(ValueError, match="attn_impl='cudnn' needs matmul_dtype='bfloat16'"):
        act.preset("tiny", attn_impl="cudnn")


def test_fused_attention_keeps_the_model_function(tiny):
    """The whole policy with attn_impl='xla' (the fused call's CPU form): the same chunk as the einsum form."""
    cfg, params = tiny
    obs, actions = example(cfg)
    ref = APPLY(params, cfg, obs, actions, np.zeros(25, bool))[0]
    out = APPLY(params, act.preset("tiny", state_dim=S, attn_impl="xla"), obs, actions, np.zeros(25, bool))[0]
    np.testing.assert_allclose(out, ref, rtol=1e-4, atol=1e-4)


def np_group_norm(x, groups, eps=1e-5):
    """GroupNorm in float64 NumPy (unit scale, zero bias)."""
    n, h, w, c = x.shape
    g = x.astype(np.float64).reshape(n, h, w, groups, c // groups)
    mean, var = g.mean((1, 2, 4), keepdims=True), g.var((1, 2, 4), keepdims=True)
    return ((g - mean) / np.sqrt(var + eps)).reshape(x.shape)


def test_group_norm_one_and_two_pass_match_numpy():
    rng = np.random.default_rng(0)
    x = (3.0 + rng.normal(size=(2, 5, 6, 8))).astype(np.float32)  # a mean off zero tests the one-pass variance
    p = {"scale": jnp.ones(8), "bias": jnp.zeros(8)}
    want = np_group_norm(x, 4)
    np.testing.assert_allclose(layers.group_norm(p, jnp.asarray(x), 4), want, rtol=1e-4, atol=1e-4)
    half = layers.group_norm(p, jnp.asarray(x, jnp.bfloat16), 4)  # one pass over bf16, statistics in float32
    assert half.dtype == jnp.bfloat16
    np.testing.assert_allclose(np.asarray(half, np.float32), np_group_norm(np.asarray(jnp.asarray(x, jnp.bfloat16),
                               np.float32), 4), atol=0.03)


def jaxpr_conv_flops(cfg) -> int:
    """Conv FLOPs counted from the traced backbone program (an independent check of the layout walk)."""
    x = jax.ShapeDtypeStruct((1, *cfg.pair_hw, 3), jnp.float32)
    jaxpr = jax.make_jaxpr(lambda p, x: backbone.apply(p, x, cfg))(layers.shapes(backbone.spec(cfg)), x)
    total = 0
    for eqn in jaxpr.eqns:
        if eqn.primitive.name == "conv_general_dilated":
            kh, kw, c_in, _ = eqn.invars[1].aval.shape
            total += 2 * math.prod(eqn.outvars[0].aval.shape) * kh * kw * c_in
    return total


@pytest.mark.parametrize("name,bb", [("tiny", "cnn"), ("base", "cnn"), ("tiny", "resnet18"), ("base", "resnet18")])
def test_backbone_flops_match_the_traced_convolutions(name, bb):
    cfg = act.preset(name, backbone=bb)
    assert backbone.flops(cfg) == jaxpr_conv_flops(cfg) > 0
    (h, w), s = cfg.pair_hw, 2 ** len(cfg.cnn_channels) if bb == "cnn" else 32  # one stride 2 a stage; /32
    assert backbone.feature_shape(cfg) == (-(-h // s), -(-w // s),
                                           cfg.cnn_channels[-1] if bb == "cnn" else 8 * cfg.resnet_width)


def test_state_dim_default_is_the_single_task_state():
    from ptejax.sim import env
    assert act.ACTConfig().state_dim == env.EnvConfig(task="single").state_dim == 8


@pytest.mark.slow
def test_scanned_layers_equal_unrolled_layers():
    """scan_layers: the same chunk and gradients (with dropout keys) as the unrolled stacks."""
    cfg = act.preset("tiny", state_dim=S, use_images=False, n_enc=3, n_dec=2, n_cvae=2, dropout=0.3)
    params = act.init(jax.random.PRNGKey(0), cfg)
    obs, actions = example(cfg)
    key = jax.random.PRNGKey(4)

    def run(c):
        loss = lambda p: jnp.abs(act.apply(p, c, obs, actions, key=key, train=True)[0]).mean()
        return act.apply(params, c, obs)[0], jax.grad(loss)(params)

    (unrolled, g1), (scanned, g2) = jax.jit(lambda: (run(cfg), run(dataclasses.replace(cfg, scan_layers=True))))()
    np.testing.assert_allclose(scanned, unrolled, rtol=1e-5, atol=1e-5)
    for x, y in zip(jax.tree.leaves(g1), jax.tree.leaves(g2)):
        np.testing.assert_allclose(y, x, rtol=1e-4, atol=1e-6)


@pytest.mark.parametrize("bb", ["cnn", "resnet18"])
def test_backbone_gradients_under_jit(bb):
    """Both backbones differentiate inside jit (a reduce_window init the tracer cannot see fails there)."""
    cfg = act.preset("tiny", backbone=bb)
    p = layers.materialize(jax.random.PRNGKey(0), backbone.spec(cfg))
    x = jax.random.uniform(jax.random.PRNGKey(1), (2, *cfg.pair_hw, 3))
    g = jax.jit(jax.grad(lambda p: jnp.square(backbone.apply(p, x, cfg)).mean()))(p)
    leaves = jax.tree.leaves(g)
    assert all(np.isfinite(l).all() for l in leaves) and any(np.abs(l).max() > 0 for l in leaves)


def test_block_tokens_project_each_block_and_the_rest():
    """state_block_features: token b of step t is block b's features through the shared projection; the flags
    get their own; the model reads every block; a block size that does not fit is refused."""
    cfg = act.preset("tiny", use_images=False, state_dim=26, state_block_features=6)
    assert cfg.state_tokens == 5 and act.n_tokens(cfg) == (1 + 2 * (1 + 5), 0)
    p = act.init(jax.random.PRNGKey(0), cfg)
    state = np.random.default_rng(0).normal(size=(2, 26)).astype(np.float32)
    tok = np.asarray(act.state_tokens(p, cfg, jnp.asarray(state))).reshape(2, 5, -1)
    w, b = np.asarray(p["state_proj"]["w"]), np.asarray(p["state_proj"]["b"])
    wr, br = np.asarray(p["state_rest_proj"]["w"]), np.asarray(p["state_rest_proj"]["b"])
    for t in range(2):
        for blk in range(4):
            np.testing.assert_allclose(tok[t, blk], state[t, 6 * blk:6 * blk + 6] @ w + b, rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(tok[t, 4], state[t, 24:] @ wr + br, rtol=1e-5, atol=1e-5)
    obs = {"pose": np.zeros((2, 26), np.float32), "state": state}
    y = APPLY(p, cfg, obs)[0]
    for i in (0, 18, 25):  # block 0's x, block 3's x, the lights flag
        moved = APPLY(p, cfg, {**obs, "state": state + np.eye(26, dtype=np.float32)[i]})[0]
        assert float(jnp.abs(moved - y).max()) > 1e-3, i
    assert act.ACTConfig.from_dict({k: v for k, v in cfg.to_dict().items() if k != "state_block_features"}) \
        == dataclasses.replace(cfg, state_block_features=0)  # policies saved before the field load as one token
    with pytest.raises(ValueError, match="state_block_features=8"):
        act.preset("tiny", state_dim=8, state_block_features=8)


def test_fused_attention_is_a_gpu_default_and_loads_on_the_cpu(tiny, tmp_path):
    """The new bf16 step fuses attention on a GPU; a policy trained so loads here with XLA's form of it."""
    from ptejax.util import checkpoint
    from ptejax.policies import saved
    assert act.runtime("fused", True, fused_attention=True)["attn_impl"] == "cudnn"
    assert act.runtime("fused", False, fused_attention=True)["attn_impl"] == "einsum"  # cuDNN's kernel is 16-bit
    assert act.runtime("fused", True)["attn_impl"] == act.runtime("reference", True).get("attn_impl", "einsum") == "einsum"
    _, params = tiny
    gpu = act.preset("tiny", state_dim=S, **act.runtime("fused", True, fused_attention=True))
    norm = {k: {"mean": np.zeros(n, np.float32), "std": np.ones(n, np.float32)}
            for k, n in (("pose", 26), ("state", S), ("action", 26))}
    checkpoint.save(tmp_path / "p.npz", {"params": params}, {"config": {"model": gpu.to_dict()}, "norm": norm})
    p2, cfg, _ = saved.load(tmp_path / "p.npz")
    assert cfg == dataclasses.replace(gpu, attn_impl="xla")
    obs, _ = example(cfg)
    ref = APPLY(params, dataclasses.replace(gpu, attn_impl="einsum"), obs)[0]
    np.testing.assert_allclose(APPLY(p2, cfg, obs)[0], ref, rtol=0.05, atol=0.05)  # bf16 both


def test_env_images_are_what_the_policy_reads():
    from ptejax.sim import env
    from ptejax.closedloop import rollout
    assert act.preset("small").env_images == {"image_hw": (48, 64), "image_supersample": 1}
    assert act.preset("tiny", use_images=False, image_supersample=2).env_images == {"image_hw": None,
                                                                                     "image_supersample": 1}
    seeing = act.preset("small", image_supersample=2)
    rollout.check_env(env.EnvConfig(**seeing.env_images), seeing)
    with pytest.raises(ValueError, match=r"the env renders \{'image_hw': \(48, 64\), 'image_supersample': 1\}, "
                                         r"but the policy reads \{'image_hw': \(48, 64\), 'image_supersample': 2\}"):
        rollout.check_env(env.EnvConfig(image_hw=(48, 64)), seeing)
    rollout.check_env(env.EnvConfig(image_hw=(48, 64)), act.preset("tiny", use_images=False))  # reads none
    with pytest.raises(ValueError, match=r"image_supersample=0: allowed an int in \[1, 8\]"):
        env.EnvConfig(image_hw=(48, 64), image_supersample=0)

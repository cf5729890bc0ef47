"""Pre-LayerNorm transformer blocks for ONE sequence (vmap batches): attention, FFN, encoder and decoder stacks.

Matmuls follow the config's runtime fields (ptejax/nn/layers.py); the residual stream, LayerNorm and
softmax stay float32. With `fuse_qkv` the q, k, v projections of self-attention run as one (D, 3D)
matmul (k, v of cross-attention as one (D, 2D)) on weights concatenated at run time: the same
parameters and function, fewer and larger GEMMs. With `attn_impl` "xla" or "cudnn" unmasked attention
is jax.nn.dot_product_attention (cuDNN's flash attention on a GPU); the masked CVAE encoder (27 tokens)
keeps the einsum form, whose masking every backend supports. With `scan_layers` a stack runs as one lax.scan over
its layers' params, stacked at run time: a smaller program to compile.
"""

import math

import jax
import jax.numpy as jnp

from ptejax.nn.layers import concat_dense, dense, dense_spec, dropout, layer_norm, norm_spec, split


def attn_spec(d):
    """Multi-head attention projections."""
    return {name: dense_spec(d, d) for name in ("q", "k", "v", "o")}


def project(p, x_q, x_kv, cfg):
    """q (Tq, D), k and v (Tk, D); with cfg.fuse_qkv one matmul per input instead of one per projection."""
    if not cfg.fuse_qkv:
        return dense(p["q"], x_q, cfg), dense(p["k"], x_kv, cfg), dense(p["v"], x_kv, cfg)
    if x_kv is x_q:  # self-attention: q, k, v from one (D, 3D) matmul
        return tuple(jnp.split(dense(concat_dense([p["q"], p["k"], p["v"]]), x_q, cfg), 3, axis=-1))
    k, v = jnp.split(dense(concat_dense([p["k"], p["v"]]), x_kv, cfg), 2, axis=-1)
    return dense(p["q"], x_q, cfg), k, v


@jax.named_scope("attention")
def attention(p, x_q, x_kv, cfg, kv_mask=None, kv_len=None):
    """Multi-head attention of (Tq, D) queries over (Tk, D) keys; kv_mask (Tk,) True = attend; kv_len: only the
    first kv_len keys are real (the fused form's padding, see pad8)."""
    h = cfg.n_heads
    q, k, v = project(p, x_q, x_kv, cfg)
    q, k, v = (y.reshape(y.shape[0], h, -1) for y in (q, k, v))  # (T, H, Dh)
    if fused(cfg, kv_mask):  # the (H, Tq, Tk) scores never reach memory
        # cuDNN's kernel refuses odd lengths (the encoder's 149 tokens): pad to a multiple of 8, and the
        # padded keys are masked by their count (key_value_seq_lengths), so the result is unchanged
        tq, tk = q.shape[0], k.shape[0] if kv_len is None else kv_len
        pad = lambda y: pad8(y)[None].astype(cfg.mdt)  # (1, T8, H, Dh)
        out = jax.nn.dot_product_attention(pad(q), pad(k), pad(v), key_value_seq_lengths=jnp.array([tk]),
                                           implementation=cfg.attn_impl)[0, :tq].astype(cfg.adt)
        return dense(p["o"], out.reshape(tq, -1), cfg)
    scores = jnp.einsum("qhd,khd->hqk", q.astype(cfg.mdt), k.astype(cfg.mdt),
                        preferred_element_type=cfg.adt).astype(jnp.float32) / math.sqrt(q.shape[-1])
    if kv_mask is not None:
        scores = jnp.where(kv_mask[None, None, :], scores, -1e30)
    w = jax.nn.softmax(scores, axis=-1)  # (H, Tq, Tk), float32
    out = jnp.einsum("hqk,khd->qhd", w.astype(cfg.mdt), v.astype(cfg.mdt), preferred_element_type=cfg.adt)
    return dense(p["o"], out.reshape(x_q.shape[0], -1), cfg)  # (Tq, D)


def pad8(x):
    """Zero rows appended to a multiple of 8 (none if it is one already): the fused kernel's lengths."""
    return jnp.pad(x, ((0, -x.shape[0] % 8),) + ((0, 0),) * (x.ndim - 1))


def fused(cfg, mask=None) -> bool:
    """Whether attention runs as the fused call (unmasked, attn_impl xla or cudnn)."""
    return cfg.attn_impl != "einsum" and mask is None


def mlp_spec(d, d_ff):
    """Two-layer FFN."""
    return {"fc": dense_spec(d, d_ff), "proj": dense_spec(d_ff, d)}


@jax.named_scope("mlp")
def mlp(p, x, cfg, key, train):
    """GELU FFN with dropout on the hidden layer."""
    h = dropout(key, jax.nn.gelu(dense(p["fc"], x, cfg)), cfg.dropout, train)
    return dense(p["proj"], h, cfg)


def enc_layer_spec(cfg):
    """Pre-LN self-attention block."""
    d = cfg.d_model
    return {"ln1": norm_spec(d), "attn": attn_spec(d), "ln2": norm_spec(d), "mlp": mlp_spec(d, cfg.d_ff)}


def enc_layer(p, x, cfg, key, train, mask=None, kv_len=None):
    """x + attn(ln(x)); x + mlp(ln(x)) on (T, D) tokens (of which the first kv_len are real, if given)."""
    k1, k2, k3 = split(key, 3)
    h = layer_norm(p["ln1"], x)
    x = x + dropout(k1, attention(p["attn"], h, h, cfg, mask, kv_len), cfg.dropout, train)
    h = layer_norm(p["ln2"], x)
    return x + dropout(k2, mlp(p["mlp"], h, cfg, k3, train), cfg.dropout, train)


def dec_layer_spec(cfg):
    """Pre-LN decoder block: self-attention, cross-attention, FFN."""
    d = cfg.d_model
    return {"ln1": norm_spec(d), "self": attn_spec(d), "ln2": norm_spec(d),
            "cross": attn_spec(d), "ln3": norm_spec(d), "mlp": mlp_spec(d, cfg.d_ff)}


def dec_layer(p, x, memory, cfg, key, train, mem_len=None):
    """One decoder block on (k, D) queries attending to (T, D) memory (its first mem_len rows real, if given)."""
    k1, k2, k3, k4 = split(key, 4)
    h = layer_norm(p["ln1"], x)
    x = x + dropout(k1, attention(p["self"], h, h, cfg), cfg.dropout, train)
    h = layer_norm(p["ln2"], x)
    x = x + dropout(k2, attention(p["cross"], h, memory, cfg, kv_len=mem_len), cfg.dropout, train)
    h = layer_norm(p["ln3"], x)
    return x + dropout(k3, mlp(p["mlp"], h, cfg, k4, train), cfg.dropout, train)


def stack_spec(cfg, n, layer_spec):
    """n layers and a final LayerNorm."""
    return {"layers": [layer_spec(cfg) for _ in range(n)], "ln": norm_spec(cfg.d_model)}


def run_stack(layer_fn, layers, x, key, cfg):
    """x through layer_fn(params, x, key) for each layer in order: unrolled, or with cfg.scan_layers as ONE
    lax.scan over the stacked layer params (the same function; XLA compiles one layer instead of n)."""
    keys = split(key, len(layers))
    if not cfg.scan_layers or len(layers) < 2:
        for lp, k in zip(layers, keys):
            x = layer_fn(lp, x, k)
        return x
    stacked = jax.tree.map(lambda *leaves: jnp.stack(leaves), *layers)  # (n, ...) per leaf
    body = lambda x, pk: (layer_fn(pk[0], x, pk[1]), None)
    return jax.lax.scan(body, x, (stacked, None if key is None else jnp.stack(keys)))[0]


@jax.named_scope("encoder")
def encoder(p, x, cfg, key, train, mask=None):
    """Run a stack of encoder layers, then the final LayerNorm. The fused form pads the tokens once, here, not
    in every layer (the padded rows are never attended to and are cut off at the end)."""
    t, x = x.shape[0], pad8(x) if fused(cfg, mask) else x
    x = run_stack(lambda lp, x, k: enc_layer(lp, x, cfg, k, train, mask, t), p["layers"], x, key, cfg)
    return layer_norm(p["ln"], x)[:t]


@jax.named_scope("decoder")
def decoder(p, x, memory, cfg, key, train):
    """Run a stack of decoder layers, then the final LayerNorm (the fused form pads the memory once, here)."""
    t, memory = memory.shape[0], pad8(memory) if fused(cfg) else memory
    x = run_stack(lambda lp, x, k: dec_layer(lp, x, memory, cfg, k, train, t), p["layers"], x, key, cfg)
    return layer_norm(p["ln"], x)


def transformer_flops(cfg, t, n_layers, t_kv=None) -> int:
    """Forward FLOPs of n_layers blocks on t tokens (cross-attending t_kv memory tokens if given)."""
    d, f = cfg.d_model, cfg.d_ff
    per = 2 * t * (4 * d * d + 2 * d * f) + 4 * t * t * d  # self-attn projections, FFN, QK^T, AV
    if t_kv is not None:
        per += 2 * t * 2 * d * d + 2 * t_kv * 2 * d * d + 4 * t * t_kv * d  # q,o; k,v; QK^T, AV
    return n_layers * per

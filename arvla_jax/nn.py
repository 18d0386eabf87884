"""Small neural-network pieces as `*_init(key, ...) -> params` / `apply`-style pure functions.

Parameters are plain dicts of `jax.Array`s (lists for stacks of layers), float32. Shapes:
linear `w [in, out]`, conv kernels HWIO `[kh, kw, in, out]`, activations channels-last.

Transformer layers are post-LN, as in Vaswani et al. and the ARVLAT paper (eq. 2,
`LN(z + Attn + FFN(...))`): `x = LN(x + Attn(x)); x = LN(x + FFN(x))`. Chosen because the
policy applies one tied encoder several times: with post-LN every application returns
layer-normalised features, so each pass sees inputs on the scale the weights were trained on
and the early-exit cosine compares like with like; a pre-LN residual stream would grow with
every extra pass. Depth here is small (L * n_rec of about 8), where post-LN trains well with
learning-rate warm-up. The first LN (after attention) is kept, as in the standard layer; the
paper's eq. 2 writes only the outer one.
"""

from __future__ import annotations

import math
from typing import Callable, Sequence

import jax
import jax.numpy as jnp

from envs.errors import ArvlaError

Params = dict
Activation = Callable[[jax.Array], jax.Array]

# std of a unit normal truncated to [-2, 2]; dividing by it restores the requested std
_TRUNC_STD = 0.87962566103423978


# ---------------------------------------------------------------------------------------------
# initialisers


def truncated_normal(key: jax.Array, shape: Sequence[int], std: float) -> jax.Array:
    """Normal(0, std^2) truncated at two standard deviations (rescaled so its std is `std`)."""
    unit = jax.random.truncated_normal(key, -2.0, 2.0, tuple(shape), jnp.float32)
    return unit * (std / _TRUNC_STD)


def variance_scaling(key: jax.Array, shape: Sequence[int], fan_in: int, scale: float = 1.0) -> jax.Array:
    """Truncated normal with variance `scale / fan_in`: lecun (scale 1) or He (scale 2, for ReLU)."""
    return truncated_normal(key, shape, math.sqrt(scale / fan_in))


def lecun_normal(key: jax.Array, shape: Sequence[int], fan_in: int) -> jax.Array:
    return variance_scaling(key, shape, fan_in, 1.0)


def he_normal(key: jax.Array, shape: Sequence[int], fan_in: int) -> jax.Array:
    return variance_scaling(key, shape, fan_in, 2.0)


# ---------------------------------------------------------------------------------------------
# layers


def linear_init(key: jax.Array, in_dim: int, out_dim: int, *, bias: bool = True, scale: float = 1.0) -> Params:
    """`w [in, out]` lecun-normal (times `scale` in variance), `b [out]` zeros."""
    params = {"w": variance_scaling(key, (in_dim, out_dim), in_dim, scale)}
    if bias:
        params["b"] = jnp.zeros((out_dim,), jnp.float32)
    return params


def linear(params: Params, x: jax.Array) -> jax.Array:
    """`x [..., in] -> [..., out]`."""
    y = x @ params["w"]
    return y + params["b"] if "b" in params else y


def layer_norm_init(dim: int) -> Params:
    return {"scale": jnp.ones((dim,), jnp.float32), "bias": jnp.zeros((dim,), jnp.float32)}


def layer_norm(params: Params, x: jax.Array, eps: float = 1e-5) -> jax.Array:
    """Normalise over the last axis, then scale and shift: `x [..., D] -> [..., D]`."""
    mean = jnp.mean(x, axis=-1, keepdims=True)
    var = jnp.mean(jnp.square(x - mean), axis=-1, keepdims=True)
    return (x - mean) * jax.lax.rsqrt(var + eps) * params["scale"] + params["bias"]


def conv2d_init(key: jax.Array, in_ch: int, out_ch: int, kernel_size: int = 3, *, scale: float = 2.0) -> Params:
    """HWIO kernel `[k, k, in, out]`, He-normal by default (the convs here feed ReLUs), zero bias."""
    fan_in = kernel_size * kernel_size * in_ch
    return {
        "w": variance_scaling(key, (kernel_size, kernel_size, in_ch, out_ch), fan_in, scale),
        "b": jnp.zeros((out_ch,), jnp.float32),
    }


def conv2d(params: Params, x: jax.Array, *, stride: int = 1, padding: str = "SAME") -> jax.Array:
    """NHWC convolution: `x [N, H, W, in] -> [N, H', W', out]` (H' = ceil(H / stride) for SAME)."""
    y = jax.lax.conv_general_dilated(
        x,
        params["w"],
        window_strides=(stride, stride),
        padding=padding,
        dimension_numbers=("NHWC", "HWIO", "NHWC"),
    )
    return y + params["b"]


def dropout(key: jax.Array | None, x: jax.Array, rate: float) -> jax.Array:
    """Inverted dropout; the identity when `rate == 0` or `key is None` (evaluation)."""
    if key is None or rate == 0.0:
        return x
    if not 0.0 <= rate < 1.0:
        raise ArvlaError(f"dropout rate must be in [0, 1), got {rate}")
    keep = jax.random.bernoulli(key, 1.0 - rate, x.shape)
    return jnp.where(keep, x / (1.0 - rate), 0.0)


def _split_or_none(key: jax.Array | None, n: int) -> list:
    return [None] * n if key is None else list(jax.random.split(key, n))


def mlp_init(key: jax.Array, dims: Sequence[int]) -> Params:
    """Linear layers `dims[0] -> dims[1] -> ... -> dims[-1]`."""
    if len(dims) < 2:
        raise ArvlaError(f"mlp needs at least an input and an output size, got dims={tuple(dims)}")
    keys = jax.random.split(key, len(dims) - 1)
    return {"layers": [linear_init(k, d_in, d_out) for k, d_in, d_out in zip(keys, dims[:-1], dims[1:])]}


def mlp(
    params: Params,
    x: jax.Array,
    *,
    activation: Activation = jax.nn.gelu,
    final_activation: Activation | None = None,
    dropout_rate: float = 0.0,
    key: jax.Array | None = None,
) -> jax.Array:
    """`activation` between layers (dropout after it), `final_activation` (if any) after the last."""
    layers = params["layers"]
    keys = _split_or_none(key, len(layers))
    for i, layer in enumerate(layers):
        x = linear(layer, x)
        if i < len(layers) - 1:
            x = dropout(keys[i], activation(x), dropout_rate)
    return final_activation(x) if final_activation is not None else x


# ---------------------------------------------------------------------------------------------
# attention and transformer


def self_attention_init(key: jax.Array, d_model: int) -> Params:
    """Query, key, value and output projections, each `[d_model, d_model]`."""
    k_q, k_k, k_v, k_o = jax.random.split(key, 4)
    return {
        "query": linear_init(k_q, d_model, d_model),
        "key": linear_init(k_k, d_model, d_model),
        "value": linear_init(k_v, d_model, d_model),
        "out": linear_init(k_o, d_model, d_model),
    }


def self_attention(
    params: Params,
    x: jax.Array,
    n_heads: int,
    *,
    mask: jax.Array | None = None,
    dropout_rate: float = 0.0,
    key: jax.Array | None = None,
) -> jax.Array:
    """Multi-head scaled dot-product self-attention: `x [B, T, D] -> [B, T, D]`.

    `mask`: bool, broadcastable to `[B, H, T, T]`, True where a query may attend to a key.
    """
    batch, length, d_model = x.shape
    if d_model % n_heads:
        raise ArvlaError(f"d_model {d_model} is not divisible by n_heads {n_heads}")
    d_head = d_model // n_heads

    def heads(t):  # [B, T, D] -> [B, H, T, Dh]
        return t.reshape(batch, length, n_heads, d_head).transpose(0, 2, 1, 3)

    q = heads(linear(params["query"], x))  # [B, H, T, Dh]
    k = heads(linear(params["key"], x))  # [B, H, T, Dh]
    v = heads(linear(params["value"], x))  # [B, H, T, Dh]
    logits = jnp.einsum("bhqd,bhkd->bhqk", q, k) / math.sqrt(d_head)  # [B, H, T, T]
    if mask is not None:
        logits = jnp.where(mask, logits, jnp.finfo(logits.dtype).min)
    weights = dropout(key, jax.nn.softmax(logits, axis=-1), dropout_rate)  # [B, H, T, T]
    mixed = jnp.einsum("bhqk,bhkd->bhqd", weights, v)  # [B, H, T, Dh]
    return linear(params["out"], mixed.transpose(0, 2, 1, 3).reshape(batch, length, d_model))


def encoder_layer_init(key: jax.Array, d_model: int, ff_mult: int = 4) -> Params:
    k_attn, k_ff = jax.random.split(key)
    return {
        "attn": self_attention_init(k_attn, d_model),
        "attn_norm": layer_norm_init(d_model),
        "ff": mlp_init(k_ff, (d_model, ff_mult * d_model, d_model)),
        "ff_norm": layer_norm_init(d_model),
    }


def encoder_layer(
    params: Params,
    x: jax.Array,
    n_heads: int,
    *,
    mask: jax.Array | None = None,
    dropout_rate: float = 0.0,
    key: jax.Array | None = None,
) -> jax.Array:
    """Post-LN transformer encoder layer with a GELU feed-forward: `x [B, T, D] -> [B, T, D]`."""
    k_attn_w, k_attn_out, k_ff_in, k_ff_out = _split_or_none(key, 4)
    attended = self_attention(params["attn"], x, n_heads, mask=mask, dropout_rate=dropout_rate, key=k_attn_w)
    x = layer_norm(params["attn_norm"], x + dropout(k_attn_out, attended, dropout_rate))  # [B, T, D]
    fed = mlp(params["ff"], x, activation=jax.nn.gelu, dropout_rate=dropout_rate, key=k_ff_in)
    return layer_norm(params["ff_norm"], x + dropout(k_ff_out, fed, dropout_rate))  # [B, T, D]


def transformer_encoder_init(key: jax.Array, d_model: int, n_layers: int, ff_mult: int = 4) -> Params:
    return {"layers": [encoder_layer_init(k, d_model, ff_mult) for k in jax.random.split(key, n_layers)]}


def transformer_encoder(
    params: Params,
    x: jax.Array,
    n_heads: int,
    *,
    mask: jax.Array | None = None,
    dropout_rate: float = 0.0,
    key: jax.Array | None = None,
) -> jax.Array:
    """A stack of `encoder_layer`s (separate weights per layer): `x [B, T, D] -> [B, T, D]`."""
    layers = params["layers"]
    for layer, k in zip(layers, _split_or_none(key, len(layers))):
        x = encoder_layer(layer, x, n_heads, mask=mask, dropout_rate=dropout_rate, key=k)
    return x


def sinusoidal_position_encoding(length: int, dim: int, max_wavelength: float = 10_000.0) -> jax.Array:
    """`[length, dim]`: sin on even channels, cos on odd, wavelengths geometric up to `max_wavelength`."""
    position = jnp.arange(length, dtype=jnp.float32)[:, None]  # [T, 1]
    pair = jnp.arange(0, dim, 2, dtype=jnp.float32)  # [ceil(D/2)]
    angle = position / max_wavelength ** (pair / dim)  # [T, ceil(D/2)]
    encoding = jnp.zeros((length, dim), jnp.float32)
    encoding = encoding.at[:, 0::2].set(jnp.sin(angle))
    return encoding.at[:, 1::2].set(jnp.cos(angle[:, : dim // 2]))

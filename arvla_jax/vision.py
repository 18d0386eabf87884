"""Vision backbones of the ARVLAT policy (arvla_jax/policy.py): per-camera image encoders.

A backbone is an `(init, encode)` pair over the policy config `cfg` (an `ARVLATConfig`: it reads
n_cameras, conv_channels, vision_pool and vision_dim) and its own parameter subtree, which the
policy keeps under `params["vision"]`. `VISION_BACKBONES` is the registry `cfg.vision_backbone`
names; another encoder (e.g. a CLIP-ViT loaded from local weights) plugs in by adding an entry.
"""

from __future__ import annotations

from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from arvla_jax import nn


class VisionBackbone(NamedTuple):
    """`init(key, cfg) -> params`; `encode(params, cfg, images uint8 [B, K, C, H, W, 3]) -> [B, K, C*Dv]`."""

    init: Callable[[jax.Array, Any], dict]
    encode: Callable[[dict, Any, jax.Array], jax.Array]


def _avg_pool(features: jax.Array) -> jax.Array:
    return jnp.mean(features, axis=(1, 2))  # [N, h, w, ch] -> [N, ch]


def _spatial_softmax(features: jax.Array) -> jax.Array:
    # keeps *where* each channel fires, which an average pool throws away
    n, h, w, ch = features.shape
    weights = jax.nn.softmax(features.reshape(n, h * w, ch), axis=1)  # [N, h*w, ch]
    ys, xs = jnp.meshgrid(jnp.linspace(-1, 1, h), jnp.linspace(-1, 1, w), indexing="ij")
    grid = jnp.stack([xs.reshape(-1), ys.reshape(-1)], axis=-1)  # [h*w, 2]
    return jnp.einsum("npc,pk->nck", weights, grid).reshape(n, 2 * ch)  # [N, 2*ch]


POOLS = {"avg": _avg_pool, "spatial_softmax": _spatial_softmax}


def pooled_width(cfg) -> int:
    """Feature size per camera after the pool, before the projection to vision_dim."""
    return cfg.conv_channels[-1] * (2 if cfg.vision_pool == "spatial_softmax" else 1)


def conv_init(key: jax.Array, cfg) -> dict:
    """One conv tower per camera, separate weights: `{"cameras": [tower] * C}`."""
    towers = []
    for cam_key in jax.random.split(key, cfg.n_cameras):
        layer_keys = jax.random.split(cam_key, len(cfg.conv_channels) + 1)
        in_chs = (3,) + cfg.conv_channels[:-1]
        convs = [nn.conv2d_init(k, c_in, c_out, 3) for k, c_in, c_out in zip(layer_keys, in_chs, cfg.conv_channels)]
        towers.append({"convs": convs, "proj": nn.linear_init(layer_keys[-1], pooled_width(cfg), cfg.vision_dim)})
    return {"cameras": towers}


def conv_encode(params: dict, cfg, images: jax.Array) -> jax.Array:
    """uint8 images [B, K, C, H, W, 3] -> float32 features [B, K, C * vision_dim], one tower per camera."""
    batch, frames, n_cams, height, width, _ = images.shape
    pool = POOLS[cfg.vision_pool]
    per_camera = []
    for cam, tower in enumerate(params["cameras"]):  # C is small and static
        x = images[:, :, cam].reshape(batch * frames, height, width, 3).astype(jnp.float32) / 255.0
        for conv in tower["convs"]:
            x = jax.nn.relu(nn.conv2d(conv, x, stride=2))  # [B*K, h/2, w/2, ch]
        feat = nn.linear(tower["proj"], pool(x))  # [B*K, Dv]
        per_camera.append(feat.reshape(batch, frames, cfg.vision_dim))
    return jnp.concatenate(per_camera, axis=-1)  # [B, K, C*Dv]


VISION_BACKBONES: dict[str, VisionBackbone] = {"conv": VisionBackbone(conv_init, conv_encode)}

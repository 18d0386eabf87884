"""Vision backbones of the ARVLAT policy (arvla_jax/policy.py): per-camera image encoders.

A backbone is an `(init, encode)` pair over the policy config `cfg` (an `ARVLATConfig`: it reads
n_cameras, conv_channels, vision_pool, vision_dim and clip_weights) and its own parameter subtree,
which the policy keeps under `params["vision"]`. `VISION_BACKBONES` is the registry
`cfg.vision_backbone` names; another encoder plugs in by adding an entry.

    "conv"      (default) one small trainable conv tower per camera, pooled, projected to vision_dim
    "clip_vit"  a FROZEN CLIP image tower (`hf_clip.py`, ViT-B/32 for OpenAI's weights) read from the
                safetensors file `cfg.clip_weights`, shared by the cameras; its projected embedding,
                L2-normalised, goes through one trainable linear map per camera to vision_dim

Frozen, for "clip_vit": the tower's weights stay in the parameter tree (`params["vision"]["frozen"]`,
so a checkpoint holds everything the policy runs on) and pass through `jax.lax.stop_gradient`, so
their gradient is exactly zero and no backward pass through the tower is built; only
`params["vision"]["cameras"]` learn. A zero gradient gives a zero Adam step, and the trainer's
AdamW leaves every leaf under a "frozen" key out of its weight decay (`optim.decay_mask`), so the
tower stays as loaded (Adam's moments for it are still allocated: about twice the tower's size in
memory and in checkpoints).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable, NamedTuple

import jax
import jax.numpy as jnp

from arvla_jax import hf_clip, nn
from envs.errors import ArvlaError, lookup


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


def clip_init(key: jax.Array, cfg) -> dict:
    """The frozen CLIP image tower from `cfg.clip_weights` and one trainable projection per camera:
    `{"frozen": {"vision": ...}, "cameras": [{"proj": linear [projection_dim, vision_dim]}] * C}`."""
    tower, clip_cfg = hf_clip.load_clip(cfg.clip_weights, hf_clip.read_config(cfg.clip_weights), text=False)
    cameras = [{"proj": nn.linear_init(k, clip_cfg.projection_dim, cfg.vision_dim)}
               for k in jax.random.split(key, cfg.n_cameras)]
    return {"frozen": tower, "cameras": cameras}


def clip_encode(params: dict, cfg, images: jax.Array) -> jax.Array:
    """uint8 images [B, K, C, H, W, 3] -> float32 features [B, K, C * vision_dim] (the tower frozen)."""
    batch, frames, n_cams, height, width, _ = images.shape
    clip_cfg = hf_clip.read_config(cfg.clip_weights)  # head counts and sizes: static, from the file's header
    tower = jax.lax.stop_gradient(params["frozen"])
    flat = images.reshape(batch * frames * n_cams, height, width, 3)
    emb = jax.lax.stop_gradient(hf_clip.encode_image(tower, clip_cfg, flat))  # [B*K*C, P]
    emb = emb / jnp.maximum(jnp.linalg.norm(emb, axis=-1, keepdims=True), 1e-12)
    emb = emb.reshape(batch, frames, n_cams, -1)  # [B, K, C, P]
    per_camera = [nn.linear(cam["proj"], emb[:, :, i]) for i, cam in enumerate(params["cameras"])]
    return jnp.concatenate(per_camera, axis=-1)  # [B, K, C*Dv]


VISION_BACKBONES: dict[str, VisionBackbone] = {"conv": VisionBackbone(conv_init, conv_encode),
                                               "clip_vit": VisionBackbone(clip_init, clip_encode)}


def check_backbone(cfg) -> None:
    """Raise ArvlaError unless `cfg.vision_backbone` is registered and has what it reads."""
    lookup(VISION_BACKBONES, cfg.vision_backbone, "vision backbone")
    if cfg.vision_backbone != "clip_vit":
        return
    if not cfg.clip_weights:
        raise ArvlaError("vision_backbone='clip_vit' needs clip_weights: the path of a CLIP safetensors file "
                         "in the Hugging Face CLIPModel naming (e.g. openai/clip-vit-base-patch32's); got None")
    if not Path(cfg.clip_weights).is_file():
        raise ArvlaError(f"clip_weights={cfg.clip_weights!r}: no such file (vision_backbone='clip_vit' reads "
                         f"its frozen image tower from it)")

"""The ARVLAT policy's inputs (arvla_jax/policy.py): their shape checks, and `EncodedFrames`.

The checks run in Python at trace time, so a wrong shape raises ArvlaError naming the shape the
config expects rather than an XLA error deep in the network.

`EncodedFrames` stands in for the images when their vision features were computed ahead: the
vision backbones encode each image on its own, so a frame's features do not change while it
moves through the K-frame window, and an agent that keeps them (arvla_jax/agents.py) encodes
one new frame per step instead of all K.
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.errors import ArvlaError


class EncodedFrames(NamedTuple):
    """The window's vision features, float32 `[B, K, C * vision_dim]` (`policy.encode_images` of
    the images), passed to `policy.apply` / `apply_chunk` / `apply_with_depth` in place of them."""
    features: jax.Array


def shape_str(x) -> str:
    return f"shape {tuple(np.shape(x))} dtype {getattr(x, 'dtype', type(x).__name__)}"


def _check_images(cfg, images) -> int:
    k, c, s = cfg.n_frames, cfg.n_cameras, cfg.image_size
    if isinstance(images, EncodedFrames):
        shape, width = np.shape(images.features), c * cfg.vision_dim
        if len(shape) != 3 or tuple(shape[1:]) != (k, width):
            raise ArvlaError(f"EncodedFrames.features must be float32 [B, K={k}, C*vision_dim={width}]; "
                             f"got {shape_str(images.features)}")
        return shape[0]
    img_shape = np.shape(images)
    if len(img_shape) != 6 or tuple(img_shape[1:]) != (k, c, s, s, 3):
        raise ArvlaError(f"images must be uint8 [B, K={k}, C={c}, H={s}, W={s}, 3]; got {shape_str(images)}")
    if getattr(images, "dtype", None) != jnp.uint8:
        raise ArvlaError(f"images must be uint8 (0..255) [B, {k}, {c}, {s}, {s}, 3]; got {shape_str(images)}")
    return img_shape[0]


def check_inputs(cfg, images, proprio, lang_emb, target_actions=None) -> int:
    """Raise ArvlaError unless the inputs have the shapes `cfg` (an `ARVLATConfig`) expects;
    returns the batch size. `images` may be `EncodedFrames`."""
    batch = _check_images(cfg, images)
    if tuple(np.shape(proprio)) != (batch, cfg.n_frames, cfg.proprio_dim):
        raise ArvlaError(
            f"proprio must be float32 [B={batch}, K={cfg.n_frames}, P={cfg.proprio_dim}]; got {shape_str(proprio)}"
        )
    if tuple(np.shape(lang_emb)) != (batch, cfg.lang_dim):
        raise ArvlaError(f"lang_emb must be float32 [B={batch}, Dl={cfg.lang_dim}]; got {shape_str(lang_emb)}")
    if target_actions is not None:
        check_targets(cfg, batch, target_actions)
    return batch


def check_targets(cfg, batch: int, target_actions) -> None:
    """Raise ArvlaError unless `target_actions` is `[B, H, A]` (or `[B, A]` when H is 1)."""
    horizon, shape = cfg.action_horizon, tuple(np.shape(target_actions))
    dim = cfg.action_dim
    if shape == (batch, horizon, dim) or (horizon == 1 and shape == (batch, dim)):
        return
    if horizon == 1:
        expected = f"[B={batch}, {dim}] or [B={batch}, 1, {dim}]"
    else:
        expected = f"[B={batch}, H={horizon}, {dim}]"
    raise ArvlaError(
        f"target_actions must be float32 {expected} (head={cfg.head!r}, action_horizon={horizon}); "
        f"got {shape_str(target_actions)}"
    )

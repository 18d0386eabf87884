"""A trained policy as an `envs.rollout.Agent`: the K-frame observation window is its carry.

`frame(obs) -> (images [C, H, W, 3], proprio [P])` picks what the policy sees from the env's
observation (`libero_frame` for the LIBERO env; the SO-101 studies square their 4:3 cameras).
The window starts as K copies of the first frame; every step the current frame is pushed in,
then the policy acts on the window, so the window at step t holds frames t-K+1 .. t.
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from envs.rollout import Agent

LIBERO_CAMERA_KEYS = ("agentview_rgb", "eye_in_hand_rgb")


def libero_frame(obs: dict) -> tuple[jax.Array, jax.Array]:
    """(images [2, H, W, 3] agentview then wrist, proprio [8])."""
    return jnp.stack([obs[k] for k in LIBERO_CAMERA_KEYS], 0), obs["proprio"]


def policy_agent(params, policy_cfg, stats, lang_emb: jax.Array,
                 frame: Callable[[dict], tuple[jax.Array, jax.Array]] = libero_frame) -> Agent:
    """The policy `params` (normalised actions, de-normalised with `stats`) fed `lang_emb` [Dl]."""
    n_frames = policy_cfg.n_frames

    def init(state):
        images, proprio = frame(state.obs)
        return jnp.repeat(images[None], n_frames, 0), jnp.repeat(proprio[None], n_frames, 0)

    def act(window, state, key):
        images, proprio = frame(state.obs)
        window = (jnp.concatenate([window[0][1:], images[None]], 0),
                  jnp.concatenate([window[1][1:], proprio[None]], 0))
        action_n = policy_lib.apply(params, policy_cfg, window[0][None], window[1][None], lang_emb[None])[0]
        return norm_lib.denormalize(stats, action_n), window, {}

    return Agent(init, act)

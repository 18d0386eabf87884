"""A trained policy as an `envs.rollout.Agent`: the K-frame observation window is its carry.

`frame(obs) -> (images [C, H, W, 3], proprio [P])` picks what the policy sees from the env's
observation (`libero_frame` for the LIBERO env; the SO-101 studies square their 4:3 cameras).
The window starts as K copies of the first frame; every step the current frame is pushed in,
then the policy acts on the window, so the window at step t holds frames t-K+1 .. t. It holds
each frame's vision features (`policy.encode_images`, computed as the frame enters), not its
images: the policy's actions are the same, and each step encodes one frame instead of K.

A policy with `action_horizon` H > 1 predicts a chunk of H actions and executes it as its
config says (`policy.CHUNK_EXEC`): "receding" executes the first `chunk_steps` (0: all H) of a
chunk, then predicts the next; "ensemble" predicts a chunk every step and executes, for step t,
the weighted mean of the predictions for t made at steps t-H+1 .. t, the i-th oldest weighted
exp(-m * i) (ACT's temporal ensembling, m = `ensemble_m`).
"""

from __future__ import annotations

from typing import Callable

import jax
import jax.numpy as jnp

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax import rotations
from arvla_jax.policy_inputs import EncodedFrames
from envs.rollout import Agent

LIBERO_CAMERA_KEYS = ("agentview_rgb", "eye_in_hand_rgb")


def libero_frame(obs: dict) -> tuple[jax.Array, jax.Array]:
    """(images [2, H, W, 3] agentview then wrist, proprio [8])."""
    return jnp.stack([obs[k] for k in LIBERO_CAMERA_KEYS], 0), obs["proprio"]


def policy_chunk(params, policy_cfg, stats, images: jax.Array, proprio: jax.Array, lang_emb: jax.Array) -> jax.Array:
    """The policy's actions on one window, physical units `[H, A]` (H = `action_horizon`; a
    single-step policy's `apply`, H = 1). images uint8 [K, C, S, S, 3] (or `EncodedFrames` of
    features [K, C*Dv]), proprio [K, P], lang_emb [Dl]."""
    images = jax.tree.map(lambda x: x[None], images)
    if policy_cfg.action_horizon == 1:
        action_n = policy_lib.apply(params, policy_cfg, images, proprio[None], lang_emb[None])  # [1, A]
    else:
        action_n = policy_lib.apply_chunk(params, policy_cfg, images, proprio[None], lang_emb[None])[0]
    return norm_lib.denormalize(stats, action_n)


def policy_agent(params, policy_cfg, stats, lang_emb: jax.Array,
                 frame: Callable[[dict], tuple[jax.Array, jax.Array]] = libero_frame, env=None) -> Agent:
    """The policy `params` (normalised actions, de-normalised with `stats`) fed `lang_emb` [Dl].

    A `policy_cfg` with a `make_agent(params, stats, lang_emb, frame) -> Agent` method is a policy
    of another kind and builds its own agent (`arvla_jax.remote_policy.RemotePolicy`: a policy
    server), so every evaluator runs it unchanged. One that also has `bind(env)` (a wrapper that
    reads the scene, `arvla_jax.retrieval.RetrievalPolicy`) is bound to `env` first."""
    if env is not None and hasattr(policy_cfg, "bind"):
        policy_cfg = policy_cfg.bind(env)
    if hasattr(policy_cfg, "make_agent"):
        return policy_cfg.make_agent(params, stats, lang_emb, frame)
    n_frames = policy_cfg.n_frames

    def encoded_frame(state):  # each frame is encoded once, as it enters the window
        images, proprio = frame(state.obs)
        return policy_lib.encode_images(params, policy_cfg, images[None, None])[0, 0], proprio  # [C*Dv], [P]

    def init(state):
        features, proprio = encoded_frame(state)
        return jnp.repeat(features[None], n_frames, 0), jnp.repeat(proprio[None], n_frames, 0)

    def push(window, state):
        features, proprio = encoded_frame(state)
        return (jnp.concatenate([window[0][1:], features[None]], 0),
                jnp.concatenate([window[1][1:], proprio[None]], 0))

    if policy_cfg.action_horizon == 1:
        def act(window, state, key):
            window = push(window, state)
            return policy_chunk(params, policy_cfg, stats, EncodedFrames(window[0]), window[1], lang_emb)[0], window, {}

        return env_actions(policy_cfg, Agent(init, act))

    def chunk(window):  # [H, A], physical units
        return policy_chunk(params, policy_cfg, stats, EncodedFrames(window[0]), window[1], lang_emb)

    executor = _ensemble if policy_cfg.chunk_exec == "ensemble" else _receding
    return env_actions(policy_cfg, executor(policy_cfg, init, push, chunk))


def env_actions(policy_cfg, agent: Agent) -> Agent:
    """`agent` acting in the env's action space: a rot6d policy's 10-D action (its step's target
    orientation) becomes the 7-D LIBERO delta at the current end-effector orientation
    (`state.obs["ee_ori"]`, x y z w); other policies' actions pass unchanged."""
    if policy_cfg.action_space != "rot6d":
        return agent

    def act(carry, state, key):
        action, carry, aux = agent.act(carry, state, key)
        return rotations.rot6d_to_actions(action, state.obs["ee_ori"]), carry, aux

    return Agent(agent.init, act)


def _receding(cfg, init_window, push, chunk) -> Agent:
    """Carry (window, plan [H, A], t): a new chunk every `chunk_steps` steps, executed in order."""
    k = cfg.chunk_steps or cfg.action_horizon

    def init(state):
        return init_window(state), jnp.zeros((cfg.action_horizon, cfg.action_dim), jnp.float32), jnp.int32(0)

    def act(carry, state, key):
        window, plan, t = carry
        window = push(window, state)
        plan = jnp.where(t % k == 0, chunk(window), plan)
        return plan[t % k], (window, plan, t + 1), {}

    return Agent(init, act)


def _ensemble(cfg, init_window, push, chunk) -> Agent:
    """Carry (window, past [H, H, A], t): past[a] is the chunk predicted a steps ago, so past[a, a]
    is its prediction for this step; the available ones (a <= t) are averaged with ACT's weights."""
    h = cfg.action_horizon
    ages = jnp.arange(h)

    def init(state):
        return init_window(state), jnp.zeros((h, h, cfg.action_dim), jnp.float32), jnp.int32(0)

    def act(carry, state, key):
        window, past, t = carry
        window = push(window, state)
        past = jnp.concatenate([chunk(window)[None], past[:-1]], 0)
        oldest = jnp.minimum(t, h - 1)
        w = jnp.where(ages <= oldest, jnp.exp(-cfg.ensemble_m * (oldest - ages)), 0.0)  # oldest: weight 1
        action = jnp.sum(w[:, None] * past[ages, ages], 0) / jnp.sum(w)
        return action, (window, past, t + 1), {}

    return Agent(init, act)

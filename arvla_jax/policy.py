"""ARVLAT: a recursive, weight-tied transformer policy for LIBERO-style 7-D actions.

Follows the ARVLAT paper (§4.2) with two adaptations for simulation without pretrained weights:
a small trainable conv encoder per camera stands in for frozen CLIP by default (the frozen CLIP
image tower is `vision_backbone="clip_vit"`, weights from a local file: `VISION_BACKBONES`), and
rotation is LIBERO's 3-D axis-angle delta unless `action_space="rot6d"` (the paper's 6-D
rotation, 10-D actions: `arvla_jax/rotations.py`).

    images [B, K, C, H, W, 3] --encode_images--> E_v [B, K, C*Dv]   (or E_v given: EncodedFrames)
    lang_emb [B, Dl] --repeat over K--> E_l [B, K, Dl]
    F_vl = ReLU(LN(W_vl [E_v; E_l]))                     [B, K, d]
    E_p  = ReLU(LN(W_p p + b))                           [B, K, Dp]
    g    = sigmoid(W_g [F_vl; E_p])                      [B, K, d]
    F'   = g * W_v F_vl + (1 - g) * W_p' E_p + PE(K)     [B, K, d]
    F    = Encoder^n_rec (F')   one encoder, tied weights [B, K, d]
    h    = F[:, -1];  action = [tanh(pos(h)) 3, tanh(rot(h)) 3 (rot6d: 6), tanh(grip(h)) 1]

With `head="flow"` the three tanh heads give way to a flow-matching head (`flow.py`) that reads
the same `h` and models a chunk of `action_horizon` actions: trained with the flow-matching loss,
sampled by Euler integration from noise; `apply` returns the chunk's first action.

Library code never jits; callers do (`jax.jit(functools.partial(apply, cfg=cfg))` or a train
step). Inputs are checked in Python at trace time, so a wrong shape raises ArvlaError rather
than an XLA error.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import flow, fusion, nn
from arvla_jax.policy_inputs import EncodedFrames, check_inputs
from arvla_jax.policy_inputs import check_targets as _check_targets
from arvla_jax.rotations import ACTION_SPACES, action_slices, check_action_space, libero_layout
from arvla_jax.vision import POOLS, VISION_BACKBONES, check_backbone
from envs.errors import ArvlaError, lookup

ACTION_DIM = 7  # pos 3 + axis-angle rot 3 + gripper 1
CAMERA_ORDER = ("agentview", "eye_in_hand")  # the camera axis of `images`, in this order
_HEAD_INIT_SCALE = 0.01  # variance scale of the action heads at init (output std about 0.1)


@dataclasses.dataclass(frozen=True)
class ARVLATConfig:
    image_size: int = 128  # square input images, pixels per side
    n_cameras: int = 2  # agentview, eye_in_hand (fixed order, CAMERA_ORDER)
    n_frames: int = 4  # K, temporal window
    proprio_dim: int = 8  # ee_pos 3 + ee_quat 4 + gripper width 1
    lang_dim: int = 384  # instruction embedding size (frozen encoder output)
    vision_backbone: str = "conv"  # key into VISION_BACKBONES
    clip_weights: str | None = None  # vision_backbone="clip_vit": path of the CLIP safetensors file (HF naming)
    conv_channels: tuple[int, ...] = (32, 64, 128, 128)  # one 3x3 stride-2 conv + ReLU per entry
    vision_pool: str = "avg"  # "avg": global average pool; "spatial_softmax": expected (x, y) per channel
    vision_dim: int = 256  # per-camera feature size
    proprio_hidden: int = 128  # Dp, proprio encoding size
    d_model: int = 256  # d_h, fused feature and transformer width
    n_layers: int = 4  # L, encoder layers (separate weights within one application)
    n_heads: int = 8  # H, attention heads
    ff_mult: int = 4  # feed-forward hidden size = ff_mult * d_model
    n_rec: int = 2  # recursive applications of the tied encoder (1 = non-recursive)
    fusion: str = "gated"  # key into fusion.FUSIONS: "gated" (paper §4.2) | "concat" (the single-pass baseline)
    early_exit_tau: float | None = None  # cosine-similarity early exit at inference (paper 4.3); None = off
    dropout: float = 0.0  # transformer dropout during training (needs a key); 0 = off
    lambda_pos: float = 1.0  # loss weight on position squared error
    lambda_rot: float = 1.0  # loss weight on rotation squared error
    lambda_grip: float = 0.5  # loss weight on gripper squared error
    head: str = "tanh"  # action head, key into ACTION_HEADS: "tanh" | "flow"
    action_dim: int = ACTION_DIM  # 7: LIBERO's (pos 3, rot 3, gripper 1), weighted loss; else one head (e.g. SO-101's 6 joints)
    action_space: str = "axis_angle"  # LIBERO rotation: "axis_angle" (3-D delta) | "rot6d" (6-D target, action_dim 10)
    action_horizon: int = 1  # H, actions per predicted chunk (1: the paper's single-step policy)
    chunk_exec: str = "receding"  # H > 1: "receding" (the first chunk_steps of each chunk) | "ensemble" (ACT's)
    chunk_steps: int = 0  # receding: actions executed from each chunk before the next (0: all H)
    ensemble_m: float = 0.01  # ensemble: weight exp(-m * i) of the i-th oldest prediction of a step (ACT)
    # flow head only (flat fields, so the config survives its asdict / JSON round trip):
    flow_hidden: int = 256  # width of the velocity MLP's hidden layers
    flow_layers: int = 3  # hidden layers of the velocity MLP
    flow_time_dim: int = 64  # size of the sinusoidal flow-time embedding (even)
    flow_euler_steps: int = 10  # Euler steps from noise to actions at inference
    flow_tau_dist: str = "uniform"  # training flow time: "uniform" | "beta" (pi0's)

    def __post_init__(self):
        check_backbone(self)  # a registered backbone, and clip_vit's clip_weights file
        lookup(ACTION_HEADS, self.head, "action head")
        lookup(fusion.FUSIONS, self.fusion, "fusion")
        if not isinstance(self.action_dim, (int, np.integer)) or self.action_dim < 1:
            raise ArvlaError(f"action_dim must be an int >= 1, got {self.action_dim!r}")
        if not isinstance(self.action_horizon, (int, np.integer)) or self.action_horizon < 1:
            raise ArvlaError(f"action_horizon must be an int >= 1, got {self.action_horizon!r}")
        lookup(CHUNK_EXEC, self.chunk_exec, "chunk execution")
        check_action_space(self.action_space, self.action_dim)
        if not 0 <= self.chunk_steps <= self.action_horizon:
            raise ArvlaError(f"chunk_steps={self.chunk_steps} must be in 0..action_horizon={self.action_horizon}")
        if self.head == "flow":
            self.flow_head()  # validates the flow fields
        lookup(POOLS, self.vision_pool, "vision pool")
        if self.d_model % self.n_heads:
            raise ArvlaError(f"d_model {self.d_model} must be divisible by n_heads {self.n_heads}")
        if self.n_rec < 1:
            raise ArvlaError(f"n_rec must be >= 1, got {self.n_rec}")
        if not self.conv_channels:
            raise ArvlaError("conv_channels must name at least one conv layer")
        if not 0.0 <= self.dropout < 1.0:
            raise ArvlaError(f"dropout must be in [0, 1), got {self.dropout}")

    @classmethod
    def tiny(cls) -> "ARVLATConfig":
        """A CPU-sized preset for tests and demos."""
        return cls(
            image_size=64,
            conv_channels=(16, 32, 32),
            vision_dim=64,
            proprio_hidden=32,
            d_model=64,
            n_layers=2,
            n_heads=4,
            ff_mult=2,
            flow_hidden=64,
        )

    def flow_head(self) -> flow.FlowHeadConfig:
        """The flow head's config (meaningful with head="flow"), 7-D actions over `action_horizon`."""
        return flow.FlowHeadConfig(
            horizon=self.action_horizon,
            action_dim=self.action_dim,
            hidden=self.flow_hidden,
            n_layers=self.flow_layers,
            time_dim=self.flow_time_dim,
            n_euler_steps=self.flow_euler_steps,
            tau_dist=self.flow_tau_dist,
        )


# how a policy with action_horizon > 1 turns its chunks into one action per step (agents.py)
CHUNK_EXEC = {
    "receding": "execute the first chunk_steps actions of a chunk, then predict the next",
    "ensemble": "every step a new chunk; average each step's predictions, older ones weighted more (ACT)",
}

# action heads on the last-step feature h [B, d]: name -> what it is
ACTION_HEADS = {
    "tanh": "deterministic tanh heads over an action chunk [B, H, 7] (H = 1: one action), squared-error loss",
    "flow": "flow-matching head over an action chunk [B, H, 7] (flow.py), sampled from noise",
}


# ---------------------------------------------------------------------------------------------
# vision (the backbones: arvla_jax/vision.py)


def encode_images(params: dict, cfg: ARVLATConfig, images: jax.Array) -> jax.Array:
    """Per-camera visual features: uint8 `[B, K, C, H, W, 3]` -> float32 `[B, K, C*vision_dim]`."""
    backbone = lookup(VISION_BACKBONES, cfg.vision_backbone, "vision backbone")
    return backbone.encode(params["vision"], cfg, images)


# ---------------------------------------------------------------------------------------------
# init / apply


def init(key: jax.Array, cfg: ARVLATConfig) -> dict:
    """All policy parameters as a dict pytree (float32)."""
    backbone = lookup(VISION_BACKBONES, cfg.vision_backbone, "vision backbone")
    (k_vision, k_vl, k_prop, k_gate, k_wv, k_wp, k_enc, k_pos, k_rot, k_grip) = jax.random.split(key, 10)
    d = cfg.d_model
    vl_in = cfg.n_cameras * cfg.vision_dim + cfg.lang_dim
    params = {
        "vision": backbone.init(k_vision, cfg),
        "vision_lang": nn.linear_init(k_vl, vl_in, d),  # W_vl
        "vision_lang_norm": nn.layer_norm_init(d),
        "proprio": nn.linear_init(k_prop, cfg.proprio_dim, cfg.proprio_hidden),  # W_p, b_p
        "proprio_norm": nn.layer_norm_init(cfg.proprio_hidden),
        **fusion.init((k_gate, k_wv, k_wp), cfg.fusion, d, cfg.proprio_hidden),  # W_g, W_v, W_p' (or W_c)
        "encoder": nn.transformer_encoder_init(k_enc, d, cfg.n_layers, cfg.ff_mult),
    }
    if cfg.head == "flow":
        params["head_flow"] = flow.init(k_pos, cfg.flow_head(), d)  # reads h, like the tanh heads
        return params
    # small heads: actions start near 0 (the normalised mean), off tanh's flat tails
    h = cfg.action_horizon  # each head predicts its dimensions for every step of the chunk
    if not libero_layout(cfg.action_space, cfg.action_dim):  # another robot's actions
        params["head_act"] = nn.linear_init(k_pos, d, h * cfg.action_dim, scale=_HEAD_INIT_SCALE)
        return params
    params["head_pos"] = nn.linear_init(k_pos, d, 3 * h, scale=_HEAD_INIT_SCALE)
    params["head_rot"] = nn.linear_init(k_rot, d, ACTION_SPACES[cfg.action_space][0] * h, scale=_HEAD_INIT_SCALE)
    params["head_grip"] = nn.linear_init(k_grip, d, h, scale=_HEAD_INIT_SCALE)
    return params


def param_count(params) -> int:
    """Number of scalar parameters in a pytree."""
    return int(sum(np.prod(np.shape(leaf), dtype=np.int64) for leaf in jax.tree.leaves(params)))


def fuse(params: dict, cfg: ARVLATConfig, images, proprio, lang_emb) -> jax.Array:
    """Fusion (`cfg.fusion`) plus position code, the encoder's input F': float32 `[B, K, d_model]`.
    `images` may be `EncodedFrames`, the frames' vision features computed ahead."""
    encoded = isinstance(images, EncodedFrames)
    vision = images.features if encoded else encode_images(params, cfg, images)  # [B, K, C*Dv]
    lang = jnp.broadcast_to(lang_emb[:, None, :], vision.shape[:2] + lang_emb.shape[-1:])  # [B, K, Dl]
    vis_lang = jnp.concatenate([vision, lang.astype(jnp.float32)], axis=-1)  # [B, K, C*Dv + Dl]
    f_vl = jax.nn.relu(nn.layer_norm(params["vision_lang_norm"], nn.linear(params["vision_lang"], vis_lang)))
    e_p = nn.linear(params["proprio"], proprio.astype(jnp.float32))  # [B, K, Dp]
    e_p = jax.nn.relu(nn.layer_norm(params["proprio_norm"], e_p))  # [B, K, Dp]
    fused = fusion.apply(params, cfg.fusion, f_vl, e_p)  # [B, K, d], gated (paper) or concatenated
    return fused + nn.sinusoidal_position_encoding(cfg.n_frames, cfg.d_model)  # [B, K, d]


def _encoder_pass(params, cfg, x, key=None, dropout_rate=0.0):
    return nn.transformer_encoder(params["encoder"], x, cfg.n_heads, dropout_rate=dropout_rate, key=key)


def _heads(params: dict, h: jax.Array, horizon: int) -> jax.Array:
    """`[B, H, A]`: the tanh heads' chunk (head outputs are laid out step-major)."""
    def head(name):
        out = jnp.tanh(nn.linear(params[name], h))
        return out.reshape(out.shape[0], horizon, -1)

    if "head_act" in params:  # action_dim != 7: one head over every action dimension
        return head("head_act")  # [B, H, A]
    return jnp.concatenate([head("head_pos"), head("head_rot"), head("head_grip")], axis=-1)  # [B, H, 7 or 10]


_FLOW_DEFAULT_SEED = 0  # noise seed of the flow head's samples when the caller passes no key


def _act(params: dict, cfg: ARVLATConfig, h: jax.Array, key: jax.Array | None, *, chunk: bool = False) -> jax.Array:
    """The action head on `h [B, d]`: `[B, 7]` (the chunk's first), or with `chunk=True` `[B, H, 7]`.

    The flow head's samples are clipped to [-1, 1], the range of the normalised targets. Without
    a key its noise comes from a fixed seed: the same noise every call, so evaluation (which
    passes none) is deterministic and reproducible; pass a fresh key for independent samples.
    """
    if cfg.head == "tanh":
        actions = _heads(params, h, cfg.action_horizon)  # [B, H, 7]
        return actions if chunk else actions[:, 0]
    key = jax.random.key(_FLOW_DEFAULT_SEED) if key is None else key
    sampled = jnp.clip(flow.sample(params["head_flow"], cfg.flow_head(), h, key), -1.0, 1.0)  # [B, H, 7]
    return sampled if chunk else sampled[:, 0]


def _split_head_key(cfg: ARVLATConfig, key: jax.Array | None) -> tuple:
    """`(trunk key, head key)`: the tanh heads draw nothing, so there `key` goes to dropout as is."""
    if cfg.head == "tanh" or key is None:
        return key, None
    trunk_key, head_key = jax.random.split(key)
    return trunk_key, head_key


def _resolve_n_rec(cfg: ARVLATConfig, n_rec: int | None) -> int:
    n_rec = cfg.n_rec if n_rec is None else n_rec
    if not isinstance(n_rec, (int, np.integer)) or n_rec < 1:
        raise ArvlaError(f"n_rec must be a Python int >= 1 (it is static), got {n_rec!r}")
    return int(n_rec)


def apply(
    params: dict,
    cfg: ARVLATConfig,
    images: jax.Array,
    proprio: jax.Array,
    lang_emb: jax.Array,
    *,
    n_rec: int | None = None,
    train: bool = False,
    key: jax.Array | None = None,
    return_features: bool = False,
    chunk: bool = False,
) -> jax.Array:
    """Normalised actions in [-1, 1]: float32 `[B, 7]` = (pos 3, axis-angle rot 3, gripper 1);
    with `chunk=True` the whole chunk `[B, H, 7]` (no early exit; beside features for training losses).

    images: uint8 `[B, K, C, H, W, 3]` (cameras in CAMERA_ORDER); proprio: float32 `[B, K, P]`;
    lang_emb: float32 `[B, Dl]`. `n_rec` (static) overrides `cfg.n_rec`. With `train=False` and
    `cfg.early_exit_tau` set, each sample stops recursing once converged (`apply_with_depth`).
    `train=True` with `cfg.dropout > 0` needs `key`. `return_features=True` returns
    `(actions, h)` with `h [B, d_model]` the last timestep's feature after the final pass (what the
    heads read; the training-only contrastive heads read it too); it always runs all passes.
    With `cfg.head="flow"` the actions are the first of a sampled chunk (`apply_chunk` returns all
    of it), clipped to [-1, 1]; `key` seeds the sampling noise (split off the dropout key), and
    without one a fixed seed is used: deterministic output, the same noise every call.
    """
    check_inputs(cfg, images, proprio, lang_emb)
    n_rec = _resolve_n_rec(cfg, n_rec)
    if not train and cfg.early_exit_tau is not None and not (return_features or chunk):
        return apply_with_depth(params, cfg, images, proprio, lang_emb, n_rec=n_rec, key=key)[0]
    key, head_key = _split_head_key(cfg, key)
    h = _last_step_feature(params, cfg, images, proprio, lang_emb, n_rec, train, key)  # [B, d]
    actions = _act(params, cfg, h, head_key, chunk=chunk)  # [B, 7] or [B, H, 7]
    return (actions, h) if return_features else actions


def apply_chunk(
    params: dict,
    cfg: ARVLATConfig,
    images: jax.Array,
    proprio: jax.Array,
    lang_emb: jax.Array,
    *,
    n_rec: int | None = None,
    key: jax.Array | None = None,
) -> jax.Array:
    """The predicted action chunk, float32 `[B, H, 7]` with H = `cfg.action_horizon`.

    Inputs and `key` as in `apply` (evaluation: no dropout, all passes); its `[:, 0]` equals
    `apply(..., key=key)` without early exit (with action_horizon 1 a chunk of one, `[B, 1, 7]`).
    """
    check_inputs(cfg, images, proprio, lang_emb)
    n_rec = _resolve_n_rec(cfg, n_rec)
    trunk_key, head_key = _split_head_key(cfg, key)
    h = _last_step_feature(params, cfg, images, proprio, lang_emb, n_rec, False, trunk_key)  # [B, d]
    return _act(params, cfg, h, head_key, chunk=True)


def _last_step_feature(params, cfg, images, proprio, lang_emb, n_rec: int, train: bool, key) -> jax.Array:
    """`h [B, d]`: the last timestep's feature after `n_rec` passes of the tied encoder."""
    use_dropout = train and cfg.dropout > 0.0
    if use_dropout and key is None:
        raise ArvlaError(f"train=True with dropout={cfg.dropout} needs a PRNG key: apply(..., key=key)")

    x = fuse(params, cfg, images, proprio, lang_emb)  # [B, K, d]
    pass_keys = jax.random.split(key, n_rec) if use_dropout else None

    def one_pass(x, pass_key):
        return _encoder_pass(params, cfg, x, pass_key, cfg.dropout if use_dropout else 0.0), None

    # the same weights every pass; scan traces the encoder once however large n_rec is
    x, _ = jax.lax.scan(one_pass, x, pass_keys, length=n_rec)  # [B, K, d]
    return x[:, -1]  # [B, d]


def _cosine(a: jax.Array, b: jax.Array) -> jax.Array:
    norms = jnp.linalg.norm(a, axis=-1) * jnp.linalg.norm(b, axis=-1)
    return jnp.sum(a * b, axis=-1) / jnp.maximum(norms, 1e-12)


def apply_with_depth(
    params: dict,
    cfg: ARVLATConfig,
    images: jax.Array,
    proprio: jax.Array,
    lang_emb: jax.Array,
    *,
    n_rec: int | None = None,
    tau: float | None = None,
    key: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Inference with per-sample early exit (paper §4.3): `(actions [B, 7], depth int32 [B])`.

    After pass i (1-based) a sample stops if cos(h_i, h_{i-1}) > tau, where h_i is its
    last-timestep feature after i passes and h_0 that of the encoder input F'; otherwise it runs
    all `n_rec` passes. `depth` is the number of passes each sample used. The loop ends as soon as
    every sample has stopped; finished samples are frozen while the others continue. `tau`
    defaults to `cfg.early_exit_tau`; with neither set every sample takes `n_rec` passes.
    Not reverse-differentiable when early exit is on (a while loop): train with `apply`.
    `key` seeds the flow head's sampling noise as in `apply`, to the same actions (tanh ignores it).
    """
    batch = check_inputs(cfg, images, proprio, lang_emb)
    n_rec = _resolve_n_rec(cfg, n_rec)
    tau = cfg.early_exit_tau if tau is None else tau
    _, key = _split_head_key(cfg, key)  # the head's share, as in apply
    x = fuse(params, cfg, images, proprio, lang_emb)  # [B, K, d]
    if tau is None:
        x, _ = jax.lax.scan(lambda x, _: (_encoder_pass(params, cfg, x), None), x, None, length=n_rec)
        return _act(params, cfg, x[:, -1], key), jnp.full((batch,), n_rec, jnp.int32)

    def keep_going(carry):
        passes, _, _, done, _ = carry
        return (passes < n_rec) & ~jnp.all(done)

    def one_pass(carry):
        passes, x, h_prev, done, depth = carry
        x_new = _encoder_pass(params, cfg, x)  # [B, K, d]
        h_new = x_new[:, -1]  # [B, d]
        converged = _cosine(h_new, h_prev) > tau  # [B]
        x = jnp.where(done[:, None, None], x, x_new)
        h_prev = jnp.where(done[:, None], h_prev, h_new)
        depth = jnp.where(done, depth, passes + 1)
        return passes + 1, x, h_prev, done | converged, depth

    start = (jnp.int32(0), x, x[:, -1], jnp.zeros((batch,), bool), jnp.zeros((batch,), jnp.int32))
    _, x, _, _, depth = jax.lax.while_loop(keep_going, one_pass, start)
    return _act(params, cfg, x[:, -1], key), depth


def loss_fn(
    params: dict,
    cfg: ARVLATConfig,
    images: jax.Array,
    proprio: jax.Array,
    lang_emb: jax.Array,
    target_actions: jax.Array,
    *,
    key: jax.Array | None = None,
) -> tuple[jax.Array, dict]:
    """Weighted squared error, batch mean: `(loss [], metrics)`.

    loss = lambda_pos ||pos err||^2 + lambda_rot ||rot err||^2 + lambda_grip ||grip err||^2, each
    norm summed over its dimensions then averaged over the batch. `metrics` holds the unweighted
    terms and the loss. `target_actions`: normalised float32 `[B, 7]`, with action_horizon H > 1
    chunks `[B, H, 7]` (the loss averages over the chunk's steps). All `n_rec` passes run
    (no early exit); `key` drives dropout when `cfg.dropout > 0`.

    With `cfg.head="flow"` the loss is `flow_loss` on the feature h (the lambda_* weights do not
    enter), targets are `[B, H, 7]` (`[B, 7]` also when action_horizon is 1), and `key` is
    required: it draws the flow noise and time (and the dropout masks), fresh for every step.
    """
    check_inputs(cfg, images, proprio, lang_emb, target_actions)
    if cfg.head == "flow":
        if key is None:
            raise ArvlaError(
                "head='flow' draws noise and flow time in the loss: loss_fn(..., key=key), a fresh key per step"
            )
        trunk_key, flow_key = jax.random.split(key)
        h = _last_step_feature(params, cfg, images, proprio, lang_emb, cfg.n_rec, True, trunk_key)  # [B, d]
        return flow_loss(params, cfg, h, target_actions, flow_key)
    if cfg.action_horizon == 1:
        pred = apply(params, cfg, images, proprio, lang_emb, train=True, key=key)  # [B, A]
        return bc_loss(cfg, pred, jnp.reshape(target_actions, pred.shape))
    h = _last_step_feature(params, cfg, images, proprio, lang_emb, cfg.n_rec, True, key)  # [B, d]
    pred = _act(params, cfg, h, None, chunk=True)  # [B, H, A]
    return bc_loss(cfg, pred, target_actions)


def flow_loss(
    params: dict, cfg: ARVLATConfig, features: jax.Array, target_actions: jax.Array, key: jax.Array
) -> tuple[jax.Array, dict]:
    """The flow head's loss on given features `h [B, d]` (from `apply(..., return_features=True)`).

    `flow.loss`: tau = 0 noise, tau = 1 data, A_tau = tau A + (1 - tau) eps, target A - eps,
    squared norm over the chunk, batch mean. target_actions: normalised float32 `[B, H, 7]`
    (or `[B, 7]` when action_horizon is 1). `(loss [], {"loss", "velocity_mse"})`.
    """
    if cfg.head != "flow":
        raise ArvlaError(f"flow_loss needs cfg.head='flow', got head={cfg.head!r}")
    batch = np.shape(features)[0]
    _check_targets(cfg, batch, target_actions)
    chunk = jnp.reshape(target_actions, (batch, cfg.action_horizon, cfg.action_dim))  # [B, H, A]
    return flow.loss(params["head_flow"], cfg.flow_head(), features, chunk, key)


def bc_loss(cfg: ARVLATConfig, pred_actions: jax.Array, target_actions: jax.Array) -> tuple[jax.Array, dict]:
    """The behaviour-cloning loss of `loss_fn` on given predictions: `(loss [], metrics)`.

    pred_actions, target_actions: normalised float32 `[B, A]`, or chunks `[B, H, A]` (the mean
    also runs over the chunk's steps). Shared by training loops that need the prediction (or the
    feature behind it) for more than this loss. With `cfg.action_dim != 7` the loss is the plain
    squared error summed over the dimensions.
    """
    sq_err = jnp.square(pred_actions - target_actions.astype(jnp.float32))  # [B, (H,) A]
    if not libero_layout(cfg.action_space, cfg.action_dim):
        loss = jnp.mean(jnp.sum(sq_err, axis=-1))
        return loss, {"loss": loss, "sq_err": loss}
    pos_dims, rot_dims, grip_dims = action_slices(cfg.action_space)
    pos = jnp.mean(jnp.sum(sq_err[..., pos_dims], axis=-1))
    rot = jnp.mean(jnp.sum(sq_err[..., rot_dims], axis=-1))
    grip = jnp.mean(jnp.sum(sq_err[..., grip_dims], axis=-1))
    loss = cfg.lambda_pos * pos + cfg.lambda_rot * rot + cfg.lambda_grip * grip
    return loss, {"loss": loss, "pos_sq_err": pos, "rot_sq_err": rot, "grip_sq_err": grip}

"""Retrieval-VLA: training-free in-context adaptation of any policy (Retrieval-VLA, sec. 4, eq. 1).

A frozen base policy is wrapped at test time. Once per episode the demonstration whose instruction
embedding is nearest (cosine, no threshold) to the episode's instruction is retrieved from the
memory (arvla_jax.retrieval_memory). Every control step the current object keypoints are taken
from the keypoint camera (arvla_jax.keypoints: segmentation and depth of the project's renderer),
the retrieved demonstration's frame whose keypoints are nearest is matched, and its action is
blended into the base action:

    a = exp(-lambda d) a_d + (1 - exp(-lambda d)) a_base,   d = R(k_base, k_d)

R is the mean Euclidean distance between matched keypoints: each keypoint of an object is matched
to the nearest keypoint of the same object in the other set, both ways (a symmetric Chamfer
mean), over the objects visible in both; d is infinite (the base action alone) when none is.

Departures from the paper, stated: (1) keypoints from the renderer's exact masks instead of
Grounded-SAM; (2) the gripper is one more object slot by default (`KeypointConfig.with_gripper`),
which tells apart the frames of a demo in which the objects have not moved yet; (3) optionally
(`progress`) a pointer that only searches at or after the last matched frame. Under a camera
perturbation the view moves but the points are lifted with the camera's nominal pose.

`RetrievalPolicy` is a policy config like any other: `agents.policy_agent` binds it to the env
(`bind`) and asks it for its agent (`make_agent`), so the one rollout and the evaluator run it.
Its params are {"base": the base policy's params, "memory": the memory's arrays, "lam": []}, all
arguments of the compiled program: every lambda and memory of one shape shares a compile.
Retrieval reads the instruction embedding the base policy is fed, so the memory must be built
with the policy's encoder; a policy server's agent is fed a prompt index instead (RemotePolicy),
which `make_agent` refuses.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from arvla_jax import keypoints as kp_lib
from arvla_jax.agents import policy_agent
from envs import render as render_lib
from envs.errors import ArvlaError
from envs.rollout import Agent


def keypoint_distance(cur_points, cur_valid, demo_points, demo_valid) -> jax.Array:
    """R(k, k_d) []: the symmetric Chamfer mean of per-object nearest-keypoint distances (metres);
    points [M, K, 3], valid [M, K]; inf where no object is visible in both."""
    dist = jnp.linalg.norm(cur_points[:, :, None, :] - demo_points[:, None, :, :], axis=-1)  # [M, K, K]
    pair = cur_valid[:, :, None] & demo_valid[:, None, :]
    dist = jnp.where(pair, dist, jnp.inf)
    shared = jnp.any(cur_valid, 1) & jnp.any(demo_valid, 1)  # [M]
    fwd_ok = cur_valid & shared[:, None]
    bwd_ok = demo_valid & shared[:, None]
    total = (jnp.sum(jnp.where(fwd_ok, jnp.min(dist, 2), 0.0)) + jnp.sum(jnp.where(bwd_ok, jnp.min(dist, 1), 0.0)))
    count = jnp.sum(fwd_ok) + jnp.sum(bwd_ok)
    return jnp.where(count > 0, total / jnp.maximum(count, 1), jnp.inf)


def match_frame(cur: kp_lib.Keypoints, demo_points, demo_valid, length, start) -> tuple[jax.Array, jax.Array]:
    """(frame [], d []) of the demo frame nearest to `cur` among frames start .. length-1;
    demo_points [T, M, K, 3], demo_valid [T, M, K]."""
    d = jax.vmap(lambda p, v: keypoint_distance(cur.points, cur.valid, p, v))(demo_points, demo_valid)  # [T]
    t = jnp.arange(d.shape[0])
    d = jnp.where((t < length) & (t >= jnp.minimum(start, length - 1)), d, jnp.inf)
    frame = jnp.argmin(d)
    return frame, d[frame]


def blend_weight(d, lam) -> jax.Array:
    """exp(-lambda d): 1 at d = 0, 0 at d = inf (and as lambda -> inf for d > 0)."""
    return jnp.where(d <= 0.0, 1.0, jnp.exp(-lam * jnp.where(jnp.isfinite(d), d, 0.0)) * jnp.isfinite(d))


def blend(base_action, demo_action, d, lam) -> jax.Array:
    """Eq. 1: exp(-lambda d) a_d + (1 - exp(-lambda d)) a_base."""
    w = blend_weight(d, lam)
    return w * demo_action + (1.0 - w) * base_action


def retrieve(memory: dict, lang_emb) -> jax.Array:
    """int32 []: the memory demo with the most similar instruction (cosine)."""
    q = lang_emb / jnp.maximum(jnp.linalg.norm(lang_emb), 1e-12)
    return jnp.argmax(memory["lang"] @ q).astype(jnp.int32)


@dataclasses.dataclass(frozen=True)
class Binding:
    """What the keypoint camera needs of one env's scene (host-built by `RetrievalPolicy.bind`)."""

    spec: render_lib.RenderSpec  # the keypoint camera
    name_masks: np.ndarray  # bool [len(objects) + 1, G]: geoms of each memory object; last row empty
    params: render_lib.RenderParams  # default look of the keypoint camera
    env_camera: int | None  # the keypoint camera's index among the env's rendered cameras


@dataclasses.dataclass(frozen=True)
class RetrievalPolicy:
    """A base policy config wrapped with Retrieval-VLA; other attributes are the base's."""

    base: Any  # the base policy's config (ARVLATConfig, a flow head, RemotePolicy, ...)
    keypoints: kp_lib.KeypointConfig  # the memory's keypoint settings
    objects: tuple[str, ...]  # the memory's object names (Memory.objects)
    progress: bool = False  # search only at or after the last matched frame (a departure)
    binding: Binding | None = None  # set by bind(env)

    def __getattr__(self, name):
        if name in ("base", "binding", "keypoints", "objects", "progress") or name.startswith("__"):
            raise AttributeError(name)
        return getattr(self.base, name)

    def bind(self, env) -> "RetrievalPolicy":
        """This policy with the keypoint camera of `env`'s scene."""
        cfg = self.keypoints
        spec = kp_lib.camera_spec(env.mj_model, cfg)
        masks = kp_lib.object_geom_masks(env.mj_model, self.objects)
        masks = np.concatenate([masks, np.zeros((1, masks.shape[1]), bool)])
        cams = tuple(getattr(env, "cameras", ()))
        binding = Binding(spec=spec, name_masks=masks, params=render_lib.default_params(spec),
                          env_camera=cams.index(cfg.camera) if cfg.camera in cams else None)
        return dataclasses.replace(self, binding=binding)

    def make_agent(self, params, stats, lang_emb, frame) -> Agent:
        if self.binding is None:
            raise ArvlaError("a RetrievalPolicy acts in an env: build its agent through agents.policy_agent(..., "
                             "env=env) (the evaluator does)")
        width = params["memory"]["lang"].shape[-1]
        if lang_emb is None or jnp.ndim(lang_emb) != 1 or jnp.shape(lang_emb)[0] != width:
            raise ArvlaError(f"the base policy's instruction input (shape {jnp.shape(lang_emb)}) is not an embedding "
                             f"of the memory's encoder (width {width}); a policy server's prompt index cannot be "
                             "retrieved on")
        return retrieval_agent(policy_agent(params["base"], self.base, stats, lang_emb, frame), self,
                               params["memory"], params["lam"], lang_emb)


def _camera_params(binding: Binding, state) -> render_lib.RenderParams:
    """The keypoint camera's render params, with the world's camera perturbation if it has one."""
    look = state.info.get("render_params")
    params = binding.params
    if look is None or binding.env_camera is None:
        return params
    i = binding.env_camera
    pos = None if look.cam_offset_pos is None else look.cam_offset_pos[i:i + 1]
    rot = None if look.cam_offset_rot is None else look.cam_offset_rot[i:i + 1]
    return params._replace(cam_offset_pos=pos, cam_offset_rot=rot)


def step_keypoints(policy: RetrievalPolicy, memory: dict, demo, state) -> kp_lib.Keypoints:
    """The current keypoints of the objects of memory demo `demo` [] in `state` (one world)."""
    b = policy.binding
    ids = memory["object_ids"][demo]  # [M]
    masks = jnp.asarray(b.name_masks)[jnp.where(ids >= 0, ids, b.name_masks.shape[0] - 1)]  # [M, G]
    return kp_lib.keypoints_from_physics(b.spec, state.pipeline_state, masks, policy.keypoints,
                                         params=_camera_params(b, state))


def retrieval_step(policy: RetrievalPolicy, memory: dict, demo, pointer, state):
    """(demo action [A], frame [], d []) for one world: keypoints, then the nearest frame."""
    cur = step_keypoints(policy, memory, demo, state)
    start = pointer if policy.progress else jnp.int32(0)
    frame, d = match_frame(cur, memory["keypoints"][demo], memory["kp_valid"][demo], memory["length"][demo], start)
    return memory["actions"][demo, frame], frame, d


def retrieval_agent(base: Agent, policy: RetrievalPolicy, memory: dict, lam, lang_emb) -> Agent:
    """`base` with eq. 1 blending; carry (base carry, demo [], pointer []); aux adds
    retrieval_demo, retrieval_frame, retrieval_d and retrieval_weight."""

    def init(state):
        return base.init(state), retrieve(memory, lang_emb), jnp.int32(0)

    def act(carry, state, key):
        base_carry, demo, pointer = carry
        base_action, base_carry, aux = base.act(base_carry, state, key)
        demo_action, frame, d = retrieval_step(policy, memory, demo, pointer, state)
        action = blend(base_action, demo_action.astype(base_action.dtype), d, lam)
        aux = {**aux, "retrieval_demo": demo, "retrieval_frame": frame, "retrieval_d": d,
               "retrieval_weight": blend_weight(d, lam)}
        return action, (base_carry, demo, jnp.maximum(pointer, frame).astype(jnp.int32)), aux

    return Agent(init, act)


def retrieval_params(base_params, memory_arrays: dict, lam: float) -> dict:
    """The params of a RetrievalPolicy: the base's, the memory's arrays on the device, lambda."""
    if not np.isfinite(lam) or lam < 0:
        raise ArvlaError(f"lambda must be finite and >= 0, got {lam}")
    return {"base": base_params, "memory": {k: jnp.asarray(v) for k, v in memory_arrays.items()},
            "lam": jnp.asarray(lam, jnp.float32)}

"""Named, seeded perturbations for robustness studies: lighting, colours, camera pose, instructions.

A render perturbation maps one world's `RenderParams` to a perturbed copy, drawn from a key;
`render_params_for(env, name, n, seed)` draws one per episode (episode i always gets the same
draw for a given seed), so `evaluate`'s rollout renders every world with its own look. A language
perturbation swaps the instruction for one of its paraphrases (`envs.libero.tasks.paraphrases`).

| name        | what changes (per episode)                                                        |
|-------------|-----------------------------------------------------------------------------------|
| none        | nothing                                                                           |
| light       | light direction tilted 15-40 deg from the default, diffuse x0.5-1.5, ambient x0.6-1.4 |
| color       | table top and legs get a new colour; every object's geoms shift by one random RGB offset (+-0.3) |
| camera      | agentview moved about 2 cm (uniform direction) and turned 3 deg about a random axis |
| distractor  | up to 3 objects the task does not use are put on free spots of the table (`envs.distractors`) |
| paraphrase  | the instruction fed to the policy is a paraphrase (the task's goal is unchanged)   |

A "state" perturbation changes the initial state instead of the look: `init_qpos_for` gives
the per-episode initial qpos every rollout takes (the stored states, or the cluttered ones), so
one compiled rollout serves all conditions.
"""

from __future__ import annotations

import dataclasses
from typing import Callable

import jax
import jax.numpy as jnp
import numpy as np

from envs.errors import lookup
from envs.distractors import distractor_qpos
from envs.libero.tasks.paraphrases import paraphrases_of
from envs.render import RenderParams

CAMERA_SHIFT_M = 0.02  # camera pose jitter: translation magnitude
CAMERA_TURN_RAD = float(np.deg2rad(3.0))  # and rotation angle
LIGHT_TILT_RAD = (float(np.deg2rad(15.0)), float(np.deg2rad(40.0)))
COLOR_SHIFT = 0.3  # max per-channel RGB offset of an object's colour


@dataclasses.dataclass(frozen=True)
class LookGroups:
    """Which geoms the colour perturbation treats together (host side, from the model)."""

    table: np.ndarray  # bool [G] geoms of the table
    body_of_geom: np.ndarray  # int32 [G] object index per geom, -1 for geoms of no object
    n_objects: int
    jitter_cams: np.ndarray  # bool [C] rendered cameras the pose jitter moves


def look_groups(env) -> LookGroups:
    """Groups for a `LiberoEnv`: the `main_table` body, the task's objects, the agentview camera."""
    m = env.mj_model
    geom_body = np.asarray(m.geom_bodyid)
    table_id = m.body("main_table").id
    obj_index = {b: i for i, b in enumerate(env.scene.object_body)}
    body_of_geom = np.array([obj_index.get(int(b), -1) for b in geom_body], np.int32)
    cams = np.array([name == "agentview" for name in env.render_spec.cam_names])
    return LookGroups(table=geom_body == table_id, body_of_geom=body_of_geom, n_objects=len(obj_index),
                      jitter_cams=cams)


def _identity(key, params: RenderParams, groups: LookGroups) -> RenderParams:
    del key, groups
    return params


def _rotation(axis: jax.Array, angle: jax.Array) -> jax.Array:
    """Rodrigues: [3] unit axis, [] angle -> [3, 3]."""
    k = jnp.array([[0.0, -axis[2], axis[1]], [axis[2], 0.0, -axis[0]], [-axis[1], axis[0], 0.0]])
    return jnp.eye(3) + jnp.sin(angle) * k + (1.0 - jnp.cos(angle)) * (k @ k)


def _unit(key) -> jax.Array:
    v = jax.random.normal(key, (3,))
    return v / jnp.linalg.norm(v)


def _light(key, params: RenderParams, groups: LookGroups) -> RenderParams:
    del groups
    k_axis, k_tilt, k_diffuse, k_ambient = jax.random.split(key, 4)
    d = params.light_dir / jnp.linalg.norm(params.light_dir)
    axis = jnp.cross(d, _unit(k_axis))
    axis = axis / jnp.linalg.norm(axis)
    tilt = jax.random.uniform(k_tilt, (), minval=LIGHT_TILT_RAD[0], maxval=LIGHT_TILT_RAD[1])
    new_dir = _rotation(axis, tilt) @ d
    return params._replace(
        light_dir=new_dir,
        light_intensity=params.light_intensity * jax.random.uniform(k_diffuse, (), minval=0.5, maxval=1.5),
        ambient=params.ambient * jax.random.uniform(k_ambient, (), minval=0.6, maxval=1.4))


def _color(key, params: RenderParams, groups: LookGroups) -> RenderParams:
    k_table, k_obj = jax.random.split(key)
    rgba = params.geom_rgba
    table_rgb = jax.random.uniform(k_table, (3,), minval=0.15, maxval=0.9)
    offsets = jax.random.uniform(k_obj, (max(groups.n_objects, 1), 3), minval=-COLOR_SHIFT, maxval=COLOR_SHIFT)
    body = jnp.asarray(groups.body_of_geom)
    shifted = jnp.clip(rgba[:, :3] + jnp.where((body >= 0)[:, None], offsets[jnp.maximum(body, 0)], 0.0), 0.0, 1.0)
    rgb = jnp.where(jnp.asarray(groups.table)[:, None], table_rgb[None], shifted)
    return params._replace(geom_rgba=rgba.at[:, :3].set(rgb))


def _camera(key, params: RenderParams, groups: LookGroups) -> RenderParams:
    k_dir, k_axis = jax.random.split(key)
    n_cams = params.cam_offset_pos.shape[0]
    move = jnp.asarray(groups.jitter_cams)[:, None]
    shift = CAMERA_SHIFT_M * _unit(k_dir)
    turn = _rotation(_unit(k_axis), jnp.float32(CAMERA_TURN_RAD))
    pos = jnp.where(move, shift[None], 0.0) + params.cam_offset_pos
    rot = jnp.where(move[:, :, None], jnp.broadcast_to(turn, (n_cams, 3, 3)), jnp.eye(3)[None])
    return params._replace(cam_offset_pos=pos, cam_offset_rot=jnp.einsum("cij,cjk->cik", params.cam_offset_rot, rot))


@dataclasses.dataclass(frozen=True)
class Perturbation:
    name: str
    kind: str  # "render" (RenderParams), "state" (initial qpos) or "language" (instruction)
    apply: Callable  # render: (key, RenderParams, LookGroups) -> RenderParams


PERTURBATIONS = {p.name: p for p in (
    Perturbation("none", "render", _identity),
    Perturbation("light", "render", _light),
    Perturbation("color", "render", _color),
    Perturbation("camera", "render", _camera),
    Perturbation("distractor", "state", _identity),
    Perturbation("paraphrase", "language", _identity),
)}


def get_perturbation(name: str) -> Perturbation:
    return lookup(PERTURBATIONS, name, "perturbation")


def episode_keys(name: str, n: int, seed: int) -> jax.Array:
    """[n] keys; episode i's key depends only on (seed, perturbation, i)."""
    base = jax.random.fold_in(jax.random.PRNGKey(seed), sum(map(ord, name)))
    return jax.vmap(lambda i: jax.random.fold_in(base, i))(jnp.arange(n))


def render_params_for(env, name: str, n: int, seed: int = 0) -> RenderParams:
    """Batched `RenderParams` `[n, ...]` for n episodes of `env` under perturbation `name`."""
    pert = get_perturbation(name)
    groups = look_groups(env)
    base = env.render_params
    if pert.kind != "render":
        return jax.tree.map(lambda x: jnp.broadcast_to(x, (n,) + x.shape), base)
    return jax.vmap(lambda k: pert.apply(k, base, groups))(episode_keys(name, n, seed))


def instruction_for(instruction: str, name: str, seed: int = 0) -> str:
    """The instruction an evaluation under `name` feeds the policy (a paraphrase, or unchanged)."""
    pert = get_perturbation(name)
    if pert.kind != "language":
        return instruction
    options = paraphrases_of(instruction)
    return options[np.random.default_rng(seed).integers(len(options))]


def init_qpos_for(env, name: str, task_ids, init_indices, seed: int = 0) -> jax.Array:
    """[B, nq] initial qpos of worlds (task_ids[b], init_indices[b]) under perturbation `name`:
    the stored states, or for "distractor" the same states with clutter (`envs.distractors`)."""
    pert = get_perturbation(name)
    task_ids = np.asarray(task_ids, np.int64).reshape(-1)
    init_indices = np.asarray(init_indices, np.int64).reshape(-1)
    if pert.kind == "state":
        return jnp.asarray(distractor_qpos(env, task_ids, init_indices, seed), jnp.float32)
    return jnp.asarray(np.asarray(env.task_init_qpos)[task_ids, init_indices], jnp.float32)

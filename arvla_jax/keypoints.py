"""Object-centric 3-D keypoints from the renderer's segmentation and depth (Retrieval-VLA, sec. 4.3).

Stands in for the Grounded-SAM pipeline of the paper: the project's renderer (`envs.render`) gives
every pixel the model geom it hit and its z-depth, so an object's mask is the set of pixels whose
geom belongs to the object's body (or a body below it: a cabinet's drawers), exact rather than
detected. Each masked pixel is lifted to a world-frame point with the camera's pose and field of
view (the renderer's conventions: the camera looks along its local -z, +y up, pixel centres at
+0.5, row 0 at the top), and the object's points are clustered by k-means into 1 to
`max_keypoints` centres with the paper's adaptive rule: clusters are added (each new centre seeded
at the point farthest from the current ones, then `iters` Lloyd iterations) until every point lies
within `radius_m` of a centre. Everything is pure JAX with fixed loop bounds (the number of stages
is `max_keypoints`, each with `iters` iterations), so it jits and vmaps over worlds.

Keypoints from RGB alone (a learned detector) are out of scope: this module needs the renderer's
segmentation and depth, which a simulator has and a real camera does not.

Shapes: M object slots, K = `max_keypoints`, P = H * W pixels of the keypoint camera.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple, Sequence

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs import render as render_lib
from envs.errors import ArvlaError

GRIPPER = "gripper"  # the pseudo-object of the robot's hand and fingers
GRIPPER_BODIES = ("hand", "left_finger", "right_finger")


@dataclasses.dataclass(frozen=True)
class KeypointConfig:
    camera: str = "agentview"  # the camera whose segmentation and depth are lifted
    image_size: int = 64  # square keypoint image (its own render, independent of the policy's)
    max_keypoints: int = 8  # most clusters per object (paper: 1-8)
    radius_m: float = 0.03  # every point of an object within this distance of a centre, m
    iters: int = 6  # Lloyd iterations after each added centre
    max_objects: int = 4  # object slots per task (the gripper included when `with_gripper`)
    with_gripper: bool = True  # the hand as an extra object slot (a departure: the paper's keypoints are objects only)


class Keypoints(NamedTuple):
    points: jax.Array  # float32 [M, K, 3] world-frame centres, m
    valid: jax.Array  # bool [M, K] centre in use (object visible and index < its count)
    count: jax.Array  # int32 [M] keypoints per object (0: not visible)


def task_objects(task, object_names: Sequence[str], cfg: KeypointConfig) -> tuple[str, ...]:
    """The objects of interest of a LIBERO task: the scene objects its goal names, in order (a
    region names its fixture: 'basket_1_contain_region' -> 'basket_1'), then the gripper."""
    found = []
    for term in task.goal:
        for arg in term[1:]:
            owners = [n for n in object_names if arg == n or arg.startswith(n + "_")]
            if owners:
                name = max(owners, key=len)
                if name not in found:
                    found.append(name)
    names = tuple(found) + ((GRIPPER,) if cfg.with_gripper else ())
    if len(names) > cfg.max_objects:
        raise ArvlaError(f"task {task.name!r} has {len(names)} objects of interest {names}; "
                         f"max_objects is {cfg.max_objects}")
    return names


def object_geom_masks(mj_model: mujoco.MjModel, names: Sequence[str]) -> np.ndarray:
    """bool [len(names), G]: the geoms of each named body and the bodies below it ('gripper': the
    hand and fingers). A name the model lacks gets an empty row (its object is never visible)."""
    parent = np.asarray(mj_model.body_parentid)
    masks = np.zeros((len(names), mj_model.ngeom), bool)
    for i, name in enumerate(names):
        roots = GRIPPER_BODIES if name == GRIPPER else (name,)
        ids = [mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_BODY, r) for r in roots]
        ids = {b for b in ids if b >= 0}
        if not ids:
            continue
        inside = np.zeros(mj_model.nbody, bool)
        for b in range(mj_model.nbody):  # host loop over bodies: parents come before children
            inside[b] = b in ids or (b > 0 and inside[parent[b]])
        masks[i] = inside[np.asarray(mj_model.geom_bodyid)]
    return masks


def camera_spec(mj_model: mujoco.MjModel, cfg: KeypointConfig) -> render_lib.RenderSpec:
    """The keypoint camera's render spec (one camera at `cfg.image_size`)."""
    return render_lib.make_render_spec(mj_model, (cfg.camera,), cfg.image_size, cfg.image_size)


def pixel_points(spec: render_lib.RenderSpec, depth: jax.Array, cam_pos: jax.Array, cam_mat: jax.Array
                 ) -> jax.Array:
    """World points [H*W, 3] of a z-depth image [H, W] of camera 0 of `spec` at cam_pos [3],
    cam_mat [3, 3] (camera-to-world), with envs.render's pixel conventions."""
    tan_half = np.tan(np.deg2rad(spec.cam_fovy[0]) / 2.0)
    cols = (np.arange(spec.width) + 0.5) / spec.width * 2.0 - 1.0
    rows = 1.0 - (np.arange(spec.height) + 0.5) / spec.height * 2.0
    u = np.broadcast_to(cols[None, :] * tan_half * spec.width / spec.height, (spec.height, spec.width))
    v = np.broadcast_to(rows[:, None] * tan_half, (spec.height, spec.width))
    ray = jnp.asarray(np.stack([u, v, -np.ones_like(u)], -1).reshape(-1, 3), jnp.float32)  # [P, 3]
    p_cam = ray * depth.reshape(-1, 1)
    return cam_pos[None, :] + p_cam @ cam_mat.T


def _nearest(points, centres, active):
    """(squared distance [P], index [P]) of each point's nearest active centre."""
    # |p|^2 - 2 p.c + |c|^2 as one matmul: XLA:CPU runs a [P, K, 3] difference several times slower
    d2 = (jnp.sum(points * points, 1)[:, None] - 2.0 * points @ centres.T + jnp.sum(centres * centres, 1)[None, :])
    d2 = jnp.maximum(d2, 0.0)  # [P, K]
    d2 = jnp.where(active[None, :], d2, jnp.inf)
    return jnp.min(d2, 1), jnp.argmin(d2, 1)


def adaptive_kmeans(points: jax.Array, weight: jax.Array, cfg: KeypointConfig) -> tuple[jax.Array, jax.Array]:
    """(centres [K, 3], count []) of the points [P, 3] with weight [P] > 0 (the mask): the fewest
    centres (1..K) with every masked point within `cfg.radius_m` of one, else K."""
    k_max, r2 = cfg.max_keypoints, cfg.radius_m ** 2
    mask = weight > 0
    total = jnp.maximum(jnp.sum(weight), 1e-9)
    centroid = jnp.sum(points * weight[:, None], 0) / total
    points = points - centroid  # distances about the object's centre keep float32's precision
    slots = jnp.arange(k_max)

    def lloyd(centres, count):
        active = slots < count
        _, idx = _nearest(points, centres, active)
        onehot = (idx[:, None] == slots[None, :]) * weight[:, None]  # [P, K]
        mass = jnp.sum(onehot, 0)
        moved = (onehot.T @ points) / jnp.maximum(mass, 1e-9)[:, None]
        return jnp.where((active & (mass > 0))[:, None], moved, centres)

    def stage(k, carry):
        centres, count, done = carry
        d2, _ = _nearest(points, centres, slots < count)
        d2 = jnp.where(mask, d2, -1.0)
        done = done | (jnp.max(d2) <= r2)
        grow = ~done & (count < k_max)
        new_count = jnp.where(grow, count + 1, count)
        seeded = centres.at[count].set(jnp.where(grow, points[jnp.argmax(d2)], centres[count % k_max]))
        refined = jax.lax.fori_loop(0, cfg.iters, lambda _, c: lloyd(c, new_count), seeded)
        return jnp.where(grow, refined, centres), new_count, done

    centres0 = jnp.zeros((k_max, 3), points.dtype)
    centres, count, _ = jax.lax.fori_loop(0, k_max, stage, (centres0, jnp.int32(1), jnp.bool_(False)))
    return centres + centroid, jnp.where(jnp.any(mask), count, 0)


def keypoints_from_frame(spec: render_lib.RenderSpec, depth: jax.Array, segmentation: jax.Array,
                         cam_pos: jax.Array, cam_mat: jax.Array, geom_masks: jax.Array, cfg: KeypointConfig
                         ) -> Keypoints:
    """Keypoints of M objects from one camera's depth [H, W] and segmentation [H, W] (geom ids,
    -1 background); geom_masks bool [M, G] says which geoms make up each object."""
    points = pixel_points(spec, depth, cam_pos, cam_mat)  # [P, 3]
    seg = segmentation.reshape(-1)
    hit = seg >= 0
    owner = geom_masks[:, jnp.maximum(seg, 0)] & hit[None, :]  # [M, P]

    def one(mask):
        centres, count = adaptive_kmeans(points, mask.astype(jnp.float32), cfg)
        return centres, count

    centres, count = jax.vmap(one)(owner)
    valid = jnp.arange(cfg.max_keypoints)[None, :] < count[:, None]
    return Keypoints(points=centres, valid=valid, count=count.astype(jnp.int32))


def keypoints_from_physics(spec: render_lib.RenderSpec, phys, geom_masks: jax.Array, cfg: KeypointConfig,
                           params: render_lib.RenderParams | None = None, nominal_cam: tuple | None = None
                           ) -> Keypoints:
    """Renders the keypoint camera from a physics state (`envs.physics.PhysState`: geom and camera
    poses) and takes the keypoints. `params` may carry a camera perturbation (the view moves);
    the points are lifted with `nominal_cam` (pos [3], mat [3, 3]; default the model's pose), as
    a camera whose shift nobody measured would be."""
    params = render_lib.default_params(spec) if params is None else params
    frames = render_lib.render(spec, phys.geom_xpos, phys.geom_xmat, phys.cam_xpos, phys.cam_xmat, params)
    cam = spec.cam_ids[0]
    if nominal_cam is None:
        nominal_cam = (phys.cam_xpos.reshape(-1, 3)[cam], phys.cam_xmat.reshape(-1, 3, 3)[cam])
    return keypoints_from_frame(spec, frames.depth[0], frames.segmentation[0], nominal_cam[0], nominal_cam[1],
                                geom_masks, cfg)

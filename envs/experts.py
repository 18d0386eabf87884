"""Scripted experts: pure functions of the simulator state (plus a two-integer expert state).

Because the expert reads only `PhysState`, it can label any state a policy visits (DAgger) and runs
inside the same jitted program as physics and rendering.

The pick-and-place expert grasps one wall of a bowl-like object from above (fingers straddling
the wall, closing radially), lifts, carries the object's origin over the place target, lowers
and releases. Every phase is closed-loop on the current object poses, and a lost grasp sends it
back to the approach phase.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.geometry import mat_to_axis_angle, yaw_of_quat
from envs.physics import PhysState

APPROACH, DESCEND, CLOSE, LIFT, CARRY, LOWER, RELEASE, RETREAT = range(8)
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")


class ExpertState(NamedTuple):
    phase: jax.Array  # int32 []
    timer: jax.Array  # int32 [] steps spent in the current phase


@dataclasses.dataclass(frozen=True)
class PickPlaceConfig:
    grasp_radius_m: float  # object origin -> middle of the grasped wall, horizontally
    grasp_height_m: float  # TCP height above the object origin when grasping
    n_walls: int = 8  # walls around the object, the first at the object's yaw
    approach_height_m: float = 0.10  # above the grasp point before descending
    lift_height_m: float = 0.12  # object origin height above the table while carrying
    release_height_m: float = 0.02  # object origin above the place target's origin when releasing
    close_steps: int = 6  # steps with the gripper closing before lifting
    release_steps: int = 5
    pos_gain: float = 1.0  # action per 5 cm of position error
    rot_gain: float = 1.0  # action per 0.5 rad of orientation error
    pos_tol_m: float = 0.008
    max_phase_steps: int = 80  # a stuck phase restarts from the approach


@dataclasses.dataclass(frozen=True)
class PickPlaceIndex:
    pick_body: int
    place_body: int
    tcp_site: int
    finger_qpos_adr: tuple[int, int]
    robot_base_xy: tuple[float, float]
    table_top_z: float


def expert_init() -> ExpertState:
    return ExpertState(jnp.int32(APPROACH), jnp.int32(0))


def _grasp_frame(cfg: PickPlaceConfig, idx: PickPlaceIndex, phys: PhysState, tcp_y):
    """Grasp point [3] on one wall and the desired TCP rotation [3,3].

    The wall is the one whose normal is closest to the fingers' closing axis at the home pose
    (world y), so the wrist turns at most 22.5 degrees and joint 7 stays clear of its limits;
    of the two such walls, the one nearer the robot.
    """
    center = phys.xpos[idx.pick_body]
    yaw = yaw_of_quat(phys.xquat[idx.pick_body])
    angles = yaw + jnp.arange(cfg.n_walls) * (2 * jnp.pi / cfg.n_walls)
    radials = jnp.stack([jnp.cos(angles), jnp.sin(angles), jnp.zeros_like(angles)], -1)  # (n_walls, 3)
    points = center[:2] + cfg.grasp_radius_m * radials[:, :2]
    to_base = jnp.linalg.norm(points - jnp.asarray(idx.robot_base_xy), axis=-1)
    score = jnp.round(jnp.abs(radials[:, 1]), 3) - 0.01 * to_base
    radial = jax.nn.one_hot(jnp.argmax(score), cfg.n_walls) @ radials  # gather-free select
    grasp = center + cfg.grasp_radius_m * radial + jnp.array([0.0, 0.0, cfg.grasp_height_m])
    # Fingers close along the TCP y axis: align it with the wall normal, with the sign nearer the
    # current orientation (the fingers are symmetric).
    y_axis = radial * jnp.where(jnp.dot(radial, tcp_y) < 0, -1.0, 1.0)
    z_axis = jnp.array([0.0, 0.0, -1.0])
    x_axis = jnp.cross(y_axis, z_axis)
    return grasp, jnp.stack([x_axis, y_axis, z_axis], 1)


def pick_place_action(cfg: PickPlaceConfig, idx: PickPlaceIndex, phys: PhysState, est: ExpertState):
    """One expert step: (LIBERO action [7], next ExpertState)."""
    tcp = phys.site_xpos[idx.tcp_site]
    tcp_rot = phys.site_xmat[idx.tcp_site]
    obj = phys.xpos[idx.pick_body]
    place = phys.xpos[idx.place_body]
    grasp, rot_des = _grasp_frame(cfg, idx, phys, tcp_rot[:, 1])
    lift_z = idx.table_top_z + cfg.lift_height_m
    tcp_minus_obj = tcp - obj

    targets = jnp.stack([
        grasp + jnp.array([0.0, 0.0, cfg.approach_height_m]),  # APPROACH
        grasp,  # DESCEND (only once centred over the wall, see below)
        grasp,  # CLOSE
        jnp.array([tcp[0], tcp[1], lift_z + tcp_minus_obj[2]]),  # LIFT
        jnp.concatenate([place[:2] + tcp_minus_obj[:2], jnp.array([lift_z + tcp_minus_obj[2]])]),  # CARRY
        jnp.concatenate([place[:2] + tcp_minus_obj[:2], place[2:] + cfg.release_height_m + tcp_minus_obj[2:]]),  # LOWER
        tcp,  # RELEASE
        jnp.array([tcp[0], tcp[1], lift_z + 0.08]),  # RETREAT
    ])
    target = targets[est.phase]
    # Descend only while centred over the wall: a finger landing on the rim pushes the bowl away.
    off_centre = jnp.linalg.norm((grasp - tcp)[:2]) > 0.004
    target = jnp.where((est.phase == DESCEND) & off_centre, target.at[2].set(jnp.maximum(tcp[2], grasp[2] + 0.03)), target)
    err = target - tcp
    pos_action = jnp.clip(cfg.pos_gain * err / 0.05, -1.0, 1.0)
    rot_err = mat_to_axis_angle(rot_des @ tcp_rot.T)
    # Hold the grasp orientation only while reaching for the object; afterwards keep what we have.
    rot_action = jnp.where(est.phase <= CLOSE, jnp.clip(cfg.rot_gain * rot_err / 0.5, -1.0, 1.0), 0.0)
    closed = (est.phase >= CLOSE) & (est.phase <= LOWER)
    grip = jnp.where(closed, 1.0, -1.0)

    dist = jnp.linalg.norm(err)
    xy_dist = jnp.linalg.norm(err[:2])
    aligned = jnp.linalg.norm(rot_err) < 0.06
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & aligned,  # APPROACH
        dist < cfg.pos_tol_m,  # DESCEND
        est.timer >= cfg.close_steps,  # CLOSE
        jnp.abs(err[2]) < 0.015,  # LIFT
        xy_dist < cfg.pos_tol_m,  # CARRY
        dist < cfg.pos_tol_m,  # LOWER
        est.timer >= cfg.release_steps,  # RELEASE
        jnp.bool_(False),  # RETREAT (terminal)
    ])[est.phase]
    # A grasp is lost if, after closing, the object has left the fingers.
    grasp_offset = (cfg.grasp_radius_m**2 + cfg.grasp_height_m**2) ** 0.5
    holding = jnp.linalg.norm(tcp - obj) < grasp_offset + 0.03
    lost = (est.phase >= LIFT) & (est.phase <= LOWER) & ~holding
    stuck = (est.timer >= cfg.max_phase_steps) & (est.phase != RETREAT)
    next_phase = jnp.where(lost | stuck, APPROACH, jnp.where(done_phase, est.phase + 1, est.phase))
    next_timer = jnp.where(next_phase == est.phase, est.timer + 1, 0)
    action = jnp.concatenate([pos_action, rot_action, grip[None]]).astype(jnp.float32)
    return action, ExpertState(next_phase.astype(jnp.int32), next_timer.astype(jnp.int32))


# Grasp geometry per pickable object type: (grasp radius, grasp height above the origin).
def _grasp_geometry(obj_type: str) -> tuple[float, float, int]:
    from envs.objects import bowl_wall_centre_radius_m

    table = {"akita_black_bowl": (bowl_wall_centre_radius_m(), 0.035, 8)}
    from arvla_jax.errors import lookup

    return lookup(table, obj_type, "pickable object")


def expert_for_task(env):
    """(config, index, step_fn, init_fn) of the scripted expert for `env.task`."""
    from envs.objects import object_type
    from envs.scene import ROBOT_BASE_POS

    task, info = env.task, env.scene
    radius, height, n_walls = _grasp_geometry(object_type(task.pick))
    cfg = PickPlaceConfig(grasp_radius_m=radius, grasp_height_m=height, n_walls=n_walls)
    idx = PickPlaceIndex(pick_body=env.body[task.pick], place_body=env.body[task.place], tcp_site=info.tcp_site,
                         finger_qpos_adr=tuple(info.finger_qpos_adr),
                         robot_base_xy=(float(ROBOT_BASE_POS[0]), float(ROBOT_BASE_POS[1])),
                         table_top_z=float(info.table_top_z))
    return cfg, idx, pick_place_action, expert_init

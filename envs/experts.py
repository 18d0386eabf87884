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
    """Grasp point [3] on the wall facing the robot and the desired TCP rotation [3,3]."""
    center = phys.xpos[idx.pick_body]
    yaw = yaw_of_quat(phys.xquat[idx.pick_body])
    to_robot = jnp.asarray(idx.robot_base_xy) - center[:2]
    heading = jnp.arctan2(to_robot[1], to_robot[0])
    step = 2 * jnp.pi / cfg.n_walls
    k = jnp.round((heading - yaw) / step)
    wall = yaw + k * step
    radial = jnp.array([jnp.cos(wall), jnp.sin(wall), 0.0])
    grasp = center + cfg.grasp_radius_m * radial + jnp.array([0.0, 0.0, cfg.grasp_height_m])
    # Fingers close along the TCP y axis: align it with the wall normal (either sign: pick the one
    # nearer the current orientation so the wrist never turns more than 90 degrees).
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
        grasp,  # DESCEND
        grasp,  # CLOSE
        jnp.array([tcp[0], tcp[1], lift_z + tcp_minus_obj[2]]),  # LIFT
        jnp.concatenate([place[:2] + tcp_minus_obj[:2], jnp.array([lift_z + tcp_minus_obj[2]])]),  # CARRY
        jnp.concatenate([place[:2] + tcp_minus_obj[:2], place[2:] + cfg.release_height_m + tcp_minus_obj[2:]]),  # LOWER
        tcp,  # RELEASE
        jnp.array([tcp[0], tcp[1], lift_z + 0.08]),  # RETREAT
    ])
    target = targets[est.phase]
    err = target - tcp
    pos_action = jnp.clip(cfg.pos_gain * err / 0.05, -1.0, 1.0)
    rot_err = mat_to_axis_angle(rot_des @ tcp_rot.T)
    # Hold the grasp orientation only while reaching for the object; afterwards keep what we have.
    rot_action = jnp.where(est.phase <= CLOSE, jnp.clip(cfg.rot_gain * rot_err / 0.5, -1.0, 1.0), 0.0)
    closed = (est.phase >= CLOSE) & (est.phase <= LOWER)
    grip = jnp.where(closed, 1.0, -1.0)

    dist = jnp.linalg.norm(err)
    xy_dist = jnp.linalg.norm(err[:2])
    aligned = jnp.linalg.norm(rot_err) < 0.15
    done_phase = jnp.stack([
        (dist < 2 * cfg.pos_tol_m) & aligned,  # APPROACH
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

"""LIBERO's delta end-effector action space realised by damped differential IK.

LIBERO (robosuite OSC_POSE, facts C.7) takes a 7-D action in [-1, 1]:
``(dx, dy, dz, dax, day, daz, gripper)``; 1.0 means 5 cm or 0.5 rad per 20 Hz step, gripper -1 opens
and +1 closes. Here the Cartesian delta is mapped to a joint-space step with the TCP Jacobian
(damped least squares, plus a small null-space pull toward the home posture so the redundant 7th
DoF does not drift), scaled down to respect the Panda's joint speed limits, and the result is sent
to the arm's position servos, which track it during the physics substeps. Gravity is compensated by the bodies' `gravcomp`, so a zero action holds the pose.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp

from envs.physics import PhysState


@dataclasses.dataclass(frozen=True)
class ControllerConfig:
    pos_scale_m: float = 0.05  # metres per unit action per step (robosuite output_max)
    rot_scale_rad: float = 0.5  # radians per unit action per step
    ik_damping: float = 0.05  # damped-least-squares lambda (m / rad)
    nullspace_gain: float = 0.05  # fraction of the home-posture error removed per step, in the null space
    gripper_open_m: float = 0.04  # per-finger opening at action -1
    gripper_closed_m: float = 0.0  # per-finger opening at action +1


@dataclasses.dataclass(frozen=True)
class ArmIndex:
    """Where the arm lives in qpos/qvel/ctrl (static)."""

    arm_qpos_adr: tuple[int, ...]
    arm_dof_adr: tuple[int, ...]
    arm_actuators: tuple[int, ...]
    gripper_actuator: int
    nu: int
    q_min: tuple[float, ...]
    q_max: tuple[float, ...]
    home_qpos: tuple[float, ...]
    max_step_rad: tuple[float, ...]  # joint speed limit x control period (franka_ros dq_max)


def action_to_ctrl(cfg: ControllerConfig, arm: ArmIndex, phys: PhysState, action: jax.Array) -> jax.Array:
    """Maps a LIBERO action [7] to actuator controls [nu] for the next control period."""
    action = jnp.clip(action, -1.0, 1.0)
    twist = jnp.concatenate([action[:3] * cfg.pos_scale_m, action[3:6] * cfg.rot_scale_rad])  # (6,)
    jac = phys.tcp_jac[:, jnp.asarray(arm.arm_dof_adr)]  # (6, 7)
    q = phys.qpos[jnp.asarray(arm.arm_qpos_adr)]  # (7,)
    jjt = jac @ jac.T + (cfg.ik_damping**2) * jnp.eye(6)
    jac_pinv = jac.T @ jnp.linalg.solve(jjt, jnp.eye(6))  # (7, 6)
    dq_task = jac_pinv @ twist
    null = jnp.eye(len(arm.arm_dof_adr)) - jac_pinv @ jac
    dq_null = null @ (cfg.nullspace_gain * (jnp.asarray(arm.home_qpos) - q))
    # Joint speed limits: scale the whole step down (keeps the Cartesian direction) rather than
    # clipping joints one by one.
    dq = dq_task + dq_null
    max_step = jnp.asarray(arm.max_step_rad)
    dq = dq / jnp.maximum(1.0, jnp.max(jnp.abs(dq) / max_step))
    q_target = jnp.clip(q + dq, jnp.asarray(arm.q_min), jnp.asarray(arm.q_max))
    opening = cfg.gripper_open_m + (action[6] + 1.0) * 0.5 * (cfg.gripper_closed_m - cfg.gripper_open_m)
    ctrl = jnp.zeros(arm.nu, jnp.float32)
    ctrl = ctrl.at[jnp.asarray(arm.arm_actuators)].set(q_target)
    return ctrl.at[arm.gripper_actuator].set(opening)


def noop_action(dtype=jnp.float32) -> jax.Array:
    """LIBERO's settle action: no motion, gripper open."""
    return jnp.array([0, 0, 0, 0, 0, 0, -1], dtype)

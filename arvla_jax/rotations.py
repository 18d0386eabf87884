"""6-D rotation actions (Zhou et al., "On the Continuity of Rotation Representations in Neural
Networks", CVPR 2019) and their conversion to and from LIBERO's axis-angle delta.

LIBERO's 7-D action is `(dpos 3, drot 3, gripper 1)` in [-1, 1]; `drot * rot_scale_rad` is a
rotation vector in the world frame that the controller applies to the end effector in one step
(`envs/libero/controller.py`: the twist goes through the TCP Jacobian, whose angular rows are
world-frame), so the step's target orientation is

    R_target = exp([drot * rot_scale]) @ R_ee                    (R_ee from ee_ori, x y z w)

The 10-D `rot6d` action is `(dpos 3, r6 6, gripper 1)` with r6 the first two columns of
R_target, `[R[:, 0]; R[:, 1]]`. Axis-angle of an absolute orientation jumps where its angle
passes pi (the vector flips from about +pi n to -pi n); the 6-D form is continuous everywhere, and
any 6 numbers map back to a rotation by Gram-Schmidt (`rot6d_to_matrix`), so a regressed output is
always a valid orientation. Back to the controller: drot = log(R_target @ R_ee^T) / rot_scale,
clipped to [-1, 1] as the controller clips it.

All functions are jnp, batched over leading axes, and trace under jit.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp
import numpy as np

from envs.errors import ArvlaError, lookup
from envs.geometry import mat_to_axis_angle, quat_to_mat

ROT6D_ACTION_DIM = 10  # dpos 3 + 6-D target orientation + gripper 1
# LIBERO action spaces (ARVLATConfig.action_space) -> (rotation width, action width)
ACTION_SPACES = {"axis_angle": (3, 7), "rot6d": (6, ROT6D_ACTION_DIM)}
ROT_SCALE_RAD = 0.5  # envs.libero.controller.ControllerConfig.rot_scale_rad: radians per unit action


def action_slices(action_space: str) -> tuple[slice, slice, slice]:
    """(position, rotation, gripper) dimensions of a LIBERO action in `action_space`."""
    rot = ACTION_SPACES[action_space][0]
    return slice(0, 3), slice(3, 3 + rot), slice(3 + rot, 4 + rot)


def check_action_space(action_space: str, action_dim: int) -> None:
    """ArvlaError for an unknown action space, or a rot6d policy whose actions are not 10-D."""
    _, width = lookup(ACTION_SPACES, action_space, "action space")
    if action_space != "axis_angle" and action_dim != width:
        raise ArvlaError(f"action_space={action_space!r} has {width}-D actions, not action_dim={action_dim}")


def libero_layout(action_space: str, action_dim: int) -> bool:
    """Whether `action_dim`-wide actions in `action_space` are LIBERO's (position, rotation, gripper);
    axis_angle actions of another width are another robot's (one head, plain loss)."""
    return action_dim == ACTION_SPACES[action_space][1]


def axis_angle_to_matrix(rotvec):
    """Rotation vector `[..., 3]` (axis * angle, rad) -> rotation matrix `[..., 3, 3]` (Rodrigues);
    near angle 0 the series of sin(t)/t and (1 - cos t)/t^2 keeps it exact and differentiable."""
    theta2 = jnp.sum(rotvec * rotvec, axis=-1)[..., None, None]  # [..., 1, 1]
    small = theta2 < 1e-8
    safe2 = jnp.where(small, 1.0, theta2)
    theta = jnp.sqrt(safe2)
    a = jnp.where(small, 1.0 - theta2 / 6.0, jnp.sin(theta) / theta)  # sin(t) / t
    b = jnp.where(small, 0.5 - theta2 / 24.0, (1.0 - jnp.cos(theta)) / safe2)  # (1 - cos t) / t^2
    x, y, z = rotvec[..., 0], rotvec[..., 1], rotvec[..., 2]
    zero = jnp.zeros_like(x)
    skew = jnp.stack([jnp.stack([zero, -z, y], -1), jnp.stack([z, zero, -x], -1),
                      jnp.stack([-y, x, zero], -1)], -2)  # [..., 3, 3]
    eye = jnp.eye(3, dtype=rotvec.dtype)
    return eye + a * skew + b * (skew @ skew)


def matrix_to_rot6d(mat):
    """Rotation matrix `[..., 3, 3]` -> its first two columns `[..., 6]` = (R[:, 0], R[:, 1])."""
    return jnp.concatenate([mat[..., :, 0], mat[..., :, 1]], axis=-1)


def rot6d_to_matrix(r6, eps: float = 1e-8):
    """`[..., 6]` -> rotation matrix `[..., 3, 3]` by Gram-Schmidt: b1 = a1 / |a1|, b2 = the unit
    part of a2 orthogonal to b1, b3 = b1 x b2 (det +1). Exact inverse of `matrix_to_rot6d` on
    rotations; any other input goes to the nearest frame in this construction's sense."""
    a1, a2 = r6[..., :3], r6[..., 3:6]
    b1 = a1 / jnp.maximum(jnp.linalg.norm(a1, axis=-1, keepdims=True), eps)
    a2 = a2 - jnp.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = a2 / jnp.maximum(jnp.linalg.norm(a2, axis=-1, keepdims=True), eps)
    b3 = jnp.cross(b1, b2)
    return jnp.stack([b1, b2, b3], axis=-1)  # columns


def xyzw_to_matrix(ee_ori):
    """End-effector quaternion `[..., 4]` in robosuite's (x, y, z, w) order -> `[..., 3, 3]`."""
    return quat_to_mat(jnp.concatenate([ee_ori[..., 3:], ee_ori[..., :3]], axis=-1))


def delta_to_rot6d(drot, ee_ori, rot_scale: float = ROT_SCALE_RAD):
    """Axis-angle action `drot [..., 3]` (units of `rot_scale` rad) at orientation `ee_ori [..., 4]`
    (x y z w) -> the 6-D target orientation `[..., 6]`."""
    target = axis_angle_to_matrix(drot * rot_scale) @ xyzw_to_matrix(ee_ori)
    return matrix_to_rot6d(target)


def rot6d_to_delta(r6, ee_ori, rot_scale: float = ROT_SCALE_RAD):
    """6-D target orientation `r6 [..., 6]` at `ee_ori [..., 4]` -> the axis-angle action `[..., 3]`
    (units of `rot_scale` rad, not clipped) that turns ee_ori into it: log(R_target R_ee^T)."""
    ee = xyzw_to_matrix(ee_ori)
    delta = rot6d_to_matrix(r6) @ jnp.swapaxes(ee, -1, -2)
    return mat_to_axis_angle(delta) / rot_scale


def actions_to_rot6d(actions, ee_ori, rot_scale: float = ROT_SCALE_RAD):
    """LIBERO actions `[..., 7]` at the orientations they were taken from `[..., 4]` -> `[..., 10]`."""
    r6 = delta_to_rot6d(actions[..., 3:6], ee_ori, rot_scale)
    return jnp.concatenate([actions[..., :3], r6, actions[..., 6:7]], axis=-1)


def rot6d_to_actions(actions10, ee_ori, rot_scale: float = ROT_SCALE_RAD):
    """10-D actions `[..., 10]` at the current orientation `[..., 4]` -> the 7-D LIBERO action the
    env executes, its rotation clipped to [-1, 1] (what the controller does with it anyway)."""
    drot = jnp.clip(rot6d_to_delta(actions10[..., 3:9], ee_ori, rot_scale), -1.0, 1.0)
    return jnp.concatenate([actions10[..., :3], drot, actions10[..., 9:10]], axis=-1)


def rot6d_episodes(episodes) -> list:
    """Demo episodes (`data.Episode`: actions [T, 7], ee_ori [T, 4] x y z w) with their actions in
    the 10-D rot6d form, each step's target orientation from the orientation it was taken at."""
    if not episodes:
        return []
    lengths = [len(ep.actions) for ep in episodes]
    actions = np.concatenate([np.asarray(ep.actions, np.float32) for ep in episodes])  # [sum T, 7]
    ee_ori = np.concatenate([np.asarray(ep.ee_ori, np.float32) for ep in episodes])  # [sum T, 4]
    a10 = np.asarray(actions_to_rot6d(jnp.asarray(actions), jnp.asarray(ee_ori)), np.float32)
    rows = np.split(a10, np.cumsum(lengths)[:-1])
    return [dataclasses.replace(ep, actions=row) for ep, row in zip(episodes, rows)]

"""SO-101 arm: constants, model loading, LeRobot's normalised motor units, JAX kinematics and delta-EE IK.

The model is `robots/so101_mjcf/so101.xml` (facts A.3-A.6). Joint, actuator and LeRobot motor names
are the same six strings, in LeRobot's motor-ID order (facts A.8), which is also the model's qpos and
ctrl order.

Normalised units (LeRobot `MotorNormMode`, facts A.8): the five arm joints use RANGE_M100_100, the
gripper RANGE_0_100. LeRobot maps a motor's calibrated range [min, max] linearly onto [-100, 100]
(or [0, 100]) after clamping to it; in simulation the calibrated range is taken to be the joint's
range in the MJCF. The arm ranges are symmetric, so the midpoint 0 rad is 0 and the range ends are
-100 / +100; the gripper's -10 deg (jaws pressed shut) is 0 and its +100 deg (wide open) is 100. A
real arm's calibration puts its ends elsewhere, so these numbers match a real arm's only up to its
calibration.

Kinematics: `forward_kinematics` is the chain of facts A.3 in jnp (every joint a hinge about its
body's local z), ending at the `gripperframe` TCP site (A.4), whose x axis is the approach direction
(from the wrist toward the jaw tips). `ik_step` is the end-effector delta mode: one damped
least-squares step from a TCP position delta, a pitch delta and an optional roll delta to the five
arm joint targets. Functions here take ONE arm configuration; callers `jit` / `vmap` them.
"""

from __future__ import annotations

import dataclasses
import pathlib
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError

SO101_XML = pathlib.Path(__file__).resolve().parents[2] / "robots" / "so101_mjcf" / "so101.xml"

# LeRobot motor names, motor IDs 1..6 (facts A.8) = MJCF joint and actuator names.
JOINT_NAMES = ("shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper")
ARM_JOINT_NAMES = JOINT_NAMES[:5]

# Joint ranges in radians (facts A.3), [6, 2] = (low, high) per joint.
JOINT_RANGES_RAD = np.array([
    (-1.91986, 1.91986),  # shoulder_pan, +-110 deg
    (-1.7453293, 1.7453293),  # shoulder_lift, +-100 deg
    (-1.69, 1.69),  # elbow_flex, +-96.8 deg
    (-1.658063, 1.658063),  # wrist_flex, +-95 deg
    (-2.7438473, 2.7438473),  # wrist_roll, +-157.2 deg
    (-0.174533, 1.7453292),  # gripper, -10 .. +100 deg
])

# Servo model (facts A.5, menagerie class sts3215).
SERVO_KP = 998.22  # N m / rad
SERVO_KV = 2.731  # N m s / rad
SERVO_FORCE_LIMIT_NM = 2.94  # 30 kg cm, the 12 V STS3215 stall torque (facts A.6)
# Actuator ctrlranges as in the menagerie file: wrist_roll's is asymmetric (its joint is +-2.7438).
CTRL_RANGES_RAD = np.array([
    (-1.91986, 1.91986),
    (-1.74533, 1.74533),
    (-1.69, 1.69),
    (-1.65806, 1.65806),
    (-2.74385, 2.84121),
    (-0.17453, 1.74533),
])

# Home: TCP 27 cm in front of the base, 11 cm up, pitched 57 deg down, elbow bent, jaws closed.
HOME_QPOS_RAD = np.array([0.0, -0.5, 0.5, 1.0, 0.0, 0.0])

# LeRobot normalised ranges per joint: RANGE_M100_100 for the arm, RANGE_0_100 for the gripper.
NORM_RANGES = np.array([(-100.0, 100.0)] * 5 + [(0.0, 100.0)])

# Kinematic chain (facts A.3): per arm joint, its body's pos (m) and quat (w x y z, as written) in
# the parent body. The TCP site `gripperframe` on body `gripper` (facts A.4).
_CHAIN_POS_M = np.array([
    (0.0388353, 0.0, 0.0624),
    (-0.0303992, -0.0182778, -0.0542),
    (-0.11257, -0.028, 0.0),
    (-0.1349, 0.0052, 0.0),
    (0.0, -0.0611, 0.0181),
])
_CHAIN_QUAT = np.array([
    (0.0, 0.0, -1.0, 0.0),
    (1.0, -1.0, -1.0, -1.0),
    (1.0, 0.0, 0.0, 1.0),
    (1.0, 0.0, 0.0, -1.0),
    (0.0172091, -0.0172091, 0.706897, 0.706897),
])
_TCP_POS_M = np.array([0.012, -0.000218, -0.098127])
_TCP_QUAT = np.array([1.0, 0.0, 1.0, 0.0])


def _quat_to_mat_np(q: np.ndarray) -> np.ndarray:
    w, x, y, z = q / np.linalg.norm(q)
    return np.array([
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ])


_CHAIN_ROT = np.stack([_quat_to_mat_np(q) for q in _CHAIN_QUAT])  # (5, 3, 3)
_TCP_ROT = _quat_to_mat_np(_TCP_QUAT)


def load_model() -> mujoco.MjModel:
    """The SO-101 MjModel (6 hinge joints, 6 position servos, site `gripperframe`, camera `wrist_cam`)."""
    return mujoco.MjModel.from_xml_path(str(SO101_XML))


def _checked(x, size: int, name: str, labels: tuple[str, ...] | None = None) -> jax.Array:
    """`x` as a float jax array of shape [..., size]; ArvlaError on a wrong shape or (concrete) NaN/inf."""
    x = jnp.asarray(x)
    if not jnp.issubdtype(x.dtype, jnp.floating):
        x = x.astype(jnp.float32)
    if x.ndim == 0 or x.shape[-1] != size:
        what = f" ({', '.join(labels)})" if labels else ""
        raise ArvlaError(f"{name} must have shape [..., {size}]{what}; got shape {tuple(x.shape)}")
    # Under jit the values are unknown: only the shape can be checked there.
    if not isinstance(x, jax.core.Tracer):
        bad = ~np.isfinite(np.asarray(x))
        if bad.any():
            where = sorted({int(i) for i in np.argwhere(bad)[:, -1]})
            named = [labels[i] for i in where] if labels else where
            raise ArvlaError(f"{name} has NaN/inf in {named} (shape {tuple(x.shape)})")
    return x


def _checked_scalar(x, name: str, dtype) -> jax.Array:
    """`x` as a [1] array of `dtype`; ArvlaError unless it is a single (concrete: finite) number."""
    x = jnp.asarray(x, dtype)
    if x.size != 1 or x.ndim > 1:
        raise ArvlaError(f"{name} must be a scalar; got shape {tuple(x.shape)}")
    return _checked(jnp.reshape(x, (1,)), 1, name)


def rad_to_normalized(q_rad) -> jax.Array:
    """Joint angles [..., 6] (rad, JOINT_NAMES order) -> LeRobot units [..., 6].

    Arm joints: -100 at the range's low end, 0 at its midpoint (0 rad), +100 at the high end.
    Gripper: 0 at -10 deg (closed), 100 at +100 deg (open). Angles outside the range are clamped to
    it first, as LeRobot's MotorsBus does with raw positions.
    """
    q = _checked(q_rad, 6, "q_rad", JOINT_NAMES)
    lo, hi = jnp.asarray(JOINT_RANGES_RAD[:, 0], q.dtype), jnp.asarray(JOINT_RANGES_RAD[:, 1], q.dtype)
    n_lo, n_hi = jnp.asarray(NORM_RANGES[:, 0], q.dtype), jnp.asarray(NORM_RANGES[:, 1], q.dtype)
    return n_lo + (jnp.clip(q, lo, hi) - lo) / (hi - lo) * (n_hi - n_lo)


def normalized_to_rad(values) -> jax.Array:
    """LeRobot units [..., 6] (arm -100..100, gripper 0..100) -> joint angles [..., 6] in rad.

    The inverse of `rad_to_normalized`; values outside the normalised ranges are clamped, as
    LeRobot's unnormalise step does.
    """
    v = _checked(values, 6, "values", JOINT_NAMES)
    lo, hi = jnp.asarray(JOINT_RANGES_RAD[:, 0], v.dtype), jnp.asarray(JOINT_RANGES_RAD[:, 1], v.dtype)
    n_lo, n_hi = jnp.asarray(NORM_RANGES[:, 0], v.dtype), jnp.asarray(NORM_RANGES[:, 1], v.dtype)
    return lo + (jnp.clip(v, n_lo, n_hi) - n_lo) / (n_hi - n_lo) * (hi - lo)


class ArmKinematics(NamedTuple):
    """Forward kinematics of one arm configuration, in the base frame."""

    joint_pos: jax.Array  # (5, 3) joint origins, m
    joint_axis: jax.Array  # (5, 3) unit hinge axes
    tcp_pos: jax.Array  # (3,) gripperframe position, m
    tcp_rot: jax.Array  # (3, 3) gripperframe orientation; column 0 = approach direction


def _rot_z(angle: jax.Array) -> jax.Array:
    c, s = jnp.cos(angle), jnp.sin(angle)
    zero, one = jnp.zeros_like(angle), jnp.ones_like(angle)
    return jnp.stack([jnp.stack([c, -s, zero]), jnp.stack([s, c, zero]), jnp.stack([zero, zero, one])])


def forward_kinematics(q_arm) -> ArmKinematics:
    """TCP pose and joint frames for arm joints q_arm [5] (rad; the gripper joint does not move the TCP)."""
    q = _checked(q_arm, 5, "q_arm", ARM_JOINT_NAMES)
    if q.ndim != 1:
        raise ArvlaError(f"q_arm must be one configuration of shape [5]; got {tuple(q.shape)} (vmap for batches)")
    rot = jnp.eye(3, dtype=q.dtype)
    pos = jnp.zeros(3, q.dtype)
    joint_pos, joint_axis = [], []
    for i in range(5):  # unrolled at trace time
        pos = pos + rot @ jnp.asarray(_CHAIN_POS_M[i], q.dtype)
        rot = rot @ jnp.asarray(_CHAIN_ROT[i], q.dtype)
        joint_pos.append(pos)
        joint_axis.append(rot[:, 2])
        rot = rot @ _rot_z(q[i])
    tcp_pos = pos + rot @ jnp.asarray(_TCP_POS_M, q.dtype)
    tcp_rot = rot @ jnp.asarray(_TCP_ROT, q.dtype)
    return ArmKinematics(jnp.stack(joint_pos), jnp.stack(joint_axis), tcp_pos, tcp_rot)


def tcp_jacobian(kin: ArmKinematics) -> tuple[jax.Array, jax.Array]:
    """Geometric TCP Jacobian of the arm joints: (linear [3, 5] m/rad, angular [3, 5] rad/rad), base frame."""
    jac_pos = jnp.cross(kin.joint_axis, kin.tcp_pos[None, :] - kin.joint_pos).T  # (3, 5)
    return jac_pos, kin.joint_axis.T


def _pitch_axis(kin: ArmKinematics) -> jax.Array:
    # shoulder_lift, elbow_flex and wrist_flex share this horizontal axis; rotating about it tips the
    # approach direction downward.
    return kin.joint_axis[1]


def tcp_pitch_rad(kin: ArmKinematics) -> jax.Array:
    """Pitch of the approach direction below the horizontal, in the arm's vertical plane: 0 level,
    +pi/2 straight down, -pi/2 straight up. []"""
    approach = kin.tcp_rot[:, 0]
    radial = jnp.cross(_pitch_axis(kin), jnp.array([0.0, 0.0, 1.0], approach.dtype))
    return jnp.arctan2(-approach[2], approach @ radial)


@dataclasses.dataclass(frozen=True)
class IKConfig:
    damping_m: float = 0.005  # damped-least-squares lambda (m); only matters near singular poses
    rot_weight_m: float = 0.1  # metres of position error that 1 rad of pitch/roll error counts as
    # Largest joint step per call: STS3215 no-load speed ~0.16 s / 60 deg at 12 V (facts A.6,
    # secondary source) = 6.5 rad/s, i.e. ~0.33 rad per 50 ms control period.
    max_step_rad: float = 0.3


def ik_step(cfg: IKConfig, q_arm, dpos_m, dpitch_rad=0.0, droll_rad=0.0) -> jax.Array:
    """One damped least-squares step of the end-effector delta mode.

    q_arm [5] (rad) is the current arm configuration; dpos_m [3] the desired TCP displacement in the
    base frame; dpitch_rad [] the desired change of `tcp_pitch_rad` (+ tips the jaws down); droll_rad []
    a rotation about the approach direction (right-handed about gripperframe x). Returns the arm
    joint targets [5] (rad): q_arm plus the step, scaled down as a whole so that no joint moves more
    than cfg.max_step_rad, then clipped to the joint ranges. Pure and jit-able; the five task rows
    (3 position, pitch, roll) make the 5-DoF problem square, and the damping keeps it bounded at the
    stretched-arm and wrist singularities.
    """
    q = _checked(q_arm, 5, "q_arm", ARM_JOINT_NAMES)
    dpos = _checked(dpos_m, 3, "dpos_m", ("dx", "dy", "dz"))
    dpitch = _checked_scalar(dpitch_rad, "dpitch_rad", q.dtype)
    droll = _checked_scalar(droll_rad, "droll_rad", q.dtype)
    if q.ndim != 1 or dpos.ndim != 1:
        raise ArvlaError(f"ik_step takes one configuration: q_arm [5], dpos_m [3]; got {q.shape}, {dpos.shape}")
    kin = forward_kinematics(q)
    jac_pos, jac_rot = tcp_jacobian(kin)
    approach = kin.tcp_rot[:, 0]
    jac = jnp.concatenate([
        jac_pos,
        cfg.rot_weight_m * (_pitch_axis(kin) @ jac_rot)[None, :],
        cfg.rot_weight_m * (approach @ jac_rot)[None, :],
    ])  # (5 task rows, 5 joints)
    task_err = jnp.concatenate([dpos, cfg.rot_weight_m * dpitch, cfg.rot_weight_m * droll])  # (5,)
    # A huge finite delta (1e38 m) would overflow the solve into inf / inf = NaN targets; the step is
    # scaled down to max_step_rad anyway, so solve for a copy divided by `scale` and scale after
    # (`scale` <= 1e30: XLA divides by multiplying with the reciprocal, and 1 / 1e38 flushes to 0).
    # Deltas within 1 m / 1 rad take the unscaled path, unchanged to the bit.
    big = jnp.finfo(q.dtype).max
    task_err = jnp.clip(task_err, -big, big)
    scale = jnp.clip(jnp.max(jnp.abs(task_err)), 1.0, 1e30)
    jjt = jac @ jac.T + (cfg.damping_m**2) * jnp.eye(5, dtype=q.dtype)
    dq = jac.T @ jnp.linalg.solve(jjt, task_err / scale)
    largest = jnp.max(jnp.abs(dq))
    dq = jnp.where(scale > 1.0, dq * jnp.minimum(scale, cfg.max_step_rad / jnp.maximum(largest, 1e-30)),
                   dq / jnp.maximum(1.0, largest / cfg.max_step_rad))
    lo = jnp.asarray(JOINT_RANGES_RAD[:5, 0], q.dtype)
    hi = jnp.asarray(JOINT_RANGES_RAD[:5, 1], q.dtype)
    return jnp.clip(q + dq, lo, hi)

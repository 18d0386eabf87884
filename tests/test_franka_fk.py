"""Panda MJCF kinematics against an independent float64 NumPy modified-DH chain (facts B.1)."""

from __future__ import annotations

import pathlib

import mujoco
import numpy as np
import pytest

PANDA_XML = pathlib.Path(__file__).resolve().parents[1] / "robots" / "franka_mjcf" / "panda.xml"

# Modified (Craig) DH rows (a_m, d_m, alpha_rad) for joints 1..7, then the flange (theta = 0).
DH_ROWS = (
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -np.pi / 2),
    (0.0, 0.316, np.pi / 2),
    (0.0825, 0.0, np.pi / 2),
    (-0.0825, 0.384, -np.pi / 2),
    (0.0, 0.0, np.pi / 2),
    (0.088, 0.0, np.pi / 2),
)
FLANGE_D_M = 0.107
HAND_YAW_RAD = -np.pi / 4
TCP_OFFSET_M = 0.1034

Q_MIN = np.array([-2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973])
Q_MAX = np.array([2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973])
LIBERO_INIT_Q = np.array([0.0, -0.161037389, 0.0, -2.44459747, 0.0, 2.2267522, np.pi / 4])
MENAGERIE_HOME_Q = np.array([0.0, 0.0, 0.0, -1.57079, 0.0, 1.57079, -0.7853])


def _rot_x(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[1, 0, 0, 0], [0, c, -s, 0], [0, s, c, 0], [0, 0, 0, 1.0]])


def _rot_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def _trans(x: float, y: float, z: float) -> np.ndarray:
    t = np.eye(4)
    t[:3, 3] = (x, y, z)
    return t


def dh_flange(q: np.ndarray) -> np.ndarray:
    """Flange pose in the link0 frame, [4, 4], from the modified-DH table; q: [7]."""
    pose = np.eye(4)
    for (a, d, alpha), theta in zip(DH_ROWS, q):
        pose = pose @ _rot_x(alpha) @ _trans(a, 0, 0) @ _rot_z(theta) @ _trans(0, 0, d)
    return pose @ _trans(0, 0, FLANGE_D_M)


def dh_tcp(q: np.ndarray) -> np.ndarray:
    """TCP pose in the link0 frame, [4, 4]: flange, hand turned -pi/4 about z, 0.1034 m along z."""
    return dh_flange(q) @ _rot_z(HAND_YAW_RAD) @ _trans(0, 0, TCP_OFFSET_M)


@pytest.fixture(scope="module")
def panda():
    model = mujoco.MjModel.from_xml_path(str(PANDA_XML))
    return model, mujoco.MjData(model)


def _mj_tcp(model, data, q):
    data.qpos[:7] = q
    mujoco.mj_kinematics(model, data)
    return data.site("tcp").xpos.copy(), data.site("tcp").xmat.reshape(3, 3).copy()


def _rotation_error_rad(r1: np.ndarray, r2: np.ndarray) -> float:
    cos = (np.trace(r1.T @ r2) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def test_model_structure(panda):
    model, _ = panda
    assert model.nq == 9 and model.nu == 8
    for i in range(1, 8):
        assert model.joint(f"joint{i}").type == mujoco.mjtJoint.mjJNT_HINGE
        assert model.actuator(f"actuator{i}").trnid[0] == model.joint(f"joint{i}").id
    np.testing.assert_allclose(model.jnt_range[:7, 0], Q_MIN)
    np.testing.assert_allclose(model.jnt_range[:7, 1], Q_MAX)
    assert model.actuator("gripper").trntype == mujoco.mjtTrn.mjTRN_TENDON
    np.testing.assert_allclose(model.actuator("gripper").ctrlrange, [0.0, 0.04])
    # facts B.2: links 1-7 16.06 kg, with link0, hand and fingers 17.45 kg
    assert abs(model.body_mass.sum() - 17.45) < 0.01
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert model.nmat >= 1
    assert model.geom_type[model.geom("left_finger_pad").id] == mujoco.mjtGeom.mjGEOM_BOX
    assert model.geom_type[model.geom("right_finger_pad").id] == mujoco.mjtGeom.mjGEOM_BOX


def test_random_configurations_match_dh(panda):
    model, data = panda
    rng = np.random.default_rng(0)
    worst_pos_m, worst_rot_rad = 0.0, 0.0
    for _ in range(100):
        q = rng.uniform(Q_MIN, Q_MAX)
        pos, rot = _mj_tcp(model, data, q)
        ref = dh_tcp(q)
        worst_pos_m = max(worst_pos_m, float(np.linalg.norm(pos - ref[:3, 3])))
        worst_rot_rad = max(worst_rot_rad, _rotation_error_rad(rot, ref[:3, :3]))
    assert worst_pos_m <= 1e-3, worst_pos_m
    assert worst_rot_rad <= 1e-3, worst_rot_rad
    # the two chains are the same transforms, so in practice they agree to rounding
    assert worst_pos_m < 1e-6


def test_known_poses(panda):
    model, data = panda
    # q = 0: flange at (0.088, 0, 0.926), facing down (facts B.2)
    flange = dh_flange(np.zeros(7))
    np.testing.assert_allclose(flange[:3, 3], [0.088, 0.0, 0.926], atol=1e-9)
    np.testing.assert_allclose(flange[:3, 2], [0.0, 0.0, -1.0], atol=1e-9)
    pos, rot = _mj_tcp(model, data, np.zeros(7))
    np.testing.assert_allclose(data.body("hand").xpos, [0.088, 0.0, 0.926], atol=1e-6)
    np.testing.assert_allclose(pos, [0.088, 0.0, 0.926 - 0.1034], atol=1e-6)
    np.testing.assert_allclose(rot[:, 2], [0.0, 0.0, -1.0], atol=1e-6)

    # menagerie home: flange (0.5545, 0, 0.6245), TCP (0.5545, 0, 0.521)
    pos, _ = _mj_tcp(model, data, MENAGERIE_HOME_Q)
    np.testing.assert_allclose(data.body("hand").xpos, [0.5545, 0.0, 0.6245], atol=1e-3)
    np.testing.assert_allclose(pos, [0.5545, 0.0, 0.521], atol=1e-3)
    np.testing.assert_allclose(dh_flange(MENAGERIE_HOME_Q)[:3, 3], [0.5545, 0.0, 0.6245], atol=1e-3)

    # LIBERO init_qpos: flange (0.457, 0, 0.358), hand pointing (nearly) straight down
    pos, rot = _mj_tcp(model, data, LIBERO_INIT_Q)
    np.testing.assert_allclose(data.body("hand").xpos, [0.457, 0.0, 0.358], atol=1e-3)
    np.testing.assert_allclose(dh_flange(LIBERO_INIT_Q)[:3, 3], [0.457, 0.0, 0.358], atol=1e-3)
    assert rot[2, 2] < -0.99


def test_fingers_and_camera(panda):
    model, data = panda
    data.qpos[:] = 0.0
    data.qpos[7:9] = 0.03
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    hand_rot = data.body("hand").xmat.reshape(3, 3)
    hand_pos = data.body("hand").xpos
    left = hand_rot.T @ (data.geom("left_finger_pad").xpos - hand_pos)
    right = hand_rot.T @ (data.geom("right_finger_pad").xpos - hand_pos)
    # pads centred on the TCP height, sliding along +-hand y, inner faces 2 * q apart
    np.testing.assert_allclose(left, [0.0, 0.03 + 0.004, 0.1034], atol=1e-9)
    np.testing.assert_allclose(right, [0.0, -(0.03 + 0.004), 0.1034], atol=1e-9)
    # wrist camera looks along hand +z (a MuJoCo camera looks along its own -z)
    cam_rot = data.cam("eye_in_hand").xmat.reshape(3, 3)
    np.testing.assert_allclose(-cam_rot[:, 2], hand_rot[:, 2], atol=1e-6)
    assert model.cam_fovy[model.camera("eye_in_hand").id] == pytest.approx(75.0)
    # the TCP is in front of the camera and inside its vertical field of view
    tcp_in_cam = cam_rot.T @ (data.site("tcp").xpos - data.cam("eye_in_hand").xpos)
    assert tcp_in_cam[2] < 0
    assert abs(np.degrees(np.arctan2(tcp_in_cam[1], -tcp_in_cam[2]))) < 37.5

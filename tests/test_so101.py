"""SO-101 MJCF and envs.so101.robot: kinematics against a float64 NumPy chain (facts A.3/A.4), model
structure (A.3-A.5), LeRobot normalisation (A.8), the delta-EE IK step, and holding a pose."""

from __future__ import annotations

import itertools

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from envs.errors import ArvlaError
from envs.so101 import robot as so101

NAMES = ["shoulder_pan", "shoulder_lift", "elbow_flex", "wrist_flex", "wrist_roll", "gripper"]

# Facts A.3, written out again here so the reference does not share code with envs/so101/robot.py:
# (pos in parent m, quat w x y z as written) per arm joint body; joint = hinge about local z.
CHAIN = (
    ((0.0388353, 0.0, 0.0624), (0.0, 0.0, -1.0, 0.0)),
    ((-0.0303992, -0.0182778, -0.0542), (1.0, -1.0, -1.0, -1.0)),
    ((-0.11257, -0.028, 0.0), (1.0, 0.0, 0.0, 1.0)),
    ((-0.1349, 0.0052, 0.0), (1.0, 0.0, 0.0, -1.0)),
    ((0.0, -0.0611, 0.0181), (0.0172091, -0.0172091, 0.706897, 0.706897)),
)
JAW = ((0.0202, 0.0188, -0.0234), (1.0, 1.0, 0.0, 0.0))
TCP = ((0.012, -0.000218, -0.098127), (1.0, 0.0, 1.0, 0.0))  # facts A.4
Q_MIN = np.array([-1.91986, -1.7453293, -1.69, -1.658063, -2.7438473, -0.174533])
Q_MAX = np.array([1.91986, 1.7453293, 1.69, 1.658063, 2.7438473, 1.7453292])
CTRL_MIN = np.array([-1.91986, -1.74533, -1.69, -1.65806, -2.74385, -0.17453])
CTRL_MAX = np.array([1.91986, 1.74533, 1.69, 1.65806, 2.84121, 1.74533])
MASSES = {"base": 0.147, "shoulder": 0.100006, "upper_arm": 0.103, "lower_arm": 0.104, "wrist": 0.079,
          "gripper": 0.087, "camera_mount": 0.012, "moving_jaw_so101_v1": 0.012}


def _quat_mat(q) -> np.ndarray:
    w, x, y, z = np.asarray(q, np.float64) / np.linalg.norm(q)
    return np.array([
        [w * w + x * x - y * y - z * z, 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), w * w - x * x + y * y - z * z, 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), w * w - x * x - y * y + z * z],
    ])


def _pose(pos, quat) -> np.ndarray:
    t = np.eye(4)
    t[:3, :3] = _quat_mat(quat)
    t[:3, 3] = pos
    return t


def _hinge_z(angle: float) -> np.ndarray:
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, -s, 0, 0], [s, c, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1.0]])


def ref_frames(q: np.ndarray) -> dict[str, np.ndarray]:
    """Float64 NumPy forward kinematics from the chain table: joint frames (before rotation), jaw
    frame and TCP, each [4, 4] in the base frame; q [>= 5] (and q[5] for the jaw)."""
    pose, frames = np.eye(4), {}
    for name, (pos, quat), angle in zip(NAMES, CHAIN, q):
        pose = pose @ _pose(pos, quat)
        frames[name] = pose
        pose = pose @ _hinge_z(angle)
    frames["tcp"] = pose @ _pose(*TCP)
    frames["jaw"] = pose @ _pose(*JAW)
    return frames


def _rotation_error_rad(r1: np.ndarray, r2: np.ndarray) -> float:
    return float(np.arccos(np.clip((np.trace(r1.T @ r2) - 1.0) / 2.0, -1.0, 1.0)))


@pytest.fixture(scope="module")
def arm():
    model = so101.load_model()
    return model, mujoco.MjData(model)


def _mj_tcp(model, data, q):
    data.qpos[: len(q)] = q
    mujoco.mj_kinematics(model, data)
    site = data.site("gripperframe")
    return site.xpos.copy(), site.xmat.reshape(3, 3).copy()


# (a) kinematics ------------------------------------------------------------------------------

def test_tcp_matches_numpy_chain_on_random_configurations(arm):
    model, data = arm
    rng = np.random.default_rng(0)
    worst_pos_m = worst_rot_rad = worst_jaw_m = 0.0
    for _ in range(100):
        q = rng.uniform(Q_MIN, Q_MAX)
        pos, rot = _mj_tcp(model, data, q)
        ref = ref_frames(q)
        worst_pos_m = max(worst_pos_m, float(np.linalg.norm(pos - ref["tcp"][:3, 3])))
        worst_rot_rad = max(worst_rot_rad, _rotation_error_rad(rot, ref["tcp"][:3, :3]))
        worst_jaw_m = max(worst_jaw_m, float(np.linalg.norm(data.xanchor[5] - ref["jaw"][:3, 3])))
    assert worst_pos_m <= 1e-3, worst_pos_m
    assert worst_rot_rad <= 1e-3, worst_rot_rad
    # the same transforms, so in practice the two agree to rounding
    assert worst_pos_m < 1e-9 and worst_rot_rad < 1e-6 and worst_jaw_m < 1e-9


def test_zero_pose_matches_facts(arm):
    model, data = arm
    _mj_tcp(model, data, np.zeros(6))
    # facts A.3 [computed]: joint origins and axes in the base frame at q = 0
    origins = [(0.0388, 0, 0.0624), (0.0692, -0.0183, 0.1166), (0.0972, -0.0183, 0.2292),
               (0.2321, -0.0183, 0.2344), (0.2932, -0.0002, 0.2344), (0.3166, 0.0176, 0.2555)]
    axes = [(0, 0, -1), (0, 1, 0), (0, 1, 0), (0, 1, 0), (-1, 0, 0), (0, -1, -0.05)]
    for j, name in enumerate(NAMES):
        jid = model.joint(name).id
        np.testing.assert_allclose(data.xanchor[jid], origins[j], atol=1e-4, err_msg=name)
        np.testing.assert_allclose(data.xaxis[jid], axes[j], atol=2e-3, err_msg=name)
    # facts A.4: gripperframe at (0.391, -0.001, 0.246); the chain is an "L" (A.7 link lengths)
    np.testing.assert_allclose(data.site("gripperframe").xpos, [0.391, -0.001, 0.246], atol=1e-3)
    anchors = data.xanchor[:4]
    np.testing.assert_allclose(np.linalg.norm(np.diff(anchors[1:], axis=0), axis=1), [0.116, 0.135], atol=1e-3)
    assert np.linalg.norm(data.site("gripperframe").xpos - anchors[3]) == pytest.approx(0.161, abs=1e-3)
    np.testing.assert_allclose(data.site("baseframe").xpos, 0.0, atol=1e-12)


def test_jax_kinematics_matches_mujoco(arm):
    model, data = arm
    rng = np.random.default_rng(1)
    fk = jax.jit(lambda q: (so101.forward_kinematics(q), so101.tcp_jacobian(so101.forward_kinematics(q))))
    sid = model.site("gripperframe").id
    jac_pos, jac_rot = np.zeros((3, 6)), np.zeros((3, 6))
    for _ in range(20):
        q = rng.uniform(Q_MIN, Q_MAX)
        kin, (jp, jr) = fk(jnp.asarray(q[:5], jnp.float32))
        pos, rot = _mj_tcp(model, data, q)
        mujoco.mj_comPos(model, data)  # mj_jacSite reads the com-based dof frames
        mujoco.mj_jacSite(model, data, jac_pos, jac_rot, sid)
        np.testing.assert_allclose(kin.tcp_pos, pos, atol=1e-5)  # float32 chain vs float64 MuJoCo
        np.testing.assert_allclose(kin.tcp_rot, rot, atol=1e-5)
        np.testing.assert_allclose(kin.joint_pos, data.xanchor[:5], atol=1e-5)
        np.testing.assert_allclose(jp, jac_pos[:, :5], atol=1e-5)
        np.testing.assert_allclose(jr, jac_rot[:, :5], atol=1e-5)
        # the three pitch joints share one axis, so pitch = their sum (wrapped to (-pi, pi])
        pitch_sum = np.angle(np.exp(1j * (q[1] + q[2] + q[3])))
        assert float(so101.tcp_pitch_rad(kin)) == pytest.approx(pitch_sum, abs=1e-4)


# (b) structure ------------------------------------------------------------------------------

def test_model_joints_actuators_and_dynamics(arm):
    model, _ = arm
    assert model.nq == model.nv == model.njnt == model.nu == 6
    assert [model.joint(i).name for i in range(6)] == NAMES == list(so101.JOINT_NAMES)
    assert [model.actuator(i).name for i in range(6)] == NAMES
    assert np.all(model.jnt_type == mujoco.mjtJoint.mjJNT_HINGE)
    np.testing.assert_allclose(model.jnt_range, np.stack([Q_MIN, Q_MAX], 1))
    np.testing.assert_allclose(so101.JOINT_RANGES_RAD, model.jnt_range)
    np.testing.assert_allclose(model.actuator_ctrlrange, np.stack([CTRL_MIN, CTRL_MAX], 1))
    np.testing.assert_allclose(so101.CTRL_RANGES_RAD, model.actuator_ctrlrange)
    for i, name in enumerate(NAMES):
        assert model.actuator_trntype[i] == mujoco.mjtTrn.mjTRN_JOINT
        assert model.actuator_trnid[i, 0] == model.joint(name).id
    # STS3215 position servo (facts A.5): force = kp (ctrl - q) - kv qdot, clipped at +-2.94 N m
    np.testing.assert_allclose(model.actuator_gainprm[:, 0], 998.22)
    np.testing.assert_allclose(model.actuator_biasprm[:, :3], [[0.0, -998.22, -2.731]] * 6)
    assert np.all(model.actuator_forcelimited)
    np.testing.assert_allclose(model.actuator_forcerange, [[-2.94, 2.94]] * 6)
    np.testing.assert_allclose(model.dof_damping, 0.60)
    np.testing.assert_allclose(model.dof_frictionloss, 0.052)
    np.testing.assert_allclose(model.dof_armature, 0.028)
    for body, mass in MASSES.items():
        assert model.body(body).mass[0] == pytest.approx(mass, abs=1e-9), body
    assert model.body_mass.sum() == pytest.approx(0.644006, abs=1e-6)  # facts A.3 totals
    np.testing.assert_allclose(model.body("upper_arm").ipos, [-0.08985, -0.00838, 0.01841])
    np.testing.assert_allclose(model.body("moving_jaw_so101_v1").ipos, [-0.00158, -0.03002, 0.01928])
    assert model.opt.timestep == 0.005 and model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    np.testing.assert_allclose(so101.HOME_QPOS_RAD, np.clip(so101.HOME_QPOS_RAD, Q_MIN, Q_MAX))


def test_geoms_primitive_and_no_self_collision(arm):
    model, _ = arm
    assert model.nmat >= 1
    primitives = {mujoco.mjtGeom.mjGEOM_BOX, mujoco.mjtGeom.mjGEOM_SPHERE, mujoco.mjtGeom.mjGEOM_CAPSULE}
    assert all(mujoco.mjtGeom(t) in primitives for t in model.geom_type)
    colliding = [g for g in range(model.ngeom) if model.geom_contype[g] or model.geom_conaffinity[g]]
    assert all(model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX for g in colliding)  # no box-cylinder in mjx
    # every moving body has a collision geom
    assert {model.body(model.geom_bodyid[g]).name for g in colliding} == set(MASSES) - {"camera_mount"}
    for a, b in itertools.combinations(range(model.ngeom), 2):
        mask = (model.geom_contype[a] & model.geom_conaffinity[b]) | (model.geom_contype[b] & model.geom_conaffinity[a])
        assert mask == 0, (model.geom(a).name, model.geom(b).name)
    # ...but each collision geom touches a scene geom with MuJoCo's default contype = conaffinity = 1
    assert all(model.geom_conaffinity[g] & 1 for g in colliding)
    for pad in ("fixed_jaw_pad", "moving_jaw_pad"):
        g = model.geom(pad).id
        assert model.geom_condim[g] == 6 and model.geom_priority[g] == 1
        np.testing.assert_allclose(model.geom_friction[g], [1.0, 5e-3, 5e-4])


def test_jaw_pads_straddle_tcp_and_open_with_positive_q(arm):
    model, data = arm

    def pad_gap(q_grip):
        data.qpos[:] = 0.0
        data.qpos[5] = q_grip
        mujoco.mj_kinematics(model, data)
        rot = data.site("gripperframe").xmat.reshape(3, 3)
        fixed = rot.T @ (data.geom("fixed_jaw_pad").xpos - data.site("gripperframe").xpos)
        moving = rot.T @ (data.geom("moving_jaw_pad").xpos - data.site("gripperframe").xpos)
        return fixed, moving

    fixed, moving = pad_gap(0.0)
    # tcp z = the jaws' closing direction; pad centres sit 1 mm + half a pad either side of it
    assert fixed[2] == pytest.approx(-(0.001 + 0.006), abs=1e-4) and moving[2] == pytest.approx(0.001 + 0.004, abs=1e-4)
    assert abs(fixed[1]) < 1e-3 and abs(moving[1]) < 1e-3
    gaps = [pad_gap(q)[1][2] for q in (0.0, 0.5, 1.0, 1.7)]
    assert np.all(np.diff(gaps) > 0.005)


def test_wrist_camera_sees_tcp(arm):
    model, data = arm
    _mj_tcp(model, data, so101.HOME_QPOS_RAD)
    mujoco.mj_camlight(model, data)
    cam = data.cam("wrist_cam")
    assert model.cam_fovy[cam.id] == pytest.approx(np.degrees(2 * np.arctan(0.00324 / 2 / 0.0036)), abs=0.01)
    tcp_cam = cam.xmat.reshape(3, 3).T @ (data.site("gripperframe").xpos - cam.xpos)
    assert tcp_cam[2] < -0.05  # in front of the camera (it looks along its -z)
    assert abs(np.degrees(np.arctan2(tcp_cam[1], -tcp_cam[2]))) < model.cam_fovy[cam.id] / 2


def test_mjx_put_model(arm):
    model, _ = arm
    mx = mjx.put_model(model)
    assert mx.nq == 6 and mx.nu == 6


# (c) normalisation -------------------------------------------------------------------------

def test_normalisation_edges():
    lo, hi = Q_MIN, Q_MAX
    np.testing.assert_allclose(so101.rad_to_normalized(lo), [-100] * 5 + [0], atol=1e-4)
    np.testing.assert_allclose(so101.rad_to_normalized(hi), [100] * 6, atol=1e-4)
    np.testing.assert_allclose(so101.rad_to_normalized(np.zeros(6))[:5], 0.0, atol=1e-5)  # midpoints
    grip_zero = so101.rad_to_normalized(np.zeros(6))[5]
    assert float(grip_zero) == pytest.approx(100 * 0.174533 / (1.7453292 + 0.174533), abs=1e-4)
    np.testing.assert_allclose(so101.normalized_to_rad(np.array([-100] * 5 + [0.0])), lo, atol=1e-6)
    np.testing.assert_allclose(so101.normalized_to_rad(np.full(6, 100.0)), hi, atol=1e-6)
    np.testing.assert_allclose(so101.normalized_to_rad(np.array([0, 0, 0, 0, 0, 50.0])),
                               [0, 0, 0, 0, 0, (lo[5] + hi[5]) / 2], atol=1e-6)
    # LeRobot clamps to the calibrated range, both ways
    np.testing.assert_allclose(so101.rad_to_normalized(hi + 1.0), [100] * 6, atol=1e-4)
    np.testing.assert_allclose(so101.rad_to_normalized(lo - 1.0), [-100] * 5 + [0], atol=1e-4)
    np.testing.assert_allclose(so101.normalized_to_rad(np.full(6, 250.0)), hi, atol=1e-6)
    np.testing.assert_allclose(so101.normalized_to_rad(np.full(6, -250.0)), lo, atol=1e-6)


def test_normalisation_round_trip_batched_and_jitted():
    rng = np.random.default_rng(2)
    q = rng.uniform(Q_MIN, Q_MAX, size=(64, 6)).astype(np.float32)
    norm = so101.rad_to_normalized(q)
    assert norm.shape == (64, 6)
    assert np.all(norm[:, :5] >= -100) and np.all(norm[:, 5] >= 0) and np.all(norm <= 100)
    np.testing.assert_allclose(so101.normalized_to_rad(norm), q, atol=2e-6)
    values = rng.uniform([-100] * 5 + [0], 100, size=(64, 6))
    back = jax.jit(lambda v: so101.rad_to_normalized(so101.normalized_to_rad(v)))(values)
    np.testing.assert_allclose(back, values, atol=1e-4)
    # linear in between: a quarter of the way up the elbow range is -50
    assert float(so101.rad_to_normalized(np.array([0, 0, -0.845, 0, 0, 0]))[2]) == pytest.approx(-50, abs=1e-4)


def test_normalisation_errors_name_the_problem():
    with pytest.raises(ArvlaError, match=r"shape \[\.\.\., 6\].*got shape \(5,\)"):
        so101.rad_to_normalized(np.zeros(5))
    with pytest.raises(ArvlaError, match="elbow_flex"):
        so101.rad_to_normalized(np.array([0, 0, np.nan, 0, 0, 0]))
    with pytest.raises(ArvlaError, match="gripper"):
        so101.normalized_to_rad(np.array([[0, 0, 0, 0, 0, 0], [0, 0, 0, 0, 0, np.inf]]))
    with pytest.raises(ArvlaError, match="q_arm"):
        so101.forward_kinematics(np.zeros(6))
    with pytest.raises(ArvlaError, match="dpos_m"):
        so101.ik_step(so101.IKConfig(), np.zeros(5), np.zeros(2))
    with pytest.raises(ArvlaError, match="dpitch_rad"):
        so101.ik_step(so101.IKConfig(), np.zeros(5), np.zeros(3), np.zeros(2))
    with pytest.raises(ArvlaError, match="dz"):
        so101.ik_step(so101.IKConfig(), np.zeros(5), np.array([0.0, 0.0, np.nan]))


# (d) delta-EE IK ----------------------------------------------------------------------------

@pytest.fixture(scope="module")
def ik():
    cfg = so101.IKConfig()
    return cfg, jax.jit(lambda q, dp, dpitch: so101.ik_step(cfg, q, dp, dpitch))


def _mj_pitch(model, data, q):
    _, rot = _mj_tcp(model, data, q)
    approach, pitch_axis = rot[:, 0], data.xaxis[1]
    radial = np.cross(pitch_axis, [0.0, 0.0, 1.0])
    return float(np.arctan2(-approach[2], approach @ radial))


def test_ik_step_reduces_tcp_error(arm, ik):
    model, data = arm
    cfg, step = ik
    rng = np.random.default_rng(3)
    for _ in range(5):
        q0 = (so101.HOME_QPOS_RAD[:5] + rng.uniform(-0.3, 0.3, 5)).astype(np.float32)
        start, _ = _mj_tcp(model, data, q0)
        target = start + rng.uniform(-0.04, 0.04, 3)  # a few cm: well inside the 0.41 m reach
        pitch0 = _mj_pitch(model, data, q0)
        errors_m, q = [float(np.linalg.norm(target - start))], q0
        for _ in range(4):  # closed loop, re-measured in MuJoCo after every step
            tcp, _ = _mj_tcp(model, data, q)
            q = np.asarray(step(q, (target - tcp).astype(np.float32), np.float32(pitch0 - _mj_pitch(model, data, q))))
            errors_m.append(float(np.linalg.norm(target - _mj_tcp(model, data, q)[0])))
        assert errors_m[1] < 0.3 * errors_m[0], errors_m  # one step: most of the way
        assert errors_m[-1] < 1e-4, errors_m  # converges (quadratically) to < 0.1 mm
        assert abs(_mj_pitch(model, data, q) - pitch0) < 1e-3
        assert np.all(q >= Q_MIN[:5]) and np.all(q <= Q_MAX[:5])


def test_ik_step_pitch_only_and_step_limit(arm, ik):
    model, data = arm
    cfg, step = ik
    q0 = so101.HOME_QPOS_RAD[:5].astype(np.float32)
    tcp0, _ = _mj_tcp(model, data, q0)
    q = np.asarray(step(q0, np.zeros(3, np.float32), np.float32(0.1)))
    assert _mj_pitch(model, data, q) - _mj_pitch(model, data, q0) == pytest.approx(0.1, abs=5e-3)
    assert np.linalg.norm(_mj_tcp(model, data, q)[0] - tcp0) < 2e-3  # the TCP stays put (to first order)
    # a 30 cm request is cut to the joint step limit, keeping its direction
    q = np.asarray(step(q0, np.array([0.3, 0.0, 0.0], np.float32), np.float32(0.0)))
    assert np.max(np.abs(q - q0)) == pytest.approx(cfg.max_step_rad, abs=1e-5)
    assert _mj_tcp(model, data, q)[0][0] > tcp0[0] + 0.01


# (e) servos under gravity ------------------------------------------------------------------

@pytest.mark.parametrize("pose", ["home", "stretched"])
def test_servos_hold_pose_under_gravity(arm, pose):
    model, _ = arm
    data = mujoco.MjData(model)
    q0 = so101.HOME_QPOS_RAD if pose == "home" else np.array([0.5, 1.2, -1.2, 0.0, 0.5, 0.8])
    data.qpos[:] = q0
    data.ctrl[:] = q0
    worst = 0.0
    for _ in range(round(1.0 / model.opt.timestep)):  # 1 s of simulated time (host loop, a test)
        mujoco.mj_step(model, data)
        worst = max(worst, float(np.max(np.abs(data.qpos - q0))))
    assert worst < 3e-3, worst  # gravity sag ~ torque / kp ~ 1 mrad
    assert np.max(np.abs(data.qvel)) < 1e-3
    assert np.max(np.abs(data.actuator_force)) < 2.94  # not saturated


def test_servo_tracks_a_step():
    model = so101.load_model()
    data = mujoco.MjData(model)
    data.qpos[:] = so101.HOME_QPOS_RAD
    target = so101.HOME_QPOS_RAD + np.array([0.3, -0.3, 0.3, -0.3, 0.5, 0.5])
    data.ctrl[:] = target
    for _ in range(100):  # 0.5 s
        mujoco.mj_step(model, data)
    np.testing.assert_allclose(data.qpos, target, atol=5e-3)

"""LIBERO tabletop scene: structure, MJX compatibility, resting stability and a bowl-wall grasp.

All simulation here is MuJoCo C (MJX on XLA:CPU compiles far too slowly for a unit test).
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest
from mujoco import mjx
from mujoco.mjx._src import collision_driver

from envs.errors import ArvlaError
from envs.libero import objects as objects_lib
from envs.libero import scene as scene_lib
from envs.libero.scene import LIBERO_SPATIAL_OBJECTS, build_scene

MOVABLE = ("akita_black_bowl_1", "akita_black_bowl_2", "plate_1", "glazed_rim_porcelain_ramekin_1", "cookies_1")
FIXTURES = ("wooden_cabinet_1", "flat_stove_1")


@pytest.fixture(scope="module")
def scene():
    return build_scene()


def _reset_home(model):
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("home").id)
    mujoco.mj_forward(model, data)
    return data


def test_scene_info_points_at_the_right_things(scene):
    model, info = scene
    assert info.object_names == LIBERO_SPATIAL_OBJECTS
    for i, adr in enumerate(info.arm_qpos_adr):
        joint = model.joint(f"joint{i + 1}")
        assert adr == joint.qposadr[0] and info.arm_dof_adr[i] == joint.dofadr[0]
        assert model.actuator_trnid[info.arm_actuators[i], 0] == joint.id
        assert model.actuator(info.arm_actuators[i]).name == f"actuator{i + 1}"
    assert info.finger_qpos_adr == (model.joint("finger_joint1").qposadr[0], model.joint("finger_joint2").qposadr[0])
    assert model.actuator(info.gripper_actuator).name == "gripper"
    np.testing.assert_allclose(model.actuator_ctrlrange[info.gripper_actuator], [0.0, 0.04])
    assert model.site(info.tcp_site).name == "tcp"
    assert info.cameras == ("agentview", "eye_in_hand")
    assert [model.camera(i).name for i in info.camera_ids] == list(info.cameras)
    agentview = model.camera("agentview")
    np.testing.assert_allclose(model.cam_pos[agentview.id], scene_lib.AGENTVIEW_POS)
    assert model.cam_fovy[agentview.id] == pytest.approx(45.0)
    assert model.cam_bodyid[agentview.id] == 0  # world-fixed
    for name, body, adr in zip(info.object_names, info.object_body, info.object_qpos_adr):
        assert model.body(body).name == name
        if name in FIXTURES:
            assert adr == -1 and model.body_jntnum[body] == 0
        else:
            joint = model.body_jntadr[body]
            assert model.jnt_type[joint] == mujoco.mjtJoint.mjJNT_FREE and model.jnt_qposadr[joint] == adr
    assert info.table_top_z == pytest.approx(0.90)
    assert len(info.home_qpos) == 7
    np.testing.assert_allclose(model.body("link0").pos, [-0.66, 0.0, 0.912])
    hash(info)  # static metadata: must be usable as a jit static argument


def test_home_keyframe(scene):
    model, info = scene
    key = model.key("home")
    np.testing.assert_allclose(key.qpos[list(info.arm_qpos_adr)], info.home_qpos)
    np.testing.assert_allclose(key.qpos[list(info.finger_qpos_adr)], 0.04)
    np.testing.assert_allclose(key.ctrl[list(info.arm_actuators)], info.home_qpos)
    assert key.ctrl[info.gripper_actuator] == pytest.approx(0.04)
    # objects keep their default placements in the key
    np.testing.assert_allclose(key.qpos[info.object_qpos_adr[0]:info.object_qpos_adr[0] + 3],
                               model.qpos0[info.object_qpos_adr[0]:info.object_qpos_adr[0] + 3])
    data = _reset_home(model)
    tcp = data.site_xpos[info.tcp_site]
    assert data.site_xmat[info.tcp_site].reshape(3, 3)[2, 2] < -0.99   # hand pointing down
    assert tcp[2] > info.table_top_z + 0.2


def test_model_conventions(scene):
    model, _ = scene
    assert np.all(model.geom_contype == 0) and np.all(model.geom_conaffinity == 0)
    assert model.nmat >= 1 and model.nmesh == 0
    assert model.opt.timestep == pytest.approx(0.005)
    assert model.opt.integrator == mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    assert build_scene(timestep=0.002)[0].opt.timestep == pytest.approx(0.002)
    # collision-only geoms are hidden in group 3; every collidable geom of an object is a box
    paired = set(model.pair_geom1) | set(model.pair_geom2)
    table_top = model.geom("table_top").id
    for g in paired:
        if g != table_top:
            assert model.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX, model.geom(g).name
    assert model.geom_group[table_top] == 3 and model.geom_type[table_top] == mujoco.mjtGeom.mjGEOM_PLANE


def test_default_layout_on_table_and_apart(scene):
    model, info = scene
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    parts = {}
    spec = mujoco.MjSpec()
    for name in info.object_names:
        parts[name] = objects_lib.add_object(spec, spec.worldbody, name)
    for name, body in zip(info.object_names, info.object_body):
        x, y, z = data.xpos[body]
        assert z == pytest.approx(info.table_top_z)
        if name in MOVABLE:
            assert -0.25 <= x <= 0.15 and -0.3 <= y <= 0.3, (name, x, y)
    for a, b in zip(*np.triu_indices(len(MOVABLE), 1)):
        na, nb = MOVABLE[a], MOVABLE[b]
        gap = np.linalg.norm(data.body(na).xpos[:2] - data.body(nb).xpos[:2])
        assert gap > parts[na].footprint_radius_m + parts[nb].footprint_radius_m, (na, nb)


def test_unknown_objects_raise():
    with pytest.raises(ArvlaError, match="akita_black_bowl"):
        build_scene(("akita_black_bowl_1", "teapot_1"))
    with pytest.raises(ArvlaError):
        build_scene(("plate",))           # no _N suffix
    with pytest.raises(ArvlaError):
        build_scene(("plate_1", "plate_1"))


def test_other_object_sets_get_free_spots():
    model, info = build_scene(("plate_1", "plate_2", "akita_black_bowl_3", "flat_stove_1"))
    data = _reset_home(model)
    xy = np.array([data.xpos[b][:2] for b in info.object_body])
    assert len({tuple(p) for p in np.round(xy, 3)}) == 4
    for _ in range(100):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos))


def test_contact_pairs_have_mjx_collision_functions(scene):
    model, _ = scene
    print(f"\ncontact pairs: {model.npair}; MJX contact slots: {len(collision_driver.make_condim(model))}")
    for i in range(model.npair):
        t1, t2 = sorted((model.geom_type[model.pair_geom1[i]], model.geom_type[model.pair_geom2[i]]))
        assert collision_driver.has_collision_fn(mujoco.mjtGeom(t1), mujoco.mjtGeom(t2)), model.pair(i).name
    # fingers: 3 x (2 bowls x 9 + 3 single-box objects); support: 5 + 2 pads; stacking: C(5, 2) + 5 x 2
    assert model.npair == 3 * (2 * 9 + 3) + 7 + 10 + 10
    mjx.put_model(model)


def test_objects_rest_and_arm_holds_home(scene):
    model, info = scene
    data = _reset_home(model)
    start = {name: data.xpos[b].copy() for name, b in zip(info.object_names, info.object_body)}
    for _ in range(int(round(2.0 / model.opt.timestep))):
        mujoco.mj_step(model, data)
    assert np.all(np.isfinite(data.qpos)) and np.all(np.isfinite(data.qvel))
    for name, body in zip(info.object_names, info.object_body):
        pos = data.xpos[body]
        assert abs(pos[2] - info.table_top_z) < 3e-3, (name, pos)
        assert np.linalg.norm(pos[:2] - start[name][:2]) < 2e-3, name
    assert np.max(np.abs(data.qvel)) < 1e-2
    assert np.max(np.abs(data.qpos[list(info.arm_qpos_adr)] - info.home_qpos)) < 1e-2
    np.testing.assert_allclose(data.qpos[list(info.finger_qpos_adr)], 0.04, atol=1e-3)


# ------------------------------------------------------------------------------------------------
# grasp: TCP over one bowl wall, pinch, lift 10 cm

HAND_DOWN_FINGERS_ALONG_Y = np.array([[1.0, 0.0, 0.0], [0.0, -1.0, 0.0], [0.0, 0.0, -1.0]])  # columns x, y, z


def _tcp_ik(model, data, info, q_init, target_pos, target_rot, iters=200):
    """Damped least-squares IK for the TCP site (position + orientation), on a scratch copy."""
    scratch = mujoco.MjData(model)
    scratch.qpos[:] = data.qpos
    arm, dof = list(info.arm_qpos_adr), list(info.arm_dof_adr)
    lo, hi = model.jnt_range[[model.joint(f"joint{i}").id for i in range(1, 8)]].T
    jac_pos, jac_rot = np.zeros((3, model.nv)), np.zeros((3, model.nv))
    q = np.array(q_init, dtype=float)
    for _ in range(iters):
        scratch.qpos[arm] = q
        mujoco.mj_kinematics(model, scratch)
        mujoco.mj_comPos(model, scratch)
        rot = scratch.site_xmat[info.tcp_site].reshape(3, 3)
        err = np.concatenate([target_pos - scratch.site_xpos[info.tcp_site],
                              0.5 * sum(np.cross(rot[:, i], target_rot[:, i]) for i in range(3))])
        if np.linalg.norm(err) < 1e-7:
            break
        mujoco.mj_jacSite(model, scratch, jac_pos, jac_rot, info.tcp_site)
        jac = np.vstack([jac_pos[:, dof], jac_rot[:, dof]])
        q = np.clip(q + jac.T @ np.linalg.solve(jac @ jac.T + 1e-4 * np.eye(6), err), lo, hi)
    return q, float(np.linalg.norm(err))


def _drive(model, data, info, seconds, q_from=None, q_to=None, grip=None):
    """Host loop (test only): ramp the arm's position targets over 80% of `seconds`, then hold."""
    steps = int(round(seconds / model.opt.timestep))
    for i in range(steps):
        if q_to is not None:
            alpha = min(1.0, (i + 1) / (0.8 * steps))
            data.ctrl[list(info.arm_actuators)] = (1 - alpha) * q_from + alpha * q_to
        if grip is not None:
            data.ctrl[info.gripper_actuator] = grip
        mujoco.mj_step(model, data)


GRASP_HEIGHT_M = 0.035   # TCP above the bowl origin: pads span 2.6 .. 4.4 cm of the 5 cm wall


def test_grasp_lifts_bowl_by_one_wall(scene):
    model, info = scene
    data = _reset_home(model)
    bowl = info.object_body[info.object_names.index("akita_black_bowl_1")]
    origin = data.xpos[bowl].copy()
    wall = origin + np.array([0.0, objects_lib.bowl_wall_centre_radius_m(), 0.0])   # wall2, at +y
    rot = HAND_DOWN_FINGERS_ALONG_Y
    up = np.array([0.0, 0.0, 0.10])
    q_above, e1 = _tcp_ik(model, data, info, info.home_qpos, wall + [0, 0, GRASP_HEIGHT_M] + up, rot)
    q_grasp, e2 = _tcp_ik(model, data, info, q_above, wall + [0, 0, GRASP_HEIGHT_M], rot)
    assert max(e1, e2) < 1e-5

    data.qpos[list(info.arm_qpos_adr)] = q_above
    data.ctrl[list(info.arm_actuators)] = q_above
    mujoco.mj_forward(model, data)
    _drive(model, data, info, 0.3)
    _drive(model, data, info, 0.8, q_above, q_grasp)
    np.testing.assert_allclose(data.site_xpos[info.tcp_site], wall + [0, 0, GRASP_HEIGHT_M], atol=5e-3)
    assert np.linalg.norm(data.xpos[bowl] - origin) < 1e-3          # the descent did not touch it
    _drive(model, data, info, 0.6, grip=0.0)
    fingers = data.qpos[list(info.finger_qpos_adr)]
    np.testing.assert_allclose(fingers, objects_lib.BOWL_WALL_THICKNESS_M / 2, atol=1e-3)  # stopped on the wall
    _drive(model, data, info, 1.0, q_grasp, q_above)
    _drive(model, data, info, 1.0)

    lift = data.xpos[bowl][2] - origin[2]
    tcp_lift = data.site_xpos[info.tcp_site][2] - (wall[2] + GRASP_HEIGHT_M)
    tilt_deg = math.degrees(math.acos(min(1.0, data.xmat[bowl][8])))
    assert tcp_lift == pytest.approx(0.10, abs=5e-3)
    assert lift > 0.09, lift                     # the bowl came along (slips < 1 cm)
    assert tilt_deg < 5.0, tilt_deg
    assert np.all(np.isfinite(data.qpos))

"""6-D rotation actions: round trips with LIBERO's axis-angle delta, Gram-Schmidt, and continuity
where axis-angle jumps, against float64 NumPy (and scipy's Rotation) references."""

import dataclasses
import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arvla_jax import agents
from arvla_jax import policy as policy_lib
from arvla_jax import rotations as rot
from arvla_jax import train as train_lib
from arvla_jax.cli import main as cli_main
from arvla_jax.cli import names as known
from arvla_jax.cli import train as cli_train
from arvla_jax.demos import Episode
from envs.errors import ArvlaError
from envs.rollout import Agent

RNG = np.random.default_rng(0)


class State(NamedTuple):  # the part of an env state an agent reads
    obs: dict

# jitted once per module: eager jnp would compile every primitive on its own
TO_10D, TO_7D = jax.jit(rot.actions_to_rot6d), jax.jit(rot.rot6d_to_actions)
AXIS_ANGLE_TO_MATRIX, ROT6D_TO_MATRIX = jax.jit(rot.axis_angle_to_matrix), jax.jit(rot.rot6d_to_matrix)


def _unit_quats_xyzw(n):
    q = RNG.normal(size=(n, 4))
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _gram_schmidt64(r6):
    a1, a2 = r6[:, :3], r6[:, 3:]
    b1 = a1 / np.linalg.norm(a1, axis=1, keepdims=True)
    b2 = a2 - np.sum(b1 * a2, axis=1, keepdims=True) * b1
    b2 /= np.linalg.norm(b2, axis=1, keepdims=True)
    return np.stack([b1, b2, np.cross(b1, b2)], axis=-1)


def test_axis_angle_to_matrix_matches_scipy_from_zero_to_pi():
    axes = RNG.normal(size=(64, 3))
    axes /= np.linalg.norm(axes, axis=1, keepdims=True)
    angles = np.concatenate([[0.0, 1e-7, 1e-4, 3e-3], RNG.uniform(0, np.pi, 56), [np.pi - 1e-4] * 4])
    rotvec = axes * angles[:, None]
    got = np.asarray(AXIS_ANGLE_TO_MATRIX(jnp.asarray(rotvec, jnp.float32)))
    np.testing.assert_allclose(got, Rotation.from_rotvec(rotvec).as_matrix(), atol=2e-6)


def test_libero_actions_round_trip_through_10d():
    actions = RNG.uniform(-1, 1, size=(512, 7))
    ee_ori = _unit_quats_xyzw(512)
    a10 = TO_10D(jnp.asarray(actions, jnp.float32), jnp.asarray(ee_ori, jnp.float32))
    assert a10.shape == (512, rot.ROT6D_ACTION_DIM)
    # the target orientation, float64: exp(drot * 0.5) in the world frame, then the current orientation
    target = (Rotation.from_rotvec(actions[:, 3:6] * rot.ROT_SCALE_RAD) * Rotation.from_quat(ee_ori)).as_matrix()
    np.testing.assert_allclose(np.asarray(a10[:, 3:9]), np.concatenate([target[:, :, 0], target[:, :, 1]], 1),
                               atol=3e-6)
    np.testing.assert_array_equal(np.asarray(a10[:, :3]), actions[:, :3].astype(np.float32))
    np.testing.assert_array_equal(np.asarray(a10[:, 9]), actions[:, 6].astype(np.float32))
    back = TO_7D(a10, jnp.asarray(ee_ori, jnp.float32))
    np.testing.assert_allclose(np.asarray(back), actions, atol=3e-5)


def test_gram_schmidt_gives_the_rotation_of_any_6d_output():
    r6 = RNG.normal(size=(256, 6))
    mat = np.asarray(ROT6D_TO_MATRIX(jnp.asarray(r6, jnp.float32)))
    np.testing.assert_allclose(mat, _gram_schmidt64(r6), atol=2e-6)
    np.testing.assert_allclose(mat @ np.swapaxes(mat, 1, 2), np.broadcast_to(np.eye(3), mat.shape), atol=2e-6)
    np.testing.assert_allclose(np.linalg.det(mat), 1.0, atol=2e-6)
    rotations = Rotation.random(64, random_state=1).as_matrix().astype(np.float32)
    again = ROT6D_TO_MATRIX(rot.matrix_to_rot6d(jnp.asarray(rotations)))
    np.testing.assert_allclose(np.asarray(again), rotations, atol=1e-6)


@pytest.mark.parametrize("axis", [(1.0, 0.0, 0.0), (0.0, 0.6, 0.8)])
def test_6d_is_continuous_where_axis_angle_jumps(axis):
    """Orientations sweeping through angle pi about `axis` (about x: the Franka's gripper pointing
    down): the rotation vector flips by about 2 pi at pi, the 6-D target moves by at most sqrt(2)
    times the angle step, and the small delta actions taken there round-trip across it."""
    angles = np.linspace(np.pi - 0.05, np.pi + 0.05, 101)
    d_angle = angles[1] - angles[0]
    ee = Rotation.from_rotvec(np.asarray(axis)[None] * angles[:, None])
    rotvec_steps = np.linalg.norm(np.diff(ee.as_rotvec(), axis=0), axis=1)
    assert rotvec_steps.max() > 6.0  # the jump (float64 reference)
    action = np.array([0.1, -0.2, 0.05, 0.04, -0.03, 0.02, 1.0])
    actions = np.tile(action, (len(angles), 1))
    ee_ori = jnp.asarray(ee.as_quat(), jnp.float32)  # x y z w
    a10 = np.asarray(TO_10D(jnp.asarray(actions, jnp.float32), ee_ori))
    assert np.linalg.norm(np.diff(a10[:, 3:9], axis=0), axis=1).max() <= np.sqrt(2) * d_angle + 1e-5
    np.testing.assert_allclose(np.asarray(TO_7D(jnp.asarray(a10), ee_ori)), actions, atol=3e-5)


def test_out_of_range_rotation_is_clipped_like_the_controller():
    ee_ori = jnp.asarray([[0.0, 0.0, 0.0, 1.0]], jnp.float32)
    target = Rotation.from_rotvec([[0.0, 0.0, 2.0]]).as_matrix()  # 2 rad: 4 action units at 0.5 rad
    a10 = jnp.asarray(np.concatenate([[[0, 0, 0]], target[:, :, 0], target[:, :, 1], [[-1]]], 1), jnp.float32)
    np.testing.assert_allclose(np.asarray(TO_7D(a10, ee_ori)), [[0, 0, 0, 0, 0, 1, -1]], atol=1e-6)


# ------------------------------------------------------------------ the rot6d action space of ARVLAT

ROT6D_CFG = dataclasses.replace(policy_lib.ARVLATConfig.tiny(), action_space="rot6d", action_dim=10)


def test_rot6d_policy_has_a_6_wide_rotation_head_and_10d_actions():
    params = jax.eval_shape(functools.partial(policy_lib.init, cfg=ROT6D_CFG), jax.random.PRNGKey(0))
    assert params["head_rot"]["w"].shape[-1] == 6 and params["head_grip"]["w"].shape[-1] == 1
    c, s, k = ROT6D_CFG.n_cameras, ROT6D_CFG.image_size, ROT6D_CFG.n_frames
    images = jax.ShapeDtypeStruct((2, k, c, s, s, 3), jnp.uint8)
    proprio = jax.ShapeDtypeStruct((2, k, ROT6D_CFG.proprio_dim), jnp.float32)
    lang = jax.ShapeDtypeStruct((2, ROT6D_CFG.lang_dim), jnp.float32)
    out = jax.eval_shape(functools.partial(policy_lib.apply, cfg=ROT6D_CFG), params, images=images, proprio=proprio,
                         lang_emb=lang)
    assert out.shape == (2, 10)
    with pytest.raises(ArvlaError, match=r"action_space='rot6d' has 10-D actions, not action_dim=7"):
        dataclasses.replace(ROT6D_CFG, action_dim=7)
    with pytest.raises(ArvlaError, match=r"unknown action space 'quat'"):
        dataclasses.replace(ROT6D_CFG, action_space="quat")
    assert known.ACTION_SPACES == tuple(policy_lib.ACTION_SPACES)  # the names --action-space takes


def test_rot6d_loss_weights_position_rotation_and_gripper_separately():
    pred = jnp.zeros((1, 10))
    target = jnp.asarray([[1, 1, 1, 2, 0, 0, 0, 0, 0, 3]], jnp.float32)  # pos 3, rot 4, grip 9
    loss, metrics = policy_lib.bc_loss(ROT6D_CFG, pred, target)
    assert (float(metrics["pos_sq_err"]), float(metrics["rot_sq_err"]), float(metrics["grip_sq_err"])) == (3, 4, 9)
    assert float(loss) == pytest.approx(3 + 4 + 0.5 * 9)
    assert train_lib.action_passthrough(ROT6D_CFG) == tuple(range(3, 10))


def _episode(actions, ee_ori):
    t = len(actions)
    return Episode(actions=actions.astype(np.float32), agentview_rgb=np.zeros((t, 8, 8, 3), np.uint8),
                   eye_in_hand_rgb=np.zeros((t, 8, 8, 3), np.uint8), ee_pos=np.zeros((t, 3), np.float32),
                   ee_ori=ee_ori.astype(np.float32), gripper_states=np.zeros((t, 2), np.float32),
                   joint_states=np.zeros((t, 7), np.float32), rewards=np.zeros(t, np.float32),
                   dones=np.zeros(t, np.uint8), success=True)


def test_demos_train_in_10d_and_the_agent_acts_in_7d(monkeypatch, tmp_path):
    episodes = [_episode(RNG.uniform(-1, 1, (n, 7)), _unit_quats_xyzw(n)) for n in (5, 3)]
    converted = rot.rot6d_episodes(episodes)
    for ep, ep10 in zip(episodes, converted):
        np.testing.assert_allclose(ep10.actions, np.asarray(TO_10D(ep.actions, ep.ee_ori)), atol=1e-6)
        np.testing.assert_array_equal(ep10.ee_ori, ep.ee_ori)
    # the policy's 10-D output, executed at the current orientation, is the 7-D action it encodes
    a7, ee_ori = RNG.uniform(-1, 1, (1, 7)).astype(np.float32), _unit_quats_xyzw(1).astype(np.float32)
    a10 = TO_10D(a7, ee_ori)[0]
    inner = Agent(init=lambda state: (), act=lambda carry, state, key: (a10, carry, {}))
    state = State(obs={"ee_ori": jnp.asarray(ee_ori[0])})
    action = jax.jit(lambda state: agents.env_actions(ROT6D_CFG, inner).act((), state, None)[0])(state)
    np.testing.assert_allclose(np.asarray(action), a7[0], atol=3e-5)
    assert agents.env_actions(policy_lib.ARVLATConfig.tiny(), inner) is inner
    seen = {}
    monkeypatch.setattr(cli_train, "train_on_demos", lambda *a, **k: seen.update(k))
    demos = tmp_path / "d.hdf5"
    demos.touch()
    cli_main(["train", "--demos", str(demos), "--run-dir", str(tmp_path), "--encoder", "hash",
              "--action-space", "rot6d"])
    assert seen["policy_overrides"] == {"action_space": "rot6d", "action_dim": 10}

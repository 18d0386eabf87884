"""6-D rotation actions: round trips with LIBERO's axis-angle delta, Gram-Schmidt, and continuity
where axis-angle jumps, against float64 NumPy (and scipy's Rotation) references."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from arvla_jax import rotations as rot

RNG = np.random.default_rng(0)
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

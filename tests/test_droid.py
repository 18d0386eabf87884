"""DROID-style datasets: the converter against float64 NumPy / scipy restatements, the split,
the quality filter and the memory-mapped windowed readers."""

import numpy as np
import pytest
from PIL import Image
from scipy.spatial.transform import Rotation

from arvla_jax import demos, droid
from envs.errors import ArvlaError

ENV_ARGS = {"env_name": "Libero_Tabletop_Manipulation", "type": 1, "env_kwargs": {}}
K = 3


def _episode(rng, n, success=True, size=16):
    # orientations near the Franka's gripper-down pose (pi about x), where raw Euler roll wraps
    rotvec = np.array([np.pi, 0.0, 0.0]) + rng.normal(scale=0.05, size=(n, 3))
    quat = Rotation.from_rotvec(rotvec).as_quat().astype(np.float32)  # x y z w
    dones = np.zeros(n, np.uint8)
    dones[-1] = success
    return demos.Episode(
        actions=np.concatenate([rng.uniform(-1, 1, (n, 6)), np.sign(rng.normal(size=(n, 1)))], 1).astype(np.float32),
        agentview_rgb=rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
        eye_in_hand_rgb=rng.integers(0, 256, (n, size, size, 3), dtype=np.uint8),
        ee_pos=rng.normal(size=(n, 3)).astype(np.float32), ee_ori=quat,
        gripper_states=rng.uniform(0, 0.04, (n, 2)).astype(np.float32),
        joint_states=rng.normal(size=(n, 7)).astype(np.float32),
        rewards=dones.astype(np.float32), dones=dones, success=success)


@pytest.fixture(scope="module")
def converted(tmp_path_factory):
    rng = np.random.default_rng(0)
    lengths = (6, 5, 4, 7, 2, 5, 6, 8, 5, 6, 7, 4)
    episodes = [_episode(rng, n, success=(i != 1)) for i, n in enumerate(lengths)]  # 1 failed, 1 short (2 < K)
    root = tmp_path_factory.mktemp("droid")
    demos.write_demos(root / "a.hdf5", episodes[:6], instruction="pick up the bowl", env_args=ENV_ARGS,
                      problem_name="p")
    demos.write_demos(root / "b.hdf5", episodes[6:], instruction="open the drawer", env_args=ENV_ARGS,
                      problem_name="p")
    meta = droid.convert(str(root), str(root / "ds"), seed=3, min_frames=K)
    kept = [ep for i, ep in enumerate(episodes) if i not in (1, 4)]
    tasks = [0] * 4 + [1] * 6
    return droid.open_dataset(str(root / "ds")), meta, kept, tasks, root


def test_filter_split_and_layout(converted):
    data, meta, kept, tasks, _ = converted
    assert meta["filter"] == {"n_read": 12, "n_kept": 10, "dropped": {"failed": 1, "short": 1, "non_finite": 0},
                              "min_frames": K}
    assert isinstance(data.images, np.memmap) and data.images.shape == (sum(e.num_steps for e in kept), 2, 128, 128, 3)
    assert meta["resized_from"] == [[16, 16]]
    assert data.heldout.sum() == 1 and meta["split"]["n_heldout"] == 1
    expected = np.zeros(10, bool)
    expected[np.random.default_rng(3).permutation(10)[:1]] = True
    np.testing.assert_array_equal(data.heldout, expected)
    np.testing.assert_array_equal(data.episode_task, tasks)
    assert meta["instructions"] == ["pick up the bowl", "open the drawer"]


def test_proprio_actions_and_stats_against_scipy(converted):
    data, meta, kept, _, _ = converted
    for e, ep in enumerate(kept):
        rows = slice(data.episode_start[e], data.episode_start[e + 1])
        euler = np.unwrap(Rotation.from_quat(ep.ee_ori.astype(np.float64)).as_euler("xyz"), axis=0)
        np.testing.assert_allclose(data.proprio[rows][:, 3:6], euler, atol=2e-6)
        assert np.all(np.abs(np.diff(data.proprio[rows][:, 3])) < 0.5)  # unwrapped: no 2 pi jumps
        np.testing.assert_allclose(data.proprio[rows][:, 6], ep.gripper_states.sum(1), atol=1e-7)
        np.testing.assert_array_equal(data.proprio[rows][:, :3], ep.ee_pos)
        target = (Rotation.from_rotvec(ep.actions[:, 3:6].astype(np.float64) * 0.5)
                  * Rotation.from_quat(ep.ee_ori.astype(np.float64))).as_matrix()
        r6 = np.concatenate([target[:, :, 0], target[:, :, 1]], -1)
        np.testing.assert_allclose(data.actions[rows][:, 3:9], r6, atol=2e-6)
        np.testing.assert_array_equal(data.actions[rows][:, [0, 1, 2, 9]], ep.actions[:, [0, 1, 2, 6]])
        frame = np.asarray(Image.fromarray(ep.eye_in_hand_rgb[1]).resize((128, 128), Image.BILINEAR))
        np.testing.assert_array_equal(data.images[data.episode_start[e] + 1, 1], frame)
    train = np.concatenate([np.arange(data.episode_start[e], data.episode_start[e + 1])
                            for e in np.flatnonzero(~data.heldout)])
    p01, p99 = np.percentile(np.asarray(data.actions[train], np.float64), [1, 99], axis=0)
    np.testing.assert_allclose(meta["action_stats"]["p01"], p01, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(meta["action_stats"]["p99"], p99, rtol=1e-6, atol=1e-7)
    assert meta["action_stats"]["passthrough"] == [9]


def test_windowed_readers(converted):
    data, meta, _, _, _ = converted
    p01, p99 = (np.asarray(meta["action_stats"][k]) for k in ("p01", "p99"))

    def normalised(a):
        n = np.clip(2 * (a - p01) / (p99 - p01) - 1, -1, 1)
        n[:, 9] = a[:, 9]
        return n

    held = droid.heldout_windows(data, K)
    e = int(np.flatnonzero(data.heldout)[0])
    start, end = int(data.episode_start[e]), int(data.episode_start[e + 1])
    t = np.arange(start, end)
    windows = np.maximum(t[:, None] + np.arange(-K + 1, 1)[None], start)
    np.testing.assert_array_equal(held["frame"], t)
    np.testing.assert_array_equal(held["images"], np.asarray(data.images)[windows])
    np.testing.assert_array_equal(held["proprio"], np.asarray(data.proprio)[windows])
    np.testing.assert_allclose(held["actions"], normalised(np.asarray(data.actions[t], np.float64)), atol=1e-6)
    assert len(droid.heldout_windows(data, K, max_windows=2)["frame"]) == 2
    ds = droid.training_dataset(data, K)
    train_frames = np.concatenate([np.arange(data.episode_start[i], data.episode_start[i + 1])
                                   for i in np.flatnonzero(~data.heldout)])
    np.testing.assert_array_equal(train_frames[ds.window_idx], droid.split_windows(data, False, K))
    np.testing.assert_array_equal(ds.images, np.asarray(data.images)[train_frames])
    np.testing.assert_allclose(ds.actions, normalised(np.asarray(data.actions)[train_frames].astype(np.float64)),
                               atol=1e-6)


def test_too_few_usable_episodes_and_bad_path(tmp_path):
    rng = np.random.default_rng(1)
    demos.write_demos(tmp_path / "a.hdf5", [_episode(rng, 5), _episode(rng, 5, success=False)],
                      instruction="x", env_args=ENV_ARGS, problem_name="p")
    with pytest.raises(ArvlaError, match="usable episodes"):
        droid.convert(str(tmp_path / "a.hdf5"), str(tmp_path / "ds"))
    with pytest.raises(ArvlaError, match="meta.json"):
        droid.open_dataset(str(tmp_path))


def test_euler_matches_scipy_everywhere():
    quat = Rotation.random(256, random_state=0).as_quat()
    np.testing.assert_allclose(droid.quat_xyzw_to_euler_xyz(quat), Rotation.from_quat(quat).as_euler("xyz"),
                               atol=1e-9)

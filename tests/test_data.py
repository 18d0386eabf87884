"""Demo files: exact round trip, clear errors on bad files, windowing and batch sampling."""

import dataclasses
import os
import json

import h5py
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import data, demos
from envs.errors import ArvlaError
from envs.env import proprio_from_obs

H = W = 8
ENV_ARGS = {"env_name": "Libero_Tabletop_Manipulation", "type": 1, "env_kwargs": {"camera_heights": H, "control_freq": 20}}
INSTRUCTION = "put the bowl on the plate"


def make_episode(rng: np.random.Generator, n: int, success: bool = True) -> demos.Episode:
    quat = rng.normal(size=(n, 4)).astype(np.float32)
    quat /= np.linalg.norm(quat, axis=-1, keepdims=True)
    dones = np.zeros(n, np.uint8)
    dones[-1] = success
    return demos.Episode(
        actions=rng.uniform(-1, 1, (n, 7)).astype(np.float32),
        agentview_rgb=rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8),
        eye_in_hand_rgb=rng.integers(0, 256, (n, H, W, 3), dtype=np.uint8),
        ee_pos=rng.normal(size=(n, 3)).astype(np.float32),
        ee_ori=quat,
        gripper_states=rng.uniform(0, 0.04, (n, 2)).astype(np.float32),
        joint_states=rng.normal(size=(n, 7)).astype(np.float32),
        rewards=dones.astype(np.float32),
        dones=dones,
        success=success,
    )


@pytest.fixture
def episodes():
    rng = np.random.default_rng(0)
    return [make_episode(rng, 5), make_episode(rng, 3, success=False), make_episode(rng, 7)]


@pytest.fixture
def shard(tmp_path, episodes):
    path = tmp_path / "task_demo.hdf5"
    demos.write_demos(path, episodes, instruction=INSTRUCTION, env_args=ENV_ARGS, problem_name="libero_tabletop_manipulation")
    return path


FIELDS = ["actions", "agentview_rgb", "eye_in_hand_rgb", "ee_pos", "ee_ori", "gripper_states", "joint_states", "rewards", "dones"]


def test_round_trip_bit_exact(shard, episodes):
    demo_file = demos.read_demos(shard)
    assert demo_file.instruction == INSTRUCTION
    assert demo_file.env_args == ENV_ARGS
    assert demo_file.problem_info == {
        "problem_name": "libero_tabletop_manipulation",
        "domain_name": "arvla",
        "language_instruction": INSTRUCTION,
    }
    assert demo_file.format_version == demos.FORMAT_VERSION
    assert len(demo_file.episodes) == 3
    for got, want in zip(demo_file.episodes, episodes):
        assert got.success == want.success
        for name in FIELDS:
            g, w = getattr(got, name), getattr(want, name)
            assert g.dtype == w.dtype and g.shape == w.shape, name
            np.testing.assert_array_equal(g, w, err_msg=name)


def test_layout_and_attrs_as_libero_writes_them(shard):
    with h5py.File(shard) as f:
        d = f["data"]
        assert sorted(d.keys()) == ["demo_0", "demo_1", "demo_2"]
        assert json.loads(d.attrs["problem_info"])["language_instruction"] == INSTRUCTION
        assert json.loads(d.attrs["env_args"]) == ENV_ARGS
        assert d.attrs["instruction"] == INSTRUCTION
        assert int(d.attrs["total"]) == 5 + 3 + 7
        assert [int(d[f"demo_{i}"].attrs["num_samples"]) for i in range(3)] == [5, 3, 7]
        img = d["demo_2/obs/agentview_rgb"]
        assert img.compression == "gzip" and img.chunks == (1, H, W, 3)
        assert d["demo_0/actions"].dtype == np.float32 and d["demo_0/dones"].dtype == np.uint8
        assert d["demo_0/obs/ee_ori"].shape == (5, 4)


def test_write_is_atomic_and_leaves_no_temp_file(tmp_path, episodes):
    path = tmp_path / "shard.hdf5"
    demos.write_demos(path, episodes[:1], instruction="a", env_args={}, problem_name="p")
    bad = dataclasses.replace(episodes[0], agentview_rgb=episodes[0].agentview_rgb.astype(np.float32))
    with pytest.raises(ArvlaError, match="agentview_rgb"):
        demos.write_demos(path, [bad], instruction="b", env_args={}, problem_name="p")
    assert [p.name for p in tmp_path.iterdir()] == ["shard.hdf5"]
    assert demos.read_demos(path).instruction == "a"  # the earlier file is untouched
    mask = os.umask(0)
    os.umask(mask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~mask   # the usual permissions, not the temp file's 0600


def test_reads_libero_style_axis_angle_and_float64(tmp_path):
    """LIBERO's own files: float64 low-dim arrays, ee_ori as axis-angle [T, 3], no success attr."""
    path = tmp_path / "libero.hdf5"
    angle = np.array([0.0, np.pi / 2, 3.0])
    axis = np.array([[1.0, 0, 0], [0, 0, 1.0], [0, 0.6, 0.8]])
    with h5py.File(path, "w") as f:
        d = f.create_group("data")
        d.attrs["problem_info"] = json.dumps({"problem_name": "p", "language_instruction": "open the drawer"})
        d.attrs["env_args"] = json.dumps({"type": 1})
        g = d.create_group("demo_0")
        g["actions"] = np.zeros((3, 7))
        g["rewards"] = np.array([0, 0, 1], np.uint8)
        g["dones"] = np.array([0, 0, 1], np.uint8)
        g["obs/agentview_rgb"] = np.zeros((3, H, W, 3), np.uint8)
        g["obs/eye_in_hand_rgb"] = np.zeros((3, H, W, 3), np.uint8)
        g["obs/ee_pos"] = np.zeros((3, 3))
        g["obs/ee_ori"] = axis * angle[:, None]
        g["obs/gripper_states"] = np.tile([0.04, -0.04], (3, 1))
        g["obs/joint_states"] = np.zeros((3, 7))
    demo_file = demos.read_demos(path)
    assert demo_file.instruction == "open the drawer" and demo_file.format_version is None
    ep = demo_file.episodes[0]
    assert ep.success and ep.actions.dtype == np.float32
    want = np.concatenate([axis * np.sin(angle / 2)[:, None], np.cos(angle / 2)[:, None]], axis=1)
    np.testing.assert_allclose(ep.ee_ori, want, atol=1e-7)
    # robosuite's fingers have opposite signs; the width is still the opening
    np.testing.assert_allclose(proprio_from_obs(ep.ee_pos, ep.ee_ori, ep.gripper_states)[:, 7], 0.08, rtol=1e-6)


# ---------------------------------------------------------------------------------------------
# Bad files


def test_missing_file(tmp_path):
    with pytest.raises(ArvlaError, match="does not exist"):
        demos.read_demos(tmp_path / "nope.hdf5")


def test_not_hdf5(tmp_path):
    path = tmp_path / "junk.hdf5"
    path.write_bytes(b"this is not an hdf5 file" * 100)
    with pytest.raises(ArvlaError, match="junk.hdf5"):
        demos.read_demos(path)


def test_truncated(tmp_path, shard):
    blob = shard.read_bytes()
    cut = tmp_path / "cut.hdf5"
    for frac in (0.1, 0.5, 0.9):
        cut.write_bytes(blob[: int(len(blob) * frac)])
        with pytest.raises(ArvlaError, match="cut.hdf5"):
            demos.read_demos(cut)


def test_missing_data_group(tmp_path):
    path = tmp_path / "nodata.hdf5"
    with h5py.File(path, "w") as f:
        f.create_group("mask")
    with pytest.raises(ArvlaError, match="no 'data' group") as err:
        demos.read_demos(path)
    assert "obs/agentview_rgb" in str(err.value)  # lists the expected keys


def test_missing_key_in_demo_3(tmp_path, episodes):
    path = tmp_path / "five.hdf5"
    demos.write_demos(path, episodes + episodes[:2], instruction="x", env_args={}, problem_name="p")
    with h5py.File(path, "a") as f:
        del f["data/demo_3/obs/agentview_rgb"]
    with pytest.raises(ArvlaError) as err:
        demos.read_demos(path)
    msg = str(err.value)
    assert "five.hdf5" in msg and "data/demo_3" in msg and "'obs/agentview_rgb'" in msg
    assert "expected keys: actions, rewards, dones, obs/agentview_rgb" in msg


def test_length_mismatch(shard):
    with h5py.File(shard, "a") as f:
        del f["data/demo_1/obs/ee_pos"]
        f["data/demo_1/obs/ee_pos"] = np.zeros((2, 3), np.float32)  # actions has 3
    with pytest.raises(ArvlaError, match=r"data/demo_1: 'obs/ee_pos' has 2 steps but 'actions' has 3"):
        demos.read_demos(shard)


def test_wrong_shape(shard):
    with h5py.File(shard, "a") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0/actions"] = np.zeros((5, 6), np.float32)
    with pytest.raises(ArvlaError, match=r"data/demo_0: 'actions' has shape \(5, 6\); expected \[T, 7\]|"
                                         r"data/demo_1: 'actions' has shape \(\d+, 7\); the file's first demo"):
        demos.read_demos(shard)
    with h5py.File(shard, "a") as f:
        del f["data/demo_0/actions"]
        f["data/demo_0/actions"] = np.zeros((5, 7, 1), np.float32)
    with pytest.raises(ArvlaError, match=r"data/demo_0: 'actions' has shape \(5, 7, 1\); expected \[T, D\]"):
        demos.read_demos(shard)


def test_wrong_image_dtype(shard):
    with h5py.File(shard, "a") as f:
        del f["data/demo_2/obs/eye_in_hand_rgb"]
        f["data/demo_2/obs/eye_in_hand_rgb"] = np.zeros((7, H, W, 3), np.float32)
    with pytest.raises(ArvlaError, match=r"data/demo_2: 'obs/eye_in_hand_rgb' has dtype float32; expected uint8"):
        demos.read_demos(shard)


def test_write_rejects_length_mismatch(tmp_path, episodes):
    bad = dataclasses.replace(episodes[0], joint_states=episodes[0].joint_states[:-1])
    with pytest.raises(ArvlaError, match=r"episode 0: 'obs/joint_states' has 4 steps but 'actions' has 5"):
        demos.write_demos(tmp_path / "x.hdf5", [bad], instruction="x", env_args={}, problem_name="p")


# ---------------------------------------------------------------------------------------------
# Windowing and sampling


def test_proprio_numpy_and_jax_agree(episodes):
    ep = episodes[0]
    p_np = proprio_from_obs(ep.ee_pos, ep.ee_ori, ep.gripper_states)
    p_jx = jax.jit(proprio_from_obs)(jnp.asarray(ep.ee_pos), jnp.asarray(ep.ee_ori), jnp.asarray(ep.gripper_states))
    assert isinstance(p_np, np.ndarray) and p_np.shape == (5, 8) and p_np.dtype == np.float32
    assert isinstance(p_jx, jax.Array)
    np.testing.assert_allclose(np.asarray(p_jx), p_np, rtol=1e-6)
    np.testing.assert_array_equal(p_np[:, :3], ep.ee_pos)
    sign = np.where(ep.ee_ori[:, :1] < 0, -1.0, 1.0)  # the hemisphere with x >= 0
    np.testing.assert_array_equal(p_np[:, 3:7], sign * ep.ee_ori)
    np.testing.assert_allclose(p_np[:, 7], ep.gripper_states.sum(-1), rtol=1e-6)


def test_proprio_orientation_is_continuous_through_the_tcp_pointing_down():
    """q and -q give the same proprio, and rotating through pi about x (the TCP pointing down,
    where w changes sign) moves the proprio quaternion continuously."""
    angle = np.pi + np.linspace(-0.05, 0.05, 21)  # about x, through pi
    q = np.stack([np.sin(angle / 2), 0 * angle, 0 * angle, np.cos(angle / 2)], -1).astype(np.float32)  # x y z w
    q[::2] *= -1  # the sign a quaternion source may give, flipping each step
    p = proprio_from_obs(np.zeros((21, 3), np.float32), q, np.zeros((21, 2), np.float32))[:, 3:7]
    assert np.abs(np.diff(p, axis=0)).max() < 0.03  # 0.005 rad per step; a sign flip would jump by 2
    np.testing.assert_allclose(np.linalg.norm(p, axis=-1), 1.0, rtol=1e-6)
    np.testing.assert_array_equal(p, proprio_from_obs(np.zeros((21, 3)), -q, np.zeros((21, 2)))[:, 3:7])


def test_windows_hand_computed(episodes):
    ds = data.make_windowed_dataset(episodes, n_frames=3, task_ids=[2, 0, 1])
    # episodes of 5, 3, 7 frames start at flat frames 0, 5, 8
    want = np.array(
        [[0, 0, 0], [0, 0, 1], [0, 1, 2], [1, 2, 3], [2, 3, 4],
         [5, 5, 5], [5, 5, 6], [5, 6, 7],
         [8, 8, 8], [8, 8, 9], [8, 9, 10], [9, 10, 11], [10, 11, 12], [11, 12, 13], [12, 13, 14]],
        np.int32,
    )  # fmt: skip
    np.testing.assert_array_equal(ds.window_idx, want)
    assert ds.window_idx.dtype == np.int32
    np.testing.assert_array_equal(ds.task_id, [2] * 5 + [0] * 3 + [1] * 7)
    assert ds.images.shape == (15, 2, H, W, 3) and ds.images.dtype == np.uint8
    np.testing.assert_array_equal(ds.images[9, 0], episodes[2].agentview_rgb[1])
    np.testing.assert_array_equal(ds.images[9, 1], episodes[2].eye_in_hand_rgb[1])
    np.testing.assert_array_equal(ds.actions[5:8], episodes[1].actions)
    assert ds.proprio.shape == (15, 8) and ds.proprio.dtype == np.float32


def test_window_of_one_frame(episodes):
    ds = data.make_windowed_dataset(episodes, n_frames=1)
    np.testing.assert_array_equal(ds.window_idx[:, 0], np.arange(15))
    np.testing.assert_array_equal(ds.task_id, np.zeros(15))


def test_windowed_dataset_errors(episodes):
    with pytest.raises(ArvlaError, match="task_ids"):
        data.make_windowed_dataset(episodes, task_ids=[0])
    with pytest.raises(ArvlaError, match="n_frames"):
        data.make_windowed_dataset(episodes, n_frames=0)


def test_sample_batch_shapes_and_targets(episodes):
    ds = jax.device_put(data.make_windowed_dataset(episodes, n_frames=4, task_ids=[0, 1, 2]))
    sample = jax.jit(data.sample_batch, static_argnums=2)
    batch = sample(ds, jax.random.key(0), 64)
    assert batch["images"].shape == (64, 4, 2, H, W, 3) and batch["images"].dtype == jnp.uint8
    assert batch["proprio"].shape == (64, 4, 8) and batch["proprio"].dtype == jnp.float32
    assert batch["actions"].shape == (64, 7) and batch["actions"].dtype == jnp.float32
    assert batch["task_id"].shape == (64,) and batch["task_id"].dtype == jnp.int32

    # Recover each sampled window from its last frame's proprio (unique per frame) and check that
    # the target is that frame's action and the window is the frame's own window.
    flat = np.asarray(ds.proprio)
    proprio = np.asarray(batch["proprio"])
    for b in range(64):
        last = int(np.flatnonzero((flat == proprio[b, -1]).all(-1))[0])
        window = np.asarray(ds.window_idx)[last]
        np.testing.assert_array_equal(np.asarray(batch["actions"][b]), np.asarray(ds.actions)[last])
        np.testing.assert_array_equal(proprio[b], flat[window])
        np.testing.assert_array_equal(np.asarray(batch["images"][b]), np.asarray(ds.images)[window])
        assert int(batch["task_id"][b]) == int(np.asarray(ds.task_id)[last])
    # different keys give different batches; the same key gives the same batch
    again = sample(ds, jax.random.key(0), 64)
    other = sample(ds, jax.random.key(1), 64)
    np.testing.assert_array_equal(np.asarray(again["actions"]), np.asarray(batch["actions"]))
    assert not np.array_equal(np.asarray(other["actions"]), np.asarray(batch["actions"]))


def test_six_joint_robot_round_trip_and_joint_proprio(tmp_path):
    """SO-101-style demos (6 joint targets, 6 joints) keep their widths; proprio can be the joints."""
    rng = np.random.default_rng(3)
    eps = []
    for n in (5, 7):
        ep = make_episode(rng, n)
        eps.append(dataclasses.replace(ep, actions=rng.normal(size=(n, 6)).astype(np.float32),
                                       joint_states=rng.normal(size=(n, 6)).astype(np.float32)))
    path = tmp_path / "so101.hdf5"
    demos.write_demos(path, eps, instruction="stack the blocks", env_args={"robot": "so101"}, problem_name="x")
    back = demos.read_demos(path).episodes
    np.testing.assert_array_equal(back[1].actions, eps[1].actions)
    ds = data.make_windowed_dataset(back, n_frames=2, proprio="joints")
    assert ds.actions.shape == (12, 6) and ds.proprio.shape == (12, 6)
    np.testing.assert_array_equal(ds.proprio[5:], eps[1].joint_states)
    with pytest.raises(ArvlaError, match="unknown proprio 'ee_vel'"):
        data.make_windowed_dataset(back, proprio="ee_vel")
    with pytest.raises(ArvlaError, match="one robot per dataset"):
        data.make_windowed_dataset([eps[0], make_episode(rng, 4)])

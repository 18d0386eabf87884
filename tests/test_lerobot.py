"""arvla_jax.lerobot: LeRobotDataset v3.0 export of HDF5 demos and import back.

Checked against LeRobot's documented v3.0 schema (meta/info.json, meta/tasks.parquet,
meta/episodes, meta/stats.json, data/ and videos/ path templates, column names and dtypes), not
by loading the export with `lerobot` itself: `pip install lerobot` (0.4.4 on Python 3.11) takes
about 5 minutes and pins numpy < 2.3, protobuf 6 and opencv-python-headless 4.12, below this
project's, so it cannot be a test extra here. An export of `arvla so101-collect` demos was checked
once with LeRobot 0.4.4 in a separate environment: `LeRobotDataset` (PyAV video backend) reads its
states and actions exactly, its task string and frames, with `delta_timestamps` and through a
DataLoader, and `lerobot-train --policy.type=act` ran 3 steps on it.
"""

import json

import av
import numpy as np
import pyarrow.parquet as pq
import pytest

from arvla_jax import lerobot_io as lio
from arvla_jax.demos import Episode, read_demos, write_demos
from arvla_jax.lerobot import export_lerobot, import_lerobot
from envs.errors import ArvlaError
from envs.so101.env import STATE_NAMES

H, W = 24, 32


def _frames(rng, n):
    """Smooth moving blobs, like rendered frames (noise would not survive any video codec)."""
    yy, xx = np.mgrid[0:H, 0:W]
    out = []
    for t in range(n):
        cx, cy = 8 + 2 * t + rng.uniform(-1, 1), 12 + rng.uniform(-2, 2)
        blob = np.exp(-((xx - cx) ** 2 + (yy - cy) ** 2) / 30.0)
        out.append(np.stack([200 * blob + 30, 120 * (1 - blob) + 40, 90 + 60 * yy / H], -1))
    return np.clip(out, 0, 255).astype(np.uint8)


def _episode(rng, n, joints, action_dim, success=True):
    return Episode(actions=rng.normal(size=(n, action_dim)).astype(np.float32),
                   agentview_rgb=_frames(rng, n), eye_in_hand_rgb=_frames(rng, n)[:, ::-1].copy(),
                   ee_pos=rng.normal(size=(n, 3)).astype(np.float32), ee_ori=rng.normal(size=(n, 4)).astype(np.float32),
                   gripper_states=rng.normal(size=(n, 2)).astype(np.float32),
                   joint_states=rng.normal(size=(n, joints)).astype(np.float32),
                   rewards=(np.arange(n) == n - 1).astype(np.float32), dones=(np.arange(n) == n - 1).astype(np.uint8),
                   success=success)


def _yuv420_round_trip(frames):
    """RGB -> yuv420p -> RGB without a codec: the loss of the pixel format alone (chroma at half resolution)."""
    return np.stack([av.VideoFrame.from_ndarray(f, format="rgb24").reformat(format="yuv420p")
                     .reformat(format="rgb24").to_ndarray() for f in frames])


@pytest.fixture(scope="module")
def so101_demos(tmp_path_factory):
    rng = np.random.default_rng(0)
    path = tmp_path_factory.mktemp("demos") / "pick_place_cup.hdf5"
    env_args = {"robot": "so101", "task": "pick_place_cup", "joint_names": list(STATE_NAMES), "control_hz": 30.0,
                "cameras": {"agentview_rgb": "top", "eye_in_hand_rgb": "side"}}
    write_demos(path, [_episode(rng, 6, 6, 6), _episode(rng, 9, 6, 6, success=False)],
                instruction="put the cup on the plate", env_args=env_args, problem_name="pick_place_cup",
                domain_name="heteromotion_so101")
    return path


@pytest.fixture(scope="module")
def exported(so101_demos, tmp_path_factory):
    out = tmp_path_factory.mktemp("lerobot") / "so101_cup"
    return out, export_lerobot(so101_demos, out, repo_id="arvla/so101_cup")


def test_export_follows_the_v30_layout(exported):
    out, summary = exported
    assert summary["episodes"] == 2 and summary["frames"] == 15 and summary["fps"] == 30
    info = json.loads((out / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0" and info["robot_type"] == "so101_follower" and info["fps"] == 30
    assert (info["total_episodes"], info["total_frames"], info["total_tasks"]) == (2, 15, 1)
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    feats = info["features"]
    assert feats["observation.state"]["names"] == [f"{m}.pos" for m in ("shoulder_pan", "shoulder_lift", "elbow_flex",
                                                                        "wrist_flex", "wrist_roll", "gripper")]
    assert feats["action"]["names"] == feats["observation.state"]["names"]
    cam = feats["observation.images.top"]
    assert cam["dtype"] == "video" and cam["shape"] == [H, W, 3] and cam["info"]["video.fps"] == 30
    assert "observation.images.side" in feats
    data = pq.read_table(out / "data/chunk-000/file-000.parquet")
    for name, dtype in (("timestamp", "float"), ("frame_index", "int64"), ("episode_index", "int64"),
                        ("index", "int64"), ("task_index", "int64")):
        assert str(data.schema.field(name).type) == dtype
    state_type = data.schema.field("observation.state").type  # HF datasets' Sequence(float32, length=6)
    assert state_type.list_size == 6 and str(state_type.value_type) == "float"
    np.testing.assert_array_equal(data.column("index").to_numpy(), np.arange(15))
    np.testing.assert_allclose(data.column("timestamp").to_numpy()[6:8], [0.0, 1 / 30], rtol=1e-6)
    episodes = lio.read_table(out / "meta/episodes/chunk-000/file-000.parquet")
    np.testing.assert_array_equal(episodes["dataset_from_index"], [0, 6])
    np.testing.assert_array_equal(episodes["dataset_to_index"], [6, 15])
    assert episodes["tasks"] == [["put the cup on the plate"]] * 2
    np.testing.assert_allclose(episodes["videos/observation.images.top/to_timestamp"], [6 / 30, 9 / 30])
    assert (out / "videos/observation.images.side/chunk-000/file-001.mp4").is_file()
    tasks = pq.read_table(out / "meta/tasks.parquet")
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["__index_level_0__"]
    assert lio.read_tasks(out / "meta/tasks.parquet") == ["put the cup on the plate"]


def test_stats_are_those_of_the_frames(exported, so101_demos):
    out, _ = exported
    stats = json.loads((out / "meta/stats.json").read_text())
    src = read_demos(so101_demos).episodes
    joints = np.concatenate([e.joint_states for e in src]).astype(np.float64)
    np.testing.assert_allclose(stats["observation.state"]["mean"], joints.mean(0), rtol=1e-12)
    np.testing.assert_allclose(stats["observation.state"]["q50"], np.median(joints, 0), rtol=1e-12)
    assert stats["observation.state"]["count"] == [15]
    top = np.concatenate([e.agentview_rgb for e in src]).reshape(-1, 3) / 255.0
    np.testing.assert_allclose(np.asarray(stats["observation.images.top"]["max"])[:, 0, 0], top.max(0))
    assert np.asarray(stats["observation.images.top"]["std"]).shape == (3, 1, 1)


def test_round_trip_exact_but_video(exported, so101_demos, tmp_path):
    out, _ = exported
    back_path = tmp_path / "back.hdf5"
    summary = import_lerobot(out, back_path)
    assert summary["episodes"] == 2
    src, back = read_demos(so101_demos), read_demos(back_path)
    assert back.instruction == src.instruction and back.env_args == src.env_args
    for a, b in zip(src.episodes, back.episodes):
        for key in ("actions", "joint_states", "ee_pos", "ee_ori", "gripper_states", "rewards", "dones"):
            np.testing.assert_array_equal(getattr(b, key), getattr(a, key), err_msg=key)
        assert b.success == a.success
        for key in ("agentview_rgb", "eye_in_hand_rgb"):  # H.264 at crf 10 adds little to yuv420p's own loss
            err = np.abs(getattr(b, key).astype(int) - getattr(a, key).astype(int))
            assert getattr(b, key).shape == getattr(a, key).shape
            floor = np.abs(_yuv420_round_trip(getattr(a, key)).astype(int) - getattr(a, key).astype(int))
            assert err.mean() < floor.mean() + 0.5 and err.max() <= floor.max() + 8, (key, err.mean(), floor.mean())


def test_import_of_a_foreign_dataset_fills_what_it_lacks(exported, tmp_path):
    out, _ = exported
    (out / "meta/arvla.json").rename(tmp_path / "arvla.json")  # as if recorded by LeRobot itself
    try:
        back = read_demos(import_lerobot(out, tmp_path / "foreign.hdf5")["out"])
    finally:
        (tmp_path / "arvla.json").rename(out / "meta/arvla.json")
    assert back.env_args["source"] == "lerobot" and back.env_args["control_hz"] == 30.0
    assert back.env_args["joint_names"] == list(STATE_NAMES)
    assert [e.success for e in back.episodes] == [True, True]  # done on the last frame


def test_refusals(exported, so101_demos, tmp_path):
    out, _ = exported
    with pytest.raises(ArvlaError, match="not empty"):
        export_lerobot(so101_demos, out)
    with pytest.raises(ArvlaError, match="no meta/info.json"):
        import_lerobot(tmp_path, tmp_path / "x.hdf5")
    with pytest.raises(ArvlaError, match="task_index 3"):
        import_lerobot(out, tmp_path / "x.hdf5", task_index=3)


def test_franka_round_trip_puts_the_fingers_in_the_state(tmp_path):
    rng = np.random.default_rng(1)
    src_path = tmp_path / "libero_spatial_0.hdf5"
    write_demos(src_path, [_episode(rng, 5, 7, 7), _episode(rng, 4, 7, 7)], instruction="pick up the black bowl",
                env_args={"task": "libero_spatial/0", "control_hz": 20.0}, problem_name="libero_spatial/0")
    out = tmp_path / "franka"
    summary = export_lerobot(src_path, out)
    assert summary["fps"] == 20 and summary["robot_type"] == "franka_panda"
    assert summary["cameras"] == ["observation.images.agentview", "observation.images.eye_in_hand"]
    feats = json.loads((out / "meta/info.json").read_text())["features"]
    assert feats["observation.state"]["names"][7:] == ["finger_joint1.pos", "finger_joint2.pos"]
    assert feats["action"]["shape"] == [7] and "observation.gripper_states" not in feats
    src, back = read_demos(src_path), read_demos(import_lerobot(out, tmp_path / "back.hdf5")["out"])
    for a, b in zip(src.episodes, back.episodes):
        for key in ("actions", "joint_states", "ee_pos", "ee_ori", "gripper_states", "rewards", "dones"):
            np.testing.assert_array_equal(getattr(b, key), getattr(a, key), err_msg=key)

"""envs.gym_adapter: Gymnasium's own env checker on one SO-101 world, and the vector adapter's
NEXT_STEP autoreset, reset_mask, spaces and rendered frames against the project's env."""

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from gymnasium.vector import AutoresetMode

from envs.env import camera_key
from envs.errors import ArvlaError
from envs.gym_adapter import RobotGymEnv, RobotVectorEnv
from envs.so101.env import So101Env, So101EnvConfig

N = 3


@pytest.fixture(scope="module")
def so101():
    return So101Env(So101EnvConfig(task="pick_place_cup", cameras=("top",), image_width=32, image_height=24))


@pytest.fixture(scope="module")
def venv(so101):
    return RobotVectorEnv(so101, N, max_episode_steps=2, render_mode="rgb_array")


def test_single_world_env_passes_gymnasiums_checker():
    """On a world without cameras (compiles fast); the vector test below checks the rendered frames."""
    env = RobotGymEnv(So101Env(So101EnvConfig(task="pick_place_cup", render=False)), max_episode_steps=3)
    check_env(env)  # raises on any deviation from gymnasium.Env's contract (spaces, seeding, types)
    obs, info = env.reset(seed=3)
    assert env.observation_space.contains(obs) and isinstance(info["success"], bool)
    assert set(obs) == {"proprio", "joint_states", "ee_pos", "ee_ori", "gripper_states"}
    steps = [env.step(obs["joint_states"]) for _ in range(3)]
    assert [s[3] for s in steps] == [False, False, True]  # truncated at max_episode_steps
    assert all(isinstance(s[1], float) and isinstance(s[2], bool) for s in steps)
    again, _ = env.reset(seed=3)
    np.testing.assert_array_equal(again["joint_states"], obs["joint_states"])


def test_vector_spaces_and_metadata(venv, so101):
    assert isinstance(venv, gymnasium.vector.VectorEnv)
    assert venv.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert venv.metadata["render_fps"] == so101.cfg.control_hz
    assert venv.action_space.shape == (N, 6)
    np.testing.assert_array_equal(venv.single_action_space.low, np.asarray(so101.action_spec.low, np.float32))
    assert venv.observation_space[camera_key("top")].shape == (N, 24, 32, 3)
    assert venv.observation_space["joint_states"].dtype == np.float32


def test_next_step_autoreset_per_world(venv, so101):
    first, info = venv.reset(seed=0, options={"init_index": [0, 1, 2]})
    assert venv.observation_space.contains(first)
    np.testing.assert_array_equal(info["init_index"], [0, 1, 2])
    hold = np.asarray(so101.init_qpos[:N][:, np.asarray(so101.scene.robot_qpos_adr)], np.float32)
    obs, reward, term, trunc, info = venv.step(hold)
    assert not trunc.any() and list(info["elapsed_steps"]) == [1, 1, 1]
    venv.reset(options={"reset_mask": np.array([True, False, False]), "init_index": 0})
    obs, reward, term, trunc, info = venv.step(hold)  # world 0: step 1 of its new episode; 1, 2: step 2
    np.testing.assert_array_equal(trunc | term, [False, True, True])
    assert list(info["elapsed_steps"]) == [1, 2, 2]
    obs, reward, term, trunc, info = venv.step(hold)  # worlds 1, 2 reset (their action ignored); world 0 ends
    np.testing.assert_array_equal(trunc | term, [True, False, False])
    np.testing.assert_array_equal(reward[1:], 0.0)
    assert list(info["elapsed_steps"]) == [2, 0, 0]
    frames = venv.render()
    assert len(frames) == N
    for i in range(N):
        np.testing.assert_array_equal(frames[i], obs[camera_key("top")][i])
    fresh, _ = venv.reset(options={"init_index": info["init_index"]})  # what reset gives for the drawn states
    for key in ("joint_states", "ee_pos", camera_key("top")):
        np.testing.assert_array_equal(obs[key][1:], fresh[key][1:])
        assert not np.array_equal(obs[key][0], fresh[key][0]) or key == camera_key("top")


def test_bad_actions_and_options_are_refused(venv):
    venv.reset(seed=1)
    with pytest.raises(ArvlaError, match="shape"):
        venv.step(np.zeros((N + 1, 6), np.float32))
    with pytest.raises(ArvlaError, match="non-finite action for world"):
        venv.step(np.full((N, 6), np.nan, np.float32))
    with pytest.raises(ArvlaError, match="init_index"):
        venv.reset(options={"init_index": 10_000})
    with pytest.raises(ArvlaError, match="render_mode"):
        RobotVectorEnv(venv.env, 1, render_mode="human")

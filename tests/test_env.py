"""The LIBERO env end to end on the C backend: brax contract and wrappers, controller, expert,
predicate, stored initial states, demonstration collection into HDF5; and the env protocol
(envs.env) that the LIBERO and SO-101 envs share."""

import inspect

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.envs.wrappers import training as brax_training

from arvla_jax.experiments.collect import make_collect_fn, trajectories_to_episodes
from arvla_jax.data import read_demos, write_demos
from envs.env import INFO_KEYS, LOW_DIM_KEYS, ActionSpec, RobotEnv, camera_key
from envs.errors import ArvlaError
from envs.libero import objects as objects_lib
from envs.libero import predicates
from envs.libero.pick_place_expert import expert_for_task
from envs.libero.env import EnvConfig, LiberoEnv, make_env
from envs.libero.tasks import TASKS, get_task
from envs.so101 import robot as so101
from envs.so101.env import So101Env, So101EnvConfig, make_so101_env

IMAGE = 32


@pytest.fixture(scope="module")
def env():
    return LiberoEnv(EnvConfig(render=True, image_size=IMAGE))


@pytest.fixture(scope="module")
def expert_run(env):
    """The expert on 4 initial states, max 120 steps (its episodes take about 70)."""
    collect = jax.jit(make_collect_fn(env, 120))
    return jax.device_get(collect(jnp.arange(4), jax.random.PRNGKey(0)))


def test_unknown_task_lists_valid_names():
    with pytest.raises(ArvlaError, match="libero_spatial/0"):
        get_task("libero_spatial/99")


def test_task_spec_is_libero_task0():
    task = TASKS["libero_spatial/0"]
    assert task.instruction == "pick up the black bowl between the plate and the ramekin and place it on the plate"
    assert task.max_steps == 220
    assert task.goal == (("on", "akita_black_bowl_1", "plate_1"),)


def test_initial_states_are_fixed_settled_and_in_relation(env):
    q = np.asarray(env.init_qpos)
    assert q.shape == (50, env.mj_model.nq)
    adr = dict(zip(env.scene.object_names, env.scene.object_qpos_adr))
    bowl, plate, ramekin = (q[:, adr[n]:adr[n] + 3] for n in
                            ("akita_black_bowl_1", "plate_1", "glazed_rim_porcelain_ramekin_1"))
    # Resting on the table, and the bowl lies between the ramekin and the plate (along x).
    np.testing.assert_allclose(bowl[:, 2], env.scene.table_top_z, atol=3e-3)
    assert np.all((ramekin[:, 0] < bowl[:, 0]) & (bowl[:, 0] < plate[:, 0]))
    assert len({tuple(np.round(r, 4)) for r in bowl}) == 50  # 50 distinct states


def test_brax_wrappers_batch_limit_and_reset(env):
    wrapped = brax_training.AutoResetWrapper(
        brax_training.VmapWrapper(brax_training.EpisodeWrapper(env, episode_length=3, action_repeat=1)))
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    assert state.obs["agentview_rgb"].shape == (2, IMAGE, IMAGE, 3)
    assert state.obs["agentview_rgb"].dtype == jnp.uint8
    assert state.obs["proprio"].shape == (2, 8)
    step = jax.jit(wrapped.step)
    action = jnp.zeros((2, 7)).at[:, 0].set(1.0)
    first = state.pipeline_state.qpos
    for t in range(3):
        state = step(state, action)
    # At the 3rd step the episode limit fires and the auto-reset restores the first state.
    assert np.all(np.asarray(state.done) == 1.0)
    np.testing.assert_allclose(state.pipeline_state.qpos, first, atol=1e-6)
    assert env.action_size == 7 and env.observation_size["proprio"] == (8,)


def test_controller_moves_tcp_along_the_commanded_axis(env):
    s0 = jax.jit(env.reset_to)(0)
    step = jax.jit(env.step)
    tcp = env.scene.tcp_site
    for axis in range(3):
        s = s0
        for _ in range(5):
            s = step(s, jnp.zeros(7).at[axis].set(0.5).at[6].set(-1.0))
        delta = np.asarray(s.pipeline_state.site_xpos[tcp] - s0.pipeline_state.site_xpos[tcp])
        assert delta[axis] > 0.03, (axis, delta)  # 5 steps x 2.5 cm commanded
        off = np.delete(np.abs(delta), axis)
        assert off.max() < 0.3 * delta[axis], (axis, delta)
    # A zero action holds the pose (gravity is compensated).
    s = s0
    for _ in range(10):
        s = step(s, jnp.zeros(7).at[6].set(-1.0))
    drift = np.linalg.norm(np.asarray(s.pipeline_state.site_xpos[tcp] - s0.pipeline_state.site_xpos[tcp]))
    assert drift < 2e-3


def test_on_predicate_both_sides_of_threshold(env):
    s = jax.jit(env.reset_to)(0).pipeline_state
    bowl, plate = env.body["akita_black_bowl_1"], env.body["plate_1"]
    above = s.xpos.at[bowl].set(s.xpos[plate] + jnp.array([0.02, 0.0, 0.01]))
    contact = s.body_contact.at[bowl, plate].set(True).at[plate, bowl].set(True)
    assert bool(predicates.on(s.replace(xpos=above, body_contact=contact), bowl, plate))
    far = s.xpos.at[bowl].set(s.xpos[plate] + jnp.array([0.031, 0.0, 0.01]))  # past LIBERO's 3 cm
    assert not bool(predicates.on(s.replace(xpos=far, body_contact=contact), bowl, plate))
    assert not bool(predicates.on(s.replace(xpos=above), bowl, plate))  # no contact
    below = s.xpos.at[bowl].set(s.xpos[plate] - jnp.array([0.0, 0.0, 0.001]))
    assert not bool(predicates.on(s.replace(xpos=below, body_contact=contact), bowl, plate))
    # In the initial state the goal does not hold.
    assert not bool(predicates.goal_holds(s, env.goal))


def test_expert_succeeds_and_demos_round_trip(env, expert_run, tmp_path):
    assert np.all(expert_run["first_success"] >= 0), expert_run["first_success"]
    episodes = trajectories_to_episodes(expert_run)
    assert len(episodes) == 4
    ep = episodes[0]
    assert ep.agentview_rgb.shape[1:] == (IMAGE, IMAGE, 3) and ep.agentview_rgb.dtype == np.uint8
    assert ep.dones[-1] == 1 and ep.rewards[-1] == 1.0 and ep.dones[:-1].sum() == 0
    assert np.all(np.abs(ep.actions) <= 1.0)
    path = tmp_path / "demos.hdf5"
    write_demos(path, episodes, instruction=env.task.instruction, env_args={"task": env.task.name},
                problem_name=env.task.name)
    back = read_demos(path)
    assert back.instruction == env.task.instruction
    np.testing.assert_array_equal(back.episodes[2].eye_in_hand_rgb, episodes[2].eye_in_hand_rgb)
    np.testing.assert_array_equal(back.episodes[3].actions, episodes[3].actions)


def test_expert_labels_states_from_proprio_consistently(env, expert_run):
    # The proprio vector in the observations is ee_pos + quaternion + gripper width.
    proprio = expert_run["proprio"][0]
    np.testing.assert_allclose(proprio[:, :3], expert_run["ee_pos"][0], atol=1e-6)
    np.testing.assert_allclose(np.linalg.norm(proprio[:, 3:7], axis=-1), 1.0, atol=1e-4)
    np.testing.assert_allclose(proprio[:, 7], expert_run["gripper_states"][0].sum(-1), atol=1e-6)
    # The gripper closes during the episode and the bowl ends up on the plate.
    assert proprio[:, 7].min() < 0.03 and proprio[0, 7] > 0.075


def test_make_env_wraps_with_brax():
    env = make_env(EnvConfig(render=False), batched=True, episode_length=5, auto_reset=True)
    assert isinstance(env, brax_training.AutoResetWrapper)
    assert isinstance(env.unwrapped, LiberoEnv)


def test_expert_config_for_task(env):
    cfg, idx, _, _ = expert_for_task(env)
    assert idx.pick_body == env.body["akita_black_bowl_1"] and idx.place_body == env.body["plate_1"]
    # the bowl's walls, pinched at their mid-plane: 4.95 cm from the axis of the 10.7 cm bowl
    assert cfg.grasp_radius_m == pytest.approx(objects_lib.bowl_wall_centre_radius_m())
    assert 0.045 < cfg.grasp_radius_m < 0.055


# ------------------------------------------------------------------------------- the env protocol


@pytest.fixture(scope="module")
def so101_env():
    return So101Env(So101EnvConfig(task="pick_place_cup", cameras=("top", "side", "wrist_cam"), image_width=32,
                                   image_height=24))


def _signature(env):
    return [(p.name, p.default) for p in inspect.signature(env.reset_to).parameters.values()]


def test_both_envs_share_reset_to_the_observation_layout_and_info(env, so101_env):
    assert _signature(env) == _signature(so101_env) == [
        ("init_index", inspect.Parameter.empty), ("render_params", None), ("task_index", 0), ("qpos", None)]
    cases = ((env, ("agentview", "eye_in_hand"), (IMAGE, IMAGE), 8, 7, jnp.zeros(7)),
             (so101_env, ("top", "side", "wrist_cam"), (24, 32), 6, 6, None))
    for e, cameras, image_hw, n_proprio, n_joints, action in cases:
        assert isinstance(e, RobotEnv) and e.cameras == cameras
        state = jax.jit(e.reset_to)(0)
        action = state.obs["proprio"] if action is None else action  # SO-101: hold the joints
        for s in (state, jax.jit(e.step)(state, action)):
            assert set(s.obs) == set(e.observation_size) == {*LOW_DIM_KEYS, *(camera_key(c) for c in cameras)}
            for key, shape in e.observation_size.items():
                assert s.obs[key].shape == shape, (key, s.obs[key].shape)
                assert s.obs[key].dtype == (jnp.uint8 if key.endswith("_rgb") else jnp.float32), key
            assert set(INFO_KEYS) <= set(s.info) and int(s.info["task_index"]) == 0
            assert s.obs["proprio"].shape == (n_proprio,) and s.obs["joint_states"].shape == (n_joints,)
            assert s.obs[camera_key(cameras[0])].shape == (*image_hw, 3)
            np.testing.assert_allclose(np.linalg.norm(s.obs["ee_ori"]), 1.0, atol=1e-5)
            np.testing.assert_array_equal(s.obs["ee_pos"], s.pipeline_state.site_xpos[e.scene.tcp_site])
    assert {"goal", "score"} <= set(state.info)  # SO-101's own info


def test_so101_observation_is_what_its_demos_record(so101_env):
    s = jax.jit(so101_env.reset_to)(4)
    phys, scene = s.pipeline_state, so101_env.scene
    np.testing.assert_array_equal(s.obs["proprio"], s.obs["joint_states"])  # "joint" mode: radians
    np.testing.assert_array_equal(s.obs["joint_states"], phys.qpos[np.asarray(scene.robot_qpos_adr)])
    np.testing.assert_array_equal(s.obs["gripper_states"], [phys.qpos[scene.robot_qpos_adr[5]],
                                                            phys.ctrl[scene.robot_actuators[5]]])


def test_action_specs():
    spec = LiberoEnv(EnvConfig(render=False)).action_spec
    assert isinstance(spec, ActionSpec) and spec.size == 7 and spec.low == (-1.0,) * 7 and spec.high == (1.0,) * 7
    assert spec.units
    for mode in ("joint", "joint_normalized", "ee_delta"):
        e = So101Env(So101EnvConfig(task="pick_place_cup", render=False, action_mode=mode))
        spec = e.action_spec
        assert spec.size == e.action_size == 6 and len(spec.low) == len(spec.high) == 6 and spec.units
        assert all(lo < hi for lo, hi in zip(spec.low, spec.high))
        if mode == "joint":
            np.testing.assert_allclose(spec.low, so101.CTRL_RANGES_RAD[:, 0], atol=1e-5)
            np.testing.assert_allclose(spec.high, so101.CTRL_RANGES_RAD[:, 1], atol=1e-5)
        elif mode == "joint_normalized":
            np.testing.assert_array_equal(np.stack([spec.low, spec.high], 1), so101.NORM_RANGES)
        else:
            assert spec.low[:5] == (-np.inf,) * 5 and spec.high[:5] == (np.inf,) * 5
    with pytest.raises(ArvlaError, match="low and high"):
        ActionSpec(2, (0.0,), (1.0, 1.0), "bad")


def test_so101_reset_to_task_index_and_qpos_override():
    e = So101Env(So101EnvConfig(task="pick_place_cup", render=False))
    with pytest.raises(ArvlaError, match="task_index must be 0"):
        e.reset_to(0, task_index=1)
    reset = jax.jit(e.reset_to)
    stored = reset(2)
    same = jax.jit(lambda i, q: e.reset_to(i, qpos=q))(2, e.init_qpos[2])
    np.testing.assert_array_equal(same.pipeline_state.qpos, stored.pipeline_state.qpos)
    np.testing.assert_array_equal(same.obs["proprio"], stored.obs["proprio"])
    other = jax.jit(lambda i, q: e.reset_to(i, qpos=q))(2, e.init_qpos[5])
    np.testing.assert_array_equal(other.pipeline_state.qpos, reset(5).pipeline_state.qpos)
    np.testing.assert_array_equal(other.info["goal"], e.init_goal[2])  # the goal of row init_index
    assert int(other.info["init_index"]) == 2


def test_make_so101_env_wraps_with_brax():
    wrapped = make_so101_env(So101EnvConfig(task="pick_place_cup", render=False), batched=True, episode_length=2,
                             auto_reset=True)
    assert isinstance(wrapped, brax_training.AutoResetWrapper) and isinstance(wrapped.unwrapped, So101Env)
    state = jax.jit(wrapped.reset)(jax.random.split(jax.random.PRNGKey(0), 2))
    assert state.obs["proprio"].shape == (2, 6)
    first = state.pipeline_state.qpos
    step = jax.jit(wrapped.step)
    for _ in range(2):
        state = step(state, state.obs["proprio"])
    assert np.all(np.asarray(state.done) == 1.0)
    np.testing.assert_allclose(state.pipeline_state.qpos, first, atol=1e-6)

"""brax's own PPO (`brax.training.agents.ppo.train`, unchanged) on both robots' envs: the flat
`state` observation (`state_obs=True`), `step` keeping the metrics that brax's wrappers add, and
jax's removed `device_put_replicated` put back by `arvla_jax.brax_compat`.

Each env trains for two PPO training steps (one epoch) on the 4 host devices that conftest.py
forces, so brax pmaps the C backend's physics callback over them; brax's evaluator runs after.
"""

import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from brax.training.agents.ppo import networks as ppo_networks
from brax.training.agents.ppo import train as ppo

from arvla_jax import brax_compat
from envs.env import flat_state
from envs.libero.env import EnvConfig, LiberoEnv
from envs.so101.env import So101Env, So101EnvConfig

EPISODE = 4  # env steps per episode, training and eval
STEPS_PER_TRAINING_STEP = 8  # batch_size * unroll_length * num_minibatches
# The smallest run of the real loop: num_timesteps = 2 training steps in one epoch, then one eval
# (num_evals=1; a second eval would compile brax's eval program again). Small networks.
PPO_ARGS = dict(num_timesteps=2 * STEPS_PER_TRAINING_STEP, episode_length=EPISODE, num_envs=4, batch_size=4,
                num_minibatches=1, unroll_length=2, num_updates_per_batch=1, num_evals=1, num_eval_envs=4,
                learning_rate=1e-2, normalize_observations=True, seed=0,
                network_factory=functools.partial(ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=(16,),
                                                  value_hidden_layer_sizes=(16,)))


def _train(env):
    """(metrics, {env step: (normalizer, policy, value) params}) of one PPO run on `env`."""
    brax_compat.install()
    snapshots = {}

    def keep(step, make_policy, params):
        snapshots[step] = jax.device_get(params)

    _, params, metrics = ppo.train(environment=env, policy_params_fn=keep, **PPO_ARGS)
    return metrics, params, snapshots


@pytest.fixture(scope="module")
def libero_run():
    env = LiberoEnv(EnvConfig(task="libero_spatial/0", backend="c", render=False, state_obs=True))
    return (env, *_train(env))


@pytest.fixture(scope="module")
def so101_run():
    env = So101Env(So101EnvConfig(task="pick_place_cup", backend="c", render=False, state_obs=True))
    return (env, *_train(env))


def _check_trained(env, metrics, params, snapshots, n_joints):
    final = PPO_ARGS["num_timesteps"]
    assert sorted(snapshots) == [0, final]  # the initial policy and the one after the epoch
    # Training changed the policy: every layer's weights moved from their initial values.
    moved = jax.tree.map(lambda a, b: float(np.max(np.abs(np.asarray(a) - np.asarray(b)))),
                         snapshots[0][1], snapshots[final][1])
    assert min(jax.tree.leaves(moved)) > 1e-4, moved
    np.testing.assert_array_equal(jax.tree.leaves(snapshots[final][1])[0], jax.tree.leaves(params[1])[0])
    for name in ("training/policy_loss", "training/v_loss", "training/entropy_loss", "eval/episode_reward",
                 "eval/episode_success"):
        assert name in metrics, sorted(metrics)
    for name, value in metrics.items():
        assert np.all(np.isfinite(value)), (name, value)
    # Reward and success are the 0/1 success per step, summed over an episode of EPISODE steps.
    assert 0.0 <= float(metrics["eval/episode_reward"]) <= EPISODE
    assert 0.0 <= float(metrics["eval/episode_success"]) <= EPISODE
    assert 1.0 <= float(metrics["eval/avg_episode_length"]) <= EPISODE
    # The normalizer saw the flat state that env.observation_size announces, and its running mean
    # of the state's joint and TCP blocks is the mean of the env's own joint_states / ee_pos / ee_ori.
    mean = params[0].mean
    assert mean["state"].shape == env.observation_size["state"]
    np.testing.assert_allclose(mean["state"][:n_joints][:mean["joint_states"].shape[0]], mean["joint_states"],
                               atol=1e-5)
    tcp = 2 * n_joints
    np.testing.assert_allclose(mean["state"][tcp:tcp + 3], mean["ee_pos"], atol=1e-5)
    np.testing.assert_allclose(mean["state"][tcp + 3:tcp + 7], mean["ee_ori"], atol=1e-5)


def test_ppo_trains_on_libero_with_state_observations(libero_run):
    env, metrics, params, snapshots = libero_run
    # 9 joints (7 arm + 2 fingers), positions and velocities, the TCP, then the movable objects.
    assert env.observation_size["state"] == (2 * 9 + 7 + 7 * len(env.state_bodies),)
    _check_trained(env, metrics, params, snapshots, n_joints=9)


def test_ppo_trains_on_so101_with_state_observations(so101_run):
    env, metrics, params, snapshots = so101_run
    assert env.observation_size["state"] == (2 * 6 + 7 + 7 * len(env.state_bodies),)
    assert env.state_bodies[-1] == env.scene.hand_body
    _check_trained(env, metrics, params, snapshots, n_joints=6)
    assert "eval/episode_score" in metrics  # the env's own metric, summed by brax's wrappers


def test_flat_state_order():
    """joints, velocities, TCP position and (x, y, z, w) quaternion, then each body's pose."""
    body_quat_wxyz = jnp.asarray([[1.0, 0.0, 0.0, 0.0], [0.5, 0.5, 0.5, 0.5]])
    state = flat_state(jnp.asarray([1.0, 2.0]), jnp.asarray([3.0, 4.0]), jnp.asarray([5.0, 6.0, 7.0]),
                       jnp.asarray([0.0, 0.0, 0.0, 1.0]), jnp.asarray([[8.0, 9.0, 10.0], [11.0, 12.0, 13.0]]),
                       body_quat_wxyz)
    expected = [1, 2, 3, 4, 5, 6, 7, 0, 0, 0, 1, 8, 9, 10, 0, 0, 0, 1, 11, 12, 13, 0.5, 0.5, 0.5, 0.5]
    assert state.dtype == jnp.float32
    np.testing.assert_array_equal(state, np.asarray(expected, np.float32))


def test_device_put_replicated_shim_is_pmaps_layout():
    devices = jax.local_devices()
    tree = {"w": jnp.arange(3.0), "step": 7}
    out = brax_compat.device_put_replicated(tree, devices)
    assert out["w"].shape == (len(devices), 3) and out["step"].shape == (len(devices),)
    shards = sorted(out["w"].addressable_shards, key=lambda s: devices.index(s.device))
    assert [s.device for s in shards] == devices  # one copy on each device
    for s in shards:
        np.testing.assert_array_equal(s.data, [[0.0, 1.0, 2.0]])
    np.testing.assert_array_equal(jax.pmap(lambda x: x * 2)(out["w"]), np.tile([0.0, 2.0, 4.0], (len(devices), 1)))
    brax_compat.install()
    assert brax_compat.install() is False  # jax has the function now: nothing changes

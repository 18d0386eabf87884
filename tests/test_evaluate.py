"""The closed-loop rollout: one jitted scan of policy (or expert), renderer, controller and physics."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from arvla_jax import normalize as norm_lib
from arvla_jax import policy as policy_lib
from arvla_jax.evaluate import format_table, make_evaluator, make_policy_rollout, summarize
from arvla_jax.experiments.collect import make_collect_fn
from arvla_jax.language import get_encoder
from envs.errors import ArvlaError
from envs.libero.env import EnvConfig, LiberoEnv

IMAGE = 32
CFG = dataclasses.replace(policy_lib.ARVLATConfig.tiny(), image_size=IMAGE, vision_pool="spatial_softmax")


@pytest.fixture(scope="module")
def env():
    return LiberoEnv(EnvConfig(render=True, image_size=IMAGE))


def test_expert_rollout_matches_collection(env):
    idx = jnp.arange(3)
    result = jax.device_get(jax.jit(make_policy_rollout(env, None, 100, expert=True))(None, None, None, idx))
    traj = jax.device_get(jax.jit(make_collect_fn(env, 100))(idx, jax.random.PRNGKey(0)))
    assert np.all(result["success"])
    # Same protocol, same dynamics: the evaluation stops at the step after which the goal holds.
    np.testing.assert_array_equal(result["length"], traj["first_success"] + 1)


def test_policy_rollout_shapes_and_video_frames(env):
    params = policy_lib.init(jax.random.PRNGKey(0), CFG)
    stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                 passthrough=np.zeros(7, bool))
    rollout = jax.jit(make_policy_rollout(env, CFG, 12, record=True))
    result = jax.device_get(rollout(params, stats, jnp.zeros(CFG.lang_dim), jnp.arange(2)))
    assert result["success"].shape == (2,) and not result["nan_action"].any()
    assert result["agentview_rgb"].shape == (2, 13, IMAGE, IMAGE, 3)  # initial frame + 12 steps
    assert np.all(result["length"] == 12)  # an untrained policy does not finish in 12 steps
    row = summarize("libero_spatial/0", result, 1.0, policy_name="arvlat")
    assert row["success_rate"] == 0.0 and row["episodes"] == 2
    assert "libero_spatial/0" in format_table([row])
    assert result["healthy"].all() and np.all(result["unhealthy_step"] == -1) and row["unhealthy"] == 0
    # a broken checkpoint: every action NaN. Each is replaced by the hold action and its world
    # reported unhealthy (counted apart, not as a failure); nothing raises
    broken = jax.tree.map(lambda x: jnp.full_like(x, jnp.nan), params)
    bad = jax.device_get(rollout(broken, stats, jnp.zeros(CFG.lang_dim), jnp.arange(2)))
    assert bad["nan_action"].all() and not bad["healthy"].any() and np.all(bad["unhealthy_step"] == 0)
    bad_row = summarize("libero_spatial/0", bad, 1.0, policy_name="arvlat")
    assert (bad_row["unhealthy"], bad_row["unhealthy_episodes"], bad_row["success_rate"]) == (2, [0, 1], None)
    assert format_table([bad_row]).splitlines()[-1].split()[-4:] == ["2", "-", "-", "2"]


def test_nan_actions_are_reported_with_the_episode():
    result = {"success": np.array([False, False]), "length": np.array([5, 5]),
              "nan_action": np.array([False, True])}
    with pytest.raises(ArvlaError, match=r"episodes \[1\]"):
        summarize("libero_spatial/0", result, 1.0, policy_name="arvlat")


def test_evaluator_serves_every_condition_with_one_compile(env):
    """Render, state and language perturbations are all arguments of the same compiled rollout;
    the distractor condition starts from cluttered states (visible in the first agentview frame)."""
    params = policy_lib.init(jax.random.PRNGKey(0), CFG)
    stats = norm_lib.ActionStats(p01=-np.ones(7, np.float32), p99=np.ones(7, np.float32),
                                 passthrough=np.zeros(7, bool))
    evaluate = make_evaluator(env, CFG, get_encoder("hash"), 2, record=True)
    out = {c: evaluate(params, stats, c) for c in ("none", "distractor", "paraphrase")}
    assert "compile_s" in out["none"][0]
    assert all("compile_s" not in out[c][0] for c in ("distractor", "paraphrase"))
    assert out["paraphrase"][0]["instruction"] != env.task.instruction
    first = {c: np.asarray(out[c][1]["agentview_rgb"][:, 0], np.int32) for c in out}
    np.testing.assert_array_equal(first["none"], first["paraphrase"])   # same states, same look
    changed = np.any(first["none"] != first["distractor"], axis=-1).mean(axis=(1, 2))
    assert np.all(changed > 0.002), changed   # every episode shows clutter

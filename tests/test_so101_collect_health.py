"""SO-101 collection through the real rollout: a world whose expert sent a NaN action is unhealthy,
and its episode is never written as a demonstration, even when the task then succeeds."""

import jax.numpy as jnp
import numpy as np

from arvla_jax.data import read_demos
from arvla_jax.experiments import so101_collect
from envs.rollout import Agent

TASK = "pick_place_cup"
NAN_INIT = 1  # the initial state whose world gets a NaN action at its first step
EXPERT = so101_collect.expert_agent


def _nan_at_first_step(cfg, plan, scene):
    expert = EXPERT(cfg, plan, scene)

    def act(carry, state, key):
        inner, t = carry
        action, inner, aux = expert.act(inner, state, key)
        bad = (state.info["init_index"] == NAN_INIT) & (t == 0)
        return jnp.where(bad, jnp.nan, action), (inner, t + 1), aux

    return Agent(lambda state: (expert.init(state), jnp.int32(0)), act)


def test_a_world_given_a_nan_action_is_counted_and_not_written(tmp_path, monkeypatch):
    monkeypatch.setattr(so101_collect, "expert_agent", _nan_at_first_step)
    out = tmp_path / f"{TASK}.hdf5"
    summary = so101_collect.collect_task(TASK, str(out), 2, render=False, batch_size=2, progress=False)
    assert summary["unhealthy"] == 1 and summary["n_demos"] == 2
    env = so101_collect.make_env(TASK, render=False)
    starts = np.asarray(env.init_qpos)[:, list(env.scene.robot_qpos_adr)]  # [N, 6] each state's joints
    got = [int(np.argmin(np.abs(starts - ep.joint_states[0]).sum(1))) for ep in read_demos(out).episodes]
    assert NAN_INIT not in got and len(got) == 2

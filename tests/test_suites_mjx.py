"""MJX on a suite scene: the LIBERO-Spatial model (every fixture, five objects, three parked
spares) stepped by MJX agrees with MuJoCo C through the expert's reach, grasp and lift.

One world, 90 control steps (900 physics steps) after the 10 settle steps; MJX compiles for
about a minute on a 2-core CPU, so this is the only MJX rollout in the tests.
"""

from __future__ import annotations

import jax
import numpy as np
import pytest

from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.experts import expert_agent, task_expert
from envs.rollout import rollout

TASK = "libero_spatial/0"
STEPS = 90


def _record_physics(state, action, aux, next_state):
    return {"xpos": next_state.pipeline_state.xpos, "qpos": next_state.pipeline_state.qpos}   # after each step


def _trajectory(backend: str):
    env = LiberoEnv(EnvConfig(tasks=(TASK,), backend=backend, render=False))
    cfg, plans = task_expert(env)
    agent = expert_agent(cfg, jax.tree.map(lambda x: x[0], plans))

    def run(i):
        state = env.reset_to(i, None, task_index=0)
        steps = rollout(env, agent, state, STEPS, sanitize=lambda a: a, record=_record_physics).steps
        return steps["xpos"], steps["qpos"]

    return env, jax.device_get(jax.jit(run)(0))


@pytest.fixture(scope="module")
def both():
    env, c = _trajectory("c")
    _, m = _trajectory("mjx")
    return env, c, m


def test_mjx_matches_c_through_a_grasp(both):
    env, (xpos_c, qpos_c), (xpos_m, qpos_m) = both
    bowl = env.body["akita_black_bowl_1"]   # the task's target, picked up by the expert
    top = env.scene.table_top_z
    assert xpos_c[-1, bowl, 2] > top + 0.01 and xpos_m[-1, bowl, 2] > top + 0.01   # lifted in both
    # objects within 3 mm: with LIBERO's bowl (10.7 cm across) on task 0's regenerated state 0 the
    # bowl in the closing fingers differed by up to 2.3 mm at one of the 90 steps (2 mm elsewhere)
    for name in env.tasks[0].objects:
        b = env.body[name]
        np.testing.assert_allclose(xpos_m[:, b], xpos_c[:, b], atol=3e-3, err_msg=name)
    np.testing.assert_allclose(qpos_m[:, :7], qpos_c[:, :7], atol=5e-3)

"""The "distractor" perturbation (envs.distractors): spare objects come from parking onto free,
visible spots of the table, seeded per episode, without disturbing the task's own objects or
making the goal hold. MuJoCo C only."""

from __future__ import annotations

import math

import mujoco
import numpy as np
import pytest

from envs.errors import ArvlaError
from envs import distractors as dis
from envs import perturb
from envs.libero.env import EnvConfig, LiberoEnv
from envs.libero.suites import get_scene, suite_tasks
from envs.libero.tasks import base
from envs.libero.tasks.base import init_state_path, load_init_states
from envs.libero.tasks.init_states import footprint_radius

SCENES = [("libero_spatial", None, 0), ("libero_object", None, 3), ("libero_goal", None, 5),
          ("libero_10", "libero_10/kitchen_scene8", 0), ("libero_10", "libero_10/living_room", 2),
          ("libero_10", "libero_10/study", 0)]


@pytest.fixture(scope="module")
def envs_by_scene():
    out = {}
    for suite, scene, _ in SCENES:
        tasks = suite_tasks(suite, scene)
        out[scene or suite] = LiberoEnv(EnvConfig(tasks=tuple(t.name for t in tasks), backend="c", render=False))
    return out


def test_stored_states_are_widened_with_parked_spares(envs_by_scene, tmp_path, monkeypatch):
    env = envs_by_scene["libero_goal"]   # every suite's stored states hold the spares: drop them from a copy
    task = env.tasks[0]
    spec = get_scene(task.scene)
    assert spec.distractors and set(spec.distractors).isdisjoint(spec.objects)
    m = env.mj_model
    spare_cols = [c for name in spec.distractors
                  for c in range(m.jnt_qposadr[m.body(name).jntadr[0]], m.jnt_qposadr[m.body(name).jntadr[0]] + 7)]
    keep = [c for c in range(m.nq) if c not in spare_cols]
    with np.load(init_state_path(task)) as f:
        stored = f["qpos"]
    assert stored.shape[1] == m.nq
    raw = stored[:, keep]
    old = tmp_path / "pre_spares.npz"
    np.savez(old, qpos=raw)
    monkeypatch.setattr(base, "init_state_path", lambda t: str(old))
    full = load_init_states(task, m)
    assert full.shape == (raw.shape[0], m.nq) and m.nq == raw.shape[1] + 7 * len(spec.distractors)
    np.testing.assert_array_equal(full[:, keep], raw)
    np.testing.assert_array_equal(full[:, spare_cols], np.broadcast_to(m.qpos0[spare_cols], (raw.shape[0], len(spare_cols))))


def _in_agentview(m, d, point):
    cam = m.camera("agentview").id
    p = d.cam_xmat[cam].reshape(3, 3).T @ (point - d.cam_xpos[cam])   # camera looks along -z
    t = math.tan(math.radians(m.cam_fovy[cam]) / 2)
    return p[2] < 0 and abs(p[0] / -p[2]) < t and abs(p[1] / -p[2]) < t


@pytest.mark.parametrize("suite,scene,task_index", SCENES)
def test_clutter_is_seeded_visible_clear_and_harmless(envs_by_scene, suite, scene, task_index):
    env = envs_by_scene[scene or suite]
    m, info = env.mj_model, env.scene
    task = env.tasks[task_index]
    table = np.asarray(env.task_init_qpos)
    placed_total = 0
    for i in range(3):
        q, names = dis.cluttered_qpos(env, task_index, table[task_index, i], dis.episode_rng(0, task.name, i))
        q2, names2 = dis.cluttered_qpos(env, task_index, table[task_index, i], dis.episode_rng(0, task.name, i))
        np.testing.assert_array_equal(q, q2)
        assert names == names2 and set(names) <= set(dis.distractor_pool(env, task_index))
        assert not set(names) & set(task.objects)
        assert names, (task.name, i)   # every episode gets clutter (crowded tables may get fewer than 3)
        placed_total += len(names)
        settled = {}
        for label, qpos in (("clean", table[task_index, i]), ("cluttered", q)):
            d = mujoco.MjData(m)
            d.qpos[:] = qpos
            d.ctrl[list(info.arm_actuators)] = info.home_qpos
            d.ctrl[info.gripper_actuator] = 0.04
            for _ in range(100):   # 0.5 s, the env's settle
                mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)
            settled[label] = d
        d = settled["cluttered"]
        for name in names:
            b = env.body[name]
            assert abs(d.xpos[b, 2] - info.table_top_z) < 0.01, name            # resting on the table
            assert d.xmat[b].reshape(3, 3)[2, 2] > 0.98, name                   # upright
            assert _in_agentview(m, d, d.xpos[b] + np.array([0, 0, 0.02])), name
            for o in task.objects:                                              # clear of the task's objects
                gap = np.linalg.norm(d.xpos[b, :2] - settled["clean"].xpos[env.body[o], :2])
                assert gap > footprint_radius(m, b) + footprint_radius(m, env.body[o]), (name, o)
        for o in task.objects:   # the task's own objects settle as they would without clutter
            np.testing.assert_allclose(d.xpos[env.body[o]], settled["clean"].xpos[env.body[o]], atol=5e-3)
    assert placed_total >= (3 if not (scene or "").startswith("libero_10/kitchen") else 2)
    other = dis.distractor_qpos(env, [task_index], [0], seed=1)[0]
    assert not np.allclose(other, dis.distractor_qpos(env, [task_index], [0], seed=0)[0])


def test_init_qpos_for_other_conditions_is_the_stored_table(envs_by_scene):
    env = envs_by_scene["libero_goal"]
    got = np.asarray(perturb.init_qpos_for(env, "light", [0, 3, 3], [5, 0, 7]))
    table = np.asarray(env.task_init_qpos)
    np.testing.assert_array_equal(got, table[[0, 3, 3], [5, 0, 7]])
    cluttered = np.asarray(perturb.init_qpos_for(env, "distractor", [3], [0]))
    assert not np.allclose(cluttered, table[3, 0])
    with pytest.raises(ArvlaError, match="valid.*distractor"):
        perturb.init_qpos_for(env, "clutter", [0], [0])

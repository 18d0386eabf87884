"""Generating a task's fixed initial states (seeded), settled in MuJoCo C, stored as .npz.

Run `arvla init-states --task NAME` to regenerate; the files are versioned with the package so
that every user evaluates on the same states.
"""

from __future__ import annotations

import os

import mujoco
import numpy as np

from arvla_jax.errors import ArvlaError
from arvla_jax.fileio import atomic_write
from envs.scene import build_scene
from envs.tasks.base import INIT_STATE_DIR, TaskSpec, init_state_path

SETTLE_S = 0.5  # objects come to rest on the table before the state is stored
MIN_GAP_M = 0.01  # clearance between footprints


def footprint_radius(m: mujoco.MjModel, body: int) -> float:
    """Horizontal radius of the body's geoms around its origin (conservative)."""
    r = 0.0
    for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body]):
        extent = np.linalg.norm(m.geom_size[g, :2]) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX else m.geom_size[g, 0]
        r = max(r, float(np.linalg.norm(m.geom_pos[g, :2]) + extent))
    return r


def apply_fixture_poses(m: mujoco.MjModel, task: TaskSpec, body_of: dict) -> None:
    """Fixtures have no joints: their task-specific pose is written into the compiled model."""
    for name, xyz, yaw in task.fixture_poses:
        b = body_of[name]
        m.body_pos[b] = xyz
        m.body_quat[b] = [np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


def sample_init_states(task: TaskSpec, n: int | None = None, seed: int | None = None) -> np.ndarray:
    """[n, nq] settled initial qpos drawn from the task's placement distribution."""
    m, info = build_scene(task.objects)
    body_of = dict(zip(info.object_names, info.object_body))
    qadr_of = dict(zip(info.object_names, info.object_qpos_adr))
    apply_fixture_poses(m, task, body_of)
    rng = np.random.default_rng(task.seed if seed is None else seed)
    n = task.n_init_states if n is None else n
    d = mujoco.MjData(m)
    fixtures = [(np.asarray(xyz[:2]), footprint_radius(m, body_of[name])) for name, xyz, _ in task.fixture_poses]
    out = np.zeros((n, m.nq))
    for i in range(n):
        for _attempt in range(1000):
            placed = list(fixtures)
            qpos = m.qpos0.copy()
            qpos[list(info.arm_qpos_adr)] = info.home_qpos
            qpos[list(info.finger_qpos_adr)] = 0.04
            ok = True
            for p in task.placements:
                r = footprint_radius(m, body_of[p.obj])
                for _ in range(200):
                    xy = np.array([rng.uniform(*p.x), rng.uniform(*p.y)])
                    if all(np.linalg.norm(xy - c) > r + rc + MIN_GAP_M for c, rc in placed):
                        break
                else:
                    ok = False
                    break
                placed.append((xy, r))
                yaw = rng.uniform(*p.yaw)
                a = qadr_of[p.obj]
                qpos[a:a + 7] = [xy[0], xy[1], info.table_top_z + 0.002, np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]
            if ok:
                break
        else:
            raise ArvlaError(f"could not place the objects of task {task.name!r} without overlap")
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos
        d.ctrl[list(info.arm_actuators)] = info.home_qpos
        d.ctrl[info.gripper_actuator] = 0.04
        for _ in range(int(SETTLE_S / m.opt.timestep)):
            mujoco.mj_step(m, d)
        out[i] = d.qpos
    return out


def generate_and_save(task: TaskSpec) -> str:
    qpos = sample_init_states(task)
    os.makedirs(INIT_STATE_DIR, exist_ok=True)
    path = init_state_path(task)
    with atomic_write(path, suffix=".tmp.npz") as tmp:
        np.savez_compressed(tmp, qpos=qpos, task=task.name, seed=task.seed)
    return path

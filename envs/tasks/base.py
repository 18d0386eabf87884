"""What a task is: data over a shared scene, plus its stored initial states."""

from __future__ import annotations

import dataclasses
import os

import mujoco
import numpy as np

from arvla_jax.errors import ArvlaError

INIT_STATE_DIR = os.path.join(os.path.dirname(__file__), "init_states")


@dataclasses.dataclass(frozen=True)
class Placement:
    """Initial-state distribution of one movable object: uniform xy box (world, m) and yaw (rad)."""

    obj: str
    x: tuple[float, float]
    y: tuple[float, float]
    yaw: tuple[float, float] = (0.0, 0.0)


@dataclasses.dataclass(frozen=True)
class TaskSpec:
    name: str  # registry key, "<suite>/<index>"
    suite: str  # LIBERO suite name
    index: int  # position in LIBERO's task order
    instruction: str  # LIBERO's task.language string (what policies are fed)
    objects: tuple[str, ...]  # scene objects (instance names)
    placements: tuple[Placement, ...]  # movable objects' initial distributions
    fixture_poses: tuple[tuple[str, tuple[float, float, float], float], ...]  # (name, xyz, yaw)
    goal: tuple[tuple[str, ...], ...]  # conjunction of (predicate, object, ...) by instance name
    pick: str  # expert: the object to pick
    place: str  # expert: the object to put it on
    max_steps: int = 220  # LIBERO/OpenVLA protocol for the suite
    n_init_states: int = 50
    seed: int = 0  # seed of the initial-state distribution

    @property
    def file_stem(self) -> str:
        return self.name.replace("/", "_")


def init_state_path(task: TaskSpec) -> str:
    return os.path.join(INIT_STATE_DIR, task.file_stem + ".npz")


def load_init_states(task: TaskSpec, mj_model: mujoco.MjModel) -> np.ndarray:
    """The task's fixed initial qpos table [n_init_states, nq], shipped with the package."""
    path = init_state_path(task)
    if not os.path.exists(path):
        raise ArvlaError(f"no stored initial states for task {task.name!r} at {path}; "
                         f"run `arvla init-states --task {task.name}` to generate them")
    with np.load(path) as f:
        qpos = f["qpos"]
    if qpos.ndim != 2 or qpos.shape[1] != mj_model.nq:
        raise ArvlaError(f"initial states in {path} have shape {qpos.shape}; the scene needs "
                         f"[{task.n_init_states}, {mj_model.nq}] (regenerate with `arvla init-states`)")
    return qpos

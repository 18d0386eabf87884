"""The LIBERO suites with their tasks, and the compiled model of each scene.

`suite_tasks` lists a suite's (or a scene's) registered tasks in LIBERO's order;
`build_suite_scene` compiles one scene: its fixtures at their poses, the objects every task of
the scene uses on the table and the others parked (see envs.libero.scenes, which holds the scenes,
the suites and the parking slots as task-free data; those names are importable from here too).
"""

from __future__ import annotations

import copy
import functools

import mujoco

from envs.libero import scene as scene_lib
from envs.libero.scenes import (  # noqa: F401  (re-exported: the scene data's public names)
    SCENES, SUITES, SceneSpec, SuiteSpec, get_scene, get_suite, parking_slot,
)
from envs.libero.tasks import TASKS

# the tabletop suites' stat.extent as compiled with nothing parked far away (the renderer's clip
# planes scale with it; parked spares must not change the pictures)
TABLETOP_VIEW_EXTENT_M = 2.339


def suite_tasks(suite: str, scene: str | None = None) -> tuple:
    """The registered TaskSpecs of `suite` in LIBERO's order (of one scene if `scene` is given)."""
    get_suite(suite)
    tasks = sorted((t for t in TASKS.values() if t.suite == suite), key=lambda t: t.index)
    if scene is not None:
        get_scene(scene)
        tasks = [t for t in tasks if t.scene == scene]
    return tuple(tasks)


def scene_layout(scene: SceneSpec) -> dict[str, tuple[float, float, float]]:
    """Compiled (x, y, yaw) of every instance: fixtures at their poses, movable objects parked
    (their qpos0); the objects every task of the scene uses stand on the table instead."""
    layout = {f.name: f.body_pose for f in scene.fixtures}
    always = set(scene.objects)
    for task in _tasks_of_scene(scene):
        always &= set(task.objects)
    for obj in scene.movable:
        if obj not in always:
            layout[obj] = parking_slot(scene, obj)
    return layout


def _tasks_of_scene(scene: SceneSpec) -> tuple:
    return tuple(t for t in TASKS.values() if t.scene == scene.name)


@functools.lru_cache(maxsize=None)
def _build(scene_name: str, timestep: float) -> tuple[mujoco.MjModel, scene_lib.SceneInfo]:
    scene = get_scene(scene_name)
    arena = scene_lib.ARENAS[scene.arena]
    layout = scene_layout(scene)
    for name in scene.objects:
        layout.setdefault(name, _table_spot(scene, name))
    # MJX's contact budget: every movable object resting on something (4 box contacts each, the
    # parked ones included) plus a pinch grasp, and never below the tabletop default
    contacts = max(scene_lib.MJX_MAX_CONTACT_POINTS, 4 * len(scene.movable) + 16)
    model, info = scene_lib.build_scene(
        scene.instance_names, timestep=timestep, fixture_contacts=scene.fixture_contacts, arena=scene.arena,
        layout=layout, regions=tuple((r.name, r.bounds) for r in scene.regions),
        view_extent_m=arena.view_extent_m if arena.view_extent_m is not None else TABLETOP_VIEW_EXTENT_M,
        mjx_max_contact_points=contacts)
    return model, info


def _table_spot(scene: SceneSpec, name: str) -> tuple[float, float, float]:
    """qpos0 of an object every task uses: LIBERO-Spatial's default layout, else a row on the table."""
    if name in scene_lib.DEFAULT_LAYOUT and scene.arena == "tabletop":
        return scene_lib.DEFAULT_LAYOUT[name]
    arena = scene_lib.ARENAS[scene.arena]
    k = scene.objects.index(name)
    return (arena.table_center_xy[0] - 0.2 + 0.15 * (k % 3), arena.table_center_xy[1] - 0.15 + 0.15 * (k // 3), 0.0)


def build_suite_scene(suite: str | SuiteSpec, scene: str | None = None, *, timestep: float = 0.005
                      ) -> tuple[mujoco.MjModel, scene_lib.SceneInfo]:
    """The compiled model of one scene of `suite` (a suite with one scene needs no `scene`).

    SceneInfo.object_names lists the scene's movable objects (the union over its tasks) and then
    its fixtures. Movable objects that some task of the scene does not use are parked in qpos0.
    Each call returns a fresh MjModel (built once per process and copied).
    """
    spec = get_suite(suite) if isinstance(suite, str) else suite
    scene_spec = spec.scene(scene)
    model, info = _build(scene_spec.name, float(timestep))
    return _copy_model(model), info


def _copy_model(model: mujoco.MjModel) -> mujoco.MjModel:
    return copy.deepcopy(model)

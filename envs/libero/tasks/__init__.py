"""Task registry: a task is data (scene, objects, placements, goal, instruction, expert plan).

Names are "<suite>/<index>" in LIBERO's task order (facts C.1): libero_spatial/0..9,
libero_object/0..9, libero_goal/0..9, libero_10/0..9.
"""

from __future__ import annotations

from envs.errors import lookup
from envs.libero.tasks.base import TaskSpec
from envs.libero.tasks import libero_10, libero_goal, libero_object, libero_spatial

TASKS: dict[str, TaskSpec] = {t.name: t for t in
                              libero_spatial.TASKS + libero_object.TASKS + libero_goal.TASKS + libero_10.TASKS}


def get_task(name: str) -> TaskSpec:
    return lookup(TASKS, name, "task")

"""LIBERO's 40 benchmark tasks as facts read from its BDDL files (tasks/libero_bddl_facts.json).

The JSON is written by benchmarks/libero_bddl_facts.py from the libero sdist's BDDL files
(envs.libero.bddl); this module only reads it, so nothing here needs `libero`. Region ranges
are in the frame of the region's target; for a table or the floor that is the table's centre
with world axes, so `region_box` adds the arena's table centre to get world metres.
"""

from __future__ import annotations

import functools
import json
import os

from envs.errors import ArvlaError, lookup

FACTS_PATH = os.path.join(os.path.dirname(__file__), "tasks", "libero_bddl_facts.json")
# LIBERO's (fixture name, category) of each arena's support (the BDDL's table or floor fixture)
ARENA_SUPPORT = {"tabletop": ("main_table", "table"), "floor": ("floor", "floor"),
                 "kitchen_table": ("kitchen_table", "kitchen_table"),
                 "living_room_table": ("living_room_table", "living_room_table"),
                 "study_table": ("study_table", "study_table")}


@functools.lru_cache(maxsize=None)
def all_facts() -> dict:
    """{"<suite>/<index>": facts} of LIBERO's 40 tasks, in LIBERO's order."""
    with open(FACTS_PATH) as f:
        return json.load(f)["tasks"]


def task_facts(name: str) -> dict:
    return lookup(all_facts(), name, "LIBERO task")


def init_region(name: str, obj: str) -> str:
    """The region (or object) that `obj` starts On / In in task `name`'s BDDL :init."""
    for pred in task_facts(name)["init"]:
        if pred[0] in ("on", "in") and pred[1] == obj:
            return pred[2]
    raise ArvlaError(f"LIBERO task {name!r} places no {obj!r} in its :init")


def region_box(name: str, region: str, centre_xy: tuple[float, float] = (0.0, 0.0)
               ) -> tuple[tuple[float, float], tuple[float, float]]:
    """((x_min, x_max), (y_min, y_max)) world m of the first range of a table region of task `name`."""
    r = lookup(task_facts(name)["regions"], region, f"region of LIBERO task {name!r}")
    if not r["ranges"]:
        raise ArvlaError(f"region {region!r} of LIBERO task {name!r} has no :ranges (it is a fixture's region)")
    x0, y0, x1, y1 = r["ranges"][0]
    return (x0 + centre_xy[0], x1 + centre_xy[0]), (y0 + centre_xy[1], y1 + centre_xy[1])


def region_yaw(name: str, region: str) -> tuple[float, float]:
    """(lo, hi) rad of the region's :yaw_rotation; LIBERO's default (0, 0) where none is given."""
    r = lookup(task_facts(name)["regions"], region, f"region of LIBERO task {name!r}")
    return tuple(r["yaw_rotation"][0]) if r["yaw_rotation"] else (0.0, 0.0)


def fixture_pose(name: str, fixture: str, centre_xy: tuple[float, float] = (0.0, 0.0)) -> tuple[float, float, float]:
    """(x, y, yaw) world of `fixture` at the centre of its init region and of its yaw range."""
    region = init_region(name, fixture)
    (x0, x1), (y0, y1) = region_box(name, region, centre_xy)
    lo, hi = region_yaw(name, region)
    return ((x0 + x1) / 2, (y0 + y1) / 2, (lo + hi) / 2)

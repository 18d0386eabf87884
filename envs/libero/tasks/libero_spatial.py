"""LIBERO-Spatial on the tabletop arena (facts C.1-C.3): ten tasks over one shared scene.

All ten tasks share the same seven items (two black bowls, plate, ramekin, cookie box, wooden
cabinet, flat stove) and the same goal, On(akita_black_bowl_1, plate_1); only the placements
differ, and with them which bowl the instruction means. As in LIBERO's BDDL files
(envs.libero.bddl_facts), every object on the table starts uniformly inside its init region
(2 x 2 cm rectangles, 5 x 2 cm for the table centre), yaw 0 (the regions give no yaw range);
a bowl LIBERO puts on the cookie box, the ramekin, the stove's cook region or the cabinet's top
starts on that support (within 5 mm of its centre, turned within +-0.3 rad), and task 4's bowl
in the open top drawer. Objects keep apart by LIBERO's horizontal radius (its placement
sampler's clearance, envs.libero.object_sizes) plus the generator's 1 cm gap. Coordinates are
world metres (table centre at the origin, robot base at x = -0.66); the cabinet and stove stand
at the centres of their BDDL regions (envs.libero.scenes.SPATIAL).
"""

from __future__ import annotations

import math

from envs.libero import bddl_facts, object_sizes
from envs.libero.objects import object_type
from envs.libero.tasks.base import Placement, Step, TaskSpec, region_placement

SUITE = "libero_spatial"
SCENE = "libero_spatial"
MAX_STEPS = 220  # OpenVLA/openpi protocol (longest LIBERO-Spatial demo: 193 steps)
OBJECTS = ("akita_black_bowl_1", "akita_black_bowl_2", "plate_1", "glazed_rim_porcelain_ramekin_1", "cookies_1")
GOAL = (("on", "akita_black_bowl_1", "plate_1"),)
PLAN = (Step("pick_place", "akita_black_bowl_1", "plate_1", (0.0, 0.0, 0.02)),)

BOWL, BOWL2, PLATE, RAMEKIN, COOKIES = OBJECTS
TURN = (-0.3, 0.3)      # bowls on a support: any of their 8 walls faces the gripper within +-22.5 deg
CABINET_YAW = bddl_facts.fixture_pose(f"{SUITE}/0", "wooden_cabinet_1")[2]   # the drawers slide along its y
ON_OFFSET = (-0.005, 0.005)
SUPPORTS_FIRST = (PLATE, RAMEKIN, COOKIES, BOWL, BOWL2)


def _placement(name: str, obj: str) -> Placement:
    """`obj` where LIBERO task `name`'s :init puts it: in its table region, or on / in a support."""
    pred = next(p for p in bddl_facts.task_facts(name)["init"] if p[0] in ("on", "in") and p[1] == obj)
    region = bddl_facts.task_facts(name)["regions"].get(pred[2])
    if region is not None and region["target"] == "main_table":
        return region_placement(name, obj, radius=object_sizes.horizontal_radius(object_type(obj)))
    return Placement(obj, x=ON_OFFSET, y=ON_OFFSET, yaw=TURN, on=pred[2], inside=pred[0] == "in")


def _task(index: int, instruction: str, articulation=(), plan=PLAN) -> TaskSpec:
    name = f"{SUITE}/{index}"
    return TaskSpec(name=name, suite=SUITE, index=index, instruction=instruction, scene=SCENE,
                    objects=OBJECTS, placements=tuple(_placement(name, o) for o in SUPPORTS_FIRST), goal=GOAL,
                    plan=plan, articulation=articulation, max_steps=MAX_STEPS, seed=index)


TASKS = (
    _task(0, "pick up the black bowl between the plate and the ramekin and place it on the plate"),
    _task(1, "pick up the black bowl next to the ramekin and place it on the plate"),
    _task(2, "pick up the black bowl from table center and place it on the plate"),
    _task(3, "pick up the black bowl on the cookie box and place it on the plate"),
    _task(4, "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate",
          articulation=(("wooden_cabinet_1_top_level", (-0.16, -0.145)),),   # LIBERO: (Open ..._top_region)
          # pinch a wall facing the drawer's sides: front and back leave no room for a finger
          plan=(Step("pick_place", BOWL, PLATE, (0.0, 0.0, 0.02), grasp_yaw=CABINET_YAW),)),
    _task(5, "pick up the black bowl on the ramekin and place it on the plate"),
    _task(6, "pick up the black bowl next to the cookie box and place it on the plate",
          # pinch the wall toward the robot and the table's centre: the wall toward the cabinet
          # puts a finger beside its drawer handles
          plan=(Step("pick_place", BOWL, PLATE, (0.0, 0.0, 0.02), grasp_yaw=0.75 * math.pi),)),
    _task(7, "pick up the black bowl on the stove and place it on the plate"),
    _task(8, "pick up the black bowl next to the plate and place it on the plate"),
    _task(9, "pick up the black bowl on the wooden cabinet and place it on the plate"),
)

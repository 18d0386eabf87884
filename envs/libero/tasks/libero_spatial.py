"""LIBERO-Spatial on the tabletop arena (facts C.1-C.3): ten tasks over one shared scene.

All ten tasks share the same seven items (two black bowls, plate, ramekin, cookie box, wooden
cabinet, flat stove) and the same goal, On(akita_black_bowl_1, plate_1); only the placements
differ, and with them which bowl the instruction means. The placement boxes are this project's
own (LIBERO's exact regions are in its BDDL files), chosen so that the spatial relation the
instruction names holds in every initial state and only for the target bowl: e.g. "next to the
ramekin" puts the target bowl beside the ramekin and the other bowl far from it. Everything
stays within the Panda's top-down reach. Coordinates are world metres (table centre at the
origin, robot base at x = -0.66); the stove stands at (-0.41, -0.14) and the cabinet at
(-0.08, -0.40) with its drawers opening toward +y (envs.libero.scenes.SPATIAL).
"""

from __future__ import annotations

from envs.libero.tasks.base import Placement, Step, TaskSpec

SUITE = "libero_spatial"
SCENE = "libero_spatial"
MAX_STEPS = 220  # OpenVLA/openpi protocol (longest LIBERO-Spatial demo: 193 steps)
OBJECTS = ("akita_black_bowl_1", "akita_black_bowl_2", "plate_1", "glazed_rim_porcelain_ramekin_1", "cookies_1")
GOAL = (("on", "akita_black_bowl_1", "plate_1"),)
PLAN = (Step("pick_place", "akita_black_bowl_1", "plate_1", (0.0, 0.0, 0.02)),)

BOWL, BOWL2, PLATE, RAMEKIN, COOKIES = OBJECTS
TURN = (-0.3, 0.3)      # bowls: any of their 8 walls faces the gripper within +-22.5 deg
SMALL_TURN = (-0.2, 0.2)
CABINET_YAW = 2.6925    # envs.libero.scenes.SPATIAL: the drawers slide along the cabinet's y


def _task(index: int, instruction: str, placements: tuple[Placement, ...], articulation=(), plan=PLAN) -> TaskSpec:
    return TaskSpec(name=f"{SUITE}/{index}", suite=SUITE, index=index, instruction=instruction, scene=SCENE,
                    objects=OBJECTS, placements=placements, goal=GOAL, plan=plan, articulation=articulation,
                    max_steps=MAX_STEPS, seed=index)


TASKS = (
    _task(0, "pick up the black bowl between the plate and the ramekin and place it on the plate", (
        # ramekin | target bowl | plate, in a row along x (away from the robot)
        Placement(PLATE, x=(0.06, 0.08), y=(0.15, 0.21)),
        Placement(BOWL, x=(-0.17, -0.15), y=(0.16, 0.20), yaw=TURN),
        Placement(RAMEKIN, x=(-0.35, -0.33), y=(0.15, 0.21)),
        Placement(BOWL2, x=(-0.13, -0.10), y=(-0.08, -0.04), yaw=TURN),
        Placement(COOKIES, x=(-0.36, -0.32), y=(0.38, 0.42), yaw=SMALL_TURN),
    )),
    _task(1, "pick up the black bowl next to the ramekin and place it on the plate", (
        # target bowl right beside the ramekin (centres 16 cm apart); the other bowl far from it
        Placement(RAMEKIN, x=(-0.30, -0.28), y=(0.29, 0.31)),
        Placement(BOWL, x=(-0.30, -0.27), y=(0.13, 0.15), yaw=TURN),
        Placement(PLATE, x=(0.02, 0.06), y=(0.20, 0.24)),
        Placement(BOWL2, x=(-0.06, -0.02), y=(-0.06, -0.02), yaw=TURN),
        Placement(COOKIES, x=(-0.16, -0.12), y=(0.39, 0.42), yaw=SMALL_TURN),
    )),
    _task(2, "pick up the black bowl from table center and place it on the plate", (
        Placement(BOWL, x=(-0.02, 0.02), y=(-0.02, 0.02), yaw=TURN),
        Placement(PLATE, x=(-0.25, -0.21), y=(0.18, 0.22)),
        Placement(BOWL2, x=(0.04, 0.08), y=(0.24, 0.28), yaw=TURN),
        Placement(RAMEKIN, x=(-0.22, -0.18), y=(-0.08, -0.04)),
        Placement(COOKIES, x=(-0.12, -0.08), y=(0.40, 0.43), yaw=SMALL_TURN),
    )),
    _task(3, "pick up the black bowl on the cookie box and place it on the plate", (
        Placement(COOKIES, x=(-0.22, -0.18), y=(0.17, 0.21), yaw=SMALL_TURN),
        Placement(BOWL, x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=TURN, on=COOKIES),
        Placement(PLATE, x=(0.04, 0.08), y=(0.12, 0.16)),
        Placement(BOWL2, x=(-0.13, -0.10), y=(-0.08, -0.04), yaw=TURN),
        Placement(RAMEKIN, x=(-0.33, -0.30), y=(0.37, 0.40)),
    )),
    _task(4, "pick up the black bowl in the top drawer of the wooden cabinet and place it on the plate", (
        Placement(BOWL, x=(-0.005, 0.005), y=(-0.005, 0.005), yaw=TURN, on="wooden_cabinet_1_top_region",
                  inside=True),
        Placement(PLATE, x=(-0.10, -0.06), y=(0.20, 0.24)),
        Placement(BOWL2, x=(-0.30, -0.26), y=(0.10, 0.14), yaw=TURN),
        Placement(RAMEKIN, x=(0.00, 0.04), y=(0.34, 0.37)),
        Placement(COOKIES, x=(-0.32, -0.28), y=(0.36, 0.40), yaw=SMALL_TURN),
    ), articulation=(("wooden_cabinet_1_top_level", (-0.16, -0.145)),),   # LIBERO: (Open ..._top_region)
        # pinch a wall facing the drawer's sides: front and back leave no room for a finger
        plan=(Step("pick_place", BOWL, PLATE, (0.0, 0.0, 0.02), grasp_yaw=CABINET_YAW),)),
    _task(5, "pick up the black bowl on the ramekin and place it on the plate", (
        Placement(RAMEKIN, x=(-0.22, -0.18), y=(0.06, 0.10)),
        Placement(BOWL, x=(-0.005, 0.005), y=(-0.005, 0.005), yaw=TURN, on=RAMEKIN),
        Placement(PLATE, x=(0.04, 0.08), y=(0.18, 0.22)),
        Placement(BOWL2, x=(-0.30, -0.26), y=(0.28, 0.32), yaw=TURN),
        Placement(COOKIES, x=(-0.10, -0.06), y=(0.39, 0.42), yaw=SMALL_TURN),
    )),
    _task(6, "pick up the black bowl next to the cookie box and place it on the plate", (
        # target bowl beside the cookie box (centres 18 cm apart), the other bowl far from it
        Placement(COOKIES, x=(-0.30, -0.26), y=(0.31, 0.33), yaw=SMALL_TURN),
        Placement(BOWL, x=(-0.30, -0.26), y=(0.13, 0.15), yaw=TURN),
        Placement(PLATE, x=(0.04, 0.08), y=(0.16, 0.20)),
        Placement(BOWL2, x=(-0.08, -0.04), y=(-0.07, -0.03), yaw=TURN),
        Placement(RAMEKIN, x=(-0.06, -0.02), y=(0.37, 0.40)),
    )),
    _task(7, "pick up the black bowl on the stove and place it on the plate", (
        Placement(BOWL, x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=TURN, on="flat_stove_1_cook_region"),
        Placement(PLATE, x=(0.00, 0.04), y=(0.16, 0.20)),
        Placement(BOWL2, x=(-0.20, -0.16), y=(0.25, 0.29), yaw=TURN),
        Placement(RAMEKIN, x=(-0.30, -0.26), y=(0.09, 0.13)),
        Placement(COOKIES, x=(-0.06, -0.02), y=(0.40, 0.43), yaw=SMALL_TURN),
    )),
    _task(8, "pick up the black bowl next to the plate and place it on the plate", (
        # target bowl beside the plate (centres 19 cm apart), the other bowl far from it
        Placement(PLATE, x=(0.02, 0.06), y=(0.04, 0.08)),
        Placement(BOWL, x=(0.02, 0.06), y=(0.24, 0.27), yaw=TURN),
        Placement(BOWL2, x=(-0.32, -0.28), y=(0.30, 0.34), yaw=TURN),
        Placement(RAMEKIN, x=(-0.22, -0.18), y=(-0.06, -0.02)),
        Placement(COOKIES, x=(-0.28, -0.24), y=(0.10, 0.14), yaw=SMALL_TURN),
    )),
    _task(9, "pick up the black bowl on the wooden cabinet and place it on the plate", (
        Placement(BOWL, x=(-0.01, 0.01), y=(-0.01, 0.01), yaw=TURN, on="wooden_cabinet_1_top_side"),
        Placement(PLATE, x=(-0.05, -0.01), y=(0.16, 0.20)),
        Placement(BOWL2, x=(-0.30, -0.26), y=(0.22, 0.26), yaw=TURN),
        Placement(RAMEKIN, x=(-0.20, -0.16), y=(0.37, 0.40)),
        Placement(COOKIES, x=(-0.12, -0.08), y=(0.00, 0.04), yaw=SMALL_TURN),
    )),
)

"""LIBERO-Spatial on the tabletop arena (facts C.1-C.3).

All ten LIBERO-Spatial tasks share the same seven items (two black bowls, plate, ramekin, cookie
box, wooden cabinet, flat stove) and the same goal, On(akita_black_bowl_1, plate_1); only the
placements differ. Task 0 is registered here; the placement regions are this project's own
(LIBERO's exact regions are in its BDDL files), chosen so that the spatial relation named in the
instruction holds in every initial state: the target bowl lies between the plate and the
ramekin, all within the Panda's top-down reach.
"""

from __future__ import annotations

from envs.scene import LIBERO_SPATIAL_OBJECTS
from envs.tasks.base import Placement, TaskSpec

SUITE = "libero_spatial"
MAX_STEPS = 220  # OpenVLA/openpi protocol (longest LIBERO-Spatial demo: 193 steps)

# Fixtures sit at the centres of LIBERO's placement regions (facts C.2), with the cabinet's yaw.
# Fixtures: the stove at the centre of LIBERO's stove region (facts C.2); the cabinet a little
# further back and right than LIBERO's cabinet region, at LIBERO's yaw, to leave room for the row.
FIXTURES = (
    ("wooden_cabinet_1", (0.05, -0.35, 0.90), 2.6925),
    ("flat_stove_1", (-0.41, -0.14, 0.90), 0.0),
)

TASKS = (
    TaskSpec(
        name=f"{SUITE}/0",
        suite=SUITE,
        index=0,
        instruction="pick up the black bowl between the plate and the ramekin and place it on the plate",
        objects=LIBERO_SPATIAL_OBJECTS,
        placements=(
            # ramekin | target bowl | plate, in a row along x (away from the robot)
            Placement("plate_1", x=(0.06, 0.08), y=(0.15, 0.21)),
            Placement("akita_black_bowl_1", x=(-0.17, -0.15), y=(0.16, 0.20), yaw=(-0.3, 0.3)),
            Placement("glazed_rim_porcelain_ramekin_1", x=(-0.35, -0.33), y=(0.15, 0.21)),
            Placement("akita_black_bowl_2", x=(-0.13, -0.10), y=(-0.08, -0.04), yaw=(-0.3, 0.3)),
            Placement("cookies_1", x=(-0.36, -0.32), y=(0.38, 0.42), yaw=(-0.2, 0.2)),
        ),
        fixture_poses=FIXTURES,
        goal=(("on", "akita_black_bowl_1", "plate_1"),),
        pick="akita_black_bowl_1",
        place="plate_1",
        max_steps=MAX_STEPS,
        seed=0,
    ),
)

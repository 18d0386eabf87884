"""LIBERO-Goal on the tabletop arena (facts C.1-C.3): ten goals in ONE scene.

As in LIBERO, all ten tasks share the scene and the initial-state distribution (a bowl, the
cream cheese, a wine bottle and a plate on the table; the wooden cabinet, the flat stove and the
wine rack as fixtures, envs.libero.scenes.GOAL); only the instruction and the goal differ, so a policy
must read the instruction to know what to do. The fixtures stand in their BDDL regions at
LIBERO's yaws: the cabinet at (0.03, -0.25), turned by pi (drawers toward +y), the stove's LIBERO
origin at its region's centre (the project's stove body 14 cm along +x of it, so that its burner
is where LIBERO's cook region is) and the rack at (-0.26, -0.26), turned by pi. Every drawer
starts closed and the stove off (LIBERO's close / turn-off ranges, strictly on the closed side).
The bowl, the cream cheese, the wine bottle and the plate start inside their BDDL init regions
(yaw 0), keeping apart by LIBERO's horizontal radii; the bottle's region lies under the robot's
home hand, which the bottle at LIBERO's 15.8 cm height stays clear of. Each task draws its 50
states with its own seed.
"""

from __future__ import annotations

from envs.libero import object_sizes
from envs.libero.objects import object_type
from envs.libero.tasks.base import Placement, Step, TaskSpec, region_placement

SUITE = "libero_goal"
SCENE = "libero_goal"
MAX_STEPS = 300  # OpenVLA/openpi protocol (longest LIBERO-Goal demo: 270 steps)
BOWL, CHEESE, BOTTLE, PLATE = "akita_black_bowl_1", "cream_cheese_1", "wine_bottle_1", "plate_1"
OBJECTS = (BOWL, CHEESE, BOTTLE, PLATE)


def _in_region(obj: str) -> Placement:
    # every LIBERO-Goal task has the same init regions (its BDDL files share the scene)
    return region_placement(f"{SUITE}/0", obj, radius=object_sizes.horizontal_radius(object_type(obj)))


PLACEMENTS = (
    _in_region(PLATE),
    _in_region(BOWL),
    _in_region(CHEESE),
    _in_region(BOTTLE),
)
DRAWER_OPEN = -0.15      # pull until the slide is past LIBERO's open threshold (-0.14)
# target-point offsets: origins released 2 cm above where they rest
ON_REGION_TOP = 0.0025 + 0.02             # stove cook region: its centre is 2.5 mm under the glass
ON_CABINET_TOP = 0.00147 + 0.02           # cabinet top_side: its centre is 1.5 mm under the top
IN_DRAWER = -0.02993 + 0.002 + 0.02       # drawer region: its centre is 3 cm above the floor
# goal/3: the top drawer opens toward +y over the bowl's region; pulled only to -0.10 its front
# stays 1.3 cm or more beyond the hand's collision box while the bowl is taken by its -x wall
# (closing axis along x), and the bowl goes in 3.5 cm toward the opening from the region's centre
TOP_DRAWER_OPEN = -0.10
IN_DRAWER_Y = 0.035
# goal/9: the bottle's origin released 6 cm toward -y of the top region's centre (up the cradle)
ON_RACK = (0.0, -0.06, 0.03)

TASKS_DATA = (
    ("open the middle drawer of the cabinet", (("open", "wooden_cabinet_1_middle_region"),),
     (Step("open_drawer", "wooden_cabinet_1_middle_region"),)),
    ("put the bowl on the stove", (("on", BOWL, "flat_stove_1_cook_region"),),
     (Step("pick_place", BOWL, "flat_stove_1_cook_region", (0.0, 0.0, ON_REGION_TOP)),)),
    ("put the wine bottle on top of the cabinet", (("on", BOTTLE, "wooden_cabinet_1_top_side"),),
     (Step("pick_place", BOTTLE, "wooden_cabinet_1_top_side", (-0.06, 0.0, ON_CABINET_TOP)),)),
    # LIBERO checks only the bowl being inside, not the drawer being open
    ("open the top drawer and put the bowl inside", (("in", BOWL, "wooden_cabinet_1_top_region"),),
     (Step("open_drawer", "wooden_cabinet_1_top_region", slide_to=TOP_DRAWER_OPEN),
      Step("pick_place", BOWL, "wooden_cabinet_1_top_region", (0.0, IN_DRAWER_Y, IN_DRAWER), grasp_yaw=0.0))),
    ("put the bowl on top of the cabinet", (("on", BOWL, "wooden_cabinet_1_top_side"),),
     (Step("pick_place", BOWL, "wooden_cabinet_1_top_side", (-0.03, 0.0, ON_CABINET_TOP)),)),
    ("push the plate to the front of the stove", (("on", PLATE, "main_table_stove_front_region"),),
     # aimed 3.2 cm toward the robot from the region's centre; fingers side by side along x, so
     # the hand's collision box stays clear of the cabinet's drawer handles behind the plate
     (Step("push", PLATE, "main_table_stove_front_region", (-0.032, 0.0, 0.0), grasp_yaw=0.0),)),
    ("put the cream cheese in the bowl", (("on", CHEESE, BOWL),),
     (Step("pick_place", CHEESE, BOWL, (0.0, 0.0, 0.025)),)),
    ("turn on the stove", (("turnon", "flat_stove_1"),), (Step("turn_on", "flat_stove_1"),)),
    # pinched across x: with the fingers along y the hand's collision box, lowering the bowl onto
    # LIBERO's plate region, sat on the cabinet's top drawer handle
    ("put the bowl on the plate", (("on", BOWL, PLATE),),
     (Step("pick_place", BOWL, PLATE, (0.0, 0.0, 0.02), grasp_yaw=0.0),)),
    ("put the wine bottle on the rack", (("on", BOTTLE, "wine_rack_1_top_region"),),
     (Step("pick_place", BOTTLE, "wine_rack_1_top_region", ON_RACK),)),
)

TASKS = tuple(
    TaskSpec(name=f"{SUITE}/{i}", suite=SUITE, index=i, instruction=instruction, scene=SCENE, objects=OBJECTS,
             placements=PLACEMENTS, goal=goal, plan=plan, max_steps=MAX_STEPS, seed=i)
    for i, (instruction, goal, plan) in enumerate(TASKS_DATA))

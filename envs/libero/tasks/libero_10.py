"""LIBERO-10 (LIBERO-Long, facts C.1-C.3): ten two-part tasks over six scene models.

LIBERO's ten tasks come from eight scene files on three kinds of table; here they run in six
compiled models (envs.libero.suites): one per kitchen scene (tasks 2, 3, 8, 9, each with its
BDDL file's fixtures at their BDDL poses), the low living-room table (tasks 0, 1, 4, 6, 7) and the
study table (task 5). Each task uses its LIBERO scene's movable objects (facts C.2); the others
of its model are parked. Initial articulations follow the BDDL inits: task 3's bottom drawer
starts open, task 8's stove on, task 9's microwave open; every other drawer starts closed and
the stove off. Every task's objects start inside their BDDL init regions with the regions' yaw
ranges (`region_placement`; the study's regions are relative to its table's centre), fixtures
at the centres of theirs.
LIVING_ROOM_SCENE5 puts plate_1 on its plate_left_region (y = -0.3) and plate_2 on its right one (y = +0.3).
"""

from __future__ import annotations


from envs.libero.scene import ARENAS
from envs.libero.tasks.base import Placement, Step, TaskSpec, region_placement

SUITE = "libero_10"
MAX_STEPS = 520  # OpenVLA/openpi protocol (longest LIBERO-10 demo: 505 steps)
LIVING, STUDY = "libero_10/living_room", "libero_10/study"
TURN = (-0.3, 0.3)
STUDY_CENTRE = ARENAS["study_table"].table_center_xy   # the study's regions are relative to its table's centre

# release heights of an object's origin above its target point
ABOVE = 0.02
PLATE_TOP = 0.016 + ABOVE
ON_STOVE = 0.0025 + ABOVE                 # the cook region's centre is 2.5 mm under the glass
ON_TABLE_REGION = 0.007 + ABOVE           # a table region's centre is 7 mm under the table top
IN_DRAWER = -0.02993 + 0.002 + ABOVE      # a drawer region's centre is 3 cm above its floor
IN_CADDY = -0.06046 + ABOVE               # the caddy's back region: centre 6 cm above its floor
IN_BASKET = 0.03                          # above the basket's origin (its floor is 6 mm thick)


def _box(x, y, half=0.02):
    return (x - half, x + half), (y - half, y + half)


def _at(obj, x, y, yaw=TURN, half=0.02, **kw):
    xs, ys = _box(x, y, half)
    return Placement(obj, x=xs, y=ys, yaw=yaw, **kw)


def _in_regions(task: str, objects) -> tuple[Placement, ...]:
    """`objects` (supports first) inside their BDDL init regions of LIBERO task `task`."""
    return tuple(region_placement(task, o) for o in objects)


def _two_in_basket(a, b):
    return (Step("pick_place", f"{a}_1", "basket_1", (0.0, 0.03, IN_BASKET)),
            Step("pick_place", f"{b}_1", "basket_1", (0.0, -0.03, IN_BASKET)))


SCENE2 = ("alphabet_soup", "cream_cheese", "tomato_sauce", "ketchup", "orange_juice", "milk", "butter")
SCENE1 = ("alphabet_soup", "cream_cheese", "tomato_sauce", "ketchup")
DRAWER_OPEN = (-0.16, -0.145)             # LIBERO's open range, strictly past its -0.14 threshold

TASKS_DATA = (
    # 0: LIVING_ROOM_SCENE2
    dict(instruction="put both the alphabet soup and the tomato sauce in the basket", scene=LIVING,
         objects=tuple(f"{i}_1" for i in SCENE2) + ("basket_1",),
         placements=_in_regions("libero_10/0", ("basket_1",) + tuple(f"{i}_1" for i in SCENE2)),
         goal=(("in", "alphabet_soup_1", "basket_1_contain_region"),
               ("in", "tomato_sauce_1", "basket_1_contain_region")),
         plan=_two_in_basket("alphabet_soup", "tomato_sauce")),
    # 1: LIVING_ROOM_SCENE2
    dict(instruction="put both the cream cheese box and the butter in the basket", scene=LIVING,
         objects=tuple(f"{i}_1" for i in SCENE2) + ("basket_1",),
         placements=_in_regions("libero_10/1", ("basket_1",) + tuple(f"{i}_1" for i in SCENE2)),
         goal=(("in", "cream_cheese_1", "basket_1_contain_region"), ("in", "butter_1", "basket_1_contain_region")),
         # two flat boxes side by side leave no room for the fingers: the butter goes on the cheese
         plan=(Step("pick_place", "cream_cheese_1", "basket_1", (0.0, 0.0, IN_BASKET)),
               Step("pick_place", "butter_1", "basket_1", (0.0, 0.0, IN_BASKET + 0.03)))),
    # 2: KITCHEN_SCENE3
    dict(instruction="turn on the stove and put the moka pot on it", scene="libero_10/kitchen_scene3",
         objects=("chefmate_8_frypan_1", "moka_pot_1"),
         placements=(region_placement("libero_10/2", "chefmate_8_frypan_1", radius=0.12),
                     region_placement("libero_10/2", "moka_pot_1")),
         goal=(("turnon", "flat_stove_1"), ("on", "moka_pot_1", "flat_stove_1_cook_region")),
         plan=(Step("turn_on", "flat_stove_1"),
               Step("pick_place", "moka_pot_1", "flat_stove_1_cook_region", (0.0, 0.0, ON_STOVE)))),
    # 3: KITCHEN_SCENE4 (the bottom drawer starts open)
    dict(instruction="put the black bowl in the bottom drawer of the cabinet and close it",
         scene="libero_10/kitchen_scene4", objects=("akita_black_bowl_1", "wine_bottle_1"),
         # the open drawer reaches into both regions: clearance radii of the bowl's ring and the
         # bottle's body box (not their bounding circles) leave strips of the regions free
         placements=(region_placement("libero_10/3", "akita_black_bowl_1", radius=0.071),
                     region_placement("libero_10/3", "wine_bottle_1", radius=0.03)),
         goal=(("close", "white_cabinet_1_bottom_region"),
               ("in", "akita_black_bowl_1", "white_cabinet_1_bottom_region")),
         # the drawer opens toward -y: the fingers close along x, parallel to the cabinet's front
         plan=(Step("pick_place", "akita_black_bowl_1", "white_cabinet_1_bottom_region", (0.0, 0.0, IN_DRAWER),
                    grasp_yaw=0.0),
               Step("close_drawer", "white_cabinet_1_bottom_region")),
         articulation=(("white_cabinet_1_bottom_level", DRAWER_OPEN),)),
    # 4: LIVING_ROOM_SCENE5 (left = +y)
    dict(instruction="put the white mug on the left plate and put the yellow and white mug on the right plate",
         scene=LIVING,
         objects=("porcelain_mug_1", "red_coffee_mug_1", "white_yellow_mug_1", "plate_1", "plate_2"),
         placements=_in_regions("libero_10/4", ("plate_1", "plate_2", "porcelain_mug_1", "white_yellow_mug_1",
                                                "red_coffee_mug_1")),
         goal=(("on", "porcelain_mug_1", "plate_1"), ("on", "white_yellow_mug_1", "plate_2")),
         plan=(Step("pick_place", "porcelain_mug_1", "plate_1", (0.0, 0.0, PLATE_TOP)),
               Step("pick_place", "white_yellow_mug_1", "plate_2", (0.0, 0.0, PLATE_TOP)))),
    # 5: STUDY_SCENE1 (the book must go in square to the caddy)
    dict(instruction="pick up the book and place it in the back compartment of the caddy", scene=STUDY,
         objects=("black_book_1", "white_yellow_mug_1"),
         placements=tuple(region_placement("libero_10/5", o, STUDY_CENTRE)
                          for o in ("black_book_1", "white_yellow_mug_1")),
         goal=(("in", "black_book_1", "desk_caddy_1_back_contain_region"),),
         # carried well over the caddy's 15 cm back wall: the book, pinched high, swings a little;
         # LIBERO's book starts turned -90..-45 deg, across the caddy's slots (the caddy is turned
         # by pi): over the caddy the hand turns it square (yaw 0 or pi) before lowering it
         plan=(Step("pick_place", "black_book_1", "desk_caddy_1_back_contain_region", (0.0, 0.0, IN_CADDY),
                    grasp_yaw=0.0, clearance=0.06, place_yaw=0.0),)),
    # 6: LIVING_ROOM_SCENE6 (living_room_table_plate_right_region: 10 cm to plate_1's +y)
    dict(instruction="put the white mug on the plate and put the chocolate pudding to the right of the plate",
         scene=LIVING,
         objects=("porcelain_mug_1", "red_coffee_mug_1", "plate_1", "chocolate_pudding_1"),
         placements=_in_regions("libero_10/6", ("plate_1", "porcelain_mug_1", "chocolate_pudding_1",
                                                "red_coffee_mug_1")),
         goal=(("on", "porcelain_mug_1", "plate_1"),
               ("on", "chocolate_pudding_1", "living_room_table_plate_right_region")),
         plan=(Step("pick_place", "porcelain_mug_1", "plate_1", (0.0, 0.0, PLATE_TOP)),
               Step("pick_place", "chocolate_pudding_1", "living_room_table_plate_right_region",
                    (0.0, 0.0, ON_TABLE_REGION)))),
    # 7: LIVING_ROOM_SCENE1
    dict(instruction="put both the alphabet soup and the cream cheese box in the basket", scene=LIVING,
         objects=tuple(f"{i}_1" for i in SCENE1) + ("basket_1",),
         placements=_in_regions("libero_10/7", ("basket_1",) + tuple(f"{i}_1" for i in SCENE1)),
         goal=(("in", "alphabet_soup_1", "basket_1_contain_region"),
               ("in", "cream_cheese_1", "basket_1_contain_region")),
         plan=_two_in_basket("alphabet_soup", "cream_cheese")),
    # 8: KITCHEN_SCENE8 (the stove starts on; both pots go on its one burner)
    dict(instruction="put both moka pots on the stove", scene="libero_10/kitchen_scene8",
         objects=("moka_pot_1", "moka_pot_2"),
         placements=(region_placement("libero_10/8", "moka_pot_1"), region_placement("libero_10/8", "moka_pot_2")),
         goal=(("on", "moka_pot_1", "flat_stove_1_cook_region"), ("on", "moka_pot_2", "flat_stove_1_cook_region"),
               ("turnon", "flat_stove_1")),
         plan=(Step("pick_place", "moka_pot_1", "flat_stove_1_cook_region", (0.0, -0.042, ON_STOVE)),
               Step("pick_place", "moka_pot_2", "flat_stove_1_cook_region", (0.0, 0.042, ON_STOVE))),
         articulation=(("flat_stove_1_button", (0.6, 2.0)),)),   # LIBERO's init: (Turnon flat_stove_1)
    # 9: KITCHEN_SCENE6 (the microwave starts open)
    dict(instruction="put the yellow and white mug in the microwave and close it", scene="libero_10/kitchen_scene6",
         objects=("porcelain_mug_1", "white_yellow_mug_1"),
         placements=(region_placement("libero_10/9", "white_yellow_mug_1"),
                     region_placement("libero_10/9", "porcelain_mug_1")),
         goal=(("in", "white_yellow_mug_1", "microwave_1_heating_region"), ("close", "microwave_1")),
         # the microwave has a roof: lower the mug in front of its opening (-y), then slide it in
         plan=(Step("pick_place", "white_yellow_mug_1", "microwave_1_heating_region", (0.0, 0.0, -0.08 + ABOVE),
                    entry=(0.0, -0.17, 0.0)),
               Step("close_door", "microwave_1")),
         articulation=(("microwave_1_microjoint", (-2.0, -1.4)),)),   # LIBERO's init: (Open microwave_1)
)

TASKS = tuple(TaskSpec(name=f"{SUITE}/{i}", suite=SUITE, index=i, max_steps=MAX_STEPS, seed=i, **data)
              for i, data in enumerate(TASKS_DATA))

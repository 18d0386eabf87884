"""The four LIBERO suites' scenes as data: one compiled MjModel serves many tasks.

A task never builds its own model. Each suite has one or more `SceneSpec`s, and a scene is one
compiled MjModel holding the arena, the suite's fixtures at fixed poses and the UNION of the
movable objects of the scene's tasks. A task names its scene and its active objects; the other
movable objects are *parked* (see below). Everything that differs between tasks of a scene --
initial states, goal, instruction, expert plan -- is then arrays, so a whole scene's tasks run as
one jitted program vmapped over (task, episode) (`arvla_jax.evaluate.make_suite_rollout`).
This module is the task-free half: the scenes, the suites that group them and where parked
objects rest. Which tasks run in a scene, and the compiled model, are in envs.libero.suites.

How many models per suite, and why:

* ``libero_spatial``: 1 (tabletop). All ten tasks use the same seven items (facts C.2); only
  the placements and the top drawer's opening differ, and those are initial-state data.
  Built with fixture contacts, because task 4 takes the bowl out of the top drawer.
* ``libero_object``: 1 (floor). The union of the ten grocery items and the basket; each task
  uses its target, five distractors and the basket, and parks the other four items.
* ``libero_goal``: 1 (tabletop). LIBERO-Goal is one scene for all ten tasks (facts C.1).
* ``libero_10``: 6 -- LIBERO's four kitchen scenes ``kitchen_scene3`` (task 2), ``kitchen_scene4``
  (3), ``kitchen_scene8`` (8) and ``kitchen_scene6`` (9), each with its own fixtures at the
  centres of their BDDL init regions (envs.libero.bddl_facts), ``living_room`` (0, 1, 4, 6, 7)
  and ``study`` (5). The arenas differ in table height, robot base and agentview pose (facts
  C.3), and those are compiled constants; so are fixture poses (fixtures have no joints), and the
  kitchen scenes put the stove at different places, so each kitchen scene is its own model. That
  costs compile time: a libero_10 suite program set compiled in 78.1 s with 6 models against
  37.7 s with 3 (2-core CPU, empty XLA cache, envs/libero/tasks/EXPERTS.md).

Parking. The table's collision surface is a plane, and MuJoCo planes are infinite half-spaces:
anything below the surface is in penetration, so an object cannot be hidden under the table,
and any movable object may rest on the plane anywhere. A parked object therefore rests on the
support plane far from the workspace: its own slot of a grid that starts 2.5 m behind the
agentview camera (agentview looks toward -x, so everything behind its image plane is out of
view), slots 0.45 m apart so parked objects never touch each other. The wrist camera points
down at the table; a parked object is at least 2 m away and within a few degrees of the horizon
from it, so it could only be seen with the hand tilted more than about 45 degrees from vertical
(measured over the workspace; tests/test_suites.py checks both cameras, the wrist up to 30
degrees). Active objects would have to be pushed more than 2 m to reach a parked one. The scene's stat.extent is pinned to the arena's value so the
renderer's clip planes do not grow with the parking grid.

Distractors. A scene may also hold a few spare objects that no task uses (`SceneSpec.distractors`,
parked like the rest). The "distractor" perturbation (`envs.distractors`) moves some of a task's
parked objects and spares onto free spots of the table at reset, so a policy can be tested
against extra clutter without another compiled model. The stored initial states predate the
spares: `envs.libero.tasks.base.load_init_states` fills the spares' columns with their parking poses.
"""

from __future__ import annotations

import dataclasses
import math

from envs.errors import ArvlaError, lookup
from envs.libero import bddl_facts, object_sizes, scene as scene_lib
from envs.libero.objects import GROCERIES, STOVE_BURNER_XY_M

PARK_BEHIND_CAMERA_M = 2.5     # first parking row: this far behind the agentview camera (+x)
PARK_SPACING_M = 0.45          # between parking slots (bigger than any object)
PARK_COLUMNS = 4               # slots per row along y
# LIBERO's flat stove has its origin at the knob end with its cook region 15 cm along +x
# (tasks/libero_object_sizes.json); the project's stove has its origin at the glass's centre with
# the burner at STOVE_BURNER_XY_M: this offset from LIBERO's origin puts the burner where LIBERO's is
_LIBERO_COOK_XY = object_sizes.all_sizes()["flat_stove"]["sites"]["cook_region"]["centre_m"][:2]
STOVE_BODY_OFFSET_M = (_LIBERO_COOK_XY[0] - STOVE_BURNER_XY_M[0], _LIBERO_COOK_XY[1] - STOVE_BURNER_XY_M[1])


@dataclasses.dataclass(frozen=True)
class Fixture:
    name: str       # instance name, e.g. wooden_cabinet_1
    x: float        # world, m
    y: float
    yaw: float      # rad
    region: str = ""  # LIBERO's init region the fixture stands in (envs.libero.bddl_facts), "" if none
    footprint_by_part: bool = False  # initial states keep clear of each part's box (an open door), not their union's
    # where the project's body origin stands from (x, y), in the fixture's frame, m: (0, 0) unless the
    # project's model puts its origin elsewhere than LIBERO's (the flat stove: `GOAL`)
    body_offset: tuple[float, float] = (0.0, 0.0)

    @property
    def body_pose(self) -> tuple[float, float, float]:
        """(x, y, yaw) world of the project's body origin: (x, y) plus `body_offset` turned by yaw."""
        c, s = math.cos(self.yaw), math.sin(self.yaw)
        ox, oy = self.body_offset
        return (self.x + c * ox - s * oy, self.y + s * ox + c * oy, self.yaw)


@dataclasses.dataclass(frozen=True)
class Region:
    """A table region (LIBERO TargetZone): a box site on the support surface."""

    name: str                                     # e.g. main_table_stove_front_region
    bounds: tuple[float, float, float, float]     # world (x_min, y_min, x_max, y_max), m


@dataclasses.dataclass(frozen=True)
class SceneSpec:
    """One compiled model: arena, fixtures at fixed poses, the union of the movable objects."""

    name: str                          # "libero_spatial", "libero_10/kitchen"
    arena: str                         # key of envs.libero.scene.ARENAS
    fixtures: tuple[Fixture, ...]
    objects: tuple[str, ...]           # movable objects: union over the scene's tasks
    regions: tuple[Region, ...] = ()
    fixture_contacts: bool = True      # drawers, knob and door can be worked
    # spare movable objects no task uses: always parked, brought onto the table only by the
    # "distractor" perturbation (envs.distractors), together with the task's own parked objects
    distractors: tuple[str, ...] = ()

    @property
    def movable(self) -> tuple[str, ...]:
        """Every movable object of the compiled model: the tasks' union, then the spares."""
        return self.objects + self.distractors

    @property
    def instance_names(self) -> tuple[str, ...]:
        """The order of SceneInfo.object_names (movable objects first, then fixtures)."""
        return self.movable + tuple(f.name for f in self.fixtures)


@dataclasses.dataclass(frozen=True)
class SuiteSpec:
    name: str
    scenes: tuple[SceneSpec, ...]
    max_steps: int                     # OpenVLA/openpi policy-step budget (facts C.6)

    def scene(self, name: str | None = None) -> SceneSpec:
        if name is None:
            if len(self.scenes) != 1:
                raise ArvlaError(f"suite {self.name!r} has {len(self.scenes)} scenes; name one of: "
                                 f"{', '.join(s.name for s in self.scenes)}")
            return self.scenes[0]
        return lookup({s.name: s for s in self.scenes}, name, "scene")


def _libero_fixtures(task: str, arena: str, names: tuple[str, ...]) -> tuple[Fixture, ...]:
    """`names` of LIBERO task `task` at the centres of their BDDL init regions and yaw ranges."""
    centre = scene_lib.ARENAS[arena].table_center_xy
    return tuple(Fixture(n, *bddl_facts.fixture_pose(task, n, centre), region=bddl_facts.init_region(task, n))
                 for n in names)


SPATIAL = SceneSpec(
    name="libero_spatial", arena="tabletop",
    # LIBERO's BDDL poses (the same in all ten tasks): the cabinet at the centre of its region and
    # yaw range (drawer fronts toward +y), the stove at the centre of its region; task 4's open
    # top drawer reaches over the cookie box's region, so objects keep clear of each part's box
    fixtures=tuple(dataclasses.replace(f, footprint_by_part=f.name.startswith("wooden_cabinet"))
                   for f in _libero_fixtures("libero_spatial/0", "tabletop", ("wooden_cabinet_1", "flat_stove_1"))),
    objects=scene_lib.LIBERO_SPATIAL_OBJECTS[:5],
    distractors=("ketchup_1", "alphabet_soup_1", "red_coffee_mug_1"),
)

OBJECT = SceneSpec(
    name="libero_object", arena="floor", fixtures=(),
    objects=tuple(f"{g}_1" for g in GROCERIES) + ("basket_1",), fixture_contacts=False,
)

GOAL = SceneSpec(
    name="libero_goal", arena="tabletop",
    # LIBERO's BDDL poses (the same in all ten tasks): the cabinet in its region at its yaw pi
    # (drawers toward +y), at the region's -y edge, 1 cm further from the plate than its centre
    # (at the centre goal/5's push, whose hand passes the drawer handles, made 7/10 against 10/10);
    # the stove's LIBERO origin at its region's centre, the project's body at STOVE_BODY_OFFSET_M
    # from it; the rack at the centre of its region and yaw pi (envs.libero.objects.wine_rack_axes)
    fixtures=(Fixture("wooden_cabinet_1", 0.03, -0.25, math.pi, region="main_table_cabinet_region"),
              dataclasses.replace(_libero_fixtures("libero_goal/0", "tabletop", ("flat_stove_1",))[0],
                                  body_offset=STOVE_BODY_OFFSET_M),
              *_libero_fixtures("libero_goal/0", "tabletop", ("wine_rack_1",))),
    objects=("akita_black_bowl_1", "cream_cheese_1", "wine_bottle_1", "plate_1"),
    # LIBERO's region (facts C.2), beyond the stove's +x end (away from the robot)
    regions=(Region("main_table_stove_front_region", (-0.09, 0.17, -0.01, 0.25)),),
    distractors=("ketchup_1", "alphabet_soup_1", "red_coffee_mug_1"),
)

def _kitchen(scene: str, task: str, fixtures: tuple[str, ...], objects: tuple[str, ...]) -> SceneSpec:
    # the open microwave door swings toward the table's centre: keep clear of the door, not of
    # the bounding box of door and oven
    placed = tuple(dataclasses.replace(f, footprint_by_part=f.name.startswith("microwave"))
                   for f in _libero_fixtures(task, "kitchen_table", fixtures))
    return SceneSpec(name=f"libero_10/{scene}", arena="kitchen_table", fixtures=placed, objects=objects,
                     distractors=("ketchup_1", "alphabet_soup_1"))


def _region_bounds(task: str, region: str) -> tuple[float, float, float, float]:
    (x0, x1), (y0, y1) = bddl_facts.region_box(task, region)
    return (x0, y0, x1, y1)


# LIBERO's four kitchen scenes of LIBERO-10, each with its own fixture set at its BDDL poses
KITCHEN_SCENES = (
    _kitchen("kitchen_scene3", "libero_10/2", ("flat_stove_1",), ("chefmate_8_frypan_1", "moka_pot_1")),
    _kitchen("kitchen_scene4", "libero_10/3", ("white_cabinet_1", "wine_rack_1"),
             ("akita_black_bowl_1", "wine_bottle_1")),
    _kitchen("kitchen_scene8", "libero_10/8", ("flat_stove_1",), ("moka_pot_1", "moka_pot_2")),
    _kitchen("kitchen_scene6", "libero_10/9", ("microwave_1",), ("porcelain_mug_1", "white_yellow_mug_1")),
)

LIVING_ROOM = SceneSpec(
    name="libero_10/living_room", arena="living_room_table", fixtures=(),
    objects=("alphabet_soup_1", "cream_cheese_1", "tomato_sauce_1", "ketchup_1", "orange_juice_1", "milk_1",
             "butter_1", "basket_1", "porcelain_mug_1", "red_coffee_mug_1", "white_yellow_mug_1", "plate_1",
             "plate_2", "chocolate_pudding_1"),
    # LIVING_ROOM_SCENE6's region (task 6's goal; SCENE5's region of that name only places a plate)
    regions=(Region("living_room_table_plate_right_region",
                    _region_bounds("libero_10/6", "living_room_table_plate_right_region")),),
    fixture_contacts=False,
)

STUDY = SceneSpec(
    name="libero_10/study", arena="study_table",
    fixtures=_libero_fixtures("libero_10/5", "study_table", ("desk_caddy_1",)),
    objects=("black_book_1", "white_yellow_mug_1"),
    distractors=("red_coffee_mug_1", "alphabet_soup_1", "butter_1"),
)

SUITES: dict[str, SuiteSpec] = {s.name: s for s in (
    SuiteSpec("libero_spatial", (SPATIAL,), 220),
    SuiteSpec("libero_object", (OBJECT,), 280),
    SuiteSpec("libero_goal", (GOAL,), 300),
    SuiteSpec("libero_10", KITCHEN_SCENES + (LIVING_ROOM, STUDY), 520),
)}
SCENES: dict[str, SceneSpec] = {sc.name: sc for s in SUITES.values() for sc in s.scenes}


def get_suite(name: str) -> SuiteSpec:
    return lookup(SUITES, name, "suite")


def get_scene(name: str) -> SceneSpec:
    return lookup(SCENES, name, "scene")


def parking_slot(scene: SceneSpec, obj: str) -> tuple[float, float, float]:
    """(x, y, yaw) where movable `obj` rests while a task of `scene` does not use it."""
    if obj not in scene.movable:
        raise ArvlaError(f"{obj!r} is not a movable object of scene {scene.name!r}; "
                         f"its movable objects: {', '.join(scene.movable)}")
    k = scene.movable.index(obj)
    arena = scene_lib.ARENAS[scene.arena]
    row, col = divmod(k, PARK_COLUMNS)
    x = arena.agentview_pos[0] + PARK_BEHIND_CAMERA_M + PARK_SPACING_M * row
    y = PARK_SPACING_M * (col - (PARK_COLUMNS - 1) / 2)
    return (x, y, 0.0)

"""LIBERO arenas with the Franka Panda, assembled with mujoco.MjSpec and compiled to MjModel.

World frame: +z up, robot base behind the support's -x side facing +x. The arenas of LIBERO's
problem classes (facts C.3) are in `ARENAS`: the tabletop (LIBERO-Spatial, -Goal; the default),
the floor (LIBERO-Object: robot on the ground), and LIBERO-10's kitchen, living-room and study
tables. Whatever the arena, the support surface is the body `main_table` (for the floor arena, the
floor), whose collision geom `table_top` is a plane at the surface. Objects come from the
`envs.libero.objects` registry; each gets a body whose origin is its bottom centre.

Contacts are explicit `<pair>`s only (every geom has contype = conaffinity = 0), in three families:
  * fingers:  left/right finger pad and the hand box vs every collision geom of every movable object
  * support:  each movable object's base vs the table top plane; both finger pads vs the table
  * stacking: movable bases vs each other, vs each fixture's base (its top is the support) and vs
              the support geoms of movable containers (basket walls)
With `fixture_contacts=True` two more: the fingers vs each fixture's handle geoms (drawer handles
and fronts, stove knob, microwave door), and movable bases vs each fixture's support geoms (drawer
floors, microwave and caddy walls, wine-rack stopper); without them drawers, knob and door cannot
be worked and nothing can be put inside a fixture.
Nothing else collides: the arm links pass through objects, bowl walls through other objects and the
table, and fixtures through each other. This keeps MJX's per-step contact work small; the task set
here never needs the rest.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
import pathlib
from typing import Mapping, Sequence

import mujoco

from envs.errors import ArvlaError, lookup
from envs.libero import objects as objects_lib

ROBOT_XML = pathlib.Path(__file__).resolve().parents[2] / "robots" / "franka_mjcf" / "panda.xml"

LIBERO_SPATIAL_OBJECTS: tuple[str, ...] = (
    "akita_black_bowl_1",
    "akita_black_bowl_2",
    "plate_1",
    "glazed_rim_porcelain_ramekin_1",
    "cookies_1",
    "wooden_cabinet_1",
    "flat_stove_1",
)

TABLE_TOP_Z = 0.90                       # LIBERO Tabletop table_offset z: the top surface
TABLE_HALF_SIZE = (0.5, 0.6, 0.025)      # 1.0 x 1.2 x 0.05 m
TABLE_FRICTION = (0.6, 0.005, 0.0001)    # LIBERO table friction (slide, spin, roll)
# LIBERO puts the MountedPanda base at (-0.16 - L/2, 0, 0) = (-0.66, 0, 0) on robosuite's mount.
# The height assumed here, 0.912 m, puts link0 on a pedestal 12 mm above the table top, which is
# what the mounted robot looks like in LIBERO's images; no first-party number was checked.
ROBOT_BASE_POS = (-0.66, 0.0, 0.912)
# LIBERO init_qpos for MountedPanda (facts C.3). At this pose the hand points down (3 deg off
# vertical), the fingers slide along world y, and the TCP is at about (-0.21, 0, 1.17).
HOME_QPOS = (0.0, -0.161037389, 0.0, -2.44459747, 0.0, 2.2267522, math.pi / 4)
GRIPPER_OPEN_M = 0.04

AGENTVIEW_POS = (0.6586, 0.0, 1.6104)
AGENTVIEW_QUAT = (0.638, 0.305, 0.305, 0.638)
AGENTVIEW_FOVY_DEG = 45.0
CAMERAS = ("agentview", "eye_in_hand")

# Contact parameters (pair friction is 5-D: slide, slide, spin, roll, roll).
# Finger pads: rubber-like friction and a stiff contact (timeconst 2 * timestep at 5 ms) so a pinch
# on an 8 mm bowl wall holds without visible creep.
FINGER_FRICTION = (1.5, 1.5, 0.01, 0.0001, 0.0001)
FINGER_SOLREF = (0.01, 1.0)
FINGER_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
FINGER_CONDIM = 4                        # torsional friction resists the object twisting in the pinch
TABLE_PAIR_FRICTION = (TABLE_FRICTION[0], TABLE_FRICTION[0], TABLE_FRICTION[1], TABLE_FRICTION[2], TABLE_FRICTION[2])
OBJECT_PAIR_FRICTION = (0.8, 0.8, 0.005, 0.0001, 0.0001)
SUPPORT_SOLREF = (0.01, 1.0)
SUPPORT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)

# MJX-only limits (MuJoCo C ignores these numerics). max_geom_pairs: box-box pairs are culled to
# the nearest N by bounding sphere before the narrow phase; max_contact_points: at most N contacts
# per condim group reach the solver (the deepest ones). A grasp uses 8 finger contacts and each
# resting box 4 table contacts, so these leave room for every object touching something at once.
MJX_MAX_GEOM_PAIRS = 24
MJX_MAX_CONTACT_POINTS = 48


@dataclasses.dataclass(frozen=True)
class Arena:
    """Where the support surface, the robot and the agentview camera are (facts C.3)."""

    name: str
    table_top_z: float                                 # support surface height, m (0 for the floor)
    table_half_size: tuple[float, float, float] | None  # visual table box; None: the floor is the support
    table_center_xy: tuple[float, float]               # table centre in the world, m
    robot_base_pos: tuple[float, float, float]         # Panda link0 origin, m
    agentview_pos: tuple[float, float, float]
    agentview_quat: tuple[float, float, float, float]  # (w, x, y, z)
    table_rgba: tuple[float, float, float, float] = (0.72, 0.6, 0.45, 1.0)
    # stat.extent pinned for rendering: the renderer's near/far clip planes scale with it, and
    # objects parked far from the table would otherwise grow it (None: the compiler's value)
    view_extent_m: float | None = None


ARENAS: dict[str, Arena] = {a.name: a for a in (
    # LIBERO_Tabletop_Manipulation (Spatial, Goal): MountedPanda at (-0.16 - L/2, 0, 0)
    Arena("tabletop", TABLE_TOP_Z, TABLE_HALF_SIZE, (0.0, 0.0), ROBOT_BASE_POS, AGENTVIEW_POS, AGENTVIEW_QUAT),
    # LIBERO_Floor_Manipulation (Object): OnTheGroundPanda at (-0.6, 0, 0), objects on the floor
    Arena("floor", 0.0, None, (0.0, 0.0), (-0.6, 0.0, 0.0), (0.8966, 0.0, 0.65), (0.618, 0.343, 0.343, 0.618),
          table_rgba=(0.55, 0.5, 0.45, 1.0), view_extent_m=2.0),
    # LIBERO-10's KITCHEN_SCENEn: the tabletop's geometry
    Arena("kitchen_table", TABLE_TOP_Z, TABLE_HALF_SIZE, (0.0, 0.0), ROBOT_BASE_POS, AGENTVIEW_POS, AGENTVIEW_QUAT,
          table_rgba=(0.82, 0.8, 0.76, 1.0), view_extent_m=2.4),
    # LIVING_ROOM_SCENEn: a low 0.70 x 1.6 x 0.024 m table, OnTheGroundPanda at (-0.16 - L/2, 0, 0.42)
    Arena("living_room_table", 0.41, (0.35, 0.8, 0.012), (0.0, 0.0), (-0.51, 0.0, 0.42), (0.6066, 0.0, 0.96),
          (0.618, 0.343, 0.343, 0.618), table_rgba=(0.5, 0.36, 0.24, 1.0), view_extent_m=2.0),
    # STUDY_SCENEn: table centre at (-0.2, 0), top at 0.867; MountedPanda at (-0.25 - L/2, 0, 0)
    Arena("study_table", 0.867, TABLE_HALF_SIZE, (-0.2, 0.0), (-0.75, 0.0, ROBOT_BASE_POS[2]), (0.4586, 0.0, 1.6104),
          AGENTVIEW_QUAT, table_rgba=(0.62, 0.5, 0.4, 1.0), view_extent_m=2.4),
)}

# Default placements (x_m, y_m, yaw_rad) in world coordinates; tasks overwrite the movable ones per
# episode. Fixtures sit at the centres of LIBERO-Spatial's placement regions.
DEFAULT_LAYOUT: dict[str, tuple[float, float, float]] = {
    "akita_black_bowl_1": (-0.08, 0.03, 0.0),
    "akita_black_bowl_2": (0.08, -0.02, 0.0),
    "plate_1": (0.06, 0.20, 0.0),
    "glazed_rim_porcelain_ramekin_1": (-0.22, 0.02, 0.0),
    "cookies_1": (-0.20, 0.22, 0.0),
    "wooden_cabinet_1": (0.03, -0.27, 2.6925),   # LIBERO's yaw: the drawer fronts (local -y) face +y
    "flat_stove_1": (-0.41, -0.14, 0.0),
}
_SPARE_X = tuple(-0.25 + 0.05 * i for i in range(9))       # fallback grid for other instances
_SPARE_Y = tuple(-0.30 + 0.05 * i for i in range(13))


@dataclasses.dataclass(frozen=True)
class SceneInfo:
    """Static indices of a compiled scene (hashable-ish: use tuples)."""

    arm_qpos_adr: tuple[int, ...]     # 7 qpos addresses of joint1..7
    arm_dof_adr: tuple[int, ...]      # 7 dof addresses
    finger_qpos_adr: tuple[int, int]
    finger_dof_adr: tuple[int, int]
    arm_actuators: tuple[int, ...]    # 7 actuator ids
    gripper_actuator: int
    tcp_site: int
    cameras: tuple[str, ...]          # ('agentview', 'eye_in_hand')
    camera_ids: tuple[int, ...]
    object_names: tuple[str, ...]     # instance names, in the order given
    object_body: tuple[int, ...]      # body id per object
    object_qpos_adr: tuple[int, ...]  # qpos address of the free joint per object (-1 for fixtures)
    table_top_z: float
    home_qpos: tuple[float, ...]      # 7 arm joints: LIBERO init_qpos (facts C.3)
    robot_base_pos: tuple[float, float, float] = ROBOT_BASE_POS   # link0 origin of the arena's Panda
    arena: str = "tabletop"


def _yaw_quat(yaw_rad: float) -> list[float]:
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def _place(parts: Sequence[objects_lib.ObjectParts], names: Sequence[str],
           layout: Mapping[str, tuple[float, float, float]], center_xy: tuple[float, float]
           ) -> list[tuple[float, float, float]]:
    """(x, y, yaw) per object: `layout` where listed, else the first free spot of a grid on the table."""
    placed: list[tuple[float, float, float]] = []
    for part, name in zip(parts, names):
        if name in layout:
            placed.append(tuple(layout[name]))
            continue
        for x, y in itertools.product(_SPARE_X, _SPARE_Y):
            x, y = x + center_xy[0], y + center_xy[1]
            clear = all(math.hypot(x - px, y - py) > part.footprint_radius_m + other.footprint_radius_m + 0.01
                        for (px, py, _), other in zip(placed, parts))
            if clear:
                placed.append((x, y, 0.0))
                break
        else:
            raise ArvlaError(f"no free default spot on the table for object {name!r}")
    return placed


def _add_pair(spec: mujoco.MjSpec, geom1: str, geom2: str, friction, solref, solimp, condim: int) -> None:
    spec.add_pair(name=f"{geom1}__{geom2}", geomname1=geom1, geomname2=geom2, condim=condim,
                  friction=list(friction), solref=list(solref), solimp=list(solimp))


def _add_arena(spec: mujoco.MjSpec, arena: Arena) -> None:
    floor = spec.add_material(name="floor", rgba=[0.42, 0.42, 0.44, 1.0]).name
    table = spec.add_material(name="table_wood", rgba=list(arena.table_rgba)).name
    leg = spec.add_material(name="table_leg", rgba=[0.3, 0.3, 0.32, 1.0]).name
    mount = spec.add_material(name="robot_mount", rgba=[0.12, 0.12, 0.13, 1.0]).name
    world = spec.worldbody

    def geom(body, name, gtype, size, pos, material, group):
        g = body.add_geom(name=name, type=gtype, size=list(size), pos=list(pos), material=material,
                          rgba=list(spec.material(material).rgba))
        g.contype, g.conaffinity, g.group = 0, 0, group
        return g

    light = world.add_light(name="sun", pos=[0.0, 0.0, 3.0], dir=[0.0, 0.0, -1.0])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.diffuse = [0.8, 0.8, 0.8]
    light.ambient = [0.25, 0.25, 0.25]
    light.castshadow = False

    cx, cy = arena.table_center_xy
    table_body = world.add_body(name="main_table", pos=[cx, cy, arena.table_top_z])
    if arena.table_half_size is None:
        # floor arena: the floor itself is the support (and the `main_table` body)
        geom(table_body, "table_visual", mujoco.mjtGeom.mjGEOM_PLANE, (3.0, 3.0, 0.05), (0, 0, 0), table,
             objects_lib.GROUP_VISUAL)
        geom(table_body, "table_top", mujoco.mjtGeom.mjGEOM_PLANE, (3.0, 3.0, 0.01), (0, 0, 0), table,
             objects_lib.GROUP_COLLISION)
    else:
        geom(world, "floor", mujoco.mjtGeom.mjGEOM_PLANE, (3.0, 3.0, 0.05), (0, 0, 0), floor,
             objects_lib.GROUP_VISUAL)
        hx, hy, hz = arena.table_half_size
        geom(table_body, "table_visual", mujoco.mjtGeom.mjGEOM_BOX, arena.table_half_size, (0, 0, -hz), table,
             objects_lib.GROUP_VISUAL)
        # The collision surface is a plane at the top (planes collide with boxes in MJX; it is
        # infinite, so an object pushed past the edge stays at table height).
        geom(table_body, "table_top", mujoco.mjtGeom.mjGEOM_PLANE, (hx, hy, 0.01), (0, 0, 0), table,
             objects_lib.GROUP_COLLISION)
        leg_half_h = (arena.table_top_z - 2 * hz) / 2
        for sx, sy in itertools.product((-1, 1), (-1, 1)):
            geom(table_body, f"table_leg_{'n' if sx < 0 else 'p'}{'n' if sy < 0 else 'p'}", mujoco.mjtGeom.mjGEOM_BOX,
                 (0.025, 0.025, leg_half_h), (sx * (hx - 0.05), sy * (hy - 0.05), -2 * hz - leg_half_h), leg,
                 objects_lib.GROUP_VISUAL)
    bx, by, bz = arena.robot_base_pos
    if bz > 0.01:
        geom(world, "robot_mount", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.12, bz / 2), (bx, by, bz / 2), mount,
             objects_lib.GROUP_VISUAL)

    world.add_camera(name="agentview", pos=list(arena.agentview_pos), quat=list(arena.agentview_quat),
                     fovy=AGENTVIEW_FOVY_DEG)


def build_scene(objects: Sequence[str] = LIBERO_SPATIAL_OBJECTS, *, timestep: float = 0.005,
                fixture_contacts: bool = False, arena: str = "tabletop",
                layout: Mapping[str, tuple[float, float, float]] | None = None,
                regions: Sequence[tuple[str, tuple[float, float, float, float]]] = (),
                view_extent_m: float | None = None,
                mjx_max_contact_points: int = MJX_MAX_CONTACT_POINTS) -> tuple[mujoco.MjModel, SceneInfo]:
    """The Panda, a LIBERO arena (`ARENAS`, default the tabletop) and `objects` (instance names such
    as `plate_1`), compiled.

    Objects stand on the support surface at `layout[name]` = (x_m, y_m, yaw_rad) (default
    DEFAULT_LAYOUT on the tabletop), others at a free spot; fixtures keep that pose, movable
    objects take it as qpos0. The arm's qpos0 is all zeros, so start episodes from keyframe
    `home` (arm at HOME_QPOS, fingers open) or `SceneInfo.home_qpos`. Drawer, knob and door
    joints start at 0. `fixture_contacts` adds the contact pairs that articulated fixtures and
    fixture containers need (see the module docstring). `regions` are table regions (LIBERO's
    TargetZones) as (site name, world (x_min, y_min, x_max, y_max)). `view_extent_m` pins
    stat.extent (default: the arena's, else the compiler's). `mjx_max_contact_points` is MJX's
    per-step contact budget (scenes with many resting objects need more). Unknown names raise
    ArvlaError.
    """
    arena_spec = lookup(ARENAS, arena, "arena")
    names = tuple(objects)
    if len(set(names)) != len(names):
        raise ArvlaError(f"object instance names must be unique, got {names}")
    for name in names:  # fail on a bad name before building anything
        lookup(objects_lib.OBJECTS, objects_lib.object_type(name), "object")

    spec = _robot_spec(arena_spec, timestep, view_extent_m, mjx_max_contact_points)
    _add_arena(spec, arena_spec)
    for region, bounds in regions:
        objects_lib.add_region_site(spec, region, bounds, arena_spec.table_top_z)

    parts = [objects_lib.add_object(spec, spec.worldbody, name) for name in names]
    default_layout = DEFAULT_LAYOUT if arena == "tabletop" else {}
    for part, (x, y, yaw) in zip(parts, _place(parts, names, default_layout if layout is None else layout,
                                                arena_spec.table_center_xy)):
        body = spec.body(part.body)
        body.pos = [x, y, arena_spec.table_top_z]
        body.quat = _yaw_quat(yaw)

    _add_pairs(spec, parts, fixture_contacts)

    model = spec.compile()
    info = _scene_info(model, names, arena_spec)
    _add_home_key(spec, model, info)
    return spec.compile(), info


def _robot_spec(arena: Arena, timestep: float, view_extent_m: float | None,
                mjx_max_contact_points: int) -> mujoco.MjSpec:
    """The Panda's MjSpec at the arena's base pose, with the scene's options and MJX numerics."""
    # The robot's spec is the root of the scene (attaching it under an empty name prefix would work
    # too, but MuJoCo warns on every compile); its own <option> is overridden below.
    spec = mujoco.MjSpec.from_file(str(ROBOT_XML))
    spec.modelname = "libero_tabletop" if arena.name == "tabletop" else f"libero_{arena.name}"
    spec.body("link0").pos = list(arena.robot_base_pos)
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.option.integrator = mujoco.mjtIntegrator.mjINT_IMPLICITFAST
    # Newton solver with a small iteration budget (MJX runs it inside a while_loop that stops at the
    # tolerance, so these are caps): enough for resting contacts and a pinch grasp at 5 ms steps.
    spec.option.iterations = 10
    spec.option.ls_iterations = 10
    spec.visual.global_.offwidth = 640
    spec.visual.global_.offheight = 480
    extent = view_extent_m if view_extent_m is not None else arena.view_extent_m
    if extent is not None:
        spec.stat.extent = extent
    spec.add_numeric(name="max_geom_pairs", data=[MJX_MAX_GEOM_PAIRS])
    spec.add_numeric(name="max_contact_points", data=[mjx_max_contact_points])
    return spec


def _add_pairs(spec: mujoco.MjSpec, parts: Sequence[objects_lib.ObjectParts], fixture_contacts: bool) -> None:
    """The contact pairs of the module docstring's three families (plus the fixture ones)."""
    movable = [p for p in parts if p.movable]
    fixtures = [p for p in parts if not p.movable]
    finger_params = (FINGER_FRICTION, FINGER_SOLREF, FINGER_SOLIMP, FINGER_CONDIM)
    table_params = (TABLE_PAIR_FRICTION, SUPPORT_SOLREF, SUPPORT_SOLIMP, 3)
    object_params = (OBJECT_PAIR_FRICTION, SUPPORT_SOLREF, SUPPORT_SOLIMP, 3)
    for part in movable:
        for g in part.collision_geoms:
            for finger in ("left_finger_pad", "right_finger_pad", "hand_collision"):
                _add_pair(spec, finger, g, *finger_params)
        _add_pair(spec, part.base_geom, "table_top", *table_params)
    for pad in ("left_finger_pad", "right_finger_pad"):
        _add_pair(spec, pad, "table_top", *table_params)
    for a, b in itertools.combinations(movable, 2):
        _add_pair(spec, a.base_geom, b.base_geom, *object_params)
    for a, f in itertools.product(movable, fixtures):
        _add_pair(spec, a.base_geom, f.base_geom, *object_params)
    for a, container in itertools.permutations(movable, 2):
        for g in container.support_geoms:
            _add_pair(spec, a.base_geom, g, *object_params)
    if fixture_contacts:
        for f in fixtures:
            for g in f.handle_geoms:
                for finger in ("left_finger_pad", "right_finger_pad", "hand_collision"):
                    _add_pair(spec, finger, g, *finger_params)
            for a, g in itertools.product(movable, f.support_geoms):
                _add_pair(spec, a.base_geom, g, *object_params)


def _add_home_key(spec: mujoco.MjSpec, model: mujoco.MjModel, info: SceneInfo) -> None:
    """Keyframe `home`: the arm at HOME_QPOS, the fingers open, everything else at qpos0."""
    home = model.qpos0.copy()
    home[list(info.arm_qpos_adr)] = HOME_QPOS
    home[list(info.finger_qpos_adr)] = GRIPPER_OPEN_M
    ctrl = [0.0] * model.nu
    for act, q in zip(info.arm_actuators, HOME_QPOS):
        ctrl[act] = q
    ctrl[info.gripper_actuator] = GRIPPER_OPEN_M
    spec.add_key(name="home", qpos=home.tolist(), ctrl=ctrl)


def _scene_info(model: mujoco.MjModel, names: Sequence[str], arena: Arena) -> SceneInfo:
    arm_joints = [model.joint(f"joint{i}") for i in range(1, 8)]
    fingers = [model.joint(n) for n in ("finger_joint1", "finger_joint2")]
    qpos_adr = []
    for name in names:
        body = model.body(name)
        qpos_adr.append(int(model.jnt_qposadr[body.jntadr[0]]) if body.jntnum[0] > 0 else -1)
    return SceneInfo(
        arm_qpos_adr=tuple(int(j.qposadr[0]) for j in arm_joints),
        arm_dof_adr=tuple(int(j.dofadr[0]) for j in arm_joints),
        finger_qpos_adr=(int(fingers[0].qposadr[0]), int(fingers[1].qposadr[0])),
        finger_dof_adr=(int(fingers[0].dofadr[0]), int(fingers[1].dofadr[0])),
        arm_actuators=tuple(model.actuator(f"actuator{i}").id for i in range(1, 8)),
        gripper_actuator=model.actuator("gripper").id,
        tcp_site=model.site("tcp").id,
        cameras=CAMERAS,
        camera_ids=tuple(model.camera(c).id for c in CAMERAS),
        object_names=tuple(names),
        object_body=tuple(model.body(n).id for n in names),
        object_qpos_adr=tuple(qpos_adr),
        table_top_z=arena.table_top_z,
        home_qpos=HOME_QPOS,
        robot_base_pos=tuple(arena.robot_base_pos),
        arena=arena.name,
    )

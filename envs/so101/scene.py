"""SO-101 tabletop scene for the HeteroMotion tasks: one compiled model shared by every task.

World frame: +z up, floor at z = 0, table top at TABLE_TOP_Z. The SO-101 base sits on the table at
its -x edge (ROBOT_BASE_POS), facing +x; the robot's right is world -y, which is also the right of
the top camera's image. The arm's base frame is the world frame shifted by ROBOT_BASE_POS (no
rotation), so envs/so101/robot.py's kinematics apply after subtracting it.

Every object any task needs is in the model (the union over the 18 tasks of
envs/so101/tasks.py). A task sets the free joints of the objects it uses onto the table and
leaves the others parked: resting on the floor under the table, whose visual geom is a solid block
down to the floor, so no camera sees them, and spaced so that they touch nothing but the floor.
Floor and table are 0.75 m apart, out of the arm's reach (facts A.7: 0.44 m at most).

Objects follow envs/libero/objects.py's conventions: one root body per instance, origin at the bottom
centre, box-only collision geoms (mujoco-mjx 3.17 has no box-cylinder collision), contype =
conaffinity = 0 everywhere, and explicit contact pairs:
  * gripper:    fixed-jaw pad, moving-jaw pad and gripper box vs every graspable object; the pads
                vs the table top
  * support:    every object's base vs the table top and vs the floor
  * stacking:   graspables vs each other; graspables vs the bin, box and bowl; blocks vs the cups
  * hand:       the hand's palm vs every graspable
Nothing else collides (the arm's links pass through objects; containers through each other).

The human-hand proxy (`human_hand`) is a gravity-compensated palm on three slide joints driven by
stiff position actuators (ctrl = world target - HAND_PARK_POS), so a scripted path is a control
signal. A mocap body would be the usual choice, but mocap poses are not part of the physics state
that envs.physics carries between steps (MuJoCo C's mjSTATE_FULLPHYSICS leaves them out), so they
could not vary per world or over time there. The marked region of "push the block into the marked
region" (`target_mark`) is a gravity-compensated free body without collision geoms: a patch of
tape that tasks place like any other object.

Cameras: `top` (straight down over the workspace) and `side` (from the robot's right, looking
across the table), the paper's two views, with MuJoCo resolution 640 x 480 (the paper's; renders
are smaller, see DEFAULT_RENDER_SIZE), plus the arm's `wrist_cam`.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from typing import Sequence

import mujoco
import numpy as np

from envs.errors import ArvlaError, lookup
from envs.so101 import robot as so101
from envs.libero.objects import GROUP_BOTH, GROUP_COLLISION, GROUP_VISUAL, REGION_SITE_GROUP, ObjectParts

BOX = mujoco.mjtGeom.mjGEOM_BOX
CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
PLANE = mujoco.mjtGeom.mjGEOM_PLANE

TABLE_TOP_Z = 0.75
TABLE_X_M = (-0.08, 0.56)  # table extent along x (m); the robot base plate starts at x = -0.04
TABLE_Y_M = (-0.40, 0.40)
TABLE_SLAB_M = 0.02  # thickness of the table's collision slab
ROBOT_BASE_POS = (0.0, 0.0, TABLE_TOP_Z)
# Reachable band for top-down grasps at table height, as horizontal distance of the TCP from the
# shoulder_pan axis (x = 3.9 cm in the base frame): envs.so101.ik_step converges with the jaws
# pointing straight down 1.2 cm above the table from 8 to 28 cm; tasks keep a margin inside it.
PAN_AXIS_XY = (0.0388353, 0.0)
REACH_M = (0.10, 0.265)

CAMERAS = ("top", "side", "wrist_cam")
PAPER_RESOLUTION = (640, 480)  # (width, height) of both paper cameras
DEFAULT_RENDER_SIZE = (128, 96)  # (width, height): the paper's 4:3, smaller
TOP_CAM_POS = (0.20, 0.0, TABLE_TOP_Z + 0.50)
TOP_CAM_FOVY_DEG = 42.0  # covers x 0.01 .. 0.39 and y +-0.25 at the table
SIDE_CAM_POS = (0.24, -0.55, TABLE_TOP_Z + 0.30)
SIDE_CAM_TILT_RAD = math.atan2(0.30, 0.55)  # looks down at the workspace centre
SIDE_CAM_FOVY_DEG = 50.0

# Contact parameters (pair friction: slide, slide, spin, roll, roll).
PAD_FRICTION = (1.0, 1.0, 5e-3, 5e-4, 5e-4)  # the menagerie's collision_gripper friction (facts A.4)
PAD_SOLREF = (0.01, 1.0)
PAD_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
PAD_CONDIM = 4  # torsional friction keeps a pinched object from spinning in the jaws
TABLE_FRICTION = (0.6, 0.6, 5e-3, 1e-4, 1e-4)
OBJECT_FRICTION = (0.7, 0.7, 5e-3, 1e-4, 1e-4)
PALM_FRICTION = (1.0, 1.0, 5e-3, 1e-4, 1e-4)
SUPPORT_SOLREF = (0.01, 1.0)
SUPPORT_SOLIMP = (0.95, 0.99, 0.001, 0.5, 2.0)
# MJX-only caps (see envs/libero/scene.py): box-box pairs kept after the bounding-sphere cull, contacts
# reaching the solver. Parked objects rest on the floor plane (plane-box: not culled).
MJX_MAX_GEOM_PAIRS = 32
MJX_MAX_CONTACT_POINTS = 64

# ------------------------------------------------------------------------------------- objects
BLOCK_HALF_M = 0.0125  # 2.5 cm cubes
BLOCK_MASS_KG = 0.02
BLOCK_COLOURS = {
    "red": (0.85, 0.12, 0.1, 1.0),
    "blue": (0.12, 0.3, 0.85, 1.0),
    "green": (0.15, 0.65, 0.2, 1.0),
    "yellow": (0.95, 0.8, 0.1, 1.0),
}
CUP_HALF_M = 0.035  # 7 cm square cup
CUP_HEIGHT_M = 0.05
CUP_WALL_M = 0.004
CUP_FLOOR_M = 0.004
BIN_HALF_M = (0.08, 0.06)  # 16 x 12 cm, long side along its x
BIN_HEIGHT_M = 0.045
BIN_WALL_M = 0.005
BIN_FLOOR_M = 0.005
BOX_HALF_M = (0.035, 0.035, 0.03)  # closed cardboard box, 7 x 7 x 6 cm
BOWL_RADIUS_M = 0.045
BOWL_HEIGHT_M = 0.045
BOWL_COLLISION_HALF_M = (0.038, 0.038, 0.0225)  # one box: the bowl is an obstacle, nothing goes in
MARKER_HALF_M = (0.05, 0.008, 0.008)  # 10 cm marker lying along its x, 1.6 cm thick
CRACKER_HALF_M = (0.0275, 0.015, 0.007)  # 5.5 x 3 cm, 1.4 cm thick (a rice cracker)
MARK_HALF_M = (0.04, 0.04)  # 8 x 8 cm tape square
MARK_THICKNESS_M = 0.001
PALM_HALF_M = (0.045, 0.04, 0.01)  # palm box; its top is the hand's support face
HAND_MASS_KG = 0.4
HAND_KP = 1000.0  # N/m per slide actuator
HAND_KV = 40.0  # N s/m: critically damped with the 0.4 kg palm
# Parked hand: inside the table volume, clear of the parked objects (its origin = palm centre).
HAND_PARK_POS = (0.45, 0.30, 0.25)

BLOCKS = tuple(f"block_{c}" for c in BLOCK_COLOURS)
CUPS = ("cup_red", "cup_blue")
GRASPABLES = BLOCKS + ("marker", "cracker")
CONTAINERS = CUPS + ("bin", "box", "bowl")
HAND = "human_hand"
MARK = "target_mark"
OBJECTS = GRASPABLES + CONTAINERS + (MARK,)  # free-jointed, placed by tasks

# Parking spots on the floor under the table (x, y); footprints stay >= 3 cm apart.
PARK_XY: dict[str, tuple[float, float]] = {
    "block_red": (0.00, -0.30), "block_blue": (0.06, -0.30), "block_green": (0.12, -0.30),
    "block_yellow": (0.18, -0.30), "marker": (0.30, -0.30), "cracker": (0.44, -0.30),
    "cup_red": (0.00, -0.15), "cup_blue": (0.12, -0.15), "bin": (0.30, -0.12),
    "box": (0.46, -0.13), "bowl": (0.02, 0.05), "target_mark": (0.20, 0.05),
}


@dataclasses.dataclass(frozen=True)
class So101SceneInfo:
    """Static indices of the compiled scene (tuples only: hashable, usable as static arguments)."""

    joint_names: tuple[str, ...]  # LeRobot motor names (envs.so101.JOINT_NAMES)
    robot_qpos_adr: tuple[int, ...]  # 6 qpos addresses, motor order
    robot_dof_adr: tuple[int, ...]
    robot_actuators: tuple[int, ...]  # 6 actuator ids, motor order
    hand_qpos_adr: tuple[int, int, int]  # slide joints x, y, z of the hand
    hand_actuators: tuple[int, int, int]
    hand_park_pos: tuple[float, float, float]  # hand origin (palm centre) at qpos 0, world
    hand_body: int
    tcp_site: int  # gripperframe
    gripper_body: int  # holds the fixed jaw pad
    moving_jaw_body: int
    robot_base_pos: tuple[float, float, float]
    table_body: int
    floor_body: int  # the world body (the floor plane is a world geom)
    table_top_z: float
    cameras: tuple[str, ...]
    camera_ids: tuple[int, ...]
    camera_resolution: tuple[tuple[int, int], ...]  # (width, height) per camera, MuJoCo's cam_resolution
    object_names: tuple[str, ...]  # free-jointed objects (OBJECTS order)
    object_body: tuple[int, ...]
    object_qpos_adr: tuple[int, ...]  # free joint qpos address per object
    object_park_pos: tuple[tuple[float, float, float], ...]  # parked origin per object, world
    mark_site: int  # box site of the marked region
    home_qpos: tuple[float, ...]  # 6 robot joints (rad)

    def body(self, name: str) -> int:
        """Body id of an object (or the hand) by instance name; ArvlaError names the valid ones."""
        table = dict(zip(self.object_names, self.object_body), **{HAND: self.hand_body})
        return lookup(table, name, "scene object")

    def qpos_adr(self, name: str) -> int:
        return lookup(dict(zip(self.object_names, self.object_qpos_adr)), name, "scene object")

    def park_pos(self, name: str) -> tuple[float, float, float]:
        return lookup(dict(zip(self.object_names, self.object_park_pos)), name, "scene object")


# ------------------------------------------------------------------------------------- helpers


def _material(spec: mujoco.MjSpec, name: str, rgba: Sequence[float]) -> str:
    if spec.material(name) is None:
        spec.add_material(name=name, rgba=list(rgba))
    return name


def _geom(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, gtype, size: Sequence[float],
          pos: Sequence[float] = (0, 0, 0), quat: Sequence[float] = (1, 0, 0, 0), group: int = GROUP_VISUAL,
          material: str | None = None) -> str:
    size3 = list(size) + [0.0] * (3 - len(size))
    geom = body.add_geom(name=name, type=gtype, size=size3, pos=list(pos), quat=list(quat))
    geom.contype = geom.conaffinity = 0
    geom.group = group
    geom.density = 0.0
    if material is not None:
        geom.material = material
        geom.rgba = list(spec.material(material).rgba)
    return name


def _body(parent: mujoco.MjsBody, name: str, mass_kg: float, half: Sequence[float], com_z_m: float,
          free: bool = True) -> mujoco.MjsBody:
    """A body with the inertia of a solid box `half`, CoM on its axis at `com_z_m`, free-jointed."""
    body = parent.add_body(name=name)
    hx, hy, hz = half
    body.explicitinertial = True
    body.mass = mass_kg
    body.ipos = [0.0, 0.0, com_z_m]
    body.inertia = [mass_kg / 3 * (hy**2 + hz**2), mass_kg / 3 * (hx**2 + hz**2), mass_kg / 3 * (hx**2 + hy**2)]
    if free:
        body.add_freejoint(name=f"{name}_joint")
    return body


def _box_walls(spec, body, name, half_xy, height, wall, z0, material) -> tuple[str, ...]:
    """Four wall boxes `<name>_wall_{px,nx,py,ny}` around a rectangle, from z0 to `height`."""
    hx, hy = half_xy
    hz = (height - z0) / 2
    walls = []
    for side, (sx, sy) in (("px", (1, 0)), ("nx", (-1, 0)), ("py", (0, 1)), ("ny", (0, -1))):
        half = (wall / 2, hy, hz) if sx else (hx - wall, wall / 2, hz)
        walls.append(_geom(spec, body, f"{name}_wall_{side}", BOX, half,
                           (sx * (hx - wall / 2), sy * (hy - wall / 2), z0 + hz), group=GROUP_BOTH, material=material))
    return tuple(walls)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


# ------------------------------------------------------------------------------------- builders


def block(spec, parent, name: str, colour: str) -> ObjectParts:
    """2.5 cm wooden cube of one colour; its one box is drawn and collides."""
    mat = _material(spec, f"block_{colour}", BLOCK_COLOURS[colour])
    h = BLOCK_HALF_M
    body = _body(parent, name, BLOCK_MASS_KG, (h, h, h), h)
    base = _geom(spec, body, f"{name}_base", BOX, (h, h, h), (0, 0, h), group=GROUP_BOTH, material=mat)
    return ObjectParts(name, base, (), True, math.sqrt(2) * h, 2 * h)


def cup(spec, parent, name: str, colour: str) -> ObjectParts:
    """Square cup, 7 cm across and 5 cm tall: a floor slab and four walls (all drawn)."""
    mat = _material(spec, f"cup_{colour}", tuple(0.8 * c for c in BLOCK_COLOURS[colour][:3]) + (1.0,))
    h = CUP_HALF_M
    body = _body(parent, name, 0.06, (h, h, CUP_HEIGHT_M / 2), 0.35 * CUP_HEIGHT_M)
    base = _geom(spec, body, f"{name}_base", BOX, (h, h, CUP_FLOOR_M / 2), (0, 0, CUP_FLOOR_M / 2),
                 group=GROUP_BOTH, material=mat)
    walls = _box_walls(spec, body, name, (h, h), CUP_HEIGHT_M, CUP_WALL_M, CUP_FLOOR_M, mat)
    return ObjectParts(name, base, (), True, math.sqrt(2) * h, CUP_HEIGHT_M, support_geoms=walls)


def storage_bin(spec, parent, name: str) -> ObjectParts:
    """Open plastic bin, 16 x 12 cm, 4.5 cm tall (long side along its x)."""
    mat = _material(spec, "bin_grey", (0.55, 0.57, 0.6, 1.0))
    hx, hy = BIN_HALF_M
    body = _body(parent, name, 0.4, (hx, hy, BIN_HEIGHT_M / 2), 0.3 * BIN_HEIGHT_M)
    base = _geom(spec, body, f"{name}_base", BOX, (hx, hy, BIN_FLOOR_M / 2), (0, 0, BIN_FLOOR_M / 2),
                 group=GROUP_BOTH, material=mat)
    walls = _box_walls(spec, body, name, (hx, hy), BIN_HEIGHT_M, BIN_WALL_M, BIN_FLOOR_M, mat)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), BIN_HEIGHT_M, support_geoms=walls)


def cardboard_box(spec, parent, name: str) -> ObjectParts:
    """Closed cardboard box, 7 x 7 x 6 cm, 0.25 kg (a pushed block stops against it)."""
    mat = _material(spec, "box_cardboard", (0.7, 0.52, 0.32, 1.0))
    tape = _material(spec, "box_tape", (0.85, 0.78, 0.6, 1.0))
    hx, hy, hz = BOX_HALF_M
    body = _body(parent, name, 0.25, BOX_HALF_M, hz)
    base = _geom(spec, body, f"{name}_base", BOX, BOX_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=mat)
    _geom(spec, body, f"{name}_tape", BOX, (hx + 0.0005, 0.008, 0.0005), (0, 0, 2 * hz), material=tape)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def bowl(spec, parent, name: str) -> ObjectParts:
    """White bowl, 9 cm across, 4.5 cm tall; collision: one box (it is a reference, not a container)."""
    mat = _material(spec, "bowl_white", (0.93, 0.93, 0.9, 1.0))
    inside = _material(spec, "bowl_inside", (0.78, 0.78, 0.75, 1.0))
    bx, by, bz = BOWL_COLLISION_HALF_M
    body = _body(parent, name, 0.15, BOWL_COLLISION_HALF_M, 0.4 * BOWL_HEIGHT_M)
    base = _geom(spec, body, f"{name}_base", BOX, BOWL_COLLISION_HALF_M, (0, 0, bz), group=GROUP_COLLISION,
                 material=mat)
    _geom(spec, body, f"{name}_visual", CYLINDER, (BOWL_RADIUS_M, BOWL_HEIGHT_M / 2), (0, 0, BOWL_HEIGHT_M / 2),
          material=mat)
    _geom(spec, body, f"{name}_inside", CYLINDER, (BOWL_RADIUS_M - 0.006, 0.0005), (0, 0, BOWL_HEIGHT_M),
          material=inside)
    return ObjectParts(name, base, (), True, math.hypot(bx, by), BOWL_HEIGHT_M)


def marker(spec, parent, name: str) -> ObjectParts:
    """Black whiteboard marker lying along its x, 10 cm long, 1.6 cm thick; collision: one box."""
    mat = _material(spec, "marker_black", (0.08, 0.08, 0.09, 1.0))
    cap = _material(spec, "marker_cap", (0.5, 0.1, 0.55, 1.0))
    hx, hy, hz = MARKER_HALF_M
    body = _body(parent, name, 0.012, MARKER_HALF_M, hz)
    base = _geom(spec, body, f"{name}_base", BOX, MARKER_HALF_M, (0, 0, hz), group=GROUP_COLLISION, material=mat)
    along_x = [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]
    _geom(spec, body, f"{name}_visual", CYLINDER, (hy, hx - 0.012), (-0.012, 0, hz), along_x, material=mat)
    _geom(spec, body, f"{name}_cap", CYLINDER, (hy + 0.0005, 0.012), (hx - 0.012, 0, hz), along_x, material=cap)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def cracker(spec, parent, name: str) -> ObjectParts:
    """Rectangular rice cracker, 5.5 x 3 cm and 1.4 cm thick, 12 g (fragile in the task's wording only)."""
    mat = _material(spec, "cracker_tan", (0.86, 0.68, 0.38, 1.0))
    hx, hy, hz = CRACKER_HALF_M
    body = _body(parent, name, 0.012, CRACKER_HALF_M, hz)
    base = _geom(spec, body, f"{name}_base", BOX, CRACKER_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=mat)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def target_mark(spec, parent, name: str) -> ObjectParts:
    """Orange tape square, 8 x 8 cm; gravity-compensated, no collision; region site `<name>_region`."""
    mat = _material(spec, "mark_orange", (0.98, 0.5, 0.1, 1.0))
    hx, hy = MARK_HALF_M
    body = _body(parent, name, 0.01, (hx, hy, MARK_THICKNESS_M / 2), MARK_THICKNESS_M / 2)
    body.gravcomp = 1.0
    patch = _geom(spec, body, f"{name}_patch", BOX, (hx, hy, MARK_THICKNESS_M / 2), (0, 0, MARK_THICKNESS_M / 2),
                  material=mat)
    site = body.add_site(name=f"{name}_region", pos=[0, 0, 0.01], size=[hx, hy, 0.01])
    site.type = BOX
    site.group = REGION_SITE_GROUP
    return ObjectParts(name, patch, (), True, math.hypot(hx, hy), MARK_THICKNESS_M, sites=(site.name,))


def human_hand(spec: mujoco.MjSpec) -> str:
    """The hand proxy: palm up, fingers toward -x (the robot), forearm toward +x; three slide joints."""
    skin = _material(spec, "hand_skin", (0.87, 0.67, 0.55, 1.0))
    sleeve = _material(spec, "hand_sleeve", (0.25, 0.35, 0.55, 1.0))
    body = spec.worldbody.add_body(name=HAND, pos=list(HAND_PARK_POS))
    body.explicitinertial = True
    body.mass = HAND_MASS_KG
    body.ipos = [0, 0, 0]
    px, py, pz = PALM_HALF_M
    body.inertia = [HAND_MASS_KG / 3 * (py**2 + pz**2), HAND_MASS_KG / 3 * (px**2 + pz**2),
                    HAND_MASS_KG / 3 * (px**2 + py**2)]
    body.gravcomp = 1.0
    for axis, name in zip(np.eye(3), ("hand_x", "hand_y", "hand_z")):
        body.add_joint(name=name, type=mujoco.mjtJoint.mjJNT_SLIDE, axis=axis.tolist(), damping=2.0)
    _geom(spec, body, "hand_palm", BOX, PALM_HALF_M, (0, 0, 0), group=GROUP_BOTH, material=skin)
    for k, y in enumerate((-0.03, -0.01, 0.01, 0.03)):  # fingers, slightly curled up at the tips
        _geom(spec, body, f"hand_finger{k}", BOX, (0.03, 0.008, 0.007), (-px - 0.028, y, 0.004), material=skin)
    _geom(spec, body, "hand_thumb", BOX, (0.022, 0.008, 0.007), (-0.01, py + 0.012, 0.006),
          _yaw_quat(-0.6), material=skin)
    _geom(spec, body, "hand_forearm", BOX, (0.14, 0.03, 0.025), (px + 0.14, 0, -0.008), material=sleeve)
    for name, axis in zip(("hand_x", "hand_y", "hand_z"), range(3)):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=HAND_KP, kv=HAND_KV)
    return HAND


_BUILDERS = {
    **{f"block_{c}": (lambda c: lambda s, p, n: block(s, p, n, c))(c) for c in BLOCK_COLOURS},
    "cup_red": lambda s, p, n: cup(s, p, n, "red"),
    "cup_blue": lambda s, p, n: cup(s, p, n, "blue"),
    "bin": storage_bin, "box": cardboard_box, "bowl": bowl, "marker": marker, "cracker": cracker,
    "target_mark": target_mark,
}


# ------------------------------------------------------------------------------------- arena


def _look_quat(z_axis: Sequence[float], x_axis: Sequence[float]) -> list[float]:
    """Quaternion of a frame with the given x and z axes (camera: looks along -z, image right = +x)."""
    z = np.asarray(z_axis, float) / np.linalg.norm(z_axis)
    x = np.asarray(x_axis, float)
    x = x - z * (x @ z)
    x /= np.linalg.norm(x)
    mat = np.stack([x, np.cross(z, x), z], 1)
    quat = np.zeros(4)
    mujoco.mju_mat2Quat(quat, mat.reshape(-1))
    return quat.tolist()


def _add_arena(spec: mujoco.MjSpec) -> None:
    floor = _material(spec, "floor", (0.42, 0.42, 0.44, 1.0))
    wood = _material(spec, "table_wood", (0.76, 0.66, 0.52, 1.0))
    world = spec.worldbody
    _geom(spec, world, "floor", PLANE, (3.0, 3.0, 0.05), (0, 0, 0), group=GROUP_BOTH, material=floor)
    light = world.add_light(name="sun", pos=[0.2, 0.0, 2.5], dir=[0.0, 0.0, -1.0])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.diffuse = [0.5, 0.5, 0.5]
    light.ambient = [0.2, 0.2, 0.2]
    light.castshadow = False

    (x0, x1), (y0, y1) = TABLE_X_M, TABLE_Y_M
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2
    table = world.add_body(name="table", pos=[cx, cy, TABLE_TOP_Z])
    # Drawn as one solid block down to the floor, so the parked objects under it are hidden.
    _geom(spec, table, "table_visual", BOX, (hx, hy, TABLE_TOP_Z / 2), (0, 0, -TABLE_TOP_Z / 2), material=wood)
    _geom(spec, table, "table_top", BOX, (hx, hy, TABLE_SLAB_M / 2), (0, 0, -TABLE_SLAB_M / 2),
          group=GROUP_COLLISION, material=wood)

    top = world.add_camera(name="top", pos=list(TOP_CAM_POS), fovy=TOP_CAM_FOVY_DEG,
                           quat=_look_quat((0, 0, 1), (0, -1, 0)))
    c, s = math.cos(SIDE_CAM_TILT_RAD), math.sin(SIDE_CAM_TILT_RAD)
    side = world.add_camera(name="side", pos=list(SIDE_CAM_POS), fovy=SIDE_CAM_FOVY_DEG,
                            quat=_look_quat((0, -c, s), (1, 0, 0)))
    for cam in (top, side):
        cam.resolution = list(PAPER_RESOLUTION)


def _add_pair(spec, geom1: str, geom2: str, friction, solref, solimp, condim: int) -> None:
    spec.add_pair(name=f"{geom1}__{geom2}", geomname1=geom1, geomname2=geom2, condim=condim,
                  friction=list(friction), solref=list(solref), solimp=list(solimp))


def _add_pairs(spec: mujoco.MjSpec, parts: dict[str, ObjectParts]) -> None:
    support = (SUPPORT_SOLREF, SUPPORT_SOLIMP, 3)
    for name in GRASPABLES:
        for pad in ("fixed_jaw_pad", "moving_jaw_pad", "gripper_box"):
            _add_pair(spec, pad, parts[name].base_geom, PAD_FRICTION, PAD_SOLREF, PAD_SOLIMP, PAD_CONDIM)
        _add_pair(spec, "hand_palm", parts[name].base_geom, PALM_FRICTION, *support)
    for pad in ("fixed_jaw_pad", "moving_jaw_pad"):
        _add_pair(spec, pad, "table_top", TABLE_FRICTION, *support)
    for name in GRASPABLES + CONTAINERS:
        _add_pair(spec, parts[name].base_geom, "table_top", TABLE_FRICTION, *support)
        _add_pair(spec, parts[name].base_geom, "floor", TABLE_FRICTION, *support)
    for a, b in itertools.combinations(GRASPABLES, 2):
        _add_pair(spec, parts[a].base_geom, parts[b].base_geom, OBJECT_FRICTION, *support)
    for name in GRASPABLES:
        for container in ("bin", "box", "bowl"):
            for g in parts[container].collision_geoms:
                _add_pair(spec, parts[name].base_geom, g, OBJECT_FRICTION, *support)
    for name, container in itertools.product(BLOCKS, CUPS):
        for g in parts[container].collision_geoms:
            _add_pair(spec, parts[name].base_geom, g, OBJECT_FRICTION, *support)


def build_so101_scene(timestep: float = 0.005) -> tuple[mujoco.MjModel, So101SceneInfo]:
    """The SO-101 on its table, the three cameras and every HeteroMotion object, compiled.

    qpos0: every object parked (resting on the floor under the table), the hand parked, the arm at
    q = 0; keyframe `home` (`So101SceneInfo.home_qpos`) has the arm at envs.so101.HOME_QPOS_RAD.
    (qpos0 stays the joints' reference: MuJoCo measures hinge angles from it.) Tasks move the
    objects they use onto the table (envs/so101/tasks.py). timestep: physics step in s
    (the menagerie's 5 ms by default).
    """
    if not 0.0 < timestep <= 0.005:
        raise ArvlaError(f"timestep must be in (0, 0.005] s (contacts use a 10 ms time constant), got {timestep}")
    spec = mujoco.MjSpec.from_file(str(so101.SO101_XML))
    spec.modelname = "so101_heteromotion"
    spec.compiler.degree = False
    spec.option.timestep = timestep
    spec.visual.global_.offwidth, spec.visual.global_.offheight = PAPER_RESOLUTION
    spec.add_numeric(name="max_geom_pairs", data=[MJX_MAX_GEOM_PAIRS])
    spec.add_numeric(name="max_contact_points", data=[MJX_MAX_CONTACT_POINTS])
    spec.body("base").pos = list(ROBOT_BASE_POS)
    for geom in spec.geoms:  # explicit pairs only (the arm's own masks never touch scene geoms anyway)
        geom.contype = geom.conaffinity = 0
    spec.camera("wrist_cam").resolution = [1920, 1080]  # the menagerie camera (facts A.4)

    _add_arena(spec)
    parts = {name: _BUILDERS[name](spec, spec.worldbody, name) for name in OBJECTS}
    for name, part in parts.items():
        x, y = PARK_XY[name]
        spec.body(part.body).pos = [x, y, 0.0]
    human_hand(spec)
    _add_pairs(spec, parts)

    model = spec.compile()
    info = _scene_info(model)
    home = model.qpos0.copy()
    home[list(info.robot_qpos_adr)] = so101.HOME_QPOS_RAD
    ctrl = np.zeros(model.nu)
    ctrl[list(info.robot_actuators)] = so101.HOME_QPOS_RAD
    spec.add_key(name="home", qpos=home.tolist(), ctrl=ctrl.tolist())
    return spec.compile(), info


def _scene_info(model: mujoco.MjModel) -> So101SceneInfo:
    joints = [model.joint(n) for n in so101.JOINT_NAMES]
    hand_joints = [model.joint(n) for n in ("hand_x", "hand_y", "hand_z")]
    qpos_adr = tuple(int(model.jnt_qposadr[model.body(n).jntadr[0]]) for n in OBJECTS)
    park = tuple((PARK_XY[n][0], PARK_XY[n][1], 0.0) for n in OBJECTS)
    return So101SceneInfo(
        joint_names=so101.JOINT_NAMES,
        robot_qpos_adr=tuple(int(j.qposadr[0]) for j in joints),
        robot_dof_adr=tuple(int(j.dofadr[0]) for j in joints),
        robot_actuators=tuple(model.actuator(n).id for n in so101.JOINT_NAMES),
        hand_qpos_adr=tuple(int(j.qposadr[0]) for j in hand_joints),
        hand_actuators=tuple(model.actuator(n).id for n in ("hand_x", "hand_y", "hand_z")),
        hand_park_pos=HAND_PARK_POS,
        hand_body=model.body(HAND).id,
        tcp_site=model.site("gripperframe").id,
        gripper_body=model.body("gripper").id,
        moving_jaw_body=model.body("moving_jaw_so101_v1").id,
        robot_base_pos=ROBOT_BASE_POS,
        table_body=model.body("table").id,
        floor_body=0,
        table_top_z=TABLE_TOP_Z,
        cameras=CAMERAS,
        camera_ids=tuple(model.camera(c).id for c in CAMERAS),
        camera_resolution=tuple(tuple(int(v) for v in model.cam_resolution[model.camera(c).id]) for c in CAMERAS),
        object_names=OBJECTS,
        object_body=tuple(model.body(n).id for n in OBJECTS),
        object_qpos_adr=qpos_adr,
        object_park_pos=park,
        mark_site=model.site(f"{MARK}_region").id,
        home_qpos=tuple(float(v) for v in so101.HOME_QPOS_RAD),
    )

"""SO-101 tabletop scene for the HeteroMotion tasks: one compiled model shared by every task.

World frame: +z up, floor at z = 0, table top at TABLE_TOP_Z. The SO-101 base sits on the table at
its -x edge (ROBOT_BASE_POS), facing +x; the robot's right is world -y, which is also the right of
the top camera's image. The arm's base frame is the world frame shifted by ROBOT_BASE_POS (no
rotation), so envs/so101/robot.py's kinematics apply after subtracting it.

Every object any task needs is in the model (the union over the 18 tasks of
envs/so101/tasks/). A task sets the free joints of the objects it uses onto the table and
leaves the others parked: resting on the floor under the table, whose visual geom is a solid block
down to the floor, so no camera sees them, and spaced so that they touch nothing but the floor.
Floor and table are 0.75 m apart, out of the arm's reach (facts A.7: 0.44 m at most).

Objects (built in envs/so101/objects.py) follow envs/libero/objects.py's conventions: one root body per instance, origin at the bottom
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
from envs.libero.objects import GROUP_BOTH, GROUP_COLLISION, ObjectParts
from envs.so101.objects import (  # noqa: F401  (sizes re-exported: tasks and experts read them here)
    BIN_FLOOR_M, BIN_HALF_M, BIN_HEIGHT_M, BIN_WALL_M, BLOCK_HALF_M, BLOCKS, BOWL_COLLISION_HALF_M, BOX,
    BOX_HALF_M, BUILDERS, CONTAINERS, CRACKER_HALF_M, CUP_FLOOR_M, CUP_HALF_M, CUP_HEIGHT_M, CUP_WALL_M, CUPS,
    GRASPABLES, HAND, HAND_PARK_POS, MARK, MARK_HALF_M, MARKER_HALF_M, OBJECTS, PALM_HALF_M, PLANE, add_geom,
    human_hand, material,
)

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
    floor = material(spec, "floor", (0.42, 0.42, 0.44, 1.0))
    wood = material(spec, "table_wood", (0.76, 0.66, 0.52, 1.0))
    world = spec.worldbody
    add_geom(spec, world, "floor", PLANE, (3.0, 3.0, 0.05), (0, 0, 0), group=GROUP_BOTH, material=floor)
    light = world.add_light(name="sun", pos=[0.2, 0.0, 2.5], dir=[0.0, 0.0, -1.0])
    light.type = mujoco.mjtLightType.mjLIGHT_DIRECTIONAL
    light.diffuse = [0.5, 0.5, 0.5]
    light.ambient = [0.2, 0.2, 0.2]
    light.castshadow = False

    (x0, x1), (y0, y1) = TABLE_X_M, TABLE_Y_M
    cx, cy, hx, hy = (x0 + x1) / 2, (y0 + y1) / 2, (x1 - x0) / 2, (y1 - y0) / 2
    table = world.add_body(name="table", pos=[cx, cy, TABLE_TOP_Z])
    # Drawn as one solid block down to the floor, so the parked objects under it are hidden.
    add_geom(spec, table, "table_visual", BOX, (hx, hy, TABLE_TOP_Z / 2), (0, 0, -TABLE_TOP_Z / 2), material=wood)
    add_geom(spec, table, "table_top", BOX, (hx, hy, TABLE_SLAB_M / 2), (0, 0, -TABLE_SLAB_M / 2),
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
    objects they use onto the table (envs/so101/tasks/). timestep: physics step in s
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
    parts = {name: BUILDERS[name](spec, spec.worldbody, name) for name in OBJECTS}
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

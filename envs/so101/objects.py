"""The HeteroMotion objects of the SO-101 scene (envs/so101/scene.py): sizes, names, builders.

Each builder adds one object instance under `parent` of an MjSpec and returns its
`envs.libero.objects.ObjectParts`, following that module's conventions: one root body per
instance, origin at the bottom centre, box-only collision geoms (mujoco-mjx 3.17 has no
box-cylinder collision) and contype = conaffinity = 0 on every geom (the scene adds explicit
contact pairs). `human_hand` adds the human-hand proxy: a gravity-compensated palm on three slide
joints driven by stiff position actuators. `BUILDERS` maps every free-jointed object to its builder.
"""

from __future__ import annotations

import math
from typing import Sequence

import mujoco
import numpy as np

from envs.libero.objects import GROUP_BOTH, GROUP_COLLISION, GROUP_VISUAL, REGION_SITE_GROUP, ObjectParts

BOX = mujoco.mjtGeom.mjGEOM_BOX
CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER
PLANE = mujoco.mjtGeom.mjGEOM_PLANE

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


# ------------------------------------------------------------------------------------- helpers


def material(spec: mujoco.MjSpec, name: str, rgba: Sequence[float]) -> str:
    if spec.material(name) is None:
        spec.add_material(name=name, rgba=list(rgba))
    return name


def add_geom(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, gtype, size: Sequence[float],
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
        walls.append(add_geom(spec, body, f"{name}_wall_{side}", BOX, half,
                           (sx * (hx - wall / 2), sy * (hy - wall / 2), z0 + hz), group=GROUP_BOTH, material=material))
    return tuple(walls)


def _yaw_quat(yaw: float) -> list[float]:
    return [math.cos(yaw / 2), 0.0, 0.0, math.sin(yaw / 2)]


# ------------------------------------------------------------------------------------- builders


def block(spec, parent, name: str, colour: str) -> ObjectParts:
    """2.5 cm wooden cube of one colour; its one box is drawn and collides."""
    mat = material(spec, f"block_{colour}", BLOCK_COLOURS[colour])
    h = BLOCK_HALF_M
    body = _body(parent, name, BLOCK_MASS_KG, (h, h, h), h)
    base = add_geom(spec, body, f"{name}_base", BOX, (h, h, h), (0, 0, h), group=GROUP_BOTH, material=mat)
    return ObjectParts(name, base, (), True, math.sqrt(2) * h, 2 * h)


def cup(spec, parent, name: str, colour: str) -> ObjectParts:
    """Square cup, 7 cm across and 5 cm tall: a floor slab and four walls (all drawn)."""
    mat = material(spec, f"cup_{colour}", tuple(0.8 * c for c in BLOCK_COLOURS[colour][:3]) + (1.0,))
    h = CUP_HALF_M
    body = _body(parent, name, 0.06, (h, h, CUP_HEIGHT_M / 2), 0.35 * CUP_HEIGHT_M)
    base = add_geom(spec, body, f"{name}_base", BOX, (h, h, CUP_FLOOR_M / 2), (0, 0, CUP_FLOOR_M / 2),
                 group=GROUP_BOTH, material=mat)
    walls = _box_walls(spec, body, name, (h, h), CUP_HEIGHT_M, CUP_WALL_M, CUP_FLOOR_M, mat)
    return ObjectParts(name, base, (), True, math.sqrt(2) * h, CUP_HEIGHT_M, support_geoms=walls)


def storage_bin(spec, parent, name: str) -> ObjectParts:
    """Open plastic bin, 16 x 12 cm, 4.5 cm tall (long side along its x)."""
    mat = material(spec, "bin_grey", (0.55, 0.57, 0.6, 1.0))
    hx, hy = BIN_HALF_M
    body = _body(parent, name, 0.4, (hx, hy, BIN_HEIGHT_M / 2), 0.3 * BIN_HEIGHT_M)
    base = add_geom(spec, body, f"{name}_base", BOX, (hx, hy, BIN_FLOOR_M / 2), (0, 0, BIN_FLOOR_M / 2),
                 group=GROUP_BOTH, material=mat)
    walls = _box_walls(spec, body, name, (hx, hy), BIN_HEIGHT_M, BIN_WALL_M, BIN_FLOOR_M, mat)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), BIN_HEIGHT_M, support_geoms=walls)


def cardboard_box(spec, parent, name: str) -> ObjectParts:
    """Closed cardboard box, 7 x 7 x 6 cm, 0.25 kg (a pushed block stops against it)."""
    mat = material(spec, "box_cardboard", (0.7, 0.52, 0.32, 1.0))
    tape = material(spec, "box_tape", (0.85, 0.78, 0.6, 1.0))
    hx, hy, hz = BOX_HALF_M
    body = _body(parent, name, 0.25, BOX_HALF_M, hz)
    base = add_geom(spec, body, f"{name}_base", BOX, BOX_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=mat)
    add_geom(spec, body, f"{name}_tape", BOX, (hx + 0.0005, 0.008, 0.0005), (0, 0, 2 * hz), material=tape)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def bowl(spec, parent, name: str) -> ObjectParts:
    """White bowl, 9 cm across, 4.5 cm tall; collision: one box (it is a reference, not a container)."""
    mat = material(spec, "bowl_white", (0.93, 0.93, 0.9, 1.0))
    inside = material(spec, "bowl_inside", (0.78, 0.78, 0.75, 1.0))
    bx, by, bz = BOWL_COLLISION_HALF_M
    body = _body(parent, name, 0.15, BOWL_COLLISION_HALF_M, 0.4 * BOWL_HEIGHT_M)
    base = add_geom(spec, body, f"{name}_base", BOX, BOWL_COLLISION_HALF_M, (0, 0, bz), group=GROUP_COLLISION,
                 material=mat)
    add_geom(spec, body, f"{name}_visual", CYLINDER, (BOWL_RADIUS_M, BOWL_HEIGHT_M / 2), (0, 0, BOWL_HEIGHT_M / 2),
          material=mat)
    add_geom(spec, body, f"{name}_inside", CYLINDER, (BOWL_RADIUS_M - 0.006, 0.0005), (0, 0, BOWL_HEIGHT_M),
          material=inside)
    return ObjectParts(name, base, (), True, math.hypot(bx, by), BOWL_HEIGHT_M)


def marker(spec, parent, name: str) -> ObjectParts:
    """Black whiteboard marker lying along its x, 10 cm long, 1.6 cm thick; collision: one box."""
    mat = material(spec, "marker_black", (0.08, 0.08, 0.09, 1.0))
    cap = material(spec, "marker_cap", (0.5, 0.1, 0.55, 1.0))
    hx, hy, hz = MARKER_HALF_M
    body = _body(parent, name, 0.012, MARKER_HALF_M, hz)
    base = add_geom(spec, body, f"{name}_base", BOX, MARKER_HALF_M, (0, 0, hz), group=GROUP_COLLISION, material=mat)
    along_x = [math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0]
    add_geom(spec, body, f"{name}_visual", CYLINDER, (hy, hx - 0.012), (-0.012, 0, hz), along_x, material=mat)
    add_geom(spec, body, f"{name}_cap", CYLINDER, (hy + 0.0005, 0.012), (hx - 0.012, 0, hz), along_x, material=cap)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def cracker(spec, parent, name: str) -> ObjectParts:
    """Rectangular rice cracker, 5.5 x 3 cm and 1.4 cm thick, 12 g (fragile in the task's wording only)."""
    mat = material(spec, "cracker_tan", (0.86, 0.68, 0.38, 1.0))
    hx, hy, hz = CRACKER_HALF_M
    body = _body(parent, name, 0.012, CRACKER_HALF_M, hz)
    base = add_geom(spec, body, f"{name}_base", BOX, CRACKER_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=mat)
    return ObjectParts(name, base, (), True, math.hypot(hx, hy), 2 * hz)


def target_mark(spec, parent, name: str) -> ObjectParts:
    """Orange tape square, 8 x 8 cm; gravity-compensated, no collision; region site `<name>_region`."""
    mat = material(spec, "mark_orange", (0.98, 0.5, 0.1, 1.0))
    hx, hy = MARK_HALF_M
    body = _body(parent, name, 0.01, (hx, hy, MARK_THICKNESS_M / 2), MARK_THICKNESS_M / 2)
    body.gravcomp = 1.0
    patch = add_geom(spec, body, f"{name}_patch", BOX, (hx, hy, MARK_THICKNESS_M / 2), (0, 0, MARK_THICKNESS_M / 2),
                  material=mat)
    site = body.add_site(name=f"{name}_region", pos=[0, 0, 0.01], size=[hx, hy, 0.01])
    site.type = BOX
    site.group = REGION_SITE_GROUP
    return ObjectParts(name, patch, (), True, math.hypot(hx, hy), MARK_THICKNESS_M, sites=(site.name,))


def human_hand(spec: mujoco.MjSpec) -> str:
    """The hand proxy: palm up, fingers toward -x (the robot), forearm toward +x; three slide joints."""
    skin = material(spec, "hand_skin", (0.87, 0.67, 0.55, 1.0))
    sleeve = material(spec, "hand_sleeve", (0.25, 0.35, 0.55, 1.0))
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
    add_geom(spec, body, "hand_palm", BOX, PALM_HALF_M, (0, 0, 0), group=GROUP_BOTH, material=skin)
    for k, y in enumerate((-0.03, -0.01, 0.01, 0.03)):  # fingers, slightly curled up at the tips
        add_geom(spec, body, f"hand_finger{k}", BOX, (0.03, 0.008, 0.007), (-px - 0.028, y, 0.004), material=skin)
    add_geom(spec, body, "hand_thumb", BOX, (0.022, 0.008, 0.007), (-0.01, py + 0.012, 0.006),
          _yaw_quat(-0.6), material=skin)
    add_geom(spec, body, "hand_forearm", BOX, (0.14, 0.03, 0.025), (px + 0.14, 0, -0.008), material=sleeve)
    for name, axis in zip(("hand_x", "hand_y", "hand_z"), range(3)):
        act = spec.add_actuator(name=name, target=name, trntype=mujoco.mjtTrn.mjTRN_JOINT)
        act.set_to_position(kp=HAND_KP, kv=HAND_KV)
    return HAND


BUILDERS = {
    **{f"block_{c}": (lambda c: lambda s, p, n: block(s, p, n, c))(c) for c in BLOCK_COLOURS},
    "cup_red": lambda s, p, n: cup(s, p, n, "red"),
    "cup_blue": lambda s, p, n: cup(s, p, n, "blue"),
    "bin": storage_bin, "box": cardboard_box, "bowl": bowl, "marker": marker, "cracker": cracker,
    "target_mark": target_mark,
}

"""LIBERO objects and fixtures built from primitives with mujoco.MjSpec, one builder per type.

Conventions every builder follows:

* One body per instance, named after the instance (`akita_black_bowl_1`). Its origin is the
  object's **bottom centre** and its +z is the object's up: LIBERO's `On(a, b)` compares body
  origins (z_b <= z_a and xy distance < 3 cm), so with this convention a bowl resting on a plate
  has its origin on the plate's top, 1.6 cm above the plate's origin. Movable objects get a
  free joint (named `<instance>_joint`); fixtures get none and are static.
* Collision geoms are boxes only: mujoco-mjx 3.17 has no box-cylinder or plane-plane collision
  function, and box-box / plane-box are the cheap, well-tested ones. The `base` geom is the
  support surface (what rests on the table, what other objects rest on); `grasp` geoms are
  further collision geoms the fingers can pinch (the bowl's walls). Visual geoms may be any
  primitive. No geom collides by default (contype = conaffinity = 0): the scene adds explicit
  contact pairs between the named geoms.
* Geom groups: 1 = rendered and collidable, 2 = rendered only, 3 = collision only (not rendered).
* Masses are plausible real-world values; the inertia is that of the object's solid bounding box,
  set explicitly so that visual-only geoms carry no mass.

The registry `OBJECTS` maps a type name (an instance name without its `_N` suffix) to its builder.
New LIBERO objects are added by writing one builder and registering it.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Callable, Sequence

import mujoco

from arvla_jax.errors import ArvlaError, lookup

GROUP_BOTH, GROUP_VISUAL, GROUP_COLLISION = 1, 2, 3


@dataclasses.dataclass(frozen=True)
class ObjectParts:
    """What one builder added to the spec (names, so they survive attach and compile)."""

    body: str                       # body name = instance name
    base_geom: str                  # box: the support surface (rests on the table, carries objects)
    grasp_geoms: tuple[str, ...]    # further boxes the fingers and hand may touch (e.g. bowl walls)
    movable: bool                   # True: free joint; False: static fixture
    footprint_radius_m: float       # radius of a circle around the footprint, for layout
    height_m: float                 # from the body origin (bottom) to the top

    @property
    def collision_geoms(self) -> tuple[str, ...]:
        return (self.base_geom,) + self.grasp_geoms


ObjectBuilder = Callable[[mujoco.MjSpec, mujoco.MjsBody, str], ObjectParts]


# ------------------------------------------------------------------------------------------------
# helpers


def _material(spec: mujoco.MjSpec, name: str, rgba: Sequence[float]) -> str:
    if spec.material(name) is None:
        spec.add_material(name=name, rgba=list(rgba))
    return name


def _geom(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, gtype: mujoco.mjtGeom,
          size: Sequence[float], pos: Sequence[float] = (0, 0, 0), quat: Sequence[float] = (1, 0, 0, 0),
          group: int = GROUP_VISUAL, material: str | None = None) -> mujoco.MjsGeom:
    size3 = list(size) + [0.0] * (3 - len(size))
    geom = body.add_geom(name=name, type=gtype, size=size3, pos=list(pos), quat=list(quat))
    geom.contype = 0
    geom.conaffinity = 0
    geom.group = group
    geom.density = 0.0
    if material is not None:
        geom.material = material
        geom.rgba = list(spec.material(material).rgba)
    return geom


def _yaw_quat(yaw_rad: float) -> list[float]:
    return [math.cos(yaw_rad / 2), 0.0, 0.0, math.sin(yaw_rad / 2)]


def _new_body(parent: mujoco.MjsBody, name: str, mass_kg: float, half_extents: Sequence[float],
              com_z_m: float, movable: bool) -> mujoco.MjsBody:
    """A body with the explicit inertia of a solid box `half_extents`, CoM at (0, 0, com_z_m)."""
    body = parent.add_body(name=name)
    hx, hy, hz = half_extents
    body.explicitinertial = True
    body.mass = mass_kg
    body.ipos = [0.0, 0.0, com_z_m]
    body.inertia = [mass_kg / 3 * (hy**2 + hz**2), mass_kg / 3 * (hx**2 + hz**2), mass_kg / 3 * (hx**2 + hy**2)]
    if movable:
        body.add_freejoint(name=f"{name}_joint")
    return body


# ------------------------------------------------------------------------------------------------
# movable objects

BOWL_OUTER_RADIUS_M = 0.065      # across-flats outer radius of the octagonal ring (13 cm bowl)
BOWL_HEIGHT_M = 0.05
BOWL_WALL_THICKNESS_M = 0.008
BOWL_BASE_HALF_M = 0.045         # square foot, 9 cm across
BOWL_BASE_THICKNESS_M = 0.008
BOWL_N_WALLS = 8
BOWL_MASS_KG = 0.2


def bowl_wall_centre_radius_m() -> float:
    """Distance from the bowl axis to the mid-plane of each wall box."""
    return BOWL_OUTER_RADIUS_M - BOWL_WALL_THICKNESS_M / 2


def akita_black_bowl(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Black bowl, 13 cm across, 5 cm tall: a square foot plus 8 vertical wall boxes on an octagon.

    Wall k (geom `<name>_wall<k>`) sits at azimuth k * 45 deg in the body frame, its mid-plane
    `bowl_wall_centre_radius_m()` from the axis, spanning z = [base top, BOWL_HEIGHT_M]. A parallel
    gripper pinches one wall from above with its fingers sliding radially.
    """
    black = _material(spec, "bowl_black", (0.05, 0.05, 0.06, 1.0))
    body = _new_body(parent, name, BOWL_MASS_KG, (BOWL_OUTER_RADIUS_M, BOWL_OUTER_RADIUS_M, BOWL_HEIGHT_M / 2),
                     com_z_m=0.35 * BOWL_HEIGHT_M, movable=True)
    t = BOWL_BASE_THICKNESS_M
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX,
                 (BOWL_BASE_HALF_M, BOWL_BASE_HALF_M, t / 2), (0, 0, t / 2), group=GROUP_COLLISION, material=black)
    _geom(spec, body, f"{name}_base_visual", mujoco.mjtGeom.mjGEOM_CYLINDER,
          (BOWL_OUTER_RADIUS_M - BOWL_WALL_THICKNESS_M / 2, t / 2), (0, 0, t / 2), material=black)
    r = bowl_wall_centre_radius_m()
    half_side = BOWL_OUTER_RADIUS_M * math.tan(math.pi / BOWL_N_WALLS)   # walls meet at the outer corners
    wall_z0 = t / 2
    half_h = (BOWL_HEIGHT_M - wall_z0) / 2
    walls = []
    for k in range(BOWL_N_WALLS):
        phi = 2 * math.pi * k / BOWL_N_WALLS
        wall = _geom(spec, body, f"{name}_wall{k}", mujoco.mjtGeom.mjGEOM_BOX,
                     (BOWL_WALL_THICKNESS_M / 2, half_side, half_h),
                     (r * math.cos(phi), r * math.sin(phi), wall_z0 + half_h), _yaw_quat(phi),
                     group=GROUP_BOTH, material=black)
        walls.append(wall.name)
    return ObjectParts(name, base.name, tuple(walls), True,
                       BOWL_OUTER_RADIUS_M / math.cos(math.pi / BOWL_N_WALLS), BOWL_HEIGHT_M)


PLATE_RADIUS_M = 0.10
PLATE_HEIGHT_M = 0.016


def plate(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """White plate, 20 cm across, 1.6 cm tall; collision is a 15 cm square slab under the flat centre."""
    white = _material(spec, "plate_white", (0.94, 0.94, 0.92, 1.0))
    well = _material(spec, "plate_well", (0.85, 0.85, 0.83, 1.0))
    h = PLATE_HEIGHT_M
    body = _new_body(parent, name, 0.3, (PLATE_RADIUS_M, PLATE_RADIUS_M, h / 2), com_z_m=h / 2, movable=True)
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, (0.075, 0.075, h / 2), (0, 0, h / 2),
                 group=GROUP_COLLISION, material=white)
    _geom(spec, body, f"{name}_visual", mujoco.mjtGeom.mjGEOM_CYLINDER, (PLATE_RADIUS_M, h / 2), (0, 0, h / 2),
          material=white)
    _geom(spec, body, f"{name}_well", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.07, 0.0005), (0, 0, h), material=well)
    return ObjectParts(name, base.name, (), True, PLATE_RADIUS_M, h)


RAMEKIN_RADIUS_M = 0.045
RAMEKIN_HEIGHT_M = 0.045


def glazed_rim_porcelain_ramekin(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Porcelain ramekin, 9 cm across, 4.5 cm tall, with a darker glazed rim; collision: one box."""
    porcelain = _material(spec, "ramekin_porcelain", (0.93, 0.9, 0.82, 1.0))
    glaze = _material(spec, "ramekin_glaze", (0.55, 0.35, 0.2, 1.0))
    inside = _material(spec, "ramekin_inside", (0.8, 0.77, 0.7, 1.0))
    r, h = RAMEKIN_RADIUS_M, RAMEKIN_HEIGHT_M
    body = _new_body(parent, name, 0.15, (r, r, h / 2), com_z_m=0.4 * h, movable=True)
    # a square of half-side 0.036 puts its corners 5 mm beyond the round body: a fair compromise
    # between under- and over-reporting the support area.
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, (0.036, 0.036, h / 2), (0, 0, h / 2),
                 group=GROUP_COLLISION, material=porcelain)
    _geom(spec, body, f"{name}_visual", mujoco.mjtGeom.mjGEOM_CYLINDER, (r, h / 2 - 0.003), (0, 0, h / 2 - 0.003),
          material=porcelain)
    _geom(spec, body, f"{name}_rim", mujoco.mjtGeom.mjGEOM_CYLINDER, (r + 0.002, 0.003), (0, 0, h - 0.003),
          material=glaze)
    _geom(spec, body, f"{name}_inside", mujoco.mjtGeom.mjGEOM_CYLINDER, (r - 0.006, 0.0005), (0, 0, h),
          material=inside)
    return ObjectParts(name, base.name, (), True, r, h)


COOKIES_HALF_M = (0.09, 0.05, 0.025)


def cookies(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Box of cookies lying flat, 18 x 10 x 5 cm (long side along body x)."""
    box = _material(spec, "cookies_box", (0.85, 0.45, 0.12, 1.0))
    label = _material(spec, "cookies_label", (0.95, 0.88, 0.6, 1.0))
    hx, hy, hz = COOKIES_HALF_M
    body = _new_body(parent, name, 0.12, COOKIES_HALF_M, com_z_m=hz, movable=True)
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, COOKIES_HALF_M, (0, 0, hz),
                 group=GROUP_BOTH, material=box)
    _geom(spec, body, f"{name}_label", mujoco.mjtGeom.mjGEOM_BOX, (0.6 * hx, 0.7 * hy, 0.0005), (0, 0, 2 * hz),
          material=label)
    return ObjectParts(name, base.name, (), True, math.hypot(hx, hy), 2 * hz)


# ------------------------------------------------------------------------------------------------
# fixtures (static, no joints yet)

CABINET_HALF_M = (0.125, 0.095, 0.15)   # depth (x) x width (y) x height; top = LIBERO's top_side


def wooden_cabinet(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Wooden cabinet with three drawers, 25 cm deep x 19 cm wide x 30 cm tall; fronts on the +x face.

    The drawers are visual only for now (no joints). Site `<name>_top_side` marks the top for
    LIBERO's `On(x, wooden_cabinet_1_top_side)` (half-extents from LIBERO's XML).
    """
    wood = _material(spec, "cabinet_wood", (0.6, 0.42, 0.25, 1.0))
    front = _material(spec, "cabinet_front", (0.5, 0.33, 0.18, 1.0))
    metal = _material(spec, "cabinet_handle", (0.75, 0.75, 0.78, 1.0))
    hx, hy, hz = CABINET_HALF_M
    body = _new_body(parent, name, 5.0, CABINET_HALF_M, com_z_m=hz, movable=False)
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, CABINET_HALF_M, (0, 0, hz),
                 group=GROUP_BOTH, material=wood)
    drawer_half_h = (2 * hz - 0.04) / 6          # three drawers below a 2 cm top and over a 2 cm plinth
    for k, level in enumerate(("bottom", "middle", "top")):
        z = 0.02 + drawer_half_h * (2 * k + 1)
        _geom(spec, body, f"{name}_{level}_front", mujoco.mjtGeom.mjGEOM_BOX,
              (0.006, hy - 0.012, drawer_half_h - 0.005), (hx + 0.006, 0, z), material=front)
        _geom(spec, body, f"{name}_{level}_handle", mujoco.mjtGeom.mjGEOM_BOX,
              (0.008, 0.04, 0.006), (hx + 0.02, 0, z), material=metal)
    site = body.add_site(name=f"{name}_top_side", pos=[0, 0, 2 * hz], size=[0.12534, 0.09438, 0.00147])
    site.type = mujoco.mjtGeom.mjGEOM_BOX
    site.group = 5
    return ObjectParts(name, base.name, (), False, math.hypot(hx, hy) + 0.03, 2 * hz)


STOVE_HALF_M = (0.09, 0.12, 0.012)


def flat_stove(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Flat induction stove, 18 x 24 x 2.4 cm, one 15 cm burner and a knob on the -x (robot) side.

    Site `<name>_cook_region` (LIBERO's half-extents 0.075 x 0.075 x 0.0025) sits on the burner.
    """
    glass = _material(spec, "stove_glass", (0.12, 0.12, 0.13, 1.0))
    burner = _material(spec, "stove_burner", (0.55, 0.1, 0.08, 1.0))
    knob = _material(spec, "stove_knob", (0.8, 0.8, 0.8, 1.0))
    hx, hy, hz = STOVE_HALF_M
    body = _new_body(parent, name, 3.0, STOVE_HALF_M, com_z_m=hz, movable=False)
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, STOVE_HALF_M, (0, 0, hz),
                 group=GROUP_BOTH, material=glass)
    burner_xy = (0.01, 0.02)
    _geom(spec, body, f"{name}_burner", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.075, 0.0008),
          (burner_xy[0], burner_xy[1], 2 * hz), material=burner)
    _geom(spec, body, f"{name}_knob", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.012, 0.006),
          (-hx + 0.02, -hy + 0.02, 2 * hz + 0.006), material=knob)
    site = body.add_site(name=f"{name}_cook_region", pos=[burner_xy[0], burner_xy[1], 2 * hz + 0.0025],
                         size=[0.075, 0.075, 0.0025])
    site.type = mujoco.mjtGeom.mjGEOM_BOX
    site.group = 5
    return ObjectParts(name, base.name, (), False, math.hypot(hx, hy), 2 * hz)


OBJECTS: dict[str, ObjectBuilder] = {
    "akita_black_bowl": akita_black_bowl,
    "plate": plate,
    "glazed_rim_porcelain_ramekin": glazed_rim_porcelain_ramekin,
    "cookies": cookies,
    "wooden_cabinet": wooden_cabinet,
    "flat_stove": flat_stove,
}

_INSTANCE = re.compile(r"^(?P<type>.+)_(?P<index>\d+)$")


def object_type(instance_name: str) -> str:
    """`akita_black_bowl_2` -> `akita_black_bowl`; ArvlaError if there is no `_N` suffix."""
    match = _INSTANCE.match(instance_name)
    if match is None:
        raise ArvlaError(f"object instance name {instance_name!r} must end in _<number>, e.g. 'plate_1'")
    return match["type"]


def add_object(spec: mujoco.MjSpec, parent: mujoco.MjsBody, instance_name: str) -> ObjectParts:
    """Adds instance `instance_name` (e.g. `plate_1`) under `parent`; unknown types raise ArvlaError."""
    builder = lookup(OBJECTS, object_type(instance_name), "object")
    return builder(spec, parent, instance_name)

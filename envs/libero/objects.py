"""LIBERO objects and fixtures built from primitives with mujoco.MjSpec, one builder per type.

Conventions every builder follows:

* One root body per instance, named after the instance (`akita_black_bowl_1`). Its origin is the
  object's **bottom centre** and its +z is the object's up: LIBERO's `On(a, b)` compares body
  origins (z_b <= z_a and xy distance < 3 cm), so with this convention a bowl resting on a plate
  has its origin on the plate's top, 1.6 cm above the plate's origin. Movable objects get a
  free joint (named `<instance>_joint`); a fixture's root body has no joint and is static.
* Articulated fixtures (cabinet drawers, stove knob, microwave door) carry each moving part in a
  child body with one slide or hinge joint named `<instance>_<LIBERO joint name>`
  (`wooden_cabinet_1_top_level`), with LIBERO's axis, range and damping (facts C.5).
* Region sites, the boxes LIBERO's `In` / `On` goals name, are box sites `<instance>_<LIBERO site
  name>` (`basket_1_contain_region`) with LIBERO's half-extents, in group 5 (not drawn), on the
  body that moves with them (a drawer's region on the drawer). Because origins here are at the
  bottom, a region's box is placed with its bottom face on the floor it bounds (`In`) or its top
  face on the surface it marks (`On`): an object resting there has its origin at the edge that
  LIBERO's tests tolerate (1 cm below the box for `In`, 5 mm below the top face for `On`).
* Collision geoms are boxes only: mujoco-mjx 3.17 has no box-cylinder or plane-plane collision
  function, and box-box / plane-box are the cheap, well-tested ones. The `base` geom is the
  support surface (what rests on the table, what other objects rest on); `grasp` geoms are
  further collision geoms the fingers can pinch (the bowl's walls); `handle` geoms are boxes on a
  fixture's moving parts that the fingers push or pull (drawer handles and fronts, the knob, the
  door); `support` geoms are further boxes that other objects rest on or against (drawer floors,
  basket and microwave walls). Visual geoms may be any primitive. No geom collides by default
  (contype = conaffinity = 0): the scene adds explicit contact pairs between the named geoms.
* Geom groups: 1 = rendered and collidable, 2 = rendered only, 3 = collision only (not rendered).
* Masses are plausible real-world values; the inertia is that of the object's solid bounding box,
  set explicitly so that visual-only geoms carry no mass.

The registry `OBJECTS` maps a type name (an instance name without its `_N` suffix) to its builder.
New LIBERO objects are added by writing one builder and registering it. Table and floor regions
without a parent object (LIBERO's `TargetZone`) are added with `add_region_site`.
"""

from __future__ import annotations

import dataclasses
import math
import re
from typing import Callable, Sequence

import mujoco

from envs.errors import ArvlaError, lookup

GROUP_BOTH, GROUP_VISUAL, GROUP_COLLISION = 1, 2, 3
REGION_SITE_GROUP = 5                 # not drawn by MuJoCo's default site groups

BOX = mujoco.mjtGeom.mjGEOM_BOX
CYLINDER = mujoco.mjtGeom.mjGEOM_CYLINDER


@dataclasses.dataclass(frozen=True)
class ObjectParts:
    """What one builder added to the spec (names, so they survive attach and compile)."""

    body: str                       # root body name = instance name
    base_geom: str                  # box: the support surface (rests on the table, carries objects)
    grasp_geoms: tuple[str, ...]    # further boxes the fingers and hand may touch (e.g. bowl walls)
    movable: bool                   # True: free joint; False: static fixture
    footprint_radius_m: float       # radius of a circle around the footprint, for layout
    height_m: float                 # from the body origin (bottom) to the top
    joints: tuple[str, ...] = ()          # slide/hinge joints of moving parts (drawers, knob, door)
    sites: tuple[str, ...] = ()           # region sites that goals name (box sites, LIBERO sizes)
    handle_geoms: tuple[str, ...] = ()    # fixture boxes the fingers push or pull
    support_geoms: tuple[str, ...] = ()   # boxes other objects rest on or against, beyond the base

    @property
    def collision_geoms(self) -> tuple[str, ...]:
        """Every collision geom, each once (a drawer front is both a handle and a support)."""
        names = (self.base_geom,) + self.grasp_geoms + self.handle_geoms + self.support_geoms
        return tuple(dict.fromkeys(names))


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


def _x_quat(angle_rad: float) -> list[float]:
    return [math.cos(angle_rad / 2), math.sin(angle_rad / 2), 0.0, 0.0]


def _set_box_inertia(body: mujoco.MjsBody, mass_kg: float, half_extents: Sequence[float],
                     com_m: Sequence[float]) -> None:
    hx, hy, hz = half_extents
    body.explicitinertial = True
    body.mass = mass_kg
    body.ipos = list(com_m)
    body.inertia = [mass_kg / 3 * (hy**2 + hz**2), mass_kg / 3 * (hx**2 + hz**2), mass_kg / 3 * (hx**2 + hy**2)]


def _new_body(parent: mujoco.MjsBody, name: str, mass_kg: float, half_extents: Sequence[float],
              com_z_m: float, movable: bool, com_xy_m: Sequence[float] = (0.0, 0.0)) -> mujoco.MjsBody:
    """A body with the explicit inertia of a solid box `half_extents`, CoM at (com_xy_m, com_z_m)."""
    body = parent.add_body(name=name)
    _set_box_inertia(body, mass_kg, half_extents, (com_xy_m[0], com_xy_m[1], com_z_m))
    if movable:
        body.add_freejoint(name=f"{name}_joint")
    return body


def _part_body(parent: mujoco.MjsBody, name: str, pos: Sequence[float], mass_kg: float,
               half_extents: Sequence[float], com_m: Sequence[float]) -> mujoco.MjsBody:
    """A moving part of a fixture (drawer, knob, door): a child body, box inertia about `com_m`."""
    body = parent.add_body(name=name, pos=list(pos))
    _set_box_inertia(body, mass_kg, half_extents, com_m)
    return body


def _joint(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, jtype: mujoco.mjtJoint, axis: Sequence[float],
           range_: Sequence[float], damping: float, armature: float = 0.0) -> str:
    """A limited slide or hinge joint; `range_` in m or rad whatever the spec's angle unit."""
    if jtype == mujoco.mjtJoint.mjJNT_HINGE and spec.compiler.degree:
        range_ = [math.degrees(v) for v in range_]
    body.add_joint(name=name, type=jtype, axis=list(axis), range=list(range_), damping=damping,
                   armature=armature, limited=mujoco.mjtLimited.mjLIMITED_TRUE)
    return name


def _region(body: mujoco.MjsBody, name: str, pos: Sequence[float], half_extents: Sequence[float],
            quat: Sequence[float] = (1, 0, 0, 0)) -> str:
    site = body.add_site(name=name, pos=list(pos), size=list(half_extents), quat=list(quat))
    site.type = BOX
    site.group = REGION_SITE_GROUP
    return name


def _ring_walls(spec: mujoco.MjSpec, body: mujoco.MjsBody, name: str, n_walls: int, outer_radius_m: float,
                thickness_m: float, z0_m: float, z1_m: float, material: str,
                group: int = GROUP_BOTH) -> tuple[str, ...]:
    """`n_walls` vertical boxes `<name>_wall<k>` on a regular polygon (wall k at azimuth k * 360/n deg)."""
    r = outer_radius_m - thickness_m / 2
    half_side = outer_radius_m * math.tan(math.pi / n_walls)   # walls meet at the outer corners
    half_h = (z1_m - z0_m) / 2
    walls = []
    for k in range(n_walls):
        phi = 2 * math.pi * k / n_walls
        wall = _geom(spec, body, f"{name}_wall{k}", BOX, (thickness_m / 2, half_side, half_h),
                     (r * math.cos(phi), r * math.sin(phi), z0_m + half_h), _yaw_quat(phi),
                     group=group, material=material)
        walls.append(wall.name)
    return tuple(walls)


TARGET_ZONE_HALF_HEIGHT_M = 0.007     # LIBERO TargetZone half-height (facts C.4)


def add_region_site(spec: mujoco.MjSpec, name: str, bounds_xy_m: Sequence[float], surface_z_m: float,
                    half_height_m: float = TARGET_ZONE_HALF_HEIGHT_M) -> str:
    """A table or floor region (LIBERO's `TargetZone`, e.g. `main_table_stove_front_region`).

    A box site on the world body over the world-frame rectangle `bounds_xy_m` = (x_min, y_min,
    x_max, y_max), its top face on the surface at `surface_z_m`. LIBERO puts the zone 2 cm above
    the table body's centre, i.e. its top face 2 mm above a 5 cm table's surface, for objects
    whose origin is near their centre; flush with the surface it gives a bottom-origin object
    resting there Delta z = size_z, inside `On`'s window with the same 5 mm below. The site has no
    parent object, so `On(a, region)` needs no contact.
    """
    x_min, y_min, x_max, y_max = bounds_xy_m
    if not (x_max > x_min and y_max > y_min):
        raise ArvlaError(f"region {name!r}: bounds must be (x_min, y_min, x_max, y_max) with min < max, "
                         f"got {tuple(bounds_xy_m)}")
    centre = ((x_min + x_max) / 2, (y_min + y_max) / 2, surface_z_m - half_height_m)
    return _region(spec.worldbody, name, centre, ((x_max - x_min) / 2, (y_max - y_min) / 2, half_height_m))


# ------------------------------------------------------------------------------------------------
# movable objects

# LIBERO's akita black bowl (tasks/libero_object_sizes.json): 10.7 cm across, 5.1 cm tall, its
# foot about 7 cm across
BOWL_OUTER_RADIUS_M = 0.0535     # across-flats outer radius of the octagonal ring (10.7 cm bowl)
BOWL_HEIGHT_M = 0.05
BOWL_WALL_THICKNESS_M = 0.008
BOWL_BASE_HALF_M = 0.036         # square foot, 7.2 cm across
BOWL_BASE_THICKNESS_M = 0.008
BOWL_N_WALLS = 8
BOWL_MASS_KG = 0.2


def bowl_wall_centre_radius_m() -> float:
    """Distance from the bowl axis to the mid-plane of each wall box."""
    return BOWL_OUTER_RADIUS_M - BOWL_WALL_THICKNESS_M / 2


def akita_black_bowl(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Black bowl, 10.7 cm across, 5 cm tall: a square foot plus 8 vertical wall boxes on an octagon.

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


PLATE_RADIUS_M = 0.069           # LIBERO's plate: 13.8 cm across, 1.9 cm tall (its collision boxes)
PLATE_HEIGHT_M = 0.016
PLATE_SLAB_HALF_M = 0.048        # the collision slab's corners stay inside the rim


def plate(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """White plate, 13.8 cm across, 1.6 cm tall; collision is a 9.6 cm square slab under the flat centre."""
    white = _material(spec, "plate_white", (0.94, 0.94, 0.92, 1.0))
    well = _material(spec, "plate_well", (0.85, 0.85, 0.83, 1.0))
    h = PLATE_HEIGHT_M
    body = _new_body(parent, name, 0.3, (PLATE_RADIUS_M, PLATE_RADIUS_M, h / 2), com_z_m=h / 2, movable=True)
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, (PLATE_SLAB_HALF_M, PLATE_SLAB_HALF_M, h / 2),
                 (0, 0, h / 2),
                 group=GROUP_COLLISION, material=white)
    _geom(spec, body, f"{name}_visual", mujoco.mjtGeom.mjGEOM_CYLINDER, (PLATE_RADIUS_M, h / 2), (0, 0, h / 2),
          material=white)
    _geom(spec, body, f"{name}_well", mujoco.mjtGeom.mjGEOM_CYLINDER, (0.7 * PLATE_RADIUS_M, 0.0005), (0, 0, h),
          material=well)
    return ObjectParts(name, base.name, (), True, PLATE_RADIUS_M, h)


RAMEKIN_RADIUS_M = 0.0425       # LIBERO's ramekin: 8.9 cm across its glazed rim, 4.2 cm tall
RAMEKIN_HEIGHT_M = 0.042


def glazed_rim_porcelain_ramekin(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Porcelain ramekin, 8.9 cm across the rim, 4.2 cm tall, with a darker glazed rim; collision: one box."""
    porcelain = _material(spec, "ramekin_porcelain", (0.93, 0.9, 0.82, 1.0))
    glaze = _material(spec, "ramekin_glaze", (0.55, 0.35, 0.2, 1.0))
    inside = _material(spec, "ramekin_inside", (0.8, 0.77, 0.7, 1.0))
    r, h = RAMEKIN_RADIUS_M, RAMEKIN_HEIGHT_M
    body = _new_body(parent, name, 0.15, (r, r, h / 2), com_z_m=0.4 * h, movable=True)
    # a square of half-side 0.034 puts its corners 6 mm beyond the round body: a fair compromise
    # between under- and over-reporting the support area.
    base = _geom(spec, body, f"{name}_base", mujoco.mjtGeom.mjGEOM_BOX, (0.034, 0.034, h / 2), (0, 0, h / 2),
                 group=GROUP_COLLISION, material=porcelain)
    _geom(spec, body, f"{name}_visual", mujoco.mjtGeom.mjGEOM_CYLINDER, (r, h / 2 - 0.003), (0, 0, h / 2 - 0.003),
          material=porcelain)
    _geom(spec, body, f"{name}_rim", mujoco.mjtGeom.mjGEOM_CYLINDER, (r + 0.002, 0.003), (0, 0, h - 0.003),
          material=glaze)
    _geom(spec, body, f"{name}_inside", mujoco.mjtGeom.mjGEOM_CYLINDER, (r - 0.006, 0.0005), (0, 0, h),
          material=inside)
    return ObjectParts(name, base.name, (), True, r, h)


COOKIES_HALF_M = (0.031, 0.0413, 0.0094)   # LIBERO's cookie box: 6.2 x 8.3 x 1.9 cm, long side along y


def cookies(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Box of cookies lying flat, 6.2 x 8.3 x 1.9 cm (long side along body y, as LIBERO's)."""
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
# grocery items (LIBERO-Object and LIVING_ROOM scenes: HOPE objects), one box each for collision


@dataclasses.dataclass(frozen=True)
class GroceryStyle:
    """Shape and colours of one grocery item; sizes are those of the real product (HOPE set), or
    LIBERO's where its scanned item differs by a centimetre or more (tasks/libero_object_sizes.json)."""

    shape: str                                # "can", "bottle", "box" (lying flat) or "carton"
    half_m: tuple[float, float, float]        # collision box half-extents; height = 2 * half_m[2]
    mass_kg: float
    body_rgba: tuple[float, float, float, float]
    label_rgba: tuple[float, float, float, float]
    top_rgba: tuple[float, float, float, float]   # lids, cap or carton top


GROCERIES: dict[str, GroceryStyle] = {
    "alphabet_soup": GroceryStyle("can", (0.028, 0.028, 0.042), 0.35,
                                  (0.93, 0.9, 0.82, 1), (0.78, 0.1, 0.1, 1), (0.75, 0.75, 0.78, 1)),
    "tomato_sauce": GroceryStyle("can", (0.030, 0.030, 0.037), 0.25,
                                 (0.55, 0.05, 0.06, 1), (0.2, 0.5, 0.15, 1), (0.7, 0.7, 0.72, 1)),
    "bbq_sauce": GroceryStyle("bottle", (0.0235, 0.0146, 0.0535), 0.3,       # LIBERO's: 4.7 x 2.9 x 10.7 cm
                              (0.22, 0.1, 0.05, 1), (0.92, 0.5, 0.1, 1), (0.08, 0.08, 0.08, 1)),
    "ketchup": GroceryStyle("bottle", (0.0315, 0.021, 0.074), 0.4,
                            (0.85, 0.1, 0.05, 1), (0.95, 0.95, 0.9, 1), (0.95, 0.95, 0.95, 1)),
    "salad_dressing": GroceryStyle("bottle", (0.0305, 0.0205, 0.073), 0.4,
                                   (0.55, 0.65, 0.2, 1), (0.92, 0.86, 0.6, 1), (0.15, 0.4, 0.15, 1)),
    "butter": GroceryStyle("box", (0.0381, 0.0198, 0.0087), 0.1,             # LIBERO's: 7.6 x 4.0 x 1.7 cm
                           (0.96, 0.83, 0.3, 1), (0.85, 0.15, 0.1, 1), (0.96, 0.83, 0.3, 1)),
    "cream_cheese": GroceryStyle("box", (0.0406, 0.0213, 0.0089), 0.15,      # LIBERO's: 8.1 x 4.3 x 1.8 cm
                                 (0.6, 0.72, 0.88, 1), (0.97, 0.97, 0.97, 1), (0.6, 0.72, 0.88, 1)),
    "chocolate_pudding": GroceryStyle("box", (0.0435, 0.025, 0.0145), 0.1,
                                      (0.42, 0.24, 0.12, 1), (0.95, 0.85, 0.55, 1), (0.42, 0.24, 0.12, 1)),
    "milk": GroceryStyle("carton", (0.033, 0.033, 0.07), 0.3,
                         (0.96, 0.96, 0.96, 1), (0.15, 0.35, 0.8, 1), (0.15, 0.35, 0.8, 1)),
    "orange_juice": GroceryStyle("carton", (0.033, 0.033, 0.07), 0.3,
                                 (1.0, 0.55, 0.1, 1), (0.25, 0.55, 0.15, 1), (0.97, 0.97, 0.97, 1)),
}


def _grocery(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str, type_name: str) -> ObjectParts:
    style = GROCERIES[type_name]
    body_mat = _material(spec, f"{type_name}_body", style.body_rgba)
    label = _material(spec, f"{type_name}_label", style.label_rgba)
    top = _material(spec, f"{type_name}_top", style.top_rgba)
    hx, hy, hz = style.half_m
    h = 2 * hz
    body = _new_body(parent, name, style.mass_kg, style.half_m, com_z_m=hz, movable=True)
    if style.shape == "can":
        # a square of half-side 0.85 r: the box's corners stand 2 mm out of the round can
        r = hx / 0.85
        base = _geom(spec, body, f"{name}_base", BOX, style.half_m, (0, 0, hz), group=GROUP_COLLISION,
                     material=body_mat)
        _geom(spec, body, f"{name}_visual", CYLINDER, (r, hz - 0.002), (0, 0, hz), material=body_mat)
        _geom(spec, body, f"{name}_band", CYLINDER, (r + 0.0005, 0.2 * hz), (0, 0, 1.45 * hz), material=label)
        for end, z in (("bottom", 0.001), ("top", h - 0.001)):
            _geom(spec, body, f"{name}_{end}_lid", CYLINDER, (r - 0.001, 0.001), (0, 0, z), material=top)
    else:
        base = _geom(spec, body, f"{name}_base", BOX, style.half_m, (0, 0, hz), group=GROUP_COLLISION,
                     material=body_mat)
        if style.shape == "bottle":
            shoulder = 0.8 * h
            _geom(spec, body, f"{name}_visual", BOX, (hx, hy, shoulder / 2), (0, 0, shoulder / 2), material=body_mat)
            _geom(spec, body, f"{name}_label", BOX, (hx + 0.0005, hy + 0.0005, 0.15 * h), (0, 0, 0.4 * h),
                  material=label)
            _geom(spec, body, f"{name}_cap", CYLINDER, (0.6 * min(hx, hy), (h - shoulder) / 2),
                  (0, 0, (h + shoulder) / 2), material=top)
        elif style.shape == "carton":
            gable = 0.15 * h
            _geom(spec, body, f"{name}_visual", BOX, (hx, hy, (h - gable) / 2), (0, 0, (h - gable) / 2),
                  material=body_mat)
            _geom(spec, body, f"{name}_label", BOX, (hx + 0.0005, hy + 0.0005, 0.2 * h), (0, 0, 0.4 * h),
                  material=label)
            _geom(spec, body, f"{name}_gable", BOX, (hx, 0.5 * hy, gable / 2), (0, 0, h - gable / 2), material=top)
        else:  # "box", lying flat
            _geom(spec, body, f"{name}_visual", BOX, style.half_m, (0, 0, hz), material=body_mat)
            _geom(spec, body, f"{name}_label", BOX, (0.7 * hx, 0.7 * hy, 0.0005), (0, 0, h), material=label)
    return ObjectParts(name, base.name, (), True, math.hypot(hx, hy), h)


def _grocery_builder(type_name: str) -> ObjectBuilder:
    style = GROCERIES[type_name]

    def build(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
        return _grocery(spec, parent, name, type_name)

    dims = " x ".join(f"{200 * s:.1f}" for s in style.half_m)
    build.__name__ = build.__qualname__ = type_name
    build.__doc__ = f"{type_name.replace('_', ' ').capitalize()}: a {style.shape}, {dims} cm; collision: one box."
    return build


# ------------------------------------------------------------------------------------------------
# containers and kitchenware (movable)

BASKET_HALF_M = (0.074, 0.074, 0.06)          # outer: 14.8 cm square, 12 cm tall
BASKET_WALL_M = 0.007
BASKET_FLOOR_M = 0.006
BASKET_CONTAIN_HALF_M = (0.06108, 0.06108, 0.06949)   # LIBERO basket contain_region
BASKET_CONTAIN_Z_M = 0.07185                          # its centre height (facts C.5)


def basket(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Open-top basket, 14.8 cm square x 12 cm: a floor slab and four wall boxes.

    Site `<name>_contain_region` has LIBERO's half-extents and centre height; its bottom face
    (z = 2.4 mm) lies below the floor's top (6 mm), so an item standing on the floor is inside.
    The walls are grasp geoms (the rim can be pinched) and support geoms (items inside push on them).
    """
    wicker = _material(spec, "basket_wicker", (0.62, 0.45, 0.25, 1.0))
    rim = _material(spec, "basket_rim", (0.5, 0.34, 0.18, 1.0))
    hx, hy, hz = BASKET_HALF_M
    w = BASKET_WALL_M
    body = _new_body(parent, name, 0.4, BASKET_HALF_M, com_z_m=0.4 * hz, movable=True)
    base = _geom(spec, body, f"{name}_base", BOX, (hx, hy, BASKET_FLOOR_M / 2), (0, 0, BASKET_FLOOR_M / 2),
                 group=GROUP_BOTH, material=wicker)
    walls = []
    for side, (sx, sy) in (("px", (1, 0)), ("nx", (-1, 0)), ("py", (0, 1)), ("ny", (0, -1))):
        half = (w / 2, hy, hz) if sx else (hx, w / 2, hz)
        wall = _geom(spec, body, f"{name}_wall_{side}", BOX, half,
                     (sx * (hx - w / 2), sy * (hy - w / 2), hz), group=GROUP_BOTH, material=wicker)
        walls.append(wall.name)
        rim_half = (w / 2 + 0.002, hy + 0.002, 0.004) if sx else (hx + 0.002, w / 2 + 0.002, 0.004)
        _geom(spec, body, f"{name}_rim_{side}", BOX, rim_half, (sx * (hx - w / 2), sy * (hy - w / 2), 2 * hz - 0.004),
              material=rim)
    region = _region(body, f"{name}_contain_region", (0, 0, BASKET_CONTAIN_Z_M), BASKET_CONTAIN_HALF_M)
    return ObjectParts(name, base.name, tuple(walls), True, math.hypot(hx, hy), 2 * hz,
                       sites=(region,), support_geoms=tuple(walls))


@dataclasses.dataclass(frozen=True)
class MugStyle:
    outer_radius_m: float
    height_m: float
    mass_kg: float
    body_rgba: tuple[float, float, float, float]
    inside_rgba: tuple[float, float, float, float]
    handle_rgba: tuple[float, float, float, float]


MUG_WALL_THICKNESS_M = 0.005
MUG_BASE_THICKNESS_M = 0.006
MUG_N_WALLS = 8
MUGS: dict[str, MugStyle] = {
    "porcelain_mug": MugStyle(0.040, 0.090, 0.30, (0.95, 0.95, 0.93, 1), (0.9, 0.9, 0.88, 1), (0.95, 0.95, 0.93, 1)),
    "red_coffee_mug": MugStyle(0.042, 0.085, 0.30, (0.75, 0.1, 0.1, 1), (0.92, 0.9, 0.86, 1), (0.75, 0.1, 0.1, 1)),
    "white_yellow_mug": MugStyle(0.040, 0.090, 0.30, (0.96, 0.96, 0.94, 1), (0.98, 0.82, 0.2, 1),
                                 (0.98, 0.82, 0.2, 1)),
}


def mug_wall_centre_radius_m(type_name: str) -> float:
    """Distance from a mug's axis to the mid-plane of each wall box."""
    return MUGS[type_name].outer_radius_m - MUG_WALL_THICKNESS_M / 2


def _mug(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str, type_name: str) -> ObjectParts:
    style = MUGS[type_name]
    body_mat = _material(spec, f"{type_name}_body", style.body_rgba)
    inside = _material(spec, f"{type_name}_inside", style.inside_rgba)
    handle_mat = _material(spec, f"{type_name}_handle", style.handle_rgba)
    r, h, t = style.outer_radius_m, style.height_m, MUG_BASE_THICKNESS_M
    handle_x = r + 0.014
    body = _new_body(parent, name, style.mass_kg, (r + 0.01, r, h / 2), com_z_m=0.4 * h, movable=True,
                     com_xy_m=(0.004, 0.0))
    base = _geom(spec, body, f"{name}_base", BOX, (0.7 * r, 0.7 * r, t / 2), (0, 0, t / 2),
                 group=GROUP_COLLISION, material=body_mat)
    _geom(spec, body, f"{name}_base_visual", CYLINDER, (r - MUG_WALL_THICKNESS_M / 2, t / 2), (0, 0, t / 2),
          material=inside)
    walls = _ring_walls(spec, body, name, MUG_N_WALLS, r, MUG_WALL_THICKNESS_M, t / 2, h, body_mat)
    # handle: one vertical collision bar on +x, joined to the wall by two visual struts
    handle = _geom(spec, body, f"{name}_handle", BOX, (0.005, 0.006, 0.022), (handle_x, 0, 0.5 * h),
                   group=GROUP_BOTH, material=handle_mat)
    for k, z in enumerate((0.5 * h - 0.022, 0.5 * h + 0.022)):
        _geom(spec, body, f"{name}_handle_strut{k}", BOX, (0.008, 0.006, 0.004), (r + 0.006, 0, z),
              material=handle_mat)
    return ObjectParts(name, base.name, walls + (handle.name,), True, handle_x + 0.005, h)


def _mug_builder(type_name: str, colour_words: str) -> ObjectBuilder:
    style = MUGS[type_name]

    def build(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
        return _mug(spec, parent, name, type_name)

    build.__name__ = build.__qualname__ = type_name
    build.__doc__ = (f"{colour_words} mug, {200 * style.outer_radius_m:.1f} cm across, {100 * style.height_m:.1f} cm "
                     f"tall: like the bowl, a square foot and {MUG_N_WALLS} wall boxes, plus a handle bar on +x.")
    return build


MOKA_POT_HALF_M = (0.032, 0.032, 0.065)     # collision body: 6.4 cm square, 13 cm tall


def moka_pot(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Aluminium moka pot, 13 cm tall, boiler 8 cm across, handle on +x and spout on -x.

    Collision: one box for the pot body (base, 6.4 cm wide, inside the 8 cm gripper opening) and a
    box for the handle.
    """
    alu = _material(spec, "moka_pot_aluminium", (0.72, 0.73, 0.75, 1.0))
    black = _material(spec, "moka_pot_handle", (0.08, 0.08, 0.08, 1.0))
    hx, hy, hz = MOKA_POT_HALF_M
    body = _new_body(parent, name, 0.45, (0.05, 0.04, hz), com_z_m=0.05, movable=True)
    base = _geom(spec, body, f"{name}_base", BOX, MOKA_POT_HALF_M, (0, 0, hz), group=GROUP_COLLISION, material=alu)
    _geom(spec, body, f"{name}_boiler", CYLINDER, (0.04, 0.03), (0, 0, 0.03), material=alu)
    _geom(spec, body, f"{name}_waist", CYLINDER, (0.028, 0.008), (0, 0, 0.068), material=alu)
    _geom(spec, body, f"{name}_jug", CYLINDER, (0.036, 0.027), (0, 0, 0.103), material=alu)
    _geom(spec, body, f"{name}_lid", CYLINDER, (0.034, 0.002), (0, 0, 0.13), material=alu)
    _geom(spec, body, f"{name}_lid_knob", mujoco.mjtGeom.mjGEOM_SPHERE, (0.007,), (0, 0, 0.134), material=black)
    _geom(spec, body, f"{name}_spout", BOX, (0.01, 0.008, 0.01), (-0.04, 0, 0.122), material=alu)
    handle = _geom(spec, body, f"{name}_handle", BOX, (0.02, 0.007, 0.025), (0.056, 0, 0.1),
                   group=GROUP_BOTH, material=black)
    return ObjectParts(name, base.name, (handle.name,), True, 0.076, 2 * hz + 0.01)


FRYPAN_RADIUS_M = 0.10        # 8-inch pan: 20 cm across the rim
FRYPAN_DEPTH_M = 0.04
FRYPAN_WALL_M = 0.004
FRYPAN_HANDLE_HALF_M = (0.085, 0.011, 0.006)


def chefmate_8_frypan(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """8-inch frying pan: 20 cm across, 4 cm deep, a 17 cm handle along +x.

    Collision: a 14 cm square bottom slab (base), 8 wall boxes and the handle box (grasp).
    """
    black = _material(spec, "frypan_black", (0.1, 0.1, 0.11, 1.0))
    steel = _material(spec, "frypan_steel", (0.6, 0.6, 0.62, 1.0))
    r, d = FRYPAN_RADIUS_M, FRYPAN_DEPTH_M
    hhx, hhy, hhz = FRYPAN_HANDLE_HALF_M
    handle_x = r + hhx - 0.005
    body = _new_body(parent, name, 0.9, ((2 * r + 2 * hhx) / 2, r, d / 2), com_z_m=0.012, movable=True,
                     com_xy_m=(0.035, 0.0))
    base = _geom(spec, body, f"{name}_base", BOX, (0.07, 0.07, 0.003), (0, 0, 0.003), group=GROUP_COLLISION,
                 material=black)
    _geom(spec, body, f"{name}_bottom", CYLINDER, (r - FRYPAN_WALL_M, 0.003), (0, 0, 0.003), material=black)
    walls = _ring_walls(spec, body, name, 8, r, FRYPAN_WALL_M, 0.003, d, black)
    handle = _geom(spec, body, f"{name}_handle", BOX, FRYPAN_HANDLE_HALF_M, (handle_x, 0, 0.028),
                   group=GROUP_BOTH, material=steel)
    return ObjectParts(name, base.name, walls + (handle.name,), True, handle_x + hhx, d)


WINE_BOTTLE_RADIUS_M = 0.0212                     # LIBERO's bottle: 4.3 x 4.3 cm across (visual)
WINE_BOTTLE_BODY_HALF_M = (0.018, 0.018, 0.0545)  # collision box of the body (base), z 0 .. 10.9 cm
WINE_BOTTLE_NECK_HALF_M = (0.009, 0.009, 0.0245)  # collision box of the neck (grasp), z 10.9 .. 15.8 cm
WINE_BOTTLE_HEIGHT_M = 0.158                      # LIBERO's: 15.7 cm (collision), 15.9 cm (visual)


def wine_bottle(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Red-wine bottle of LIBERO's size, 4.3 cm across, 15.8 cm tall; collision: a body box and a
    neck box."""
    glass = _material(spec, "wine_bottle_glass", (0.08, 0.22, 0.1, 1.0))
    label = _material(spec, "wine_bottle_label", (0.93, 0.88, 0.75, 1.0))
    foil = _material(spec, "wine_bottle_foil", (0.5, 0.05, 0.1, 1.0))
    r = WINE_BOTTLE_RADIUS_M
    bz = WINE_BOTTLE_BODY_HALF_M[2]
    nz = WINE_BOTTLE_NECK_HALF_M[2]
    body = _new_body(parent, name, 0.3, (r, r, WINE_BOTTLE_HEIGHT_M / 2), com_z_m=0.05, movable=True)
    base = _geom(spec, body, f"{name}_base", BOX, WINE_BOTTLE_BODY_HALF_M, (0, 0, bz), group=GROUP_COLLISION,
                 material=glass)
    neck = _geom(spec, body, f"{name}_neck", BOX, WINE_BOTTLE_NECK_HALF_M, (0, 0, 2 * bz + nz),
                 group=GROUP_COLLISION, material=glass)
    _geom(spec, body, f"{name}_visual", CYLINDER, (r, 0.049), (0, 0, 0.049), material=glass)
    _geom(spec, body, f"{name}_shoulder", mujoco.mjtGeom.mjGEOM_ELLIPSOID, (r, r, 0.019), (0, 0, 0.098),
          material=glass)
    _geom(spec, body, f"{name}_neck_visual", CYLINDER, (0.0095, nz), (0, 0, 2 * bz + nz), material=glass)
    _geom(spec, body, f"{name}_label", CYLINDER, (r + 0.0005, 0.019), (0, 0, 0.044), material=label)
    _geom(spec, body, f"{name}_foil", CYLINDER, (0.0102, 0.008), (0, 0, WINE_BOTTLE_HEIGHT_M - 0.008), material=foil)
    return ObjectParts(name, base.name, (neck.name,), True, r, WINE_BOTTLE_HEIGHT_M)


BLACK_BOOK_HALF_M = (0.0143, 0.055, 0.067)    # LIBERO's collision box: 2.9 x 11 x 13.4 cm, standing


def black_book(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Black book standing upright (as in LIBERO), 2.9 cm thick, 11 cm wide, 13.4 cm tall; one box."""
    cover = _material(spec, "black_book_cover", (0.06, 0.06, 0.07, 1.0))
    pages = _material(spec, "black_book_pages", (0.92, 0.9, 0.84, 1.0))
    hx, hy, hz = BLACK_BOOK_HALF_M
    body = _new_body(parent, name, 0.35, BLACK_BOOK_HALF_M, com_z_m=hz, movable=True)
    base = _geom(spec, body, f"{name}_base", BOX, BLACK_BOOK_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=cover)
    # the page block shows on the +y edge (the spine is on -y)
    _geom(spec, body, f"{name}_pages", BOX, (hx - 0.002, 0.0005, hz - 0.003), (0, hy, hz), material=pages)
    return ObjectParts(name, base.name, (), True, math.hypot(hx, hy), 2 * hz)


# ------------------------------------------------------------------------------------------------
# fixtures: cabinets with drawers, stove with a knob, microwave with a door, wine rack, desk caddy

CABINET_HALF_M = (0.125, 0.095, 0.1115)     # width (x), depth (y), half height; LIBERO's cabinet: 22.3 cm
CABINET_TOP_SLAB_M = 0.01
CABINET_SIDE_M = 0.01
CABINET_TOP_SIDE_HALF_M = (0.12534, 0.09438, 0.00147)   # LIBERO top_side
DRAWER_LEVELS = ("bottom", "middle", "top")
DRAWER_REGION_Z_M = (0.04701, 0.11690, 0.18563)   # LIBERO's region centres above the cabinet bottom
DRAWER_REGION_HALF_M = (0.02993, 0.07561, 0.10224)  # LIBERO's site size, before its 90 deg turn about y
DRAWER_REGION_QUAT = (math.sqrt(0.5), 0.0, math.sqrt(0.5), 0.0)  # 90 deg about y: size x is the height
DRAWER_AXIS = (0.0, 1.0, 0.0)                     # LIBERO: slide along the cabinet's y; negative = out
DRAWER_RANGE_M = (-0.16, 0.01)
DRAWER_DAMPING = 50.0                              # N s/m
DRAWER_MASS_KG = 1.0
DRAWER_WALL_M = 0.008
DRAWER_FRONT_M = 0.01
DRAWER_FLOOR_M = 0.006
HANDLE_STANDOFF_M = 0.028      # handle bar centre in front of the drawer face: a 2.2 cm gap for a finger
HANDLE_HALF_M = (0.045, 0.006, 0.006)


@dataclasses.dataclass(frozen=True)
class CabinetStyle:
    carcass_rgba: tuple[float, float, float, float]
    front_rgba: tuple[float, float, float, float]
    inside_rgba: tuple[float, float, float, float]
    handle_rgba: tuple[float, float, float, float]


CABINETS: dict[str, CabinetStyle] = {
    "wooden_cabinet": CabinetStyle((0.42, 0.27, 0.15, 1), (0.5, 0.33, 0.18, 1), (0.6, 0.42, 0.25, 1),
                                   (0.75, 0.75, 0.78, 1)),
    "white_cabinet": CabinetStyle((0.93, 0.93, 0.91, 1), (0.97, 0.97, 0.95, 1), (0.85, 0.85, 0.83, 1),
                                  (0.3, 0.3, 0.32, 1)),
}


def _drawer_z(level_index: int) -> tuple[float, float, float, float]:
    """(floor top, wall top, front bottom, front top) of drawer `level_index` (0 = bottom), m."""
    half_h = DRAWER_REGION_HALF_M[0]
    floors = [z - half_h + 0.002 for z in DRAWER_REGION_Z_M]   # 2 mm above each region's bottom face
    floor = floors[level_index]
    wall_top = DRAWER_REGION_Z_M[level_index] + half_h - 0.008
    front_bottom = floor - DRAWER_FLOOR_M
    if level_index + 1 < len(floors):
        front_top = floors[level_index + 1] - DRAWER_FLOOR_M - 0.002
    else:
        front_top = 2 * CABINET_HALF_M[2] - CABINET_TOP_SLAB_M - 0.001
    return floor, wall_top, front_bottom, front_top


def _drawer_cabinet(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str, type_name: str) -> ObjectParts:
    style = CABINETS[type_name]
    carcass = _material(spec, f"{type_name}_carcass", style.carcass_rgba)
    front = _material(spec, f"{type_name}_front", style.front_rgba)
    inside = _material(spec, f"{type_name}_inside", style.inside_rgba)
    metal = _material(spec, f"{type_name}_handle", style.handle_rgba)
    hx, hy, hz = CABINET_HALF_M
    top_z = 2 * hz
    body = _new_body(parent, name, 6.0, CABINET_HALF_M, com_z_m=hz, movable=False)
    t, s = CABINET_TOP_SLAB_M, CABINET_SIDE_M
    base = _geom(spec, body, f"{name}_base", BOX, (hx, hy, t / 2), (0, 0, top_z - t / 2), group=GROUP_BOTH,
                 material=carcass)
    inner_half_h = (top_z - t) / 2
    for side, sx in (("left", -1), ("right", 1)):
        _geom(spec, body, f"{name}_{side}_side", BOX, (s / 2, hy, inner_half_h), (sx * (hx - s / 2), 0, inner_half_h),
              material=carcass)
    _geom(spec, body, f"{name}_back", BOX, (hx - s, s / 2, inner_half_h), (0, hy - s / 2, inner_half_h),
          material=carcass)
    _geom(spec, body, f"{name}_plinth", BOX, (hx - s, hy, 0.006), (0, 0, 0.006), material=carcass)

    in_hx, in_hy = DRAWER_REGION_HALF_M[2], DRAWER_REGION_HALF_M[1]   # drawer interior, half width / depth
    in_y0 = -hy + DRAWER_FRONT_M                                        # inner face of the drawer front
    y_c = in_y0 + in_hy
    w = DRAWER_WALL_M
    face_hx = hx - s - 0.003
    joints, sites, handles, supports = [], [], [], []
    for k, level in enumerate(DRAWER_LEVELS):
        floor_z, wall_top, front_z0, front_z1 = _drawer_z(k)
        face_z = (front_z0 + front_z1) / 2
        drawer = _part_body(body, f"{name}_{level}_drawer", (0, 0, 0), DRAWER_MASS_KG,
                            (face_hx, in_hy + w, (front_z1 - front_z0) / 2), (0, y_c, face_z))
        joints.append(_joint(spec, drawer, f"{name}_{level}_level", mujoco.mjtJoint.mjJNT_SLIDE, DRAWER_AXIS,
                             DRAWER_RANGE_M, DRAWER_DAMPING))
        floor_half_y = in_hy + w / 2
        floor = _geom(spec, drawer, f"{name}_{level}_floor", BOX, (in_hx + w, floor_half_y, DRAWER_FLOOR_M / 2),
                      (0, in_y0 + floor_half_y, floor_z - DRAWER_FLOOR_M / 2), group=GROUP_BOTH, material=inside)
        wall_half_h = (wall_top - floor_z) / 2
        back = _geom(spec, drawer, f"{name}_{level}_back", BOX, (in_hx + w, w / 2, wall_half_h),
                     (0, in_y0 + 2 * in_hy + w / 2, floor_z + wall_half_h), group=GROUP_BOTH, material=inside)
        for side, sx in (("left", -1), ("right", 1)):
            _geom(spec, drawer, f"{name}_{level}_{side}_wall", BOX, (w / 2, in_hy, wall_half_h),
                  (sx * (in_hx + w / 2), y_c, floor_z + wall_half_h), material=inside)
        face_half = (face_hx, DRAWER_FRONT_M / 2, (front_z1 - front_z0) / 2)
        face = _geom(spec, drawer, f"{name}_{level}_front", BOX, face_half, (0, -hy + DRAWER_FRONT_M / 2, face_z),
                     group=GROUP_BOTH, material=front)
        handle = _geom(spec, drawer, f"{name}_{level}_handle", BOX, HANDLE_HALF_M,
                       (0, -hy - HANDLE_STANDOFF_M, face_z), group=GROUP_BOTH, material=metal)
        standoff_half_y = (HANDLE_STANDOFF_M - HANDLE_HALF_M[1]) / 2
        for j, sx in enumerate((-1, 1)):
            _geom(spec, drawer, f"{name}_{level}_handle_post{j}", BOX, (0.005, standoff_half_y, 0.005),
                  (sx * 0.035, -hy - standoff_half_y, face_z), material=metal)
        sites.append(_region(drawer, f"{name}_{level}_region", (0, y_c, DRAWER_REGION_Z_M[k]),
                             DRAWER_REGION_HALF_M, DRAWER_REGION_QUAT))
        handles += [handle.name, face.name]
        supports += [floor.name, back.name, face.name]
    sites.append(_region(body, f"{name}_top_side", (0, 0, top_z - CABINET_TOP_SIDE_HALF_M[2]),
                         CABINET_TOP_SIDE_HALF_M))
    reach_y = hy + HANDLE_STANDOFF_M + HANDLE_HALF_M[1]
    return ObjectParts(name, base.name, (), False, math.hypot(hx, reach_y), top_z, joints=tuple(joints),
                       sites=tuple(sites), handle_geoms=tuple(handles), support_geoms=tuple(supports))


def wooden_cabinet(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Wooden cabinet, 25 cm wide (x) x 19 cm deep (y) x 22.3 cm tall, three drawers opening along -y.

    As LIBERO's: drawer joints `<name>_{top,middle,bottom}_level` slide along the cabinet's y,
    range -0.16 .. 0.01 m (negative = out), damping 50. Each drawer carries its region site
    `<name>_<level>_region` (LIBERO's half-extents turned 90 deg about y, bottom face 2 mm under the
    drawer floor), a floor, back wall and front (support geoms) and a handle bar 2.8 cm in front of
    the face (handle geom, with the face). Site `<name>_top_side` marks the top slab (the base).
    """
    return _drawer_cabinet(spec, parent, name, "wooden_cabinet")


def white_cabinet(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """White cabinet: the wooden cabinet's geometry, joints and sites in white with dark handles."""
    return _drawer_cabinet(spec, parent, name, "white_cabinet")


STOVE_HALF_M = (0.09, 0.12, 0.012)
STOVE_BURNER_XY_M = (0.01, 0.02)
STOVE_KNOB_XY_M = (-0.065, -0.095)
STOVE_KNOB_RANGE_RAD = (-0.005, 2.1)     # LIBERO `button`: on at >= 0.5 rad
STOVE_KNOB_DAMPING = 1.0                 # N m s/rad
STOVE_KNOB_ARMATURE = 1e-3               # keeps the light knob's contact dynamics well conditioned
STOVE_COOK_REGION_HALF_M = (0.075, 0.075, 0.0025)
STOVE_KNOB_BAR_HALF_M = (0.018, 0.005, 0.008)


def flat_stove(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Flat induction stove, 18 x 24 x 2.4 cm, one 15 cm burner and a knob on the -x (robot) side.

    The knob turns on hinge `<name>_button` about z (LIBERO's range -0.005 .. 2.1 rad, damping 1);
    its grip bar is the handle geom the fingers pinch and twist. Site `<name>_cook_region`
    (LIBERO's half-extents 0.075 x 0.075 x 0.0025) lies on the burner, its top face flush with
    the glass.
    """
    glass = _material(spec, "stove_glass", (0.12, 0.12, 0.13, 1.0))
    burner = _material(spec, "stove_burner", (0.55, 0.1, 0.08, 1.0))
    knob = _material(spec, "stove_knob", (0.8, 0.8, 0.8, 1.0))
    mark = _material(spec, "stove_knob_mark", (0.9, 0.2, 0.1, 1.0))
    hx, hy, hz = STOVE_HALF_M
    body = _new_body(parent, name, 3.0, STOVE_HALF_M, com_z_m=hz, movable=False)
    base = _geom(spec, body, f"{name}_base", BOX, STOVE_HALF_M, (0, 0, hz), group=GROUP_BOTH, material=glass)
    bx, by = STOVE_BURNER_XY_M
    _geom(spec, body, f"{name}_burner", CYLINDER, (0.075, 0.0008), (bx, by, 2 * hz), material=burner)
    knob_body = _part_body(body, f"{name}_knob", (STOVE_KNOB_XY_M[0], STOVE_KNOB_XY_M[1], 2 * hz), 0.03,
                           (0.018, 0.016, 0.008), (0, 0, 0.008))
    joint = _joint(spec, knob_body, f"{name}_button", mujoco.mjtJoint.mjJNT_HINGE, (0, 0, 1), STOVE_KNOB_RANGE_RAD,
                   STOVE_KNOB_DAMPING, STOVE_KNOB_ARMATURE)
    _geom(spec, knob_body, f"{name}_knob_disc", CYLINDER, (0.016, 0.003), (0, 0, 0.003), material=knob)
    bar = _geom(spec, knob_body, f"{name}_knob_bar", BOX, STOVE_KNOB_BAR_HALF_M, (0, 0, STOVE_KNOB_BAR_HALF_M[2]),
                group=GROUP_BOTH, material=knob)
    _geom(spec, knob_body, f"{name}_knob_mark", BOX, (0.004, 0.0052, 0.0005),
          (0.012, 0, 2 * STOVE_KNOB_BAR_HALF_M[2]), material=mark)
    region = _region(body, f"{name}_cook_region", (bx, by, 2 * hz - STOVE_COOK_REGION_HALF_M[2]),
                     STOVE_COOK_REGION_HALF_M)
    knob_top = 2 * hz + 2 * STOVE_KNOB_BAR_HALF_M[2] + 0.0005
    return ObjectParts(name, base.name, (), False, math.hypot(hx, hy), knob_top, joints=(joint,), sites=(region,),
                       handle_geoms=(bar.name,))


MICROWAVE_HINGE_M = (-0.1725, -0.088, 0.096)   # LIBERO: door hinge at the front-left edge
MICROWAVE_DOOR_RANGE_RAD = (-2.094, 0.0)       # negative = open (the door swings out to -y)
MICROWAVE_DOOR_DAMPING = 0.5
MICROWAVE_HEATING_HALF_M = (0.12, 0.0835, 0.08)
MICROWAVE_FLOOR_TOP_M = 0.024
MICROWAVE_TOP_M = 0.187


def microwave(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Microwave oven, 34.5 x 22 x 18.7 cm, door on the -y face hinged on its -x edge.

    Boxes at LIBERO's positions: the cavity floor (base), top, left wall, back and the control
    block on +x (support geoms); the door (hinge `<name>_microjoint` about z, LIBERO's range
    -2.094 .. 0 rad and damping 0.5) with a vertical handle bar (door and bar: handle geoms; the
    door is also a support). Site `<name>_heating_region` (LIBERO's half-extents) has its bottom
    face on the cavity floor; `<name>_top_side` marks the top.
    """
    shell = _material(spec, "microwave_shell", (0.85, 0.85, 0.86, 1.0))
    cavity = _material(spec, "microwave_cavity", (0.65, 0.65, 0.66, 1.0))
    door_mat = _material(spec, "microwave_door", (0.18, 0.18, 0.2, 1.0))
    window = _material(spec, "microwave_window", (0.05, 0.05, 0.06, 1.0))
    metal = _material(spec, "microwave_metal", (0.8, 0.8, 0.82, 1.0))
    body = _new_body(parent, name, 8.0, (0.1725, 0.11, MICROWAVE_TOP_M / 2), com_z_m=MICROWAVE_TOP_M / 2,
                     movable=False)
    base = _geom(spec, body, f"{name}_floor", BOX, (0.1035, 0.084, 0.012), (-0.04, -0.004, 0.012),
                 group=GROUP_BOTH, material=cavity)
    supports = [
        _geom(spec, body, f"{name}_top", BOX, (0.1035, 0.0845, 0.0095), (-0.04, -0.0035, 0.1775),
              group=GROUP_BOTH, material=shell).name,
        _geom(spec, body, f"{name}_left", BOX, (0.0145, 0.09955, 0.0935), (-0.158, 0.0115, 0.0935),
              group=GROUP_BOTH, material=shell).name,
        _geom(spec, body, f"{name}_controls", BOX, (0.0545, 0.09955, 0.0935), (0.118, 0.0115, 0.0935),
              group=GROUP_BOTH, material=shell).name,
        _geom(spec, body, f"{name}_back", BOX, (0.1035, 0.015, 0.0935), (-0.0405, 0.0955, 0.0935),
              group=GROUP_BOTH, material=cavity).name,
    ]
    _geom(spec, body, f"{name}_panel", BOX, (0.035, 0.0005, 0.06), (0.118, -0.0885, 0.11), material=window)
    hinge_x, hinge_y, _ = MICROWAVE_HINGE_M
    door = _part_body(body, f"{name}_door", MICROWAVE_HINGE_M, 0.5, (0.1295, 0.012, 0.0925), (0.1295, -0.013, 0))
    joint = _joint(spec, door, f"{name}_microjoint", mujoco.mjtJoint.mjJNT_HINGE, (0, 0, 1), MICROWAVE_DOOR_RANGE_RAD,
                   MICROWAVE_DOOR_DAMPING)
    panel = _geom(spec, door, f"{name}_door_panel", BOX, (0.1295, 0.012, 0.0925), (0.1295, -0.013, 0),
                  group=GROUP_BOTH, material=door_mat)
    _geom(spec, door, f"{name}_door_window", BOX, (0.09, 0.0005, 0.06), (0.11, -0.0255, 0), material=window)
    bar = _geom(spec, door, f"{name}_door_handle", BOX, (0.006, 0.006, 0.065), (0.2375, -0.054, 0),
                group=GROUP_BOTH, material=metal)
    for j, z in enumerate((-0.055, 0.055)):
        _geom(spec, door, f"{name}_door_handle_post{j}", BOX, (0.005, 0.0115, 0.005), (0.2375, -0.0365, z),
              material=metal)
    heating = _region(body, f"{name}_heating_region",
                      (0, 0.01, MICROWAVE_FLOOR_TOP_M + MICROWAVE_HEATING_HALF_M[2]), MICROWAVE_HEATING_HALF_M)
    top_side = _region(body, f"{name}_top_side", (0, 0.01, MICROWAVE_TOP_M - 0.005), (0.12, 0.0835, 0.005))
    reach_y = -(hinge_y - 0.054 - 0.006)
    return ObjectParts(name, base.name, (), False, math.hypot(-hinge_x, reach_y), MICROWAVE_TOP_M,
                       joints=(joint,), sites=(heating, top_side), handle_geoms=(panel.name, bar.name),
                       support_geoms=tuple(supports) + (panel.name,))


WINE_RACK_TOP_REGION_HALF_M = (0.10087, 0.022, 0.00251)     # LIBERO wine_rack top_region
WINE_RACK_TOP_REGION_QUAT = (0.8549119, -0.5187733, 0.0, 0.0)  # LIBERO's: -62.5 deg about x
WINE_RACK_YAW = math.pi        # LIBERO's yaw of the rack wherever it stands (LIBERO-Goal, LIBERO-10 KITCHEN_SCENE4)
WINE_RACK_BOTTLE_REST_M = (0.0, -0.06, 0.085)  # rack frame: where a cradled bottle's base centre (its origin) rests


def wine_rack_axes() -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """(across, along): the WORLD directions that LIBERO's `On(x, top_region)` tests for a rack
    standing at WINE_RACK_YAW.

    LIBERO computes Delta = R_site (p - p_site) (R, not R^T), so its window is the site box
    turned by R^T: thin (+-2.2 cm) along R's second row and 10 cm long along R's third row.
    For a rack at yaw psi, R = R_z(psi) R_x(-62.5 deg); at psi = pi the rows are those of
    R_x(-62.5 deg) up to sign, so the window is the one of an unturned site: its long direction
    rises 27.5 deg toward world -y. The cradle (`wine_rack`) is built in the rack's frame so that
    at WINE_RACK_YAW it is inclined along that direction and a bottle lying in it has its base
    centre in the window; at another yaw the window would leave the cradle.
    """
    qw, qx = WINE_RACK_TOP_REGION_QUAT[0], WINE_RACK_TOP_REGION_QUAT[1]
    tilt = 2 * math.atan2(qx, qw)
    return (0.0, math.cos(tilt), -math.sin(tilt)), (0.0, math.sin(tilt), math.cos(tilt))


def _rack_frame(v: Sequence[float]) -> list[float]:
    """World direction `v` in the frame of a rack standing at WINE_RACK_YAW."""
    c, s = math.cos(WINE_RACK_YAW), math.sin(WINE_RACK_YAW)
    return [c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2]]


def wine_rack(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Single-bottle wine rack, for LIBERO's yaw pi: the bottle lies in an inclined cradle, neck up
    toward +y of the rack's frame (world -y once turned by WINE_RACK_YAW).

    The cradle plank (base) rises 27.5 deg; a stopper plate (support geom) at its low end holds
    the bottle's base at WINE_RACK_BOTTLE_REST_M. Site `<name>_top_region` has LIBERO's
    half-extents and quaternion and is placed so that a cradled bottle sits 3 cm into the 10 cm
    window of LIBERO's test (see `wine_rack_axes`).
    """
    wood = _material(spec, "wine_rack_wood", (0.45, 0.25, 0.13, 1.0))
    plank_mat = _material(spec, "wine_rack_plank", (0.78, 0.62, 0.42, 1.0))
    across, along = (_rack_frame(v) for v in wine_rack_axes())
    rest = WINE_RACK_BOTTLE_REST_M
    r_b = WINE_BOTTLE_BODY_HALF_M[0]                   # a cradled bottle's axis is r_b above the plank

    def at(point, d_along, d_across):
        return [point[i] + d_along * along[i] + d_across * across[i] for i in range(3)]

    plank_tilt = math.atan2(-along[2], -along[1])      # local y = -along, local z = +-across (boxes are symmetric)
    quat = _x_quat(plank_tilt)
    length = 0.22
    body = _new_body(parent, name, 1.5, (0.07, 0.14, 0.08), com_z_m=0.06, movable=False, com_xy_m=(0.0, 0.04))
    plank_surface = at(rest, 0.0, -r_b)
    base = _geom(spec, body, f"{name}_cradle", BOX, (0.045, length / 2, 0.005), at(plank_surface, length / 2, -0.005),
                 quat, group=GROUP_BOTH, material=plank_mat)
    stopper = _geom(spec, body, f"{name}_stopper", BOX, (0.045, 0.005, r_b + 0.005), at(rest, -0.005, 0.005),
                    quat, group=GROUP_BOTH, material=wood)
    _geom(spec, body, f"{name}_foot", BOX, (0.07, 0.14, 0.005), (0, 0.05, 0.005), material=wood)
    low = at(plank_surface, 0.0, -0.01)
    high = at(plank_surface, length, -0.01)
    for k, top in enumerate((low, high)):
        half_h = (top[2] - 0.01) / 2
        _geom(spec, body, f"{name}_post{k}", BOX, (0.04, 0.006, half_h), (0, top[1], 0.01 + half_h), material=wood)
    region = _region(body, f"{name}_top_region", at(rest, -0.03, 0.0), WINE_RACK_TOP_REGION_HALF_M,
                     WINE_RACK_TOP_REGION_QUAT)
    return ObjectParts(name, base.name, (), False, math.hypot(0.07, 0.19), high[2] + 0.005, sites=(region,),
                       support_geoms=(stopper.name,))


CADDY_FLOOR_TOP_M = 0.012
CADDY_BACK_REGION_HALF_M = (0.02775, 0.06216, 0.06046)   # LIBERO desk_caddy back_contain_region
CADDY_SIDE_REGION_HALF_M = (0.06196, 0.06216, 0.06046)   # LIBERO left/right_contain_region
CADDY_FRONT_REGION_HALF_M = (0.02775, 0.06216, 0.03595)  # LIBERO front_contain_region, turned into place
CADDY_WALL_M = 0.008


def desk_caddy(spec: mujoco.MjSpec, parent: mujoco.MjsBody, name: str) -> ObjectParts:
    """Desk caddy, 13.5 x 40.5 cm: a centre section split into back (tall) and front compartments,
    and a compartment at each end (y).

    Compartments match LIBERO's region sites `<name>_{back,front,left,right}_contain_region`
    (half-extents from LIBERO), each with its bottom face on the floor; the back one takes a book
    standing upright (5.55 cm x 12.4 cm). Floor slab: base; walls and dividers: support geoms.
    """
    plastic = _material(spec, "desk_caddy_plastic", (0.35, 0.45, 0.55, 1.0))
    w = CADDY_WALL_M
    in_x = 2 * CADDY_BACK_REGION_HALF_M[0]            # 5.55 cm: back and front compartment depth
    in_y = CADDY_BACK_REGION_HALF_M[1]                # half length of the centre section
    hx = w / 2 + in_x + w                             # divider half + compartment + outer wall
    y_divider = in_y + w / 2
    y_end = in_y + w + 2 * CADDY_SIDE_REGION_HALF_M[1] + w / 2
    hy = y_end + w / 2
    floor_t = CADDY_FLOOR_TOP_M
    body = _new_body(parent, name, 0.8, (hx, hy, 0.075), com_z_m=0.05, movable=False)
    base = _geom(spec, body, f"{name}_floor", BOX, (hx, hy, floor_t / 2), (0, 0, floor_t / 2), group=GROUP_BOTH,
                 material=plastic)

    def wall(part, half_xy, xy, top_z):
        half_h = (top_z - floor_t) / 2
        return _geom(spec, body, f"{name}_{part}", BOX, (half_xy[0], half_xy[1], half_h),
                     (xy[0], xy[1], floor_t + half_h), group=GROUP_BOTH, material=plastic).name

    x_outer = hx - w / 2
    supports = (
        wall("back_wall", (w / 2, hy), (x_outer, 0), 0.15),
        wall("front_wall", (w / 2, hy), (-x_outer, 0), 0.07),
        wall("divider", (w / 2, y_divider - w / 2), (0, 0), 0.10),
        wall("left_divider", (hx - w, w / 2), (0, y_divider), 0.11),
        wall("right_divider", (hx - w, w / 2), (0, -y_divider), 0.11),
        wall("left_end", (hx - w, w / 2), (0, y_end), 0.11),
        wall("right_end", (hx - w, w / 2), (0, -y_end), 0.11),
    )
    x_back = w / 2 + in_x / 2
    y_side = y_divider + w / 2 + CADDY_SIDE_REGION_HALF_M[1]
    sites = (
        _region(body, f"{name}_back_contain_region", (x_back, 0, floor_t + CADDY_BACK_REGION_HALF_M[2]),
                CADDY_BACK_REGION_HALF_M),
        _region(body, f"{name}_front_contain_region", (-x_back, 0, floor_t + CADDY_FRONT_REGION_HALF_M[2]),
                CADDY_FRONT_REGION_HALF_M),
        _region(body, f"{name}_left_contain_region", (0, y_side, floor_t + CADDY_SIDE_REGION_HALF_M[2]),
                CADDY_SIDE_REGION_HALF_M),
        _region(body, f"{name}_right_contain_region", (0, -y_side, floor_t + CADDY_SIDE_REGION_HALF_M[2]),
                CADDY_SIDE_REGION_HALF_M),
    )
    return ObjectParts(name, base.name, (), False, math.hypot(hx, hy), 0.15, sites=sites, support_geoms=supports)


OBJECTS: dict[str, ObjectBuilder] = {
    "akita_black_bowl": akita_black_bowl,
    "plate": plate,
    "glazed_rim_porcelain_ramekin": glazed_rim_porcelain_ramekin,
    "cookies": cookies,
    **{type_name: _grocery_builder(type_name) for type_name in GROCERIES},
    "basket": basket,
    "porcelain_mug": _mug_builder("porcelain_mug", "White porcelain"),
    "red_coffee_mug": _mug_builder("red_coffee_mug", "Red coffee"),
    "white_yellow_mug": _mug_builder("white_yellow_mug", "White-and-yellow"),
    "moka_pot": moka_pot,
    "chefmate_8_frypan": chefmate_8_frypan,
    "wine_bottle": wine_bottle,
    "black_book": black_book,
    "wooden_cabinet": wooden_cabinet,
    "white_cabinet": white_cabinet,
    "flat_stove": flat_stove,
    "microwave": microwave,
    "wine_rack": wine_rack,
    "desk_caddy": desk_caddy,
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

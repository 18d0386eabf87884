"""LIBERO's goal predicates (facts C.4, C.5) as jit-able functions of a `PhysState`.

Every argument after the state is static (Python ints, floats, tuples): body ids, site ids, qpos
addresses, a site's half-extents, thresholds. `resolve_goal` turns a goal written with LIBERO's
names, e.g. (("in", "alphabet_soup_1", "basket_1_contain_region"), ("close", "microwave_1")), into
that form on the host; `goal_holds` evaluates the conjunction under jit.

The definitions follow LIBERO's code literally, including two of its quirks:
* a site test uses Delta = R_site (p - p_site), with the site's rotation matrix R rather than its
  transpose (`SiteObject.under`), and `In` tests against the box p_site +- |R_site size|
  (`SiteObject.in_box`), so for a rotated site the tested box is not the site's own box;
* `Open` / `Close` of a region site use the joints of the body holding the site only.

Resolved conjunct forms (what `goal_holds` takes; the first element names the function in
PREDICATES):
  ("on", body_a, body_b[, contact_bodies])           On(a, b), b an object
  ("on_site", body_a, site, half_extents, parent_bodies)   On(a, region)
  ("in", body_a, site, half_extents)                  In(a, region)
  ("open" | "close", qpos_adr, bound, below_or_above) Open / Close
  ("turnon" | "turnoff", qpos_adr, bound)             TurnOn / TurnOff
  ("up", body_a), ("in_contact", body_a, body_b), ("true",), ("false",)
"""

from __future__ import annotations

import dataclasses
from typing import Sequence

import jax.numpy as jnp
import mujoco

from envs.errors import ArvlaError
from envs.libero.objects import object_type
from envs.physics import PhysState

ON_XY_TOLERANCE_M = 0.03      # ObjectState.check_ontop: horizontal distance between body origins
UP_HEIGHT_M = 1.0             # Up(a): z_a >= 1.0 m
ON_SITE_BELOW_M = 0.005       # SiteObject.under: size_z - 0.005 < Delta z
ON_SITE_ABOVE_M = 0.10        # ... < size_z + other_height (0.10)
IN_SITE_LOWER_Z_M = 0.01      # SiteObject.in_box: the box's lower z bound is lowered by 1 cm


@dataclasses.dataclass(frozen=True)
class Articulation:
    """LIBERO's joint-state tests for one articulated type (`articulated_objects.py`).

    Open: any joint's qpos < open_bound (open_below) or > open_bound. Close: every joint's qpos >
    close_bound (close_above) or < close_bound. TurnOn: any qpos >= turnon_bound. TurnOff: every
    qpos < turnoff_bound. None: the type has no such state.
    """

    open_bound: float | None = None
    open_below: bool = True
    close_bound: float | None = None
    close_above: bool = True
    turnon_bound: float | None = None
    turnoff_bound: float | None = None


ARTICULATIONS: dict[str, Articulation] = {
    # open range [-0.16, -0.14] -> open if q < -0.14; close range [0, 0.005] -> closed if q > 0
    "wooden_cabinet": Articulation(open_bound=-0.14, close_bound=0.0),
    "white_cabinet": Articulation(open_bound=-0.14, close_bound=0.0),
    # open [-2.094, -1.3] -> q < -1.3; close [-0.005, 0] -> q > -0.005
    "microwave": Articulation(open_bound=-1.3, close_bound=-0.005),
    # turn-on [0.5, 2.1] -> q >= 0.5; turn-off [-0.005, 0] -> q < 0
    "flat_stove": Articulation(turnon_bound=0.5, turnoff_bound=0.0),
    # LIBERO types without a builder here yet (no joints in this project's scenes)
    "short_cabinet": Articulation(open_bound=0.10, open_below=False, close_bound=0.0, close_above=False),
    "short_fridge": Articulation(open_bound=2.0, open_below=False, close_bound=0.0, close_above=False),
}


# ------------------------------------------------------------------------------------------------
# predicates (jit-able; every argument after `phys` is static)


def in_contact(phys: PhysState, body_a: int, body_b: int):
    return phys.body_contact[body_a, body_b]


def in_contact_any(phys: PhysState, body_a: int, bodies: Sequence[int]):
    """Any active contact between body `body_a` and any of `bodies` (False for none)."""
    if not bodies:
        return jnp.bool_(False)
    return jnp.any(phys.body_contact[body_a, jnp.asarray(bodies)])


def on(phys: PhysState, body_a: int, body_b: int, contact_bodies: Sequence[int] = ()):
    """On(a, b) for a movable object or fixture b: a above b, touching, origins within 3 cm in xy.

    `contact_bodies`: further bodies of b (a cabinet's drawers) whose contact with a counts.
    """
    pa, pb = phys.xpos[body_a], phys.xpos[body_b]
    above = pb[2] <= pa[2]
    close = jnp.linalg.norm(pa[:2] - pb[:2]) < ON_XY_TOLERANCE_M
    return above & close & in_contact_any(phys, body_a, (body_b, *contact_bodies))


def on_site(phys: PhysState, body_a: int, site: int, half_extents: Sequence[float],
            parent_bodies: Sequence[int] = ()):
    """On(a, region): a's origin in the region's box test; touching its parent object if it has one.

    Delta = R_site (p_a - p_site) needs size_z - 0.005 < Delta_z < size_z + 0.10 and |Delta_xy| <
    size_xy. `parent_bodies`: the bodies of the object the site belongs to (empty for a table
    region: no contact test).
    """
    size = jnp.asarray(half_extents, jnp.float32)
    delta = phys.site_xmat[site] @ (phys.xpos[body_a] - phys.site_xpos[site])
    in_z = (size[2] - ON_SITE_BELOW_M < delta[2]) & (delta[2] < size[2] + ON_SITE_ABOVE_M)
    in_xy = jnp.all(jnp.abs(delta[:2]) < size[:2])
    result = in_z & in_xy
    if parent_bodies:
        result = result & in_contact_any(phys, body_a, parent_bodies)
    return result


def in_site(phys: PhysState, body_a: int, site: int, half_extents: Sequence[float]):
    """In(a, region): a's origin strictly inside p_site +- |R_site size|, lower z bound 1 cm lower."""
    extent = jnp.abs(phys.site_xmat[site] @ jnp.asarray(half_extents, jnp.float32))
    p, centre = phys.xpos[body_a], phys.site_xpos[site]
    upper = centre + extent
    lower = (centre - extent).at[2].add(-IN_SITE_LOWER_Z_M)
    return jnp.all(p > lower) & jnp.all(p < upper)


def _joint_qpos(phys: PhysState, qpos_adr: Sequence[int]):
    return phys.qpos[jnp.asarray(qpos_adr, jnp.int32)]


def is_open(phys: PhysState, qpos_adr: Sequence[int], bound: float, open_below: bool = True):
    """Open: any of the joints at `qpos_adr` is past `bound` (below it if `open_below`)."""
    if not qpos_adr:
        return jnp.bool_(False)
    q = _joint_qpos(phys, qpos_adr)
    return jnp.any(q < bound) if open_below else jnp.any(q > bound)


def is_close(phys: PhysState, qpos_adr: Sequence[int], bound: float, close_above: bool = True):
    """Close: every joint at `qpos_adr` is past `bound` (above it if `close_above`)."""
    if not qpos_adr:
        return jnp.bool_(True)
    q = _joint_qpos(phys, qpos_adr)
    return jnp.all(q > bound) if close_above else jnp.all(q < bound)


def turn_on(phys: PhysState, qpos_adr: Sequence[int], bound: float):
    """TurnOn: any joint's qpos >= `bound`."""
    if not qpos_adr:
        return jnp.bool_(False)
    return jnp.any(_joint_qpos(phys, qpos_adr) >= bound)


def turn_off(phys: PhysState, qpos_adr: Sequence[int], bound: float):
    """TurnOff: every joint's qpos < `bound`."""
    if not qpos_adr:
        return jnp.bool_(True)
    return jnp.all(_joint_qpos(phys, qpos_adr) < bound)


def up(phys: PhysState, body_a: int):
    return phys.xpos[body_a, 2] >= UP_HEIGHT_M


def true(phys: PhysState):
    return jnp.bool_(True)


def false(phys: PhysState):
    return jnp.bool_(False)


PREDICATES = {
    "on": on, "on_site": on_site, "in": in_site, "up": up, "in_contact": in_contact,
    "open": is_open, "close": is_close, "turnon": turn_on, "turnoff": turn_off, "true": true, "false": false,
}


def goal_holds(phys: PhysState, goal: tuple[tuple, ...]):
    """AND of the conjuncts in `goal`, each `(predicate_name, static_arg, ...)` (see module doc)."""
    result = jnp.bool_(True)
    for name, *args in goal:
        result = result & PREDICATES[name](phys, *args)
    return result


# ------------------------------------------------------------------------------------------------
# host side: LIBERO names -> static ids

# LIBERO's registered predicates (lower-case lookup) and their arity
GOAL_PREDICATES = {"on": 2, "in": 2, "up": 1, "open": 1, "close": 1, "turnon": 1, "turnoff": 1,
                   "true": 0, "false": 0}


_STATE_JOINTS = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


@dataclasses.dataclass(frozen=True)
class _Names:
    """Name tables of a compiled model, for resolving goals."""

    model: mujoco.MjModel
    objects: dict[str, int]            # instance name -> root body id (top-level bodies named <type>_<n>)
    regions: dict[str, int]            # box site name -> site id (on an object or on the world body)

    @classmethod
    def of(cls, m: mujoco.MjModel) -> "_Names":
        objects = {}
        for b in range(1, m.nbody):
            name = m.body(b).name
            if m.body_parentid[b] == 0 and name:
                try:
                    object_type(name)
                except ArvlaError:
                    continue
                objects[name] = b
        regions = {}
        for s in range(m.nsite):
            root = int(m.body_rootid[m.site_bodyid[s]])
            name = m.site(s).name
            is_box = int(m.site_type[s]) == int(mujoco.mjtGeom.mjGEOM_BOX)
            if name and is_box and (root == 0 or root in objects.values()):
                regions[name] = s
        return cls(m, objects, regions)

    def object(self, name: str, role: str) -> int:
        if name not in self.objects:
            raise ArvlaError(f"unknown object {name!r} ({role}); valid objects: {', '.join(sorted(self.objects))}")
        return self.objects[name]

    def object_bodies(self, root: int) -> tuple[int, ...]:
        """Every body of the object whose root body is `root` (itself first)."""
        rootid = self.model.body_rootid
        return (root,) + tuple(b for b in range(self.model.nbody) if b != root and rootid[b] == root)

    def site_parent(self, site: int) -> int | None:
        """Root body of the object holding `site`, or None for a region on the world body."""
        root = int(self.model.body_rootid[self.model.site_bodyid[site]])
        return None if root == 0 else root

    def joints_of_bodies(self, bodies: Sequence[int]) -> tuple[int, ...]:
        """qpos addresses of the slide and hinge joints on `bodies` (free joints are not states)."""
        m = self.model
        adr = []
        for b in bodies:
            for j in range(m.body_jntadr[b], m.body_jntadr[b] + m.body_jntnum[b]):
                if int(m.jnt_type[j]) in _STATE_JOINTS:
                    adr.append(int(m.jnt_qposadr[j]))
        return tuple(adr)


def _half_extents(m: mujoco.MjModel, site: int) -> tuple[float, float, float]:
    return tuple(float(v) for v in m.site_size[site])


def _articulated(names: _Names, target: str, predicate: str) -> tuple[tuple[int, ...], Articulation, str]:
    """(qpos addresses, thresholds, type) for Open/Close/TurnOn/TurnOff of an object or one of its regions."""
    if target in names.objects:
        root = names.objects[target]
        qpos_adr = names.joints_of_bodies(names.object_bodies(root))
        kind = f"object {target!r}"
    elif target in names.regions:
        site = names.regions[target]
        root = names.site_parent(site)
        if root is None:
            raise ArvlaError(f"{predicate}({target}): {target!r} is a table region, not part of an articulated "
                             "object")
        qpos_adr = names.joints_of_bodies((int(names.model.site_bodyid[site]),))
        kind = f"region {target!r}"
        if not qpos_adr:
            raise ArvlaError(f"{predicate}({target}): region {target!r} is on a body without joints; "
                             f"name the object {names.model.body(root).name!r} instead")
    else:
        raise ArvlaError(f"unknown object or region {target!r} ({predicate}); valid objects: "
                         f"{', '.join(sorted(names.objects))}; valid regions: {', '.join(sorted(names.regions))}")
    type_name = object_type(names.model.body(root).name)
    art = ARTICULATIONS.get(type_name)
    if art is None or not qpos_adr:
        valid = sorted(n for n, r in names.objects.items() if object_type(n) in ARTICULATIONS)
        raise ArvlaError(f"{predicate}({target}): {kind} (type {type_name!r}) has no joint states; "
                         f"articulated objects in this scene: {', '.join(valid) or '(none)'}")
    return qpos_adr, art, type_name


def _resolve_one(names: _Names, conjunct: Sequence[str]) -> tuple:
    if not conjunct or not isinstance(conjunct[0], str):
        raise ArvlaError(f"goal conjunct {tuple(conjunct)!r} must start with a predicate name")
    predicate, args = conjunct[0].lower(), tuple(conjunct[1:])
    if predicate not in GOAL_PREDICATES:
        raise ArvlaError(f"unknown predicate {conjunct[0]!r}; valid predicates: {', '.join(sorted(GOAL_PREDICATES))}")
    if len(args) != GOAL_PREDICATES[predicate]:
        raise ArvlaError(f"predicate {predicate!r} takes {GOAL_PREDICATES[predicate]} argument(s), got "
                         f"{len(args)}: {tuple(conjunct)!r}")
    m = names.model
    if predicate in ("true", "false"):
        return (predicate,)
    if predicate == "up":
        return ("up", names.object(args[0], "up"))
    if predicate in ("on", "in"):
        body_a = names.object(args[0], f"first argument of {predicate}")
        target = args[1]
        if predicate == "on" and target in names.objects:
            body_b = names.objects[target]
            rest = names.object_bodies(body_b)[1:]
            return ("on", body_a, body_b, rest) if rest else ("on", body_a, body_b)
        if target in names.regions:
            site = names.regions[target]
            if predicate == "in":
                return ("in", body_a, site, _half_extents(m, site))
            parent = names.site_parent(site)
            parent_bodies = () if parent is None else names.object_bodies(parent)
            return ("on_site", body_a, site, _half_extents(m, site), parent_bodies)
        if predicate == "in" and target in names.objects:
            raise ArvlaError(f"in({args[0]}, {target}): In needs a region site, {target!r} is an object; "
                             f"valid regions: {', '.join(sorted(names.regions))}")
        raise ArvlaError(f"unknown object or region {target!r} (second argument of {predicate}); valid objects: "
                         f"{', '.join(sorted(names.objects))}; valid regions: {', '.join(sorted(names.regions))}")
    qpos_adr, art, type_name = _articulated(names, args[0], predicate)
    bound = {"open": art.open_bound, "close": art.close_bound,
             "turnon": art.turnon_bound, "turnoff": art.turnoff_bound}[predicate]
    if bound is None:
        have = [p for p in ("open", "close", "turnon", "turnoff")
                if getattr(art, f"{p}_bound") is not None]
        raise ArvlaError(f"{predicate}({args[0]}): type {type_name!r} has no {predicate} state; it has: "
                         f"{', '.join(have)}")
    if predicate == "open":
        return ("open", qpos_adr, bound, art.open_below)
    if predicate == "close":
        return ("close", qpos_adr, bound, art.close_above)
    return (predicate, qpos_adr, bound)


def resolve_goal(mj_model: mujoco.MjModel, goal: Sequence[Sequence[str]]) -> tuple[tuple, ...]:
    """A goal by name, e.g. (("in", "alphabet_soup_1", "basket_1_contain_region"), ("close", "microwave_1")),
    as the static-id conjuncts `goal_holds` evaluates. Predicate names are case-insensitive (LIBERO's
    `Turnon` is `turnon`). Unknown predicates, objects or regions raise ArvlaError with the valid names.
    """
    names = _Names.of(mj_model)
    return tuple(_resolve_one(names, conjunct) for conjunct in goal)

"""Generating a task's fixed initial states (seeded), settled in MuJoCo C, stored as .npz.

Run `arvla init-states --task NAME` (or `--suite NAME`) to regenerate; the files are versioned
with the package so that every user evaluates on the same states.

A state is drawn as follows (host loop, once per state):
1. articulations: every drawer, knob and door of the scene's fixtures starts in LIBERO's
   close / turn-off range (facts C.5), drawn strictly inside the predicate's threshold (a drawer
   at q = 0 is not Close: it needs q > 0); a task's `articulation` overrides joints (e.g. the top
   drawer open);
2. placements, in order: table placements are rejection-sampled so footprints stay apart (a
   circle round each movable object, a rectangle round each fixture with its drawers and door
   as they stand, or one per part where the scene's `Fixture.footprint_by_part` says so, and
   then a part whose underside is above the object's top, an open top drawer, lets it pass); an
   object placed `on` another object or a region starts on its top face (or its floor);
3. the scene's other movable objects stay parked (envs.libero.scenes);
4. 0.5 s of physics with the arm holding LIBERO's home posture;
5. the state is kept only if every object still satisfies its placement (on the table inside its
   box, or still On / In its support), nothing touches a parked object, and the goal does not
   already hold; otherwise it is drawn again.
Placements use the generator seeded with `task.seed`, articulations one seeded with
(`task.seed`, 1), so adding articulated joints to a scene does not move the objects.
"""

from __future__ import annotations

import dataclasses
import os

import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError
from envs.fileio import atomic_write
from envs.libero import predicates
from envs.libero.objects import object_type
from envs.physics import PhysState
from envs.libero.scenes import get_scene
from envs.libero.suites import build_suite_scene
from envs.libero.tasks.base import INIT_STATE_DIR, Placement, TaskSpec, init_state_path

SETTLE_S = 0.5  # objects come to rest before the state is stored
MIN_GAP_M = 0.01  # clearance between footprints
DROP_M = 0.002  # objects start this far above their support
TABLE_SLACK_M = 0.015  # a settled table placement may leave its box by this much
MAX_TILT_COS = 0.99  # settled objects stay upright (within about 8 deg)
MAX_ATTEMPTS = 200

# Initial joint ranges per articulated type: LIBERO's close / turn-off ranges (facts C.5), kept
# strictly on the "closed" / "off" side of the predicates' thresholds.
DEFAULT_ARTICULATION = {
    "wooden_cabinet": (0.001, 0.005),   # Close: q > 0.0 (close range [0, 0.005])
    "white_cabinet": (0.001, 0.005),
    "microwave": (-0.004, 0.0),         # Close: q > -0.005 (close range [-0.005, 0])
    "flat_stove": (-0.005, -0.001),     # TurnOff: q < 0.0 (turn-off range [-0.005, 0])
}


_STATE_JOINTS = (int(mujoco.mjtJoint.mjJNT_SLIDE), int(mujoco.mjtJoint.mjJNT_HINGE))


def object_height(m: mujoco.MjModel, body: int) -> float:
    """Height of the body's geoms above its origin (its bottom), m."""
    top = 0.0
    for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body]):
        half_z = m.geom_size[g, 2] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX else m.geom_size[g, 1]
        top = max(top, float(m.geom_pos[g, 2] + half_z))
    return top


def footprint_radius(m: mujoco.MjModel, body: int) -> float:
    """Horizontal radius of the body's geoms around its origin (conservative)."""
    r = 0.0
    for g in range(m.body_geomadr[body], m.body_geomadr[body] + m.body_geomnum[body]):
        extent = np.linalg.norm(m.geom_size[g, :2]) if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX else m.geom_size[g, 0]
        r = max(r, float(np.linalg.norm(m.geom_pos[g, :2]) + extent))
    return r


@dataclasses.dataclass(frozen=True)
class FixtureFootprint:
    """A fixture's xy footprint: a rectangle in its own (yawed) frame, drawers as they stand."""

    origin: np.ndarray        # [2] world xy of the fixture's origin
    yaw: float
    lo: np.ndarray            # [2] rectangle corners in the fixture frame
    hi: np.ndarray
    z_bottom: float = -np.inf  # world z of the part's lowest geom: an object whose top stays below it may pass under

    def distance(self, xy: np.ndarray) -> float:
        c, s = np.cos(self.yaw), np.sin(self.yaw)
        dx, dy = xy - self.origin
        local = np.array([c * dx + s * dy, -s * dx + c * dy])
        return float(np.linalg.norm(local - np.clip(local, self.lo, self.hi)))


def _geom_box_in_frame(m: mujoco.MjModel, d: mujoco.MjData, g: int, origin: np.ndarray,
                       yaw: float) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) xy of geom g's bounding box in the frame of (`origin`, `yaw`): a box's half-extents
    are taken along that frame's axes, so a turned fixture's rectangle is as tight as at yaw 0."""
    c, s = np.cos(yaw), np.sin(yaw)
    to_local = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])
    if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
        half = (np.abs(to_local @ d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g])[:2]
    else:
        half = np.full(2, m.geom_size[g, 0])
    centre = (to_local[:2, :2] @ (d.geom_xpos[g, :2] - origin))
    return centre - half, centre + half


def fixture_footprint(m: mujoco.MjModel, d: mujoco.MjData, root: int) -> FixtureFootprint:
    """Rectangle around every geom of fixture `root` (after mj_forward), in the fixture's frame."""
    origin = d.xpos[root, :2].copy()
    rot = d.xmat[root].reshape(3, 3)
    yaw = float(np.arctan2(rot[1, 0], rot[0, 0]))
    lo, hi = np.full(2, np.inf), np.full(2, -np.inf)
    for g in range(m.ngeom):
        if int(m.body_rootid[m.geom_bodyid[g]]) != root:
            continue
        g_lo, g_hi = _geom_box_in_frame(m, d, g, origin, yaw)
        lo, hi = np.minimum(lo, g_lo), np.maximum(hi, g_hi)
    return FixtureFootprint(origin, yaw, lo, hi)


def fixture_part_footprints(m: mujoco.MjModel, d: mujoco.MjData, root: int) -> list[FixtureFootprint]:
    """One rectangle per body of fixture `root` (its shell, each drawer, its door), each in the
    fixture's frame: a door swung open blocks its own sweep only, not the union's bounding box."""
    whole = fixture_footprint(m, d, root)
    out = []
    for body in sorted({int(m.geom_bodyid[g]) for g in range(m.ngeom) if int(m.body_rootid[m.geom_bodyid[g]]) == root}):
        lo, hi, z_bottom = np.full(2, np.inf), np.full(2, -np.inf), np.inf
        for g in np.flatnonzero(m.geom_bodyid == body):
            g_lo, g_hi = _geom_box_in_frame(m, d, int(g), whole.origin, whole.yaw)
            lo, hi = np.minimum(lo, g_lo), np.maximum(hi, g_hi)
            half_z = (np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g])[2] if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX \
                else m.geom_size[g, 0]
            z_bottom = min(z_bottom, float(d.geom_xpos[g, 2] - half_z))
        out.append(FixtureFootprint(whole.origin, whole.yaw, lo, hi, z_bottom))
    return out


@dataclasses.dataclass(frozen=True)
class _Scene:
    """Host-side handles of a task's compiled scene."""

    model: mujoco.MjModel
    info: object
    body: dict
    qpos_adr: dict
    parked: tuple[str, ...]


def _scene(task: TaskSpec) -> _Scene:
    m, info = build_suite_scene(task.suite, task.scene)
    body = dict(zip(info.object_names, info.object_body))
    qadr = dict(zip(info.object_names, info.object_qpos_adr))
    spec = get_scene(task.scene)
    unknown = [o for o in task.objects if o not in spec.objects]
    if unknown:
        raise ArvlaError(f"task {task.name!r} uses {unknown}, which scene {spec.name!r} does not hold")
    parked = tuple(o for o in spec.movable if o not in task.objects)
    return _Scene(m, info, body, qadr, parked)


def articulated_joints(m: mujoco.MjModel, fixture_bodies: dict) -> list[tuple[str, int, tuple[float, float]]]:
    """(joint name, qpos address, default initial range) of every fixture joint."""
    out = []
    for name, root in fixture_bodies.items():
        default = DEFAULT_ARTICULATION.get(object_type(name))
        for j in range(m.njnt):
            if int(m.body_rootid[m.jnt_bodyid[j]]) == root and int(m.jnt_type[j]) in _STATE_JOINTS:
                if default is None:
                    raise ArvlaError(f"no initial range for joint {m.joint(j).name!r} of {name!r}")
                out.append((m.joint(j).name, int(m.jnt_qposadr[j]), default))
    return out


def phys_from_data(m: mujoco.MjModel, d: mujoco.MjData) -> PhysState:
    """A PhysState of an MjData after mj_forward (host side, for the predicates)."""
    contact = np.zeros((m.nbody, m.nbody), bool)
    for c in d.contact[: d.ncon] if d.ncon else []:
        if c.dist < 0:
            b1, b2 = m.geom_bodyid[c.geom1], m.geom_bodyid[c.geom2]
            contact[b1, b2] = contact[b2, b1] = True
    f = lambda x: jnp.asarray(np.asarray(x), jnp.float32)  # noqa: E731
    return PhysState(
        time=f(d.time), qpos=f(d.qpos), qvel=f(d.qvel), ctrl=f(d.ctrl), xpos=f(d.xpos), xquat=f(d.xquat),
        geom_xpos=f(d.geom_xpos), geom_xmat=f(d.geom_xmat.reshape(-1, 3, 3)), site_xpos=f(d.site_xpos),
        site_xmat=f(d.site_xmat.reshape(-1, 3, 3)), cam_xpos=f(d.cam_xpos), cam_xmat=f(d.cam_xmat.reshape(-1, 3, 3)),
        tcp_jac=jnp.zeros((6, m.nv)), qfrc_bias=f(d.qfrc_bias), body_contact=jnp.asarray(contact))


def _top_z(m: mujoco.MjModel, d: mujoco.MjData, root: int) -> float:
    """Highest point of the collision geoms of object `root` (its support surface)."""
    top = -np.inf
    for g in range(m.ngeom):
        if int(m.body_rootid[m.geom_bodyid[g]]) != root or m.geom_group[g] not in (1, 3):
            continue
        if m.geom_type[g] == mujoco.mjtGeom.mjGEOM_BOX:
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
            top = max(top, float(d.geom_xpos[g, 2] + half[2]))
    return top


def _site_face_z(m: mujoco.MjModel, d: mujoco.MjData, site: int, bottom: bool) -> float:
    extent = np.abs(d.site_xmat[site].reshape(3, 3) @ m.site_size[site])
    return float(d.site_xpos[site, 2] + (-extent[2] if bottom else extent[2]))


def _support_pose(scene: _Scene, d: mujoco.MjData, p: Placement) -> tuple[np.ndarray, float, str]:
    """(xy centre, surface z, kind) of placement `p`'s support in the current state."""
    m = scene.model
    if p.on is None:
        return np.zeros(2), scene.info.table_top_z, "table"
    if p.on in scene.body:
        b = scene.body[p.on]
        return d.xpos[b, :2].copy(), _top_z(m, d, b), "object"
    try:
        site = m.site(p.on).id
    except KeyError:
        raise ArvlaError(f"placement of {p.obj!r}: unknown support {p.on!r} (an object or a region site)") from None
    if p.inside:
        return d.site_xpos[site, :2].copy(), _site_face_z(m, d, site, bottom=True) + 0.004, "inside"
    return d.site_xpos[site, :2].copy(), _site_face_z(m, d, site, bottom=False), "site"


def _set_free(qpos: np.ndarray, adr: int, xyz, yaw: float) -> None:
    qpos[adr:adr + 7] = [xyz[0], xyz[1], xyz[2], np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)]


def placement_holds(scene: _Scene, d: mujoco.MjData, phys: PhysState, p: Placement) -> bool:
    """Whether a settled object still satisfies its placement (host side)."""
    m, b = scene.model, scene.body[p.obj]
    if d.xmat[b].reshape(3, 3)[2, 2] < MAX_TILT_COS:
        return False
    if p.on is None:
        x, y, z = d.xpos[b]
        return (abs(z - scene.info.table_top_z) < 0.005
                and p.x[0] - TABLE_SLACK_M <= x <= p.x[1] + TABLE_SLACK_M
                and p.y[0] - TABLE_SLACK_M <= y <= p.y[1] + TABLE_SLACK_M)
    goal = predicates.resolve_goal(m, ((("in" if p.inside else "on"), p.obj, p.on),))
    return bool(predicates.goal_holds(phys, goal))


def sample_init_states(task: TaskSpec, n: int | None = None, seed: int | None = None) -> np.ndarray:
    """[n, nq] settled initial qpos drawn from the task's placement distribution."""
    scene = _scene(task)
    m, info = scene.model, scene.info
    seed = task.seed if seed is None else seed
    rng = np.random.default_rng(seed)
    art_rng = np.random.default_rng([seed, 1])
    n = task.n_init_states if n is None else n
    d = mujoco.MjData(m)
    fixtures = {name: b for name, b, adr in zip(info.object_names, info.object_body, info.object_qpos_adr) if adr < 0}
    joints = articulated_joints(m, fixtures)
    overrides = dict(task.articulation)
    unknown = set(overrides) - {j for j, _, _ in joints}
    if unknown:
        raise ArvlaError(f"task {task.name!r}: unknown articulated joints {sorted(unknown)}; "
                         f"valid: {', '.join(j for j, _, _ in joints)}")
    by_part = {f.name for f in get_scene(task.scene).fixtures if f.footprint_by_part}
    goal = predicates.resolve_goal(m, task.goal)
    parked_bodies = [scene.body[o] for o in scene.parked]
    out = np.zeros((n, m.nq))
    for i in range(n):
        for _attempt in range(MAX_ATTEMPTS):
            qpos = m.qpos0.copy()
            qpos[list(info.arm_qpos_adr)] = info.home_qpos
            qpos[list(info.finger_qpos_adr)] = 0.04
            for name, adr, default in joints:
                lo, hi = overrides.get(name, default)
                qpos[adr] = art_rng.uniform(lo, hi)
            d.qpos[:] = qpos
            mujoco.mj_forward(m, d)
            footprints = [f for name, b in fixtures.items() for f in (
                fixture_part_footprints(m, d, b) if name in by_part else [fixture_footprint(m, d, b)])]
            placed = []
            ok = True
            for p in task.placements:
                d.qpos[:] = qpos
                mujoco.mj_forward(m, d)
                centre, surface_z, kind = _support_pose(scene, d, p)
                r = footprint_radius(m, scene.body[p.obj]) if p.radius is None else p.radius
                top = surface_z + object_height(m, scene.body[p.obj]) + MIN_GAP_M
                for _ in range(200):
                    xy = centre + np.array([rng.uniform(*p.x), rng.uniform(*p.y)])
                    if kind != "table" or (all(np.linalg.norm(xy - c) > r + rc + MIN_GAP_M for c, rc in placed)
                                           and all(f.distance(xy) > r + MIN_GAP_M for f in footprints
                                                   if f.z_bottom < top)):
                        break
                else:
                    ok = False
                    break
                if kind == "table":
                    placed.append((xy, r))
                yaw = rng.uniform(*p.yaw)
                _set_free(qpos, scene.qpos_adr[p.obj], (xy[0], xy[1], surface_z + DROP_M), yaw)
            if not ok:
                continue
            mujoco.mj_resetData(m, d)
            d.qpos[:] = qpos
            d.ctrl[list(info.arm_actuators)] = info.home_qpos
            d.ctrl[info.gripper_actuator] = 0.04
            for _ in range(int(SETTLE_S / m.opt.timestep)):
                mujoco.mj_step(m, d)
            mujoco.mj_forward(m, d)
            if not task.placements or _accept(scene, d, task, goal, parked_bodies):
                break
        else:
            raise ArvlaError(f"could not draw a valid initial state for task {task.name!r} in {MAX_ATTEMPTS} attempts")
        out[i] = d.qpos
    return out


def _accept(scene: _Scene, d: mujoco.MjData, task: TaskSpec, goal, parked_bodies) -> bool:
    phys = phys_from_data(scene.model, d)
    if not all(placement_holds(scene, d, phys, p) for p in task.placements):
        return False
    contact = np.asarray(phys.body_contact)
    active = [scene.body[o] for o in task.objects]
    if parked_bodies and contact[np.ix_(parked_bodies, active)].any():
        return False
    return not bool(predicates.goal_holds(phys, goal))


def generate_and_save(task: TaskSpec) -> str:
    qpos = sample_init_states(task)
    os.makedirs(INIT_STATE_DIR, exist_ok=True)
    path = init_state_path(task)
    with atomic_write(path, suffix=".tmp.npz") as tmp:
        np.savez_compressed(tmp, qpos=qpos, task=task.name, seed=task.seed)
    return path

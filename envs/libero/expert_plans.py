"""The LIBERO experts' plans: a task's `TaskSpec.plan` (a few `Step`s) as an `ExpertPlan` of arrays.

`plan_for_task` turns each step into one row of fixed-size arrays -- the primitive's id (`KINDS`),
the bodies, sites, geoms and joints it acts on, its target point, the grasp geometry of the
object (`grasp_geometry`), heights -- so that envs.libero.experts.expert_step reads the plan as
data and one compiled program serves every task of a scene. Heights that depend on where things
are (the carry height above the object's start, the target and its container's rim) come from
the task's stored initial states, on the host (MuJoCo C forward kinematics).
"""

from __future__ import annotations

import dataclasses
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from envs.errors import ArvlaError, lookup
from envs.geometry import yaw_of_quat
from envs.libero import objects as objects_lib
from envs.libero.objects import object_type

KINDS = ("none", "pick_place", "open_drawer", "close_drawer", "turn_on", "push", "close_door")
NONE, PICK_PLACE, OPEN_DRAWER, CLOSE_DRAWER, TURN_ON, PUSH, CLOSE_DOOR = range(len(KINDS))
MAX_STEPS = 3          # plan rows per task (LIBERO-10 needs at most two; one spare)
HAND_BOX_BELOW_M = 0.045      # the hand's collision box starts this far above the TCP
HAND_BOX_CLEARANCE_M = 0.005
# tall items pinched high swing about the pinch axis when jerked: carry them at half speed
SLOW_CARRY = ("moka_pot", "wine_bottle", "black_book")
SLOW_CARRY_SPEED = 0.5
TRANSIT_AFTER_FIXTURE_M = 0.30   # TCP above the table while travelling after a fixture step
GRIP_SQUEEZE_M = 0.006   # commanded finger opening this much inside the object's surface


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Static gains and scene indices shared by every task of a scene."""

    tcp_site: int
    robot_base_xy: tuple[float, float]
    table_top_z: float
    wrist_qpos_adr: int  # joint 7 (its axis is the hand's, vertical when the hand points down)
    finger_qpos_adr: tuple[int, int]  # the two finger joints (each its finger's opening, m)
    gripper_actuator: int  # its ctrl is the commanded opening per finger (m)
    finger_dof_adr: tuple[int, int] | None = None  # the finger joints' velocities (None: not known)
    approach_height_m: float = 0.10  # above the grasp point before descending
    close_steps: int = 6  # steps with the gripper closing before lifting
    release_steps: int = 5
    pos_gain: float = 1.0  # action per 5 cm of position error
    rot_gain: float = 1.0  # action per 0.5 rad of orientation error
    pos_tol_m: float = 0.008
    retreat_m: float = 0.08  # TCP rise after releasing, above the carry height
    max_phase_steps: int = 80  # a stuck phase restarts the primitive


class ExpertPlan(NamedTuple):
    """A task's plan as arrays, one row per step (leading [T] for stacked plans)."""

    kind: jax.Array           # int32 [S] KINDS index (NONE pads)
    obj: jax.Array            # int32 [S] body picked / pushed
    target_body: jax.Array    # int32 [S] target point: this body's origin (-1: use target_site)
    target_site: jax.Array    # int32 [S] ... or this site's centre
    offset: jax.Array         # float32 [S, 3] added to the target point; z: release height
    grasp_radius: jax.Array   # float32 [S] object axis -> grasp point, horizontally, m
    grasp_height: jax.Array   # float32 [S] TCP above the object origin when grasping, m
    grasp_dirs: jax.Array     # int32 [S] candidate grasp directions around the object
    grasp_yaw0: jax.Array     # float32 [S] first direction, in the object's frame, rad
    grasp_axis: jax.Array     # float32 [S] preferred world yaw of the closing axis (push: the fingers' axis), rad
    approach_dz: jax.Array    # float32 [S] TCP above the object's origin before descending (clears its top)
    transit_z: jax.Array      # float32 [S] TCP height while still far from the approach point (0: none)
    carry_z: jax.Array        # float32 [S] object origin height while carrying, world m
    entry: jax.Array          # float32 [S, 3] lower at target + entry, then slide in (a microwave); 0: from above
    carry_speed: jax.Array    # float32 [S] largest position action while holding (tall items swing)
    place_turn: jax.Array     # bool [S] turn the held object to place_yaw (mod pi) over the target
    place_yaw: jax.Array      # float32 [S] world yaw the held object is lowered at, rad
    grip: jax.Array           # float32 [S] gripper action while holding (+1: fully closed)
    pinch_half: jax.Array     # float32 [S] half-width the fingers pinch (per-finger opening on the object), m
    joint_adr: jax.Array      # int32 [S] qpos address of the fixture joint (drawers, knob, door)
    joint_goal: jax.Array     # float32 [S] the joint value that ends the step
    handle_geom: jax.Array    # int32 [S] geom pushed / pulled / pinched
    axis: jax.Array           # float32 [S, 3] world direction that increases the joint (drawers)
    from_above: jax.Array     # bool [S] drawers: pinch the handle from above (nothing above it)

    @property
    def pick_body(self):
        """The object of the first step."""
        return self.obj[..., 0]

    @property
    def place_body(self):
        """The target body of the first step."""
        return self.target_body[..., 0]


def place_turn_rad(place_yaw, obj_quat):
    """Turn about world z, in [-pi/2, pi/2), that brings an object of heading `obj_quat` (w, x, y, z)
    to `place_yaw` modulo half a turn (a book fits its slot either way round)."""
    return jnp.mod(place_yaw - yaw_of_quat(obj_quat) + jnp.pi / 2, jnp.pi) - jnp.pi / 2


def _grip_action(half_width_m: float) -> float:
    """Gripper action that closes each finger GRIP_SQUEEZE_M past the object's half-width.

    The finger servo's force grows with the opening error (envs: kp * error / 2 per pad), so
    commanding "fully closed" on a 6 cm item squeezes with over 100 N and the stiff pinch
    chatters; a fixed squeeze of a few mm holds every item here with a safe friction margin.
    """
    opening = max(0.0, half_width_m - GRIP_SQUEEZE_M)
    return float(np.clip(1.0 - opening / 0.02, -1.0, 1.0))   # action -1 -> 0.04 m, +1 -> 0 m


def grasp_geometry(obj_type: str) -> tuple[float, float, int, float, float]:
    """(grasp radius, TCP height above the origin, candidate directions, first direction yaw,
    half-width pinched)."""
    O = objects_lib
    table = {"akita_black_bowl": (O.bowl_wall_centre_radius_m(), 0.035, 8, 0.0, O.BOWL_WALL_THICKNESS_M / 2)}
    for mug in O.MUGS:
        table[mug] = (O.mug_wall_centre_radius_m(mug), O.MUGS[mug].height_m - 0.015, 8, 0.0,
                      O.MUG_WALL_THICKNESS_M / 2)
    for name, style in O.GROCERIES.items():
        hx, hy, hz = style.half_m
        # pinch across the narrow horizontal side, pads 2 cm below the top (low boxes: mid-height)
        height = max(hz, 2 * hz - 0.025)
        if abs(hx - hy) < 1e-6:   # square section: any side
            table[name] = (0.0, height, 4, 0.0, hx)
        else:
            table[name] = (0.0, height, 2, math.pi / 2 if hy < hx else 0.0, min(hx, hy))
    # the hand's collision box starts 4.5 cm above the TCP: it must clear the object's top
    # moka pot: across the body, away from the handle (+x) and the spout (-x)
    table["moka_pot"] = (0.0, 2 * O.MOKA_POT_HALF_M[2] - 0.025, 2, math.pi / 2, O.MOKA_POT_HALF_M[1])
    # the book stands upright: across its thickness, pinched lightly (the grip's "half-width" is
    # 3 mm over the book's): with 4 mm the book crept down and sideways between the pads while
    # carried 35 cm to LIBERO's caddy region (40/50); 3 mm: 50/50 (the project's old layout: 4 mm
    # gave 50/50, 39-46/50 half a millimetre either side)
    table["black_book"] = (0.0, 2 * O.BLACK_BOOK_HALF_M[2] - 0.025, 2, 0.0, O.BLACK_BOOK_HALF_M[0] + 0.003)
    # the wine bottle by its neck, high enough that the hand's collision box clears its top
    table["wine_bottle"] = (0.0, O.WINE_BOTTLE_HEIGHT_M - 0.035, 4, 0.0, O.WINE_BOTTLE_NECK_HALF_M[0])
    return lookup(table, obj_type, "pickable object")


def _body_top_z(m: mujoco.MjModel, d: mujoco.MjData, root: int) -> float:
    top = -np.inf
    for g in range(m.ngeom):
        if int(m.body_rootid[m.geom_bodyid[g]]) == root and m.geom_group[g] in (1, 3):
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
            top = max(top, float(d.geom_xpos[g, 2] + half[2]))
    return top


def _empty_plan(n: int) -> dict:
    """numpy arrays of every ExpertPlan field, [n, ...], filled with the padding rows' values."""
    return dict(kind=np.zeros(n, np.int32), obj=np.zeros(n, np.int32), target_body=np.full(n, -1, np.int32),
                target_site=np.full(n, -1, np.int32), offset=np.zeros((n, 3), np.float32),
                grasp_radius=np.zeros(n, np.float32), grasp_height=np.zeros(n, np.float32),
                grasp_dirs=np.ones(n, np.int32), grasp_yaw0=np.zeros(n, np.float32),
                grasp_axis=np.full(n, np.pi / 2, np.float32), approach_dz=np.zeros(n, np.float32),
                transit_z=np.zeros(n, np.float32),
                carry_z=np.zeros(n, np.float32),
                grip=np.full(n, 1.0, np.float32), pinch_half=np.zeros(n, np.float32),
                entry=np.zeros((n, 3), np.float32),
                carry_speed=np.ones(n, np.float32),
                place_turn=np.zeros(n, bool), place_yaw=np.zeros(n, np.float32),
                joint_adr=np.zeros(n, np.int32), joint_goal=np.zeros(n, np.float32),
                handle_geom=np.zeros(n, np.int32), axis=np.zeros((n, 3), np.float32),
                from_above=np.zeros(n, bool))


class _Scene(NamedTuple):
    """What a plan row is built from (host side)."""

    model: mujoco.MjModel
    data: mujoco.MjData  # scratch, forwarded at `init_qpos[0]` before each use
    info: object  # the suite scene's SceneInfo
    init_qpos: np.ndarray  # [N, nq] the task's stored initial states
    body: dict  # object instance name -> body id
    starts: list  # per initial state (at most 50): (xpos [nbody, 3], site_xpos [nsite, 3])

    def forward_first(self) -> mujoco.MjData:
        self.data.qpos[:] = self.init_qpos[0]
        mujoco.mj_forward(self.model, self.data)
        return self.data


def _pick_place_row(p: dict, s: int, task, step, sc: _Scene, placed_tops: list) -> float:
    """Row `s` of `p` for a pick_place step; returns the top height of what it places."""
    m, info, body = sc.model, sc.info, sc.body
    obj = lookup(body, step.obj, "object")
    radius, height_grasp, dirs, yaw0, half_width = grasp_geometry(object_type(step.obj))
    p["obj"][s], p["grasp_radius"][s], p["grasp_height"][s] = obj, radius, height_grasp
    p["grip"][s], p["pinch_half"][s] = _grip_action(half_width), half_width
    if object_type(step.obj) in SLOW_CARRY:
        p["carry_speed"][s] = SLOW_CARRY_SPEED
    d = sc.forward_first()
    height = _body_top_z(m, d, obj) - d.xpos[obj, 2]
    p["approach_dz"][s] = max(height_grasp + expert_config(info).approach_height_m, height + 0.06)
    if s > 0 and task.plan[s - 1].kind != "pick_place":
        p["transit_z"][s] = info.table_top_z + TRANSIT_AFTER_FIXTURE_M
    p["grasp_dirs"][s], p["grasp_yaw0"][s], p["grasp_axis"][s] = dirs, yaw0, step.grasp_yaw
    p["offset"][s] = step.offset
    p["entry"][s] = step.entry
    if step.place_yaw is not None:
        p["place_turn"][s], p["place_yaw"][s] = True, step.place_yaw
    if step.target in body:
        p["target_body"][s] = body[step.target]
        target_root = body[step.target]
    else:
        site = m.site(step.target).id
        p["target_site"][s] = site
        target_root = int(m.body_rootid[m.site_bodyid[site]])
    # into a movable container (the basket), whose walls the fingers and the hand's collision
    # box (4.5 cm above the TCP, 20 cm long) collide with: release high enough for the box
    # to stay over the rim
    if target_root != 0 and m.body_jntnum[target_root] > 0 and m.body_weldid[target_root] != 0:
        d = sc.forward_first()
        target0 = (d.xpos[p["target_body"][s]] if p["target_body"][s] >= 0
                   else d.site_xpos[p["target_site"][s]])[2]
        rim0 = _body_top_z(m, d, target_root)
        p["offset"][s, 2] = max(p["offset"][s, 2], rim0 + HAND_BOX_CLEARANCE_M - HAND_BOX_BELOW_M
                                - height_grasp - target0)
    pick_z = max(x[obj, 2] for x, _ in sc.starts)
    target_z = max((x[p["target_body"][s]] if p["target_body"][s] >= 0 else sx[p["target_site"][s]])[2]
                   for x, sx in sc.starts) + step.offset[2]
    d = sc.forward_first()
    rim = _body_top_z(m, d, target_root) if target_root != 0 else info.table_top_z
    # carried clear of the table's clutter, its own start, the target (a container's rim)
    # and whatever earlier steps put near the target
    p["carry_z"][s] = max(info.table_top_z + 0.12, pick_z + 0.08, target_z + 0.04, rim + step.clearance,
                          *(top + 0.03 for top in placed_tops))
    return target_z + height


def _drawer_row(p: dict, s: int, kind: int, task, step, sc: _Scene) -> None:
    m = sc.model
    site = m.site(step.obj).id
    drawer = int(m.site_bodyid[site])
    joint = int(m.body_jntadr[drawer])
    if m.body_jntnum[drawer] != 1 or not step.obj.endswith("_region"):
        raise ArvlaError(f"task {task.name!r}: {step.kind} needs a drawer's region site, got {step.obj!r}")
    d = sc.forward_first()
    p["obj"][s] = drawer
    p["joint_adr"][s] = m.jnt_qposadr[joint]
    p["handle_geom"][s] = m.geom(step.obj[: -len("_region")] + "_handle").id
    p["axis"][s] = d.xaxis[joint]
    # the top drawer's handle has nothing above it but the cabinet's top, which the hand clears
    cabinet = int(m.body_rootid[drawer])
    handle_z = d.geom_xpos[p["handle_geom"][s], 2]
    p["from_above"][s] = handle_z + 0.05 > _body_top_z(m, d, cabinet)
    # LIBERO: open if q < -0.14 (range down to -0.16), closed if q > 0
    p["joint_goal"][s] = (-0.15 if step.slide_to is None else step.slide_to) if kind == OPEN_DRAWER else 0.004


def _knob_row(p: dict, s: int, step, sc: _Scene) -> None:
    m = sc.model
    p["obj"][s] = m.body(f"{step.obj}_knob").id
    p["handle_geom"][s] = m.geom(f"{step.obj}_knob_bar").id
    p["joint_adr"][s] = m.jnt_qposadr[m.joint(f"{step.obj}_button").id]
    p["joint_goal"][s] = 0.8      # LIBERO: on at >= 0.5 rad


def _door_row(p: dict, s: int, step, sc: _Scene) -> None:
    m = sc.model
    door = m.body(f"{step.obj}_door").id
    p["obj"][s] = door
    p["joint_adr"][s] = m.jnt_qposadr[m.joint(f"{step.obj}_microjoint").id]
    p["joint_goal"][s] = -0.002           # LIBERO: closed if q > -0.005
    panel = m.geom(f"{step.obj}_door_panel").id
    # pads 3.5 cm under the door's top edge: the hand box (4.5 cm above the TCP) clears it
    p["grasp_height"][s] = float(m.geom_pos[panel][2] + m.geom_size[panel][2]) - 0.035


def _push_row(p: dict, s: int, step, sc: _Scene) -> None:
    m = sc.model
    obj = lookup(sc.body, step.obj, "object")
    base = m.geom(f"{step.obj}_base").id
    p["obj"][s] = obj
    p["grasp_radius"][s] = float(max(m.geom_size[base][:2])) + 0.012
    p["grasp_height"][s] = 0.010
    p["offset"][s] = step.offset
    p["grasp_axis"][s] = step.grasp_yaw
    if step.target in sc.body:
        p["target_body"][s] = sc.body[step.target]
    else:
        p["target_site"][s] = m.site(step.target).id


def plan_for_task(task, mj_model: mujoco.MjModel, info, init_qpos: np.ndarray,
                  max_steps: int = MAX_STEPS) -> ExpertPlan:
    """The task's plan as numpy arrays [max_steps, ...] for its scene's model.

    Heights that depend on where things are (the carry height: above the object's start, above
    the target and its container's rim) are taken from the task's stored initial states.
    """
    if len(task.plan) > max_steps:
        raise ArvlaError(f"task {task.name!r} has {len(task.plan)} plan steps; at most {max_steps}")
    if not task.plan:
        raise ArvlaError(f"task {task.name!r} has no expert plan")
    d = mujoco.MjData(mj_model)
    starts = []  # per initial state: forward-kinematics data
    for q in np.asarray(init_qpos)[:50]:
        d.qpos[:] = q
        mujoco.mj_forward(mj_model, d)
        starts.append((d.xpos.copy(), d.site_xpos.copy()))
    sc = _Scene(mj_model, d, info, init_qpos, dict(zip(info.object_names, info.object_body)), starts)
    p = _empty_plan(max_steps)
    placed_tops = []  # top height of what earlier steps placed
    for s, step in enumerate(task.plan):
        kind = KINDS.index(lookup({k: k for k in KINDS[1:]}, step.kind, "plan step kind"))
        p["kind"][s] = kind
        if kind == PICK_PLACE:
            placed_tops.append(_pick_place_row(p, s, task, step, sc, placed_tops))
        elif kind in (OPEN_DRAWER, CLOSE_DRAWER):
            _drawer_row(p, s, kind, task, step, sc)
        elif kind == TURN_ON:
            _knob_row(p, s, step, sc)
        elif kind == CLOSE_DOOR:
            _door_row(p, s, step, sc)
        elif kind == PUSH:
            _push_row(p, s, step, sc)
        else:
            raise ArvlaError(f"task {task.name!r}: plan step kind {step.kind!r} has no expert yet")
    return ExpertPlan(**p)


def expert_config(info) -> ExpertConfig:
    """The static config of a scene's experts (`info`: its SceneInfo)."""
    return ExpertConfig(tcp_site=info.tcp_site, robot_base_xy=(float(info.robot_base_pos[0]),
                                                               float(info.robot_base_pos[1])),
                        table_top_z=float(info.table_top_z), wrist_qpos_adr=int(info.arm_qpos_adr[6]),
                        finger_qpos_adr=tuple(int(a) for a in info.finger_qpos_adr),
                        gripper_actuator=int(info.gripper_actuator),
                        finger_dof_adr=tuple(int(a) for a in info.finger_dof_adr))


def task_expert(env) -> tuple[ExpertConfig, ExpertPlan]:
    """(static config, stacked plans [T, S, ...]) for every task of `env` (a LiberoEnv)."""
    init = np.asarray(env.task_init_qpos)
    plans = [plan_for_task(t, env.mj_model, env.scene, init[i]) for i, t in enumerate(env.tasks)]
    stacked = ExpertPlan(*(jnp.asarray(np.stack(parts)) for parts in zip(*plans)))
    return expert_config(env.scene), stacked

"""Scripted experts: pure functions of the simulator state, driven by a plan that is DATA.

A task's plan (`TaskSpec.plan`, a few `Step`s) becomes an `ExpertPlan`: fixed-size arrays, one
row per step -- the primitive's id, the bodies, sites, geoms and joints it acts on, its target
point, the grasp geometry of the object, heights. `expert_step(cfg, plan, phys, est)` reads only
the `PhysState`, the plan row of the current step and a three-integer `ExpertState`, so it can
label any state a policy visits (DAgger), runs inside the same jitted program as physics and
rendering, and -- since the plan is an argument -- one compiled program serves every task of a
scene (`vmap` over worlds with one plan each).

Primitives (`KINDS`), each a small closed-loop phase machine:

* pick_place: grasp the object from above (fingers straddling a bowl or mug wall, or centred
  across a box's narrow side), lift its origin to the carry height, carry it over the target
  point (a body origin or a region site's centre, plus an offset), lower, release, retreat. A
  lost grasp sends it back to the approach, a stuck phase likewise.
* open_drawer / close_drawer: hook the closed fingers behind the drawer handle and pull it out
  along the drawer's axis until the joint passes its goal, or push the drawer front in.
* turn_on: pinch the stove knob's grip bar and turn the wrist about the knob's axis.
* push: fingers closed and low behind the object, slide it on the table to the target point.
* close_door: push the microwave door's free edge round its hinge.

A finished plan holds still with the gripper open.
"""

from __future__ import annotations

import dataclasses
import functools
import math
from typing import NamedTuple

import jax
import jax.numpy as jnp
import mujoco
import numpy as np

from arvla_jax.errors import ArvlaError, lookup
from envs import objects as objects_lib
from envs.geometry import mat_to_axis_angle, yaw_of_quat
from envs.objects import object_type
from envs.physics import PhysState

KINDS = ("none", "pick_place", "open_drawer", "close_drawer", "turn_on", "push", "close_door")
NONE, PICK_PLACE, OPEN_DRAWER, CLOSE_DRAWER, TURN_ON, PUSH, CLOSE_DOOR = range(len(KINDS))
MAX_STEPS = 3          # plan rows per task (LIBERO-10's two-object tasks need 2, plus a fixture step)
MAX_GRASP_DIRS = 8
# Horizontal distance from the robot base within which the Panda reaches down to the table with
# the hand pointing down (measured with IK over the tabletop; closer in, the elbow runs out).
REACH_MIN_M, REACH_MAX_M = 0.33, 0.78

# pick_place phases
APPROACH, DESCEND, CLOSE, LIFT, CARRY, LOWER, RELEASE, RETREAT = range(8)
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")


class ExpertState(NamedTuple):
    step: jax.Array   # int32 [] current plan row
    phase: jax.Array  # int32 [] phase of the current primitive
    timer: jax.Array  # int32 [] steps spent in the current phase


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    """Static gains and scene indices shared by every task of a scene."""

    tcp_site: int
    robot_base_xy: tuple[float, float]
    table_top_z: float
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
    grasp_axis: jax.Array     # float32 [S] preferred world yaw of the closing axis, rad
    carry_z: jax.Array        # float32 [S] object origin height while carrying, world m
    joint_adr: jax.Array      # int32 [S] qpos address of the fixture joint (drawers, knob, door)
    joint_goal: jax.Array     # float32 [S] the joint value that ends the step
    handle_geom: jax.Array    # int32 [S] geom pushed / pulled / pinched
    axis: jax.Array           # float32 [S, 3] world direction that increases the joint (drawers)

    @property
    def pick_body(self):
        """The object of the first step."""
        return self.obj[..., 0]

    @property
    def place_body(self):
        """The target body of the first step."""
        return self.target_body[..., 0]


def expert_init() -> ExpertState:
    return ExpertState(jnp.int32(0), jnp.int32(0), jnp.int32(0))


def _row(plan: ExpertPlan, step) -> ExpertPlan:
    return jax.tree.map(lambda x: x[step], plan)


def _servo(cfg: ExpertConfig, tcp, target):
    """Position part of the action toward `target` [3]."""
    return jnp.clip(cfg.pos_gain * (target - tcp) / 0.05, -1.0, 1.0)


def _rot_action(cfg: ExpertConfig, rot_des, tcp_rot):
    rot_err = mat_to_axis_angle(rot_des @ tcp_rot.T)
    return jnp.clip(cfg.rot_gain * rot_err / 0.5, -1.0, 1.0), jnp.linalg.norm(rot_err)


def _down_frame(y_axis):
    """TCP rotation [3, 3] pointing down with its y (finger closing) axis along `y_axis`."""
    z_axis = jnp.array([0.0, 0.0, -1.0])
    return jnp.stack([jnp.cross(y_axis, z_axis), y_axis, z_axis], 1)


def _grasp_frame(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, tcp_y):
    """Grasp point [3] and the desired TCP rotation [3, 3] for the step's object.

    Of the object's candidate directions (walls of a bowl, the narrow side of a box), the one
    whose normal is closest to the preferred closing axis wins (world y, the fingers' axis at the
    home pose, unless the step says otherwise, e.g. a bowl between drawer walls), so the wrist
    turns little and joint 7 stays clear of its limits; ties go to the point nearer the robot.
    """
    center = phys.xpos[row.obj]
    yaw = yaw_of_quat(phys.xquat[row.obj]) + row.grasp_yaw0
    k = jnp.arange(MAX_GRASP_DIRS)
    angles = yaw + k * (2 * jnp.pi / jnp.maximum(row.grasp_dirs, 1))
    radials = jnp.stack([jnp.cos(angles), jnp.sin(angles), jnp.zeros_like(angles)], -1)  # (K, 3)
    points = center[:2] + row.grasp_radius * radials[:, :2]
    to_base = jnp.linalg.norm(points - jnp.asarray(cfg.robot_base_xy), axis=-1)
    # points too near the base (or too far) cannot be reached from above: avoid them first
    out_of_reach = jax.nn.relu(REACH_MIN_M - to_base) + jax.nn.relu(to_base - REACH_MAX_M)
    prefer = jnp.stack([jnp.cos(row.grasp_axis), jnp.sin(row.grasp_axis), 0.0])
    score = jnp.round(jnp.abs(radials @ prefer), 3) - 0.01 * to_base - 10.0 * out_of_reach
    score = jnp.where(k < row.grasp_dirs, score, -jnp.inf)
    radial = jax.nn.one_hot(jnp.argmax(score), MAX_GRASP_DIRS) @ radials  # gather-free select
    grasp = center + row.grasp_radius * radial + jnp.array([0.0, 0.0, 1.0]) * row.grasp_height
    # The fingers are symmetric: keep the sign of the closing axis nearer the current one.
    y_axis = radial * jnp.where(jnp.dot(radial, tcp_y) < 0, -1.0, 1.0)
    return grasp, _down_frame(y_axis)


def _target_point(row: ExpertPlan, phys: PhysState):
    site_point = phys.site_xpos[jnp.maximum(row.target_site, 0)]
    body_point = phys.xpos[jnp.maximum(row.target_body, 0)]
    return jnp.where(row.target_body >= 0, body_point, site_point) + row.offset


def _pick_place(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    """(action [7], next phase, step done) of pick-and-place."""
    tcp = phys.site_xpos[cfg.tcp_site]
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    obj = phys.xpos[row.obj]
    place = _target_point(row, phys)
    grasp, rot_des = _grasp_frame(cfg, row, phys, tcp_rot[:, 1])
    tcp_minus_obj = tcp - obj
    carry_tcp_z = row.carry_z + tcp_minus_obj[2]

    targets = jnp.stack([
        grasp + jnp.array([0.0, 0.0, cfg.approach_height_m]),  # APPROACH
        grasp,  # DESCEND (only once centred over the grasp point, see below)
        grasp,  # CLOSE
        jnp.array([tcp[0], tcp[1], carry_tcp_z]),  # LIFT
        jnp.concatenate([place[:2] + tcp_minus_obj[:2], carry_tcp_z[None]]),  # CARRY
        place + tcp_minus_obj,  # LOWER
        tcp,  # RELEASE
        jnp.array([tcp[0], tcp[1], carry_tcp_z + cfg.retreat_m]),  # RETREAT
    ])
    target = targets[phase]
    # Descend only while centred over the grasp point: a finger landing on a rim pushes the object away.
    off_centre = jnp.linalg.norm((grasp - tcp)[:2]) > 0.004
    target = jnp.where((phase == DESCEND) & off_centre, target.at[2].set(jnp.maximum(tcp[2], grasp[2] + 0.03)),
                       target)
    err = target - tcp
    rot_action, rot_err = _rot_action(cfg, rot_des, tcp_rot)
    # Hold the grasp orientation only while reaching for the object; afterwards keep what we have.
    rot_action = jnp.where(phase <= CLOSE, rot_action, 0.0)
    grip = jnp.where((phase >= CLOSE) & (phase <= LOWER), 1.0, -1.0)

    dist = jnp.linalg.norm(err)
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.06),  # APPROACH
        dist < cfg.pos_tol_m,  # DESCEND
        timer >= cfg.close_steps,  # CLOSE
        jnp.abs(err[2]) < 0.015,  # LIFT
        jnp.linalg.norm(err[:2]) < cfg.pos_tol_m,  # CARRY
        dist < cfg.pos_tol_m,  # LOWER
        timer >= cfg.release_steps,  # RELEASE
        (dist < 2 * cfg.pos_tol_m) | (timer >= 20),  # RETREAT
    ])[phase]
    # A grasp is lost if, after closing, the object has left the fingers.
    holding = jnp.linalg.norm(tcp - obj) < jnp.hypot(row.grasp_radius, row.grasp_height) + 0.03
    lost = (phase >= LIFT) & (phase <= LOWER) & ~holding
    stuck = (timer >= cfg.max_phase_steps) & (phase != RETREAT)
    next_phase = jnp.where(lost | stuck, APPROACH, jnp.where(done_phase, phase + 1, phase))
    step_done = (phase == RETREAT) & done_phase
    action = jnp.concatenate([_servo(cfg, tcp, target), rot_action, grip[None]])
    return action, next_phase, step_done


def _hold(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    del cfg, row, phys
    return jnp.array([0, 0, 0, 0, 0, 0, -1], jnp.float32), phase, jnp.bool_(False)


_PRIMITIVES = {NONE: _hold, PICK_PLACE: _pick_place}


def _branches(cfg: ExpertConfig):
    return tuple(functools.partial(_PRIMITIVES.get(k, _hold), cfg) for k in range(len(KINDS)))


def expert_step(cfg: ExpertConfig, plan: ExpertPlan, phys: PhysState, est: ExpertState):
    """One expert step on ONE world: (LIBERO action [7], next ExpertState). `plan` is [S, ...]."""
    n_steps = plan.kind.shape[0]
    step = jnp.minimum(est.step, n_steps - 1)
    row = _row(plan, step)
    kind = jnp.where(est.step < n_steps, row.kind, NONE)
    action, next_phase, step_done = jax.lax.switch(kind, _branches(cfg), row, phys, est.phase, est.timer)
    next_step = jnp.where(step_done, est.step + 1, est.step)
    next_phase = jnp.where(step_done, 0, next_phase)
    next_timer = jnp.where((next_phase == est.phase) & (next_step == est.step), est.timer + 1, 0)
    return action.astype(jnp.float32), ExpertState(next_step.astype(jnp.int32), next_phase.astype(jnp.int32),
                                                   next_timer.astype(jnp.int32))


# ------------------------------------------------------------------------------------------------
# host side: TaskSpec.plan -> ExpertPlan

def _grasp_geometry(obj_type: str) -> tuple[float, float, int, float]:
    """(grasp radius, TCP height above the origin, candidate directions, first direction yaw)."""
    O = objects_lib
    table = {"akita_black_bowl": (O.bowl_wall_centre_radius_m(), 0.035, 8, 0.0)}
    for mug in O.MUGS:
        table[mug] = (O.mug_wall_centre_radius_m(mug), O.MUGS[mug].height_m - 0.015, 8, math.pi / 8)
    for name, style in O.GROCERIES.items():
        hx, hy, hz = style.half_m
        # pinch across the narrow horizontal side, pads 2 cm below the top (low boxes: mid-height)
        height = max(hz, 2 * hz - 0.025)
        if abs(hx - hy) < 1e-6:   # square section: any side
            table[name] = (0.0, height, 4, 0.0)
        else:
            table[name] = (0.0, height, 2, math.pi / 2 if hy < hx else 0.0)
    return lookup(table, obj_type, "pickable object")


def _body_top_z(m: mujoco.MjModel, d: mujoco.MjData, root: int) -> float:
    top = -np.inf
    for g in range(m.ngeom):
        if int(m.body_rootid[m.geom_bodyid[g]]) == root and m.geom_group[g] in (1, 3):
            half = np.abs(d.geom_xmat[g].reshape(3, 3)) @ m.geom_size[g]
            top = max(top, float(d.geom_xpos[g, 2] + half[2]))
    return top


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
    body = dict(zip(info.object_names, info.object_body))
    S = max_steps
    p = dict(kind=np.zeros(S, np.int32), obj=np.zeros(S, np.int32), target_body=np.full(S, -1, np.int32),
             target_site=np.full(S, -1, np.int32), offset=np.zeros((S, 3), np.float32),
             grasp_radius=np.zeros(S, np.float32), grasp_height=np.zeros(S, np.float32),
             grasp_dirs=np.ones(S, np.int32), grasp_yaw0=np.zeros(S, np.float32),
             grasp_axis=np.full(S, np.pi / 2, np.float32), carry_z=np.zeros(S, np.float32),
             joint_adr=np.zeros(S, np.int32), joint_goal=np.zeros(S, np.float32),
             handle_geom=np.zeros(S, np.int32), axis=np.zeros((S, 3), np.float32))
    d = mujoco.MjData(mj_model)
    starts = []  # per initial state: forward-kinematics data
    for q in np.asarray(init_qpos)[:50]:
        d.qpos[:] = q
        mujoco.mj_forward(mj_model, d)
        starts.append((d.xpos.copy(), d.site_xpos.copy()))
    for s, step in enumerate(task.plan):
        kind = KINDS.index(lookup({k: k for k in KINDS[1:]}, step.kind, "plan step kind"))
        p["kind"][s] = kind
        if kind == PICK_PLACE:
            obj = lookup(body, step.obj, "object")
            radius, height, dirs, yaw0 = _grasp_geometry(object_type(step.obj))
            p["obj"][s], p["grasp_radius"][s], p["grasp_height"][s] = obj, radius, height
            p["grasp_dirs"][s], p["grasp_yaw0"][s], p["grasp_axis"][s] = dirs, yaw0, step.grasp_yaw
            p["offset"][s] = step.offset
            if step.target in body:
                p["target_body"][s] = body[step.target]
                target_root = body[step.target]
            else:
                site = mj_model.site(step.target).id
                p["target_site"][s] = site
                target_root = int(mj_model.body_rootid[mj_model.site_bodyid[site]])
            pick_z = max(x[obj, 2] for x, _ in starts)
            target_z = max((x[p["target_body"][s]] if p["target_body"][s] >= 0 else sx[p["target_site"][s]])[2]
                           for x, sx in starts) + step.offset[2]
            d.qpos[:] = init_qpos[0]
            mujoco.mj_forward(mj_model, d)
            rim = _body_top_z(mj_model, d, target_root) if target_root != 0 else info.table_top_z
            p["carry_z"][s] = max(info.table_top_z + 0.12, pick_z + 0.08, target_z + 0.06, rim + 0.03)
        else:
            raise ArvlaError(f"task {task.name!r}: plan step kind {step.kind!r} has no expert yet")
    return ExpertPlan(**p)


def expert_config(info) -> ExpertConfig:
    return ExpertConfig(tcp_site=info.tcp_site, robot_base_xy=(float(info.robot_base_pos[0]),
                                                               float(info.robot_base_pos[1])),
                        table_top_z=float(info.table_top_z))


def task_expert(env) -> tuple[ExpertConfig, ExpertPlan]:
    """(static config, stacked plans [T, S, ...]) for every task of `env` (a LiberoEnv)."""
    init = np.asarray(env.task_init_qpos)
    plans = [plan_for_task(t, env.mj_model, env.scene, init[i]) for i, t in enumerate(env.tasks)]
    stacked = ExpertPlan(*(jnp.asarray(np.stack(parts)) for parts in zip(*plans)))
    return expert_config(env.scene), stacked


# ------------------------------------------------------------------------------------------------
# the single pick-and-place expert of one task (the form the first tasks used)

@dataclasses.dataclass(frozen=True)
class PickPlaceConfig:
    grasp_radius_m: float  # object origin -> middle of the grasped wall, horizontally
    grasp_height_m: float  # TCP height above the object origin when grasping
    n_walls: int = 8  # walls around the object, the first at the object's yaw
    expert: ExpertConfig | None = None
    plan: ExpertPlan | None = None


@dataclasses.dataclass(frozen=True)
class PickPlaceIndex:
    pick_body: int
    place_body: int
    tcp_site: int
    finger_qpos_adr: tuple[int, int]
    robot_base_xy: tuple[float, float]
    table_top_z: float


def pick_place_action(cfg: PickPlaceConfig, idx: PickPlaceIndex, phys: PhysState, est: ExpertState):
    """One step of the task's plan expert: (LIBERO action [7], next ExpertState)."""
    del idx
    return expert_step(cfg.expert, cfg.plan, phys, est)


def expert_for_task(env):
    """(config, index, step_fn, init_fn) of the scripted expert of `env.task` (its first task)."""
    task, info = env.task, env.scene
    cfg, plans = task_expert(env)
    plan = jax.tree.map(lambda x: x[0], plans)
    pick, place = task.pick, task.place
    radius, height, n_walls, _ = _grasp_geometry(object_type(pick))
    idx = PickPlaceIndex(pick_body=env.body[pick], place_body=env.body.get(place, -1), tcp_site=info.tcp_site,
                         finger_qpos_adr=tuple(info.finger_qpos_adr), robot_base_xy=cfg.robot_base_xy,
                         table_top_z=float(info.table_top_z))
    return (PickPlaceConfig(grasp_radius_m=radius, grasp_height_m=height, n_walls=n_walls, expert=cfg, plan=plan),
            idx, pick_place_action, expert_init)

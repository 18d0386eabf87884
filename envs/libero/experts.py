"""Scripted experts: pure functions of the simulator state, driven by a plan that is DATA.

A task's plan (`TaskSpec.plan`, a few `Step`s) becomes an `ExpertPlan` (envs.libero.expert_plans,
whose names are re-exported here): fixed-size arrays, one row per step -- the primitive's id, the
bodies, sites, geoms and joints it acts on, its target point, the grasp geometry of the object,
heights. `expert_step(cfg, plan, phys, est)` reads only
the `PhysState`, the plan row of the current step and a three-integer `ExpertState`, so it can
label any state a policy visits (DAgger), runs inside the same jitted program as physics and
rendering, and -- since the plan is an argument -- one compiled program serves every task of a
scene (`vmap` over worlds with one plan each).

Primitives (`KINDS`), each a small closed-loop phase machine:

* pick_place: grasp the object from above (fingers straddling a bowl or mug wall, or centred
  across a box's narrow side), lift its origin to the carry height, carry it over the target
  point (a body origin or a region site's centre, plus an offset), lower, release, retreat. A
  lost grasp sends it back to the approach, a stuck phase likewise.
  An `entry` offset lowers the object in front of an opening and slides it in (the microwave).
* open_drawer / close_drawer: pinch the drawer's handle bar and pull the drawer out along its
  axis until the slide passes LIBERO's threshold, or push the handle in with closed fingers. The
  top drawer is pinched from above; lower ones horizontally (the hand's collision box would hit
  the drawer above), and the hand turns down again as it backs away.
* turn_on: pinch the stove knob's grip bar from above and turn the wrist about the knob's axis.
* push: fingers closed and low behind the object, slide it on the table to the target point.
* close_door: push the microwave door round its hinge, the push point following the door's arc.

Wherever the fingers' closing axis may point either way (the fingers are symmetric), the sign
that keeps joint 7 nearest mid-range is taken (`_closing_axis`): after a drawer or the knob the
wrist may sit far from home, and the nearer-looking sign can run it into its limit. A finished
plan holds still with the gripper open. `envs.libero.pick_place_expert.expert_for_task` keeps the
single pick-and-place form (one task's config, index and step function) on top of the plan expert.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.geometry import mat_to_axis_angle, quat_to_mat as _quat_rot, yaw_of_quat
from envs.libero.expert_plans import (CLOSE_DOOR, CLOSE_DRAWER, KINDS, MAX_STEPS, NONE, OPEN_DRAWER, PICK_PLACE,
                                      PUSH, TURN_ON, ExpertConfig, ExpertPlan, expert_config,
                                      place_turn_rad, plan_for_task, task_expert)
from envs.physics import PhysState
from envs.rollout import Agent

__all__ = ["ExpertConfig", "ExpertPlan", "ExpertState", "KINDS", "MAX_STEPS", "expert_agent", "expert_config",
           "expert_init", "expert_step", "plan_for_task", "task_expert"]

MAX_GRASP_DIRS = 8
# Horizontal distance from the robot base within which the Panda reaches down to the table with
# the hand pointing down (measured with IK over the tabletop; closer in, the elbow runs out).
REACH_MIN_M, REACH_MAX_M = 0.33, 0.78

TRANSIT_NEAR_M = 0.05

# pick_place phases
APPROACH, DESCEND, CLOSE, LIFT, CARRY, LOWER, SLIDE, RELEASE, BACKOUT, RETREAT = range(10)
DESCEND_ROT_TOL = 0.1   # rad: DESCEND holds its height while the hand is turned further than this from the grasp
PLACE_YAW_TOL, PLACE_TURN_NEAR_M = 0.05, 0.03  # a place-yaw turn: done within (rad), begun this near the target (m)
PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "slide", "release", "backout", "retreat")


class ExpertState(NamedTuple):
    step: jax.Array   # int32 [] current plan row
    phase: jax.Array  # int32 [] phase of the current primitive
    timer: jax.Array  # int32 [] steps spent in the current phase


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


def _closing_axis(cfg: ExpertConfig, phys: PhysState, tcp_y, axis):
    """The sign of a (horizontal) finger closing `axis` that keeps joint 7 nearest mid-range.

    The fingers are symmetric, so +axis and -axis grasp alike, but they differ by half a turn of
    the wrist. Turning the hand by +a about world z (hand down) turns joint 7 by about -a; of the
    two, take the one whose predicted joint 7 is nearer 0, away from its +-2.9 rad limits.
    """
    q7 = phys.qpos[cfg.wrist_qpos_adr]
    turn = jnp.arctan2(tcp_y[0] * axis[1] - tcp_y[1] * axis[0], jnp.dot(tcp_y[:2], axis[:2]))
    flipped = jnp.where(turn > 0, turn - jnp.pi, turn + jnp.pi)
    return jnp.where(jnp.abs(q7 - turn) <= jnp.abs(q7 - flipped), 1.0, -1.0) * axis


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
    return grasp, _down_frame(_closing_axis(cfg, phys, tcp_y, radial))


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

    approach = grasp.at[2].set(obj[2] + row.approach_dz)
    # after a fixture step, travel high until over the object (not through an open drawer)
    far = jnp.linalg.norm((approach - tcp)[:2]) > TRANSIT_NEAR_M
    approach = jnp.where(far, approach.at[2].set(jnp.maximum(approach[2], row.transit_z)), approach)
    has_entry = jnp.linalg.norm(row.entry) > 0
    targets = jnp.stack([
        approach,  # APPROACH
        grasp,  # DESCEND (only once centred over the grasp point, see below)
        grasp,  # CLOSE
        jnp.array([tcp[0], tcp[1], carry_tcp_z]),  # LIFT
        jnp.concatenate([place[:2] + row.entry[:2] + tcp_minus_obj[:2], carry_tcp_z[None]]),  # CARRY
        place + row.entry + tcp_minus_obj,  # LOWER (in front of the opening when there is an entry)
        place + tcp_minus_obj,  # SLIDE in
        tcp,  # RELEASE
        jnp.array([obj[0], obj[1], tcp[2]]) + row.entry + (tcp - obj) * jnp.array([1.0, 1.0, 0.0]),  # BACKOUT
        jnp.array([tcp[0], tcp[1], carry_tcp_z + cfg.retreat_m]),  # RETREAT
    ])
    target = targets[phase]
    # a place yaw: turn the held object once over the target (a lightly pinched book carried turned slides)
    turn = place_turn_rad(row.place_yaw, phys.xquat[row.obj])
    turning = row.place_turn & (phase == CARRY) & (jnp.linalg.norm((target - tcp)[:2]) < PLACE_TURN_NEAR_M)
    rot_action, rot_err = _rot_action(cfg, rot_des, tcp_rot)
    # Descend only while centred over the grasp point and turned to the grasp: a finger landing on
    # a rim pushes the object away.
    off_centre = (jnp.linalg.norm((grasp - tcp)[:2]) > 0.004) | (rot_err > DESCEND_ROT_TOL)
    target = jnp.where((phase == DESCEND) & off_centre, target.at[2].set(jnp.maximum(tcp[2], grasp[2] + 0.03)),
                       target)
    err = target - tcp
    # Hold the grasp orientation only while reaching for the object; afterwards keep what we have.
    turn_action = jnp.array([0.0, 0.0, 1.0]) * jnp.clip(cfg.rot_gain * turn / 0.5, -1.0, 1.0)  # as _rot_action
    rot_action = jnp.where(phase <= CLOSE, rot_action, jnp.where(turning, turn_action, 0.0))
    grip = jnp.where((phase >= CLOSE) & (phase <= SLIDE), row.grip, -1.0)

    dist = jnp.linalg.norm(err)
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.06),  # APPROACH
        (jnp.linalg.norm(grasp - tcp) < cfg.pos_tol_m) & (rot_err < DESCEND_ROT_TOL),  # DESCEND: at the grasp point
        timer >= cfg.close_steps,  # CLOSE
        jnp.abs(err[2]) < 0.015,  # LIFT
        (jnp.linalg.norm(err[:2]) < cfg.pos_tol_m) & (~turning | (jnp.abs(turn) < PLACE_YAW_TOL)),  # CARRY
        dist < cfg.pos_tol_m,  # LOWER
        (dist < cfg.pos_tol_m) | ~has_entry,  # SLIDE
        timer >= cfg.release_steps,  # RELEASE
        (dist < 2 * cfg.pos_tol_m) | ~has_entry | (timer >= 20),  # BACKOUT
        (dist < 2 * cfg.pos_tol_m) | (timer >= 20),  # RETREAT
    ])[phase]
    # A grasp is lost if, after closing, the object has left the fingers.
    holding = jnp.linalg.norm(tcp - obj) < jnp.hypot(row.grasp_radius, row.grasp_height) + 0.03
    lost = (phase >= LIFT) & (phase <= SLIDE) & ~holding
    stuck = (timer >= cfg.max_phase_steps) & (phase != RETREAT)
    next_phase = jnp.where(lost | stuck, APPROACH, jnp.where(done_phase, phase + 1, phase))
    step_done = (phase == RETREAT) & done_phase
    pos_action = _servo(cfg, tcp, target)
    holding_phase = (phase >= LIFT) & (phase <= SLIDE)
    pos_action = jnp.where(holding_phase, jnp.clip(pos_action, -row.carry_speed, row.carry_speed), pos_action)
    action = jnp.concatenate([pos_action, rot_action, grip[None]])
    return action, next_phase, step_done


def _hold(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    del cfg, row, phys
    return jnp.array([0, 0, 0, 0, 0, 0, -1], jnp.float32), phase, jnp.bool_(False)


# drawer phases (open_drawer / close_drawer)
D_APPROACH, D_INSERT, D_CLOSE, D_MOVE, D_RELEASE, D_RETREAT = range(6)
DRAWER_STANDOFF_M = 0.10   # TCP in front of the handle before going in
DRAWER_OVERSHOOT_M = 0.01  # move the slide this far past its goal
DRAWER_SPEED_M = 0.015     # per step while pulling or pushing (the slide's damping is 50 N s/m)
DRAWER_PREOPEN_ACTION = 0.35   # gripper action for a 1.3 cm finger opening


def drawer_frame(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(handle [3], standoff [3] (the approach point is handle + standoff), insert [] (the TCP goes
    to handle + insert * axis, from the side), hand orientation [3, 3] while reaching the handle)
    of a drawer row."""
    opening = row.kind == OPEN_DRAWER
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    handle = phys.geom_xpos[row.handle_geom]
    into = row.axis                                  # world direction of +q: into the cabinet
    up = jnp.array([0.0, 0.0, 1.0])
    level = jnp.stack([jnp.cross(-up, into), -up, into], 1)
    above = _down_frame(_closing_axis(cfg, phys, tcp_rot[:, 1], into))
    rot_des = jnp.where(row.from_above, above, level)
    # opening: the pads straddle the bar; closing: closed fingers push on the bar's front
    insert = jnp.where(opening, 0.002, -0.012)
    standoff = jnp.where(row.from_above, 0.08 * up, -DRAWER_STANDOFF_M * into)
    return handle, standoff, insert, rot_des


def _drawer(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    """Open (pinch the handle bar, pull) or close (push the handle) a drawer along row.axis.

    A top drawer is pinched from above, the fingers straddling the bar (the inner one in the gap
    behind it). Lower drawers are reached horizontally, the hand pointing into the cabinet and
    the fingers closing vertically round the bar: from above, the hand's collision box would hit
    the drawer above. Backing away, the hand turns down again.
    """
    opening = row.kind == OPEN_DRAWER
    tcp = phys.site_xpos[cfg.tcp_site]
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    into = row.axis                                  # world direction of +q: into the cabinet
    up = jnp.array([0.0, 0.0, 1.0])
    q = phys.qpos[row.joint_adr]
    handle, standoff, insert, rot_des = drawer_frame(cfg, row, phys)
    home = _down_frame(_closing_axis(cfg, phys, tcp_rot[:, 1], jnp.array([0.0, 1.0, 0.0])))
    rot_des = jnp.where(phase == D_RETREAT, home, rot_des)
    rot_action, rot_err = _rot_action(cfg, rot_des, tcp_rot)
    dq = row.joint_goal - q
    move = dq + jnp.sign(dq) * DRAWER_OVERSHOOT_M
    retreat = jnp.where(row.from_above, handle + 0.12 * up - 0.05 * into,
                        handle - 0.15 * into + 0.10 * up)
    targets = jnp.stack([
        handle + standoff,                                                  # D_APPROACH
        handle + jnp.where(row.from_above, 0.0, insert) * into,             # D_INSERT
        handle + jnp.where(row.from_above, 0.0, insert) * into,             # D_CLOSE
        tcp + jnp.clip(move, -DRAWER_SPEED_M, DRAWER_SPEED_M) * into,       # D_MOVE
        tcp,                                                                # D_RELEASE
        retreat,                                                            # D_RETREAT
    ])
    target = targets[phase]
    err = target - tcp
    dist = jnp.linalg.norm(err)
    past = jnp.where(opening, q < row.joint_goal, q > row.joint_goal)
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.08),
        dist < 0.006,
        (timer >= cfg.close_steps + 2) | ~opening,
        past,
        (timer >= cfg.release_steps) | ~opening,
        ((dist < 2 * cfg.pos_tol_m) & (rot_err < 0.1)) | (timer >= 40),
    ])[phase]
    # from above, the fingers go down part-open: the inner pad fits the 2.2 cm gap behind the bar
    open_action = jnp.where(row.from_above & (phase <= D_INSERT), DRAWER_PREOPEN_ACTION, -1.0)
    grip = jnp.where(opening & ((phase == D_CLOSE) | (phase == D_MOVE)), 1.0,
                     jnp.where(opening, open_action, 1.0))
    # lost the handle while pulling: start again
    lost = (phase == D_MOVE) & (jnp.linalg.norm(handle - tcp) > 0.04)
    stuck = (timer >= cfg.max_phase_steps) & (phase != D_RETREAT)
    next_phase = jnp.where(lost | stuck, D_APPROACH, jnp.where(done_phase, phase + 1, phase))
    action = jnp.concatenate([_servo(cfg, tcp, target), rot_action, grip[None]])
    return action, next_phase, (phase == D_RETREAT) & done_phase


# knob phases (turn_on)
K_APPROACH, K_DESCEND, K_CLOSE, K_TURN, K_RELEASE, K_RETREAT = range(6)
KNOB_TURN_GAIN = 0.6       # rotation action per rad of remaining turn (at most 0.3 rad per step)


def knob_frame(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState):
    """(grasp point [3]: on the knob's axis at its grip bar's height, hand orientation [3, 3] that
    pinches the bar from above) of a turn_on row."""
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    bar = phys.geom_xpos[row.handle_geom]
    axis_xy = phys.xpos[row.obj]                     # the hinge passes through the knob body's origin
    bar_y = phys.geom_xmat[row.handle_geom][:, 1]     # across the bar
    rot_des = _down_frame(_closing_axis(cfg, phys, tcp_rot[:, 1], bar_y * jnp.array([1.0, 1.0, 0.0])))
    return jnp.array([axis_xy[0], axis_xy[1], bar[2]]), rot_des


def _turn_knob(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    """Pinch the knob's grip bar from above and turn the wrist about the knob's (vertical) axis."""
    tcp = phys.site_xpos[cfg.tcp_site]
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    grasp, rot_des = knob_frame(cfg, row, phys)
    rot_action, rot_err = _rot_action(cfg, rot_des, tcp_rot)
    q = phys.qpos[row.joint_adr]
    targets = jnp.stack([
        grasp + jnp.array([0.0, 0.0, 0.08]),
        grasp, grasp, grasp, tcp,
        grasp + jnp.array([0.0, 0.0, 0.10]),
    ])
    target = targets[phase]
    err = target - tcp
    dist = jnp.linalg.norm(err)
    turn = jnp.clip(KNOB_TURN_GAIN * (row.joint_goal + 0.1 - q), 0.0, 0.6)
    rot_action = jnp.where(phase <= K_CLOSE, rot_action,
                           jnp.where(phase == K_TURN, jnp.array([0.0, 0.0, 1.0]) * turn, 0.0))
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.06),
        dist < 0.005,
        timer >= cfg.close_steps,
        q >= row.joint_goal,
        timer >= cfg.release_steps,
        (dist < 2 * cfg.pos_tol_m) | (timer >= 20),
    ])[phase]
    grip = jnp.where((phase >= K_CLOSE) & (phase <= K_TURN), 1.0, -1.0)
    stuck = (timer >= cfg.max_phase_steps) & (phase != K_RETREAT)
    next_phase = jnp.where(stuck, K_APPROACH, jnp.where(done_phase, phase + 1, phase))
    action = jnp.concatenate([_servo(cfg, tcp, target), rot_action, grip[None]])
    return action, next_phase, (phase == K_RETREAT) & done_phase


# push phases
P_APPROACH, P_DESCEND, P_PUSH, P_RETREAT = range(4)
PUSH_SPEED = 0.4           # at most 2 cm per step while pushing
PUSH_TOL_M = 0.008


def _push(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    """Slide an object on the table: closed fingers low behind it, pushing toward the target.

    row.grasp_radius: TCP distance from the object's origin when the pads touch its edge;
    row.grasp_height: TCP height above the origin while pushing; row.grasp_axis: world yaw of the
    line the closed fingers (and the hand's collision box) lie along.
    """
    tcp = phys.site_xpos[cfg.tcp_site]
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    obj = phys.xpos[row.obj]
    goal = _target_point(row, phys)
    to_goal = (goal - obj) * jnp.array([1.0, 1.0, 0.0])
    remaining = jnp.linalg.norm(to_goal)
    d = to_goal / jnp.maximum(remaining, 1e-6)
    behind = obj - d * (row.grasp_radius + 0.02) + jnp.array([0.0, 0.0, 1.0]) * row.grasp_height
    contact = obj - d * row.grasp_radius + jnp.array([0.0, 0.0, 1.0]) * row.grasp_height
    # closed fingers side by side along the plan's world axis: the hand's long collision box
    # lies along it, so it can be kept clear of what stands beside the path (drawer handles)
    axis = jnp.stack([jnp.cos(row.grasp_axis), jnp.sin(row.grasp_axis), 0.0])
    rot_action, rot_err = _rot_action(cfg, _down_frame(_closing_axis(cfg, phys, tcp_rot[:, 1], axis)), tcp_rot)
    targets = jnp.stack([
        behind + jnp.array([0.0, 0.0, 0.06]),
        behind,
        contact + d * jnp.minimum(remaining, 0.03),
        jnp.array([tcp[0], tcp[1], obj[2] + 0.12]),
    ])
    target = targets[phase]
    err = target - tcp
    dist = jnp.linalg.norm(err)
    pos_action = _servo(cfg, tcp, target)
    pos_action = jnp.where(phase == P_PUSH, jnp.clip(pos_action, -PUSH_SPEED, PUSH_SPEED), pos_action)
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.1),
        dist < cfg.pos_tol_m,
        remaining < PUSH_TOL_M,
        (dist < 2 * cfg.pos_tol_m) | (timer >= 20),
    ])[phase]
    # off the push line (the object turned or slid sideways): line up again
    off_line = (phase == P_PUSH) & (jnp.linalg.norm((tcp - contact)[:2]) > 0.05)
    stuck = (timer >= cfg.max_phase_steps) & (phase != P_RETREAT)
    next_phase = jnp.where(off_line | stuck, P_APPROACH, jnp.where(done_phase, phase + 1, phase))
    action = jnp.concatenate([pos_action, rot_action, jnp.ones(1)])
    return action, next_phase, (phase == P_RETREAT) & done_phase


# door phases (close_door)
C_APPROACH, C_DESCEND, C_PUSH, C_RETREAT = range(4)
DOOR_PUSH_AT_M = 0.19          # along the door from its hinge
DOOR_LEAD_RAD = 0.25           # the pushing point runs this far ahead of the door on its arc
DOOR_CONTACT_M = 0.0215        # TCP to the door's mid-plane when a pad touches it


def _close_door(cfg: ExpertConfig, row: ExpertPlan, phys: PhysState, phase, timer):
    """Push a hinged door shut: the pads on the face that leads when the door closes, high on the
    door so the hand's collision box passes over its top edge; the push follows the door's arc.

    row.obj: the door's body (origin on the hinge, door along its +x); row.grasp_height: TCP
    height above the hinge's origin while pushing.
    """
    tcp = phys.site_xpos[cfg.tcp_site]
    tcp_rot = phys.site_xmat[cfg.tcp_site]
    hinge = phys.xpos[row.obj]
    q = phys.qpos[row.joint_adr]
    up = jnp.array([0.0, 0.0, 1.0])

    rot = _quat_rot(phys.xquat[row.obj])
    along = rot[:, 0] * jnp.array([1.0, 1.0, 0.0])
    along = along / jnp.maximum(jnp.linalg.norm(along), 1e-6)
    lead = jnp.clip(row.joint_goal - q, 0.0, DOOR_LEAD_RAD)
    c, s = jnp.cos(lead), jnp.sin(lead)
    ahead = jnp.stack([c * along[0] - s * along[1], s * along[0] + c * along[1], 0.0])   # turned toward closed
    tangent = jnp.cross(up, ahead)                   # where the door's points move as it closes
    push_z = row.grasp_height * up
    contact = hinge + DOOR_PUSH_AT_M * ahead - DOOR_CONTACT_M * tangent + push_z
    behind = hinge + DOOR_PUSH_AT_M * along - (DOOR_CONTACT_M + 0.03) * jnp.cross(up, along) + push_z
    rot_action, rot_err = _rot_action(cfg, _down_frame(_closing_axis(cfg, phys, tcp_rot[:, 1], along)), tcp_rot)
    targets = jnp.stack([
        behind + 0.08 * up,
        behind,
        contact,
        tcp - 0.05 * tangent + 0.10 * up,
    ])
    target = targets[phase]
    err = target - tcp
    dist = jnp.linalg.norm(err)
    pos_action = _servo(cfg, tcp, target)
    pos_action = jnp.where(phase == C_PUSH, jnp.clip(pos_action, -PUSH_SPEED, PUSH_SPEED), pos_action)
    rot_action = jnp.where(phase <= C_DESCEND, rot_action, 0.0)
    done_phase = jnp.stack([
        (dist < cfg.pos_tol_m) & (rot_err < 0.1),
        dist < cfg.pos_tol_m,
        q > row.joint_goal,
        (dist < 2 * cfg.pos_tol_m) | (timer >= 20),
    ])[phase]
    stuck = (timer >= cfg.max_phase_steps) & (phase != C_RETREAT)
    next_phase = jnp.where(stuck, C_APPROACH, jnp.where(done_phase, phase + 1, phase))
    action = jnp.concatenate([pos_action, rot_action, jnp.ones(1)])
    return action, next_phase, (phase == C_RETREAT) & done_phase


_PRIMITIVES = {NONE: _hold, PICK_PLACE: _pick_place, OPEN_DRAWER: _drawer, CLOSE_DRAWER: _drawer,
               TURN_ON: _turn_knob, PUSH: _push, CLOSE_DOOR: _close_door}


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


def expert_agent(cfg: ExpertConfig, plan_row: ExpertPlan) -> Agent:
    """The expert as an `envs.rollout.Agent` for one world: `plan_row` is its task's plan (one row
    of `task_expert`'s stacked plans); its carry is the `ExpertState`. It never looks at the key."""
    return Agent(lambda state: expert_init(),
                 lambda est, state, key: (*expert_step(cfg, plan_row, state.pipeline_state, est), {}))

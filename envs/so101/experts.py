"""Scripted SO-101 experts for the HeteroMotion tasks: pure functions of the simulator state.

An expert is a plan, a tuple of primitives run in order, each a small phase machine:
  * PickPlace: hover over a grasp point beside the object, descend, close, lift, carry the object
    over its release point, lower, open, retreat. The release point is a function of the current
    state (a cup, the bin, the hand's palm, a spot next to another object), so it follows moving
    targets; a lost grasp or a stuck phase restarts the primitive.
  * Push: hover behind the object (seen from its goal), descend to just above the table with the
    jaws closed, push along the object-to-goal line until a stop test holds, back off, retreat.
    Drifting off the line lifts and re-approaches.
The expert's own state is three integers (primitive, phase, steps in phase), so it can label any
state a policy visits and runs in the same jitted program as physics.

Actions are LeRobot-style absolute joint targets [6] (rad). Motion is planned in joint space from
the previous command (`phys.ctrl`): each step moves the commanded TCP at most `speed` toward the
phase's target (clipped to the arm's reach) and takes two clamped damped-least-squares steps for it
(`_ik_step`: envs.so101.robot's five task rows, joints at their range ends taken out of the solve), with
the jaws' pitch set by height (straight down near the table, up to 38 deg off vertical higher up,
where the wrist_flex range ends) and the closing direction turned onto the object's faces, across
the arm's radial plane where the object allows it.

Grasp geometry of the SO-101 (envs/so101/robot.py, so101.xml): the TCP's z axis is the closing
direction; the fixed jaw's inner face is 1 mm on the -z side of the TCP, the moving jaw opens on
the +z side. So the TCP is placed half an object width (plus a few mm) from the object's centre,
with the fixed jaw beside one face, and the closing moving jaw presses the object onto it.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Callable, NamedTuple

import jax
import jax.numpy as jnp
import numpy as np

from envs.errors import ArvlaError, lookup
from envs.so101 import robot as so101
from envs.so101 import scene as sc
from envs.geometry import quat_to_mat, yaw_of_quat
from envs.physics import PhysState
from envs.rollout import Agent
from envs.so101 import tasks as hm

APPROACH, DESCEND, CLOSE, LIFT, CARRY, LOWER, RELEASE, RETREAT = range(8)
PICK_PHASES = ("approach", "descend", "close", "lift", "carry", "lower", "release", "retreat")
P_APPROACH, P_DESCEND, P_PUSH, P_BACKOFF, P_RETREAT, P_LIFTOFF = range(6)
PUSH_PHASES = ("approach", "descend", "push", "backoff", "retreat", "liftoff")

GRIP_CLOSED_RAD = -0.17453  # the servo's lower ctrl limit: presses the jaws together
GRIP_PUSH_RAD = 0.0  # jaws side by side while pushing
READY_TCP_M = (0.15, 0.0, 0.10)  # where the TCP waits for a gate (base frame): out of the hand's way
ROLL_SAFE_RAD = 2.6  # wrist_roll range is +-2.744 rad
PITCH_WEIGHT = 0.5  # pitch row of the expert's IK relative to envs.so101.ik_step's: position first
LIMIT_MARGIN_RAD = 0.01  # the expert's joint targets stay this far inside the joint ranges
MIN_RADIUS_M, MAX_RADIUS_M = 0.07, 0.29  # TCP targets are clipped to this distance from the pan axis


class ExpertState(NamedTuple):
    step: jax.Array  # int32 [] index of the running primitive; len(plan) when finished
    phase: jax.Array  # int32 []
    timer: jax.Array  # int32 [] steps spent in the phase


@dataclasses.dataclass(frozen=True)
class ExpertConfig:
    speed_m_s: float = 0.3  # TCP speed limit while moving freely
    push_speed_m_s: float = 0.08  # ... while pushing
    control_hz: float = 30.0
    hover_m: float = 0.05  # above the grasp / push point before descending
    carry_height_m: float = 0.09  # TCP above the table while carrying (clears 6 cm objects)
    grasp_clearance_m: float = 0.004  # fixed jaw to object face before closing
    push_height_m: float = 0.012  # TCP above the table while pushing (jaw tips 5 mm up)
    pos_tol_m: float = 0.006
    roll_tol_rad: float = 0.08
    close_steps: int = 9
    release_steps: int = 8
    max_phase_steps: int = 150  # a phase stuck this long restarts the primitive
    ik: so101.IKConfig = so101.IKConfig(max_step_rad=0.12)  # per IK iteration, two per step: 7 rad/s


@dataclasses.dataclass(frozen=True)
class Grasp:
    half_width_m: float  # object half-size along the closing direction
    height_m: float  # TCP height above the object's origin at the grasp
    open_rad: float  # gripper opening while approaching
    n_faces: int  # closing directions 2 pi / n_faces apart (4: any side of a square)
    face_yaw_rad: float = 0.0  # first closing direction relative to the object's x axis


GRASPS = {
    "block": Grasp(sc.BLOCK_HALF_M, sc.BLOCK_HALF_M, 0.8, 4),
    "cracker": Grasp(sc.CRACKER_HALF_M[1], 0.010, 0.7, 2, math.pi / 2),  # across the narrow side
    "marker": Grasp(sc.MARKER_HALF_M[1], 0.009, 0.6, 2, math.pi / 2),  # across the long axis
}

Fn = Callable[[sc.So101SceneInfo, PhysState, jax.Array], jax.Array]  # (info, phys, goal) -> array


@dataclasses.dataclass(frozen=True)
class PickPlace:
    obj: str
    place: Fn  # world position [3] of the object's origin when released
    place_dir: Fn | None = None  # closing direction [3] wanted at release (None: keep the grasp's)
    gate_pick: Fn | None = None  # descend only once this holds
    gate_place: Fn | None = None  # lower only once this holds
    place_tol_m: float | None = None  # release-point tolerance (default ExpertConfig.pos_tol_m)


@dataclasses.dataclass(frozen=True)
class Push:
    obj: str
    goal: Fn  # world xy [2] the object is pushed toward
    done: Fn  # stop pushing


def _grasp_of(name: str) -> Grasp:
    return GRASPS["block" if name.startswith("block_") else name]


# ------------------------------------------------------------------------------------ motion


def _pitch_for_height(height_m):
    """Jaw pitch below horizontal for a TCP `height_m` above the table: 90 deg up to 3 cm, then
    tilting 4 rad/m (wrist_flex reaches its limit pointing straight down above ~8 cm)."""
    return jnp.clip(jnp.pi / 2 - 4.0 * (height_m - 0.03), 0.9, jnp.pi / 2)


def _roll_error(kin: so101.ArmKinematics, close_dir):
    """Rotation about the approach axis taking the closing direction onto `close_dir` (rad)."""
    approach, closing = kin.tcp_rot[:, 0], kin.tcp_rot[:, 2]
    want = close_dir - (close_dir @ approach) * approach
    return jnp.arctan2(approach @ jnp.cross(closing, want), closing @ want)


def _ik_step(cfg: ExpertConfig, q, dpos, dpitch, droll):
    """One clamped, weighted damped-least-squares step for the arm joints q [5] (base frame).

    The same five task rows as envs.so101.ik_step (TCP position, pitch, roll), with the pitch row
    weighted down (PITCH_WEIGHT) so that, where the target pose is out of reach, position wins;
    a joint at its range end that the step would push further is taken out of the solve (its
    column zeroed, re-solved once), so the arm slides along its limits instead of sticking there.
    """
    kin = so101.forward_kinematics(q)
    jac_pos, jac_rot = so101.tcp_jacobian(kin)
    approach = kin.tcp_rot[:, 0]
    w = cfg.ik.rot_weight_m
    jac = jnp.concatenate([jac_pos, PITCH_WEIGHT * w * (kin.joint_axis[1] @ jac_rot)[None, :],
                           w * (approach @ jac_rot)[None, :]])  # (5 rows, 5 joints)
    err = jnp.concatenate([dpos, jnp.reshape(PITCH_WEIGHT * w * dpitch, (1,)), jnp.reshape(w * droll, (1,))])
    lo = jnp.asarray(so101.JOINT_RANGES_RAD[:5, 0], q.dtype) + LIMIT_MARGIN_RAD
    hi = jnp.asarray(so101.JOINT_RANGES_RAD[:5, 1], q.dtype) - LIMIT_MARGIN_RAD

    def solve(mask, err):
        jm = jac * mask[None, :]
        return jm.T @ jnp.linalg.solve(jm @ jm.T + cfg.ik.damping_m**2 * jnp.eye(5, dtype=q.dtype), err)

    dq = solve(jnp.ones(5, q.dtype), err)
    blocked = ((q <= lo) & (dq < 0)) | ((q >= hi) & (dq > 0))
    # wrist_roll stays in the solve while the roll target leads it away from its range end
    roll_out = ((q[4] <= lo[4]) & (droll > 0)) | ((q[4] >= hi[4]) & (droll < 0))  # droll > 0 lowers q[4]
    blocked = blocked.at[4].set(blocked[4] & roll_out)
    # with wrist_roll at its end the roll row is dropped too: shoulder_pan must not turn for it
    err = err.at[4].multiply(jnp.where(blocked[4], 0.0, 1.0))
    dq = solve(jnp.where(blocked, 0.0, 1.0).astype(q.dtype), err)
    dq = dq / jnp.maximum(1.0, jnp.max(jnp.abs(dq)) / cfg.ik.max_step_rad)
    return jnp.clip(q + dq, lo, hi)


def _move(cfg: ExpertConfig, info: sc.So101SceneInfo, phys: PhysState, target_w, close_dir, grip, speed):
    """Joint targets [6] one step toward TCP position `target_w` (world) with the closing direction
    turned toward `close_dir` (world, or None to keep it) and the gripper at `grip` (rad)."""
    q = phys.ctrl[jnp.asarray(info.robot_actuators[:5])]
    base = jnp.asarray(info.robot_base_pos, jnp.float32)
    kin = so101.forward_kinematics(q)
    # keep the target inside the arm's horizontal reach, so the IK never chases a point it cannot get to
    pan = jnp.asarray(sc.PAN_AXIS_XY, jnp.float32)
    radial = target_w[:2] - base[:2] - pan
    r = jnp.linalg.norm(radial)
    r_ok = jnp.clip(r, MIN_RADIUS_M, MAX_RADIUS_M)
    target_b = jnp.concatenate([pan + radial * (r_ok / jnp.maximum(r, 1e-9)), (target_w[2] - base[2])[None]])
    delta = target_b - kin.tcp_pos
    dist = jnp.linalg.norm(delta)
    goal = kin.tcp_pos + delta * jnp.minimum(1.0, speed / cfg.control_hz / jnp.maximum(dist, 1e-9))
    pitch = _pitch_for_height(goal[2])
    for _ in range(2):
        kin = so101.forward_kinematics(q)
        dpitch = jnp.clip(pitch - so101.tcp_pitch_rad(kin), -0.15, 0.15)
        if close_dir is None:
            droll = 0.0
        else:  # the short way round, unless it runs wrist_roll past its range: then the long way
            short = _roll_error(kin, close_dir)
            long = short - 2 * jnp.pi * jnp.sign(short)
            # (+ about the approach axis = - wrist_roll: its axis points back along the forearm)
            droll = jnp.clip(jnp.where(jnp.abs(q[4] - short) <= ROLL_SAFE_RAD, short, long), -0.2, 0.2)
        q = _ik_step(cfg, q, goal - kin.tcp_pos, dpitch, droll)
    return jnp.concatenate([q, jnp.reshape(jnp.asarray(grip, jnp.float32), (1,))])


def _roll_joint_after(roll_now, closing, target) -> jax.Array:
    """wrist_roll once the closing direction has turned from `closing` onto `target` [3] by the
    short way about the vertical (jaws pointing down: the joint turns with +z, its axis runs up
    the forearm)."""
    turn = jnp.arctan2(closing[0] * target[1] - closing[1] * target[0], closing[:2] @ target[:2])
    return roll_now + turn


def _tcp(info, phys) -> jax.Array:
    return phys.site_xpos[info.tcp_site]


def _closing_dir(info, phys) -> jax.Array:
    """The commanded closing direction (world) [3]."""
    q = phys.ctrl[jnp.asarray(info.robot_actuators[:5])]
    return so101.forward_kinematics(q).tcp_rot[:, 2]


def _grasp_dir(candidate_yaws, radial, roll_now) -> jax.Array:
    """Closing direction for a grasp, of the horizontal directions at `candidate_yaws` [n].

    Closing across the arm's radial plane (wrist roll +-90 deg) keeps the pads' faces vertical
    whatever the jaws' pitch, so the pitch can give way near the base and up high without tilting
    the pinch; among such directions the smaller wrist roll wins (with the jaws pointing down,
    roll 0 closes along `radial`, the outward horizontal direction [3]), then the one nearest the
    commanded roll `roll_now` (rad), so that the choice does not flip between steps.
    """
    dirs = jnp.stack([jnp.cos(candidate_yaws), jnp.sin(candidate_yaws), jnp.zeros_like(candidate_yaws)], -1)
    tangential = jnp.array([-radial[1], radial[0], 0.0])
    roll = jnp.arctan2(dirs @ tangential, dirs @ radial)  # wrist roll that closes along each
    score = jnp.abs(jnp.sin(roll)) - 0.3 * jnp.abs(roll) - 0.1 * jnp.abs(roll - roll_now)
    return jax.nn.one_hot(jnp.argmax(score), dirs.shape[0]) @ dirs


def _advance(phase, timer, done, restart, cfg: ExpertConfig, terminal_phase: int, restart_phase: int):
    stuck = (timer >= cfg.max_phase_steps) & (phase != terminal_phase)
    finished = (phase == terminal_phase) & done
    nxt = jnp.where(restart | stuck, restart_phase, jnp.where(done & ~finished, phase + 1, phase))
    return nxt, finished


# ------------------------------------------------------------------------------------ primitives


def _pick_place(cfg: ExpertConfig, prim: PickPlace, info, phys: PhysState, goal, phase, timer):
    grasp = _grasp_of(prim.obj)
    body = info.body(prim.obj)
    obj = phys.xpos[body]
    tcp = _tcp(info, phys)
    closing_now = _closing_dir(info, phys)
    table_z = info.table_top_z

    yaws = yaw_of_quat(phys.xquat[body]) + grasp.face_yaw_rad + jnp.arange(grasp.n_faces) * (2 * jnp.pi / grasp.n_faces)
    radial = obj[:2] - jnp.asarray(info.robot_base_pos[:2], jnp.float32) - jnp.asarray(sc.PAN_AXIS_XY, jnp.float32)
    radial = radial / jnp.maximum(jnp.linalg.norm(radial), 1e-6)
    face = _grasp_dir(yaws, jnp.concatenate([radial, jnp.zeros(1)]), phys.ctrl[info.robot_actuators[4]])
    grasp_pt = (obj - face * (grasp.half_width_m + cfg.grasp_clearance_m - 0.001)
                + jnp.array([0.0, 0.0, grasp.height_m]))
    hover = grasp_pt + jnp.array([0.0, 0.0, cfg.hover_m])

    place = prim.place(info, phys, goal)
    offset = tcp - obj  # the held object's offset from the TCP
    release_tcp = place + offset
    carry_z = jnp.maximum(table_z + cfg.carry_height_m, place[2] + grasp.height_m + 0.03)
    place_dir = None if prim.place_dir is None else prim.place_dir(info, phys, goal)
    roll_now = phys.ctrl[info.robot_actuators[4]]
    if place_dir is not None:  # either sign: the one that leaves wrist_roll nearer the middle of its range
        flip = jnp.abs(_roll_joint_after(roll_now, closing_now, -place_dir)) < jnp.abs(
            _roll_joint_after(roll_now, closing_now, place_dir))
        place_dir = jnp.where(flip, -place_dir, place_dir)
    tcp_cmd = jnp.asarray(info.robot_base_pos, jnp.float32) + so101.forward_kinematics(
        phys.ctrl[jnp.asarray(info.robot_actuators[:5])]).tcp_pos

    aligned_xy = jnp.linalg.norm((grasp_pt - tcp)[:2]) < 0.005
    descend_to = jnp.where(aligned_xy, grasp_pt, grasp_pt.at[2].set(jnp.maximum(tcp[2], grasp_pt[2] + 0.02)))
    gate_pick = True if prim.gate_pick is None else prim.gate_pick(info, phys, goal)
    gate_place = True if prim.gate_place is None else prim.gate_place(info, phys, goal)
    hold_high = jnp.stack([tcp[0], tcp[1], carry_z])
    ready = jnp.asarray(info.robot_base_pos, jnp.float32) + jnp.asarray(READY_TCP_M, jnp.float32)
    targets = jnp.stack([
        jnp.where(gate_pick, hover, ready),  # APPROACH (wait near the base until the gate opens)
        descend_to,  # DESCEND
        tcp_cmd,  # CLOSE (hold still: the grasp point moves as the jaw pushes the object)
        hold_high,  # LIFT
        jnp.where(gate_place, jnp.concatenate([release_tcp[:2], carry_z[None]]), hold_high),  # CARRY
        release_tcp,  # LOWER
        tcp_cmd,  # RELEASE
        hold_high,  # RETREAT
    ])
    target = targets[phase]
    grip = jnp.where((phase >= CLOSE) & (phase <= LOWER), GRIP_CLOSED_RAD, grasp.open_rad)
    if place_dir is None:
        close_dir = jnp.where(phase <= DESCEND, face, closing_now)
    else:
        close_dir = jnp.where(phase <= DESCEND, face, jnp.where((phase >= CARRY) & (phase <= LOWER), place_dir,
                                                                 closing_now))
    action = _move(cfg, info, phys, target, close_dir, grip, cfg.speed_m_s)

    err = jnp.linalg.norm(target - tcp)
    place_tol = cfg.pos_tol_m if prim.place_tol_m is None else prim.place_tol_m
    roll_ok = jnp.abs(_roll_error(so101.forward_kinematics(action[:5]), face)) < cfg.roll_tol_rad
    done = jnp.stack([
        (err < cfg.pos_tol_m) & roll_ok & gate_pick,
        aligned_xy & (err < cfg.pos_tol_m),
        timer >= cfg.close_steps,
        tcp[2] > carry_z - 0.012,
        (jnp.linalg.norm((target - tcp)[:2]) < place_tol) & gate_place,
        err < place_tol,
        timer >= cfg.release_steps,
        tcp[2] > carry_z - 0.012,
    ])[phase]
    centre = obj + jnp.array([0.0, 0.0, grasp.height_m])
    lost = (phase >= LIFT) & (phase <= LOWER) & (jnp.linalg.norm(tcp - centre) > grasp.half_width_m + 0.03)
    nxt, finished = _advance(phase, timer, done, lost, cfg, RETREAT, APPROACH)
    return action, nxt, finished


def _push(cfg: ExpertConfig, prim: Push, info, phys: PhysState, goal, phase, timer):
    body = info.body(prim.obj)
    obj = phys.xpos[body]
    tcp = _tcp(info, phys)
    goal_xy = prim.goal(info, phys, goal)
    to_goal = goal_xy - obj[:2]
    u2 = to_goal / jnp.maximum(jnp.linalg.norm(to_goal), 1e-6)
    u = jnp.concatenate([u2, jnp.zeros(1)])
    across = jnp.array([-u2[1], u2[0], 0.0])
    rel_yaw = jnp.arctan2(u2[1], u2[0]) - yaw_of_quat(phys.xquat[body])
    extent = sc.BLOCK_HALF_M * (jnp.abs(jnp.cos(rel_yaw)) + jnp.abs(jnp.sin(rel_yaw)))  # block along u
    pusher_half = 0.011
    push_z = info.table_top_z + cfg.push_height_m
    start = obj - u * (extent + pusher_half + 0.012)
    start = start.at[2].set(push_z)
    lead = obj - u * (extent + pusher_half - 0.008)
    lead = lead.at[2].set(push_z)
    backoff = tcp - u * 0.02
    up = tcp.at[2].set(push_z + cfg.hover_m)

    targets = jnp.stack([start + jnp.array([0.0, 0.0, cfg.hover_m]), start, lead, backoff, up, up])
    target = targets[phase]
    face = jnp.where((across @ _closing_dir(info, phys)) < 0, -across, across)  # pads' wide side on the object
    speed = jnp.where(phase == P_PUSH, cfg.push_speed_m_s, cfg.speed_m_s)
    action = _move(cfg, info, phys, target, face, GRIP_PUSH_RAD, speed)

    err = jnp.linalg.norm(target - tcp)
    rel = tcp - obj
    off_line = (jnp.abs(rel @ across) > 0.012) | (rel @ u > -extent)
    stop = prim.done(info, phys, goal)
    done = jnp.stack([
        err < cfg.pos_tol_m,
        err < cfg.pos_tol_m,
        stop,
        timer >= 2,  # three steps back along the push line
        err < cfg.pos_tol_m,
        err < cfg.pos_tol_m,
    ])[phase]
    # drifting off the line while pushing: lift (P_LIFTOFF) and approach again
    nxt = jnp.where(done, phase + 1, phase)
    nxt = jnp.where((phase == P_PUSH) & off_line & ~stop, P_LIFTOFF, nxt)
    nxt = jnp.where((phase == P_LIFTOFF) & done, P_APPROACH, nxt)
    stuck = timer >= cfg.max_phase_steps
    nxt = jnp.where(stuck & (phase != P_RETREAT), P_LIFTOFF, nxt)
    finished = (phase == P_RETREAT) & done
    return action, jnp.where(finished, phase, nxt), finished


def expert_init() -> ExpertState:
    return ExpertState(jnp.int32(0), jnp.int32(0), jnp.int32(0))


def expert_step(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo, phys: PhysState, goal: jax.Array,
                est: ExpertState) -> tuple[jax.Array, ExpertState]:
    """One expert step: (joint targets [6] rad, next ExpertState). plan: primitives (static)."""
    def branch(prim):
        fn = _pick_place if isinstance(prim, PickPlace) else _push
        return lambda phase, timer: fn(cfg, prim, info, phys, goal, phase, timer)

    def hold(phase, timer):
        q = phys.ctrl[jnp.asarray(info.robot_actuators)]
        return q, phase, jnp.bool_(False)

    branches = [branch(p) for p in plan] + [hold]
    action, nxt, finished = jax.lax.switch(jnp.minimum(est.step, len(plan)), branches, est.phase, est.timer)
    step = jnp.where(finished, est.step + 1, est.step)
    phase = jnp.where(finished, 0, nxt)
    timer = jnp.where((phase == est.phase) & (step == est.step), est.timer + 1, 0)
    return action.astype(jnp.float32), ExpertState(step.astype(jnp.int32), phase.astype(jnp.int32),
                                                    timer.astype(jnp.int32))


# ------------------------------------------------------------------------------------ plans


def expert_agent(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo) -> Agent:
    """The expert as an `envs.rollout.Agent` for one world of a task whose plan is `plan`
    (`plan_for(task)`); it reads the episode's goal from `state.info["goal"]`."""
    def act(est, state, key):
        action, est = expert_step(cfg, plan, info, state.pipeline_state, state.info["goal"], est)
        return action, est, {}

    return Agent(lambda state: expert_init(), act)


def _p(name):
    return lambda info, phys, goal: phys.xpos[info.body(name)]


def _on_table(xy_fn):
    def place(info, phys, goal):
        xy = xy_fn(info, phys, goal)
        return jnp.stack([xy[0], xy[1], jnp.float32(info.table_top_z + 0.004)])
    return place


def _in_bin(spot_xy=(0.0, 0.0)):
    def place(info, phys, goal):
        b = info.body("bin")
        rot = quat_to_mat(phys.xquat[b])
        return phys.xpos[b] + rot @ jnp.array([spot_xy[0], spot_xy[1], sc.BIN_HEIGHT_M + 0.012])
    return place


def _bin_long_axis_across(info, phys, goal):
    """Closing direction that lays a long object along the bin's long side: the bin's y axis."""
    return quat_to_mat(phys.xquat[info.body("bin")])[:, 1]


def _in_cup(cup):
    def place(info, phys, goal):
        return phys.xpos[info.body(cup)] + jnp.array([0.0, 0.0, sc.CUP_HEIGHT_M + 0.01])
    return place


def _on_palm(info, phys, goal):
    return phys.xpos[info.hand_body] + jnp.array([0.0, 0.0, sc.PALM_HALF_M[2] + 0.02])


def _hand_arrived(info, phys, goal):
    return phys.time >= hm.HAND_ARRIVED_S + 0.2


def _sides_target(info, phys, goal):
    y = jnp.where(goal[hm.G_BRANCH] > 0.5, 0.0, goal[hm.G_AUX] * 0.135)
    return jnp.stack([jnp.float32(0.21), y])


def _bin_or_box_target(info, phys, goal):
    box = phys.xpos[info.body("box")] + jnp.array([-0.065, 0.0, 0.0])
    at_box = box.at[2].set(info.table_top_z + 0.004)
    return jnp.where(goal[hm.G_BRANCH] > 0.5, at_box, _in_bin()(info, phys, goal))


def _bowl_target(info, phys, goal):
    bowl = phys.xpos[info.body("bowl")]
    dx = jnp.where(goal[hm.G_BRANCH] > 0.5, -0.075, 0.075)
    return jnp.stack([bowl[0] + dx, bowl[1]])


def _between_blocks(info, phys, goal):
    return 0.5 * (phys.xpos[info.body("block_red")][:2] + phys.xpos[info.body("block_blue")][:2])


def _beside_green(dy):
    def xy(info, phys, goal):
        g = phys.xpos[info.body("block_green")]
        return jnp.stack([g[0], g[1] + dy])
    return xy


def _right_of_marker(info, phys, goal):
    m = phys.xpos[info.body("marker")]
    return jnp.stack([m[0], m[1] - 0.065])


def _slide_goal(info, phys, goal):
    return jnp.stack([phys.xpos[info.body("block_red")][0], jnp.float32(-0.14)])


def _slid(info, phys, goal):
    return phys.xpos[info.body("block_red")][1] <= hm.RIGHT_SIDE_Y_M - 0.012


def _mark_centre(info, phys, goal):
    return phys.xpos[info.body(sc.MARK)][:2]


def _on_mark(info, phys, goal):
    d = phys.xpos[info.body("block_green")][:2] - phys.xpos[info.body(sc.MARK)][:2]
    return jnp.linalg.norm(d) < 0.012


def _box_centre(info, phys, goal):
    return phys.xpos[info.body("box")][:2]


def _touches_box(info, phys, goal):
    return phys.body_contact[info.body("block_yellow"), info.body("box")]


def _stack_on_blue(info, phys, goal):
    return phys.xpos[info.body("block_blue")] + jnp.array([0.0, 0.0, 2 * sc.BLOCK_HALF_M + 0.004])


PLANS: dict[str, tuple] = {
    "cond_sides": (PickPlace("block_green", _on_table(_sides_target)),),
    "cond_bin_or_box": (PickPlace("block_yellow", _bin_or_box_target),),
    "cond_bowl": (PickPlace("block_blue", _on_table(_bowl_target)),),
    "marker_between_blocks": (PickPlace("marker", _on_table(_between_blocks)),),
    "blocks_in_line": (PickPlace("block_red", _on_table(_beside_green(0.065))),
                       PickPlace("block_blue", _on_table(_beside_green(-0.065)))),
    "block_right_of_marker": (PickPlace("block_yellow", _on_table(_right_of_marker)),),
    "slide_block_right": (Push("block_red", _slide_goal, _slid),),
    "push_block_to_region": (Push("block_green", _mark_centre, _on_mark),),
    "push_block_to_box": (Push("block_yellow", _box_centre, _touches_box),),
    "bin_all_but_red": (PickPlace("block_blue", _in_bin((-0.035, 0.0))),
                        PickPlace("block_green", _in_bin((0.035, 0.0)))),
    "bin_all_but_block": (PickPlace("marker", _in_bin((0.0, -0.02)), _bin_long_axis_across),
                          PickPlace("cracker", _in_bin((0.0, 0.03)))),
    "bin_non_blue": (PickPlace("marker", _in_bin((0.0, -0.02)), _bin_long_axis_across),
                     PickPlace("block_red", _in_bin((0.0, 0.03)))),
    "give_block_to_human": (PickPlace("block_red", _on_palm, gate_place=_hand_arrived),),
    "take_block_from_human": (PickPlace("block_blue", _in_bin(), gate_pick=_hand_arrived),),
    "give_cracker_to_human": (PickPlace("cracker", _on_palm, gate_place=_hand_arrived),),
    "pick_place_cup": (PickPlace("block_red", _in_cup("cup_blue")),),
    "stack_blocks": (PickPlace("block_red", _stack_on_blue, place_tol_m=0.003),),
    "sort_blocks": (PickPlace("block_red", _in_cup("cup_red")), PickPlace("block_blue", _in_cup("cup_blue"))),
}


def plan_for(task_name: str) -> tuple:
    """The expert's plan for a HeteroMotion task; ArvlaError lists the tasks that have one."""
    hm.get_task(task_name)
    return lookup(PLANS, task_name, "task with a scripted expert")


# ------------------------------------------------------------------------------------ rollouts


class ExpertEpisodes(NamedTuple):
    success: jax.Array  # bool [B] the goal held at some step
    first_success: jax.Array  # int32 [B] step of the first success (n_steps when never)
    final_success: jax.Array  # bool [B] the goal holds at the last step
    score: jax.Array  # float32 [B] the task's score (running maximum, see heteromotion.score_update)
    plan_step: jax.Array  # int32 [B] primitive the expert ended in (len(plan): finished)
    phase: jax.Array  # int32 [B] and its phase


def make_expert_rollout(env, n_steps: int | None = None, cfg: ExpertConfig | None = None):
    """`rollout(init_indices [B]) -> ExpertEpisodes`: the task's expert from each initial state for
    n_steps (default the task's max_steps), in one jitted scan over steps, vmapped over episodes.

    env: an envs.so101.env.So101Env in "joint" action mode (render off for speed).
    """
    plan = plan_for(env.task.name)
    cfg = cfg or ExpertConfig(control_hz=env.cfg.control_hz)
    n_steps = env.task.max_steps if n_steps is None else n_steps
    if env.cfg.action_mode != "joint":
        raise ArvlaError(f"the expert emits joint targets: make the env with action_mode='joint', "
                         f"not {env.cfg.action_mode!r}")

    def episode(init_index):
        state = env.reset_to(init_index)

        def body(carry, t):
            state, est, first = carry
            action, est = expert_step(cfg, plan, env.scene, state.pipeline_state, state.info["goal"], est)
            state = env.step(state, action)
            first = jnp.where((first == n_steps) & state.info["success"], t + 1, first)
            return (state, est, first), None

        carry = (state, expert_init(), jnp.int32(n_steps))
        (state, est, first), _ = jax.lax.scan(body, carry, jnp.arange(n_steps, dtype=jnp.int32))
        return ExpertEpisodes(first < n_steps, first, state.info["success"], state.info["score"], est.step, est.phase)

    return jax.jit(jax.vmap(episode))


# ------------------------------------------------------------------------------------ measurement


def measure(task_names=None, n_episodes: int = hm.N_INIT_STATES) -> list[dict]:
    """Each expert's success over its task's first `n_episodes` initial states (MuJoCo C, no
    rendering). Host-side loop over tasks; each task is one jitted, vmapped rollout."""
    from envs.so101.env import So101Env, So101EnvConfig

    rows = []
    for name in task_names or tuple(PLANS):
        env = So101Env(So101EnvConfig(task=name, render=False))
        out = make_expert_rollout(env)(jnp.arange(n_episodes))
        success = np.asarray(out.success)
        first = np.asarray(out.first_success)
        rows.append(dict(task=name, category=env.task.category, instruction=env.task.instruction,
                         prompt=env.task.prompt,
                         successes=int(success.sum()), episodes=n_episodes,
                         final_successes=int(np.asarray(out.final_success).sum()),
                         mean_score=float(np.asarray(out.score).mean()),
                         mean_steps=float(first[success].mean()) if success.any() else float("nan"),
                         max_steps=env.task.max_steps))
    return rows


def write_table(rows: list[dict], path: str) -> None:
    lines = [
        "# HeteroMotion scripted experts on the SO-101 (measured)",
        "",
        "`python -m envs.so101.experts` regenerates this file: every task's expert from each of its 50",
        "initial states (envs/so101/tasks.py), MuJoCo C physics at 300 Hz, 30 Hz control, no",
        "rendering. An episode succeeds when the task's success predicate holds at some step within",
        "its step budget (the env's `done`); *steps* is the mean number of control steps to that first",
        "success over the successful episodes (30 steps = 1 s). *at end* counts episodes whose goal",
        "still holds at the last step of the budget; *score* is the mean of the env's score (the",
        "paper's partial credit for the three downstream tasks, success otherwise).",
        "",
        "| task | category | instruction | successes / episodes | steps | at end | score | budget |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        said = r["instruction"] + (f" (prompt: \"{r['prompt']}\")" if r.get("prompt") else "")
        lines.append(f"| {r['task']} | {r['category']} | {said} | {r['successes']} / {r['episodes']} "
                     f"| {r['mean_steps']:.1f} | {r['final_successes']} | {r['mean_score']:.3f} | {r['max_steps']} |")
    total = sum(r["successes"] for r in rows), sum(r["episodes"] for r in rows)
    below = [r["task"] for r in rows if r["successes"] < 0.9 * r["episodes"]]
    lines += ["", f"All tasks: {total[0]} / {total[1]} episodes."
              f" Below 90 %: {', '.join(below) if below else 'none'}.", ""]
    with open(path, "w") as f:
        f.write("\n".join(lines))


def main(argv=None) -> None:
    import argparse
    import os

    parser = argparse.ArgumentParser(description="measure the SO-101 HeteroMotion experts and write the table")
    parser.add_argument("--tasks", nargs="*", default=None, help="task names (default: all 18)")
    parser.add_argument("--episodes", type=int, default=hm.N_INIT_STATES)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(hm.__file__), "heteromotion_experts.md"))
    args = parser.parse_args(argv)
    rows = measure(args.tasks, args.episodes)
    for r in rows:
        print(f"{r['task']:24s} {r['successes']:3d} / {r['episodes']}  steps {r['mean_steps']:.1f}", flush=True)
    write_table(rows, args.out)


if __name__ == "__main__":
    main()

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
state a policy visits and runs in the same jitted program as physics. Each task's plan and the
objects' grasps are data in envs.so101.expert_plans (re-exported here); the table of every
expert's success is written by `python -m arvla_jax.experiments.expert_tables`.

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
from typing import NamedTuple

import jax
import jax.numpy as jnp

from envs.errors import ArvlaError
from envs.geometry import yaw_of_quat
from envs.physics import PhysState
from envs.rollout import Agent, rollout
from envs.so101 import robot as so101
from envs.so101 import scene as sc
from envs.so101.expert_plans import GRASPS, PLANS, Grasp, PickPlace, Push, grasp_of, plan_for

__all__ = ["ExpertConfig", "ExpertEpisodes", "ExpertState", "GRASPS", "Grasp", "PLANS", "PickPlace", "Push",
           "expert_agent", "expert_init", "expert_step", "make_expert_rollout", "plan_for"]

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


def _grasp_point(cfg: ExpertConfig, prim: PickPlace, info, phys: PhysState) -> tuple[jax.Array, jax.Array]:
    """(closing direction [3], TCP grasp point [3]) for the primitive's object, world."""
    grasp = grasp_of(prim.obj)
    body = info.body(prim.obj)
    obj = phys.xpos[body]
    yaws = yaw_of_quat(phys.xquat[body]) + grasp.face_yaw_rad + jnp.arange(grasp.n_faces) * (2 * jnp.pi / grasp.n_faces)
    radial = obj[:2] - jnp.asarray(info.robot_base_pos[:2], jnp.float32) - jnp.asarray(sc.PAN_AXIS_XY, jnp.float32)
    radial = radial / jnp.maximum(jnp.linalg.norm(radial), 1e-6)
    face = _grasp_dir(yaws, jnp.concatenate([radial, jnp.zeros(1)]), phys.ctrl[info.robot_actuators[4]])
    grasp_pt = (obj - face * (grasp.half_width_m + cfg.grasp_clearance_m - 0.001)
                + jnp.array([0.0, 0.0, grasp.height_m]))
    return face, grasp_pt


def _carry_z(cfg: ExpertConfig, prim: PickPlace, info, place) -> jax.Array:
    """TCP height [] while carrying the primitive's object to `place`."""
    return jnp.maximum(info.table_top_z + cfg.carry_height_m, place[2] + grasp_of(prim.obj).height_m + 0.03)


def _pick_place(cfg: ExpertConfig, prim: PickPlace, info, phys: PhysState, goal, phase, timer):
    grasp = grasp_of(prim.obj)
    obj = phys.xpos[info.body(prim.obj)]
    tcp = _tcp(info, phys)
    closing_now = _closing_dir(info, phys)
    face, grasp_pt = _grasp_point(cfg, prim, info, phys)
    hover = grasp_pt + jnp.array([0.0, 0.0, cfg.hover_m])

    place = prim.place(info, phys, goal)
    offset = tcp - obj  # the held object's offset from the TCP
    release_tcp = place + offset
    carry_z = _carry_z(cfg, prim, info, place)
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


# ------------------------------------------------------------------------------------ rollouts


def expert_agent(cfg: ExpertConfig, plan: tuple, info: sc.So101SceneInfo) -> Agent:
    """The expert as an `envs.rollout.Agent` for one world of a task whose plan is `plan`
    (`plan_for(task)`); it reads the episode's goal from `state.info["goal"]`."""
    def act(est, state, key):
        action, est = expert_step(cfg, plan, info, state.pipeline_state, state.info["goal"], est)
        return action, est, {}

    return Agent(lambda state: expert_init(), act)


class ExpertEpisodes(NamedTuple):
    success: jax.Array  # bool [B] the goal held after some step before the last (first_success < n_steps)
    first_success: jax.Array  # int32 [B] step of the first success (n_steps when never)
    final_success: jax.Array  # bool [B] the goal holds at the last step
    score: jax.Array  # float32 [B] the task's score (running maximum, see heteromotion.score_update)
    plan_step: jax.Array  # int32 [B] primitive the expert ended in (len(plan): finished)
    phase: jax.Array  # int32 [B] and its phase


def make_expert_rollout(env, n_steps: int | None = None, cfg: ExpertConfig | None = None):
    """`rollout(init_indices [B]) -> ExpertEpisodes`: the task's expert from each initial state for
    n_steps (default the task's max_steps), one `envs.rollout.rollout` per episode (the world runs
    the whole budget, never frozen), vmapped over episodes and jitted.

    env: an envs.so101.env.So101Env in "joint" action mode (render off for speed).
    """
    plan = plan_for(env.task.name)
    cfg = cfg or ExpertConfig(control_hz=env.cfg.control_hz)
    n_steps = env.task.max_steps if n_steps is None else n_steps
    if env.cfg.action_mode != "joint":
        raise ArvlaError(f"the expert emits joint targets: make the env with action_mode='joint', "
                         f"not {env.cfg.action_mode!r}")

    def episode(init_index):
        traj = rollout(env, expert_agent(cfg, plan, env.scene), env.reset_to(init_index), n_steps)
        est, info = traj.carry, traj.final.info
        return ExpertEpisodes(traj.length < n_steps, traj.length, info["success"], info["score"], est.step, est.phase)

    return jax.jit(jax.vmap(episode))
